"""TorchScript export contract: eager == scripted == reloaded, metadata, refusals, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from mesh_mcl_ros.config import Config
from mesh_mcl_ros.errors import InputError, ModelFileError
from mesh_mcl_ros.model import grouping
from mesh_mcl_ros.model.export import (build_metadata, export_model, fold_batchnorm,
                                       load_exported, METADATA_NAME, script_model)
from mesh_mcl_ros.model.network import build_model
from mesh_mcl_ros.model.observation import ObservationModel
from test_model import tiny_model_config

FINGERPRINT = 'ab' * 32


def trained_like(head: str = 'decoder', confidence: bool = True, seed: int = 0,
                 heading: str = 'off', heads: str = 'shared'):
    """A tiny network with non-trivial BatchNorm statistics, and its config (a sensor-frame
    model, the paper's, unless ``heading`` names a heading-canonical mode)."""
    cfg = Config()
    cfg.model = tiny_model_config(head=head, confidence=confidence, hypothesis_heads=heads)
    cfg.heading.mode = heading
    torch.manual_seed(seed)
    net = build_model(cfg.model)
    net.set_normalization(torch.tensor([3.0, 2.0, 1.0]), 4.0)
    pts = torch.rand(4, 256, 3) * 6 - 3
    fps, ball = grouping.group_torch(pts, cfg.model.sa_npoints, cfg.model.sa_radii,
                                     cfg.model.sa_nsamples)
    with torch.no_grad():
        net.train()
        for _ in range(3):
            net.loss_grouped(pts, fps, ball, torch.rand(4, 3) * 3, 50.0)
    return net.eval(), cfg


def inputs(cfg: Config, seed: int = 1):
    rng = np.random.default_rng(seed)
    pts = (rng.random((2, cfg.model.num_points, 3)) * 6 - 3).astype(np.float32)
    fps, ball = grouping.group_batch(pts, cfg.model.sa_npoints, cfg.model.sa_radii,
                                     cfg.model.sa_nsamples)
    return (torch.from_numpy(pts), [torch.from_numpy(f) for f in fps],
            [torch.from_numpy(b) for b in ball])


def export(tmp_path, head='decoder', confidence=True, fingerprint=FINGERPRINT,
           heads='shared'):
    net, cfg = trained_like(head, confidence, heads=heads)
    meta = build_metadata(cfg, fingerprint, 123.0, net.center.tolist(), float(net.scale), {})
    path = export_model(net, tmp_path / f'{head}-{confidence}-{heads}.pt', meta)
    return net, cfg, path


@pytest.fixture(scope='module')
def exported(tmp_path_factory):
    """One exported confidence decoder shared by the tests below (scripting takes seconds)."""
    return export(tmp_path_factory.mktemp('export'))


@pytest.mark.parametrize('head,confidence,heads', [
    ('decoder', True, 'shared'), ('decoder', False, 'shared'), ('decoder', True, 'separate'),
    ('diffusion', False, 'shared')])
def test_eager_scripted_and_reloaded_outputs_are_equal(tmp_path, head, confidence, heads):
    net, cfg, path = export(tmp_path, head, confidence, heads=heads)
    folded = fold_batchnorm(net)
    scripted = script_model(folded)
    reloaded, meta = load_exported(path)
    pts, fps, ball = inputs(cfg)

    def run(fn):
        torch.manual_seed(7)  # the diffusion sampler's noise
        with torch.no_grad():
            return fn()

    for entry in ('grouped', 'points'):
        outs = []
        for module in (folded, scripted, reloaded):
            if entry == 'grouped':
                outs.append(run(lambda: module.forward_grouped(pts, fps, ball)))
            else:
                outs.append(run(lambda: module(pts)))
        for other in outs[1:]:
            for a, b in zip(outs[0], other):
                torch.testing.assert_close(a, b)
    # Pure-torch grouping (forward) and the fast grouping (forward_grouped) agree.
    for a, b in zip(run(lambda: reloaded(pts)), run(lambda: reloaded.forward_grouped(
            pts, fps, ball))):
        torch.testing.assert_close(a, b)
    # Folding BatchNorm keeps the function (up to rounding).
    for a, b in zip(run(lambda: net.forward_grouped(pts, fps, ball)),
                    run(lambda: folded.forward_grouped(pts, fps, ball))):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)
    assert meta['head'] == head and meta['mesh_fingerprint'] == FINGERPRINT
    assert meta['config']['model']['sa_npoints'] == cfg.model.sa_npoints
    assert meta['config']['model']['hypothesis_heads'] == heads


