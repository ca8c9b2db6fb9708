"""``mesh-mcl simulate (--world NAME | --mesh FILE) --out DIR [--n 8]``: floors, V, sampled
poses and simulated scans of a building, as PNGs and a JSON summary.

Writes ``DIR/floors.png`` (top-down floor points coloured by height, sampled poses as arrows),
``DIR/scan_<i>.png`` (3-D and top-down view of the first :data:`MAX_SCAN_PLOTS` scans, sensor
frame) and ``DIR/summary.json`` (mesh, floors, storey heights, V, per-scan figures).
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
from mesh_mcl_ros.errors import InputError
from mesh_mcl_ros.geometry import yaw_of

log = logging.getLogger(__name__)

#: Scans drawn as PNGs (all ``--n`` are summarised in the JSON).
MAX_SCAN_PLOTS = 4
#: Floor points drawn in floors.png at most (a random subset keeps big sites fast).
MAX_FLOOR_PLOT_POINTS = 400_000
#: Floor points up to this far below a storey height are drawn with that storey, metres.
STOREY_SLACK_M = 0.25
#: Poses are drawn with the storey below ``z - PLOT_SENSOR_HEIGHT_M`` (a typical mounting).
PLOT_SENSOR_HEIGHT_M = 0.7


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser('simulate', help='extract floors, sample poses, simulate LiDAR scans')
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument('--world', help='a benchmark world name (mesh-mcl world list)')
    src.add_argument('--mesh', help='a mesh file: PLY/OBJ/STL/GLB/OFF or IFC/IFCZIP, metres')
    p.add_argument('--out', required=True, help='output folder')
    p.add_argument('--n', type=int, default=8, help='number of poses / scans (default 8)')
    p.add_argument('--seed', type=int, default=0, help='random seed')
    p.add_argument('--full', action='store_true',
                   help="the sensor's full horizontal resolution (default: sim_azimuth_steps)")
    p.add_argument('--config', help='YAML config file on top of the defaults')
    p.add_argument('--set', nargs='*', default=[], metavar='SECTION.KEY=VALUE')
    p.add_argument('--json', action='store_true', help='print the summary JSON on stdout')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mesh_mcl_ros.lidar import get_pattern, LidarSimulator
    from mesh_mcl_ros.mesh import Building, load_mesh

    cfg = Config.load(args.config) if args.config else Config()
    cfg.override(args.set)
    if args.n < 1:
        raise InputError('--n must be >= 1')
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    if args.world:
        from mesh_mcl_ros.worlds import load_building_mesh
        mesh, source = load_building_mesh(args.world), f'world:{args.world}'
    else:
        mesh, source = load_mesh(args.mesh, cfg.mesh), str(args.mesh)
    t0 = time.perf_counter()
    building = Building.from_mesh(mesh, cfg)
    floors_s = time.perf_counter() - t0
    pattern = get_pattern(cfg.sensor, full=args.full)
    sim = LidarSimulator(building.mesh_map, pattern, cfg.noise)
    poses = building.sampler.sample(args.n, rng)
    t0 = time.perf_counter()
    ranges = sim.ranges(poses, rng)
    scans = sim.scans_from_ranges(ranges, rng, cfg.preprocess, poses)
    raw_counts = np.isfinite(ranges).sum(axis=1).tolist()
    sim_s = time.perf_counter() - t0
    heights = building.floor_heights()
    summary = {
        'source': source,
        'fingerprint': building.mesh_map.fingerprint,
        'faces': int(len(building.mesh_map.faces)),
        'bounds_m': np.round(building.mesh_map.bounds, 3).tolist(),
        'floor_points': int(len(building.floor_points)),
        'floors_found': int(len(heights)),
        'storey_heights_m': np.round(heights, 3).tolist(),
        'volume_m3': building.volume_m3,
        'floors_s': round(floors_s, 3),
        'sensor': pattern.name,
        'rays_per_scan': int(len(pattern.directions)),
        'scans': [{'pose': np.round(p, 4).tolist(), 'returns': c,
                   'median_range_m': round(float(np.median(np.linalg.norm(s, axis=1))), 3)}
                  for p, c, s in zip(poses, raw_counts, scans)],
        'points_per_scan': int(scans.shape[1]),
        'sim_s': round(sim_s, 3),
    }
    _plot_floors(out / 'floors.png', building.floor_points, heights, poses, rng)
    for i in range(min(MAX_SCAN_PLOTS, len(scans))):
        _plot_scan(out / f'scan_{i}.png', scans[i], i)
    with (out / 'summary.json').open('w') as f:
        json.dump(summary, f, indent=2)
    log.info('%s: %d floor points, %d storeys at %s m, V = %.0f m^3; %d scans -> %s',
             source, summary['floor_points'], summary['floors_found'],
             summary['storey_heights_m'], building.volume_m3, len(scans), out)
    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write('\n')
    return 0


def _plot_floors(path: Path, floor_points: np.ndarray, heights: np.ndarray, poses: np.ndarray,
                 rng: np.random.Generator) -> None:
    """One top-down panel per storey (stairs and ramps go with the storey below them)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    pts = floor_points
    if len(pts) > MAX_FLOOR_PLOT_POINTS:
        pts = pts[rng.choice(len(pts), MAX_FLOOR_PLOT_POINTS, replace=False)]
    levels = heights if len(heights) else np.array([pts[:, 2].min()])
    storey = _storey_of(pts[:, 2], levels)
    pose_storey = _storey_of(poses[:, 2] - PLOT_SENSOR_HEIGHT_M, levels)
    lo, hi = floor_points.min(axis=0), floor_points.max(axis=0)
    ext = np.maximum(hi[:2] - lo[:2], 1.0)
    n = len(levels)
    width = min(6.0 * n, 24.0)
    fig, axes = plt.subplots(1, n, figsize=(width, width / n * ext[1] / ext[0] + 1.0),
                             squeeze=False, layout='constrained')
    yaw = yaw_of(poses[:, 3:7])
    for k, ax in enumerate(axes[0]):
        sel = pts[storey == k]
        sel = sel[np.argsort(sel[:, 2])]
        sc = ax.scatter(sel[:, 0], sel[:, 1], c=sel[:, 2], s=1.5, cmap='viridis',
                        vmin=lo[2], vmax=hi[2], linewidths=0)
        on = np.flatnonzero(pose_storey == k)
        ax.quiver(poses[on, 0], poses[on, 1], np.cos(yaw[on]), np.sin(yaw[on]), color='red',
                  width=0.006, scale=20, label='sampled sensor poses')
        for i in on[on < MAX_SCAN_PLOTS]:
            ax.annotate(str(i), poses[i, :2], color='red', fontsize=10, xytext=(4, 4),
                        textcoords='offset points')
        ax.set_xlim(lo[0] - 1, hi[0] + 1)
        ax.set_ylim(lo[1] - 1, hi[1] + 1)
        ax.set_aspect('equal')
        ax.set_xlabel('x [m]')
        ax.set_ylabel('y [m]')
        ax.set_title(f'storey at z = {levels[k]:.2f} m ({len(sel)} points shown)')
        if len(on):
            ax.legend(loc='upper right')
    fig.colorbar(sc, ax=list(axes[0]), label='floor height z [m]', shrink=0.8)
    fig.suptitle(f'{len(floor_points)} floor points, {len(poses)} sampled poses')
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _storey_of(z: np.ndarray, levels: np.ndarray) -> np.ndarray:
    """Index of the storey at or below each height (with half a step of slack)."""
    idx = np.searchsorted(levels, z + STOREY_SLACK_M, side='right') - 1
    return np.clip(idx, 0, len(levels) - 1)


def _plot_scan(path: Path, scan: np.ndarray, index: int) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(13, 6))
    ax3 = fig.add_subplot(1, 2, 1, projection='3d')
    ax3.scatter(scan[:, 0], scan[:, 1], scan[:, 2], c=scan[:, 2], s=1, cmap='viridis')
    ax3.set_xlabel('x [m]')
    ax3.set_ylabel('y [m]')
    ax3.set_zlabel('z [m]')
    ax3.set_title(f'scan {index}: {len(scan)} points, sensor frame')
    ax = fig.add_subplot(1, 2, 2)
    sc = ax.scatter(scan[:, 0], scan[:, 1], c=scan[:, 2], s=1, cmap='viridis')
    ax.plot([0], [0], 'r^', markersize=8, label='sensor (x forward)')
    fig.colorbar(sc, ax=ax, label='z [m]', shrink=0.8)
    ax.set_aspect('equal')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_title('top-down')
    ax.legend(loc='upper right')
    fig.savefig(path, dpi=100, bbox_inches='tight')
    plt.close(fig)
