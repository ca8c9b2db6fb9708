"""Parts of the particle filter: motion, weights, resampling, injection, estimate."""

from __future__ import annotations

import numpy as np
import pytest

from mesh_mcl_ros import geometry
from mesh_mcl_ros.config import Config, FilterConfig, MotionConfig
from mesh_mcl_ros.errors import InputError
from mesh_mcl_ros.filter import estimate_pose, ParticleFilter, place_estimate
from mesh_mcl_ros.filter.injection import inject_means
from mesh_mcl_ros.filter.motion import apply_motion, motion_sigmas
from mesh_mcl_ros.filter.resampling import systematic_resample
from mesh_mcl_ros.filter.weighting import (effective_sample_size, kappa_for,
                                           log_observation_weights, normalize_log_weights)
from mesh_mcl_ros.model.mog import MoG

NO_NOISE = MotionConfig(trans_per_m=0.0, trans_per_s=0.0, rot_per_rad=0.0, rot_per_s=0.0)


def _poses(n: int, rng: np.random.Generator, spread: float = 5.0) -> np.ndarray:
    return geometry.make_pose(rng.uniform(-spread, spread, (n, 3)),
                              geometry.quat_from_yaw(rng.uniform(-np.pi, np.pi, n),
                                                     roll=rng.normal(0, 0.05, n),
                                                     pitch=rng.normal(0, 0.05, n)))


# ---------------------------------------------------------------------- resampling
@pytest.mark.parametrize('n', [7, 1000])
def test_systematic_resampling_keeps_floor_or_ceil_copies(rng, n):
    for _ in range(20):
        w = rng.dirichlet(np.full(n, 0.3))
        w[rng.random(n) < 0.2] = 0.0
        w /= w.sum()
        idx = systematic_resample(w, rng)
        assert idx.shape == (n,)
        copies = np.bincount(idx, minlength=n)
        assert np.all(copies >= np.floor(n * w - 1e-9))
        assert np.all(copies <= np.ceil(n * w + 1e-9))
        assert np.all(copies[w == 0] == 0)


def test_systematic_resampling_of_one_heavy_particle(rng):
    w = np.full(10, 1e-12)
    w[3] = 1.0
    w /= w.sum()
    assert np.all(systematic_resample(w, rng) == 3)


# ---------------------------------------------------------------------- injection
def test_injection_replaces_exactly_k_positions_and_keeps_orientations(rng):
    particles = _poses(1000, rng)
    before = particles.copy()
    means = rng.uniform(20, 30, (5, 3))   # far from every particle
    chosen = inject_means(particles, means, 5, rng)
    changed = np.flatnonzero(np.any(particles != before, axis=1))
    assert len(set(chosen.tolist())) == 5
    assert np.array_equal(np.sort(chosen), changed)
    np.testing.assert_array_equal(particles[chosen, :3], means)
    np.testing.assert_array_equal(particles[:, 3:], before[:, 3:])


def test_injection_cycles_fewer_means_and_k_zero_is_a_no_op(rng):
    particles = _poses(50, rng)
    chosen = inject_means(particles, np.array([[9.0, 9.0, 9.0], [8.0, 8.0, 8.0]]), 5, rng)
    np.testing.assert_array_equal(particles[chosen, 0], [9, 8, 9, 8, 9])
    before = particles.copy()
    assert len(inject_means(particles, np.zeros((5, 3)), 0, rng)) == 0
    np.testing.assert_array_equal(particles, before)


# ---------------------------------------------------------------------- weights
def test_weights_follow_eq4_and_do_not_underflow():
    mog = MoG([[0.0, 0.0, 0.0]], [[0.5, 0.5]], [1.0])
    pos = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [1e3, 0.0, 0.0], [-1e4, 5.0, 0.0]])
    n, kappa = 1000, 0.5
    log_w = log_observation_weights(mog.log_likelihood(pos), kappa, n)
    direct = (1 - kappa) / n + kappa * mog.likelihood(pos)
    np.testing.assert_allclose(np.exp(log_w), direct, rtol=1e-12)
    # far particles all sit on the uniform floor: equal, finite, non-zero
    w = normalize_log_weights(log_w)
    assert np.isclose(w.sum(), 1.0) and np.all(w > 0)
    assert w[2] == w[3]
    # kappa = 1 (no floor): the densities underflow in linear space, log space still ranks
    w1 = normalize_log_weights(log_observation_weights(mog.log_likelihood(pos[2:]), 1.0, n))
    assert np.all(np.isfinite(w1)) and np.isclose(w1.sum(), 1.0) and w1[0] == 1.0
    w0 = normalize_log_weights(log_observation_weights(mog.log_likelihood(pos), 0.0, n))
    np.testing.assert_allclose(w0, 0.25)


