"""``mesh-mcl inspect``: storeys, floor area, V and IFC classes of a building."""

from __future__ import annotations

import json

import pytest

from mesh_mcl_ros import cli
from mesh_mcl_ros.commands.inspect import format_report


def test_inspect_a_world_reports_its_storeys_and_volume(capsys, tmp_path):
    assert cli.main(['inspect', 'apartment', '--json', '--out', str(tmp_path / 'plans')]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r['triangles'] == 924 and r['ifc_classes'] == {} and r['ifc_excluded'] == {}
    assert [s['height_m'] for s in r['storeys']] == pytest.approx([0.0, 3.0], abs=0.05)
    assert all(200 < s['floor_area_m2'] < 260 for s in r['storeys'])
    total = sum(s['floor_area_m2'] for s in r['storeys'])
    assert total == pytest.approx(r['floor_area_m2'], abs=0.5)
    assert r['volume_m3'] == pytest.approx(1233, rel=0.02)
    # the walk graph: one building, both storeys joined by the staircase
    assert r['walk_main_component_fraction'] > 0.9 and r['walk_storeys_reached'] == 2
    assert all(s['walk_main_component'] for s in r['storeys'])
    assert r['doors'] > 0 and r['rooms'] is None
    assert [p.rsplit('/', 1)[-1] for p in r['floor_plans']] == ['storey0.png', 'storey1.png']
    assert all((tmp_path / 'plans' / f'storey{i}.png').stat().st_size > 10_000 for i in (0, 1))
    assert cli.main(['inspect', 'apartment', '--no-plots']) == 0
    text = capsys.readouterr().out
    assert 'storey 1: z = 3.00 m' in text and 'V = 1,233 m^3' in text
    assert 'reaches 2 of 2 storeys' in text


def test_inspect_an_ifc_lists_classes_merged_and_left_out(shared_data, capsys, tmp_path):
    path = shared_data / 'buildings' / 'kit_fzk_haus' / 'AC20-FZK-Haus.ifc'
    assert cli.main(['inspect', str(path), '--json', '--out', str(tmp_path)]) == 0
    r = json.loads(capsys.readouterr().out)
    assert {'IfcWallStandardCase', 'IfcSlab', 'IfcDoor'} <= set(r['ifc_classes'])
    # the doors are read but held out of the map (open): the map has fewer triangles
    assert sum(r['ifc_classes'].values()) - r['ifc_classes']['IfcDoor'] >= r['triangles'] * 0.9
    assert r['doors'] == 5 and r['door_state'] == 'open'
    for cls in ('IfcSpace', 'IfcOpeningElement', 'IfcSite', 'IfcAnnotation'):
        assert r['ifc_excluded'].get(cls, 0) > 0, cls
    assert not set(r['ifc_classes']) & {'IfcSpace', 'IfcOpeningElement', 'IfcSite'}
    assert [s['height_m'] for s in r['storeys']] == pytest.approx([0.0, 2.7], abs=0.05)
    # two storeys of about 10 m x 10 m (ground) and 5 m x 10 m (attic with 2 m headroom)
    assert 300 < r['volume_m3'] < 500 and 130 < r['floor_area_m2'] < 180
    # issue 10: open doors and the spiral stair join every room on both storeys
    assert r['walk_main_component_fraction'] > 0.95 and r['walk_storeys_reached'] == 2
    assert r['rooms']['ifc_spaces'] == 7 and r['rooms']['reached'] == 7
    assert len(r['floor_plans']) == 2


def test_inspect_the_institute_reaches_every_room(shared_data, capsys, tmp_path):
    path = shared_data / 'buildings' / 'kit_institute' / 'AC20-Institute-Var-2.ifczip'
    assert cli.main(['inspect', str(path), '--json', '--no-plots']) == 0
    r = json.loads(capsys.readouterr().out)
    assert r['doors'] == 77 and r['ifc_excluded']['IfcFurnishingElement'] == 253
    assert 'IfcFurnishingElement' not in r['ifc_classes']
    assert len(r['storeys']) == 4 and r['walk_storeys_reached'] == 4
    assert r['walk_main_component_fraction'] >= 0.9          # issue 10 bar
    assert r['rooms']['reached'] == r['rooms']['with_floor'] >= 75


def test_inspect_with_closed_doors_shows_the_islands(shared_data, capsys):
    path = shared_data / 'buildings' / 'kit_fzk_haus' / 'AC20-FZK-Haus.ifc'
    assert cli.main(['inspect', str(path), '--json', '--no-plots',
                     '--set', 'mesh.ifc_doors=closed']) == 0
    r = json.loads(capsys.readouterr().out)
    assert r['door_state'] == 'closed'
    assert r['walk_main_component_fraction'] < 0.8 and r['rooms']['reached'] < 7


def test_inspect_tells_storeys_that_look_alike_from_those_that_do_not(capsys, tmp_path):
    """Two copies of one room stacked look the same from every pose; the apartment's floors
    differ for nearly every pose; the site's two apartment floors (the same walls, doors a few
    decimetres apart) only from some."""
    import trimesh
    from meshes import l_room
    upper = l_room()
    upper.apply_translation((0.0, 0.0, 3.2))
    twin = tmp_path / 'twin.ply'
    trimesh.util.concatenate([l_room(), upper]).export(twin)
    assert cli.main(['inspect', str(twin), '--json', '--no-plots',
                     '--set', 'floors.check_normals=false']) == 0   # boxes face outward
    report = json.loads(capsys.readouterr().out)
    (pair,) = report['storey_likeness']
    assert pair['poses'] > 100 and pair['median_rays_apart'] == 0 and pair['poses_apart'] == 0
    assert 'hint: storeys 0 / 1 look the same' in format_report(report)

    assert cli.main(['inspect', 'apartment', '--json', '--no-plots']) == 0
    report = json.loads(capsys.readouterr().out)
    (pair,) = report['storey_likeness']
    assert pair['storeys'] == [0, 1] and pair['poses'] == 300
    assert pair['median_rays_apart'] > 0.3 and pair['poses_apart'] > 0.9
    assert 'look the same' not in format_report(report)
    assert cli.main(['inspect', 'site', '--json', '--no-plots']) == 0
    likeness = json.loads(capsys.readouterr().out)['storey_likeness']
    pairs = {tuple(p['storeys']): p for p in likeness}
    assert 0.01 < pairs[(1, 2)]['median_rays_apart'] < 0.05
    assert pairs[(0, 1)]['median_rays_apart'] > 0.5


def test_rays_apart_counts_one_sided_returns_and_far_ranges():
    import numpy as np

    from mesh_mcl_ros.lidar.storey_likeness import rays_apart
    a = np.array([[1.0, 2.0, np.inf, 4.0]])
    b = np.array([[1.1, 2.5, np.inf, np.inf]])
    assert rays_apart(a, b).tolist() == [0.5]
    assert rays_apart(a, a).tolist() == [0.0]
