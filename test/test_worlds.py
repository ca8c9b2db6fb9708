"""Procedural worlds: volumes, storeys, reachability through stairs, real geometry, seeds."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import trimesh

from mesh_mcl_ros.config import Config
from mesh_mcl_ros.errors import MeshLoadError
from mesh_mcl_ros.mesh import Building
from mesh_mcl_ros.trajectories import NavGraph
from mesh_mcl_ros.worlds import (
    as_built, build_world, LAYOUT_KEY, load_building_mesh, PARTS_KEY, WorldError, WORLDS)
from mesh_mcl_ros.worlds.elements import (
    CLEAR_HEIGHT_M, DOOR_WIDTH_M, STAIR_RISERS, STOREY_PITCH_M)

NAMES = list(WORLDS)


# Process-wide caches (shared with the other world / trajectory test modules): each world is
# built, floored and graphed once per test session.
@functools.lru_cache(maxsize=None)
def world_mesh(name: str, level: str = 'none', seed: int = 0) -> trimesh.Trimesh:
    mesh = build_world(name, seed)
    return mesh if level == 'none' else as_built(mesh, level, seed + 1)


@functools.lru_cache(maxsize=None)
def world_building(name: str, level: str = 'none') -> Building:
    return Building.from_mesh(world_mesh(name, level), Config())


@functools.lru_cache(maxsize=None)
def world_graph(name: str, level: str = 'none') -> NavGraph:
    return NavGraph(world_building(name, level))


def part_boxes(mesh: trimesh.Trimesh, kinds: tuple[str, ...]) -> list[tuple]:
    """(kind, part, lo (3,), hi (3,)) of every box of the parts of ``kinds`` (12 faces each)."""
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    out = []
    for part in mesh.metadata[PARTS_KEY]:
        if part['kind'] not in kinds:
            continue
        a, b = part['faces']
        for k in range(a, b, 12):
            corners = v[f[k:k + 12].ravel()]
            out.append((part['kind'], part, corners.min(axis=0), corners.max(axis=0)))
    return out


@pytest.mark.parametrize('name', NAMES)
def test_volume_within_15_percent_of_the_paper_dataset(name):
    target = WORLDS[name].target_volume_m3
    volume = world_building(name).volume_m3
    assert abs(volume / target - 1.0) <= 0.15, f'{name}: V = {volume} m^3, target {target}'


@pytest.mark.parametrize('name', NAMES)
def test_storeys_and_ceiling_heights(name):
    b = world_building(name)
    heights = b.floor_heights()
    assert len(heights) == WORLDS[name].storeys
    np.testing.assert_allclose(heights, STOREY_PITCH_M * np.arange(len(heights)), atol=0.01)
    on_storey = np.abs(b.floor_points[:, 2][:, None] - heights[None]).min(axis=1) < 0.01
    clearance = np.median(b.clearance[on_storey])
    assert 2.6 <= clearance <= 3.0
    assert clearance == pytest.approx(CLEAR_HEIGHT_M, abs=0.01)


@pytest.mark.parametrize('name', NAMES)
def test_every_storey_reachable_through_the_stairs(name):
    """The largest connected component of the navigation graph spans every storey and holds
    most of each storey's floor."""
    b, g = world_building(name), world_graph(name)
    z_main = g.points[g.main, 2]
    for h in b.floor_heights():
        in_main = np.count_nonzero(np.abs(z_main - h) < 0.01)
        total = np.count_nonzero(np.abs(b.floor_points[:, 2] - h) < 0.01)
        assert in_main > 0.5 * total, f'{name}: storey z={h:.2f}: {in_main}/{total} reachable'


@pytest.mark.parametrize('name', NAMES)
def test_geometry_is_real_and_modest(name):
    mesh = world_mesh(name)
    assert 200 < len(mesh.faces) < 20_000
    assert mesh.area_faces.min() > 1e-4                    # no degenerate triangles
    # every box is closed with outward normals: its faces point away from its centre
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    centres = v[f].mean(axis=1)
    box_centre = np.repeat(v.reshape(-1, 8, 3).mean(axis=1), 12, axis=0)
    outward = np.einsum('ij,ij->i', mesh.face_normals, centres - box_centre)
    assert (outward > 0).all()


@pytest.mark.parametrize('name', NAMES)
def test_no_floor_point_inside_walls_pillars_or_stairs(name):
    b = world_building(name)
    order = np.argsort(b.floor_points[:, 0])
    p = b.floor_points[order]
    solids = ('wall', 'partition', 'pillar', 'niche', 'stair', 'shaft', 'balustrade')
    for kind, _, lo, hi in part_boxes(world_mesh(name), solids):
        a, c = np.searchsorted(p[:, 0], [lo[0], hi[0]])       # points within the x range
        q = p[a:c]
        inside = (q[:, 0] > lo[0] + 1e-6) & (q[:, 0] < hi[0] - 1e-6) \
            & (q[:, 1] > lo[1] + 1e-6) & (q[:, 1] < hi[1] - 1e-6) \
            & (q[:, 2] >= lo[2] - 1e-6) & (q[:, 2] < hi[2] - 1e-3)
        assert not inside.any(), f'{name}: floor point inside a {kind} box {lo}..{hi}'


