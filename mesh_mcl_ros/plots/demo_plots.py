"""Pictures of a demo run (``mesh-mcl demo``): what the localizer did, over the floor plans.

* :func:`plot_particles_gif`: an animated GIF, one panel per storey, one frame per filter
  update (evenly subsampled): the particles on that storey, the MoG means, the truth with its
  trail and the estimate;
* :func:`plot_keyframe_strip`: the same at a few key frames (start, up to the first fix,
  after it, end) as one PNG, storeys as rows;
* :func:`plot_trajectories`: per storey the true path and the estimates coloured by error;
* :func:`plot_error_beta`: error, beta and cluster count over time, the first fix marked
  and the converged spans shaded.

Positions are base positions in the map, metres; a position belongs to the highest storey
whose floor is below ``z + STOREY_MARGIN_M``. Figures use ``matplotlib.figure.Figure`` (no
pyplot state); the GIF frames are blitted on an Agg canvas and written by Pillow.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional, Sequence

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator
import numpy as np
from PIL import Image
import trimesh

from mesh_mcl_ros.plots.floorplan import DPI, draw_floorplan

#: A position is on storey j when floor_heights[j] <= z + STOREY_MARGIN_M (the highest such
#: j; the base rides 0.3-1 m above its floor, estimates may sit a little low), metres.
STOREY_MARGIN_M = 0.5
#: Floor-plan panel width, inches (height follows the map's aspect).
PANEL_IN = 5.0
STRIP_PANEL_IN = 3.2
#: GIF: frame rate, resolution, and how many frame periods the last frame stays (a pause).
GIF_FPS = 4
GIF_DPI = 72
GIF_HOLD_FRAMES = 6
#: Marker sizes (points^2).
PARTICLE_SIZE = 3.0
TRUTH_SIZE = 140.0
ESTIMATE_SIZE = 90.0
MEAN_SIZE = 70.0
#: Share of the figure height kept under the panels for the legend (GIF; strip per row).
LEGEND_SPACE = 0.08
#: Colour scale of the trajectory figure's error dots, metres, and its colour map.
ERROR_MAX_M = 4.0
ERROR_CMAP = 'viridis_r'
COLORS = {'particles': 'k', 'truth': 'tab:orange', 'estimate': 'tab:blue',
          'means': 'tab:green', 'fix': 'tab:green'}


@dataclass
class Frame:
    """One filter update as drawn: time (s since the bag start), particles ``(N, 3)`` (or
    None), estimate ``(3,)``, truth ``(3,)``, MoG means ``(K, 3)`` (or None), error (m),
    beta, clusters, converged. The global initialisation is a frame without an estimate
    (``estimate`` None, error and beta NaN)."""

    t_s: float
    particles: Optional[np.ndarray]
    estimate: Optional[np.ndarray]
    truth: np.ndarray
    means: Optional[np.ndarray]
    error_m: float
    beta: float
    clusters: int
    converged: bool

    @property
    def is_update(self) -> bool:
        return self.estimate is not None


def frames_of(records: Sequence[Any], initial_particles: Optional[np.ndarray] = None,
              initial_truth: Optional[np.ndarray] = None) -> list[Frame]:
    """Frames of ``demo.UpdateRecord`` s (any objects with the same attributes), after a
    frame of the global initialisation at t = 0 when ``initial_particles`` ``(N, 3)`` and
    ``initial_truth`` ``(3,)`` are given."""
    frames = [Frame(r.t_s, r.particles, np.asarray(r.position), np.asarray(r.truth), r.means,
                    r.error_m, r.beta, r.clusters, r.converged) for r in records]
    if initial_particles is not None and initial_truth is not None:
        nan = float('nan')
        frames.insert(0, Frame(0.0, np.asarray(initial_particles), None,
                               np.asarray(initial_truth, dtype=np.float64), None, nan, nan, 0,
                               False))
    return frames


def storey_of(z: np.ndarray, floor_heights: np.ndarray) -> np.ndarray:
    """Storey index ``(N,)`` int of heights ``z`` ``(N,)`` m (see :data:`STOREY_MARGIN_M`)."""
    heights = np.sort(np.asarray(floor_heights, dtype=np.float64).reshape(-1))
    idx = np.searchsorted(heights, np.asarray(z, dtype=np.float64) + STOREY_MARGIN_M,
                          side='right') - 1
    return np.clip(idx, 0, max(len(heights) - 1, 0))


def select_frames(n: int, k: int) -> np.ndarray:
    """``min(n, k)`` indices of ``range(n)`` spread evenly, first and last included."""
    if n <= 0:
        return np.zeros(0, dtype=np.int64)
    return np.unique(np.round(np.linspace(0, n - 1, min(n, max(k, 1)))).astype(np.int64))


def key_frames(frames: Sequence[Frame], k: int, fix_radius_m: float) -> np.ndarray:
    """Up to ``k`` frame indices telling the story: the start, frames up to the first fix
    (the first error within ``fix_radius_m``), frames after it, the end."""
    n = len(frames)
    errors = np.array([f.error_m for f in frames])
    fixed = np.flatnonzero(errors <= fix_radius_m)
    if n <= k or not len(fixed) or fixed[0] in (0, n - 1):
        return select_frames(n, k)
    fix = int(fixed[0])
    before = np.round(np.linspace(0, fix, k // 2)).astype(np.int64)
    after = np.round(np.linspace(fix, n - 1, k - k // 2 + 1)).astype(np.int64)
    return np.unique(np.concatenate([before, after]))[:k]


def _panel_size(mesh: trimesh.Trimesh, width_in: float) -> tuple[float, float]:
    lo, hi = np.asarray(mesh.bounds)[:, :2]
    aspect = (hi[1] - lo[1] + 2.0) / max(hi[0] - lo[0] + 2.0, 1e-6)
    return width_in, float(np.clip(width_in * aspect, 2.0, 3.0 * width_in)) + 0.6


def _title(f: Frame) -> str:
    if not f.is_update:
        n = 0 if f.particles is None else len(f.particles)
        return f't = {f.t_s:5.1f} s   global initialisation: {n} particles, no initial pose'
    return (f't = {f.t_s:5.1f} s   error {f.error_m:5.2f} m   beta {f.beta:4.2f}   '
            f'clusters {f.clusters}   {"converged" if f.converged else "not converged"}')


class _StoreyPanel:
    """One storey's plan with artists updated per frame."""

    def __init__(self, ax: Any, mesh: trimesh.Trimesh, j: int, z: float,
                 floor_points: np.ndarray, grid_spacing_m: float) -> None:
        self.ax, self.j = ax, j
        draw_floorplan(ax, mesh, z, floor_points, grid_spacing_m, linewidth=0.8)
        ax.set_title(f'storey {j} (z = {z:.1f} m)', fontsize=9)
        empty = np.zeros((0, 2))
        self.particles = ax.scatter(empty[:, 0], empty[:, 1], s=PARTICLE_SIZE,
                                    c=COLORS['particles'], alpha=0.5, linewidths=0,
                                    zorder=3, label='particles')
        self.trail, = ax.plot([], [], color=COLORS['truth'], linewidth=1.0, zorder=4)
        self.means = ax.scatter(empty[:, 0], empty[:, 1], s=MEAN_SIZE, facecolors='none',
                                edgecolors=COLORS['means'], linewidths=1.5, zorder=5,
                                label='MoG means')
        self.truth = ax.scatter(empty[:, 0], empty[:, 1], s=TRUTH_SIZE, c=COLORS['truth'],
                                marker='*', zorder=6, label='truth')
        self.estimate = ax.scatter(empty[:, 0], empty[:, 1], s=ESTIMATE_SIZE,
                                   c=COLORS['estimate'], marker='X', zorder=7,
                                   label='estimate')
        self.artists = [self.particles, self.trail, self.means, self.truth, self.estimate]

    def _here(self, points: Optional[np.ndarray], heights: np.ndarray) -> np.ndarray:
        if points is None or len(points) == 0:
            return np.zeros((0, 2))
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return p[storey_of(p[:, 2], heights) == self.j, :2]

    def show(self, f: Frame, trail: np.ndarray, heights: np.ndarray) -> None:
        self.particles.set_offsets(self._here(f.particles, heights))
        self.means.set_offsets(self._here(f.means, heights))
        self.truth.set_offsets(self._here(f.truth[None], heights))
        self.estimate.set_offsets(self._here(None if f.estimate is None else f.estimate[None],
                                             heights))
        t = np.asarray(trail, dtype=np.float64).reshape(-1, 3).copy()
        t[storey_of(t[:, 2], heights) != self.j] = np.nan   # breaks the line off-storey
        self.trail.set_data(t[:, 0], t[:, 1])


