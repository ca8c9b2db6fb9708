"""Figures of an evaluation run (PNG, matplotlib ``Figure`` without pyplot state).

* :func:`plot_beta_error_map`: paper Fig. 5 -- per storey two panels at the query positions,
  the place-recognition error colour-coded 0-``max_error_m`` and the confidence beta 0-1.
* :func:`plot_particle_snapshots`: per storey the trajectory, the particles and the estimate
  at a few steps of the *Continuous* run.
* :func:`plot_recall_curves`: recall versus radius per method (place recognition and MCL).
* :func:`plot_walk_errors`: per walk the position error of the *Continuous* run step by step,
  steps whose estimate is on the wrong storey marked -- when a filter finds the storey.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

from matplotlib.figure import Figure
import numpy as np
import trimesh

from mesh_mcl_ros.plots.floorplan import (
    DPI, STOREY_BAND_M, draw_floorplan, overlay_points, overlay_trajectory)

#: Panel size of the floor-plan figures, inches.
PANEL_IN = 5.0
#: Radii of the recall curves: 0 to this many metres ...
CURVE_MAX_RADIUS_M = 6.0
#: ... in this many samples.
CURVE_SAMPLES = 121
#: Height (inches) of one row of the recall curves' shared legend, under the panels.
LEGEND_ROW_IN = 0.25
#: Columns of that legend (the plain methods in one, their map-mode rows in the other).
LEGEND_COLUMNS = 2
#: Marker sizes (points^2) of queries and particles.
QUERY_SIZE = 14.0
PARTICLE_SIZE = 2.0
#: Width and height (inches) of one walk's row in the walk-error figure.
WALK_ROW_IN = (9.0, 1.6)


def _on_storey(positions: np.ndarray, storey_ids: np.ndarray, j: int) -> np.ndarray:
    return np.asarray(positions)[np.asarray(storey_ids) == j]


def plot_beta_error_map(path: str | Path, mesh: trimesh.Trimesh, floor_points: np.ndarray,
                        floor_heights: np.ndarray, queries: np.ndarray, storey_ids: np.ndarray,
                        errors: np.ndarray, betas: np.ndarray, method: str,
                        max_error_m: float = 4.0, grid_spacing_m: float = 0.1) -> Path:
    """Paper Fig. 5 for one method: row j = storey j; left the place-recognition error (m,
    colour scale 0..max_error_m), right beta (0..1), both at the query positions (Q, 3)
    assigned to storeys by ``storey_ids`` (Q,)."""
    heights = np.asarray(floor_heights, float).reshape(-1)
    fig = Figure(figsize=(2 * PANEL_IN + 1.5, PANEL_IN * len(heights)))
    for j, z in enumerate(heights):
        q = _on_storey(queries, storey_ids, j)
        for col, (values, vmax, cmap, label) in enumerate((
                (_on_storey(errors, storey_ids, j), max_error_m, 'viridis_r', 'error [m]'),
                (_on_storey(betas, storey_ids, j), 1.0, 'magma', 'beta'))):
            ax = fig.add_subplot(len(heights), 2, 2 * j + col + 1)
            draw_floorplan(ax, mesh, float(z), floor_points, grid_spacing_m)
            sc = ax.scatter(q[:, 0], q[:, 1], c=values, s=QUERY_SIZE, cmap=cmap, vmin=0.0,
                            vmax=vmax, zorder=4, edgecolors='none')
            fig.colorbar(sc, ax=ax, label=label, shrink=0.8)
            ax.set_title(f'{label}, storey {j} (z = {z:.1f} m)', fontsize=9)
    fig.suptitle(f'{method}: place recognition error and confidence beta')
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    return Path(path)


def plot_particle_snapshots(path: str | Path, mesh: trimesh.Trimesh, floor_points: np.ndarray,
                            floor_z: float, trajectory: np.ndarray, snapshots: Sequence,
                            method: str, grid_spacing_m: float = 0.1) -> Path:
    """One panel per snapshot (``evaluation.mcl_runs.Snapshot``: step, particles (N, 3),
    estimate (3,), truth (3,)) over the plan of the storey at ``floor_z``: the trajectory
    (T, 3), particles on this storey in black (others grey), truth orange, estimate green."""
    n = max(len(snapshots), 1)
    fig = Figure(figsize=(PANEL_IN * n, PANEL_IN + 0.5))
    for i, snap in enumerate(snapshots):
        ax = fig.add_subplot(1, n, i + 1)
        draw_floorplan(ax, mesh, floor_z, floor_points, grid_spacing_m)
        overlay_trajectory(ax, trajectory, color='tab:blue', linewidth=0.8)
        parts = np.asarray(snap.particles)
        here = np.abs(parts[:, 2] - floor_z) < STOREY_BAND_M + 1.0
        overlay_points(ax, parts[~here], color='0.6', size=PARTICLE_SIZE)
        overlay_points(ax, parts[here], color='k', size=PARTICLE_SIZE, label='particles')
        overlay_points(ax, np.asarray(snap.truth)[None], color='tab:orange', size=60.0,
                       label='truth', marker='*')
        overlay_points(ax, np.asarray(snap.estimate)[None], color='tab:green', size=40.0,
                       label='estimate')
        err = float(np.linalg.norm(np.asarray(snap.estimate) - np.asarray(snap.truth)))
        ax.set_title(f'step {snap.step}: error {err:.2f} m', fontsize=9)
        if i == 0:
            ax.legend(loc='upper right', fontsize=7)
    fig.suptitle(f'{method}, Continuous MCL, storey at z = {floor_z:.1f} m')
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    return Path(path)


def recall_curve(errors: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Fraction of ``errors`` (E,) within each radius (R,) -> (R,)."""
    e = np.sort(np.asarray(errors, float))
    if len(e) == 0:
        return np.zeros(len(radii))
    return np.searchsorted(e, np.asarray(radii, float), side='right') / len(e)