def test_metadata_contract(exported):
    net, cfg, path = exported
    extra = {METADATA_NAME: ''}
    torch.jit.load(str(path), _extra_files=extra)
    meta = json.loads(extra[METADATA_NAME])
    for key in ('mesh_fingerprint', 'volume_m3', 'normalization', 'num_hypotheses', 'head',
                'config', 'schema_version', 'package_version', 'confidence'):
        assert key in meta
    assert meta['volume_m3'] == 123.0
    assert meta['normalization'] == {'center': [3.0, 2.0, 1.0], 'scale': 4.0}
    assert meta['num_hypotheses'] == 3 and meta['confidence'] is True
    assert meta['config']['sensor'] == Config().to_dict()['sensor']
    assert Config.from_dict(meta['config']).model == cfg.model


def test_observation_model_predicts_a_mog(exported):
    net, cfg, path = exported
    model = ObservationModel.load(path, mesh_fingerprint=FINGERPRINT, precision='fp32')
    assert model.volume_m3 == 123.0 and model.has_confidence and model.num_hypotheses == 3
    rng = np.random.default_rng(5)
    cloud = (rng.random((1000, 3)) * 6 - 3).astype(np.float32)
    mog = model.predict(cloud)
    assert mog.means.shape == (3, 3) and 0.0 <= mog.beta <= 1.0
    np.testing.assert_allclose(mog.weights.sum(), 1.0)
    # The same prepared scan through the eager network gives the same MoG.
    prepared = ObservationModel(model.module, model.metadata, precision='fp32',
                                seed=0).prepare(cloud)
    fps, ball = grouping.group_cloud(prepared, cfg.model.sa_npoints, cfg.model.sa_radii,
                                     cfg.model.sa_nsamples)
    with torch.no_grad():
        ref = net.forward_grouped(torch.from_numpy(prepared)[None],
                                  [torch.from_numpy(f)[None] for f in fps],
                                  [torch.from_numpy(b)[None] for b in ball])
    np.testing.assert_allclose(mog.means, ref[0][0].numpy(), rtol=1e-4, atol=1e-4)
    batch = model.predict_batch([cloud, cloud[:300]])
    assert len(batch) == 2 and batch[1].means.shape == (3, 3)
    bf16 = ObservationModel.load(path, precision='bf16').predict(cloud)
    assert np.abs(bf16.means - mog.means).max() < 0.5  # bf16 autocast stays close