def _figure_legend(fig: Figure, ax: Any, fontsize: float) -> None:
    """One legend for all panels, centred under them (no panel is covered)."""
    handles, labels = ax.get_legend_handles_labels()
    handles.append(Line2D([], [], color=COLORS['truth'], linewidth=1.0))
    labels.append('true path so far')
    fig.legend(handles, labels, loc='lower center', ncol=len(labels), fontsize=fontsize,
               frameon=False, markerscale=0.8)


def _trail_until(truth_path: np.ndarray, truth_t: np.ndarray, t_s: float) -> np.ndarray:
    return truth_path[truth_t <= t_s]


def plot_particles_gif(path: str | Path, mesh: trimesh.Trimesh, floor_points: np.ndarray,
                       floor_heights: np.ndarray, frames: Sequence[Frame],
                       truth_path: np.ndarray, truth_t: np.ndarray, max_frames: int,
                       grid_spacing_m: float = 0.1) -> Path:
    """Animated GIF of the particles converging: one panel per storey, up to ``max_frames``
    frames (evenly chosen updates), ``truth_path`` ``(T, 3)`` at ``truth_t`` ``(T,)`` s drawn
    as a trail up to each frame's time; the last frame is held GIF_HOLD_FRAMES periods.

    The floor plans are rendered once (Agg) and each frame only redraws the moving artists
    over that background (blitting: ~20x faster than a full redraw per frame); the frames are
    written by Pillow, as matplotlib's ``PillowWriter`` does.
    """
    heights = np.asarray(floor_heights, dtype=np.float64).reshape(-1)
    w, h = _panel_size(mesh, PANEL_IN)
    fig = Figure(figsize=(w * len(heights), h + 0.5), dpi=GIF_DPI)
    canvas = FigureCanvasAgg(fig)
    panels = [_StoreyPanel(fig.add_subplot(1, len(heights), j + 1), mesh, j, float(z),
                           floor_points, grid_spacing_m) for j, z in enumerate(heights)]
    _figure_legend(fig, panels[0].ax, fontsize=8)
    title = fig.suptitle(_title(frames[0]) if frames else '', fontsize=10, family='monospace')
    fig.tight_layout(rect=(0.0, LEGEND_SPACE, 1.0, 1.0))
    moving = [title] + [a for p in panels for a in p.artists]
    for a in moving:
        a.set_animated(True)   # left out of the background
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    images = []
    for i in select_frames(len(frames), max_frames):
        f = frames[int(i)]
        trail = _trail_until(truth_path, truth_t, f.t_s)
        for p in panels:
            p.show(f, trail, heights)
        title.set_text(_title(f))
        canvas.restore_region(background)
        for a in moving:
            fig.draw_artist(a)
        images.append(Image.frombuffer('RGBA', canvas.get_width_height(),
                                       bytes(canvas.buffer_rgba()), 'raw', 'RGBA', 0, 1)
                      .convert('RGB'))
    path = Path(path)
    if images:
        period_ms = int(1000 / GIF_FPS)
        images[0].save(path, save_all=True, append_images=images[1:], loop=0,
                       duration=[period_ms] * (len(images) - 1) + [period_ms * GIF_HOLD_FRAMES])
    return path


