"""``mesh-mcl train --mesh FILE_OR_WORLD --out DIR``: train an observation model on scans
simulated in the mesh, then export ``DIR/model.pt``."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
import sys

from mesh_mcl_ros.config import Config
from mesh_mcl_ros.errors import InputError, ModelFileError

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser('train', help='train the observation model on simulated scans',
                       description='Train the PointNet++ + MoG decoder (or diffusion head) on '
                       'LiDAR scans simulated in the mesh. Writes config.yaml, checkpoint.pt, '
                       'train_log.csv, learning_curve.png and model.pt into --out. For DDP, '
                       'start it with torchrun --nproc_per_node N -m mesh_mcl_ros.cli train ...')
    p.add_argument('--mesh', required=True, metavar='FILE_OR_WORLD',
                   help='a mesh / IFC file or a benchmark world name (hall, apartment, ...)')
    p.add_argument('--out', required=True, metavar='DIR', help='output folder')
    p.add_argument('--config', help='YAML config file resolved on top of the defaults')
    p.add_argument('--set', nargs='*', default=[], metavar='SECTION.KEY=VALUE',
                   help='config overrides, e.g. model.head=diffusion train.lr=3e-4')
    p.add_argument('--epochs', type=int,
                   help='shortcut for --set train.epochs=N (for a building up to '
                   'train.volume_reference_m3; larger ones get up to '
                   'train.volume_scale_max x as many)')
    p.add_argument('--steps-per-epoch', type=int, help='shortcut for train.steps_per_epoch')
    p.add_argument('--resume', action='store_true', help='continue from DIR/checkpoint.pt')
    p.add_argument('--overwrite', action='store_true',
                   help='start anew in a DIR that holds a training run (its checkpoint, model, '
                   'log and curve are removed once the mesh loads, the scan cache stays; '
                   'without this, such a DIR is refused)')
    p.add_argument('--json', action='store_true', help='print a JSON summary on stdout')
    p.set_defaults(func=run)


def check_out_dir(out: Path, resume: bool, overwrite: bool) -> None:
    """Refuse, before the mesh is even loaded, an ``--out`` that holds a training run unless
    ``--resume`` or ``--overwrite`` says what to do with it (hours of training are one
    forgotten flag away), and a ``--resume`` with nothing to resume.

    Raises:
        InputError: naming the folder, the run's epoch and the flags to use.
    """
    from mesh_mcl_ros.train import CHECKPOINT_NAME, read_checkpoint

    checkpoint = out / CHECKPOINT_NAME
    if resume and overwrite:
        raise InputError('--resume and --overwrite exclude each other')
    if resume and not checkpoint.is_file():
        raise InputError(f'nothing to resume: {checkpoint} does not exist (train without '
                         '--resume to start, or point --out at the training folder)')
    if not resume and not overwrite and checkpoint.is_file():
        try:
            epoch = f' at epoch {int(read_checkpoint(checkpoint)["epoch"])}'
        except (ModelFileError, KeyError, TypeError, ValueError):
            epoch = ''
        raise InputError(f'{out} holds a training run{epoch} ({checkpoint}): continue it with '
                         '--resume, start it anew with --overwrite, or choose another --out')


def clear_run(out: Path) -> list[Path]:
    """``--overwrite``: remove the old run's checkpoint, model, log and learning curve, so
    that a new run killed before its first checkpoint cannot be resumed as the old one (the
    scan cache stays: its signature decides whether the new run may reuse it). Returns the
    removed files."""
    from mesh_mcl_ros.train import CHECKPOINT_NAME, CURVE_NAME, LOG_NAME, MODEL_NAME

    removed = []
    for name in (CHECKPOINT_NAME, MODEL_NAME, LOG_NAME, CURVE_NAME):
        if (out / name).is_file():
            (out / name).unlink()
            removed.append(out / name)
    if removed:
        log.info('--overwrite: removed %s', ', '.join(p.name for p in removed))
    return removed


def run(args: argparse.Namespace) -> int:
    from mesh_mcl_ros.data import BuildingSource
    from mesh_mcl_ros.train import Trainer
    from mesh_mcl_ros.worlds import load_building_mesh

    cfg = Config.load(args.config) if args.config else Config()
    cfg.override(args.set)
    if args.epochs is not None:
        cfg.set('train.epochs', args.epochs)
    if args.steps_per_epoch is not None:
        cfg.set('train.steps_per_epoch', args.steps_per_epoch)
    check_out_dir(Path(args.out), args.resume, args.overwrite)
    mesh = load_building_mesh(args.mesh, cfg.mesh)
    if args.overwrite:    # only once the new run's mesh loads: a typo keeps the old model
        clear_run(Path(args.out))
    try:
        result = Trainer(cfg, args.out, BuildingSource(mesh, cfg), resume=args.resume).run()
    except KeyboardInterrupt:
        from mesh_mcl_ros.train import CHECKPOINT_NAME

        if (Path(args.out) / CHECKPOINT_NAME).is_file():
            print(f'interrupted: the last checkpoint (every train.checkpoint_every epochs) is '
                  f'{Path(args.out) / CHECKPOINT_NAME}; continue with the same command and '
                  '--resume', file=sys.stderr)
        raise
    if result.model_path is not None:
        log.info('model written to %s', result.model_path)
        if args.json:
            json.dump({'model': str(result.model_path), 'parameters': result.num_parameters,
                       'history': result.history}, sys.stdout, indent=2)
            sys.stdout.write('\n')
    return 0
