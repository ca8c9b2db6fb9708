"""``mesh-mcl world list`` and ``mesh-mcl world build``."""

from __future__ import annotations

import json

import numpy as np
from PIL import Image
import pytest
import trimesh

from mesh_mcl_ros.cli import main
from mesh_mcl_ros.commands.world import format_table
from mesh_mcl_ros.worlds import WORLDS


def test_world_list_reports_target_and_measured_volumes(capsys):
    assert main(['world', 'list', '--json']) == 0
    rows = {r['name']: r for r in json.loads(capsys.readouterr().out)['worlds']}
    assert set(rows) == set(WORLDS)
    for name, r in rows.items():
        assert r['target_volume_m3'] == WORLDS[name].target_volume_m3
        assert r['volume_m3'] == pytest.approx(r['target_volume_m3'], rel=0.15)
    text = format_table(list(rows.values()))
    assert all(name in text for name in WORLDS) and '9719' in text
    assert len(text.splitlines()) == len(WORLDS) + 1


def test_world_build_writes_mesh_and_a_plan_per_floor(tmp_path, capsys):
    out = tmp_path / 'apt' / 'apartment.ply'
    assert main(['world', 'build', 'apartment', '--out', str(out), '--seed', '2',
                 '--as-built', 'light', '--json']) == 0
    report = json.loads(capsys.readouterr().out)
    mesh = trimesh.load(out, force='mesh')
    assert len(mesh.faces) == report['faces'] > 900
    assert [p.rsplit('/', 1)[-1] for p in report['floor_plans']] == \
        ['apartment_floor0.png', 'apartment_floor1.png']
    for p in report['floor_plans']:
        with Image.open(p) as img:
            assert img.size[0] > 400 and img.size[1] > 300
            dark = int((np.asarray(img.convert('L')) < 80).sum())
            assert dark > 2000                                # walls are drawn


def test_world_build_refuses_unknown_names(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(['world', 'build', 'castle', '--out', str(tmp_path / 'x.ply')])