def plot_keyframe_strip(path: str | Path, mesh: trimesh.Trimesh, floor_points: np.ndarray,
                        floor_heights: np.ndarray, frames: Sequence[Frame],
                        truth_path: np.ndarray, truth_t: np.ndarray, n_frames: int,
                        fix_radius_m: float, grid_spacing_m: float = 0.1) -> Path:
    """PNG: key frames (:func:`key_frames`) as columns, storeys as rows."""
    heights = np.asarray(floor_heights, dtype=np.float64).reshape(-1)
    chosen = key_frames(frames, n_frames, fix_radius_m)
    w, h = _panel_size(mesh, STRIP_PANEL_IN)
    fig = Figure(figsize=(w * max(len(chosen), 1), h * len(heights) + 0.4))
    for c, i in enumerate(chosen):
        f = frames[int(i)]
        trail = _trail_until(truth_path, truth_t, f.t_s)
        for j, z in enumerate(heights):
            ax = fig.add_subplot(len(heights), len(chosen), j * len(chosen) + c + 1)
            panel = _StoreyPanel(ax, mesh, j, float(z), floor_points, grid_spacing_m)
            panel.show(f, trail, heights)
            ax.set_title(f'storey {j}, t = {f.t_s:.0f} s: ' + (
                f'{f.error_m:.1f} m, beta {f.beta:.2f}' if f.is_update else 'initialisation'),
                fontsize=7)
            # tick labels on the outer panels only (text is most of the drawing time)
            ax.tick_params(labelsize=6, labelleft=c == 0, labelbottom=j == len(heights) - 1)
            ax.set_xlabel('x [m]' if j == len(heights) - 1 else '', fontsize=7)
            ax.set_ylabel('y [m]' if c == 0 else '', fontsize=7)
            if c == 0 and j == 0:
                _figure_legend(fig, ax, fontsize=7)
    fig.suptitle('particles over the floor plans (start -> first fix -> end)', fontsize=9)
    fig.tight_layout(rect=(0.0, LEGEND_SPACE / len(heights), 1.0, 1.0))
    fig.savefig(path, dpi=DPI)
    return Path(path)


