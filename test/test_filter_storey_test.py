"""The sequential storey test (filter.storey_test): evidence against the tracked storey adds
up and moves the cloud; evidence for it does not; the sums belong to storeys and restart when
the tracked storey changes; a move shifts each particle by its own line's shift."""

import dataclasses

import numpy as np
import pytest

from meshes import PITCH, pose, scan_at, storey_without_and_with, two_storeys
from mesh_mcl_ros.config import Config, FilterConfig
from mesh_mcl_ros.errors import ConfigError
from mesh_mcl_ros.filter.map_likelihood import BeamLikelihood
from mesh_mcl_ros.filter.storey_test import storey_band, StoreyTest
from mesh_mcl_ros.filter.storeys import StoreyHedge


@pytest.fixture(scope='module')
def building():
    return two_storeys()


def make_test(building, seed=0, **changes):
    cfg = dataclasses.replace(FilterConfig(map_storey_test_beams=512), **changes)
    rng = np.random.default_rng(seed)
    hedge = StoreyHedge(building, Config().floors, Config().poses.height_mean_m)
    return StoreyTest(hedge, BeamLikelihood(building, cfg, rng), cfg, rng)


def at(sums, z, tol=0.05):
    """The value of ``sums`` (keyed by floor height) at the storey whose floor is at ``z``."""
    hits = [v for k, v in sums.items() if abs(k - z) < tol]
    assert len(hits) == 1, (sums, z)
    return hits[0]


def cloud_at(p, n=60, seed=1):
    rng = np.random.default_rng(seed)
    out = np.repeat(p[None], n, axis=0)
    out[:, :2] += rng.normal(0.0, 0.1, (n, 2))
    return out


def scans_from_storey_one(building, n, seed):
    """``(truth pose on storey 1, the same pose one storey lower, n scans at the truth)``."""
    truth = pose(-3.0, 1.0, PITCH + 0.7, 0.4)
    low = truth.copy()
    low[2] -= PITCH
    rng = np.random.default_rng(seed)
    return truth, low, [scan_at(building, truth[:3], 0.4, rng) for _ in range(n)]


def test_a_cloud_one_storey_too_low_is_sent_up_and_a_right_one_stays(building):
    """Scans from storey 1 (each leads storey 1 by 6-9 nat here): with a threshold of 20 a
    cloud at the right x, y and heading on storey 0 gets the call to move up one storey
    (+PITCH) at the third scan -- the evidence adds up over scans -- and the sums restart;
    the same cloud on storey 1 gets no call in 20 scans and its sum stays at 0."""
    truth, low, scans = scans_from_storey_one(building, 20, 4)

    wrong = make_test(building, map_storey_test_threshold=20.0)
    calls = []
    for s in scans[:3]:
        calls.append(wrong.observe(cloud_at(low), low[:3], s))
        assert 3.0 < at(wrong.last_llr, PITCH) < 12.0
    assert calls[:2] == [None, None]
    assert calls[2] == pytest.approx(PITCH, abs=0.05)
    assert wrong.sums == {} and wrong.moves == 1

    right = make_test(building, map_storey_test_threshold=20.0)
    llr = []
    for s in scans:
        assert right.observe(cloud_at(truth), truth[:3], s) is None
        llr.append(at(right.last_llr, 0.0))
    assert np.mean(llr) < -3.0                   # the scans speak for the tracked storey
    assert at(right.sums, 0.0) == 0.0 and right.moves == 0


def test_no_other_storey_or_no_cloud_near_the_estimate_means_no_test(building):
    t = make_test(building)
    truth = pose(-3.0, 1.0, 0.7, 0.4)
    scan = scan_at(building, truth[:3], 0.4, np.random.default_rng(2))
    outside = pose(20.0, 20.0, 0.7)          # no floor on this line: no other storey
    assert t.observe(cloud_at(outside), outside[:3], scan) is None and t.last_llr == {}
    far = cloud_at(truth)
    far[:, 0] += 3.0                         # the cloud is 3 m from the estimate
    assert t.observe(far, truth[:3], scan) is None and t.last_llr == {}
    assert t.observe(cloud_at(truth), truth[:3], scan) is None
    assert len(t.last_llr) == 1 and at(t.last_llr, PITCH) is not None
    t.reset()
    assert t.sums == {} and t.last_llr == {}


