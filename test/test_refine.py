"""Scan-to-mesh registration (refine.registration): offsets recovered, wrong rooms rejected,
clutter ignored, degenerate corridors reported in the covariance."""

from __future__ import annotations

import dataclasses

from meshes import corridor, l_room, scan_at
import numpy as np
import pytest
import trimesh

from mesh_mcl_ros import geometry
from mesh_mcl_ros.config import NoiseConfig, RefineConfig
from mesh_mcl_ros.errors import InputError
from mesh_mcl_ros.mesh.scene import MeshMap
from mesh_mcl_ros.refine import register

NO_NOISE = NoiseConfig(direction_sigma_deg=0.0, range_sigma_m=0.0, dropout_prob=0.0)
TRUTH = np.array([-3.0, 1.0, 0.7])
YAW = 0.4


@pytest.fixture(scope='module')
def room():
    return MeshMap.from_trimesh(l_room())


def pose(xyz, yaw) -> np.ndarray:
    return geometry.make_pose(np.asarray(xyz, float), geometry.quat_from_yaw(yaw))


def yaw_error_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(geometry.angle_between(a[3:], b[3:])))


def test_a_known_offset_is_recovered_to_a_centimetre(room, rng):
    scan = scan_at(room, TRUTH, YAW, rng, NO_NOISE)
    start = pose(TRUTH + [0.3 * np.cos(1.0), 0.3 * np.sin(1.0), 0.0], YAW + np.radians(5.0))
    reg = register(scan, start, room, RefineConfig())
    assert reg.accepted, reg.reason
    assert np.linalg.norm(reg.pose[:3] - TRUTH) < 0.01
    assert yaw_error_deg(reg.pose, pose(TRUTH, YAW)) < 0.1
    assert reg.inlier_fraction > 0.95 and reg.rmse_m < 0.01
    assert reg.step_m == pytest.approx(0.3, abs=0.02)
    assert len(reg.degenerate) == 0
    # the covariance is small and positive definite
    vals = np.linalg.eigvalsh(reg.covariance)
    assert vals.min() > 0 and np.sqrt(vals.max()) < 0.01


def test_with_sensor_noise_it_stays_within_two_centimetres(room, rng):
    scan = scan_at(room, TRUTH, YAW, rng)          # 2 cm range noise, 0.15 deg, 5 % dropout
    reg = register(scan, pose(TRUTH + [0.2, -0.2, 0.05], YAW - 0.05), room, RefineConfig())
    assert reg.accepted, reg.reason
    assert np.linalg.norm(reg.pose[:3] - TRUTH) < 0.02
    assert yaw_error_deg(reg.pose, pose(TRUTH, YAW)) < 0.2


def test_a_scan_from_the_wrong_room_is_rejected(room, rng):
    other = trimesh.creation.box(extents=(5.0, 12.0, 4.0))    # another room, another shape
    other.apply_translation((0, 0, 2.0))
    scan = scan_at(MeshMap.from_trimesh(other), [0.5, -2.0, 0.7], 0.0, rng, NO_NOISE)
    reg = register(scan, pose(TRUTH, YAW), room, RefineConfig())
    assert not reg.accepted
    assert reg.reason
    np.testing.assert_array_equal(reg.pose, pose(TRUTH, YAW))   # the estimate is kept


def test_clutter_over_thirty_percent_of_the_scan_moves_it_less_than_two_cm(room, rng):
    base = l_room()
    crates = []
    for cx, cy in ((-1.5, 2.0), (-4.0, -1.5), (-3.2, 2.3), (-1.0, 0.0), (-4.3, 0.8)):
        c = trimesh.creation.box(extents=(0.8, 0.8, 1.5))
        c.apply_translation((cx, cy, 0.75))
        crates.append(c)
    cluttered = MeshMap.from_trimesh(trimesh.util.concatenate([base, *crates]))
    scan = scan_at(cluttered, TRUTH, YAW, rng, NO_NOISE)
    # share of the scan on the clutter: points far from the map mesh at the true pose
    world = geometry.transform_points(pose(TRUTH, YAW), scan)
    share = float(np.mean(room.distance(world) > 0.05))
    assert share >= 0.3
    clean = register(scan_at(room, TRUTH, YAW, rng, NO_NOISE), pose(TRUTH + [0.2, 0.1, 0], YAW),
                     room, RefineConfig())
    reg = register(scan, pose(TRUTH + [0.2, 0.1, 0.0], YAW + 0.03), room,
                   dataclasses.replace(RefineConfig(), min_inlier_fraction=0.4))
    assert reg.accepted, reg.reason
    assert np.linalg.norm(reg.pose[:3] - clean.pose[:3]) < 0.02
    assert np.linalg.norm(reg.pose[:3] - TRUTH) < 0.02


def test_a_corridor_is_reported_unconstrained_along_its_axis(rng):
    hall = MeshMap.from_trimesh(corridor())
    truth = np.array([0.0, 0.2, 0.7])
    scan = scan_at(hall, truth, 0.1, rng, NO_NOISE)
    start = pose(truth + [0.5, 0.1, 0.0], 0.1)
    reg = register(scan, start, hall, RefineConfig())
    assert len(reg.degenerate) >= 1
    axis_sigma = np.sqrt(reg.covariance[0, 0])
    across_sigma = np.sqrt(reg.covariance[1, 1])
    assert axis_sigma > 1.0 and across_sigma < 0.05
    # across the corridor it is right; along it, it did not invent a position
    assert abs(reg.pose[1] - truth[1]) < 0.02
    assert abs(reg.pose[0] - start[0]) < 0.05


def test_too_few_points_is_an_input_error(room):
    with pytest.raises(InputError, match='at least 6'):
        register(np.zeros((3, 3)), pose(TRUTH, YAW), room, RefineConfig())


def test_recenter_moves_the_cluster_by_the_correction_only():
    from mesh_mcl_ros.refine import recenter

    est = pose([1.0, 2.0, 0.7], 0.3)
    reg = pose([1.2, 1.9, 0.7], 0.35)
    near = np.vstack([pose([1.0 + dx, 2.0, 0.7], 0.3 + dy)
                      for dx, dy in ((0.0, 0.0), (0.5, 0.02), (-0.4, -0.05))])
    far = pose([8.0, 2.0, 0.7], 1.0)[None]
    particles = np.vstack([near, far])
    assert recenter(particles, est, reg, radius_m=1.0) == 3
    np.testing.assert_allclose(particles[0], reg, atol=1e-12)       # the estimate -> registered
    for p, q in zip(particles[1:3], near[1:]):                     # a rigid motion of the rest
        assert np.linalg.norm(p[:3] - reg[:3]) == pytest.approx(np.linalg.norm(q[:3] - est[:3]))
        assert yaw_error_deg(p, reg) == pytest.approx(yaw_error_deg(q, est), abs=1e-9)
    np.testing.assert_array_equal(particles[3], far[0])
