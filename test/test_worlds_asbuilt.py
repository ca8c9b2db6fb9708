"""As-built variants: clutter, removed / added partitions, doors; identity, determinism,
stairs never blocked, any mesh accepted."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from mesh_mcl_ros.worlds import as_built, LAYOUT_KEY, PARTS_KEY, WorldError
from mesh_mcl_ros.worlds.asbuilt import PASSAGE_M, SINK_M
from mesh_mcl_ros.worlds.elements import STOREY_PITCH_M

from test_worlds import part_boxes, world_building, world_graph, world_mesh


def _kinds(mesh: trimesh.Trimesh) -> list[str]:
    return [p['kind'] for p in mesh.metadata[PARTS_KEY]]


def test_level_none_is_identical():
    m = world_mesh('apartment')
    a = as_built(m, 'none', seed=5)
    assert a is not m
    np.testing.assert_array_equal(a.vertices, m.vertices)
    np.testing.assert_array_equal(a.faces, m.faces)


def test_unknown_level_is_refused():
    with pytest.raises(WorldError, match='light'):
        as_built(world_mesh('hall'), 'medium', seed=0)


@pytest.mark.parametrize('level', ['light', 'heavy'])
def test_variant_has_clutter_and_a_removed_partition(level):
    m, a = world_mesh('apartment'), world_mesh('apartment', level)
    info = a.metadata[LAYOUT_KEY]['as_built']
    clutter = [k for k in _kinds(a) if k.startswith('clutter_')]
    assert len(clutter) == info['clutter_items'] > 0
    assert info['removed_parts']
    # the removed partition's boxes are gone and there is floor where it stood
    removed = [bx for bx in part_boxes(m, ('partition',)) if bx[1]['id'] in
               info['removed_parts']]
    p = world_building('apartment', level).floor_points
    left = {(tuple(np.round(lo, 6)), tuple(np.round(hi, 6)))
            for _, _, lo, hi in part_boxes(a, ('partition',))}
    for _, part, lo, hi in removed:
        assert (tuple(np.round(lo, 6)), tuple(np.round(hi, 6))) not in left
        centre = 0.5 * (lo + hi)
        z = part['level'] * STOREY_PITCH_M
        under = (np.abs(p[:, 0] - centre[0]) < (hi[0] - lo[0]) / 2) \
            & (np.abs(p[:, 1] - centre[1]) < (hi[1] - lo[1]) / 2) & (np.abs(p[:, 2] - z) < 0.01)
        assert under.any(), 'no floor where the removed partition stood'


def test_heavy_changes_more_than_light():
    light = world_mesh('apartment', 'light').metadata[LAYOUT_KEY]['as_built']
    heavy = world_mesh('apartment', 'heavy').metadata[LAYOUT_KEY]['as_built']
    assert heavy['clutter_items'] > light['clutter_items']
    assert len(heavy['removed_parts']) > len(light['removed_parts'])


def test_clutter_stands_on_free_floor_away_from_walls():
    a = world_mesh('stairwell', 'heavy')
    solids = ('wall', 'partition', 'pillar', 'niche', 'stair', 'shaft', 'partition_added')
    walls = [(lo, hi) for _, _, lo, hi in part_boxes(a, solids)]
    floor = world_building('stairwell').floor_points
    heights = world_building('stairwell').floor_heights()
    v, f = np.asarray(a.vertices), np.asarray(a.faces)
    n = 0
    for part in a.metadata[PARTS_KEY]:
        if not part['kind'].startswith('clutter_'):
            continue
        n += 1
        pts = v[np.unique(f[part['faces'][0]:part['faces'][1]])]
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        assert np.min(np.abs(heights - (lo[2] + SINK_M))) < 0.01     # on a storey floor
        for wlo, whi in walls:      # at least PASSAGE_M (less a grid cell) from every wall
            gap = np.maximum(np.maximum(wlo[:2] - hi[:2], lo[:2] - whi[:2]), 0.0)
            overlap_z = lo[2] < whi[2] and hi[2] > wlo[2]
            assert not overlap_z or np.linalg.norm(gap) > PASSAGE_M - 0.15
        centre = 0.5 * (lo + hi)
        d = np.linalg.norm(floor[:, :2] - centre[:2], axis=1) \
            + 10 * np.abs(floor[:, 2] - lo[2] - SINK_M)
        assert d.min() < 0.1                  # over mapped floor, standing on it
    assert n >= 5


@pytest.mark.parametrize('name', ['apartment', 'stairwell'])
def test_heavy_variant_keeps_every_storey_reachable(name):
    b, g = world_building(name, 'heavy'), world_graph(name, 'heavy')
    assert len(b.floor_heights()) == len(world_building(name).floor_heights())
    z_main = g.points[g.main, 2]
    for h in b.floor_heights():
        assert np.count_nonzero(np.abs(z_main - h) < 0.01) > 1000


def test_closed_doors_are_panels_in_the_gap():
    a = world_mesh('apartment', 'heavy')
    info = a.metadata[LAYOUT_KEY]['as_built']
    doors = a.metadata[LAYOUT_KEY]['doors']
    assert info['closed_doors']
    b = world_building('apartment', 'heavy')
    for i in info['closed_doors']:
        d = doors[i]
        x0, y0, x1, y1 = d['gap']
        z = d['level'] * STOREY_PITCH_M + 1.0
        if d['axis'] == 'x':    # wall along x: cast along +y through the gap's middle
            origin, direction = [0.5 * (x0 + x1), y0 - 0.5, z], [0.0, 1.0, 0.0]
            depth = 0.5 + 0.5 * (y1 - y0)
        else:
            origin, direction = [x0 - 0.5, 0.5 * (y0 + y1), z], [1.0, 0.0, 0.0]
            depth = 0.5 + 0.5 * (x1 - x0)
        t = b.mesh_map.cast(np.array([origin]), np.array([direction]))[0]
        assert t < depth, f'closed door {d["gap"]} lets a ray through'


def test_same_seed_same_variant_other_seed_other_variant():
    m = world_mesh('hall')
    a, b, c = as_built(m, 'light', 7), as_built(m, 'light', 7), as_built(m, 'light', 8)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    assert len(c.vertices) != len(a.vertices) or not np.array_equal(c.vertices, a.vertices)


def test_any_mesh_gets_clutter_and_partitions():
    """A mesh without world metadata (e.g. read from a file) keeps all its faces and gains
    clutter and free-standing partitions."""
    m = world_mesh('hall')
    plain = trimesh.Trimesh(np.asarray(m.vertices), np.asarray(m.faces), process=False)
    a = as_built(plain, 'heavy', 2)
    np.testing.assert_array_equal(np.asarray(a.faces)[:len(m.faces)], m.faces)
    kinds = _kinds(a)
    assert kinds.count('partition_added') >= 1
    assert sum(k.startswith('clutter_') for k in kinds) >= 5
    assert a.metadata[LAYOUT_KEY]['as_built']['removed_parts'] == []


def test_the_floor_settings_of_the_map_find_the_floor_for_the_clutter():
    """A mesh that needs other ``floors.*`` than the defaults for its map (here a plain
    box read from a file: outward normals, so ``floors.check_normals=false``) needs them for
    its as-built variant too; without them no floor is found."""
    from mesh_mcl_ros.config import FloorConfig
    from mesh_mcl_ros.errors import MeshMclError

    box = trimesh.creation.box(extents=[12.0, 9.0, 3.0])
    box.apply_translation([6.0, 4.5, 1.5])
    with pytest.raises(MeshMclError):
        as_built(box, 'light', 1)
    a = as_built(box, 'light', 1, FloorConfig(check_normals=False))
    assert sum(k.startswith('clutter_') for k in _kinds(a)) >= 1


def test_a_mesh_with_no_storey_has_no_as_built_variant(monkeypatch):
    from mesh_mcl_ros.worlds import asbuilt

    monkeypatch.setattr(asbuilt, 'storey_heights', lambda *a: np.zeros(0))
    with pytest.raises(WorldError, match='no storey'):
        as_built(world_mesh('hall'), 'light', 1)
