"""``mesh-mcl demo``: a short walk replayed through the real ROS node, its numbers and pictures.

The first end-to-end test injects the exact ground-truth oracle (``demo.TruthSource``: a MoG
on the true position plus decoys) so that it checks the plumbing (simulated bag -> replay ->
node -> listener -> scoring -> pictures) without a trained model; the second runs the shipped
model and checks real convergence (skipped while the asset is missing). The rest are unit
tests of the scoring and frame selection.
"""

from __future__ import annotations

import csv
import io
import json
import re

import numpy as np
from PIL import Image
import pytest
import yaml

from conftest import REPO
from mesh_mcl_ros import cli, demo
from mesh_mcl_ros.errors import InputError, ModelFileError
from mesh_mcl_ros.plots import demo_plots

SHIPPED = demo.ASSETS_DIR / f'{demo.DEFAULT_WORLD}.pt'
PICTURES = ('particles.gif', 'particles_strip.png', 'trajectory.png', 'error_beta.png')
#: Smallest plausible sizes of the pictures, bytes (a blank figure is far smaller).
MIN_PNG_BYTES = 20_000
MIN_GIF_BYTES = 20_000
#: Walk of the oracle test, s (shorter than --quick: the oracle needs no time to converge).
ORACLE_WALK_S = 15.0


def _check_pictures(out) -> None:
    for name in PICTURES:
        path = out / name
        assert path.is_file(), f'{name} missing'
        assert path.stat().st_size > (MIN_GIF_BYTES if name.endswith('.gif') else MIN_PNG_BYTES)
        with Image.open(path) as im:
            assert im.size[0] > 300 and im.size[1] > 200
            if name.endswith('.gif'):
                assert im.n_frames > 1
            # not a blank canvas: many distinct colours
            assert len(im.convert('RGB').getcolors(maxcolors=1 << 16) or range(1 << 16)) > 20


def test_quick_demo_through_the_node_with_the_oracle(tmp_path):
    stdout = io.StringIO()
    walk_s = ORACLE_WALK_S
    # the world is the map: the oracle's MoG has positions only, so the heading comes from
    # odometry and the map term; in the cluttered as-built world a 15 s walk can hold a wrong
    # heading (seen on the default seed, heading 180 deg off), which is not what this checks
    opts = demo.DemoOptions(quick=True, out=tmp_path, oracle=True, duration_s=walk_s,
                            as_built='none')
    result = demo.run_demo(opts, stdout=stdout)
    s = result.summary
    # ~1 Hz updates (node.max_update_rate_hz) over the walk, all seen by the listener
    assert 0.8 * walk_s <= s['updates'] <= walk_s + 2 and s['listener_missed'] == 0
    assert s['node']['updates'] == s['updates']
    assert s['bag']['clouds'] == int(walk_s * demo.CLOUD_RATE_HZ) + 1
    # the oracle's MoG sits on the truth: the filter locks on at once and stays there
    assert s['final_error_m'] < 1.0 and s['time_to_first_fix_s'] is not None
    assert s['time_to_first_fix_s'] < 5.0 and s['recall@1_after_fix'] >= 0.9
    assert s['mean_error_after_fix_m'] < 0.75 and s['converged_fraction'] > 0.7
    assert s['median_beta'] == pytest.approx(demo.ORACLE_BETA, abs=1e-3)
    last = result.records[-1]
    # the particle cloud and the hypotheses of the last update came through the topics
    assert last.particles is not None and last.particles.shape == (1000, 3)
    assert np.mean(np.linalg.norm(last.particles - last.truth, axis=1) < 1.0) > 0.7
    assert last.means is not None and len(last.means) == 1 + demo.ORACLE_DECOYS
    assert np.min(np.linalg.norm(last.means - last.truth, axis=1)) < 0.05
    # the truth the records use is the walk's (bag /ground_truth interpolated at the stamps)
    walk = result.bag.walk
    i = int(np.argmin(np.abs(result.bag.stamps_s() - last.stamp_ns / 1e9)))
    assert np.linalg.norm(walk.poses[i, :3] - last.truth) < 0.05
    # stdout: one line per update, then the summary
    lines = stdout.getvalue().splitlines()
    assert sum(line.startswith('update ') for line in lines) == s['updates']
    assert any(line.startswith('summary (ground-truth oracle') for line in lines)
    # files
    rows = list(csv.DictReader((tmp_path / 'updates.csv').open()))
    assert len(rows) == s['updates']
    assert float(rows[-1]['error_m']) == pytest.approx(s['final_error_m'], abs=1e-3)
    saved = json.loads((tmp_path / 'summary.json').read_text())
    assert saved['updates'] == s['updates'] and set(saved['stage_s']) >= {
        'world', 'bag', 'localize', 'summary', 'pictures', 'total'}
    assert (tmp_path / 'config.yaml').is_file() and (tmp_path / demo.BAG_NAME).is_dir()
    _check_pictures(tmp_path)