def test_the_filter_with_the_test_overrules_a_model_sure_of_the_wrong_storey(building):
    """The test_filter_storeys scenario (the MoG one storey too low at every scan): the
    hedge's injection alone follows the model; with the storey test the filter moves to
    the right storey and stays at the right x, y."""
    truth, z_off, est = storey_without_and_with(building, 'map_storey_test_beams', 512)
    assert abs(z_off - 0.7) < 0.3                          # the model's storey
    assert abs(est.position[2] - truth[2]) < 0.3           # the right one
    assert np.linalg.norm(est.position[:2] - truth[:2]) < 0.3


def test_the_sums_belong_to_storeys_and_restart_when_the_tracked_one_changes():
    """Three storeys, scans from the middle one. Tracked on storey 0, the sums for storeys 1
    and 2 are carried from scan to scan (S <- max(0, S + llr)); when the cloud reaches
    storey 1 by itself (no move of the test), every sum restarts: the evidence gathered for
    storey 1 against storey 0 says nothing about storey 2 against storey 1."""
    three = two_storeys(levels=3)
    truth, low, scans = scans_from_storey_one(three, 3, 5)
    t = make_test(three, map_storey_test_threshold=1e9)
    t.observe(cloud_at(low), low[:3], scans[0])
    first = dict(t.last_llr)
    t.observe(cloud_at(low), low[:3], scans[1])
    assert len(t.sums) == 2
    for z in (PITCH, 2 * PITCH):
        assert at(t.sums, z) == pytest.approx(max(0.0, max(0.0, at(first, z))
                                                  + at(t.last_llr, z)))
    assert at(t.sums, PITCH) > 6.0                 # two scans for storey 1
    t.observe(cloud_at(truth), truth[:3], scans[2])
    assert len(t.sums) == 2 and t.moves == 0
    for z in (0.0, 2 * PITCH):                     # restarted: this scan's ratio alone
        assert at(t.sums, z) == pytest.approx(max(0.0, at(t.last_llr, z)))
    assert at(t.sums, 2 * PITCH) < 1.0 and at(t.sums, 0.0) < 1.0


def map_filter(building, seed=7, **changes):
    from mesh_mcl_ros.filter import ParticleFilter
    from mesh_mcl_ros.filter.storeys import storey_hedge

    cfg = dataclasses.replace(FilterConfig(num_particles=200), **changes)
    r = np.random.default_rng(seed)
    return ParticleFilter(cfg, Config().motion, lambda n, g: np.repeat(pose(0, 0, 0.7)[None], n,
                                                                       axis=0), r,
                          map_model=BeamLikelihood(building, cfg, r),
                          storey_hedge=storey_hedge(building, Config(), cfg))


def test_a_move_shifts_each_particle_of_the_storey_by_its_own_lines_shift(building):
    """The tracked storey's particles go to the same height above the other storey's floor
    on their own line, keeping x, y, heading and weight; particles on the other storey and
    particles whose line has no such floor (outside the building) stay."""
    pf = map_filter(building)
    parts = np.array([pose(-3.0, 1.0, 0.7, 0.4), pose(-2.9, 1.1, 1.2, -0.3),
                      pose(1.0, -1.0, PITCH + 0.7, 2.0), pose(20.0, 20.0, 0.7, 1.0)])
    pf.particles = parts.copy()
    pf.weights = np.array([0.1, 0.2, 0.3, 0.4])
    assert pf.move_storey(0.7, PITCH) == 2
    expect = parts.copy()
    expect[:2, 2] += PITCH
    np.testing.assert_allclose(pf.particles, expect, atol=1e-5)
    np.testing.assert_array_equal(pf.weights, [0.1, 0.2, 0.3, 0.4])
    assert pf.move_storey(PITCH + 0.7, 2 * PITCH) == 0      # no storey 2 m above storey 1


