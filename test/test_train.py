"""Trainer: loss goes down, resume is exact, checkpoints are checked, DDP syncs, CLI works."""

from __future__ import annotations

import dataclasses
import os
import socket

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from mesh_mcl_ros.config import Config
from mesh_mcl_ros.data import make_batch, Scene, SimulatedScans
from mesh_mcl_ros.errors import ConfigError, ModelFileError
from mesh_mcl_ros.geometry import quat_from_yaw, rotation, yaw_of
from mesh_mcl_ros.walls import direction_histogram
from mesh_mcl_ros.model.observation import ObservationModel
from mesh_mcl_ros.train import (checkpoint_config, export_checkpoint, read_checkpoint,
                                resume_changes, Trainer)
from test_model import tiny_model_config


class BoxRoomSource:
    """Stub scene: an L-shaped pair of boxes ray-cast analytically (no mesh / lidar layer).

    A 6 x 4 x 2.5 m room with a 1 x 1 m pillar at (4.5, 1.0); ``num_rays`` fixed directions
    (a Fibonacci sphere); poses uniform over the free floor at 0.7 m, heading +x (or a random
    yaw), so that a tiny network learns the position within a hundred steps.
    """

    size = np.array([6.0, 4.0, 2.5])
    pillar = np.array([[4.0, 0.5, 0.0], [5.0, 1.5, 2.5]])

    def __init__(self, num_points: int = 256, num_rays: int = 400,
                 fingerprint: str = 'box' + '0' * 61, random_yaw: bool = False) -> None:
        self.num_points = num_points
        self.random_yaw = random_yaw
        i = np.arange(num_rays) + 0.5
        z = 1 - 2 * i / num_rays
        phi = np.pi * (1 + 5 ** 0.5) * i
        r = np.sqrt(1 - z * z)
        self.dirs = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
        self.fingerprint = fingerprint

    def build(self) -> Scene:
        walls = direction_histogram(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
        return Scene(self.sample, self.simulate, self.fingerprint,
                     float(np.prod(self.size)), np.stack([np.zeros(3), self.size]),
                     wall_histogram=walls)

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        out = []
        while len(out) < n:
            p = np.array([rng.uniform(0.3, 5.7), rng.uniform(0.3, 3.7), 0.7])
            if not (np.all(p[:2] > self.pillar[0, :2] - 0.2)
                    and np.all(p[:2] < self.pillar[1, :2] + 0.2)):
                out.append(p)
        pos = np.array(out)
        quat = quat_from_yaw(rng.uniform(-np.pi, np.pi, n) if self.random_yaw else np.zeros(n))
        return np.concatenate([pos, quat], axis=1)

    def simulate(self, poses: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        scans = []
        for pose in poses:
            d = rotation(pose).apply(self.dirs)
            t = self._room(pose[:3], d)
            t = np.minimum(t, self._box(pose[:3], d))
            local = self.dirs * (t + rng.normal(0, 0.01, len(t)))[:, None]
            keep = rng.choice(len(local), self.num_points, replace=False)
            scans.append(local[keep])
        return np.asarray(scans, dtype=np.float32)

    def _room(self, p: np.ndarray, d: np.ndarray) -> np.ndarray:
        with np.errstate(divide='ignore'):
            t_hi = (self.size - p) / d
            t_lo = -p / d
        t = np.where(d > 0, t_hi, t_lo)
        return np.min(np.where(np.isfinite(t) & (t > 0), t, np.inf), axis=1)

    def _box(self, p: np.ndarray, d: np.ndarray) -> np.ndarray:
        with np.errstate(divide='ignore', invalid='ignore'):
            t1 = (self.pillar[0] - p) / d
            t2 = (self.pillar[1] - p) / d
        tmin = np.nanmax(np.minimum(t1, t2), axis=1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=1)
        return np.where((tmax >= tmin) & (tmin > 0), tmin, np.inf)


def tiny_config(**train) -> Config:
    cfg = Config()
    cfg.model = tiny_model_config()
    cfg.train.batch_size = 8
    cfg.train.steps_per_epoch = 5
    cfg.train.epochs = 2
    cfg.train.val_size = 16
    cfg.train.num_workers = 0
    cfg.train.lr = 1e-3
    cfg.train.precision = 'fp32'
    cfg.train.torch_threads = 1  # the CI machine's 2 cores are shared: no OpenMP spinning
    cfg.train.confidence_warmup_steps = 0
    # the paper's recipe (sensor-frame scans simulated on the fly, Adam, constant lr); the
    # CPU recipe is heading_config() below
    cfg.heading.mode = 'off'
    cfg.train.cache_size = 0
    cfg.train.schedule = 'constant'
    cfg.train.warmup_steps = 0
    cfg.train.weight_decay = 0.0
    cfg.train.noise_scale_max = 1.0
    cfg.train.dropout_max = 0.0
    for k, v in train.items():
        setattr(cfg.train, k, v)
    return cfg


def test_stub_scene_and_dataset_are_seeded():
    cfg = tiny_config()
    src = BoxRoomSource()
    scene = src.build()
    rng = np.random.default_rng(0)
    poses = scene.sample_poses(4, rng)
    scans = scene.simulate(poses, rng)
    # Every simulated point lies inside the room (in the map frame).
    world = np.stack([rotation(p).apply(s) + p[:3] for p, s in zip(poses, scans)])
    assert world.min() > -0.05 and (world.max(axis=(0, 1)) < src.size + 0.05).all()
    a = next(iter(SimulatedScans(src, cfg, start_epoch=3)))
    b = next(iter(SimulatedScans(src, cfg, start_epoch=3)))
    c = next(iter(SimulatedScans(src, cfg, start_epoch=4)))
    assert (a['epoch'], a['step']) == (3, 0)
    torch.testing.assert_close(a['points'], b['points'])
    assert not torch.equal(a['points'], c['points'])
    batch = make_batch(scene, cfg.model, 3, np.random.default_rng(1))
    assert batch['points'].shape == (3, 256, 3) and batch['gt'].shape == (3, 3)
    assert [f.shape for f in batch['fps']] == [(3, 64), (3, 16), (3, 4)]
    assert [b.shape[-1] for b in batch['ball']] == [8, 8, 8]


def test_training_lowers_the_loss_and_exports(tmp_path):
    # 200 steps of the confidence decoder on the stub room (heading fixed): it localises.
    cfg = tiny_config(steps_per_epoch=50, epochs=4, precision='auto', val_size=32)
    cfg.model.sa_npoints = [128, 64, 32]
    result = Trainer(cfg, tmp_path, BoxRoomSource(), progress=False).run()
    losses = [row['train_loss'] for row in result.history]
    errors = [row['val_mean_error_m'] for row in result.history]
    assert len(losses) == 4
    assert losses[-1] < losses[0] - 1.5, losses
    # Metres, MAP estimate vs ground truth; guessing the room centre gives about 1.6 m.
    assert errors[-1] < 1.2 and errors[-1] < errors[0] - 0.4, errors
    assert result.history[-1]['val_recall@1'] >= 0.5, result.history[-1]
    for name in ('config.yaml', 'checkpoint.pt', 'train_log.csv', 'learning_curve.png',
                 'model.pt'):
        assert (tmp_path / name).is_file(), name
    assert (tmp_path / 'train_log.csv').read_text().count('\n') == 5
    model = ObservationModel.load(tmp_path / 'model.pt', mesh_fingerprint='box' + '0' * 61)
    assert model.metadata['training']['epochs'] == 4
    # The exported file localises like the trainer's validation did.
    scene = BoxRoomSource().build()
    rng = np.random.default_rng(9)
    poses = scene.sample_poses(16, rng)
    mogs = model.predict_batch(list(scene.simulate(poses, rng)))
    err = [np.linalg.norm(m.map_estimate() - p[:3]) for m, p in zip(mogs, poses)]
    assert np.mean(err) < 1.5, err


def box_room_map():
    """The stub room as a mesh (room box + pillar), for the map verification."""
    import trimesh

    from mesh_mcl_ros.mesh.scene import MeshMap

    room = trimesh.creation.box(extents=BoxRoomSource.size)
    room.apply_translation(BoxRoomSource.size / 2)
    lo, hi = BoxRoomSource.pillar
    pillar = trimesh.creation.box(extents=hi - lo)
    pillar.apply_translation((lo + hi) / 2)
    return MeshMap.from_trimesh(trimesh.util.concatenate([room, pillar]))


def held_out_at_true_heading(model_path, src: BoxRoomSource, n: int = 24):
    """The exported model, ``n`` held-out scans of the stub room with their true yaws, and
    the MAP position error (m) of each scan predicted at its true heading."""
    scene = src.build()
    rng = np.random.default_rng(9)
    poses = scene.sample_poses(n, rng)
    scans = list(scene.simulate(poses, rng))
    truth = [np.array([yaw_of(p[3:])]) for p in poses]
    model = ObservationModel.load(model_path, mesh_fingerprint=src.fingerprint,
                                  mesh_map=box_room_map())
    known = model.predict_batch(scans, truth)
    err = np.array([np.linalg.norm(m.map_estimate() - p[:3]) for m, p in zip(known, poses)])
    return model, scans, truth, err


def test_cpu_recipe_localises_scans_at_any_heading(tmp_path):
    # The heading-canonical recipe (issue 9): cached scans at random headings, shown
    # map-aligned; the exported file searches the heading, the map verification picks it.
    # 8 x 50 steps: with 4 x 50 the share within 1 m was 0.38-0.42 on an AVX2 machine (fp32,
    # and bf16 emulated) and passed only where the CPU has native bf16; 8 x 50 gave 0.83-0.92
    cfg = tiny_config(steps_per_epoch=50, epochs=8, precision='auto', val_size=32,
                      cache_size=400, confidence_warmup_steps=50)
    cfg.model.sa_npoints = [128, 64, 32]
    cfg.heading.mode = 'walls'
    src = BoxRoomSource(random_yaw=True)
    result = Trainer(cfg, tmp_path, src, progress=False).run()
    last = result.history[-1]
    assert (tmp_path / 'scan_cache.npz').is_file()
    assert last['confidence_loss'] == 1            # the gate was trained, negatives included
    assert 'val_heading_ok' in last
    model, scans, truth, err = held_out_at_true_heading(tmp_path / 'model.pt', src)
    assert model.heading_mode == 'walls'
    # at the true heading the network localises the map-aligned scan (the canonical task) ...
    assert np.mean(err) < 1.2 and np.mean(err < 1.0) >= 0.5, err
    # ... and the heading search hands it candidates of which one is the truth, each with its
    # own components
    searched = model.predict_batch(scans)
    for m, t in zip(searched, truth):
        assert m.groups is not None and m.yaws is not None
        assert m.num_components % cfg.model.num_hypotheses == 0
    found = [np.abs(np.angle(np.exp(1j * (model.candidate_yaws(model.prepare(s)) - t)))).min()
             for s, t in zip(scans, truth)]
    assert np.mean(np.degrees(found) < 5.0) >= 0.7, np.degrees(found)
    # (which candidate wins needs a better-trained gate than 400 steps of a tiny network;
    # the apartment model's figures are in docs/training/)


def test_confidence_warmup_leaves_the_gate_untouched(tmp_path):
    def beta_weights(warmup: int) -> tuple[torch.Tensor, torch.Tensor]:
        trainer = Trainer(tiny_config(epochs=1, steps_per_epoch=3, val_size=0,
                                      confidence_warmup_steps=warmup),
                          tmp_path / str(warmup), BoxRoomSource(), progress=False,
                          export=False)
        trainer.setup()
        before = trainer.net.decoder.beta_head.weight.detach().clone()
        trainer.run()
        return before, trainer.net.decoder.beta_head.weight.detach()

    before, after = beta_weights(warmup=5)  # three steps, all in the warm-up: plain MoG NLL
    torch.testing.assert_close(before, after, rtol=0, atol=0)
    before, after = beta_weights(warmup=0)  # no warm-up: Eq. 3 trains the gate at once
    assert (before - after).abs().max() > 1e-4
    # The switch waits until the MoG beats the uniform 1/V (log V = log 60 m^3 = 4.09 here).
    trainer = Trainer(tiny_config(epochs=1, steps_per_epoch=4, val_size=0,
                                  confidence_warmup_steps=2), tmp_path / 'switch',
                      BoxRoomSource(), progress=False, export=False)
    trainer.run()
    assert trainer.nll_ema is not None and trainer.confidence_on == (trainer.nll_ema < 4.0943)
    assert trainer.history[0]['confidence_loss'] == int(trainer.confidence_on)


def test_resume_reproduces_the_uninterrupted_run(tmp_path):
    def cfg(epochs: int) -> Config:  # the warm-up state (NLL running mean) crosses epochs
        return tiny_config(epochs=epochs, confidence_warmup_steps=3)

    full = Trainer(cfg(2), tmp_path / 'full', BoxRoomSource(), progress=False)
    full.run()
    Trainer(cfg(1), tmp_path / 'split', BoxRoomSource(), progress=False).run()
    resumed = Trainer(cfg(2), tmp_path / 'split', BoxRoomSource(), resume=True,
                      progress=False)
    resumed.run()
    assert resumed.nll_ema == full.nll_ema and resumed.confidence_on == full.confidence_on
    a, b = full.net.state_dict(), resumed.net.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert [r['train_loss'] for r in full.history] == [r['train_loss'] for r in resumed.history]
    # mesh-mcl export from the checkpoint gives the same network as the trainer's export.
    out = export_checkpoint(tmp_path / 'split' / 'checkpoint.pt', tmp_path / 'again.pt')
    m1 = ObservationModel.load(out, precision='fp32')
    m2 = ObservationModel.load(tmp_path / 'full' / 'model.pt', precision='fp32')
    cloud = BoxRoomSource().build().simulate(
        BoxRoomSource().build().sample_poses(1, np.random.default_rng(2)),
        np.random.default_rng(3))[0]
    np.testing.assert_allclose(m1.predict(cloud).means, m2.predict(cloud).means, rtol=1e-6)
    # ... and the same training record (one function writes both)
    from mesh_mcl_ros.model.export import load_exported
    t1 = load_exported(out)[1]['training']
    assert t1 == load_exported(tmp_path / 'full' / 'model.pt')[1]['training']
    assert t1['epochs'] == 2 and t1['precision'] == 'fp32' and 'val_recall@1' in t1


def test_the_model_file_says_which_precisions_trained_it_and_a_switch_is_warned(
        tmp_path, caplog):
    """A resume where ``train.precision`` resolves otherwise (``auto`` on another CPU) is
    warned about, and the metadata's ``training.precision`` lists both, in order."""
    from mesh_mcl_ros.model.export import load_exported

    Trainer(tiny_config(epochs=1), tmp_path / 'run', BoxRoomSource(), progress=False).run()
    _, meta = load_exported(tmp_path / 'run' / 'model.pt')
    assert meta['training']['precision'] == 'fp32'
    cfg = tiny_config(epochs=2)
    cfg.train.precision = 'bf16'
    with caplog.at_level('WARNING'):
        Trainer(cfg, tmp_path / 'run', BoxRoomSource(), resume=True, progress=False).run()
    assert 'trained in fp32; here train.precision=bf16 resolves to bf16' in caplog.text
    _, meta = load_exported(tmp_path / 'run' / 'model.pt')
    assert meta['training']['precision'] == 'fp32+bf16'
    out = export_checkpoint(tmp_path / 'run' / 'checkpoint.pt', tmp_path / 'again.pt')
    assert load_exported(out)[1]['training']['precision'] == 'fp32+bf16'
    # back in fp32: a third entry, warned again; a resume with nothing left to train adds none
    cfg = tiny_config(epochs=3)
    caplog.clear()
    with caplog.at_level('WARNING'):
        Trainer(cfg, tmp_path / 'run', BoxRoomSource(), resume=True, progress=False).run()
    assert 'trained in fp32+bf16; here train.precision=fp32' in caplog.text
    assert load_exported(tmp_path / 'run' / 'model.pt')[1]['training']['precision'] == \
        'fp32+bf16+fp32'
    cfg.train.precision = 'bf16'
    caplog.clear()
    with caplog.at_level('WARNING'):
        Trainer(cfg, tmp_path / 'run', BoxRoomSource(), resume=True, progress=False).run()
    assert 'resolves to' not in caplog.text
    assert load_exported(tmp_path / 'run' / 'model.pt')[1]['training']['precision'] == \
        'fp32+bf16+fp32'


def test_a_checkpoint_older_than_the_precision_record_says_what_it_knows():
    from mesh_mcl_ros.train import saved_precisions

    assert saved_precisions({'config': {'train': {'precision': 'fp32'}}}) == ['fp32']
    assert saved_precisions({'config': {'train': {'precision': 'auto'}}}) == ['unknown']
    assert saved_precisions({'precisions': ['bf16'], 'config': {}}) == ['bf16']


def test_checkpoints_older_than_a_model_key_keep_what_it_meant_then():
    old = Config().to_dict()
    del old['model']['hypothesis_heads']           # written before the key existed
    assert Config.from_dict(checkpoint_config(old)).model.hypothesis_heads == 'shared'
    new = Config()
    new.model.hypothesis_heads = 'separate'
    assert Config.from_dict(checkpoint_config(new.to_dict())).model.hypothesis_heads == \
        'separate'


def test_checkpoints_with_a_removed_key_resume_only_if_it_was_off():
    """A checkpoint written while train.wta_decay_steps existed (off: 0) must still load --
    the FZK-Haus run could not be resumed for this -- and one that used it must be refused."""
    old = Config().to_dict()
    old['train']['wta_decay_steps'] = 0
    cfg = Config.from_dict(checkpoint_config(old))
    assert cfg.to_dict() == Config().to_dict()
    old['train']['wta_decay_steps'] = 500
    with pytest.raises(ConfigError, match='wta_decay_steps=500'):
        checkpoint_config(old)


def test_foreign_or_corrupt_checkpoints_are_refused(tmp_path):
    Trainer(tiny_config(epochs=1), tmp_path, BoxRoomSource(), progress=False).run()
    ckpt = tmp_path / 'checkpoint.pt'
    assert read_checkpoint(ckpt)['epoch'] == 1
    other = BoxRoomSource(fingerprint='f' * 64)
    with pytest.raises(ModelFileError, match='another mesh|not on this one'):
        Trainer(tiny_config(epochs=2), tmp_path, other, resume=True, progress=False).run()
    changed = tiny_config(epochs=2)
    changed.model.num_hypotheses = 4
    changed.train.lr = 3e-4
    before = (tmp_path / 'config.yaml').read_text()
    with pytest.raises(ModelFileError, match=r'model.num_hypotheses 3 there, 4 now; '
                                             r'train.lr 0.001 there, 0.0003 now'):
        Trainer(changed, tmp_path, BoxRoomSource(), resume=True, progress=False).run()
    assert (tmp_path / 'config.yaml').read_text() == before   # the refused config not written
    # where it runs and the run-time heading search may change; the epoch count too
    moved = tiny_config(epochs=1)
    moved.train.torch_threads, moved.heading.verify, moved.model.inference_threads = 2, False, 2
    assert resume_changes(tiny_config(epochs=1).to_dict(), moved.to_dict()) == []
    moved.floors.min_clearance_m = 2.5
    assert [k for k, _, _ in resume_changes(tiny_config().to_dict(), moved.to_dict())] == \
        ['floors.min_clearance_m']
    ckpt.write_bytes(ckpt.read_bytes()[:1000])
    with pytest.raises(ModelFileError, match='not a readable checkpoint'):
        read_checkpoint(ckpt)
    torch.save({'weights': torch.zeros(3)}, ckpt)
    with pytest.raises(ModelFileError, match='not a mesh_mcl_ros training checkpoint'):
        Trainer(tiny_config(epochs=2), tmp_path, BoxRoomSource(), resume=True,
                progress=False).run()
    with pytest.raises(ModelFileError, match='does not exist'):
        read_checkpoint(tmp_path / 'nothing.pt')


def _ddp_worker(rank: int, world: int, port: int, out: str, cache_size: int = 0) -> None:
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank),
                      MASTER_ADDR='127.0.0.1', MASTER_PORT=str(port))
    torch.set_num_threads(1)
    trainer = Trainer(tiny_config(epochs=1, steps_per_epoch=2, val_size=0,
                                  cache_size=cache_size), out,
                      BoxRoomSource(), progress=False, export=False)
    trainer.run()
    torch.save(trainer.net.state_dict(), os.path.join(out, f'rank{rank}.pt'))
    torch.distributed.destroy_process_group()


