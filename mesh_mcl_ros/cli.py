"""``mesh-mcl``: one command line with subcommands.

Each subcommand lives in its own module under ``mesh_mcl_ros.commands`` and exposes
``register(subparsers)``, which adds its parser and sets ``func`` to a callable taking the
parsed ``argparse.Namespace`` and returning an exit code. Modules are imported lazily so that
``mesh-mcl --help`` stays fast and a broken optional part never breaks the others.

Logs and progress go to stderr; commands with ``--json`` print exactly one JSON object on
stdout.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from mesh_mcl_ros.errors import MeshMclError

#: subcommand module names under mesh_mcl_ros.commands, in --help order.
COMMAND_MODULES = (
    'demo', 'world', 'simulate', 'train', 'export', 'evaluate', 'misses', 'bench',
    'localize_bag', 'simulate_bag', 'config_cmd', 'inspect', 'locate', 'reconstruct',
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='mesh-mcl',
        description='Global LiDAR localization in a building mesh (transformer MCL).')
    parser.add_argument('-v', '--verbose', action='store_true', help='debug logging')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(f'mesh_mcl_ros.commands.{name}')
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.startswith('mesh_mcl_ros.commands'):
                continue  # not built yet in this checkout
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format='%(levelname)s %(name)s: %(message)s', stream=sys.stderr)
    if not getattr(args, 'func', None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except MeshMclError as exc:
        print(f'mesh-mcl {args.command}: error: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
