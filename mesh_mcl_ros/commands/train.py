"""``mesh-mcl train --mesh FILE_OR_WORLD --out DIR``: train an observation model on scans
simulated in the mesh, then export ``DIR/model.pt``."""

from __future__ import annotations

import argparse
import json
import logging
import sys

from mesh_mcl_ros.config import Config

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
    p.add_argument('--json', action='store_true', help='print a JSON summary on stdout')
    p.set_defaults(func=run)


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
    mesh = load_building_mesh(args.mesh, cfg.mesh)
    result = Trainer(cfg, args.out, BuildingSource(mesh, cfg), resume=args.resume).run()
    if result.model_path is not None:
        log.info('model written to %s', result.model_path)
        if args.json:
            json.dump({'model': str(result.model_path), 'parameters': result.num_parameters,
                       'history': result.history}, sys.stdout, indent=2)
            sys.stdout.write('\n')
    return 0