def test_ddp_two_process_step_on_gloo(tmp_path):
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        port = s.getsockname()[1]
    mp.spawn(_ddp_worker, args=(2, port, str(tmp_path)), nprocs=2, join=True)
    r0 = torch.load(tmp_path / 'rank0.pt', weights_only=True)
    r1 = torch.load(tmp_path / 'rank1.pt', weights_only=True)
    params = [k for k in r0 if 'running_' not in k and 'num_batches' not in k]
    for k in params:  # BatchNorm statistics stay per rank; weights are synchronised
        assert torch.equal(r0[k], r1[k]), k  # gradients were averaged across the ranks
    single = Trainer(tiny_config(epochs=1, steps_per_epoch=2, val_size=0), tmp_path / 'one',
                     BoxRoomSource(), progress=False, export=False)
    single.run()
    s0 = single.net.state_dict()
    assert any(not torch.equal(s0[k], r0[k]) for k in params if 'weight' in k)
    # Only rank 0 writes the training folder.
    assert (tmp_path / 'checkpoint.pt').is_file() and (tmp_path / 'train_log.csv').is_file()
    assert read_checkpoint(tmp_path / 'checkpoint.pt')['epoch'] == 1


def test_ddp_ranks_share_one_scan_cache(tmp_path):
    """With the scan cache, rank 0 writes it and rank 1 reads it: one file, no leftovers,
    and the ranks still train in step."""
    from mesh_mcl_ros.cached_data import CACHE_NAME

    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        port = s.getsockname()[1]
    mp.spawn(_ddp_worker, args=(2, port, str(tmp_path), 16), nprocs=2, join=True)
    assert sorted(p.name for p in tmp_path.glob('*.npz')) == [CACHE_NAME]
    r0 = torch.load(tmp_path / 'rank0.pt', weights_only=True)
    r1 = torch.load(tmp_path / 'rank1.pt', weights_only=True)
    assert all(torch.equal(r0[k], r1[k]) for k in r0 if 'running_' not in k
               and 'num_batches' not in k)


