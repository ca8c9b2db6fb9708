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
from mesh_mcl_ros.errors import ConfigError, InputError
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


def test_the_short_term_forgives_clutter_in_front_of_a_wall_not_a_wall_seen_through(room):
    """``filter.map_short_weight``: the short-reading density integrates to its weight over
    ``[0, r_map)`` and is zero beyond; a reading 2.5 m short of the mapped wall (clutter)
    then scores more than one 2.5 m long (the sensor seeing through the wall), which the
    uniform term alone scores the same."""
    off = FilterConfig()
    on = FilterConfig(map_short_weight=0.2, map_short_rate_per_m=0.3)
    lik = BeamLikelihood(room, on, np.random.default_rng(0))
    r = np.linspace(0.0, 6.0, 60001)
    dens = np.exp(lik._log_short(r, np.full((1, len(r)), 5.0)))[0]
    assert np.sum(dens[:-1] * np.diff(r)) == pytest.approx(0.2, abs=1e-4)
    assert np.all(dens[r >= 5.0] == 0)
    truth = poses([[-3.0, 1.0, 0.7]], [0.4])
    dirs = np.array([[1.0, 0.0, 0.0]])
    wall = BeamLikelihood(room, off, np.random.default_rng(0)).mesh_map.cast_fans(
        truth[:, :3], (dirs @ geometry.rotation(truth[0]).as_matrix().T)[None])[0, 0]
    assert wall > 3.0
    scores = {}
    for name, cfg in (('off', off), ('on', on)):
        b = BeamLikelihood(room, cfg, np.random.default_rng(0))
        scores[name] = [float(b.score(truth, dirs, np.array([wall + d]))[0][0])
                        for d in (-2.5, 2.5)]
    assert scores['off'][0] == pytest.approx(scores['off'][1], abs=1e-6)
    assert scores['on'][0] > scores['on'][1] + 0.02          # tempered by map_weight 0.05
    with pytest.raises(ConfigError, match='map_short_weight'):
        BeamLikelihood(room, FilterConfig(map_short_weight=0.4), np.random.default_rng(0))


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


def test_seeded_from_hypotheses_the_map_alone_tracks_without_a_model(room, rng):
    """Model-free mode: particles seeded round two hypotheses (one right, one 3 m off with
    the heavier weight), then the map likelihood alone (``mog=None``) picks the right one;
    nothing is injected."""
    truth, yaw = np.array([-3.0, 1.0, 0.7]), 0.4
    cfg = FilterConfig(num_particles=400, dbscan_min_samples=20)
    r = np.random.default_rng(3)
    pf = ParticleFilter(cfg, Config().motion, uniform_sampler, r,
                        map_model=BeamLikelihood(room, cfg, r))
    hyps = poses([truth, truth + [3.0, 0.0, 0.0]], [yaw, yaw])
    pf.seed(hyps, np.array([0.3, 0.7]))
    near = np.linalg.norm(pf.particles[:, :2] - truth[:2], axis=1) < 1.5
    assert 0.2 < near.mean() < 0.4            # the weights split the particles
    assert np.all(np.linalg.norm(pf.particles[~near, :2] - hyps[1, :2], axis=1) < 2.5)
    for _ in range(6):
        est = pf.step(geometry.IDENTITY.copy(), 0.0, None, scan_at(room, truth, yaw, r))
    assert pf.map_used
    assert np.linalg.norm(est.position[:2] - truth[:2]) < 0.2
    assert est.converged
    # without the map likelihood (or the scan) a MoG-less step is motion only
    bare = ParticleFilter(cfg, Config().motion, uniform_sampler, r)
    bare.seed(hyps)
    before = bare.particles.copy()
    bare.step(geometry.IDENTITY.copy(), 0.0, None, scan_at(room, truth, yaw, r))
    np.testing.assert_allclose(bare.particles, before)
    with pytest.raises(InputError, match='map likelihood'):
        bare.observe(None, scan_at(room, truth, yaw, r))


def test_seed_rejects_bad_hypotheses(rng):
    cfg = FilterConfig(num_particles=50)
    pf = ParticleFilter(cfg, Config().motion, uniform_sampler, rng)
    with pytest.raises(InputError, match='finite'):
        pf.seed(np.zeros((0, 7)))
    with pytest.raises(InputError, match='weights'):
        pf.seed(poses([[0.0, 0.0, 0.7]], [0.0]), np.array([0.0]))
    with pytest.raises(InputError, match='weights'):
        pf.seed(poses([[0.0, 0.0, 0.7]] * 2, [0.0, 1.0]), np.array([1.0]))


def _walk_config() -> Config:
    cfg = Config()
    for key, value in (('filter.num_particles', 400), ('filter.dbscan_min_samples', 20),
                       ('node.update_min_d', 0.0), ('node.update_min_a', 0.0),
                       ('node.max_update_rate_hz', 0.0)):
        cfg.set(key, value)
    cfg.floors.check_normals = False          # solid boxes: their faces point outward
    return cfg