def curve_styles(panels: Mapping[str, Mapping[str, object]]
                 ) -> tuple[list[str], dict[str, str], dict[str, str]]:
    """Methods of all panels in order of first appearance, and each one's colour and line
    style: the same in every panel (the tenth and later repeat the colours, dashed)."""
    methods = list(dict.fromkeys(m for by_method in panels.values() for m in by_method))
    cycle = [f'C{i}' for i in range(10)]
    colours = {m: cycle[i % len(cycle)] for i, m in enumerate(methods)}
    styles = {m: '-' if i < len(cycle) else '--' for i, m in enumerate(methods)}
    return methods, colours, styles


def plot_recall_curves(path: str | Path, panels: Mapping[str, Mapping[str, np.ndarray]],
                       labels: Mapping[str, str] | None = None,
                       marks_m: Sequence[float] = (4.0, 2.0, 1.0, 0.5)) -> Path:
    """One panel per experiment (``{title: {method: errors (E,) m}}``), recall against radius
    0..CURVE_MAX_RADIUS_M, one curve per method (the same colour in every panel); the table
    radii ``marks_m`` as dotted lines; one legend for all panels, under them (no curve is
    covered)."""
    radii = np.linspace(0.0, CURVE_MAX_RADIUS_M, CURVE_SAMPLES)
    labels = labels or {}
    methods, colours, styles = curve_styles(panels)
    rows = -(-len(methods) // LEGEND_COLUMNS)
    fig = Figure(figsize=(PANEL_IN * len(panels), PANEL_IN * 0.8 + LEGEND_ROW_IN * rows))
    handles = {}
    for i, (title, by_method) in enumerate(panels.items()):
        ax = fig.add_subplot(1, len(panels), i + 1)
        for method, errors in by_method.items():
            (line,) = ax.plot(radii, recall_curve(errors, radii), color=colours[method],
                              linestyle=styles[method], label=labels.get(method, method))
            handles.setdefault(method, line)
        for r in marks_m:
            ax.axvline(r, color='0.7', linestyle=':', linewidth=0.8)
        ax.set_xlim(0.0, CURVE_MAX_RADIUS_M)
        ax.set_ylim(0.0, 1.02)
        ax.set_xlabel('radius [m]')
        ax.set_ylabel('recall')
        ax.set_title(title)
        ax.grid(alpha=0.3)
    bottom = LEGEND_ROW_IN * rows / fig.get_figheight()
    if handles:
        fig.legend([handles[m] for m in methods], [labels.get(m, m) for m in methods],
                   loc='lower center', ncol=LEGEND_COLUMNS, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0.0, bottom, 1.0, 1.0))
    fig.savefig(path, dpi=DPI)
    return Path(path)


def plot_walk_errors(path: str | Path, walks: Mapping[str, Sequence[tuple[np.ndarray,
                                                                          np.ndarray,
                                                                          np.ndarray]]],
                     labels: Mapping[str, str] | None = None, max_error_m: float = 4.0,
                     radius_m: float = 1.0) -> Path:
    """One row per walk: the position error (clipped to ``max_error_m``) against the step,
    one line per method, and a cross on every step whose estimate is on the wrong storey.

    walks: ``{method: [(steps (S,), errors (S,) m, wrong_storey (S,) bool) per walk]}``, every
    method with the same walks; ``radius_m`` is drawn as a dotted line (the recall radius)."""
    labels = labels or {}
    _, colours, styles = curve_styles({'walks': walks})
    n = max((len(w) for w in walks.values()), default=0)
    if n == 0:
        raise ValueError('plot_walk_errors needs at least one walk')
    fig = Figure(figsize=(WALK_ROW_IN[0], WALK_ROW_IN[1] * n + LEGEND_ROW_IN))
    axes = [fig.add_subplot(n, 1, i + 1) for i in range(n)]
    handles = {}
    for method, per_walk in walks.items():
        for ax, (steps, errors, wrong) in zip(axes, per_walk):
            steps, wrong = np.asarray(steps), np.asarray(wrong, bool)
            e = np.minimum(np.asarray(errors, float), max_error_m)
            (line,) = ax.plot(steps, e, color=colours[method], linestyle=styles[method],
                              linewidth=1.0, label=labels.get(method, method))
            ax.scatter(steps[wrong], e[wrong], marker='x', s=10, color=colours[method],
                       linewidths=0.8)
            handles.setdefault(method, line)
    for i, ax in enumerate(axes):
        ax.axhline(radius_m, color='0.6', linestyle=':', linewidth=0.8)
        ax.set_ylim(0.0, max_error_m * 1.05)
        ax.set_ylabel(f'walk {i}\nerror [m]', fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel('step (x: estimate on a wrong storey)')
    axes[0].set_title(f'MCL Continuous: position error per step (clipped at {max_error_m:g} m)')
    bottom = LEGEND_ROW_IN / fig.get_figheight()
    fig.legend([handles[m] for m in walks], [labels.get(m, m) for m in walks],
               loc='lower center', ncol=LEGEND_COLUMNS, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0.0, bottom, 1.0, 1.0))
    fig.savefig(path, dpi=DPI)
    return Path(path)
