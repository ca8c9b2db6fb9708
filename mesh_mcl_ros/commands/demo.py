"""``mesh-mcl demo [--world NAME | --mesh FILE] [--model FILE] [--out DIR] [--duration S]
[--as-built LEVEL] [--seed S] [--quick] [--no-model | --oracle]``: global localization of a
simulated walk through the real ROS node, with pictures (:mod:`mesh_mcl_ros.demo`). Without
a trained model (``--no-model``, a ``--mesh`` without ``--model``, or a world with no shipped
model) the node localizes from the single-scan search of the mesh and the map likelihood.

One line per filter update and a summary go to stdout; stage timings, logs and progress to
stderr. ``DIR`` receives the bag, ``updates.csv``, ``summary.json``, ``config.yaml`` and the
pictures (``particles.gif``, ``particles_strip.png``, ``trajectory.png``, ``error_beta.png``).
"""

from __future__ import annotations

import argparse
from pathlib import Path
import sys
from typing import Any

from mesh_mcl_ros.config import Config


def register(sub: argparse._SubParsersAction) -> None:
    from mesh_mcl_ros import demo

    p = sub.add_parser(
        'demo', help='localize a simulated walk through the ROS node, with pictures',
        description='Simulate a walk through the as-built variant of a building, replay it '
                    'into the localizer node from a global start and show how it converges.')
    src = p.add_mutually_exclusive_group()
    src.add_argument('--world', help=f'benchmark world (default {demo.DEFAULT_WORLD})')
    src.add_argument('--mesh', help='your own map: a mesh / IFC file (with --model, else '
                                    'without a model)')
    p.add_argument('--model', help='exported model file (default: the shipped '
                                   'mesh_mcl_ros/assets/<world>.pt)')
    p.add_argument('--out', default='results/demo', help='output folder (default results/demo)')
    p.add_argument('--duration', type=float, default=None,
                   help=f'walk length, s (default {demo.DURATION_S:g}; '
                        f'--quick {demo.QUICK_DURATION_S:g})')
    p.add_argument('--as-built', default='light', choices=['none', 'light', 'heavy'],
                   help='how much the walked building differs from the map (default light)')
    p.add_argument('--seed', type=int, default=0,
                   help='seed of the walk, noise, as-built variant and filter')
    p.add_argument('--quick', action='store_true',
                   help='a short walk and fewer animation frames (the test)')
    p.add_argument('--cloud-rate', type=float, default=demo.CLOUD_RATE_HZ,
                   help=f'PointCloud2 rate of the bag, Hz (default {demo.CLOUD_RATE_HZ:g})')
    p.add_argument('--rate', type=float, default=1.0,
                   help='replay speed factor (default 1: real time)')
    p.add_argument('--domain-id', type=int, default=None,
                   help='ROS_DOMAIN_ID of the run (default: a private one per process)')
    p.add_argument('--oracle', action='store_true',
                   help='no model: a MoG on the ground truth (checks the ROS plumbing only)')
    p.add_argument('--no-model', action='store_true',
                   help='no trained model: the first scan is located in the mesh (mesh-mcl '
                        'locate) and the map likelihood alone weighs the particles')
    p.add_argument('--config', help='YAML config (or ROS parameter file) on the defaults')
    p.add_argument('--set', nargs='*', default=[], metavar='SECTION.KEY=VALUE')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mesh_mcl_ros.demo import DemoOptions, run_demo

    cfg = Config.load(args.config) if args.config else Config()
    cfg.override(args.set)
    opts = DemoOptions(world=args.world, mesh=args.mesh, model=args.model, out=Path(args.out),
                       duration_s=args.duration, as_built=args.as_built, seed=args.seed,
                       quick=args.quick, cloud_rate_hz=args.cloud_rate, replay_rate=args.rate,
                       domain_id=args.domain_id, oracle=args.oracle, no_model=args.no_model)
    chosen = opts.model or opts.oracle or opts.no_model
    if opts.mesh and not chosen:
        print(f'[demo] --mesh without --model: localizing without a model ({NO_MODEL_HOW})',
              file=sys.stderr, flush=True)
        opts.no_model = True
    elif not (chosen or opts.mesh) and not shipped_model(opts).is_file():
        print(NO_SHIPPED_MODEL.format(path=shipped_model(opts)), file=sys.stderr, flush=True)
        opts.no_model = True
    run_demo(opts, cfg)
    return 0


#: How the demo localizes without a model.
NO_MODEL_HOW = ('the first scan is located in the mesh by the single-scan search, the map '
                'likelihood alone weighs the particles')
#: Printed when the demo runs without --model and no trained model is shipped for the world.
NO_SHIPPED_MODEL = '''
[demo] ==========================================================================
[demo] No shipped model {path}.
[demo] Training one takes hours on a CPU (see README, "Training a model for your
[demo] own building"). The demo now runs WITHOUT a model: the first scan is
[demo] located in the mesh by brute force (as mesh-mcl locate does) and the map
[demo] likelihood alone weighs the particles -- NOT the learned model.
[demo] Pass --model FILE to localize with a model you trained, or --oracle to
[demo] check the ROS plumbing with a ground-truth observation source.
[demo] ==========================================================================
'''


def shipped_model(opts: Any) -> Path:
    """Where the demo looks for the shipped model of ``opts.world`` (the default world)."""
    from mesh_mcl_ros.demo import ASSETS_DIR, DEFAULT_WORLD
    return ASSETS_DIR / f'{opts.world or DEFAULT_WORLD}.pt'
