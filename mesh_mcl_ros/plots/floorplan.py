"""Top-down floor plans: a horizontal slice of the mesh at one storey (walls as dark lines) over
that storey's floor points (light cells), with points and trajectories overlaid.

Figures are made with :class:`matplotlib.figure.Figure` directly (no pyplot state, no GUI
backend), so the helpers are safe in workers and on headless machines.
"""

from __future__ import annotations

from pathlib import Path

from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
import numpy as np
import trimesh

#: The plan cuts the mesh this far above the storey's floor (m): above furniture-height clutter,
#: below door lintels, so door openings show as gaps.
SLICE_HEIGHT_M = 1.2
#: Floor points within this height of a storey belong to its plan (m); stairs show on both
#: storeys they join.
STOREY_BAND_M = 1.6
#: Length of the scale bar (m), as in the paper's Fig. 4.
SCALE_BAR_M = 10.0
WALL_COLOR = '0.1'
FLOOR_COLOR = '0.85'
DPI = 150


def slice_segments(mesh: trimesh.Trimesh, z: float) -> np.ndarray:
    """Intersection of ``mesh`` with the plane at height ``z`` (m) as 2-D line segments
    ``(S, 2, 2)`` float64, metres (empty ``(0, 2, 2)`` when the plane misses the mesh)."""
    lines = trimesh.intersections.mesh_plane(mesh, plane_normal=[0.0, 0.0, 1.0],
                                             plane_origin=[0.0, 0.0, float(z)])
    lines = np.asarray(lines, dtype=np.float64).reshape(-1, 2, 3)
    return lines[:, :, :2]


def draw_floorplan(ax: Axes, mesh: trimesh.Trimesh, floor_z: float,
                   floor_points: np.ndarray | None = None, grid_spacing_m: float = 0.1,
                   linewidth: float = 1.0) -> None:
    """Draw one storey on ``ax``: floor points ``(M, 3)`` of that storey (within
    STOREY_BAND_M of ``floor_z``) as light cells, the mesh cut at ``floor_z + SLICE_HEIGHT_M``
    as dark lines. Axes are metres, equal aspect."""
    if floor_points is not None and len(floor_points):
        pts = np.asarray(floor_points, dtype=np.float64)
        pts = pts[np.abs(pts[:, 2] - floor_z) < STOREY_BAND_M]
        if len(pts):
            _draw_cells(ax, pts[:, :2], grid_spacing_m)
    segs = slice_segments(mesh, floor_z + SLICE_HEIGHT_M)
    ax.add_collection(LineCollection(segs, colors=WALL_COLOR, linewidths=linewidth, zorder=2))
    lo, hi = np.asarray(mesh.bounds)[:, :2]
    pad = 1.0
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect('equal')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    _scale_bar(ax, lo, hi)


def overlay_points(ax: Axes, points: np.ndarray, color: str = 'tab:blue', size: float = 4.0,
                   label: str | None = None, **kwargs) -> None:
    """Scatter positions ``(N, 2+)`` (x, y used; metres) over a plan."""
    p = np.asarray(points, dtype=np.float64)
    ax.scatter(p[:, 0], p[:, 1], s=size, c=color, label=label, zorder=3, **kwargs)


def overlay_trajectory(ax: Axes, positions: np.ndarray, color: str = 'tab:red',
                       linewidth: float = 1.2, label: str | None = None,
                       mark_ends: bool = True, **kwargs) -> None:
    """Draw a path ``(T, 2+)`` (x, y; metres) over a plan, with start (circle) and end (cross)
    markers."""
    p = np.asarray(positions, dtype=np.float64)
    ax.plot(p[:, 0], p[:, 1], color=color, linewidth=linewidth, label=label, zorder=4,
            **kwargs)
    if mark_ends and len(p):
        ax.plot(p[0, 0], p[0, 1], 'o', color=color, markersize=5, zorder=5)
        ax.plot(p[-1, 0], p[-1, 1], 'x', color=color, markersize=6, zorder=5)


def floorplan_figure(mesh: trimesh.Trimesh, floor_z: float,
                     floor_points: np.ndarray | None = None, title: str = '') -> Figure:
    """A new figure holding :func:`draw_floorplan` of one storey; the caller overlays and
    saves (``fig.savefig(path)``)."""
    lo, hi = np.asarray(mesh.bounds)[:, :2]
    aspect = (hi[1] - lo[1] + 2) / max(hi[0] - lo[0] + 2, 1e-6)
    fig = Figure(figsize=(8.0, max(2.5, min(12.0, 8.0 * aspect)) + 0.6))
    ax = fig.add_subplot(1, 1, 1)
    draw_floorplan(ax, mesh, floor_z, floor_points)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return fig


def save_floorplans(mesh: trimesh.Trimesh, floor_heights: np.ndarray, out_prefix: str | Path,
                    floor_points: np.ndarray | None = None, title: str = '') -> list[Path]:
    """One PNG per storey, ``{out_prefix}_floor{i}.png``; returns the paths written."""
    out_prefix = Path(out_prefix)
    out_prefix.parent.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, z in enumerate(np.asarray(floor_heights, dtype=np.float64)):
        fig = floorplan_figure(mesh, float(z), floor_points,
                               title=f'{title} floor {i} (z = {z:.2f} m)'.strip())
        path = out_prefix.parent / f'{out_prefix.name}_floor{i}.png'
        fig.savefig(path, dpi=DPI)
        paths.append(path)
    return paths


def _draw_cells(ax: Axes, xy: np.ndarray, spacing: float) -> None:
    """Floor cells ``(M, 2)`` as a light raster (one pixel per grid cell)."""
    lo = xy.min(axis=0) - spacing / 2
    idx = np.floor((xy - lo) / spacing).astype(np.int64)
    shape = idx.max(axis=0) + 1
    img = np.zeros((shape[1], shape[0]))
    img[idx[:, 1], idx[:, 0]] = 1.0
    img = np.ma.masked_equal(img, 0.0)
    extent = (lo[0], lo[0] + shape[0] * spacing, lo[1], lo[1] + shape[1] * spacing)
    ax.imshow(img, origin='lower', extent=extent, cmap=ListedColormap([FLOOR_COLOR]),
              interpolation='nearest', zorder=1)


def _scale_bar(ax: Axes, lo: np.ndarray, hi: np.ndarray) -> None:
    length = SCALE_BAR_M if hi[0] - lo[0] > 1.5 * SCALE_BAR_M else 1.0
    x0, y0 = lo[0], lo[1] - 0.6
    ax.plot([x0, x0 + length], [y0, y0], color='k', linewidth=3, zorder=5)
    ax.text(x0 + length / 2, y0 - 0.2, f'{length:g} m', ha='center', va='top', fontsize=8)