def test_heading_model_runs_every_candidate_through_the_network(tmp_path):
    from mesh_mcl_ros.walls import direction_histogram
    from mesh_mcl_ros.model.heading import canonicalize

    net, cfg = trained_like(heading='walls')
    walls = direction_histogram(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    meta = build_metadata(cfg, FINGERPRINT, 123.0, net.center.tolist(), float(net.scale), {},
                          walls)
    path = export_model(net, tmp_path / 'heading.pt', meta)
    model = ObservationModel.load(path, precision='fp32')
    assert model.heading_mode == 'walls'
    np.testing.assert_allclose(model.wall_histogram, walls)
    # a box room's scan: walls at 0 / 90 deg in the map, sensor turned by 0.4 rad
    rng = np.random.default_rng(3)
    u = rng.uniform(-1, 1, (3000, 2))
    side = rng.integers(0, 4, 3000)
    world = np.stack([np.where(side == 0, 3.0, np.where(side == 1, -3.0, 6 * u[:, 0])),
                      np.where(side == 2, 2.0, np.where(side == 3, -2.0, 4 * u[:, 0])),
                      1.2 * u[:, 1]], axis=1)
    c, s_ = np.cos(0.4), np.sin(0.4)
    sensor = (world @ np.array([[c, -s_, 0], [s_, c, 0], [0, 0, 1]])).astype(np.float32)
    mog = model.predict(sensor)
    k = cfg.model.num_hypotheses
    assert mog.yaws is not None and mog.num_components == 4 * k
    yaws = mog.yaws[::k]
    assert np.degrees(np.abs(np.angle(np.exp(1j * (yaws - 0.4)))).min()) < 2.0
    # each candidate's components are the eager network on the canonicalised scan
    prepared = ObservationModel(model.module, model.metadata, precision='fp32',
                                seed=0).prepare(sensor)
    fps, ball = grouping.group_cloud(prepared, cfg.model.sa_npoints, cfg.model.sa_radii,
                                     cfg.model.sa_nsamples)
    rotated = torch.from_numpy(canonicalize(prepared, yaws))
    with torch.no_grad():
        ref = net.forward_grouped(rotated, [torch.from_numpy(f)[None].expand(4, -1)
                                            for f in fps],
                                  [torch.from_numpy(b)[None].expand(4, -1, -1) for b in ball])
    np.testing.assert_allclose(mog.means, ref[0].reshape(-1, 3).numpy(), rtol=1e-4, atol=1e-4)
    assert mog.beta == pytest.approx(float(ref[3].max()), abs=1e-5)


def test_load_refuses_another_mesh(exported):
    _, _, path = exported
    other = 'cd' * 32
    with pytest.raises(ModelFileError) as info:
        ObservationModel.load(path, mesh_fingerprint=other)
    msg = str(info.value)
    assert FINGERPRINT[:16] in msg and other[:16] in msg and 'train' in msg


def test_load_refuses_files_that_are_not_models(tmp_path):
    junk = tmp_path / 'junk.pt'
    junk.write_bytes(b'not a zip archive at all')
    with pytest.raises(ModelFileError, match='not a TorchScript'):
        ObservationModel.load(junk)
    plain = tmp_path / 'plain.pt'
    torch.jit.save(torch.jit.script(torch.nn.Linear(3, 3)), str(plain))
    with pytest.raises(ModelFileError, match='not a mesh_mcl_ros'):
        ObservationModel.load(plain)
    with pytest.raises(ModelFileError, match='does not exist'):
        ObservationModel.load(tmp_path / 'missing.pt')


def test_predict_rejects_bad_input(exported):
    _, _, path = exported
    model = ObservationModel.load(path, precision='fp32')
    bad = [np.zeros((0, 3), np.float32), np.full((50, 3), np.nan, np.float32),
           np.zeros((50, 2), np.float32), np.zeros(30, np.float32),
           np.array([[1.0, 2.0, np.inf]] * 10, np.float32),
           np.full((20, 3), 500.0, np.float32), np.array([['a', 'b', 'c']])]
    for cloud in bad:
        with pytest.raises(InputError):
            model.predict(cloud)
    cloud = np.random.default_rng(0).normal(size=(100, 3)).astype(np.float32) + 2.0
    cloud[::3] = np.nan
    prepared = model.prepare(cloud)
    assert prepared.shape == (256, 3) and np.isfinite(prepared).all()
    assert len(np.unique(prepared, axis=0)) == np.sum(~np.isnan(cloud[:, 0]))
    big = np.random.default_rng(1).normal(size=(5000, 3)).astype(np.float32) + 2.0
    sub = model.prepare(big)
    assert len(np.unique(sub, axis=0)) == 256  # a subset without replacement


def test_loading_a_model_of_a_georeferenced_mesh_warns(tmp_path, caplog):
    """The network's positions are float32: a model trained on a mesh far from the origin
    (survey coordinates) is warned about when it is loaded, not only when it was trained."""
    from mesh_mcl_ros.config import Config
    from mesh_mcl_ros.model import build_metadata, build_model, export_model, ObservationModel
    from test_model import tiny_model_config

    cfg = Config()
    cfg.model = tiny_model_config()
    for center, warned in (([2.6e6, 1.2e6, 400.0], True), ([12.0, -3.0, 1.0], False)):
        caplog.clear()
        path = export_model(build_model(cfg.model), tmp_path / f'm{int(warned)}.pt',
                            build_metadata(cfg, 'f' * 64, 100.0, center, 10.0))
        caplog.set_level('WARNING')
        ObservationModel.load(path, warmup=False)
        assert ('0.25 m apart there' in caplog.text) == warned
