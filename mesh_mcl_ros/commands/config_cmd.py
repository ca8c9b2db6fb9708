"""``mesh-mcl config dump``: print the default (or a resolved) configuration as YAML."""

from __future__ import annotations

import argparse
import sys

import yaml

from mesh_mcl_ros.config import Config


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser('config', help='print the resolved configuration as YAML')
    p.add_argument('action', choices=['dump'], help='dump: print YAML to stdout')
    p.add_argument('--config', help='YAML file to resolve on top of the defaults')
    p.add_argument('--set', nargs='*', default=[], metavar='SECTION.KEY=VALUE')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cfg = Config.load(args.config) if args.config else Config()
    cfg.override(args.set)
    yaml.safe_dump(cfg.to_dict(), sys.stdout, sort_keys=False)
    return 0
