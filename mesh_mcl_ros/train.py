"""The trainer (paper Sec. IV-C "Implementation Details": Adam, lr 1e-4, batch 16, 512 steps per
epoch, data simulated from the mesh only).

One :class:`Trainer` run writes into its output folder:

* ``config.yaml`` -- the resolved config;
* ``checkpoint.pt`` -- every ``train.checkpoint_every`` epochs (atomic: fsynced temporary
  file + ``os.replace``): model, optimizer, torch RNG state and each rank's CUDA one, next
  epoch, history, config, mesh fingerprint. ``--resume``
  continues from it exactly: the data of epoch ``e`` depend only on ``(train.seed, rank, e,
  step)`` (``mesh_mcl_ros.data``) and the torch RNG stream (dropout, diffusion noise) is
  restored, so a resumed run reproduces the uninterrupted run's weights;
* ``train_log.csv`` and ``learning_curve.png`` -- loss and validation place-recognition
  Recall@2/1/0.5 m (MAP estimate, paper Sec. IV-D) on a fixed seeded validation set;
* ``model.pt`` -- the TorchScript export at the end (``mesh_mcl_ros.model.export``).

Confidence warm-up (paper: silent): a confidence model is trained with the plain MoG NLL
(Eq. 2) for at least ``train.confidence_warmup_steps`` steps (0: no warm-up, Eq. 3 from the
first step) and until the running mean of
that NLL (EMA, :data:`WARMUP_EMA_DECAY`, averaged over DDP ranks) is below ``log V`` -- until
the MoG explains the ground truth better than the uniform ``1 / V`` -- then with Eq. 3. An
untrained, broad MoG explains it worse, so Eq. 3 from the start closes the gate (beta -> 0,
loss = log V) within a few dozen steps, and a closed gate starves the MoG of gradient
(observed on the apartment world: the loss sat at log V = 7.118). The switch state is part of
the checkpoint.

Precision: bf16 autocast on CPUs with AMX/AVX512-BF16 and on bf16-capable GPUs
(``train.precision = auto``), fp32 otherwise. Distributed data parallel: start with
``torchrun --nproc_per_node N -m mesh_mcl_ros.cli train ...``; gloo on CPU, nccl on CUDA; every
rank draws its own batches (the rank is part of the data seed), rank 0 validates and writes.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field, replace
import logging
import math
import os
from pathlib import Path
import sys
import time

import numpy as np
import torch
from torch import nn
import torch.distributed as dist
from torch.utils.data import DataLoader
from tqdm import tqdm

from mesh_mcl_ros.config import Config
from mesh_mcl_ros.data import SceneSource, SimulatedScans, validation_batches
from mesh_mcl_ros.errors import ConfigError, InputError, ModelFileError
from mesh_mcl_ros.geometry import yaw_of
from mesh_mcl_ros.model.candidates import prune, run_candidates
from mesh_mcl_ros.model.export import build_metadata, export_model
from mesh_mcl_ros.model.heading import heading_candidates, wrap
from mesh_mcl_ros.model.mog import MoG
from mesh_mcl_ros.model.network import build_model, count_parameters, FAR_FROM_ORIGIN_M
from mesh_mcl_ros.model.precision import autocast, PRECISIONS, resolve_precision

log = logging.getLogger(__name__)

#: ``format`` tag of checkpoints written by this trainer.
CHECKPOINT_FORMAT = 'mesh_mcl_ros.checkpoint'
CHECKPOINT_NAME = 'checkpoint.pt'
#: Most points per training scan: the scan cache stores point indices as int16.
MAX_CACHE_POINTS = 32767
MODEL_NAME = 'model.pt'
LOG_NAME = 'train_log.csv'
CURVE_NAME = 'learning_curve.png'
#: Radii of the per-epoch validation recall, metres.
VAL_RADII_M = (2.0, 1.0, 0.5)
#: Seed of the torch RNG used inside validation (diffusion sampling), kept apart from training.
VAL_TORCH_SEED = 12345
#: Decay of the running mean of the warm-up NLL (about the last 50 steps).
WARMUP_EMA_DECAY = 0.98
#: Values of ``train.schedule`` and ``heading.mode``.
SCHEDULES = ('constant', 'cosine')
GATE_LOSSES = ('detached', 'joint')
HEADING_MODES = ('walls', 'uniform', 'off')


@dataclass
class TrainResult:
    """What a finished run produced."""

    out_dir: Path
    model_path: Path | None
    history: list[dict] = field(default_factory=list)
    num_parameters: int = 0


class TrainStep(nn.Module):
    """Loss of one batch as a module's ``forward`` (what DDP wraps)."""

    def __init__(self, net: nn.Module, volume_m3: float, detach_gate: bool = False,
                 wta_weight: float = 0.0) -> None:
        super().__init__()
        self.net = net
        self.volume_m3 = float(volume_m3)
        self.detach_gate = bool(detach_gate)
        self.wta_weight = float(wta_weight)

    def forward(self, points: torch.Tensor, fps: list[torch.Tensor], ball: list[torch.Tensor],
                gt: torch.Tensor, use_confidence: bool = True,
                negative: torch.Tensor | None = None) -> torch.Tensor:
        return self.net.loss_grouped(points, fps, ball, gt, self.volume_m3,
                                     use_confidence, negative, self.detach_gate,
                                     self.wta_weight).mean()


