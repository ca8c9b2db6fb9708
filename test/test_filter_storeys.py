"""Map mode hedges the model's storey (filter.storeys: filter.map_inject_storeys,
filter.map_storey_weight)."""

from __future__ import annotations

import dataclasses

from meshes import follow_a_model_one_storey_too_low, PITCH, pose, two_storeys
import numpy as np
import pytest

from mesh_mcl_ros.config import Config, FilterConfig
from mesh_mcl_ros.errors import ConfigError
from mesh_mcl_ros.filter import ParticleFilter
from mesh_mcl_ros.filter.storeys import storey_hedge, StoreyHedge
from mesh_mcl_ros.geometry import quat_from_yaw
from mesh_mcl_ros.mesh.floors import floors_on_lines
from mesh_mcl_ros.mesh.scene import MeshMap
from mesh_mcl_ros.model.mog import MoG


@pytest.fixture(scope='module')
def building() -> MeshMap:
    return two_storeys()


def test_floors_on_lines_lists_the_standable_floors_of_each_line(building):
    line, z = floors_on_lines(building, np.array([[1.0, 1.0], [20.0, 0.0], [-2.0, -1.0]]),
                              Config().floors)
    # line 0: both storeys (the roof has nothing above it); line 1 is outside; line 2 runs
    # through storey 0's pillar, so only storey 1 is standable there
    assert line.tolist() == [0, 0, 2]
    np.testing.assert_allclose(z, [0.0, PITCH, PITCH], atol=1e-6)


def test_hedge_moves_a_pose_to_the_other_storey_at_the_same_height(building, rng):
    hedge = StoreyHedge(building, Config().floors, height_m=0.7)
    poses = np.array([pose(1.0, 1.0, 0.75, 0.3), pose(1.0, 1.0, PITCH + 0.6),
                      pose(20.0, 0.0, 0.7)])
    moved, flag = hedge.move(poses, rng)
    assert flag.tolist() == [True, True, False]
    np.testing.assert_allclose(moved[:, 2], [PITCH + 0.75, 0.6, 0.7])
    np.testing.assert_array_equal(moved[:, :2], poses[:, :2])
    np.testing.assert_array_equal(moved[:, 3:], poses[:, 3:])   # heading kept


def test_injection_adds_the_configured_share_on_other_storeys(building, rng):
    cfg = FilterConfig(num_particles=1000, map_inject_k=200, map_inject_sigma_xy_m=0.0,
                       map_inject_storeys=0.25)
    sampler = lambda n, r: np.tile(pose(0.0, 0.0, 0.7), (n, 1))  # noqa: E731
    pf = ParticleFilter(cfg, Config().motion, sampler, rng, map_model=object(),
                        storey_hedge=storey_hedge(building, Config(), cfg))
    mog = MoG(np.array([[1.0, 1.0, 0.7]]), np.array([[0.5, 0.5]]), np.array([1.0]), 0.9,
              yaws=np.array([0.2]), yaw_sigma=0.1, groups=np.array([0]))
    idx = pf.inject(mog)
    z = pf.particles[idx, 2]
    # the model's 200 poses as without the hedge, and a quarter as many more upstairs
    assert len(idx) == 250 and int(np.sum(np.isclose(z, PITCH + 0.7))) == 50
    assert int(np.sum(np.isclose(z, 0.7))) == 200
    off = dataclasses.replace(cfg, map_inject_storeys=0.0, map_storey_test_beams=0)
    assert storey_hedge(building, Config(), off) is None
    assert storey_hedge(building, Config(), dataclasses.replace(off, map_storey_weight=0.3))
    assert storey_hedge(building, Config(), dataclasses.replace(off, map_storey_test_beams=8))
    with pytest.raises(ConfigError, match='map_inject_storeys'):
        ParticleFilter(dataclasses.replace(cfg, map_inject_storeys=1.5), Config().motion,
                       sampler, rng)


