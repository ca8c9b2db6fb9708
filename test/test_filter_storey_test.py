"""The sequential storey test (filter.storey_test): evidence against the tracked storey adds
up and moves the cloud; evidence for it does not; off, the filter is unchanged."""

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


def cloud_at(p, n=60, seed=1):
    rng = np.random.default_rng(seed)
    out = np.repeat(p[None], n, axis=0)
    out[:, :2] += rng.normal(0.0, 0.1, (n, 2))
    return out


def test_a_cloud_one_storey_too_low_is_sent_up_and_a_right_one_stays(building):
    """Scans from storey 1 (each leads storey 1 by 6-9 nat here): with a threshold of 20 a
    cloud at the right x, y and heading on storey 0 gets the call to move up one storey
    (+PITCH) at the third scan -- the evidence adds up over scans -- and the sums restart;
    the same cloud on storey 1 gets no call in 20 scans and its sum stays at 0."""
    truth = pose(-3.0, 1.0, PITCH + 0.7, 0.4)
    low = truth.copy()
    low[2] -= PITCH
    rng = np.random.default_rng(4)
    scans = [scan_at(building, truth[:3], 0.4, rng) for _ in range(20)]

    wrong = make_test(building, map_storey_test_threshold=20.0)
    calls = []
    for s in scans[:3]:
        calls.append(wrong.observe(cloud_at(low), low[:3], s))
        assert 3.0 < wrong.last_llr[round(PITCH, 1)] < 12.0
    assert calls[:2] == [None, None]
    assert calls[2] == pytest.approx(PITCH, abs=0.05)
    assert wrong.sums == {} and wrong.moves == 1

    right = make_test(building, map_storey_test_threshold=20.0)
    llr = []
    for s in scans:
        assert right.observe(cloud_at(truth), truth[:3], s) is None
        llr.append(right.last_llr[round(-PITCH, 1)])
    assert np.mean(llr) < -3.0                   # the scans speak for the tracked storey
    assert right.sums[round(-PITCH, 1)] == 0.0 and right.moves == 0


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
    assert set(t.last_llr) == {round(PITCH, 1)}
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


def test_band_and_config(building):
    parts = np.array([pose(0, 0, 0.7), pose(0, 0, 1.6), pose(0, 0, 3.7)])
    np.testing.assert_array_equal(storey_band(parts, 0.7, 1.0), [True, True, False])
    for bad in (dict(map_storey_test_beams=-1), dict(map_storey_test_poses=0),
                dict(map_storey_test_radius_m=0.0), dict(map_storey_test_threshold=0.0)):
        with pytest.raises(ConfigError, match='map_storey_test'):
            make_test(building, **bad)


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
