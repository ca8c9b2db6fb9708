"""``mesh-mcl bench [--only GROUP ...] [--quick] --json``."""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import sys

from mesh_mcl_ros.bench import GROUPS

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser('bench', help='run performance benchmarks')
    p.add_argument('--only', nargs='+', choices=sorted(GROUPS), help='groups to run')
    p.add_argument('--quick', action='store_true', help='fewer repetitions (smoke run)')
    p.add_argument('--json', action='store_true', help='print one JSON object on stdout')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    results: dict[str, dict] = {}
    for group in args.only or list(GROUPS):
        log.info('bench group %s', group)
        module = importlib.import_module(GROUPS[group])
        results[group] = module.run(quick=args.quick)
        log.info('%s: %s', group, results[group])
    if args.json:
        json.dump(results, sys.stdout, indent=2)
        sys.stdout.write('\n')
    else:
        for group, figures in results.items():
            for k, v in figures.items():
                print(f'{group}.{k}: {v}')
    return 0
