"""``mesh-mcl inspect FILE_OR_WORLD [--json]``: what the pipeline sees in a user's building.

Prints the mesh size and bounds, the storeys with their floor area (floor points x the
``floors.grid_spacing_m`` cell), the navigable volume V (the uniform density 1/V of the
confidence loss), the walk graph (``trajectories.NavGraph``: its components, the share of the
walkable floor in the largest, which storeys and -- for IFC files, from the ``IfcSpace``
solids -- which rooms that reaches), how alike the storeys look to the LiDAR
(:mod:`mesh_mcl_ros.lidar.storey_likeness`: noise-free scans at the same x, y and yaw on two
storeys, compared), and for IFC files the classes merged with their triangle counts, the
classes left out (``mesh.ifc_exclude``) with their element counts and the doors.
Writes one floor plan per storey (``--out``) with the walk graph drawn on it: the check to run
before spending an hour on training a model for the building.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
import sys
import time

import numpy as np

from mesh_mcl_ros.config import Config

log = logging.getLogger(__name__)

#: Below this share of the walkable floor in the largest walk component, the report says why
#: walks may miss parts of the building.
LOW_MAIN_FRACTION = 0.9
#: Below this median share of rays apart, two storeys count as alike to the LiDAR and the
#: report says what that means for localization.
ALIKE_RAYS_APART = 0.01
#: Seed of the poses of the storey comparison (the report is the same on every run).
LIKENESS_SEED = 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser('inspect', help='storeys, floor area, V and IFC classes of a building',
                       description='What the pipeline sees in a building mesh or IFC file: '
                                   'storeys and floor area per storey, navigable volume V, '
                                   'and for IFC the classes merged and left out.')
    p.add_argument('mesh', metavar='FILE_OR_WORLD',
                   help='a mesh / IFC file or a benchmark world name (hall, apartment, ...)')
    p.add_argument('--config', help='YAML config file (floors.*, volume.* sections)')
    p.add_argument('--set', nargs='*', default=[], metavar='SECTION.KEY=VALUE')
    p.add_argument('--out', help='folder for the per-storey floor plans '
                                 '(default: inspect_<name> in the current folder)')
    p.add_argument('--no-plots', action='store_true', help='write no floor plans')
    p.add_argument('--json', action='store_true', help='print one JSON object on stdout')
    p.set_defaults(func=run)


def inspect_building(target: str, cfg: Config, plots_dir: str | Path | None = None) -> dict:
    """The report of ``run`` as a dict (metres, square metres, cubic metres, seconds); with
    ``plots_dir``, also writes the floor plans there (``floor_plans`` lists them)."""
    from mesh_mcl_ros.lidar.storey_likeness import storey_likeness
    from mesh_mcl_ros.mesh import Building
    from mesh_mcl_ros.mesh.ifc import (DOOR_COUNT_KEY, IFC_CLASSES_KEY, IFC_EXCLUDED_KEY,
                                       rooms_of_points, SPACES_KEY)
    from mesh_mcl_ros.trajectories import NavGraph
    from mesh_mcl_ros.worlds import load_building_mesh
    from mesh_mcl_ros.worlds.primitives import LAYOUT_KEY

    t0 = time.perf_counter()
    mesh = load_building_mesh(target, cfg.mesh)
    t_load = time.perf_counter() - t0
    building = Building.from_mesh(mesh, cfg)
    graph = NavGraph(building)
    cell_m2 = cfg.floors.grid_spacing_m ** 2
    z = building.floor_points[:, 2]
    heights = building.floor_heights()
    # every floor point belongs to its nearest storey (stairs and ramps included)
    nearest = np.argmin(np.abs(z[:, None] - heights[None, :]), axis=1) if len(heights) else []
    walkable = int(graph.walkable.sum())
    main_storeys = {int(s) for s in np.unique(graph.storey[graph.main])}
    storeys = [{'height_m': round(float(h), 3),
                'floor_area_m2': round(float(np.sum(nearest == i) * cell_m2), 1),
                'walk_main_component': i in main_storeys}
               for i, h in enumerate(heights)]
    labels = graph.labels[graph.labels >= 0]
    spaces = mesh.metadata.get(SPACES_KEY, [])
    rooms = None
    if spaces:
        # the Building placed its walk points in the rooms already (Building.walk_rooms)
        room = graph.room if graph.room is not None else rooms_of_points(graph.points, spaces)
        with_floor = sorted({int(r) for r in room[room >= 0]})
        reached = {int(r) for r in room[graph.main] if r >= 0}
        rooms = {'ifc_spaces': len(spaces), 'with_floor': len(with_floor),
                 'reached': len(reached),
                 'not_reached': [spaces[r]['name'] or spaces[r]['guid']
                                 for r in with_floor if r not in reached]}
    layout_doors = len(mesh.metadata.get(LAYOUT_KEY, {}).get('doors', []))
    report = {
        'mesh': target,
        'vertices': int(len(mesh.vertices)), 'triangles': int(len(mesh.faces)),
        'bounds_m': np.round(np.asarray(mesh.bounds), 3).tolist(),
        'fingerprint': building.mesh_map.fingerprint,
        'storeys': storeys,
        'floor_points': int(len(z)),
        'floor_area_m2': round(float(len(z) * cell_m2), 1),
        'volume_m3': round(float(building.volume_m3), 1),
        'doors': int(mesh.metadata.get(DOOR_COUNT_KEY, layout_doors)),
        'door_state': cfg.mesh.ifc_doors if IFC_CLASSES_KEY in mesh.metadata else 'open',
        'walk_components': int(len(np.unique(labels))),
        'walk_main_component_fraction': round(len(graph.main) / max(walkable, 1), 4),
        'walk_storeys_reached': len(main_storeys),
        'rooms': rooms,
        'storey_likeness': storey_likeness(building.mesh_map, building.floor_points, heights,
                                           cfg, np.random.default_rng(LIKENESS_SEED)),
        'ifc_classes': dict(mesh.metadata.get(IFC_CLASSES_KEY, {})),
        'ifc_excluded': dict(mesh.metadata.get(IFC_EXCLUDED_KEY, {})),
        'load_s': round(t_load, 2),
    }
    report['floor_plans'] = [str(p) for p in _plans(mesh, graph, heights, plots_dir, target)] \
        if plots_dir is not None else []
    report['total_s'] = round(time.perf_counter() - t0, 2)
    return report


def _plans(mesh, graph, heights: np.ndarray, out: str | Path, name: str) -> list[Path]:
    """One PNG per storey: floor points, walk-graph main component (blue), other walkable
    components (orange)."""
    from mesh_mcl_ros.plots.floorplan import DPI, floorplan_figure, overlay_points

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    in_main = np.zeros(len(graph.points), bool)
    in_main[graph.main] = True
    paths = []
    for i, h in enumerate(heights):
        on = graph.storey == i
        fig = floorplan_figure(mesh, float(h), graph.points[on],
                               title=f'{Path(name).name} storey {i}, z = {h:.2f} m\nwalk graph: '
                                     'main component blue, others orange')
        ax = fig.axes[0]
        overlay_points(ax, graph.points[on & in_main], color='tab:blue', size=0.5)
        overlay_points(ax, graph.points[on & graph.walkable & ~in_main], color='tab:orange',
                       size=0.5)
        path = out / f'storey{i}.png'
        fig.savefig(path, dpi=DPI)
        paths.append(path)
    return paths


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
    lines.append(f'  walk graph: {r["walk_components"]} component(s), the largest holds '
                 f'{100 * r["walk_main_component_fraction"]:.1f} % of the walkable floor and '
                 f'reaches {r["walk_storeys_reached"]} of {len(r["storeys"])} storeys'
                 + (f', {r["rooms"]["reached"]} of {r["rooms"]["with_floor"]} rooms'
                    if r['rooms'] else ''))
    if r['rooms'] and r['rooms']['not_reached']:
        lines.append('  rooms the walks cannot reach: ' + ', '.join(r['rooms']['not_reached']))
    if r['walk_main_component_fraction'] < LOW_MAIN_FRACTION:
        lines.append('  hint: walks (evaluation, demo, simulate-bag) stay in the largest '
                     'component; closed doors (mesh.ifc_doors), gaps wider than 0.2 m or steps '
                     'higher than 0.25 m split the floor; see the floor plans')
    alike = []
    for pair in r['storey_likeness']:
        i, j = pair['storeys']
        if not pair['poses']:
            lines.append(f'  storeys {i} / {j}: no common floor to compare scans on')
            continue
        lines.append(f'  storeys {i} / {j}: scans at the same x, y, yaw differ in '
                     f'{100 * pair["median_rays_apart"]:.1f} % of their rays (median of '
                     f'{pair["poses"]} poses), {100 * pair["poses_apart"]:.0f} % of the poses '
                     'in more than 5 %')
        if pair['median_rays_apart'] < ALIKE_RAYS_APART:
            alike.append(f'{i} / {j}')
    if alike:
        lines.append(f'  hint: storeys {", ".join(alike)} look the same to the LiDAR from most '
                     'places; no single scan tells them apart, so expect estimates on the '
                     'wrong storey until the walk passes a place where they differ')
    lines.append(f'  doors: {r["doors"]} ({r["door_state"]} in the map)')
    if r['ifc_classes']:
        lines.append('  IFC classes read (triangles): ' + ', '.join(
            f'{k} {v:,}' for k, v in sorted(r['ifc_classes'].items(), key=lambda kv: -kv[1])))
    if r['ifc_excluded']:
        lines.append('  IFC classes left out (elements): ' + ', '.join(
            f'{k} {v}' for k, v in r['ifc_excluded'].items()))
    if r['floor_plans']:
        lines.append(f'  floor plans: {", ".join(r["floor_plans"])}')
    lines.append(f'  fingerprint {r["fingerprint"][:12]}; loaded in {r["load_s"]:.1f} s, '
                 f'{r["total_s"]:.1f} s in all')
    return '\n'.join(lines)


def run(args: argparse.Namespace) -> int:
    cfg = Config.load(args.config) if args.config else Config()
    cfg.override(args.set)
    plots = None if args.no_plots else \
        (args.out or f'inspect_{Path(args.mesh).stem}')
    report = inspect_building(args.mesh, cfg, plots)
    if args.json:
        json.dump(report, sys.stdout, indent=2)
        sys.stdout.write('\n')
    else:
        sys.stdout.write(format_report(report) + '\n')
    return 0
