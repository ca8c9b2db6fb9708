"""``mesh-mcl locate --mesh FILE_OR_WORLD --scan FILE [--model FILE]``: where in the building
was this scan taken? One scan, no initial pose (``mesh_mcl_ros.locate``).

Prints the distinct hypotheses, best first (sensor pose in the map frame, beam score, whether
the registration against the mesh was accepted), and with ``--out`` writes ``locate.json`` and
``locate.png`` (the storey's floor plan, the scan drawn at the best pose, the hypotheses as
numbered arrows). The scan file is one sweep in the sensor frame (PCD, PLY, XYZ, XYZN, XYZRGB,
PTS or an ``(N, 3)`` ``.npy``); without ``--model`` the whole standable floor is searched with
the map alone, with it the search covers the model's MoG components.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys

import numpy as np

from mesh_mcl_ros.config import Config

#: Scan points drawn in locate.png at most.
MAX_PLOT_POINTS = 20_000
#: Arrow length of the hypotheses in locate.png, metres.
ARROW_M = 0.6
#: locate.png draws the scan points within this height of the plan's cut (metres): the walls
#: the cut shows, not the floor and ceiling.
PLOT_BAND_M = 0.5


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser('locate', help='global localization of one scan file in a mesh',
                       description='Where in the building was this scan taken? Heading '
                                   'search, candidate poses scored against the mesh by the '
                                   'beam model, the best registered (ICP).')
    p.add_argument('--mesh', required=True, metavar='FILE_OR_WORLD',
                   help='the map: a mesh / IFC file or a benchmark world name')
    p.add_argument('--scan', required=True,
                   help='one scan, sensor frame, metres: .pcd .ply .xyz .xyzn .xyzrgb .pts '
                        '.npy')
    p.add_argument('--model', help='an exported model (.pt) whose MoG proposes the candidates '
                                   '(default: search the whole standable floor)')
    p.add_argument('--out', help='folder for locate.json and locate.png')
    p.add_argument('--seed', type=int, default=0, help='seed of the point and beam draws')
    p.add_argument('--config', help='YAML config file (locate.*, filter.map_*, refine.*)')
    p.add_argument('--set', nargs='*', default=[], metavar='SECTION.KEY=VALUE')
    p.add_argument('--json', action='store_true', help='print one JSON object on stdout')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mesh_mcl_ros.lidar.scan_files import read_scan
    from mesh_mcl_ros.locate import locate
    from mesh_mcl_ros.mesh import MeshMap
    from mesh_mcl_ros.worlds import load_building_mesh

    cfg = Config.load(args.config) if args.config else Config()
    cfg.override(args.set)
    points = read_scan(args.scan)
    mesh = load_building_mesh(args.mesh, cfg.mesh)
    mesh_map = MeshMap(mesh.vertices, mesh.faces)
    model = None
    if args.model:
        from mesh_mcl_ros.model.observation import ObservationModel
        model = ObservationModel.load(args.model, mesh_fingerprint=mesh_map.fingerprint,
                                      mesh_map=mesh_map)
    result = locate(points, mesh_map, cfg, model=model, seed=args.seed,
                    progress=not args.no_progress and sys.stderr.isatty())
    report = result.to_dict()
    report.update({'mesh': str(args.mesh), 'scan': str(args.scan),
                   'model': None if not args.model else str(args.model),
                   'scan_points': int(len(points))})
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / 'locate.json').write_text(json.dumps(report, indent=2) + '\n')
        report['plot'] = str(plot_result(out / 'locate.png', mesh, mesh_map, points, result,
                                         cfg))
    if args.json:
        print(json.dumps(report))
    else:
        print(format_report(report))
    return 0


def format_report(report: dict) -> str:
    """The human-readable table of ``run``."""
    headings = report['heading_source'] if report['heading_fallback'] else \
        ', '.join(f'{v:.1f}' for v in report['headings_deg']) + ' deg'
    lines = [f"{report['candidates']:,} candidate poses ({report['source']}), headings "
             f"{headings}, {report['seconds']:.1f} s"]
    if report.get('beta') is not None:
        lines.append(f"model confidence beta {report['beta']:.2f}")
    lines.append(' #        x        y        z   yaw[deg]  score[nats]  registered')
    for i, h in enumerate(report['hypotheses']):
        reg = 'yes' if h['registered'] else f"no ({h['registration_reason']})"
        lines.append(f"{i:2d} {h['x']:8.3f} {h['y']:8.3f} {h['z']:8.3f} {h['yaw_deg']:10.2f} "
                     f"{h['score']:12.1f}  {reg}")
    registered = [h for h in report['hypotheses'] if h['registered']]
    if len(registered) > 1:
        margin = registered[0]['score'] - registered[1]['score']
        lines.append(f'score margin between the two best registered hypotheses: {margin:.1f} '
                     'nats')
    if report['ambiguous']:
        lines.append('AMBIGUOUS: the second hypothesis fits nearly as well as the best '
                     '(locate.ambiguous_margin); this scan alone cannot tell them apart')
    return '\n'.join(lines)


def plot_result(path: Path, mesh, mesh_map, points: np.ndarray, result, cfg: Config) -> Path:
    """``locate.png``: the best hypothesis's storey, the scan at the best pose, the
    hypotheses as numbered arrows."""
    from matplotlib.figure import Figure

    from mesh_mcl_ros import geometry
    from mesh_mcl_ros.plots.floorplan import draw_floorplan, SLICE_HEIGHT_M

    best = result.best.pose
    down = np.array([[0.0, 0.0, -1.0]])
    t = float(np.asarray(mesh_map.cast(best[None, :3], down)).reshape(-1)[0])
    floor_z = best[2] - t if np.isfinite(t) else float(mesh_map.bounds[0, 2])
    fig = Figure(figsize=(8, 7))
    ax = fig.add_subplot(1, 1, 1)
    draw_floorplan(ax, mesh, floor_z)
    world = geometry.transform_points(best, np.asarray(points))
    world = world[np.abs(world[:, 2] - floor_z - SLICE_HEIGHT_M) < PLOT_BAND_M]
    if len(world) > MAX_PLOT_POINTS:
        world = world[np.random.default_rng(0).choice(len(world), MAX_PLOT_POINTS,
                                                      replace=False)]
    ax.scatter(world[:, 0], world[:, 1], s=0.3, c='tab:red', alpha=0.5, zorder=3,
               label=f'scan at the best pose (within {PLOT_BAND_M} m of the cut)')
    for i, h in enumerate(result.hypotheses):
        yaw = float(geometry.yaw_of(h.pose[3:]))
        color = 'tab:green' if i == 0 else 'tab:blue'
        ax.arrow(h.pose[0], h.pose[1], ARROW_M * np.cos(yaw), ARROW_M * np.sin(yaw),
                 width=0.05, color=color, zorder=4)
        ax.annotate(str(i), (h.pose[0], h.pose[1]), xytext=(4, 4), textcoords='offset points',
                    color=color, zorder=5)
    ax.set_title(f'locate: best {best[0]:.2f}, {best[1]:.2f}, {best[2]:.2f} m, '
                 f'{np.degrees(geometry.yaw_of(best[3:])):.1f} deg')
    ax.legend(loc='upper right', fontsize=8)
    fig.savefig(path, dpi=120, bbox_inches='tight')
    return path
