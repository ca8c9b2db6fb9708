"""``mesh-mcl inspect``: storeys, floor area, V and IFC classes of a building."""

from __future__ import annotations

import json

import pytest

from mesh_mcl_ros import cli


def test_inspect_a_world_reports_its_storeys_and_volume(capsys):
    assert cli.main(['inspect', 'apartment', '--json']) == 0
    r = json.loads(capsys.readouterr().out)
    assert r['triangles'] == 924 and r['ifc_classes'] == {} and r['ifc_excluded'] == {}
    assert [s['height_m'] for s in r['storeys']] == pytest.approx([0.0, 3.0], abs=0.05)
    assert all(200 < s['floor_area_m2'] < 260 for s in r['storeys'])
    total = sum(s['floor_area_m2'] for s in r['storeys'])
    assert total == pytest.approx(r['floor_area_m2'], abs=0.5)
    assert r['volume_m3'] == pytest.approx(1233, rel=0.02)
    assert cli.main(['inspect', 'apartment']) == 0
    text = capsys.readouterr().out
    assert 'storey 1: z = 3.00 m' in text and 'V = 1,233 m^3' in text


def test_inspect_an_ifc_lists_classes_merged_and_left_out(shared_data, capsys):
    path = shared_data / 'buildings' / 'kit_fzk_haus' / 'AC20-FZK-Haus.ifc'
    assert cli.main(['inspect', str(path), '--json']) == 0
    r = json.loads(capsys.readouterr().out)
    assert {'IfcWallStandardCase', 'IfcSlab', 'IfcDoor'} <= set(r['ifc_classes'])
    assert sum(r['ifc_classes'].values()) >= r['triangles'] * 0.9
    assert r['ifc_excluded'].get('IfcSpace', 0) > 0 and r['ifc_excluded'].get(
        'IfcOpeningElement', 0) > 0
    assert not set(r['ifc_classes']) & {'IfcSpace', 'IfcOpeningElement'}
    assert [s['height_m'] for s in r['storeys']] == pytest.approx([0.0, 2.7], abs=0.05)
    assert r['volume_m3'] == pytest.approx(567, rel=0.05)
    assert r['total_s'] < 60.0