def test_cli_train_and_export_a_mesh_file(tmp_path, capsys):
    import json

    import trimesh

    from mesh_mcl_ros import cli

    box = trimesh.creation.box(extents=[8.0, 6.0, 3.0])
    box.apply_translation([4.0, 3.0, 1.5])
    box.export(tmp_path / 'box.ply')
    tiny = ['model.sa_npoints=[64,16,4]', 'model.sa_nsamples=[8,8,8]',
            'model.sa_mlps=[[16,16,32],[32,32,32],[32,32,32]]', 'model.global_mlp=[32,32]',
            'model.d_model=32', 'model.num_heads=2', 'model.num_layers=1',
            'model.dim_feedforward=64', 'model.num_points=256', 'preprocess.num_points=256',
            'sensor.sim_azimuth_steps=90', 'train.val_size=8', 'train.batch_size=4',
            'train.num_workers=0', 'train.torch_threads=1', 'floors.check_normals=false',
            'train.cache_size=64', 'train.clutter_variants=1']
    out = tmp_path / 'run'
    rc = cli.main(['train', '--mesh', str(tmp_path / 'box.ply'), '--out', str(out),
                   '--epochs', '1', '--steps-per-epoch', '2', '--set', *tiny, '--json'])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary['history'][0]['epoch'] == 1 and summary['parameters'] > 0
    saved = Config.load(out / 'config.yaml')
    assert saved.model.sa_npoints == [64, 16, 4] and saved.train.steps_per_epoch == 2
    rc = cli.main(['export', '--checkpoint', str(out / 'checkpoint.pt'),
                   '--out', str(tmp_path / 'exported.pt')])
    assert rc == 0
    (tmp_path / 'models').mkdir()                  # folders: the training run's, the output
    assert cli.main(['export', '--checkpoint', str(out), '--out', str(tmp_path / 'models')]) == 0
    assert ObservationModel.load(tmp_path / 'models' / 'model.pt', warmup=False).metadata[
        'training']['confidence_trained'] in (True, False)
    a = ObservationModel.load(out / 'model.pt', warmup=False)
    b = ObservationModel.load(tmp_path / 'exported.pt', warmup=False)
    assert a.mesh_fingerprint == b.mesh_fingerprint and a.volume_m3 == b.volume_m3 > 0
    # The folder now holds a run: training into it again without --resume is refused
    # before anything is touched, --resume with no run is refused, --overwrite starts anew.
    log_before = (out / 'train_log.csv').read_text()
    again = ['train', '--mesh', str(tmp_path / 'box.ply'), '--out', str(out), '--epochs', '1',
             '--steps-per-epoch', '2', '--set', *tiny]
    capsys.readouterr()
    assert cli.main(again) == 1
    assert 'holds a training run at epoch 1' in capsys.readouterr().err
    assert (out / 'train_log.csv').read_text() == log_before
    assert cli.main([*again[:4], str(tmp_path / 'empty'), *again[5:], '--resume']) == 1
    assert 'nothing to resume' in capsys.readouterr().err
    assert cli.main([*again, '--overwrite']) == 0
    # A checkpoint that is not one is refused with exit code 1 and a message.
    (tmp_path / 'bad.pt').write_bytes(b'nonsense')
    assert cli.main(['export', '--checkpoint', str(tmp_path / 'bad.pt'),
                     '--out', str(tmp_path / 'x.pt')]) == 1
    assert 'not a readable checkpoint' in capsys.readouterr().err