def learning_rate(tc, step: int) -> float:
    """Learning rate of optimiser step ``step`` (0-based) under ``train.schedule``: constant
    (the paper), or linear warm-up over ``train.warmup_steps`` then cosine decay to
    ``lr_min_factor x lr`` at the last step."""
    if step < tc.warmup_steps:
        return tc.lr * (step + 1) / tc.warmup_steps
    if tc.schedule == 'constant':
        return tc.lr
    total = max(tc.epochs * tc.steps_per_epoch - tc.warmup_steps, 1)
    t = min(max(step - tc.warmup_steps, 0) / total, 1.0)
    floor = tc.lr * tc.lr_min_factor
    return floor + (tc.lr - floor) * 0.5 * (1.0 + math.cos(math.pi * t))


def volume_scale(tc, volume_m3: float) -> float:
    """The building-size factor of ``train.epochs`` and ``train.cache_size``
    (``TrainConfig.volume_reference_m3``): ``min(V / reference, volume_scale_max)``, never
    below 1; 1 when the reference is 0 or the cap is at most 1."""
    if tc.volume_reference_m3 <= 0 or tc.volume_scale_max <= 1:
        return 1.0
    return float(min(max(volume_m3 / tc.volume_reference_m3, 1.0), tc.volume_scale_max))


def scaled_train_config(tc, factor: float):
    """``tc`` with ``epochs`` and ``cache_size`` multiplied by ``factor`` (rounded)."""
    if factor == 1.0:
        return tc
    return replace(tc, epochs=int(round(tc.epochs * factor)),
                   cache_size=int(round(tc.cache_size * factor)))


def training_threads(requested: int, num_workers: int) -> int:
    """Intra-op threads of the training process: ``requested`` if > 0, else one core per
    core not taken by a data worker (on a 2-core machine with one worker: 1). OpenMP threads
    that share a core with a busy worker stall each other at every barrier (measured: a
    training step 3-10x slower)."""
    if requested > 0:
        return int(requested)
    return max(1, usable_cores() - int(num_workers))


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity: a container or ``taskset``
    limited to 2 cores of a large host gives 2, where ``os.cpu_count`` gives the host's)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):       # not on Linux
        return os.cpu_count() or 1


def normalization_of(bounds: np.ndarray) -> tuple[np.ndarray, float]:
    """``(center (3,), scale)`` metres of the map-frame box ``bounds (2, 3)``: the box centre
    and half its largest side (``mesh_mcl_ros.model.network``)."""
    b = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
    return (b[0] + b[1]) / 2.0, float(max((b[1] - b[0]).max() / 2.0, 1e-3))


def warn_far_from_origin(center: np.ndarray) -> bool:
    """Warn (and return True) when the building's centre lies beyond
    :data:`FAR_FROM_ORIGIN_M`: the scan cache and the network hold positions in float32."""
    far = float(np.abs(np.asarray(center, float)).max())
    if far <= FAR_FROM_ORIGIN_M:
        return False
    spacing = float(np.spacing(np.float32(far)))
    log.warning('the mesh lies %.0f m from the origin (georeferenced coordinates?): the '
                'training positions are float32, %.2f m apart there. Shift the mesh near the '
                'origin before training (and the map of the localizer with it)', far, spacing)
    return True


def recall_summary(errors: np.ndarray) -> dict:
    """``{'recall@2': ..., 'recall@1': ..., 'recall@0.5': ..., 'mean_error_m': ...}``."""
    out = {f'recall@{r:g}': float(np.mean(errors <= r)) for r in VAL_RADII_M}
    out['mean_error_m'] = float(np.mean(errors))
    return out