def test_without_a_model_the_localizer_is_seeded_by_the_search_and_tracks(room):
    """No ``node.model_file``: ``locate.seed_filter=auto`` seeds the filter from the
    single-scan search of the first cloud; the map likelihood alone tracks a walk."""
    from mesh_mcl_ros.localizer import build_localizer
    from mesh_mcl_ros.mesh import Building

    cfg = _walk_config()
    loc = build_localizer(cfg, np.random.default_rng(1),
                          building=Building.from_mesh(l_room(), cfg))
    assert loc.source is None and loc.locator is not None
    rng = np.random.default_rng(2)
    up = None
    for i in range(6):
        x, yaw = -3.5 + 0.2 * i, 0.4
        odom = geometry.make_pose([0.2 * i, 0.0, 0.0], quat_from_yaw(np.zeros(1))[0])
        loc.add_odometry(float(i), odom)
        up = loc.process(float(i), scan_at(room, [x, 1.0, 0.7], yaw, rng)) or up
        if i == 0:
            first = up
    assert loc.counters.seeds == 1 and loc.counters.updates == 6
    assert first.mog is None and np.isnan(first.beta)
    # the filter stands at the pose the search found from the first scan ...
    assert np.linalg.norm(first.pose[:2] - [-3.5, 1.0]) < 0.3
    # ... and follows the odometry, weighed by the map alone
    assert np.linalg.norm(up.pose[:2] - [-2.5, 1.0]) < 0.2 and up.converged
    loc.reinitialize()                       # the service: the next cloud is searched again
    loc.add_odometry(6.0, geometry.make_pose([1.2, 0.0, 0.0], quat_from_yaw(np.zeros(1))[0]))
    loc.process(6.0, scan_at(room, [-2.3, 1.0, 0.7], 0.4, rng))
    assert loc.counters.seeds == 2
    # a model is still needed where the search is off
    cfg.locate.seed_filter = 'off'
    with pytest.raises(ConfigError, match='model_file'):
        build_localizer(cfg, np.random.default_rng(1), building=Building.from_mesh(l_room(), cfg))
    cfg.locate.seed_filter = 'sometimes'
    with pytest.raises(ConfigError, match='seed_filter'):
        build_localizer(cfg, np.random.default_rng(1))


def test_a_failed_search_keeps_the_particles_and_is_retried_while_unconverged(room, caplog):
    from mesh_mcl_ros.localizer import Localizer

    calls = []

    def failing(points):
        calls.append(len(points))
        raise InputError('no standable floor')

    other = trimesh.creation.box(extents=(30.0, 2.0, 3.0))   # a corridor: fits nowhere here
    other.apply_translation((0, 0, 1.5))
    corridor = MeshMap.from_trimesh(other)
    for retry, expected in ((1, 2), (0, 1)):
        cfg = _walk_config()
        cfg.locate.seed_retry_updates = retry
        loc = Localizer(cfg, None, uniform_sampler, np.random.default_rng(4), mesh_map=room,
                        locator=failing)
        calls.clear()
        caplog.set_level('WARNING')
        for i in range(2):               # from the uniform prior: not converged after one
            loc.add_odometry(float(i), geometry.IDENTITY.copy())
            up = loc.process(float(i), scan_at(corridor, [0.0, 0.0, 0.7], 0.0,
                                               np.random.default_rng(i)))
            assert up is not None and (i > 0 or not up.converged)
        assert loc.counters.seed_failures == expected == len(calls)
        assert loc.counters.seeds == 0 and 'single-scan search at 0.000 s failed' in caplog.text
    with pytest.raises(ConfigError, match='seed_filter=map'):
        Localizer(_walk_config(), None, uniform_sampler, np.random.default_rng(4))


def test_a_converged_cloud_the_scans_no_longer_fit_is_searched_again(room):
    """Tracking, the map term is left out while no particle explains the scan
    (``filter.map_min_inliers``); after ``locate.seed_retry_updates`` such updates the
    localizer searches again."""
    from mesh_mcl_ros.localizer import Localizer

    truth = poses([[-3.0, 1.0, 0.7]], [0.4])
    calls = []

    def locator(points):
        calls.append(len(points))
        return truth, np.ones(1)

    other = trimesh.creation.box(extents=(30.0, 2.0, 3.0))
    other.apply_translation((0, 0, 1.5))
    corridor = MeshMap.from_trimesh(other)
    cfg = _walk_config()
    cfg.locate.seed_retry_updates = 2
    loc = Localizer(cfg, None, uniform_sampler, np.random.default_rng(5), mesh_map=room,
                    locator=locator)
    rng = np.random.default_rng(6)
    scans = [scan_at(room, truth[0, :3], 0.4, rng)] * 2 \
        + [scan_at(corridor, [0.0, 0.0, 0.7], 0.0, rng)] * 3
    used = []
    for i, scan in enumerate(scans):
        loc.add_odometry(float(i), geometry.IDENTITY.copy())
        up = loc.process(float(i), scan)
        used.append(loc.filter.map_used)
        assert up.converged
    # updates 3 and 4 leave the map term out; update 5 searches again, and the reseeded
    # (no longer tracking) filter weighs with the map again
    assert used == [True, True, False, False, True]
    assert len(calls) == 2 and loc.counters.seeds == 2