def test_training_curves_plot_compares_runs_over_wall_clock(tmp_path):
    from mesh_mcl_ros.plots.training_curves import main, read_log

    for name, secs in (('a', 60.0), ('b', 120.0)):
        (tmp_path / f'{name}.csv').write_text(
            'epoch,seconds,val_recall@1,val_mean_error_m\n'
            f'1,{secs},0.1,5.0\n2,{secs},0.4,2.5\n')
    log = read_log(tmp_path / 'b.csv')
    np.testing.assert_allclose(np.cumsum(log['seconds']) / 60.0, [2.0, 4.0])
    out = tmp_path / 'curves.png'
    assert main(['--run', f'a={tmp_path / "a.csv"}', '--run', f'b={tmp_path / "b.csv"}',
                 '--offset-min', 'b=2.5', '--out', str(out)]) == 0
    assert out.stat().st_size > 10_000
    with pytest.raises(SystemExit):
        main(['--run', 'no-equals-sign', '--out', str(out)])


def test_diffusion_head_trains_on_the_cpu_recipe_and_exports(tmp_path):
    # The paper's diffusion baseline (Sec. IV-B), trained with the shipped recipe (cached
    # scans, map-aligned heading): the trainer must call its loss like the decoder's.
    # (a denoiser needs more steps than the decoder: 200 leave it at 2.7 m, 750 below 1 m)
    cfg = tiny_config(steps_per_epoch=250, epochs=3, precision='auto', val_size=16,
                      cache_size=400, confidence_warmup_steps=50)
    cfg.model.sa_npoints = [128, 64, 32]
    cfg.model.head = 'diffusion'
    cfg.model.confidence = False
    cfg.heading.mode = 'walls'
    src = BoxRoomSource(random_yaw=True)
    result = Trainer(cfg, tmp_path, src, progress=False).run()
    losses = [row['train_loss'] for row in result.history]
    assert losses[-1] < 0.5 * losses[0], losses
    assert result.history[-1]['confidence_loss'] == 0   # no gate, no wrong-heading negatives
    model, _, _, err = held_out_at_true_heading(tmp_path / 'model.pt', src)
    assert model.head == 'diffusion'
    # guessing the room centre gives about 1.6 m
    assert np.mean(err) < 1.2, err