class Trainer:
    """Trains one observation model on scans simulated from ``source``.

    Args:
        cfg: the resolved config (``model`` and ``train`` sections drive the run).
        out_dir: output folder (created).
        source: the scene recipe (``data.BuildingSource`` for a real mesh).
        resume: continue from ``out_dir/checkpoint.pt``.
        progress: show a tqdm bar on stderr.
        export: write ``model.pt`` at the end (``mesh-mcl export`` can do it later).
    """

    def __init__(self, cfg: Config, out_dir: str | Path, source: SceneSource,
                 resume: bool = False, progress: bool = True, export: bool = True) -> None:
        self.cfg = cfg
        self.out_dir = Path(out_dir)
        self.source = source
        self.resume = resume
        self.progress = progress
        self.do_export = export
        tc = cfg.train
        if tc.batch_size < 1 or tc.steps_per_epoch < 1 or tc.epochs < 0 or tc.lr <= 0:
            raise ConfigError('train needs batch_size >= 1, steps_per_epoch >= 1, epochs >= 0 '
                              'and lr > 0')
        if tc.gate_loss not in GATE_LOSSES:
            raise ConfigError(f'train.gate_loss must be one of {GATE_LOSSES}, got '
                              f'"{tc.gate_loss}"')
        if not tc.wta_weight >= 0:
            raise ConfigError(f'train.wta_weight must be >= 0, got {tc.wta_weight}')
        if tc.schedule not in SCHEDULES:
            raise ConfigError(f'train.schedule must be one of {SCHEDULES}, got "{tc.schedule}"')
        if cfg.heading.mode not in HEADING_MODES:
            raise ConfigError(f'heading.mode must be one of {HEADING_MODES}, got '
                              f'"{cfg.heading.mode}"')
        if tc.cache_size < 0 or tc.weight_decay < 0 or tc.warmup_steps < 0:
            raise ConfigError('train.cache_size, weight_decay and warmup_steps must be >= 0')
        if cfg.heading.mode != 'off' and tc.cache_size == 0:
            raise ConfigError('heading.mode walls/uniform trains on map-aligned scans, which '
                              'the cached data pipeline makes: set train.cache_size > 0 (e.g. '
                              '20000) or heading.mode=off (the paper)')
        ranges = [('train.num_workers', tc.num_workers >= 0, '>= 0'),
                  ('train.clutter_fraction', 0 <= tc.clutter_fraction <= 1, 'in [0, 1]'),
                  ('train.dropout_max', 0 <= tc.dropout_max < 1, 'in [0, 1)'),
                  ('train.lr_min_factor', 0 <= tc.lr_min_factor <= 1, 'in [0, 1]'),
                  ('heading.negative_fraction', 0 <= cfg.heading.negative_fraction < 1,
                   'in [0, 1)'),
                  # the map check's weights: a zero would make every candidate NaN at run time
                  ('heading.verify_tau_m', cfg.heading.verify_tau_m > 0, '> 0 metres'),
                  ('heading.verify_temperature', cfg.heading.verify_temperature > 0, '> 0'),
                  # the cache stores point indices as int16
                  ('preprocess.num_points', 1 <= cfg.preprocess.num_points <= MAX_CACHE_POINTS,
                   f'in [1, {MAX_CACHE_POINTS}]')]
        for name, ok, what in ranges:
            if not ok:
                raise ConfigError(f'{name} must be {what}, got {cfg.get(name)!r}')
        resolve_precision(tc.precision, torch.device('cpu'))   # a bad name fails here, early
        if cfg.preprocess.num_points != cfg.model.num_points:
            log.warning('preprocess.num_points %d != model.num_points %d: training sees %d '
                        'points per scan, the exported model resamples run-time scans to %d',
                        cfg.preprocess.num_points, cfg.model.num_points,
                        cfg.preprocess.num_points, cfg.model.num_points)

    # ------------------------------------------------------------------ set-up
    def _setup_distributed(self) -> None:
        self.world = int(os.environ.get('WORLD_SIZE', '1'))
        self.rank = int(os.environ.get('RANK', '0'))
        local = int(os.environ.get('LOCAL_RANK', '0'))
        if torch.cuda.is_available():
            self.device = torch.device('cuda', local)
            torch.cuda.set_device(self.device)
        else:
            self.device = torch.device('cpu')
        if self.world > 1 and not dist.is_initialized():
            dist.init_process_group('nccl' if self.device.type == 'cuda' else 'gloo')

    def _build(self) -> None:
        cfg = self.cfg
        self.scene = self.source.build()
        if not self.scene.volume_m3 > 0:
            # Eq. 3's uniform term is 1/V: refuse now, not after the scan cache is simulated
            raise InputError(
                f'the navigable volume of this mesh is {self.scene.volume_m3:g} m^3: no '
                'standable floor column was found at the voxel centres (a floor narrower '
                'than volume.voxel_m, or no floor at all; see mesh-mcl inspect); lower '
                'volume.voxel_m or check floors.*')
        #: The config as given (``config.yaml``, checkpoint, export metadata); ``self.cfg``
        #: is the one this building trains with (the building-size rule applied, so a
        #: resumed run or one from ``config.yaml`` scales the same way, never twice).
        self.given_cfg = cfg
        self.volume_scale = volume_scale(cfg.train, self.scene.volume_m3)
        if self.volume_scale != 1.0:
            self.cfg = cfg = replace(cfg, train=scaled_train_config(cfg.train,
                                                                    self.volume_scale))
            log.info('building-size rule: V = %.0f m^3, %.2f x the recipe: %d epochs, %d '
                     'cached scans', self.scene.volume_m3, self.volume_scale,
                     cfg.train.epochs, cfg.train.cache_size)
        torch.manual_seed(cfg.train.seed)
        self.net = build_model(cfg.model)
        center, scale = normalization_of(self.scene.bounds)
        warn_far_from_origin(center)
        self.net.set_normalization(torch.as_tensor(center), scale)
        self.net.to(self.device)
        self.step_module: nn.Module = TrainStep(self.net, self.scene.volume_m3,
                                                cfg.train.gate_loss == 'detached',
                                                cfg.train.wta_weight)
        if self.world > 1:
            self.step_module = nn.parallel.DistributedDataParallel(
                self.step_module, device_ids=[self.device.index] if self.device.type == 'cuda'
                else None)
        fused = self.device.type in ('cpu', 'cuda')
        if cfg.train.weight_decay > 0:
            self.optimizer = torch.optim.AdamW(self.net.parameters(), lr=cfg.train.lr,
                                               weight_decay=cfg.train.weight_decay, fused=fused)
        else:
            self.optimizer = torch.optim.Adam(self.net.parameters(), lr=cfg.train.lr,
                                              fused=fused)
        self.precision = resolve_precision(cfg.train.precision, self.device)
        #: The resolved precisions the run has trained in, in order (a resume on another
        #: CPU can switch ``auto`` between bf16 and fp32): the metadata's
        #: ``training.precision``.
        self.precisions: list[str] = []
        self.history: list[dict] = []
        self.start_epoch = 0
        #: Eq. 3 in use (confidence models after the warm-up); running mean of the warm-up NLL.
        self.confidence_on = cfg.train.confidence_warmup_steps <= 0
        self.nll_ema: float | None = None
        log.info('model: %s head, %d parameters, precision %s, device %s',
                 cfg.model.head, count_parameters(self.net), self.precision, self.device)

    # ------------------------------------------------------------------ checkpoints
    def _checkpoint_path(self) -> Path:
        return self.out_dir / CHECKPOINT_NAME

    def _cuda_rng_states(self) -> list:
        """Every rank's CUDA generator state, indexed by rank (a collective under DDP: all
        ranks call it), or [] on the CPU."""
        if self.device.type != 'cuda':
            return []
        mine = torch.cuda.get_rng_state(self.device)
        if self.world == 1:
            return [mine]
        states = [None] * self.world
        dist.all_gather_object(states, mine)
        return states

    def _save_checkpoint(self, next_epoch: int, cuda_rng: list | None = None) -> None:
        state = {
            'format': CHECKPOINT_FORMAT,
            'epoch': next_epoch,
            'model': self.net.state_dict(),
            'optimizer': self.optimizer.state_dict(),
            'torch_rng': torch.get_rng_state(),
            # per rank (each DDP rank's own generator; a resume with fewer GPUs restores
            # those it has): _cuda_rng_states
            'cuda_rng': self._cuda_rng_states() if cuda_rng is None else cuda_rng,
            'history': self.history,
            'confidence_on': self.confidence_on,
            'precisions': list(self.precisions),
            'nll_ema': self.nll_ema if self.nll_ema is not None else float('nan'),
            'config': self.given_cfg.to_dict(),
            'mesh_fingerprint': self.scene.fingerprint,
            'volume_m3': self.scene.volume_m3,
            'wall_histogram': torch.as_tensor(
                [] if (hist := self._wall_histogram()) is None else hist),
        }
        path = self._checkpoint_path()
        tmp = path.with_name(path.name + '.tmp')
        with tmp.open('wb') as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())   # on disk before it replaces the last good checkpoint
        os.replace(tmp, path)

    def _load_checkpoint(self) -> None:
        state = read_checkpoint(self._checkpoint_path())
        if state['mesh_fingerprint'] not in (self.scene.fingerprint,
                                             self.scene.legacy_fingerprint or None):
            raise ModelFileError(
                f'{self._checkpoint_path()} was trained on mesh '
                f'{state["mesh_fingerprint"][:16]}..., not on this one '
                f'({self.scene.fingerprint[:16]}...); resume with the same --mesh or use a new '
                '--out folder')
        saved = Config.from_dict(checkpoint_config(state['config']))
        changed = resume_changes(saved.to_dict(), self.given_cfg.to_dict())
        if changed:
            raise ModelFileError(
                f'{self._checkpoint_path()} was trained with another config: '
                + '; '.join(f'{k} {a!r} there, {b!r} now' for k, a, b in changed)
                + '. Resume with the same values (its config.yaml), or use a new --out folder')
        if saved.train.epochs != self.given_cfg.train.epochs:
            log.warning('train.epochs %d -> %d on resume: the learning-rate schedule '
                        '(train.schedule) is recomputed for the new length from here on',
                        saved.train.epochs, self.given_cfg.train.epochs)
        self.net.load_state_dict(state['model'])
        self.optimizer.load_state_dict(state['optimizer'])
        torch.set_rng_state(state['torch_rng'])
        cuda_rng = cuda_rng_state(state['cuda_rng'], self.device, self.rank)
        if cuda_rng is not None:
            torch.cuda.set_rng_state(cuda_rng, self.device)
        self.history = list(state['history'])
        self.confidence_on = bool(state.get('confidence_on', False))
        self.precisions = saved_precisions(state)
        if int(state['epoch']) < self.cfg.train.epochs \
                and self.precisions[-1] not in (self.precision, 'unknown') and self.rank == 0:
            log.warning('%s trained in %s; here train.precision=%s resolves to %s, so the '
                        'rest of the run trains in %s: it will not repeat a run trained in one '
                        'precision (--set train.precision=%s keeps it, emulated where the CPU '
                        'lacks native bf16)', self._checkpoint_path(),
                        '+'.join(self.precisions), self.cfg.train.precision, self.precision,
                        self.precision, self.precisions[-1])
        ema = float(state.get('nll_ema', float('nan')))
        self.nll_ema = None if math.isnan(ema) else ema
        self.start_epoch = int(state['epoch'])
        log.info('resumed from %s at epoch %d', self._checkpoint_path(), self.start_epoch)
        self._write_logs()   # a run stopped between checkpoint and log write: heal them

    # ------------------------------------------------------------------ loop
    def run(self) -> TrainResult:
        """Train ``train.epochs`` epochs (from the checkpoint's epoch on ``--resume``), then
        export ``model.pt``."""
        threads = torch.get_num_threads()
        try:
            return self._run()
        finally:
            torch.set_num_threads(threads)

    def setup(self) -> None:
        """Threads, process group, scene, network, optimizer (what :meth:`run` does first;
        :meth:`run` restores the thread count at the end)."""
        tc = self.cfg.train
        workers = 0 if tc.cache_size > 0 else tc.num_workers  # cached: no data workers
        torch.set_num_threads(training_threads(tc.torch_threads, workers))
        self._setup_distributed()
        self._build()

    def make_loader(self):
        """The iterator of training batches from ``self.start_epoch`` on: a DataLoader with
        spawned simulation workers, or batches drawn from the scan cache
        (``train.cache_size > 0``, :mod:`mesh_mcl_ros.cached_data`)."""
        tc = self.cfg.train
        if tc.cache_size > 0:
            return self._cached_batches()
        return self._simulated_loader()

    def _cached_batches(self):
        from mesh_mcl_ros.cached_data import CACHE_NAME, CachedBatches, load_or_build_cache

        # DDP: rank 0 simulates and writes the cache, the other ranks then read it
        if self.world > 1 and self.rank != 0:
            dist.barrier()
        cache = load_or_build_cache(self.out_dir / CACHE_NAME, self.scene, self.cfg,
                                    self.progress and self.rank == 0)
        if self.world > 1 and self.rank == 0:
            dist.barrier()
        batches = CachedBatches(cache, self.cfg)
        tc = self.cfg.train
        negatives_possible = self.cfg.model.head == 'decoder' and self.cfg.model.confidence
        g = 0
        while True:
            epoch = self.start_epoch + g // tc.steps_per_epoch
            step = g % tc.steps_per_epoch
            yield batches.batch(epoch, step, negatives_possible and self.confidence_on,
                                self.rank)
            g += 1

    def _simulated_loader(self) -> DataLoader:
        tc = self.cfg.train
        dataset = SimulatedScans(self.source, self.cfg, start_epoch=self.start_epoch,
                                 rank=self.rank)
        if tc.num_workers == 0:
            dataset._scene = self.scene  # the main process already built it
        return DataLoader(
            dataset, batch_size=None, num_workers=tc.num_workers,
            multiprocessing_context='spawn' if tc.num_workers > 0 else None,
            generator=torch.Generator().manual_seed(tc.seed),
            pin_memory=self.device.type == 'cuda')

    def _run(self) -> TrainResult:
        self.setup()
        lead = self.rank == 0
        if self.resume:   # checked first: a refused resume leaves the folder as it was
            self._load_checkpoint()
        if self.start_epoch < self.cfg.train.epochs and \
                (not self.precisions or self.precisions[-1] != self.precision):
            self.precisions.append(self.precision)     # what the epochs from here train in
        if lead:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            self.given_cfg.dump(self.out_dir / 'config.yaml')
        tc = self.cfg.train
        val = validation_batches(self.scene, self.cfg) if lead and tc.val_size > 0 else []
        batches = iter(self.make_loader())
        total_steps = tc.epochs * tc.steps_per_epoch
        self.bar = tqdm(total=total_steps, initial=self.start_epoch * tc.steps_per_epoch,
                        desc='training', unit='step', file=sys.stderr, dynamic_ncols=True,
                        disable=not (self.progress and lead))
        try:
            for epoch in range(self.start_epoch, tc.epochs):
                t0 = time.perf_counter()
                loss = self._train_epoch(epoch, batches)
                seconds = time.perf_counter() - t0
                row = {'epoch': epoch + 1, 'train_loss': loss,
                       'confidence_loss': int(self.confidence_on), 'seconds': seconds,
                       'samples_per_s': tc.steps_per_epoch * tc.batch_size * self.world
                       / seconds}
                last = epoch + 1 == tc.epochs
                due = last or (epoch + 1) % max(tc.checkpoint_every, 1) == 0
                cuda_rng = self._cuda_rng_states() if due else []   # every rank: collective
                if lead:
                    row.update(self.validate(val))
                    self.history.append(row)
                    if due:
                        self._save_checkpoint(epoch + 1, cuda_rng)
                    self._write_logs()
                    log.info('epoch %d: %s', epoch + 1,
                             ', '.join(f'{k} {v:.4g}' for k, v in row.items()))
                    self._warn_if_gate_untrained(epoch + 1)
                if self.world > 1:
                    dist.barrier()
        finally:
            self.bar.close()
            shutdown = getattr(batches, '_shutdown_workers', None)
            if shutdown is not None:
                shutdown()
            del batches
        model_path = None
        if lead and self.do_export:
            try:
                model_path = self.export(self.out_dir / MODEL_NAME)
            except Exception as exc:   # e.g. TorchScript reading edited sources mid-run
                log.error('training finished, but the export failed (%s: %s); the weights '
                          'are safe in %s: run "mesh-mcl export --checkpoint %s --out %s"',
                          exc.__class__.__name__, str(exc).strip().splitlines()[0]
                          if str(exc).strip() else '', self._checkpoint_path(),
                          self._checkpoint_path(), self.out_dir / MODEL_NAME)
                raise
        return TrainResult(self.out_dir, model_path, list(self.history),
                           count_parameters(self.net))

    def _train_epoch(self, epoch: int, batches) -> float:
        tc = self.cfg.train
        self.step_module.train()
        total = 0.0
        bar = getattr(self, 'bar', None)
        if bar is not None:
            bar.set_description(f'epoch {epoch + 1}/{tc.epochs}')
        for step in range(tc.steps_per_epoch):
            batch = next(batches)
            if batch['epoch'] != epoch or batch['step'] != step:
                raise RuntimeError(f'data stream out of step: expected epoch {epoch} step '
                                   f'{step}, got {batch["epoch"]} {batch["step"]}')
            global_step = epoch * tc.steps_per_epoch + step
            for group in self.optimizer.param_groups:
                group['lr'] = learning_rate(tc, global_step)
            value = self.train_step(batch, self.confidence_on)
            if not self.confidence_on:
                self._update_warmup(value, global_step + 1)
            total += value
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f'{value:.3f}', lr=f'{learning_rate(tc, global_step):.1e}')
        return total / tc.steps_per_epoch

    def _update_warmup(self, nll: float, steps_done: int) -> None:
        """Track the warm-up NLL; switch to Eq. 3 once it beats the uniform ``log V``."""
        if not (self.cfg.model.head == 'decoder' and self.cfg.model.confidence):
            return
        if self.world > 1:
            t = torch.tensor([nll], dtype=torch.float64, device=self.device)
            dist.all_reduce(t)
            nll = float(t.item()) / self.world
        d = WARMUP_EMA_DECAY
        self.nll_ema = nll if self.nll_ema is None else d * self.nll_ema + (1 - d) * nll
        log_v = math.log(self.scene.volume_m3)
        if steps_done >= self.cfg.train.confidence_warmup_steps and self.nll_ema < log_v:
            self.confidence_on = True
            log.info('step %d: MoG NLL %.3f < log V %.3f, training with the confidence NLL',
                     steps_done, self.nll_ema, log_v)

    def _warn_if_gate_untrained(self, epochs_done: int) -> None:
        """A confidence model still in its warm-up after twice the warm-up steps (the MoG NLL
        has not beaten log V, Eq. 3 not yet in use): its gate beta stays untrained, and beta
        weighs and prunes the run-time heading candidates. Say so, loudly, every epoch."""
        tc = self.cfg.train
        if not (self.cfg.model.head == 'decoder' and self.cfg.model.confidence) \
                or self.confidence_on:
            return
        steps = epochs_done * tc.steps_per_epoch
        if steps >= 2 * tc.confidence_warmup_steps or epochs_done == tc.epochs:
            log.warning('after %d steps the MoG NLL (running mean %.3f) has not beaten log V '
                        '= %.3f: the confidence gate is still untrained (its loss starts '
                        'then); train longer, or check the learning curve',
                        steps, float('nan') if self.nll_ema is None else self.nll_ema,
                        math.log(self.scene.volume_m3))

    def train_step(self, batch: dict, use_confidence: bool = True) -> float:
        """One optimiser step on a :func:`mesh_mcl_ros.data.make_batch` dict -> loss value
        (``use_confidence=False``: the MoG NLL even for a confidence model, the warm-up)."""
        dev = self.device
        points = batch['points'].to(dev, non_blocking=True)
        fps = [f.to(dev, non_blocking=True) for f in batch['fps']]
        ball = [b.to(dev, non_blocking=True) for b in batch['ball']]
        gt = batch['gt'].to(dev, non_blocking=True)
        negative = batch.get('negative')
        if negative is not None:
            negative = negative.to(dev) if bool(negative.any()) else None
        with autocast(self.precision, dev):
            loss = self.step_module(points, fps, ball, gt, use_confidence, negative)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.cfg.train.grad_clip > 0:
            nn.utils.clip_grad_norm_(self.net.parameters(), self.cfg.train.grad_clip)
        self.optimizer.step()
        value = float(loss.detach())
        if not math.isfinite(value):
            raise FloatingPointError(f'training loss became {value}; lower train.lr or use '
                                     'train.precision=fp32')
        return value

    # ------------------------------------------------------------------ validation / output
    @torch.no_grad()
    def validate(self, val: list[dict]) -> dict:
        """Place-recognition recall of the MAP estimate on the validation batches (heading
        modes: through the run-time heading search and candidate combination, and the
        share of scans whose MAP component carries the right heading, within 10 degrees)."""
        if not val:
            return {}
        self.net.eval()
        errors, heading_ok, nearest = [], [], []
        devices = [self.device.index or 0] if self.device.type == 'cuda' else []
        with torch.random.fork_rng(devices=devices):
            torch.manual_seed(VAL_TORCH_SEED)
            for batch in val:
                if self.cfg.heading.mode == 'off':
                    mogs = self._val_plain(batch)
                else:
                    mogs = self._val_heading(batch)
                gt = batch['gt'].numpy()
                yaw = yaw_of(batch['poses'].numpy()[:, 3:])
                for i, mog in enumerate(mogs):
                    errors.append(float(np.linalg.norm(mog.map_estimate() - gt[i])))
                    nearest.append(float(np.min(np.linalg.norm(
                        np.asarray(mog.means) - gt[i], axis=1))))
                    h = mog.heading_estimate()
                    if h is not None:
                        heading_ok.append(abs(float(wrap(h - yaw[i]))) < math.radians(10.0))
        self.net.train()
        out = {f'val_{k}': v for k, v in recall_summary(np.asarray(errors)).items()}
        if heading_ok:
            out['val_heading_ok'] = float(np.mean(heading_ok))
        # the best of the K hypotheses, whatever its weight: what the filter can still use
        # (much above val_recall@1: the MoG ranks its components wrongly; equal: they
        # coincide or the right place is not among them)
        out['val_any_hypothesis@1'] = float(np.mean(np.asarray(nearest) <= 1.0))
        return out

    def _val_plain(self, batch: dict) -> list[MoG]:
        with autocast(self.precision, self.device):
            out = self.net.forward_grouped(batch['points'].to(self.device),
                                           [f.to(self.device) for f in batch['fps']],
                                           [b.to(self.device) for b in batch['ball']])
        means, sigmas, weights, beta = (t.float().cpu().numpy() for t in out)
        return [MoG(means[i], sigmas[i], weights[i]) for i in range(len(means))]

    def _val_heading(self, batch: dict) -> list[MoG]:
        hc = self.cfg.heading
        points = batch['points'].numpy()
        groups = [([f[i].numpy() for f in batch['fps']], [b[i].numpy() for b in batch['ball']])
                  for i in range(len(points))]
        yaws = [heading_candidates(p, self.scene.wall_histogram, hc) for p in points]

        def embed(pts, fps, ball):
            with autocast(self.precision, self.device):
                return self.net.embed_grouped(pts, fps, ball)

        mogs = run_candidates(embed, lambda e: self.net.head_outputs(e.float()), points,
                              groups, yaws, math.radians(hc.yaw_sigma_deg),
                              self.cfg.model.confidence and self.cfg.model.head == 'decoder',
                              self.device)
        return [prune(m, hc.keep_beta_ratio) for m in mogs]

    def _write_logs(self) -> None:
        if not self.history:
            return
        keys = list(dict.fromkeys(k for row in self.history for k in row))
        tmp = self.out_dir / (LOG_NAME + '.tmp')
        with tmp.open('w', newline='') as f:
            writer = csv.DictWriter(f, fieldnames=keys)
            writer.writeheader()
            writer.writerows(self.history)
        os.replace(tmp, self.out_dir / LOG_NAME)
        plot_learning_curve(self.history, self.out_dir / CURVE_NAME)

    def metadata(self) -> dict:
        """The export metadata of the current model."""
        center, scale = normalization_of(self.scene.bounds)
        training = training_record(len(self.history), self.cfg.train, self.volume_scale,
                                   self.confidence_on,
                                   '+'.join(self.precisions) or self.precision, self.history)
        return build_metadata(self.given_cfg, self.scene.fingerprint, self.scene.volume_m3,
                              center.tolist(), scale, training, self._wall_histogram())

    def _wall_histogram(self):
        h = getattr(self.scene, 'wall_histogram', None)
        return None if h is None else np.asarray(h, dtype=np.float64)

    def export(self, path: str | Path) -> Path:
        """Write the TorchScript model file."""
        return export_model(self.net.cpu(), path, self.metadata())


