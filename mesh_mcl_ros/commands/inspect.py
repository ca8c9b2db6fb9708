"""``mesh-mcl inspect FILE_OR_WORLD [--json]``: what the pipeline sees in a user's building.

Prints the mesh size and bounds, the storeys with their floor area (floor points x the
``floors.grid_spacing_m`` cell), the navigable volume V (the uniform density 1/V of the
confidence loss), and for IFC files the classes merged with their triangle counts and the
classes left out (``mesh.loading.IFC_EXCLUDED_TYPES``) with their element counts -- the
check to run before training a model for the building.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time

import numpy as np

from mesh_mcl_ros.config import Config

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser('inspect', help='storeys, floor area, V and IFC classes of a building',
                       description='What the pipeline sees in a building mesh or IFC file: '
                                   'storeys and floor area per storey, navigable volume V, '
                                   'and for IFC the classes merged and left out.')
    p.add_argument('mesh', metavar='FILE_OR_WORLD',
                   help='a mesh / IFC file or a benchmark world name (hall, apartment, ...)')
    p.add_argument('--config', help='YAML config file (floors.*, volume.* sections)')
    p.add_argument('--set', nargs='*', default=[], metavar='SECTION.KEY=VALUE')
    p.add_argument('--json', action='store_true', help='print one JSON object on stdout')
    p.set_defaults(func=run)


def inspect_building(target: str, cfg: Config) -> dict:
    """The report of ``run`` as a dict (metres, square metres, cubic metres, seconds)."""
    from mesh_mcl_ros.mesh import Building
    from mesh_mcl_ros.mesh.loading import IFC_CLASSES_KEY, IFC_EXCLUDED_KEY
    from mesh_mcl_ros.worlds import load_building_mesh

    t0 = time.perf_counter()
    mesh = load_building_mesh(target)
    t_load = time.perf_counter() - t0
    building = Building.from_mesh(mesh, cfg)
    cell_m2 = cfg.floors.grid_spacing_m ** 2
    z = building.floor_points[:, 2]
    heights = building.floor_heights()
    # every floor point belongs to its nearest storey (stairs and ramps included)
    nearest = np.argmin(np.abs(z[:, None] - heights[None, :]), axis=1) if len(heights) else []
    storeys = [{'height_m': round(float(h), 3),
                'floor_area_m2': round(float(np.sum(nearest == i) * cell_m2), 1)}
               for i, h in enumerate(heights)]
    return {
        'mesh': target,
        'vertices': int(len(mesh.vertices)), 'triangles': int(len(mesh.faces)),
        'bounds_m': np.round(np.asarray(mesh.bounds), 3).tolist(),
        'fingerprint': building.mesh_map.fingerprint,
        'storeys': storeys,
        'floor_points': int(len(z)),
        'floor_area_m2': round(float(len(z) * cell_m2), 1),
        'volume_m3': round(float(building.volume_m3), 1),
        'ifc_classes': dict(mesh.metadata.get(IFC_CLASSES_KEY, {})),
        'ifc_excluded': dict(mesh.metadata.get(IFC_EXCLUDED_KEY, {})),
        'load_s': round(t_load, 2), 'total_s': round(time.perf_counter() - t0, 2),
    }


def format_report(r: dict) -> str:
    lines = [f'{r["mesh"]}: {r["vertices"]:,} vertices, {r["triangles"]:,} triangles, '
             f'bounds {r["bounds_m"][0]} .. {r["bounds_m"][1]} m',
             f'  navigable volume V = {r["volume_m3"]:,.0f} m^3, floor area '
             f'{r["floor_area_m2"]:,.0f} m^2 ({r["floor_points"]:,} floor points)']
    for i, s in enumerate(r['storeys']):
        lines.append(f'  storey {i}: z = {s["height_m"]:.2f} m, floor {s["floor_area_m2"]:,.0f} '
                     'm^2')
    if not r['storeys']:
        lines.append('  no storey found: is the mesh in metres, z up, with floors under '
                     'ceilings 2-10 m above?')
    if r['ifc_classes']:
        lines.append('  IFC classes merged (triangles): ' + ', '.join(
            f'{k} {v:,}' for k, v in sorted(r['ifc_classes'].items(), key=lambda kv: -kv[1])))
    if r['ifc_excluded']:
        lines.append('  IFC classes left out (elements): ' + ', '.join(
            f'{k} {v}' for k, v in r['ifc_excluded'].items()))
    lines.append(f'  fingerprint {r["fingerprint"][:12]}; loaded in {r["load_s"]:.1f} s, '
                 f'{r["total_s"]:.1f} s in all')
    return '\n'.join(lines)


def run(args: argparse.Namespace) -> int:
    cfg = Config.load(args.config) if args.config else Config()
    cfg.override(args.set)
    report = inspect_building(args.mesh, cfg)
    if args.json:
        json.dump(report, sys.stdout, indent=2)
        sys.stdout.write('\n')
    else:
        sys.stdout.write(format_report(report) + '\n')
    return 0