def test_volume_rule_scales_steps_and_scans_with_the_building_not_twice():
    from mesh_mcl_ros.train import volume_scale
    tc = Config().train  # the recipe: 1,250 m^3 reference, cap 2
    assert [volume_scale(tc, v) for v in (387.0, 1233.0, 1875.0, 9102.0)] == [1, 1, 1.5, 2]
    tc.volume_scale_max = 1.0
    assert volume_scale(tc, 9102.0) == 1.0


def test_trainer_applies_the_volume_rule_once(tmp_path):
    import yaml
    from mesh_mcl_ros.cached_data import CACHE_NAME
    # the stub room is 60 m^3: a 30 m^3 reference doubles epochs and cached scans
    cfg = tiny_config(epochs=1, steps_per_epoch=2, val_size=0, cache_size=16,
                      clutter_variants=0, clutter_fraction=0.0, volume_reference_m3=30.0)
    trainer = Trainer(cfg, tmp_path, BoxRoomSource(), progress=False)
    trainer.run()
    assert trainer.volume_scale == 2.0 and len(trainer.history) == 2
    with np.load(tmp_path / CACHE_NAME) as cache:
        assert cache['points'].shape[0] == 32
    saved = yaml.safe_load((tmp_path / 'config.yaml').read_text())['train']
    assert (saved['epochs'], saved['cache_size']) == (1, 16)  # the config as given
    meta = ObservationModel.load(tmp_path / 'model.pt').metadata['training']
    assert (meta['epochs'], meta['volume_scale'], meta['cache_size']) == (2, 2.0, 32)
    again = Trainer(cfg, tmp_path, BoxRoomSource(), resume=True, progress=False)
    again.run()  # resumed at epoch 2 of 2: nothing left, the rule is not applied twice
    assert len(again.history) == 2


