"""Single-scan global localization: where in the mesh was this scan taken? (beyond the paper)

The particle filter needs a walk to converge; a user with one scan -- a survey scan, the first
sweep after power-on, a scan from a bag whose odometry is lost -- wants the answer from that
scan alone. :func:`locate` searches the whole building with the same pieces the filter uses:

1. candidate headings (after levelling the scan, :func:`level`): the wall-based heading
   search (``model.heading``; the mesh's wall histogram against the scan's), or
   ``locate.uniform_yaws`` evenly spaced yaws when the scan shows too few walls (or the
   mesh's walls face every way);
2. candidate positions: without a model, every standable floor cell (``mesh.floors``, thinned
   to ``locate.grid_m``) at every sensor height from ``poses.height_min_m`` to
   ``poses.height_max_m``; with a model (the paper's observation model, an exported ``.pt``),
   a grid round every MoG component's mean at its own heading -- the MoG as the proposal and
   the map as the judge, as the filter's map mode does;
3. every candidate is scored with the beam model of ``filter.map_likelihood``
   (``locate.coarse_beams`` beams), the best ``locate.keep`` again with
   ``locate.fine_beams`` beams;
4. the distinct best (``locate.distinct_m`` / ``distinct_deg`` apart) are registered against
   the mesh (``refine.registration``, ICP) and ranked: accepted registrations first, then by
   the fine beam score at the registered pose.

The result lists every distinct hypothesis and says when the two best registered ones score
within ``locate.ambiguous_margin`` of each other (only registered hypotheses count), so a
self-similar building shows its ambiguity (two storeys with nearly the same score) instead
of a confident wrong answer.

The scan is levelled first (:func:`level`: roll and pitch from its floor and ceiling
normals). Measured (``mesh-mcl bench --only locate``, 2 cores): simulated scans found within
0.25 m / 2 degrees, registered, without a model in 10 of 10 apartment scans (5.8 s each), 7
of 10 scanned in its light as-built variant, 3 of 3 in the hall, stairwell and site (4.1 /
9.0 / 33.8 s), round the shipped model's MoG 7 of 10 (0.29 s); on real data (the PCL room
scans of ``../shared/data``, ``test_locate.py``) a mesh reconstructed from one scan
(``mesh.reconstruct``), the other scan located in it without a model or any initial pose:
6 mm and 0.19 degrees from the relative pose two independent
Open3D registrations agree on.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
import time

import numpy as np
from scipy.spatial.transform import Rotation

from mesh_mcl_ros import geometry
from mesh_mcl_ros.config import Config
from mesh_mcl_ros.errors import ConfigError, InputError
from mesh_mcl_ros.filter.map_likelihood import BeamLikelihood
from mesh_mcl_ros.lidar.preprocess import preprocess
from mesh_mcl_ros.mesh.floors import extract_floors
from mesh_mcl_ros.walls import mesh_wall_histogram
from mesh_mcl_ros.model.heading import (equalize, heading_candidates, scan_normals,
                                        scan_wall_histogram)
from mesh_mcl_ros.refine.registration import register, Registration

#: Floor points closer in height than this share a grid cell (metres): one cell per storey.
CELL_HEIGHT_M = 0.5
#: Levelling (:func:`level`): normals within this angle of the sensor's z axis are floor or
#: ceiling; fewer than ``LEVEL_MIN_NORMALS`` of them leave the scan as it is.
LEVEL_MAX_TILT_DEG = 20.0
LEVEL_MIN_NORMALS = 30
#: Re-averaging passes of :func:`level` over the normals within this angle of the estimate.
LEVEL_PASSES = 2
LEVEL_GATE_DEG = 3.0


@dataclass
class Hypothesis:
    """One distinct answer: ``pose`` ``(7,)`` sensor pose (map frame; the registered pose
    when the registration was accepted), ``score`` the log-likelihood (nats) of the
    ``locate.fine_beams`` beams there under the beam model of ``filter.map_*`` (untempered),
    ``registration`` (None when not registered)."""

    pose: np.ndarray
    score: float
    registration: Registration | None = None

    @property
    def accepted(self) -> bool:
        return self.registration is not None and self.registration.accepted

    def to_dict(self) -> dict:
        reg = self.registration
        return {
            'x': float(self.pose[0]), 'y': float(self.pose[1]), 'z': float(self.pose[2]),
            'yaw_deg': float(np.degrees(geometry.yaw_of(self.pose[3:]))),
            'quaternion_xyzw': [float(v) for v in self.pose[3:]],
            'score': float(self.score),
            'registered': bool(self.accepted),
            'registration_reason': None if reg is None else reg.reason,
            'inlier_fraction': None if reg is None else float(reg.inlier_fraction),
            'rmse_m': None if reg is None else float(reg.rmse_m),
        }


@dataclass
class LocateResult:
    """The hypotheses, best first, and how they were found."""

    hypotheses: list[Hypothesis]
    yaws: np.ndarray
    #: ``walls`` or why evenly spaced yaws were used (:func:`search_yaws`)
    heading_source: str
    candidates: int
    source: str
    seconds: float
    beta: float | None = None
    timings_s: dict = field(default_factory=dict)
    #: the second hypothesis fits nearly as well (``locate.ambiguous_margin``)
    ambiguous: bool = False

    @property
    def best(self) -> Hypothesis:
        return self.hypotheses[0]

    @property
    def heading_fallback(self) -> bool:
        """The headings are evenly spaced, not found from the scan's walls."""
        return self.heading_source != 'walls'

    def to_dict(self) -> dict:
        return {
            'source': self.source,
            'candidates': int(self.candidates),
            'headings_deg': [float(v) for v in np.degrees(self.yaws)],
            'heading_source': self.heading_source,
            'heading_fallback': bool(self.heading_fallback),
            'ambiguous': bool(self.ambiguous),
            'beta': None if self.beta is None else float(self.beta),
            'seconds': float(self.seconds),
            'timings_s': {k: float(v) for k, v in self.timings_s.items()},
            'hypotheses': [h.to_dict() for h in self.hypotheses],
        }


