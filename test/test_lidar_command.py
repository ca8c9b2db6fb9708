"""``mesh-mcl simulate``: a box building written to PLY -> PNGs and a JSON summary."""

import json

import numpy as np
import trimesh

from mesh_mcl_ros.cli import main
from mesh_mcl_ros.config import Config


def box(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return trimesh.creation.box(extents=hi - lo).apply_translation((lo + hi) / 2)


def test_simulate_command_on_a_mesh_file(tmp_path, capsys):
    parts = [box((0, 0, -0.3), (8, 6, 0)), box((0, 0, 2.7), (8, 6, 3.0)),
             box((0, 0, 5.8), (8, 6, 6.1))]
    parts += [box((0, 0, 0), (0.2, 6, 5.8)), box((7.8, 0, 0), (8, 6, 5.8)),
              box((0.2, 0, 0), (7.8, 0.2, 5.8)), box((0.2, 5.8, 0), (7.8, 6, 5.8))]
    mesh_file = tmp_path / 'two_rooms.ply'
    trimesh.util.concatenate(parts).export(mesh_file)
    out = tmp_path / 'out'
    rc = main(['simulate', '--mesh', str(mesh_file), '--out', str(out), '--n', '3',
               '--json'])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary == json.loads((out / 'summary.json').read_text())
    assert summary['floors_found'] == 2
    np.testing.assert_allclose(summary['storey_heights_m'], [0.0, 3.0], atol=0.01)
    # 7.6 m x 5.6 m inside: voxel centres x 0.5..7.5 (8), y 0.5..5.5 (6); z 0.5..2.5 below
    # the 2.7 m ceiling (3) and 3.5..5.5 above the 3 m floor (3): 8 * 6 * 6 = 288 m^3.
    assert summary['volume_m3'] == 288.0
    assert summary['points_per_scan'] == Config().preprocess.num_points
    assert len(summary['scans']) == 3
    for s in summary['scans']:
        x, y, z = s['pose'][:3]
        assert 0.2 < x < 7.8 and 0.2 < y < 5.8
        assert 0.3 <= z <= 1.8 or 3.3 <= z <= 4.8
        assert s['returns'] > 0.9 * summary['rays_per_scan']  # closed rooms, 5 % dropout
        assert 0.5 < s['median_range_m'] < 5.0
    for name in ('floors.png', 'scan_0.png', 'scan_2.png'):
        assert (out / name).stat().st_size > 10_000


def test_simulate_command_reports_a_bad_mesh(tmp_path, capsys):
    bad = tmp_path / 'bad.ply'
    bad.write_text('not a mesh')
    assert main(['simulate', '--mesh', str(bad), '--out', str(tmp_path / 'o')]) == 1
    assert 'not a readable .ply mesh' in capsys.readouterr().err