@pytest.mark.parametrize('key,value', [('preprocess.num_points', 40000),
                                       ('train.clutter_fraction', 1.5),
                                       ('train.dropout_max', 1.0), ('train.num_workers', -1),
                                       ('heading.negative_fraction', 1.0),
                                       ('heading.verify_temperature', 0.0),
                                       ('heading.verify_tau_m', 0.0),
                                       ('train.precision', 'fp8')])
def test_bad_training_values_are_refused_before_any_work(tmp_path, key, value):
    cfg = tiny_config()
    cfg.set(key, value)
    with pytest.raises(ConfigError, match=key.split('.')[1] if key != 'train.precision'
                       else 'precision'):
        Trainer(cfg, tmp_path, BoxRoomSource(), progress=False)
    assert not any(tmp_path.iterdir())


def test_a_gate_still_in_its_warm_up_is_reported(tmp_path, caplog):
    """The MoG NLL of a few steps does not beat log V: the gate never trained. The log says
    so and the model's metadata records it."""
    cfg = tiny_config(epochs=1, confidence_warmup_steps=2)
    caplog.set_level('WARNING')
    trainer = Trainer(cfg, tmp_path, BoxRoomSource(), progress=False)
    trainer.run()
    if trainer.confidence_on:
        pytest.fail('the tiny run beat log V in 5 steps; the scenario needs a slower start')
    assert 'the confidence gate is still untrained' in caplog.text
    model = ObservationModel.load(tmp_path / 'model.pt', warmup=False)
    assert model.metadata['training']['confidence_trained'] is False


