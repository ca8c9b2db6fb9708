"""``mesh-mcl evaluate`` end to end on a tiny mesh file with a tiny exported (untrained)
confidence decoder: methods without a file are absent and listed in meta.missing, the JSON
on stdout equals results.json, the output folder is complete, and model files are assigned
by their metadata."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mesh_mcl_ros import cli
from mesh_mcl_ros.commands.evaluate import assign_models
from mesh_mcl_ros.config import Config
from mesh_mcl_ros.errors import ConfigError
from mesh_mcl_ros.mesh import load_mesh, MeshMap

from test_evaluate import two_storey_mesh

TINY_MODEL = [
    'model.num_points=256', 'model.sa_npoints=[64, 32, 8]', 'model.sa_nsamples=[8, 8, 8]',
    'model.sa_mlps=[[16, 16], [16, 32], [32, 32]]', 'model.global_mlp=[32]',
    'model.d_model=32', 'model.num_heads=2', 'model.num_layers=1',
    'model.dim_feedforward=32', 'model.inference_precision=fp32', 'model.diffusion_steps=2',
    'model.diffusion_hidden=16', 'model.diffusion_layers=1',
]
RUN = ['sensor.pattern=velodyne_vlp16', 'preprocess.num_points=256',
       'filter.num_particles=200', 'filter.dbscan_min_samples=20',
       'eval.scancontext_db_size=20', 'eval.recovery_trials=1', 'eval.recovery_budget_steps=4',
       'eval.plot_snapshots=2']


def export_tiny(path, mesh_path, head: str, confidence: bool):
    torch = pytest.importorskip('torch')
    from mesh_mcl_ros.model import build_metadata, build_model, export_model

    mesh_map = MeshMap.from_trimesh(load_mesh(mesh_path))
    cfg = Config().override(TINY_MODEL + [f'model.head={head}',
                                          f'model.confidence={str(confidence).lower()}'])
    torch.manual_seed(0)
    net = build_model(cfg.model)
    center = mesh_map.bounds.mean(axis=0)
    scale = float(np.ptp(mesh_map.bounds, axis=0).max() / 2)
    net.set_normalization(torch.as_tensor(center), scale)
    meta = build_metadata(cfg, mesh_map.fingerprint, 300.0, list(center), scale)
    return export_model(net.eval(), path, meta)


@pytest.fixture(scope='module')
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp('evalcli')
    mesh_path = d / 'tiny.ply'
    two_storey_mesh().export(mesh_path)
    conf = export_tiny(d / 'conf.pt', mesh_path, 'decoder', True)
    plain = export_tiny(d / 'plain.pt', mesh_path, 'decoder', False)
    return d, mesh_path, conf, plain


def test_cli_reports_only_given_models(files, capsys):
    d, mesh_path, conf, _ = files
    out = d / 'run'
    code = cli.main(['evaluate', '--mesh', str(mesh_path), '--model', str(conf), '--quick',
                     '--steps', '10', '--trajectories', '1', '--as-built', 'none',
                     '--seed', '3', '--json', '--out', str(out), '--set', *RUN])
    assert code == 0
    printed = json.loads(capsys.readouterr().out)          # stdout is only the JSON
    assert printed == json.loads((out / 'results.json').read_text())
    assert set(printed['place_recognition']) == {'random', 'scancontext', 'decoder_conf'}
    plain = {'random', 'scancontext', 'decoder_conf'}
    assert set(printed['mcl']['continuous']) == plain | {m + '+map' for m in plain}
    assert 'Transformer Decoder w/ Confidence Pred. + map likelihood' \
        in (out / 'tables.md').read_text()
    assert set(printed['meta']['missing']) == {'decoder', 'diffusion'}
    assert printed['meta']['seed'] == 3 and printed['meta']['as_built'] == 'none'
    assert printed['meta']['reinit_scored_steps'] == [10]
    assert printed['meta']['num_queries'] == 10
    import hashlib
    prov = printed['meta']['provenance']                  # what else the rows depend on
    assert prov['model_sha256'] == {'decoder_conf': hashlib.sha256(conf.read_bytes()).hexdigest()}
    assert prov['auto_precision'] in ('bf16', 'fp32') and prov['torch'] and prov['open3d']
    assert prov['git_commit'] is None or len(prov['git_commit']) == 40
    for f in ('tables.md', 'config.yaml', 'README.md', 'recall_curves.png', 'walks.csv.gz'):
        assert (out / f).is_file()
    assert '`walks.csv.gz`: every scored step' in (out / 'README.md').read_text()
    cfg = Config.load(out / 'config.yaml')
    assert cfg.eval.steps_per_trajectory == 10 and cfg.eval.scancontext_db_size == 20
    assert '--model' in (out / 'README.md').read_text()


def test_without_a_model_the_baselines_run_alone(files, capsys):
    """Before a model is trained: random and ScanContext++ in the building, nothing else;
    ScanContext++ with its own heading (recorded in meta, so the page can regenerate it)."""
    d, mesh_path, _, _ = files
    code = cli.main(['evaluate', '--mesh', str(mesh_path), '--quick', '--steps', '10',
                     '--trajectories', '1', '--as-built', 'none', '--json', '--no-plots',
                     '--set', *RUN])
    assert code == 0
    printed = json.loads(capsys.readouterr().out)
    assert set(printed['place_recognition']) == {'random', 'scancontext'}
    assert set(printed['meta']['missing']) == {'decoder', 'decoder_conf', 'diffusion'}
    assert printed['meta']['scancontext_heading'] is True
    assert printed['meta']['provenance']['model_sha256'] == {}


def test_models_assigned_by_metadata(files):
    _, _, conf, plain = files
    assert assign_models(str(plain), str(conf), None) == {'decoder': str(plain),
                                                          'decoder_conf': str(conf)}
    assert assign_models(str(conf), None, None) == {'decoder_conf': str(conf)}
    with pytest.raises(ConfigError, match='not "diffusion"'):
        assign_models(str(plain), None, str(conf))
    with pytest.raises(ConfigError, match='both'):
        assign_models(str(conf), str(conf), None)


def test_a_failing_figure_keeps_the_numbers_and_a_bad_level_is_refused_first(
        files, capsys, caplog, monkeypatch, tmp_path):
    """The tables are written before the figures: a plot that raises after a long run loses
    nothing; an unknown --as-built level is refused before any model or simulation."""
    from mesh_mcl_ros.commands import evaluate as command

    d, mesh_path, _, _ = files

    def broken(*args):
        raise RuntimeError('matplotlib fell over')

    from mesh_mcl_ros.evaluation import report

    monkeypatch.setattr(report, 'write_plots', broken)
    out = tmp_path / 'run'
    assert cli.main(['evaluate', '--mesh', str(mesh_path), '--quick', '--steps', '10',
                     '--trajectories', '1', '--as-built', 'none', '--out', str(out),
                     '--json', '--set', *RUN]) == 0
    assert (out / 'results.json').is_file() and (out / 'tables.md').is_file()
    assert (out / 'walks.csv.gz').is_file()                # the steps do not need the figures
    assert 'the figures failed (RuntimeError: matplotlib fell over)' in caplog.text
    capsys.readouterr()
    monkeypatch.setattr(command, 'build_sources', broken)     # must not be reached
    assert cli.main(['evaluate', '--mesh', str(mesh_path), '--as-built', 'medium']) == 1
    assert "must be one of none, light, heavy, got 'medium'" in capsys.readouterr().err


def test_ctrl_c_writes_the_finished_rows_and_exits_130(files, capsys, monkeypatch, tmp_path):
    """Ctrl-C during the model's runs: the baselines' rows (finished first) are written to
    results.json and tables.md, the model is named as interrupted, the exit status is 130."""
    from mesh_mcl_ros.commands import evaluate as command

    d, mesh_path, conf, _ = files
    real = command.build_sources

    class Stopped:
        def predict_batch(self, clouds):
            raise KeyboardInterrupt

    def interrupting(*args):
        sources, missing = real(*args)
        assert 'decoder_conf' in sources
        sources['decoder_conf'] = Stopped()
        return sources, missing

    monkeypatch.setattr(command, 'build_sources', interrupting)
    out = tmp_path / 'run'
    assert cli.main(['evaluate', '--mesh', str(mesh_path), '--model', str(conf), '--quick',
                     '--steps', '10', '--trajectories', '1', '--as-built', 'none',
                     '--out', str(out), '--json', '--no-plots', '--set', *RUN]) == 130
    results = json.loads((out / 'results.json').read_text())
    assert set(results['place_recognition']) == {'random', 'scancontext'}
    assert results['meta']['interrupted'] == 'decoder_conf'
    assert 'Ctrl-C' in results['meta']['missing']['decoder_conf']
    assert json.loads(capsys.readouterr().out) == results
    assert '- decoder_conf: interrupted (Ctrl-C)' in (out / 'tables.md').read_text()