def check_config(cfg: Config) -> None:
    """Raise :class:`ConfigError` for ``locate.*`` values that cannot work."""
    c = cfg.locate
    if c.grid_m <= 0 or c.height_step_m <= 0 or c.model_radius_m < 0 or c.model_height_m < 0:
        raise ConfigError('locate.grid_m and height_step_m must be > 0, model_radius_m and '
                          'model_height_m >= 0')
    if min(c.uniform_yaws, c.coarse_beams, c.fine_beams, c.keep, c.chunk, c.top) < 1 \
            or c.heading_points < 0:
        raise ConfigError('locate.uniform_yaws, coarse_beams, fine_beams, keep, chunk and top '
                          'must be >= 1, heading_points >= 0')
    if c.distinct_m < 0 or c.distinct_deg < 0 or c.ambiguous_margin < 0:
        raise ConfigError('locate.distinct_m, distinct_deg and ambiguous_margin must be >= 0')
    if cfg.poses.height_max_m < cfg.poses.height_min_m:
        raise ConfigError('poses.height_max_m must be >= poses.height_min_m')


#: Floor cells of the last few maps searched, by (mesh fingerprint, ``floors.*``,
#: ``locate.grid_m``): a localizer searching again, or an evaluation searching every Reinit
#: segment, extracts the floors once (1.2 s a search in the 9,100 m^3 site).
_FLOOR_CELLS: dict[tuple, np.ndarray] = {}
FLOOR_CELLS_CACHED = 4


def floor_cells(mesh_map, cfg: Config) -> np.ndarray:
    """Standable floor points ``(P, 3)`` of ``mesh_map``, one per ``locate.grid_m`` cell and
    storey (the first floor point of each); cached per mesh and settings (a copy is
    returned)."""
    key = (mesh_map.fingerprint, repr(cfg.floors), float(cfg.locate.grid_m))
    if key not in _FLOOR_CELLS:
        if len(_FLOOR_CELLS) >= FLOOR_CELLS_CACHED:
            _FLOOR_CELLS.pop(next(iter(_FLOOR_CELLS)))
        _FLOOR_CELLS[key] = _floor_cells(mesh_map, cfg)
    return _FLOOR_CELLS[key].copy()


def _floor_cells(mesh_map, cfg: Config) -> np.ndarray:
    floors = extract_floors(mesh_map, cfg.floors)
    if len(floors) == 0:
        raise InputError('the mesh has no standable floor (floors.*): nothing to search; for a '
                         'mesh of solids whose faces point outward set '
                         'floors.check_normals=false, or pass --model to search round its '
                         'hypotheses')
    key = np.column_stack([np.floor(floors[:, :2] / cfg.locate.grid_m),
                           np.round(floors[:, 2] / CELL_HEIGHT_M)]).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    return floors[np.sort(first)]