def plot_trajectories(path: str | Path, mesh: trimesh.Trimesh, floor_points: np.ndarray,
                      floor_heights: np.ndarray, frames: Sequence[Frame],
                      truth_path: np.ndarray, fix_radius_m: float,
                      grid_spacing_m: float = 0.1) -> Path:
    """PNG, one panel per storey: the true path ``(T, 3)`` (orange), the estimates as dots
    coloured by their error (0..ERROR_MAX_M m), the first fix ringed."""
    heights = np.asarray(floor_heights, dtype=np.float64).reshape(-1)
    frames = [f for f in frames if f.is_update]
    w, h = _panel_size(mesh, PANEL_IN)
    fig = Figure(figsize=(w * len(heights) + 1.0, h))
    est = np.array([f.estimate for f in frames]).reshape(-1, 3)
    err = np.array([f.error_m for f in frames])
    fixed = np.flatnonzero(err <= fix_radius_m)
    truth = np.asarray(truth_path, dtype=np.float64).reshape(-1, 3)
    norm = Normalize(0.0, ERROR_MAX_M)
    for j, z in enumerate(heights):
        ax = fig.add_subplot(1, len(heights), j + 1)
        draw_floorplan(ax, mesh, float(z), floor_points, grid_spacing_m, linewidth=0.8)
        t = truth.copy()
        t[storey_of(t[:, 2], heights) != j] = np.nan
        ax.plot(t[:, 0], t[:, 1], color=COLORS['truth'], linewidth=1.5, zorder=3,
                label='ground truth')
        here = storey_of(est[:, 2], heights) == j
        e = est.copy()
        e[~here] = np.nan
        ax.plot(e[:, 0], e[:, 1], color=COLORS['estimate'], linewidth=0.6, alpha=0.6, zorder=4)
        if here.any():
            ax.scatter(est[here, 0], est[here, 1], c=err[here], cmap=ERROR_CMAP, norm=norm,
                       s=18, zorder=5, edgecolors='none', label='estimates')
        if len(fixed) and here[fixed[0]]:
            ax.scatter(*est[fixed[0], :2], s=160, facecolors='none', edgecolors=COLORS['fix'],
                       linewidths=2, zorder=6, label='first fix')
        ax.set_title(f'storey {j} (z = {z:.1f} m): estimate vs ground truth', fontsize=9)
        ax.legend(loc='upper right', fontsize=7, framealpha=0.8)
        fig.colorbar(ScalarMappable(norm, ERROR_CMAP), ax=ax, label='error [m]', shrink=0.8)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    return Path(path)