def test_a_users_initial_pose_replaces_the_pending_search(room):
    """``initialpose`` (or ``initial_pose.set``) before the first cloud: the filter starts
    at the user's pose, not at the single-scan search's (which the localizer without a model
    would otherwise run on that cloud); a later ``reinitialize`` searches again."""
    from mesh_mcl_ros.localizer import Localizer

    truth = poses([[-3.0, 1.0, 0.7]], [0.4])
    calls = []

    def locator(points):
        calls.append(len(points))
        return poses([[3.0, -1.0, 0.7]], [0.0]), np.ones(1)      # a wrong place

    cfg = _walk_config()
    loc = Localizer(cfg, None, uniform_sampler, np.random.default_rng(7), mesh_map=room,
                    locator=locator)
    loc.set_initial_pose(truth[0], np.diag([0.05, 0.05, 0.0001, 1e-4, 1e-4, 0.01]))
    rng = np.random.default_rng(8)
    loc.add_odometry(0.0, geometry.IDENTITY.copy())
    up = loc.process(0.0, scan_at(room, truth[0, :3], 0.4, rng))
    assert calls == [] and loc.counters.seeds == 0
    assert np.linalg.norm(up.estimate.position[:2] - truth[0, :2]) < 0.3
    loc.reinitialize()
    loc.add_odometry(1.0, geometry.IDENTITY.copy())
    loc.process(1.0, scan_at(room, truth[0, :3], 0.4, rng))
    assert len(calls) == 1 and loc.counters.seeds == 1


def test_an_update_that_fails_after_a_seed_does_not_break_the_next_cloud(room):
    """A retried search clears the odometry of the last update (no motion into seeded
    particles); if that update then fails, the next cloud is still due and updates."""
    from mesh_mcl_ros.errors import MeshMclError
    from mesh_mcl_ros.localizer import Localizer

    truth = poses([[-3.0, 1.0, 0.7]], [0.4])
    cfg = _walk_config()
    loc = Localizer(cfg, None, uniform_sampler, np.random.default_rng(9), mesh_map=room,
                    locator=lambda points: (truth, np.ones(1)))
    rng = np.random.default_rng(10)
    loc.add_odometry(0.0, geometry.IDENTITY.copy())
    loc.process(0.0, scan_at(room, truth[0, :3], 0.4, rng))         # a normal first update
    loc._seed_pending = True        # what seed_retry_updates lost updates do: search again
    step = loc._filter_step

    def failing(*args):
        raise MeshMclError('the observation failed')

    loc._filter_step = failing
    loc.add_odometry(1.0, geometry.IDENTITY.copy())
    with pytest.raises(MeshMclError):
        loc.process(1.0, scan_at(room, truth[0, :3], 0.4, rng))
    loc._filter_step = step
    loc.add_odometry(2.0, geometry.IDENTITY.copy())
    up = loc.process(2.0, scan_at(room, truth[0, :3], 0.4, rng))
    assert up is not None and np.linalg.norm(up.estimate.position[:2] - truth[0, :2]) < 0.3


def test_an_observation_that_fails_does_not_apply_its_motion_twice(room):
    """The motion step runs before the observation; when the observation raises (the node
    logs and goes on), the next update must move the particles from there, not replay the
    failed update's odometry on top."""
    from mesh_mcl_ros.errors import InputError as Bad
    from mesh_mcl_ros.localizer import Localizer

    truth = poses([[-3.0, 1.0, 0.7]], [0.0])
    cfg = _walk_config()
    loc = Localizer(cfg, None, uniform_sampler, np.random.default_rng(11), mesh_map=room,
                    locator=lambda points: (truth, np.ones(1)))
    rng = np.random.default_rng(12)
    step = lambda x: geometry.make_pose([x, 0.0, 0.0], quat_from_yaw(np.zeros(1))[0])  # noqa
    loc.add_odometry(0.0, step(0.0))
    loc.process(0.0, scan_at(room, truth[0, :3], 0.0, rng))
    observe = loc.filter.observe

    def failing(*args):
        raise Bad('no point within filter.map_max_range_m')

    loc.filter.observe = failing
    loc.add_odometry(1.0, step(0.5))
    with pytest.raises(Bad):
        loc.process(1.0, scan_at(room, [-2.5, 1.0, 0.7], 0.0, rng))
    loc.filter.observe = observe
    moved = []
    predict = loc.filter.predict
    loc.filter.predict = lambda delta, dt: (moved.append(delta[0]), predict(delta, dt))
    loc.add_odometry(2.0, step(1.0))
    up = loc.process(2.0, scan_at(room, [-2.0, 1.0, 0.7], 0.0, rng))
    # this update moves by its own 0.5 m (1.0 m of odometry in all), not by 1.0 m again
    np.testing.assert_allclose(moved, [0.5], atol=1e-9)
    assert abs(up.estimate.position[0] - (-2.0)) < 0.2