def search_yaws(points: np.ndarray, mesh_map, cfg: Config) -> tuple[np.ndarray, str]:
    """Candidate sensor yaws of the (levelled) prepared scan and where they come from:
    ``walls`` (the heading search), or ``uniform: heading.mode``, ``uniform: no walls in the
    mesh``, ``uniform: too few walls in the scan`` (``locate.uniform_yaws`` evenly spaced
    yaws)."""
    hist = mesh_wall_histogram(mesh_map.vertices, mesh_map.faces)
    search = copy.copy(cfg.heading)
    search.num_uniform = cfg.locate.uniform_yaws
    search.normal_points = cfg.locate.heading_points
    if search.mode == 'off':            # a model without the search still needs headings
        search.mode = 'walls'
    yaws = heading_candidates(points, hist, search)
    if search.mode == 'uniform':
        return yaws, 'uniform: heading.mode'
    if not np.any(equalize(hist) > 0):   # none, or a flat histogram: no direction stands out
        return yaws, 'uniform: no walls in the mesh'
    pts = points if search.normal_points <= 0 else points[:search.normal_points]
    if scan_wall_histogram(pts)[1] < search.min_wall_points:
        return yaws, 'uniform: too few walls in the scan'
    return yaws, 'walls'


def level(points: np.ndarray) -> Rotation:
    """The sensor's roll and pitch from the scan itself: the rotation taking the mean normal
    of its floor and ceiling patches (the planar neighbourhoods of
    :func:`~mesh_mcl_ros.model.heading.scan_normals` within :data:`LEVEL_MAX_TILT_DEG` of the
    sensor's z axis) onto +z, re-averaged :data:`LEVEL_PASSES` times over the normals within
    :data:`LEVEL_GATE_DEG` of the last estimate (sloped and noisy patches left out: median
    error 0.1 degrees, at most 0.4, on 8 scans each in an L-shaped room, the apartment and
    the hall, against 0.2-0.3 and 1.2 for the plain mean). Identity when fewer than
    :data:`LEVEL_MIN_NORMALS` such patches exist. Candidate orientations are
    ``Rz(yaw) * level``: a tilt of 3 degrees, as the training poses have, moves a beam 1 m at
    20 m, which ranked the right cell of a hall scan below wrong ones when the candidates
    were level."""
    normals, _ = scan_normals(np.asarray(points, dtype=np.float64))
    up = np.abs(normals[:, 2]) > np.cos(np.radians(LEVEL_MAX_TILT_DEG)) if len(normals) \
        else np.zeros(0, bool)
    if up.sum() < LEVEL_MIN_NORMALS:
        return Rotation.identity()
    n = normals[up] * np.sign(normals[up, 2])[:, None]
    u = n.mean(axis=0)
    u /= np.linalg.norm(u)
    for _ in range(LEVEL_PASSES):
        near = n @ u > np.cos(np.radians(LEVEL_GATE_DEG))
        if near.sum() < LEVEL_MIN_NORMALS:
            break
        u = n[near].mean(axis=0)
        u /= np.linalg.norm(u)
    return Rotation.align_vectors([[0.0, 0.0, 1.0]], [u])[0]


def orientations(yaws: np.ndarray, tilt: Rotation) -> np.ndarray:
    """``(Y, 4)`` quaternions ``Rz(yaw) * tilt`` of the candidate yaws."""
    yaws = np.atleast_1d(np.asarray(yaws, dtype=np.float64))
    return (Rotation.from_euler('z', yaws[:, None]) * tilt).as_quat().reshape(-1, 4)


def _grid_offsets(radius: float, step: float) -> np.ndarray:
    """``(G, 2)`` offsets of a square grid of spacing ``step`` within the disc ``radius``."""
    n = int(np.floor(radius / step))
    g = np.arange(-n, n + 1) * step
    xy = np.stack(np.meshgrid(g, g, indexing='ij'), axis=-1).reshape(-1, 2)
    return xy[np.linalg.norm(xy, axis=1) <= radius + 1e-9]