def plot_error_beta(path: str | Path, frames: Sequence[Frame], fix_radius_m: float,
                    tight_radius_m: float) -> Path:
    """PNG: error (m), beta and DBSCAN clusters over time; the first fix as a dashed line,
    converged updates shaded."""
    frames = [f for f in frames if f.is_update]
    t = np.array([f.t_s for f in frames])
    err = np.array([f.error_m for f in frames])
    beta = np.array([f.beta for f in frames])
    clusters = np.array([f.clusters for f in frames])
    conv = np.array([f.converged for f in frames], dtype=bool)
    fixed = np.flatnonzero(err <= fix_radius_m)
    fig = Figure(figsize=(9.0, 6.5))
    axes = [fig.add_subplot(3, 1, i + 1) for i in range(3)]
    axes[0].plot(t, err, '-o', color='tab:red', markersize=3, label='error')
    axes[0].axhline(fix_radius_m, color='0.3', linestyle=':', label=f'{fix_radius_m:g} m')
    axes[0].axhline(tight_radius_m, color='0.6', linestyle=':', label=f'{tight_radius_m:g} m')
    axes[0].set_ylim(0.0, max(float(np.max(err)) * 1.05, 2.0 * fix_radius_m) if len(err)
                     else 2.0 * fix_radius_m)
    axes[0].set_ylabel('error [m]')
    axes[1].plot(t, beta, '-o', color='tab:purple', markersize=3)
    axes[1].set_ylim(-0.02, 1.02)
    axes[1].set_ylabel('beta (confidence)')
    axes[2].step(t, clusters, where='post', color='tab:gray')
    axes[2].set_ylabel('DBSCAN clusters')
    axes[2].yaxis.set_major_locator(MaxNLocator(integer=True))
    axes[2].set_ylim(-0.3, max(int(clusters.max()) if len(clusters) else 0, 1) + 0.5)
    axes[2].set_xlabel('time since the bag start [s]')
    dt = np.median(np.diff(t)) if len(t) > 1 else 1.0
    for ax in axes:
        for ti in t[conv]:
            ax.axvspan(ti - dt / 2, ti + dt / 2, color='tab:green', alpha=0.12, linewidth=0)
        if len(fixed):
            ax.axvline(t[fixed[0]], color=COLORS['fix'], linestyle='--', linewidth=1.2)
        ax.grid(alpha=0.3)
    first = f'first fix at {t[fixed[0]]:.0f} s' if len(fixed) else 'no fix'
    axes[0].set_title(f'error, confidence and clusters per update ({first}; green: '
                      'converged)', fontsize=10)
    axes[0].legend(loc='upper right', fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    return Path(path)


def write_demo_pictures(out: str | Path, mesh: trimesh.Trimesh, floor_points: np.ndarray,
                        floor_heights: np.ndarray, frames: Sequence[Frame],
                        truth_path: np.ndarray, truth_t: np.ndarray, max_gif_frames: int,
                        strip_frames: int, fix_radius_m: float, tight_radius_m: float,
                        grid_spacing_m: float = 0.1) -> dict[str, Path]:
    """All demo pictures into ``out``: ``particles.gif``, ``particles_strip.png``,
    ``trajectory.png``, ``error_beta.png``; returns ``{name: path}``.

    Args:
        truth_path: ``(T, 3)`` true base positions at ``truth_t`` ``(T,)`` seconds since the
            bag start (the frames' clock).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if not frames:
        return {}
    return {
        'gif': plot_particles_gif(out / 'particles.gif', mesh, floor_points, floor_heights,
                                  frames, truth_path, truth_t, max_gif_frames, grid_spacing_m),
        'strip': plot_keyframe_strip(out / 'particles_strip.png', mesh, floor_points,
                                     floor_heights, frames, truth_path, truth_t, strip_frames,
                                     fix_radius_m, grid_spacing_m),
        'trajectory': plot_trajectories(out / 'trajectory.png', mesh, floor_points,
                                        floor_heights, frames, truth_path, fix_radius_m,
                                        grid_spacing_m),
        'error_beta': plot_error_beta(out / 'error_beta.png', frames, fix_radius_m,
                                      tight_radius_m),
    }