def test_demo_without_a_model_locates_the_first_scan_and_tracks(tmp_path):
    """``--no-model``: the node seeds the filter from the single-scan search of the first
    cloud (``locate.seed_filter``) and the map likelihood alone tracks the walk."""
    opts = demo.DemoOptions(quick=True, out=tmp_path, no_model=True, duration_s=12.0)
    s = demo.run_demo(opts, stdout=io.StringIO()).summary
    assert s['source'] == demo.NO_MODEL_SOURCE
    assert s['node']['seeds'] == 1 and s['node']['seed_failures'] == 0
    assert s['updates_to_first_fix'] is not None and s['updates_to_first_fix'] <= 2
    assert s['recall@1_after_fix'] >= 0.9 and s['final_error_m'] < 0.5


@pytest.mark.skipif(not SHIPPED.is_file(),
                    reason=f'no shipped model {SHIPPED} (README: training section)')
def test_quick_demo_with_the_shipped_model_converges(tmp_path, capsys):
    assert cli.main(['demo', '--quick', '--out', str(tmp_path)]) == 0
    s = json.loads((tmp_path / 'summary.json').read_text())
    assert s['source'].startswith('model ') and s['updates'] >= 0.8 * demo.QUICK_DURATION_S
    assert s['final_error_m'] < 1.0, f'did not converge: {s}'
    assert s['time_to_first_fix_s'] is not None
    out = capsys.readouterr().out
    assert 'time to first fix' in out
    _check_pictures(tmp_path)


def _tiny_model(path, fingerprint: str, walls=None):
    """An untrained tiny exported decoder for ``fingerprint`` (scripting takes seconds);
    its config asks for 256-point preprocessing; a heading-canonical model searching the
    headings of the wall histogram ``walls`` (None: the uniform fallback)."""
    import torch

    from mesh_mcl_ros.config import Config
    from mesh_mcl_ros.model import build_model
    from mesh_mcl_ros.model.export import build_metadata, export_model
    from test_model import tiny_model_config

    cfg = Config()
    cfg.model = tiny_model_config()
    cfg.preprocess.num_points = cfg.model.num_points
    torch.manual_seed(0)
    net = build_model(cfg.model).eval()
    net.set_normalization(torch.tensor([9.0, 7.0, 2.0]), 8.0)
    meta = build_metadata(cfg, fingerprint, 1000.0, net.center.tolist(), float(net.scale), {},
                          walls)
    return export_model(net, path, meta)


def test_demo_runs_a_model_file_through_the_node(tmp_path):
    from mesh_mcl_ros.mesh import MeshMap
    from mesh_mcl_ros.worlds import build_world

    from mesh_mcl_ros.walls import mesh_wall_histogram

    world = build_world(demo.DEFAULT_WORLD, demo.WORLD_SEED)
    fingerprint = MeshMap.from_trimesh(world).fingerprint
    model = _tiny_model(tmp_path / 'tiny.pt', fingerprint,
                        mesh_wall_histogram(world.vertices, world.faces))
    out = tmp_path / 'run'
    stdout = io.StringIO()
    result = demo.run_demo(demo.DemoOptions(model=str(model), out=out, duration_s=6.0,
                                            quick=True), stdout=stdout)
    s = result.summary
    assert s['source'] == f'model {model}' and s['updates'] >= 5
    # the model's preprocessing reached the node; its 3 hypotheses per kept heading candidate
    # (4 for the Manhattan apartment) came through the topics
    assert yaml.safe_load((out / 'config.yaml').read_text())['preprocess']['num_points'] == 256
    # (24: a scan with too few wall normals falls back to 8 uniform headings)
    assert all(r.means is not None and len(r.means) in (3, 6, 9, 12, 24)
               for r in result.records)
    assert any(len(r.means) > 3 for r in result.records)
    assert all(0.0 < r.beta < 1.0 for r in result.records)
    _check_pictures(out)
    # a model of another mesh is refused before anything is simulated
    other = _tiny_model(tmp_path / 'other.pt', 'cd' * 32)
    with pytest.raises(ModelFileError, match='trained for mesh'):
        demo.run_demo(demo.DemoOptions(model=str(other), out=tmp_path / 'x', quick=True))
    assert not (tmp_path / 'x' / demo.BAG_NAME).exists()