def test_a_georeferenced_mesh_is_flagged(caplog):
    """float32 positions 0.25 m apart at Swiss LV95 coordinates: the trainer says so."""
    from mesh_mcl_ros.train import warn_far_from_origin
    with caplog.at_level('WARNING', logger='mesh_mcl_ros.train'):
        assert warn_far_from_origin(np.array([2.6e6, 1.2e6, 400.0]))
    assert '0.25 m apart' in caplog.text
    assert not warn_far_from_origin(np.array([120.0, -40.0, 3.0]))


def test_a_mesh_with_no_navigable_volume_is_refused_before_any_scan_is_simulated(tmp_path):
    """V = 0 (no floor column at the voxel centres): Eq. 3's 1/V would fail at the first
    confidence step, after the scan cache; refused at once, naming the setting."""
    from mesh_mcl_ros.errors import InputError

    class NoVolume(BoxRoomSource):
        def build(self):
            return dataclasses.replace(super().build(), volume_m3=0.0)

    cfg = tiny_config(cache_size=16, clutter_variants=0, clutter_fraction=0.0)
    with pytest.raises(InputError, match='volume.voxel_m'):
        Trainer(cfg, tmp_path / 'run', NoVolume(), progress=False).run()
    assert not (tmp_path / 'run').exists()