def test_kappa_uses_beta_only_with_confidence():
    mog = MoG([[0.0, 0.0, 0.0]], [[0.5, 0.5]], [1.0], beta=0.2)
    assert kappa_for(mog, FilterConfig(use_confidence=True)) == pytest.approx(0.1)
    assert kappa_for(mog, FilterConfig(use_confidence=False)) == pytest.approx(0.5)
    assert effective_sample_size(np.full(10, 0.1)) == pytest.approx(10.0)
    assert effective_sample_size(np.eye(10)[0]) == pytest.approx(1.0)


# ---------------------------------------------------------------------- motion
def test_motion_without_noise_composes_the_delta(rng):
    particles = _poses(200, rng)
    delta = geometry.make_pose([0.8, -0.2, 0.05], geometry.quat_from_yaw(0.3, roll=0.02))
    moved = apply_motion(particles, delta, 1.0, NO_NOISE, rng)
    expected = geometry.compose(particles, delta)
    np.testing.assert_allclose(moved[:, :3], expected[:, :3], atol=1e-12)
    dots = np.abs(np.sum(moved[:, 3:] * expected[:, 3:], axis=1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-12)


def test_motion_noise_follows_the_law(rng):
    cfg = MotionConfig()
    delta = geometry.make_pose([1.0, 0.0, 0.0], geometry.quat_from_yaw(0.5))
    sigma = motion_sigmas(delta, 2.0, cfg)
    s_t = cfg.trans_per_m * 1.0 + cfg.trans_per_s * 2.0
    s_r = cfg.rot_per_rad * 0.5 + cfg.rot_per_s * 2.0
    np.testing.assert_allclose(sigma, [s_t, s_t, cfg.z_factor * s_t, cfg.rp_factor * s_r,
                                       cfg.rp_factor * s_r, s_r])
    start = np.tile(geometry.IDENTITY, (20000, 1))
    moved = apply_motion(start, delta, 2.0, cfg, rng)
    body = moved[:, :3] - delta[:3]   # identity start: map frame = body frame of the delta
    np.testing.assert_allclose(body.std(axis=0), sigma[:3], rtol=0.05)
    yaw_err = np.angle(np.exp(1j * (geometry.yaw_of(moved[:, 3:]) - 0.5)))
    assert yaw_err.std() == pytest.approx(s_r, rel=0.05)
    assert abs(body.mean(axis=0)).max() < 0.01


def test_motion_rejects_bad_input(rng):
    with pytest.raises(InputError, match='delta'):
        apply_motion(_poses(3, rng), np.zeros(6), 1.0, MotionConfig(), rng)
    with pytest.raises(InputError, match='dt_s'):
        apply_motion(_poses(3, rng), geometry.IDENTITY, -1.0, MotionConfig(), rng)


# ---------------------------------------------------------------------- estimate
def test_estimate_falls_back_to_the_mean_without_clusters(rng):
    particles = _poses(1000, rng, spread=40.0)   # ~0.016 particles / m^3: no cluster
    est = estimate_pose(particles, FilterConfig())
    assert est.n_clusters == 0 and not est.converged
    np.testing.assert_allclose(est.position, particles[:, :3].mean(axis=0))
    assert est.cluster_fraction == 1.0


def test_estimate_takes_the_largest_cluster(rng):
    big = rng.normal([5.0, 1.0, 0.7], [0.3, 0.3, 0.05], (600, 3))
    small = rng.normal([-8.0, 2.0, 0.7], [0.3, 0.3, 0.05], (300, 3))
    noise = rng.uniform(-20, 20, (100, 3))
    pos = np.concatenate([big, small, noise])
    particles = geometry.make_pose(pos, geometry.quat_from_yaw(np.zeros(len(pos))))
    est = estimate_pose(particles, FilterConfig())
    assert est.n_clusters == 2
    np.testing.assert_allclose(est.position, big.mean(axis=0), atol=0.02)
    assert est.converged and est.cluster_fraction == pytest.approx(0.6, abs=0.01)
    np.testing.assert_allclose(np.sqrt(np.diag(est.covariance)[:3]), [0.3, 0.3, 0.05],
                               rtol=0.15)
    # a looser cluster is not converged
    wide = estimate_pose(particles, FilterConfig(converged_max_xy_std_m=0.2))
    assert not wide.converged


def test_estimate_yaw_is_a_circular_mean_across_pi(rng):
    n = 1000
    yaw = np.pi + rng.normal(0.0, 0.1, n)          # straddles +-pi
    particles = geometry.make_pose(rng.normal(0.0, 0.2, (n, 3)), geometry.quat_from_yaw(yaw))
    est = estimate_pose(particles, FilterConfig())
    assert abs(abs(est.yaw) - np.pi) < 0.02       # the arithmetic mean would give ~0
    assert np.sqrt(est.covariance[5, 5]) == pytest.approx(0.1, rel=0.1)
    assert abs(geometry.yaw_of(est.quat) - est.yaw) < 1e-9 or \
        abs(abs(geometry.yaw_of(est.quat) - est.yaw) - 2 * np.pi) < 1e-9


# ---------------------------------------------------------------------- the filter object
def _box_sampler(n: int, rng: np.random.Generator) -> np.ndarray:
    """Poses over a 20 m x 20 m floor, z ~ N(0, 0.1)."""
    poses = _poses(n, rng, spread=10.0)
    poses[:, 2] = rng.normal(0.0, 0.1, n)
    return poses


def test_step_without_observation_only_moves(rng):
    cfg = Config()
    pf = ParticleFilter(cfg.filter, cfg.motion, _box_sampler, rng)
    before = pf.particles.copy()
    delta = geometry.make_pose([1.0, 0.0, 0.0], geometry.quat_from_yaw(0.0))
    pf.step(delta, 1.0, None)
    assert len(np.unique(pf.particles[:, 0])) == len(before)   # nothing resampled
    np.testing.assert_allclose(pf.weights, 1.0 / len(before))
    moved = np.linalg.norm(pf.particles[:, :3] - before[:, :3], axis=1)
    assert np.median(moved) == pytest.approx(1.0, abs=0.1)


def test_step_with_observation_resamples_and_injects(rng):
    cfg = Config()
    pf = ParticleFilter(cfg.filter, cfg.motion, _box_sampler, rng)
    mog = MoG([[3.0, 3.0, 0.0], [50.0, 50.0, 50.0]], [[0.5, 0.5], [0.5, 0.5]], [0.9, 0.1])
    est = pf.step(geometry.IDENTITY, 0.0, mog)
    assert pf.n_eff < 0.5 * cfg.filter.num_particles
    # the far mean was injected (no particle could get there otherwise) ...
    assert np.sum(np.all(pf.particles[:, :3] == [50.0, 50.0, 50.0], axis=1)) >= 1
    # ... and, a few updates on, the cloud sits on the near mode
    for _ in range(3):
        est = pf.step(geometry.IDENTITY, 0.0, mog)
    assert est.n_clusters == 1 and est.converged
    assert np.linalg.norm(est.position - [3.0, 3.0, 0.0]) < 0.3


def test_set_pose_draws_around_the_pose(rng):
    cfg = Config()
    pf = ParticleFilter(cfg.filter, cfg.motion, _box_sampler, rng)
    pose = geometry.make_pose([1.0, 2.0, 0.5], geometry.quat_from_yaw(3.0))
    cov = np.diag([0.04, 0.09, 0.01, 1e-4, 1e-4, 0.01])
    pf.set_pose(pose, cov)
    np.testing.assert_allclose(pf.particles[:, :3].mean(axis=0), pose[:3], atol=0.03)
    np.testing.assert_allclose(pf.particles[:, :3].std(axis=0), [0.2, 0.3, 0.1], rtol=0.1)
    est = pf.estimate()
    assert abs(np.angle(np.exp(1j * (est.yaw - 3.0)))) < 0.02
    assert np.sqrt(est.covariance[5, 5]) == pytest.approx(0.1, rel=0.1)
    pf.set_pose(pose)   # the configured default spread
    assert pf.particles[:, 0].std() == pytest.approx(cfg.filter.init_sigma_xy_m, rel=0.1)
    with pytest.raises(InputError):
        pf.set_pose(pose, np.eye(3))


def test_initialize_checks_the_sampler(rng):
    cfg = Config()
    with pytest.raises(InputError, match='init_sampler'):
        ParticleFilter(cfg.filter, cfg.motion, lambda n, r: np.zeros((n, 3)), rng)


def test_place_estimate_uses_the_map_mean_unless_the_source_retrieves():
    mog = MoG([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0], [5.4, 0.0, 0.0]], [[0.5, 0.5]] * 3,
              [0.4, 0.3, 0.3])

    class Model:
        def predict(self, points):
            return mog

    class Retrieval(Model):
        def best_position(self, points):
            return np.array([1.0, 2.0, 3.0])

    pts = np.zeros((4, 3), np.float32)
    # the two close modes reinforce each other: the MAP mean is one of them, not the heaviest
    assert place_estimate(Model(), pts)[0] in (5.0, 5.4)
    np.testing.assert_array_equal(place_estimate(Retrieval(), pts, mog), [1.0, 2.0, 3.0])