def training_record(epochs: int, tc, scale: float, confidence_trained: bool, precision: str,
                    history: list[dict]) -> dict:
    """The model file's ``training`` metadata: the epochs trained, the schedule of the
    building-size-scaled train config ``tc`` (factor ``scale``), whether beta was trained,
    the precision sequence and the last epoch's validation figures."""
    last = history[-1] if history else {}
    return {'epochs': int(epochs), 'steps_per_epoch': tc.steps_per_epoch,
            'volume_scale': scale, 'cache_size': tc.cache_size,
            'confidence_trained': bool(confidence_trained), 'precision': precision,
            **{k: v for k, v in last.items() if k.startswith('val_')}}


def saved_precisions(state: dict) -> list[str]:
    """The precisions a checkpoint's epochs trained in, in order. Checkpoints written before
    they were recorded give their config's ``train.precision`` where it names one, else
    ``unknown`` (``auto`` resolved on a machine now unknown)."""
    if state.get('precisions'):
        return list(state['precisions'])
    given = ((state.get('config') or {}).get('train') or {}).get('precision', 'auto')
    return [given if given in PRECISIONS and given != 'auto' else 'unknown']


def cuda_rng_state(saved, device: torch.device, rank: int = 0):
    """The CUDA generator state for ``rank`` on ``device`` from a checkpoint's ``cuda_rng``
    (a list indexed by rank; older checkpoints kept every visible device's, which on one
    node is the same index); None on the CPU or when the checkpoint has none for it (the
    generator then keeps its seed, with a warning: the resume is not exact)."""
    if device.type != 'cuda' or saved is None or len(saved) == 0:
        return None
    if rank >= len(saved):
        log.warning('the checkpoint has no CUDA generator state for rank %d; it keeps its '
                    'seed, so this resume does not repeat the uninterrupted run exactly', rank)
        return None
    return saved[rank]


