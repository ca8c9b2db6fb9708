"""Heading search: wall histograms of meshes and scans, candidates, canonicalisation."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from mesh_mcl_ros.config import Config, HeadingConfig
from mesh_mcl_ros.geometry import quat_from_yaw
from mesh_mcl_ros.lidar import get_pattern, LidarSimulator
from mesh_mcl_ros.mesh.scene import MeshMap
from mesh_mcl_ros.walls import direction_histogram, mesh_wall_histogram, NUM_BINS
from mesh_mcl_ros.model.heading import (auto_candidate_count, canonicalize,
                                        heading_candidates, scan_wall_histogram,
                                        uniform_headings, wrap)


def room_with_pillar(yaw_deg: float) -> trimesh.Trimesh:
    """An 8 x 5 x 3 m room (inward walls as a box) with a 1 x 1 m pillar, rotated about z."""
    room = trimesh.creation.box(extents=(8.0, 5.0, 3.0))
    room.apply_translation((0, 0, 1.5))
    pillar = trimesh.creation.box(extents=(1.0, 1.0, 3.0))
    pillar.apply_translation((2.0, 1.0, 1.5))
    mesh = trimesh.util.concatenate([room, pillar])
    mesh.apply_transform(trimesh.transformations.rotation_matrix(np.radians(yaw_deg),
                                                                 (0, 0, 1)))
    return mesh


def hexagonal_hall(radius: float = 6.0) -> trimesh.Trimesh:
    """A hexagonal prism hall (walls every 60 degrees) with a box pillar off the centre."""
    hall = trimesh.creation.cylinder(radius=radius, height=3.0, sections=6)
    hall.apply_translation((0, 0, 1.5))
    pillar = trimesh.creation.box(extents=(0.8, 0.8, 3.0))
    pillar.apply_translation((2.0, -1.0, 1.5))
    return trimesh.util.concatenate([hall, pillar])


def scans_in(mesh: trimesh.Trimesh, positions: np.ndarray, yaws: np.ndarray,
             rng: np.random.Generator) -> np.ndarray:
    cfg = Config()
    sim = LidarSimulator(MeshMap.from_trimesh(mesh), get_pattern(cfg.sensor), cfg.noise)
    poses = np.concatenate([positions, quat_from_yaw(yaws)], axis=1)
    return sim.scan_batch(poses, rng, cfg.preprocess)


def test_mesh_histogram_peaks_at_the_wall_directions():
    h = mesh_wall_histogram(room_with_pillar(30.0).vertices, room_with_pillar(30.0).faces)
    assert h.shape == (NUM_BINS,) and h.sum() == pytest.approx(1.0)
    top = np.sort(np.argsort(-h)[:1])
    # the two wall directions (30 and 120 deg) hold the two highest, separated peaks
    peak_bins = [b for b in np.argsort(-h) if h[b] > 0.5 * h.max()]
    assert {int(round(b)) // 10 for b in peak_bins} <= {2, 3, 11, 12}
    assert min(abs(top[0] - 30), abs(top[0] - 120)) <= 2


def test_direction_histogram_ignores_floors_and_sign():
    up = np.tile([0.0, 0.0, 1.0], (50, 1))
    assert direction_histogram(up).sum() == 0.0
    a = direction_histogram(np.array([[1.0, 0.0, 0.0]]))
    b = direction_histogram(np.array([[-1.0, 0.0, 0.0]]))
    np.testing.assert_allclose(a, b, atol=1e-12)


@pytest.mark.parametrize('room_yaw', [0.0, 25.0])
def test_candidates_contain_the_true_heading(room_yaw, rng):
    mesh = room_with_pillar(room_yaw)
    hist = mesh_wall_histogram(mesh.vertices, mesh.faces)
    rot = trimesh.transformations.rotation_matrix(np.radians(room_yaw), (0, 0, 1))[:3, :3]
    local = np.stack([rng.uniform(-3.5, -0.5, 12), rng.uniform(-2.0, 2.0, 12),
                      np.full(12, 0.7)], axis=1)
    positions = local @ rot.T
    yaws = rng.uniform(-np.pi, np.pi, 12)
    scans = scans_in(mesh, positions, yaws, rng)
    hc = HeadingConfig()
    for scan, yaw in zip(scans, yaws):
        cand = heading_candidates(scan, hist, hc)
        assert len(cand) == 4
        err = np.degrees(np.abs(wrap(cand - yaw)).min())
        assert err < 2.0, err
        # the four candidates are the true heading's Manhattan ambiguity
        d = np.degrees(wrap(cand - cand[0])) % 90.0
        assert np.all(np.minimum(d, 90.0 - d) < 1.0)


def test_non_manhattan_hall_gets_more_candidates(rng):
    mesh = hexagonal_hall()
    hist = mesh_wall_histogram(mesh.vertices, mesh.faces)
    # hexagon walls every 60 deg plus the pillar's at 0 / 90: more than a Manhattan building
    count = auto_candidate_count(hist, 0.35)
    assert count >= 6
    positions = np.stack([rng.uniform(-2.5, 0.0, 8), rng.uniform(-0.5, 2.5, 8),
                          np.full(8, 0.7)], axis=1)
    yaws = rng.uniform(-np.pi, np.pi, 8)
    for scan, yaw in zip(scans_in(mesh, positions, yaws, rng), yaws):
        cand = heading_candidates(scan, hist, HeadingConfig())
        assert 2 <= len(cand) <= count
        assert np.degrees(np.abs(wrap(cand - yaw)).min()) < 3.0


def test_scan_without_walls_falls_back_to_uniform_headings(rng):
    floor = np.stack([rng.uniform(-5, 5, 2000), rng.uniform(-5, 5, 2000),
                      np.full(2000, -0.7)], axis=1)
    hist, count = scan_wall_histogram(floor)
    assert count == 0
    mesh = room_with_pillar(0.0)
    cand = heading_candidates(floor, mesh_wall_histogram(mesh.vertices, mesh.faces),
                              HeadingConfig(num_uniform=8))
    np.testing.assert_allclose(np.sort(cand), np.sort(uniform_headings(8)))
    uni = heading_candidates(floor, None, HeadingConfig(num_uniform=6))
    assert len(uni) == 6


def test_canonicalize_rotates_into_the_map_yaw(rng):
    world = rng.normal(size=(100, 3))
    yaw = 1.1
    c, s = np.cos(yaw), np.sin(yaw)
    r = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    sensor = world @ r       # world = R sensor  ->  sensor = R^T world
    out = canonicalize(sensor, np.array([yaw, 0.0]))
    assert out.shape == (2, 100, 3) and out.dtype == np.float32
    np.testing.assert_allclose(out[0], world, atol=1e-5)
    np.testing.assert_allclose(out[1], sensor, atol=1e-5)


def test_map_verification_picks_the_candidate_that_fits_the_mesh(rng):
    from mesh_mcl_ros.model.candidates import combine
    from mesh_mcl_ros.model.verify import verify

    mesh = room_with_pillar(0.0)
    mesh_map = MeshMap.from_trimesh(mesh)
    hist = mesh_wall_histogram(mesh.vertices, mesh.faces)
    hc = HeadingConfig()
    hits = 0
    for _ in range(6):
        pos = np.array([[rng.uniform(-3.5, -0.5), rng.uniform(-2.0, 2.0), 0.7]])
        yaw = rng.uniform(-np.pi, np.pi)
        scan = scans_in(mesh, pos, np.array([yaw]), rng)[0]
        cand = heading_candidates(scan, hist, hc)
        m = len(cand)
        # every candidate "predicts" the true position, a metre-scale error on top; the gate
        # cannot tell them apart (equal betas)
        means = np.repeat(pos[None], m, axis=0) + rng.normal(0, 0.3, (m, 1, 3)) * [1, 1, 0]
        mog = combine(means, np.full((m, 1, 2), 0.5), np.ones((m, 1)), np.full(m, 0.5),
                      cand, np.radians(10.0), True)
        checked = verify(mog, scan, mesh_map, hc)
        assert checked.weights.sum() == pytest.approx(1.0)
        best = int(np.argmax(checked.weights))
        hits += np.degrees(abs(float(wrap(checked.yaws[best] - yaw)))) < 3.0
        assert checked.map_estimate() is not None
    assert hits >= 5
    # without the map the MoG is unchanged
    assert verify(mog, scan, None, hc) is mog


def test_a_wing_at_30_degrees_is_found_in_both_parts(rng):
    """Walls not all at right angles: a room, and a smaller one turned by 30 deg beside it
    (its walls hold less area: the equalised histogram still finds them)."""
    main = room_with_pillar(0.0)
    wing = room_with_pillar(30.0)
    wing.apply_scale([0.6, 0.6, 1.0])
    wing.apply_translation((12.0, 0.0, 0.0))
    mesh = trimesh.util.concatenate([main, wing])
    hist = mesh_wall_histogram(mesh.vertices, mesh.faces)
    assert auto_candidate_count(hist, 0.35) >= 8
    centres = np.array([[-2.0, -1.0, 0.7], [12.0, -0.3, 0.7]])
    for centre in centres:
        positions = centre + np.stack([rng.uniform(-0.4, 0.4, 5), rng.uniform(-0.4, 0.4, 5),
                                       np.zeros(5)], axis=1)
        yaws = rng.uniform(-np.pi, np.pi, 5)
        for scan, yaw in zip(scans_in(mesh, positions, yaws, rng), yaws):
            cand = heading_candidates(scan, hist, HeadingConfig())
            assert np.degrees(np.abs(wrap(cand - yaw)).min()) < 3.0
