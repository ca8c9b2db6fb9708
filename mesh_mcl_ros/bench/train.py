"""``train`` benchmark group: training throughput with data generation included.

``train_samples_per_s``: full training steps (default model and config: batch 16, bf16
autocast where supported, one spawned data worker simulating apartment scans and computing the
grouping indices) -- batches per second x 16, timed after a warm-up step so that worker start-up
and scene construction are excluded. Also ``train_step_s`` (one optimiser step on a ready batch,
network only) and ``data_batch_s`` (one batch simulated and grouped in this process).
"""

from __future__ import annotations

import tempfile
import time

import numpy as np
import torch

from mesh_mcl_ros.config import Config
from mesh_mcl_ros.data import batch_rng, BuildingSource, make_batch

#: World whose scans are simulated.
BENCH_WORLD = 'apartment'


def run(quick: bool) -> dict:
    from mesh_mcl_ros.train import Trainer
    from mesh_mcl_ros.worlds import load_building_mesh

    steps = 3 if quick else 12
    threads = torch.get_num_threads()
    cfg = Config()
    cfg.train.val_size = 0
    source = BuildingSource(load_building_mesh(BENCH_WORLD), cfg)
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, tmp, source, progress=False)
        trainer.setup()
        scene = trainer.scene
        t0 = time.perf_counter()
        batch = make_batch(scene, cfg.model, cfg.train.batch_size, batch_rng(0, 0, 0, 0))
        data_s = time.perf_counter() - t0
        trainer.train_step(batch)
        t0 = time.perf_counter()
        for _ in range(max(steps // 3, 1)):
            trainer.train_step(batch)
        step_s = (time.perf_counter() - t0) / max(steps // 3, 1)
        batches = iter(trainer.make_loader())
        trainer.train_step(next(batches))  # warm-up: worker start, scene build
        t0 = time.perf_counter()
        for _ in range(steps):
            trainer.train_step(next(batches))
        elapsed = time.perf_counter() - t0
        batches._shutdown_workers()
        loss_finite = bool(np.isfinite(trainer.train_step(batch)))
    train_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    return {
        'train_samples_per_s': steps * cfg.train.batch_size / elapsed,
        'train_step_s': step_s,
        'data_batch_s': data_s,
        'train_precision': trainer.precision,
        'train_workers': cfg.train.num_workers,
        'train_threads': train_threads,
        'train_loss_finite': loss_finite,
    }