def test_a_missing_model_names_the_training_command(tmp_path, monkeypatch):
    with pytest.raises(ModelFileError, match='mesh-mcl train --mesh apartment --out'):
        demo.resolve_model(demo.DemoOptions(model=str(tmp_path / 'missing.pt')))
    with pytest.raises(ModelFileError, match='needs --model'):
        demo.resolve_model(demo.DemoOptions(mesh=str(tmp_path / 'house.ply')))
    monkeypatch.setattr(demo, 'ASSETS_DIR', tmp_path)
    with pytest.raises(ModelFileError, match='--oracle'):
        demo.resolve_model(demo.DemoOptions())
    assert cli.main(['demo', '--model', str(tmp_path / 'missing.pt'),
                     '--out', str(tmp_path / 'o')]) == 1
    with pytest.raises(InputError, match='--duration'):
        demo.DemoOptions(duration_s=0.0).validate()


def _record(i: int, error: float) -> demo.UpdateRecord:
    return demo.UpdateRecord(index=i + 1, t_s=float(i), stamp_ns=i, position=np.zeros(3),
                             yaw=0.0, truth=np.array([error, 0.0, 0.0]), error_m=error,
                             beta=0.5, clusters=1, converged=error < 1.0, n_eff=10.0,
                             model_latency_ms=1.0)


def test_summary_counts_from_the_first_fix():
    errors = [8.0, 6.0, 0.8, 0.4, 1.5, 0.3]
    s = demo.summarize([_record(i, e) for i, e in enumerate(errors)])
    assert s['time_to_first_fix_s'] == 2.0 and s['updates_to_first_fix'] == 3
    assert s['recall@1_after_fix'] == pytest.approx(3 / 4)
    assert s['recall@0.5_after_fix'] == pytest.approx(2 / 4)
    assert s['recall@1_overall'] == pytest.approx(3 / 6)
    assert s['mean_error_m'] == pytest.approx(np.mean(errors))
    assert s['final_error_m'] == 0.3
    never = demo.summarize([_record(i, 5.0) for i in range(3)])
    assert never['time_to_first_fix_s'] is None and never['recall@1_after_fix'] is None
    with pytest.raises(InputError):
        demo.summarize([])


def test_key_frames_and_storeys():
    frames = [demo_plots.Frame(float(i), None, np.zeros(3), np.zeros(3), None,
                               10.0 - i if i < 8 else 0.2, 0.5, 1, False) for i in range(30)]
    keys = demo_plots.key_frames(frames, 6, 1.0)
    # the start, the first fix (frame 8) and the end are among the 6 frames
    assert list(keys) == [0, 4, 8, 15, 22, 29]
    assert list(demo_plots.select_frames(30, 4)) == [0, 10, 19, 29]
    np.testing.assert_array_equal(
        demo_plots.storey_of(np.array([-0.4, 0.7, 2.6, 3.7, 9.0]), np.array([0.0, 3.0])),
        [0, 0, 1, 1, 1])


def test_cli_runs_without_a_model_where_none_is_shipped(tmp_path, monkeypatch, capsys):
    """No --model and no shipped asset: the demo says so loudly and localizes without a
    model (single-scan search + map likelihood); a --mesh without --model too."""
    from mesh_mcl_ros import cli, demo

    monkeypatch.setattr(demo, 'ASSETS_DIR', tmp_path / 'no_assets')
    seen = []
    monkeypatch.setattr(demo, 'run_demo', lambda opts, cfg: seen.append(opts))
    assert cli.main(['demo', '--quick', '--out', str(tmp_path / 'out')]) == 0
    assert seen[-1].no_model is True and seen[-1].oracle is False
    err = capsys.readouterr().err
    assert 'No shipped model' in err and 'NOT the learned model' in err
    assert cli.main(['demo', '--mesh', str(tmp_path / 'house.ifc'), '--out',
                     str(tmp_path / 'o2')]) == 0
    assert seen[-1].no_model is True and 'without a model' in capsys.readouterr().err
    assert cli.main(['demo', '--oracle', '--out', str(tmp_path / 'o3')]) == 0
    assert seen[-1].no_model is False and seen[-1].oracle is True
    with pytest.raises(InputError, match='--no-model'):
        demo.DemoOptions(no_model=True, oracle=True).validate()
    # the README section it points to exists
    flat = ' '.join(err.replace('[demo]', ' ').split())
    section = re.search(r'see README, "([^"]+)"', flat).group(1)
    assert f'## {section}\n' in (REPO / 'README.md').read_text()


def test_cli_uses_a_given_model_without_the_oracle(tmp_path, monkeypatch):
    from mesh_mcl_ros import cli, demo

    monkeypatch.setattr(demo, 'ASSETS_DIR', tmp_path / 'no_assets')
    seen = {}
    monkeypatch.setattr(demo, 'run_demo', lambda opts, cfg: seen.setdefault('opts', opts))
    model = tmp_path / 'm.pt'
    model.write_bytes(b'x')
    assert cli.main(['demo', '--model', str(model), '--out', str(tmp_path / 'out')]) == 0
    assert seen['opts'].oracle is False