def map_candidates(mesh_map, cfg: Config, yaws: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Without a model: ``(positions (P, 3), yaws (Y,))``, every floor cell at every sensor
    height; every position is tried at every yaw."""
    cells = floor_cells(mesh_map, cfg)
    p = cfg.poses
    heights = np.arange(p.height_min_m, p.height_max_m + 1e-9, cfg.locate.height_step_m)
    pos = (cells[:, None, :] + np.stack([np.zeros_like(heights), np.zeros_like(heights),
                                         heights], axis=1)[None]).reshape(-1, 3)
    return pos, np.asarray(yaws, dtype=np.float64)


def model_candidates(mog, cfg: Config, yaws: np.ndarray,
                     tilt: Rotation | None = None) -> np.ndarray:
    """With a model: ``(C, 7)`` poses on a grid round every MoG component's mean, at the
    component's yaw (every candidate yaw where the model has no heading), tilted by ``tilt``
    (:func:`level`)."""
    tilt = Rotation.identity() if tilt is None else tilt
    c = cfg.locate
    off = _grid_offsets(c.model_radius_m, c.grid_m)
    dz = np.arange(-c.model_height_m, c.model_height_m + 1e-9, c.height_step_m)
    local = np.column_stack([np.repeat(off, len(dz), axis=0), np.tile(dz, len(off))])
    out = []
    for k, mean in enumerate(mog.means):
        comp_yaws = [mog.yaws[k]] if mog.yaws is not None else list(yaws)
        for quat in orientations(np.asarray(comp_yaws), tilt):
            pos = mean[None, :] + local
            out.append(np.column_stack([pos, np.broadcast_to(quat, (len(pos), 4))]))
    return np.concatenate(out)


def _beams(points: np.ndarray, mesh_map, cfg: Config, n: int, seed: int
           ) -> tuple[BeamLikelihood, np.ndarray, np.ndarray]:
    fc = copy.copy(cfg.filter)
    fc.map_beams = n
    fc.map_weight = 1.0         # scores in nats, whatever the filter's tempering
    beam = BeamLikelihood(mesh_map, fc, np.random.default_rng(seed))
    dirs, ranges = beam.beams(points)
    return beam, dirs, ranges


def _top(scores: np.ndarray, k: int) -> np.ndarray:
    """Indices of the ``k`` highest scores, best first."""
    k = min(k, len(scores))
    idx = np.argpartition(-scores, k - 1)[:k]
    return idx[np.argsort(-scores[idx], kind='stable')]


def _score_grid(beam: BeamLikelihood, dirs: np.ndarray, ranges: np.ndarray,
                positions: np.ndarray, quats: np.ndarray, keep: int, chunk: int,
                progress: bool) -> np.ndarray:
    """The ``keep`` best ``(K, 7)`` poses of ``positions x quats`` by the beam score, scored
    ``chunk`` at a time."""
    from tqdm import tqdm

    best_pose = np.zeros((0, 7))
    best_score = np.zeros(0)
    total = len(positions) * len(quats)
    with tqdm(total=total, unit='pose', desc='scoring candidates', disable=not progress,
              leave=False) as bar:
        for quat in quats:
            for i in range(0, len(positions), chunk):
                pos = positions[i:i + chunk]
                poses = np.column_stack([pos, np.broadcast_to(quat, (len(pos), 4))])
                s = beam.score(poses, dirs, ranges)[0]
                best_pose = np.concatenate([best_pose, poses])
                best_score = np.concatenate([best_score, s])
                if len(best_score) > keep:
                    top = _top(best_score, keep)
                    best_pose, best_score = best_pose[top], best_score[top]
                bar.update(len(pos))
    order = _top(best_score, len(best_score))
    return best_pose[order]


def distinct(poses: np.ndarray, distinct_m: float, distinct_deg: float, n: int) -> np.ndarray:
    """Indices of the first ``n`` of ``poses`` (best first) each farther than ``distinct_m``
    or ``distinct_deg`` (yaw) from every one kept before it."""
    kept: list[int] = []
    yaws = geometry.yaw_of(poses[:, 3:])
    for i in range(len(poses)):
        close = False
        for j in kept:
            d = np.linalg.norm(poses[i, :3] - poses[j, :3])
            dyaw = abs(np.degrees(np.angle(np.exp(1j * (yaws[i] - yaws[j])))))
            if d <= distinct_m and dyaw <= distinct_deg:
                close = True
                break
        if not close:
            kept.append(i)
            if len(kept) == n:
                break
    return np.asarray(kept, dtype=np.int64)


def locate(points: np.ndarray, mesh_map, cfg: Config, model=None, seed: int = 0,
           progress: bool = False) -> LocateResult:
    """Global localization of one sensor-frame scan ``points`` ``(N, 3)`` in ``mesh_map``
    (module docstring). ``model``: an ``ObservationModel`` (None: the map alone).

    Raises:
        InputError: no usable point, no standable floor (without a model).
        ConfigError: see :func:`check_config`.
    """
    check_config(cfg)
    c = cfg.locate
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    rng = np.random.default_rng(seed)
    prepared = preprocess(np.asarray(points), cfg.preprocess, rng).astype(np.float64)
    t0 = time.perf_counter()
    tilt = level(prepared)
    yaws, heading_source = search_yaws(tilt.apply(prepared), mesh_map, cfg)
    if len(yaws) == 0:
        raise InputError('the heading search gave no candidate yaw (heading.*)')
    timings['headings'] = time.perf_counter() - t0
    coarse, dirs, ranges = _beams(prepared, mesh_map, cfg, c.coarse_beams, seed + 1)
    beta = None
    t0 = time.perf_counter()
    if model is None:
        positions, grid_yaws = map_candidates(mesh_map, cfg, yaws)
        timings['floors'] = time.perf_counter() - t0
        n_candidates = len(positions) * len(grid_yaws)
        t0 = time.perf_counter()
        best = _score_grid(coarse, dirs, ranges, positions, orientations(grid_yaws, tilt),
                           c.keep, c.chunk, progress)
        source = 'map'
    else:
        # the model scores locate's headings (all prepared points read for walls) where it
        # searches headings itself
        mog = model.predict(np.asarray(points, dtype=np.float32),
                            yaws=None if model.heading_mode == 'off' else yaws)
        beta = float(mog.beta)
        timings['model'] = time.perf_counter() - t0
        poses = model_candidates(mog, cfg, yaws, tilt)
        n_candidates = len(poses)
        t0 = time.perf_counter()
        scores = np.concatenate([coarse.score(poses[i:i + c.chunk], dirs, ranges)[0]
                                 for i in range(0, len(poses), c.chunk)])
        best = poses[_top(scores, c.keep)]
        source = 'model'
    timings['coarse'] = time.perf_counter() - t0
    if len(best) == 0:
        raise InputError('no candidate pose to score (no floor cell, no MoG component)')
    t0 = time.perf_counter()
    fine, fdirs, franges = _beams(prepared, mesh_map, cfg, c.fine_beams, seed + 2)
    fine_scores = fine.score(best, fdirs, franges)[0]
    order = _top(fine_scores, len(fine_scores))
    best, fine_scores = best[order], fine_scores[order]
    picked = distinct(best, c.distinct_m, c.distinct_deg, c.top)
    timings['fine'] = time.perf_counter() - t0
    t0 = time.perf_counter()
    hyps = []
    for i in picked:
        reg = register(prepared, best[i], mesh_map, cfg.refine)
        pose = reg.pose if reg.accepted else best[i]
        score = float(fine.score(pose[None], fdirs, franges)[0][0]) if reg.accepted \
            else float(fine_scores[i])
        hyps.append(Hypothesis(pose, score, reg))
    hyps.sort(key=lambda h: (not h.accepted, -h.score))
    # two candidates the registration moved onto the same pose are one answer
    keep = distinct(np.stack([h.pose for h in hyps]), c.distinct_m, c.distinct_deg, len(hyps))
    hyps = [hyps[i] for i in keep]
    timings['registration'] = time.perf_counter() - t0
    accepted = [h for h in hyps if h.accepted]
    ambiguous = len(accepted) > 1 and accepted[0].score - accepted[1].score < c.ambiguous_margin
    return LocateResult(hyps, np.asarray(yaws), heading_source, n_candidates, source,
                        time.perf_counter() - t_start, beta, timings, bool(ambiguous))


def seed_poses(result: LocateResult, cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    """The hypotheses of ``result`` as a particle filter's start
    (:meth:`~mesh_mcl_ros.filter.ParticleFilter.seed`): ``(H, 7)`` sensor poses and ``(H,)``
    weights summing to 1. Only the accepted registrations when there are any (else every
    hypothesis); weights ``exp(filter.map_weight * (score - best score))``: the beam score
    tempered as the filter tempers its own map term, so two storeys within a few nats share
    the particles (an ambiguous answer stays a hedge) while a hypothesis 100 nats worse gets
    0.7 % of them. (Spreading half of the particles equally over the hypotheses instead
    changed nothing: model-free Continuous 0.962 -> 0.959, docs/studies/locate_seed.)"""
    hyps = [h for h in result.hypotheses if h.accepted] or list(result.hypotheses)
    if not hyps:
        raise InputError('no hypothesis to seed the filter from')
    scores = np.array([h.score for h in hyps], float)
    w = np.exp(cfg.filter.map_weight * (scores - scores.max()))
    return np.stack([np.asarray(h.pose, float) for h in hyps]), w / w.sum()