def test_a_model_sure_of_the_wrong_storey_is_overruled_only_with_the_widened_weights(building):
    """The MoG puts the robot at the right x, y and heading but one storey too low at every
    scan; the map tells the storeys apart by their pillars. Map mode without the hedge
    follows the model to the wrong storey, and so does the injection alone (the default:
    the MoG term outweighs the map for the other storey); with map_storey_weight the
    filter finds the right one. (The storey test, off here, overrules it too:
    test_filter_storey_test.)"""
    z = {}
    for inject, weight in ((0.0, 0.0), (0.5, 0.0), (0.5, 0.5)):
        cfg = FilterConfig(num_particles=500, dbscan_min_samples=20, map_storey_test_beams=0,
                           map_inject_storeys=inject, map_storey_weight=weight)
        truth, est = follow_a_model_one_storey_too_low(building, cfg)
        z[inject, weight] = float(est.position[2])
        if weight:
            assert np.linalg.norm(est.position[:2] - truth[:2]) < 0.3
    assert abs(z[0.0, 0.0] - 0.7) < 0.3            # the model's storey
    assert abs(z[0.5, 0.0] - 0.7) < 0.3            # still: injection alone is not enough
    assert abs(z[0.5, 0.5] - truth[2]) < 0.3       # the right one


def test_widened_mog_keeps_x_y_and_heading_and_spreads_the_storey(building):
    hedge = StoreyHedge(building, Config().floors, height_m=0.7)
    mog = MoG(np.array([[1.0, 1.0, 0.7], [20.0, 0.0, 0.7]]), np.array([[0.5, 0.3]] * 2),
              np.array([0.8, 0.2]), 0.9, yaws=np.array([0.2, 1.0]), yaw_sigma=0.1,
              groups=np.array([0, 1]))
    wide = hedge.widen(mog, 0.5)
    np.testing.assert_allclose(wide.means, [[1.0, 1.0, 0.7], [1.0, 1.0, PITCH + 0.7],
                                            [20.0, 0.0, 0.7]])
    np.testing.assert_allclose(wide.weights, [0.4, 0.4, 0.2])   # outside: no other storey
    assert wide.yaws.tolist() == [0.2, 0.2, 1.0] and wide.groups.tolist() == [0, 0, 1]
    assert wide.beta == mog.beta and hedge.widen(mog, 0.0) is mog
    up = pose(1.0, 1.0, PITCH + 0.7, 0.2)[None]
    assert wide.log_likelihood(up[:, :3], np.array([0.2]))[0] > \
        mog.log_likelihood(up[:, :3], np.array([0.2]))[0] + 10.0


def test_a_single_storey_building_filters_exactly_as_without_the_hedge():
    one = two_storeys(levels=1)
    cfg = FilterConfig(num_particles=300, map_inject_k=60)
    mog = MoG(np.array([[1.0, 1.0, 0.7], [-3.0, 0.5, 0.7]]), np.array([[0.5, 0.5]] * 2),
              np.array([0.7, 0.3]), 0.9, yaws=np.array([0.2, 1.0]), yaw_sigma=0.1,
              groups=np.array([0, 1]))
    sampler = lambda n, r: np.column_stack(  # noqa: E731
        [r.uniform(-4, 4, (n, 2)), np.full(n, 0.7), quat_from_yaw(r.uniform(-3, 3, n))])
    runs = []
    for hedge in (storey_hedge(one, Config(), cfg), None):
        r = np.random.default_rng(9)
        pf = ParticleFilter(cfg, Config().motion, sampler, r, map_model=object(),
                            storey_hedge=hedge)
        runs.append((pf.inject(mog), pf.particles.copy(), r.random()))
    assert runs[0][0].tolist() == runs[1][0].tolist() and len(runs[0][0]) == 60
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    assert runs[0][2] == runs[1][2]    # the same random stream afterwards