def test_the_learning_curve_draws_a_run_resumed_without_validation(tmp_path):
    """``--resume --set train.val_size=0`` (allowed on resume): the later rows have no
    validation keys; the curve leaves gaps instead of failing after every epoch."""
    from mesh_mcl_ros.train import plot_learning_curve

    history = [{'epoch': 1, 'train_loss': 3.0, 'val_recall@1': 0.2, 'val_recall@2': 0.4},
               {'epoch': 2, 'train_loss': 2.5}]
    plot_learning_curve(history, tmp_path / 'curve.png')
    assert (tmp_path / 'curve.png').stat().st_size > 1000


def test_overwrite_removes_the_old_run_but_keeps_the_scan_cache(tmp_path):
    """A run started with ``--overwrite`` and killed before its first checkpoint must not be
    resumable as the old run."""
    from mesh_mcl_ros.cached_data import CACHE_NAME
    from mesh_mcl_ros.commands.train import clear_run

    for name in ('checkpoint.pt', 'model.pt', 'train_log.csv', 'learning_curve.png',
                 CACHE_NAME, 'config.yaml'):
        (tmp_path / name).write_text('old')
    removed = clear_run(tmp_path)
    assert sorted(p.name for p in removed) == ['checkpoint.pt', 'learning_curve.png',
                                               'model.pt', 'train_log.csv']
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([CACHE_NAME, 'config.yaml'])


def test_the_cuda_generator_state_is_restored_per_rank():
    import torch

    from mesh_mcl_ros.train import cuda_rng_state

    states = [torch.tensor([0], dtype=torch.uint8), torch.tensor([1], dtype=torch.uint8)]
    assert cuda_rng_state(states, torch.device('cpu')) is None
    assert cuda_rng_state([], torch.device('cuda', 0)) is None
    assert cuda_rng_state(states, torch.device('cuda', 1), rank=1) is states[1]
    # a resume on more ranks than the checkpoint saved: that rank keeps its seed
    assert cuda_rng_state(states[:1], torch.device('cuda', 1), rank=1) is None


def test_overwrite_with_a_mesh_that_does_not_load_keeps_the_old_run(tmp_path, capsys):
    from mesh_mcl_ros import cli

    (tmp_path / 'checkpoint.pt').write_text('old')
    (tmp_path / 'model.pt').write_text('old')
    assert cli.main(['train', '--mesh', str(tmp_path / 'typo.ply'), '--out', str(tmp_path),
                     '--overwrite']) == 1
    assert 'typo.ply does not exist' in capsys.readouterr().err
    assert (tmp_path / 'checkpoint.pt').read_text() == (tmp_path / 'model.pt').read_text() \
        == 'old'
