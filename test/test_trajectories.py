"""Walks through buildings (never through walls, through doors and up stairs), odometry drift,
TUM files."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from scipy.spatial import cKDTree

from mesh_mcl_ros.config import Config
from mesh_mcl_ros.errors import InputError
from mesh_mcl_ros.geometry import make_pose, quat_from_yaw, relative, yaw_of
from mesh_mcl_ros.mesh import Building
from mesh_mcl_ros.trajectories import (
    generate_walk, NavGraph, odometry_with_drift, read_tum, segments_blocked, Trajectory,
    write_tum)
from mesh_mcl_ros.worlds.elements import Plan, STOREY_PITCH_M
from mesh_mcl_ros.worlds.layouts import _shell

from test_worlds import world_building, world_graph

HEIGHT = 0.7
RATE = 10.0


@functools.lru_cache(maxsize=None)
def apartment_walk(seed: int = 0, duration: float = 300.0) -> Trajectory:
    return generate_walk(world_building('apartment'), duration, RATE,
                         np.random.default_rng(seed), height_m=HEIGHT,
                         graph=world_graph('apartment'))


def _two_rooms(closed_door: bool) -> Building:
    """8 m x 4 m, one storey, a wall across x = 4 with a door; optionally a 4 cm panel in it."""
    plan = Plan('two-rooms', storeys=1)
    _shell(plan, (0.0, 0.0, 8.0, 4.0), {})
    plan.wall((4.0, 0.0), (4.0, 4.0), 0, doors=[2.0])
    if closed_door:
        plan.builder.box('door', (3.98, 1.55, -0.01), (4.02, 2.45, 2.09))
    return Building.from_mesh(plan.build(), Config())


# ---------------------------------------------------------------------- navigation graph
def test_graph_connects_rooms_only_through_the_door():
    g = NavGraph(_two_rooms(closed_door=False))
    left = g.main[g.points[g.main, 0] < 3.5]
    right = g.main[g.points[g.main, 0] > 4.5]
    assert len(left) > 500 and len(right) > 500
    _, (path,) = g.path(int(left[0]), np.array([right[-1]]))
    crossing = g.points[path][np.abs(g.points[path, 0] - 4.0) < 0.2]
    assert len(crossing) and np.all(np.abs(crossing[:, 1] - 2.0) < 0.45)   # in the gap
    i, j = g.graph.nonzero()
    assert not segments_blocked(g.mesh_map, g.points[i], g.points[j], heights=(0.5,)).any()


def test_a_thin_closed_door_cuts_the_graph():
    """No floor column falls inside a 4 cm panel: only the ray checks cut those edges."""
    g = NavGraph(_two_rooms(closed_door=True))
    x = g.points[g.main, 0]
    assert x.max() < 4.0 or x.min() > 4.0


# ---------------------------------------------------------------------- walks
def test_walk_never_crosses_geometry():
    traj = apartment_walk()
    floor = traj.positions - np.array([0.0, 0.0, HEIGHT])
    b = world_building('apartment')
    hit = segments_blocked(b.mesh_map, floor[:-1], floor[1:], heights=(0.3, 0.5, 1.5))
    assert not hit.any(), f'{hit.sum()} segments cross the mesh'


def test_walk_stays_on_the_floor():
    traj = apartment_walk()
    floor = traj.positions - np.array([0.0, 0.0, HEIGHT])
    pts = world_building('apartment').floor_points
    d, _ = cKDTree(pts * [1, 1, 0.5]).query(floor * [1, 1, 0.5])
    assert d.max() < 0.1


def test_walk_speed_heading_and_stamps():
    traj = apartment_walk()
    assert len(traj) == int(300 * RATE) + 1
    np.testing.assert_allclose(np.diff(traj.stamps), 1.0 / RATE, atol=1e-9)
    step = np.diff(traj.positions, axis=0)
    speed = np.linalg.norm(step, axis=1) * RATE
    inner = speed[int(RATE):-int(RATE)]                 # except the first and last second
    assert inner.min() >= 0.3 * 0.97 and inner.max() <= 1.0 * 1.001
    assert np.ptp(speed) > 0.2                           # speeds vary between legs
    motion = np.arctan2(step[:, 1], step[:, 0])
    yaw = yaw_of(traj.poses[:-1, 3:7])
    err = np.abs(np.angle(np.exp(1j * (yaw - motion))))
    assert np.median(err) < np.radians(5) and np.percentile(err, 95) < np.radians(30)
    rate = np.abs(np.diff(np.unwrap(yaw_of(traj.poses[:, 3:7])))) * RATE
    assert rate.max() < 4.0                              # rad/s: no jumps


def test_apartment_walk_visits_both_storeys_through_the_stairs():
    z = apartment_walk().positions[:, 2] - HEIGHT
    assert np.any(np.abs(z) < 0.01) and np.any(np.abs(z - STOREY_PITCH_M) < 0.01)
    # climbs and descends the stair (slope 31 deg), never jumps: < 1 m/s * sin(35 deg) / RATE
    assert np.abs(np.diff(z)).max() < np.sin(np.radians(35)) / RATE
    assert np.count_nonzero((z > 0.2) & (z < STOREY_PITCH_M - 0.2)) > 20


def test_walk_is_reproducible_and_seed_dependent():
    b, g = world_building('hall'), world_graph('hall')
    a = generate_walk(b, 30.0, 5.0, np.random.default_rng(3), graph=g)
    c = generate_walk(b, 30.0, 5.0, np.random.default_rng(3), graph=g)
    d = generate_walk(b, 30.0, 5.0, np.random.default_rng(4), graph=g)
    np.testing.assert_array_equal(a.poses, c.poses)
    assert not np.allclose(a.poses, d.poses)
    # default height: the pose sampler's mounting height
    floor_z = world_building('hall').floor_heights()[0]
    np.testing.assert_allclose(a.positions[:, 2], floor_z + Config().poses.height_mean_m,
                               atol=1e-3)


def test_walk_rejects_bad_arguments():
    b = world_building('hall')
    with pytest.raises(InputError):
        generate_walk(b, 0.0, 10.0, np.random.default_rng(0), graph=world_graph('hall'))
    with pytest.raises(InputError):
        generate_walk(b, 10.0, 10.0, np.random.default_rng(0), speed_range=(1.0, 0.5),
                      graph=world_graph('hall'))


# ---------------------------------------------------------------------- odometry
def _straight(n: int, step: float) -> Trajectory:
    x = np.arange(n) * step
    pos = np.column_stack([x + 2.0, np.full(n, 1.0), np.full(n, 0.7)])
    return Trajectory(np.arange(n) * 0.1, make_pose(pos, quat_from_yaw(np.full(n, 0.3))))


def test_odometry_without_drift_is_the_relative_motion():
    traj = apartment_walk(duration=60.0)
    odom = odometry_with_drift(traj, np.random.default_rng(0), 0.0, 0.0)
    np.testing.assert_allclose(odom.poses[0], [0, 0, 0, 0, 0, 0, 1], atol=1e-12)
    expected = relative(traj.poses[0], traj.poses)
    np.testing.assert_allclose(odom.poses[:, :3], expected[:, :3], atol=1e-9)
    same = np.abs(np.sum(odom.poses[:, 3:] * expected[:, 3:], axis=1))
    np.testing.assert_allclose(same, 1.0, atol=1e-9)
    np.testing.assert_array_equal(odom.stamps, traj.stamps)


def test_odometry_drift_follows_its_parameters():
    """After D metres, the per-axis position error has std trans_drift * sqrt(D) and the yaw
    error std yaw_drift * sqrt(D), whatever the step length."""
    rng = np.random.default_rng(11)
    n_runs, distance = 300, 50.0
    for steps in (50, 200):
        traj = _straight(steps + 1, distance / steps)
        ends = np.array([odometry_with_drift(traj, rng, 0.05, 0.0).poses[-1, :3]
                         for _ in range(n_runs)])
        err = ends - relative(traj.poses[0], traj.poses[-1])[:3]   # odom axes = body axes
        np.testing.assert_allclose(err.std(axis=0), 0.05 * np.sqrt(distance), rtol=0.15)
        assert np.all(np.abs(err.mean(axis=0)) < 4 * 0.05 * np.sqrt(distance / n_runs))
        yaw = np.array([yaw_of(odometry_with_drift(traj, rng, 0.0, 0.01).poses[-1, 3:7])
                        for _ in range(n_runs)])
        assert yaw.std() == pytest.approx(0.01 * np.sqrt(distance), rel=0.15)


def test_standing_still_does_not_drift():
    traj = _straight(50, 0.0)
    odom = odometry_with_drift(traj, np.random.default_rng(0), 0.1, 0.1)
    np.testing.assert_allclose(odom.poses, np.tile([0, 0, 0, 0, 0, 0, 1.0], (50, 1)),
                               atol=1e-12)


# ---------------------------------------------------------------------- TUM files
def test_tum_round_trip_is_exact(tmp_path, rng):
    n = 200
    quat = quat_from_yaw(rng.uniform(-3, 3, n), rng.normal(size=n))
    poses = make_pose(rng.normal(size=(n, 3)) * 1e3, quat)
    traj = Trajectory(1.7e9 + np.cumsum(rng.uniform(0, 0.1, n)), poses)
    write_tum(tmp_path / 'x' / 'traj.txt', traj)
    back = read_tum(tmp_path / 'x' / 'traj.txt')
    np.testing.assert_array_equal(back.stamps, traj.stamps)
    np.testing.assert_array_equal(back.poses, traj.poses)
    line = (tmp_path / 'x' / 'traj.txt').read_text().splitlines()[1]
    assert len(line.split()) == 8


def test_read_tum_reports_the_bad_line(tmp_path):
    path = tmp_path / 't.txt'
    path.write_text('# t x y z qx qy qz qw\n0 1 2 3 0 0 0 1\n\n1 2 3 0 0 0 1\n')
    with pytest.raises(InputError, match=r't.txt:4'):
        read_tum(path)
    with pytest.raises(InputError, match='does not exist'):
        read_tum(tmp_path / 'missing.txt')


def test_trajectory_checks_shapes():
    with pytest.raises(InputError):
        Trajectory(np.zeros(3), np.zeros((2, 7)))
    with pytest.raises(InputError):
        Trajectory(np.zeros(2), np.full((2, 7), np.nan))


def test_door_frame_is_not_cut_even_at_one_hertz():
    """A 1 Hz walk through the stairwell's doors and stairs: chords between poses still stay
    clear of the geometry (smoothing keeps the robot centred in openings)."""
    b = world_building('stairwell')
    traj = generate_walk(b, 240.0, 1.0, np.random.default_rng(5), height_m=HEIGHT,
                         graph=world_graph('stairwell'))
    floor = traj.positions - np.array([0.0, 0.0, HEIGHT])
    assert not segments_blocked(b.mesh_map, floor[:-1], floor[1:], heights=(0.5,)).any()
