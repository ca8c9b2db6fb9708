"""Heading-carrying MoGs: candidate combination, the heading kernel, the filter's use of it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mesh_mcl_ros.config import Config
from mesh_mcl_ros.filter.injection import inject_means
from mesh_mcl_ros.filter.particle_filter import ParticleFilter
from mesh_mcl_ros.geometry import make_pose, quat_from_yaw, yaw_of
from mesh_mcl_ros.model.candidates import combine, run_candidates
from mesh_mcl_ros.model.mog import MoG


def two_candidates(beta_a: float = 0.9, beta_b: float = 0.1) -> MoG:
    means = np.array([[[1.0, 0.0, 0.7]], [[5.0, 0.0, 0.7]]])
    sigmas = np.full((2, 1, 2), 0.3)
    weights = np.ones((2, 1))
    return combine(means, sigmas, weights, np.array([beta_a, beta_b]),
                   np.array([0.0, np.pi / 2]), np.radians(10.0), confidence=True)


def test_combine_weights_candidates_by_their_confidence():
    mog = two_candidates()
    assert mog.num_components == 2
    np.testing.assert_allclose(mog.weights, [0.9, 0.1])
    assert mog.beta == pytest.approx(0.9)
    np.testing.assert_allclose(mog.yaws, [0.0, np.pi / 2])
    np.testing.assert_allclose(mog.map_estimate(), [1.0, 0.0, 0.7])
    assert mog.heading_estimate() == pytest.approx(0.0)
    plain = combine(np.zeros((3, 2, 3)), np.ones((3, 2, 2)), np.full((3, 2), 0.5),
                    np.array([0.0, 0.0, 0.0]), np.zeros(3), 0.1, confidence=False)
    np.testing.assert_allclose(plain.weights, 1 / 6)
    assert plain.beta == 1.0


def test_heading_kernel_penalises_a_wrong_heading():
    mog = two_candidates()
    pos = np.array([[1.0, 0.0, 0.7], [1.0, 0.0, 0.7]])
    right, wrong = mog.log_likelihood(pos, np.array([0.0, np.pi / 2]))
    sigma = np.radians(10.0)
    # the wrong heading is 90 deg off the only nearby component: (cos 90 - 1) / sigma^2
    assert right - wrong == pytest.approx(1.0 / sigma ** 2, rel=1e-3)
    # without yaws the MoG is the paper's position-only one
    assert mog.log_likelihood(pos[:1])[0] == pytest.approx(right, abs=1e-9)
    with pytest.raises(Exception):
        MoG(np.zeros((2, 3)), np.ones((2, 2)), np.ones(2), yaws=np.zeros(3))


def test_filter_keeps_the_particles_whose_heading_fits():
    cfg = Config()
    n = cfg.filter.num_particles
    pos = np.tile([1.0, 0.0, 0.7], (n, 1))
    yaws = np.where(np.arange(n) < n // 2, 0.0, np.pi / 2)
    start = make_pose(pos, quat_from_yaw(yaws))
    pf = ParticleFilter(cfg.filter, cfg.motion, lambda k, r: start[:k].copy(),
                        np.random.default_rng(0))
    pf.particles = start.copy()
    pf.update(two_candidates())
    right = pf.weights[:n // 2].sum()
    assert right > 0.95


def test_injection_places_full_poses():
    rng = np.random.default_rng(0)
    parts = make_pose(np.zeros((50, 3)), quat_from_yaw(np.zeros(50), roll=0.05, pitch=-0.03))
    chosen = inject_means(parts, np.array([[3.0, 4.0, 0.7]]), 5, rng, np.array([1.2]))
    np.testing.assert_allclose(parts[chosen, :3], [[3.0, 4.0, 0.7]] * 5)
    np.testing.assert_allclose(yaw_of(parts[chosen, 3:]), 1.2, atol=1e-9)
    from scipy.spatial.transform import Rotation
    eul = Rotation.from_quat(parts[chosen, 3:]).as_euler('ZYX')
    np.testing.assert_allclose(eul[:, 1:], [[-0.03, 0.05]] * 5, atol=1e-9)


def test_filter_injects_headings_only_when_enabled():
    cfg = Config()
    n = cfg.filter.num_particles
    start = make_pose(np.zeros((n, 3)), quat_from_yaw(np.zeros(n)))
    for enabled in (True, False):
        cfg.filter.inject_heading = enabled
        pf = ParticleFilter(cfg.filter, cfg.motion, lambda k, r: start[:k].copy(),
                            np.random.default_rng(1))
        idx = pf.inject(two_candidates())
        got = yaw_of(pf.particles[idx, 3:])
        assert np.any(np.abs(got) > 1.0) == enabled


def test_run_candidates_batches_rotated_copies_with_shared_indices():
    seen = []

    def embed(pts, fps, ball):
        seen.append((pts.shape, [f.shape for f in fps]))
        return pts[:, 0, :2]            # "embedding": the first point's rotated x, y

    def head(e):
        b = e.shape[0]
        means = torch.cat([e, torch.zeros(b, 1)], dim=1)[:, None, :]
        return means, torch.ones(b, 1, 2), torch.ones(b, 1), torch.linspace(0.1, 0.9, b)

    scan = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], dtype=np.float32)
    groups = [([np.array([0, 1])], [np.array([[0, 1], [1, 0]])])] * 2
    yaws = [np.array([0.0, np.pi / 2]), np.array([np.pi])]
    mogs = run_candidates(embed, head, [scan, scan], groups, yaws, 0.1, True, chunk=2)
    assert [s[0] for s in seen] == [(2, 2, 3), (1, 2, 3)]
    np.testing.assert_allclose(mogs[0].means[:, :2], [[1, 0], [0, 1]], atol=1e-6)
    np.testing.assert_allclose(mogs[1].means[:, :2], [[-1, 0]], atol=1e-6)
    np.testing.assert_allclose(mogs[0].yaws, [0.0, np.pi / 2])
    # betas per chunk: [0.1, 0.9] (scan 0's two candidates) | [0.1] (scan 1)
    assert mogs[0].beta == pytest.approx(0.9)
    assert mogs[1].beta == pytest.approx(0.1)
    np.testing.assert_allclose(mogs[0].weights, [0.1, 0.9], rtol=1e-5)