def plot_learning_curve(history: list[dict], path: Path) -> None:
    """Loss and validation recall per epoch (matplotlib, Agg) -> PNG."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    epochs = [row['epoch'] for row in history]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    ax1.plot(epochs, [row['train_loss'] for row in history], marker='o')
    ax1.set_xlabel('epoch')
    ax1.set_ylabel('training loss')
    ax1.grid(True, alpha=0.3)
    for r in VAL_RADII_M:
        key = f'val_recall@{r:g}'
        if key in history[0]:
            # rows of a run resumed with train.val_size=0 have no validation: gaps
            ax2.plot(epochs, [row.get(key, math.nan) for row in history], marker='o',
                     label=f'{r:g} m')
    ax2.set_xlabel('epoch')
    ax2.set_ylabel('validation recall (MAP)')
    ax2.set_ylim(0, 1)
    ax2.grid(True, alpha=0.3)
    if ax2.lines:
        ax2.legend()
    fig.tight_layout()
    tmp = path.with_name(path.stem + '.tmp.png')
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, path)


#: Model keys added after checkpoints were already written, with the value those older
#: checkpoints were trained with (what a missing key meant then).
LEGACY_MODEL_DEFAULTS = {'hypothesis_heads': 'shared'}


#: Keys that checkpoints of an earlier version may hold and this version no longer has, with
#: the value that meant "off": such a key is dropped when it holds that value (the run did
#: not use it); any other value means the run used a removed option and cannot be resumed.
REMOVED_KEYS = {('train', 'wta_decay_steps'): 0}


#: Config keys a resumed run may change: where it runs and what it logs, and the settings
#: only the run-time heading search reads (the per-epoch validation uses them, training does
#: not). ``train.epochs`` may change too (a warning: the schedule is recomputed).
RESUME_MAY_CHANGE = (
    'train.num_workers', 'train.torch_threads', 'train.checkpoint_every', 'train.val_size',
    'train.precision', 'train.epochs', 'model.inference_precision', 'model.inference_threads',
    'heading.peak_ratio', 'heading.max_candidates', 'heading.min_wall_points',
    'heading.normal_points', 'heading.keep_beta_ratio', 'heading.verify', 'heading.verify_tau_m',
    'heading.verify_points', 'heading.verify_temperature', 'heading.verify_min_score',
    'heading.verify_shift_steps', 'heading.verify_max_shift_m', 'heading.refine',
    'heading.yaw_sigma_deg')
#: Config sections training depends on (the others -- filter, node, eval, ... -- it never
#: reads).
RESUME_SECTIONS = ('sensor', 'noise', 'preprocess', 'mesh', 'floors', 'volume', 'poses',
                   'model', 'heading', 'train')


def resume_changes(saved: dict, now: dict) -> list[tuple[str, object, object]]:
    """``[(dotted key, saved value, current value)]`` of the keys in
    :data:`RESUME_SECTIONS` that differ between a checkpoint's config and the current one,
    except :data:`RESUME_MAY_CHANGE`: what a resumed run must not change."""
    out = []
    for section in RESUME_SECTIONS:
        a, b = saved.get(section) or {}, now.get(section) or {}
        for key in sorted(set(a) | set(b)):
            name = f'{section}.{key}'
            if name not in RESUME_MAY_CHANGE and a.get(key) != b.get(key):
                out.append((name, a.get(key), b.get(key)))
    return out


def checkpoint_config(config: dict) -> dict:
    """A checkpoint's saved config dict with the model keys it predates filled in with
    what they meant then (:data:`LEGACY_MODEL_DEFAULTS`), not with today's defaults, and the
    keys removed since (:data:`REMOVED_KEYS`) dropped.

    Raises:
        ConfigError: the checkpoint used a removed option (a removed key off its "off" value).
    """
    config = dict(config)
    model = dict(config.get('model') or {})
    for key, value in LEGACY_MODEL_DEFAULTS.items():
        model.setdefault(key, value)
    config['model'] = model
    for (section, key), off in REMOVED_KEYS.items():
        part = config.get(section)
        if not isinstance(part, dict) or key not in part:
            continue
        if part[key] != off:
            raise ConfigError(f'this checkpoint was trained with {section}.{key}={part[key]!r}, '
                              'an option this version no longer has; resume it with the '
                              'version that wrote it, or train anew')
        config[section] = {k: v for k, v in part.items() if k != key}
    return config


def read_checkpoint(path: str | Path) -> dict:
    """Load a trainer checkpoint (``torch.load(weights_only=True)``: tensors and plain
    containers only).

    Raises:
        ModelFileError: missing, corrupt or foreign file.
    """
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f'checkpoint {path} does not exist; train first (without '
                             '--resume) or point --out / --checkpoint at a training folder')
    try:
        state = torch.load(path, map_location='cpu', weights_only=True)
    except Exception as exc:
        raise ModelFileError(f'{path} is not a readable checkpoint ({exc.__class__.__name__}); '
                             'it may be truncated or foreign: delete it and train again') \
            from None
    if not isinstance(state, dict) or state.get('format') != CHECKPOINT_FORMAT:
        raise ModelFileError(f'{path} is not a mesh_mcl_ros training checkpoint; point at the '
                             'checkpoint.pt of a "mesh-mcl train" folder')
    return state


def export_checkpoint(checkpoint: str | Path, out: str | Path) -> Path:
    """Export the model of a trainer checkpoint to a TorchScript file (``mesh-mcl export``)."""
    state = read_checkpoint(checkpoint)
    cfg = Config.from_dict(checkpoint_config(state['config']))
    net = build_model(cfg.model)
    try:
        net.load_state_dict(state['model'])
    except RuntimeError as exc:
        raise ModelFileError(f'{checkpoint}: weights do not match its config ({exc})') from None
    scale = volume_scale(cfg.train, float(state['volume_m3']))
    training = training_record(int(state['epoch']), scaled_train_config(cfg.train, scale),
                               scale, state.get('confidence_on', False),
                               '+'.join(saved_precisions(state)), state.get('history', []))
    hist = state.get('wall_histogram')
    hist = None if hist is None or len(hist) == 0 else hist.numpy()
    meta = build_metadata(cfg, state['mesh_fingerprint'], float(state['volume_m3']),
                          net.center.tolist(), float(net.scale.item()), training, hist)
    return export_model(net, out, meta)