def test_the_filter_runs_the_test_only_while_converged_and_on_a_mapped_step(building):
    from mesh_mcl_ros.filter.estimate import estimate_pose

    pf = map_filter(building)
    truth, low, (scan,) = scans_from_storey_one(building, 1, 2)
    pf.particles = cloud_at(low, n=200)
    pf.weights = np.full(200, 1 / 200)
    est = estimate_pose(pf.particles, pf.cfg, 200.0)
    assert est.converged
    pf.map_used = False                       # the map term was left out: no test step
    assert pf.test_storey(est, scan) is est and pf.storey_test.last_llr == {}
    pf.map_used = True
    pf.test_storey(est, scan)
    assert at(pf.storey_test.sums, PITCH) > 3.0
    lost = dataclasses.replace(est, converged=False)
    assert pf.test_storey(lost, scan) is lost and pf.storey_test.sums == {}


def test_band_and_config(building):
    parts = np.array([pose(0, 0, 0.7), pose(0, 0, 1.6), pose(0, 0, 3.7)])
    np.testing.assert_array_equal(storey_band(parts, 0.7, 1.0), [True, True, False])
    for bad in (dict(map_storey_test_beams=-1), dict(map_storey_test_poses=0),
                dict(map_storey_test_radius_m=0.0), dict(map_storey_test_threshold=0.0)):
        with pytest.raises(ConfigError, match='map_storey_test'):
            make_test(building, **bad)
    with pytest.raises(ConfigError, match='map_storey_test'):
        map_filter(building, map_storey_test_beams=-1)      # not silently off
    from mesh_mcl_ros.localizer import validate_config
    for key, value in (('filter.map_storey_test_beams', -1), ('filter.map_storey_test_poses', 0),
                       ('filter.map_storey_test_radius_m', 0.0),
                       ('filter.map_storey_test_threshold', -1.0)):
        cfg = Config()
        cfg.set(key, value)
        with pytest.raises(ConfigError, match=key):
            validate_config(cfg)
    hedge_only_for_the_test = map_filter(building, map_inject_storeys=0.0)
    assert hedge_only_for_the_test.storey_test is not None


def test_the_localizer_counts_and_logs_a_storey_move(building, caplog):
    """The same scenario through the online pipeline (mesh loaded, a source one storey too
    low, the robot standing still): the cloud ends on the right storey, and the move is
    counted and logged."""
    from mesh_mcl_ros import geometry
    from mesh_mcl_ros.localizer import Localizer
    from mesh_mcl_ros.model.mog import MoG

    truth = pose(-3.0, 1.0, PITCH + 0.7, 0.4)

    class OneStoreyLow:
        def predict(self, points):
            return MoG(np.array([truth[:3] - [0.0, 0.0, PITCH]]), np.array([[0.5, 0.5]]),
                       np.array([1.0]), 0.9, yaws=np.array([0.4]), yaw_sigma=np.radians(10.0),
                       groups=np.array([0]))

    def ground_floor(n, r):
        xy = np.column_stack([r.uniform(-4.5, 4.5, n), r.uniform(-2.5, 2.5, n)])
        return geometry.make_pose(np.column_stack([xy, np.full(n, 0.7)]),
                                  geometry.quat_from_yaw(r.uniform(-np.pi, np.pi, n)))

    cfg = Config()
    for key, value in (('filter.num_particles', 500), ('filter.dbscan_min_samples', 20),
                       ('node.update_min_d', 0.0), ('node.update_min_a', 0.0),
                       ('node.max_update_rate_hz', 0.0)):
        cfg.set(key, value)
    rng = np.random.default_rng(3)
    scans = [scan_at(building, truth[:3], 0.4, rng) for _ in range(15)]
    loc = Localizer(cfg, OneStoreyLow(), ground_floor, np.random.default_rng(7),
                    mesh_map=building)
    caplog.set_level('INFO')
    up = None
    for i, scan in enumerate(scans):
        loc.add_odometry(float(i), geometry.IDENTITY.copy())
        up = loc.process(float(i), scan) or up
    assert up is not None and abs(up.pose[2] - truth[2]) < 0.3
    assert loc.counters.storey_moves >= 1
    assert 'storey test at' in caplog.text
