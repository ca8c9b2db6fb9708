"""Map mode of the filter (``filter.map_likelihood``): the beam likelihood of the scan in the
mesh, scattered injection, the skip rule, and its wiring into the localizer."""

from __future__ import annotations

import dataclasses

from meshes import l_room, scan_at
import numpy as np
import pytest
import trimesh

from mesh_mcl_ros import geometry
from mesh_mcl_ros.config import Config, FilterConfig
from mesh_mcl_ros.errors import ConfigError
from mesh_mcl_ros.filter import ParticleFilter
from mesh_mcl_ros.filter.map_likelihood import BeamLikelihood
from mesh_mcl_ros.geometry import quat_from_yaw
from mesh_mcl_ros.mesh.scene import MeshMap
from mesh_mcl_ros.model.mog import MoG


def poses(xyz, yaws) -> np.ndarray:
    return np.concatenate([np.asarray(xyz, float), quat_from_yaw(np.asarray(yaws, float))],
                          axis=1)


@pytest.fixture(scope='module')
def room():
    return MeshMap.from_trimesh(l_room())


def test_the_true_pose_scores_highest_and_offsets_score_lower(room, rng):
    truth, yaw = np.array([-3.0, 1.0, 0.7]), 0.4
    scan = scan_at(room, truth, yaw, rng)
    lik = BeamLikelihood(room, FilterConfig(), rng)
    cands = poses([truth, truth + [0.3, 0, 0], truth + [1.0, 0, 0], truth + [0, 2.0, 0],
                   truth], [yaw, yaw, yaw, yaw, yaw + np.radians(20)])
    ll = lik.log_likelihood(cands, scan)
    assert int(np.argmax(ll)) == 0
    assert ll[0] > ll[1] > ll[2]             # worse the further off
    assert ll[0] - ll[4] > 3.0                # a 20-degree heading error costs several nats
    assert lik.last_inliers[0] > 0.9 and lik.last_inliers[3] < 0.7


def test_config_errors(room, rng):
    with pytest.raises(ConfigError, match='map_beams'):
        BeamLikelihood(room, FilterConfig(map_beams=0), rng)
    with pytest.raises(ConfigError, match='map_hit_weight'):
        BeamLikelihood(room, FilterConfig(map_hit_weight=0.0), rng)
    with pytest.raises(ConfigError, match='map_sigma_m'):
        BeamLikelihood(room, FilterConfig(map_sigma_m=0.0), rng)


def uniform_sampler(n: int, rng: np.random.Generator) -> np.ndarray:
    xy = np.column_stack([rng.uniform(-4.8, 4.8, n), rng.uniform(-2.8, 2.8, n)])
    return poses(np.column_stack([xy, np.full(n, 0.7)]), rng.uniform(-np.pi, np.pi, n))


def test_map_mode_locks_on_from_a_metre_off_mog_and_the_paper_filter_does_not(room, rng):
    """The MoG is a metre off the truth every step; scattered injection + the map likelihood
    reach centimetres, the paper's filter stays at the MoG's error."""
    truth, yaw = np.array([-3.0, 1.0, 0.7]), 0.4
    scans = [scan_at(room, truth, yaw, rng) for _ in range(8)]
    mog = MoG(np.array([truth + [1.0, 0.0, 0.0]]), np.array([[0.5, 0.5]]), np.array([1.0]),
              0.9, yaws=np.array([yaw]), yaw_sigma=np.radians(10.0), groups=np.array([0]))
    errors = {}
    for mode in ('paper', 'map'):
        cfg = FilterConfig(num_particles=500, dbscan_min_samples=20)
        r = np.random.default_rng(7)
        pf = ParticleFilter(cfg, Config().motion, uniform_sampler, r,
                            map_model=BeamLikelihood(room, cfg, r) if mode == 'map' else None)
        for scan in scans:
            est = pf.step(geometry.IDENTITY.copy(), 0.0, mog, scan)
        errors[mode] = float(np.linalg.norm(est.position[:2] - truth[:2]))
        if mode == 'map':
            assert pf.map_used
            yaw_err = abs(float(geometry.yaw_of(est.quat[None])[0]) - yaw)
            assert np.degrees(yaw_err) < 6.0     # no motion noise: the 3-deg scatter stays
    assert errors['map'] < 0.2
    assert errors['paper'] > 0.5


