"""Map mode reads the beams that tell the cloud's modes apart (filter.beam_focus,
filter.map_focus_*)."""

from __future__ import annotations

import dataclasses

from meshes import PITCH, pose, scan_at, storey_without_and_with, two_storeys
import numpy as np
import pytest
import trimesh

from mesh_mcl_ros.config import FilterConfig
from mesh_mcl_ros.errors import ConfigError
from mesh_mcl_ros.filter.beam_focus import distinct_modes, separating_beams
from mesh_mcl_ros.filter.map_likelihood import BeamLikelihood
from mesh_mcl_ros.mesh.scene import MeshMap


@pytest.fixture(scope='module')
def building() -> MeshMap:
    return two_storeys()


def test_distinct_modes_take_the_best_particles_a_separation_apart():
    positions = np.array([[0, 0, 0], [0.5, 0, 0], [3, 0, 0], [0, 0, 3], [3.2, 0, 0],
                          [9, 9, 9]], float)
    log_w = np.array([5.0, 4.0, 3.0, 2.0, 1.0, -np.inf])
    assert distinct_modes(positions, log_w, 3, 1.0).tolist() == [0, 2, 3]
    assert distinct_modes(positions, log_w, 10, 1.0).tolist() == [0, 2, 3]  # no -inf one
    assert distinct_modes(positions, log_w, 10, 0.1).tolist() == [0, 1, 2, 3, 4]


def test_separating_beams_are_those_whose_ranges_differ_between_the_modes(rng):
    """A 10 x 10 x 3 m box, modes at x = -2 and x = 2: along +-x their ranges are 3 and 7 m,
    along +-y and +-z the same. Turned by 180 deg, the second mode sees along each beam what
    the first does: nothing separates them."""
    box = trimesh.creation.box(extents=(10.0, 10.0, 3.0))
    box.apply_translation((0, 0, 1.5))
    room = MeshMap.from_trimesh(box)
    dirs = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
                    float)
    sigma = np.full(6, 0.3)
    modes = np.array([pose(-2.0, 0.0, 1.5), pose(2.0, 0.0, 1.5)])
    picked = separating_beams(room, modes, dirs, sigma, 20.0, 2.0, 4, rng)
    assert sorted(picked.tolist()) == [0, 1]
    assert separating_beams(room, modes, dirs, sigma, 20.0, 2.0, 1, rng).tolist()[0] in (0, 1)
    turned = np.array([pose(-2.0, 0.0, 1.5), pose(2.0, 0.0, 1.5, np.pi)])
    assert separating_beams(room, turned, dirs, sigma, 20.0, 2.0, 4, rng).size == 0
    # three modes: +-x separate all three pairs, +-y the two pairs with the third (at y = 3:
    # 2 and 8 m against 5 m), +-z none
    three = np.array([pose(-2.0, 0.0, 1.5), pose(2.0, 0.0, 1.5), pose(0.0, 3.0, 1.5)])
    assert sorted(separating_beams(room, three, dirs, sigma, 20.0, 2.0, 2, rng)) == [0, 1]
    assert sorted(separating_beams(room, three, dirs, sigma, 20.0, 2.0, 6, rng)) == [0, 1, 2, 3]


def test_focus_widens_the_gap_between_the_storeys_at_the_true_x_y(building):
    """At the true x, y and heading on both storeys (the hedge's two modes) the focus beams
    are the ones that see a pillar: the true storey's lead grows many times over."""
    truth = pose(-3.0, 1.0, PITCH + 0.7, 0.4)
    wrong = truth.copy()
    wrong[2] -= PITCH
    particles = np.array([truth, wrong])
    rng = np.random.default_rng(5)
    gaps = {}
    for focus in (0, 64):
        cfg = FilterConfig(map_focus_beams=focus)
        lik = BeamLikelihood(building, cfg, np.random.default_rng(9))
        g = []
        for _ in range(10):
            scan = scan_at(building, truth[:3], 0.4, rng)
            ll = lik.log_likelihood(particles, scan, log_prior=np.zeros(2))
            g.append(ll[0] - ll[1])
        gaps[focus] = float(np.mean(g))
        assert lik.last_focus == (focus if focus else 0)
    assert gaps[0] > 0
    assert gaps[64] > 4 * gaps[0]
    # no prior, no focus: the likelihood of the random beams alone
    assert BeamLikelihood(building, FilterConfig(map_focus_beams=64), rng).log_likelihood(
        particles, scan_at(building, truth[:3], 0.4, rng)).shape == (2,)


def test_focus_is_off_with_a_single_mode_and_leaves_the_random_stream_alone(building):
    """One mode (every particle within map_focus_sep_m): no focus beam; and with focus off
    the filter draws exactly the random numbers it drew before the focus existed."""
    truth = pose(-3.0, 1.0, 0.7, 0.4)
    scan = scan_at(building, truth[:3], 0.4, np.random.default_rng(1))
    cloud = np.repeat(truth[None], 50, axis=0)
    cloud[:, :2] += np.random.default_rng(2).normal(0.0, 0.1, (50, 2))
    lik = BeamLikelihood(building, FilterConfig(map_focus_beams=64), np.random.default_rng(3))
    lik.log_likelihood(cloud, scan, log_prior=np.zeros(50))
    assert lik.last_focus == 0
    a = BeamLikelihood(building, FilterConfig(), np.random.default_rng(4))
    b = BeamLikelihood(building, FilterConfig(), np.random.default_rng(4))
    np.testing.assert_array_equal(a.log_likelihood(cloud, scan, log_prior=np.zeros(50)),
                                  b.log_likelihood(cloud, scan))
    ref = np.random.default_rng(4)
    usable = np.flatnonzero(np.linalg.norm(scan, axis=1) <= FilterConfig().map_max_range_m)
    ref.choice(usable, FilterConfig().map_beams, replace=False)
    assert a.rng.random() == ref.random()
    with pytest.raises(ConfigError, match='map_focus'):
        BeamLikelihood(building, FilterConfig(map_focus_modes=1), ref)


def test_focus_overrules_a_model_sure_of_the_wrong_storey(building):
    """The test_filter_storeys scenario: the MoG puts the robot one storey too low at every
    scan. With the storey hedge's injection alone the filter follows the model; with the
    focus beams as well it finds the right storey."""
    truth, z_off, est = storey_without_and_with(building, 'map_focus_beams', 64,
                                                map_storey_test_beams=0)
    assert abs(z_off - 0.7) < 0.3                          # the model's storey
    assert abs(est.position[2] - truth[2]) < 0.3           # the right one
    assert np.linalg.norm(est.position[:2] - truth[:2]) < 0.3


def test_config_rejects_bad_focus_settings(building, rng):
    for bad in (dict(map_focus_beams=-1), dict(map_focus_candidates=0),
                dict(map_focus_sep_m=-1.0), dict(map_focus_min_sigmas=0.0)):
        with pytest.raises(ConfigError, match='map_focus'):
            BeamLikelihood(building, dataclasses.replace(FilterConfig(), **bad), rng)
