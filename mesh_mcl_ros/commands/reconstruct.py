"""``mesh-mcl reconstruct SCAN --out MESH.ply``: a mesh from a scan (screened Poisson).

For a room or floor that was scanned but has no BIM model, and for trying the pipeline on
real scans: the mesh of one scan is a map another scan can be located in (``mesh-mcl
locate``). See :mod:`mesh_mcl_ros.mesh.reconstruct`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import time

from mesh_mcl_ros.mesh.reconstruct import POISSON_DEPTH, TRIM_QUANTILE, VOXEL_M


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser('reconstruct', help='a mesh from one scan file (Poisson)',
                       description='Screened Poisson reconstruction of a sensor-frame scan '
                                   '(PCD, PLY, XYZ, PTS, NPY) into a triangle mesh.')
    p.add_argument('scan', help='the scan file (sensor at the origin, metres, z up)')
    p.add_argument('--out', required=True, help='mesh file to write (.ply, .obj, .glb, ...)')
    p.add_argument('--depth', type=int, default=POISSON_DEPTH,
                   help=f'Poisson octree depth (default {POISSON_DEPTH})')
    p.add_argument('--trim', type=float, default=TRIM_QUANTILE,
                   help='share of the lowest-density vertices removed '
                        f'(default {TRIM_QUANTILE})')
    p.add_argument('--voxel', type=float, default=VOXEL_M,
                   help='thin the points to one per voxel of this size first, metres '
                        '(default: all points)')
    p.add_argument('--json', action='store_true', help='print one JSON object on stdout')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mesh_mcl_ros.lidar.scan_files import read_scan
    from mesh_mcl_ros.mesh.loading import save_mesh
    from mesh_mcl_ros.mesh.reconstruct import mesh_from_scan

    t0 = time.perf_counter()
    points = read_scan(args.scan)
    mesh = mesh_from_scan(points, depth=args.depth, trim_quantile=args.trim,
                          voxel_m=args.voxel)
    path = save_mesh(mesh, Path(args.out))
    report = {'scan': str(args.scan), 'points': int(len(points)), 'out': str(path),
              'vertices': int(len(mesh.vertices)), 'faces': int(len(mesh.faces)),
              'bounds': [[float(v) for v in row] for row in mesh.bounds],
              'seconds': time.perf_counter() - t0}
    if args.json:
        print(json.dumps(report))
    else:
        print(f"{report['faces']:,} triangles from {report['points']:,} points -> {path} "
              f"({report['seconds']:.1f} s)")
    return 0
