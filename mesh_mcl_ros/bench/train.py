"""``train`` benchmark group: training throughput of the shipped recipe and of the paper's.

The CPU recipe (the defaults, issue 9): ``train_cache_scans_per_s`` -- scans simulated and
grouped per second while the scan cache is built (:data:`CACHE_SCANS` apartment scans; a full
cache of ``train.cache_size`` takes ``cache_size / rate``) -- and ``train_samples_per_s``:
optimiser steps on cached batches (the rotation about z included) x batch size, after a
warm-up step; ``train_step_s`` is one step on a ready batch.

The paper's recipe (``config/paper.yaml``: 4096 points, the full-size network, scans
simulated on the fly by one spawned data worker): ``train_samples_per_s_paper``,
``train_step_s_paper`` and ``data_batch_s_paper`` (one batch simulated and grouped in this
process). Both are measured in the same run, side by side.
"""

from __future__ import annotations

from pathlib import Path
import tempfile
import time

import numpy as np
import torch

from mesh_mcl_ros.config import Config
from mesh_mcl_ros.data import batch_rng, BuildingSource, make_batch

#: World whose scans are simulated.
BENCH_WORLD = 'apartment'
#: Scans in the benchmark's scan cache.
CACHE_SCANS = 256
#: The paper configuration file, relative to the repository root.
PAPER_CONFIG = Path(__file__).resolve().parents[2] / 'config' / 'paper.yaml'


def _paper_config() -> Config:
    if PAPER_CONFIG.is_file():
        return Config.load(PAPER_CONFIG)
    cfg = Config()   # an installed package without the config folder: the same values
    cfg = cfg.override(['preprocess.num_points=4096', 'model.num_points=4096',
                        'model.sa_npoints=[2048,512,64]', 'model.sa_nsamples=[8,16,16]',
                        'model.num_layers=4', 'heading.mode=off', 'train.cache_size=0'])
    return cfg


def _recipe(mesh, steps: int) -> dict:
    from mesh_mcl_ros.train import Trainer

    cfg = Config()
    cfg.train.val_size = 0
    cfg.train.cache_size = CACHE_SCANS
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, tmp, BuildingSource(mesh, cfg), progress=False)
        trainer.setup()
        trainer.out_dir.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        batches = iter(trainer.make_loader())
        first = next(batches)          # builds the cache
        cache_s = time.perf_counter() - t0
        trainer.train_step(first)
        t0 = time.perf_counter()
        for _ in range(steps):
            trainer.train_step(next(batches))
        elapsed = time.perf_counter() - t0
        t0 = time.perf_counter()
        trainer.train_step(first)
        step_s = time.perf_counter() - t0
        threads = torch.get_num_threads()
    return {
        'train_samples_per_s': steps * cfg.train.batch_size / elapsed,
        'train_step_s': step_s,
        'train_cache_scans_per_s': CACHE_SCANS / cache_s,
        'train_precision': trainer.precision,
        'train_threads': threads,
    }


def _paper(mesh, steps: int) -> dict:
    from mesh_mcl_ros.train import Trainer

    cfg = _paper_config()
    cfg.train.val_size = 0
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, tmp, BuildingSource(mesh, cfg), progress=False)
        trainer.setup()
        scene = trainer.scene
        t0 = time.perf_counter()
        batch = make_batch(scene, cfg.model, cfg.train.batch_size, batch_rng(0, 0, 0, 0))
        data_s = time.perf_counter() - t0
        trainer.train_step(batch)
        t0 = time.perf_counter()
        trainer.train_step(batch)
        step_s = time.perf_counter() - t0
        batches = iter(trainer.make_loader())
        trainer.train_step(next(batches))  # warm-up: worker start, scene build
        t0 = time.perf_counter()
        for _ in range(steps):
            trainer.train_step(next(batches))
        elapsed = time.perf_counter() - t0
        batches._shutdown_workers()
        loss_finite = bool(np.isfinite(trainer.train_step(batch)))
    return {
        'train_samples_per_s_paper': steps * cfg.train.batch_size / elapsed,
        'train_step_s_paper': step_s,
        'data_batch_s_paper': data_s,
        'train_workers_paper': cfg.train.num_workers,
        'train_loss_finite': loss_finite,
    }


def run(quick: bool) -> dict:
    from mesh_mcl_ros.worlds import load_building_mesh

    threads = torch.get_num_threads()
    mesh = load_building_mesh(BENCH_WORLD)
    try:
        out = _recipe(mesh, 10 if quick else 40)
        torch.set_num_threads(threads)
        out.update(_paper(mesh, 3 if quick else 12))
        out['train_recipe_vs_paper_speedup'] = (out['train_samples_per_s']
                                                / out['train_samples_per_s_paper'])
    finally:
        torch.set_num_threads(threads)
    return out
