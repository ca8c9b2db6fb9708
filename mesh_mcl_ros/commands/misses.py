"""``mesh-mcl misses DIR``: where and when each method of an evaluation went wrong, from
the folder's ``walks.csv.gz`` (``mesh_mcl_ros.evaluation.misses``)."""

from __future__ import annotations

import argparse
import json
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser('misses', help="list an evaluation's misses (runs of steps off by more "
                       'than the radius), told apart by wrong storey or wrong place')
    p.add_argument('dir', metavar='DIR', help='an evaluation folder (mesh-mcl evaluate --out) '
                   'or its walks.csv.gz')
    p.add_argument('--mode', default='continuous', choices=('continuous', 'reinit', 'place'),
                   help='MCL Continuous (default), Reinit, or place recognition')
    p.add_argument('--method', nargs='+', metavar='M',
                   help='only these methods (e.g. decoder_conf decoder_conf+map)')
    p.add_argument('--radius', type=float, default=1.0, help='miss radius, m (default 1)')
    p.add_argument('--longest', type=int, default=5,
                   help='misses listed per method, longest first (default 5)')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mesh_mcl_ros.errors import InputError
    from mesh_mcl_ros.evaluation.misses import misses, read_walks, report, to_json

    rows = read_walks(args.dir)
    found = misses(rows, args.mode, args.radius)
    if args.method:
        unknown = sorted(set(args.method) - {m.method for m in found})
        if unknown:
            raise InputError(f'no {args.mode} rows for {", ".join(unknown)}; the file has '
                             f'{", ".join(m.method for m in found)}')
        found = [m for m in found if m.method in args.method]
    if args.json:
        json.dump(to_json(found), sys.stdout, indent=2)
        sys.stdout.write('\n')
    else:
        sys.stdout.write(report(found, args.radius, args.longest))
    return 0