def test_a_scan_that_fits_nowhere_leaves_the_map_term_out(room, rng):
    other = trimesh.creation.box(extents=(30.0, 2.0, 3.0))   # a long corridor: not this room
    other.apply_translation((0, 0, 1.5))
    scan = scan_at(MeshMap.from_trimesh(other), [0.0, 0.0, 0.7], 0.0, rng)
    cfg = FilterConfig(num_particles=200, map_kappa_s2r=0.0)
    pf = ParticleFilter(cfg, Config().motion, uniform_sampler, rng,
                        map_model=BeamLikelihood(room, cfg, rng))
    before = pf.particles.copy()
    mog = MoG(np.array([[0.0, 0.0, 0.7]]), np.array([[0.5, 0.5]]), np.array([1.0]), 0.5,
              yaws=np.zeros(1), yaw_sigma=0.2, groups=np.zeros(1, int))
    pf.update(mog, scan)
    assert pf.map_used              # searching (no converged estimate yet): always weighed
    pf.weights = np.full(200, 1.0 / 200)
    pf.tracking = True              # as after a converged estimate
    pf.update(mog, scan)
    assert not pf.map_used
    # map kappa 0 (a MoG with headings): nothing but the prior
    np.testing.assert_allclose(pf.weights, 1.0 / 200)
    np.testing.assert_array_equal(pf.particles, before)
    fit = scan_at(room, [-3.0, 1.0, 0.7], 0.0, rng)
    pf.update(mog, fit)
    assert pf.map_used and pf.weights.max() > 5.0 / 200


def test_scattered_injection_places_map_inject_k_poses_around_the_means(rng):
    cfg = FilterConfig(num_particles=1000, map_inject_k=300, map_inject_sigma_xy_m=1.0,
                       map_inject_sigma_yaw_deg=2.0)
    pf = ParticleFilter(cfg, Config().motion, uniform_sampler, rng, map_model=object())
    mog = MoG(np.array([[1.0, 2.0, 0.7]]), np.array([[0.5, 0.5]]), np.array([1.0]), 0.5,
              yaws=np.array([0.5]), yaw_sigma=0.1, groups=np.array([0]))
    idx = pf.inject(mog)
    assert len(idx) == 300
    xy = pf.particles[idx, :2]
    np.testing.assert_allclose(xy.mean(axis=0), [1.0, 2.0], atol=0.15)
    np.testing.assert_allclose(xy.std(axis=0), [1.0, 1.0], rtol=0.15)
    yaws = geometry.yaw_of(pf.particles[idx, 3:])
    assert np.degrees(np.std(yaws - 0.5)) == pytest.approx(2.0, rel=0.2)
    # inject_k = 0 still switches injection off in map mode; without a map: the paper's K
    off = ParticleFilter(dataclasses.replace(cfg, inject_k=0), Config().motion,
                         uniform_sampler, rng, map_model=object())
    assert len(off.inject(mog)) == 0
    paper = ParticleFilter(cfg, Config().motion, uniform_sampler, rng)
    assert len(paper.inject(mog)) == cfg.inject_k == 5


def test_localizer_uses_the_building_mesh_in_map_mode(room, rng):
    from mesh_mcl_ros.localizer import build_localizer

    class Building:
        mesh_map = room
        sampler = type('S', (), {'sample': staticmethod(uniform_sampler)})()

    class Source:
        def predict(self, points):
            return MoG(np.zeros((1, 3)), np.ones((1, 2)), np.ones(1), 0.5)

    cfg = Config()
    loc = build_localizer(cfg, rng, source=Source(), building=Building())
    assert isinstance(loc.filter.map_model, BeamLikelihood)
    cfg.filter.map_likelihood = False
    assert build_localizer(cfg, rng, source=Source(), building=Building()).filter.map_model \
        is None