@pytest.mark.parametrize('name', NAMES)
def test_doors_are_standard_openings_with_floor(name):
    mesh, b = world_mesh(name), world_building(name)
    doors = mesh.metadata[LAYOUT_KEY]['doors']
    assert doors
    p = b.floor_points
    for d in doors:
        x0, y0, x1, y1 = d['gap']
        width = (x1 - x0) if d['axis'] == 'x' else (y1 - y0)
        assert width == pytest.approx(DOOR_WIDTH_M)
        z = d['level'] * STOREY_PITCH_M
        inside = (p[:, 0] > x0) & (p[:, 0] < x1) & (p[:, 1] > y0) & (p[:, 1] < y1) \
            & (np.abs(p[:, 2] - z) < 0.01)
        assert inside.sum() >= 5, f'{name}: door {d["gap"]} has no floor'


@pytest.mark.parametrize('name', ['apartment', 'stairwell'])
def test_stairs_have_real_steps_and_a_landing(name):
    mesh, b = world_mesh(name), world_building(name)
    stair = mesh.metadata[LAYOUT_KEY]['stairs'][0]
    x0, y0, x1, y1 = stair['footprint']
    p = b.floor_points
    z0 = stair['level'] * STOREY_PITCH_M
    on = (p[:, 0] > x0) & (p[:, 0] < x1) & (p[:, 1] > y0) & (p[:, 1] < y1) \
        & (p[:, 2] > z0 + 0.05) & (p[:, 2] < z0 + STOREY_PITCH_M - 0.05)
    levels = np.unique(np.round(p[on, 2], 3))
    assert len(levels) == STAIR_RISERS - 1                 # 16 treads + the landing
    np.testing.assert_allclose(np.diff(levels), STOREY_PITCH_M / STAIR_RISERS, atol=1e-3)


def test_elevator_shaft_is_closed_and_holds_no_floor():
    mesh, b = world_mesh('stairwell'), world_building('stairwell')
    boxes = part_boxes(mesh, ('shaft',))
    lo = np.min([bx[2] for bx in boxes], axis=0)
    hi = np.max([bx[3] for bx in boxes], axis=0)
    p = b.floor_points
    inside = np.all((p[:, :2] > lo[:2]) & (p[:, :2] < hi[:2]), axis=1)
    assert not inside.any()
    # horizontal rays from the lobby towards the shaft centre hit its wall on every storey
    centre = 0.5 * (lo + hi)
    for z in b.floor_heights() + 1.5:
        origin = np.array([[centre[0], lo[1] - 1.0, z]])
        t = b.mesh_map.cast(origin, np.array([[0.0, 1.0, 0.0]]))
        assert t[0] == pytest.approx(1.0, abs=1e-3)


def test_site_upper_floors_are_near_identical_and_unlike_the_ground_floor():
    b = world_building('site')
    p = b.floor_points
    cells = []
    for h in b.floor_heights():
        xy = p[np.abs(p[:, 2] - h) < 0.01, :2]
        cells.append(set(map(tuple, np.round(xy / 0.1).astype(int))))
    jaccard = [len(a & c) / len(a | c) for a, c in ((cells[1], cells[2]), (cells[0], cells[1]))]
    assert 0.97 < jaccard[0] < 1.0          # near-identical, not identical
    assert jaccard[1] < jaccard[0] - 0.03


def test_same_seed_gives_byte_identical_meshes(tmp_path):
    a, b = build_world('apartment', seed=3), build_world('apartment', seed=3)
    assert np.asarray(a.vertices).tobytes() == np.asarray(b.vertices).tobytes()
    assert np.asarray(a.faces).tobytes() == np.asarray(b.faces).tobytes()
    a.export(tmp_path / 'a.ply')
    b.export(tmp_path / 'b.ply')
    assert (tmp_path / 'a.ply').read_bytes() == (tmp_path / 'b.ply').read_bytes()
    c = build_world('apartment', seed=4)
    assert not np.array_equal(np.asarray(a.vertices), np.asarray(c.vertices))


def test_unknown_world_is_refused():
    with pytest.raises(WorldError, match='hall'):
        build_world('castle')


def test_load_building_mesh_takes_names_and_files(tmp_path):
    mesh = load_building_mesh('hall')
    np.testing.assert_array_equal(mesh.vertices, build_world('hall').vertices)
    path = tmp_path / 'hall.ply'
    mesh.export(path)
    loaded = load_building_mesh(str(path))
    assert len(loaded.faces) == len(mesh.faces)
    np.testing.assert_allclose(loaded.bounds, mesh.bounds, atol=1e-5)
    with pytest.raises(MeshLoadError):
        load_building_mesh(str(tmp_path / 'missing.ply'))
