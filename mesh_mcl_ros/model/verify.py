"""Map verification of heading candidates (issue 9; beyond the paper).

The gate beta of a heading-canonical network tells a right heading from a wrong one only as
well as the network has learned to; in a building with rooms that look alike under a
rotation it cannot. The map can: placed at a candidate's pose -- a component mean ``mu`` and
the candidate's yaw ``psi`` -- the ranges the scan measured must be the ranges the mesh gives
along the same beams (a beam model: a point-to-surface distance alone rewards any pose whose
points land near some wall, and a building is full of walls). For every candidate,
:func:`verify` takes its MAP component (the highest density among its means), moves it by
``heading.verify_shift_steps`` translation-only point-to-point alignment steps against the
mesh's closest points (Open3D ``compute_closest_points``; points within
``verify_max_shift_m`` of a surface) -- the component mean is a metre off the true position
at times -- and scores it by the mean of ``exp(-(r_map - r)^2 / (2 tau^2))`` over a subset of
the scan's points (``r_map`` by ray casting, ``tau = heading.verify_tau_m``; the shifts only
score: the MoG's means stay as the network predicted them). It re-weights the candidates by
``exp((s_m - max s) / heading.verify_temperature)``; the weights inside a candidate stay the
network's. When no candidate scores ``heading.verify_min_score`` (every predicted position is
off), the scores are noise and the gate's weights are kept. Roll and pitch are taken as zero
(a few degrees, within ``tau`` for the near points that dominate a scan).
"""

from __future__ import annotations

import numpy as np

from mesh_mcl_ros.config import HeadingConfig
from mesh_mcl_ros.model.heading import rotation_z
from mesh_mcl_ros.model.mog import MoG

#: Seed of the point subset drawn for scoring.
VERIFY_SEED = 0


def pose_scores(points: np.ndarray, positions: np.ndarray, yaws: np.ndarray, mesh_map,
                tau_m: float, num_points: int, shift_steps: int = 0,
                max_shift_m: float = 1.0, return_positions: bool = False):
    """Beam-model score ``(H,)`` in [0, 1] of a sensor-frame scan at ``H`` poses
    (``positions (H, 3)``, ``yaws (H,)``) against ``mesh_map`` (module docstring): after
    ``shift_steps`` translation-only alignment steps, the mean over the scan's points of
    ``exp(-(r_map - r)^2 / (2 tau^2))``, ``r`` the measured range and ``r_map`` the range the
    mesh gives along the same beam from the (shifted) hypothesised position;
    ``return_positions``: also the shifted positions ``(H, 3)``."""
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) > num_points:
        pts = pts[np.random.default_rng(VERIFY_SEED).choice(len(pts), num_points,
                                                            replace=False)]
    rng_m = np.linalg.norm(pts, axis=1)
    pts, rng_m = pts[rng_m > 1e-6], rng_m[rng_m > 1e-6]
    beams = np.einsum('hij,nj->hni', rotation_z(yaws), pts / rng_m[:, None])
    origin = np.asarray(positions, dtype=np.float64).copy()
    for _ in range(shift_steps):
        world = beams * rng_m[None, :, None] + origin[:, None, :]
        target = mesh_map.closest_points(world.reshape(-1, 3)).reshape(world.shape)
        r = target - world
        near = (np.linalg.norm(r, axis=2) < max_shift_m)[..., None]
        origin = origin + (r * near).sum(axis=1) / np.maximum(near.sum(axis=1), 1)
    expected = mesh_map.cast_fans(origin, beams)
    diff = np.where(np.isfinite(expected), expected - rng_m[None, :], np.inf)
    scores = np.exp(-0.5 * (diff / tau_m) ** 2).mean(axis=1)
    return (scores, origin) if return_positions else scores


def verify(mog: MoG, points: np.ndarray, mesh_map, hc: HeadingConfig) -> MoG:
    """``mog`` (grouped by candidate) re-scored against the map (module docstring); a MoG
    without groups is returned unchanged.

    ``heading.refine`` on: every component is aligned and scored, a component that fits
    (score >= ``verify_min_score``) moves to its aligned position, and every component's
    weight is multiplied by ``exp((s_i - max s) / verify_temperature)`` -- the network
    proposes, the map disposes. Off: only each candidate's MAP component is scored, and the
    candidates are re-weighted as a whole; the means stay the network's.
    """
    if mog.groups is None or mog.yaws is None or mesh_map is None:
        return mog
    groups = mog.groups
    if hc.refine:
        scores, moved = pose_scores(points, mog.means, mog.yaws, mesh_map, hc.verify_tau_m,
                                    hc.verify_points, hc.verify_shift_steps,
                                    hc.verify_max_shift_m, return_positions=True)
        if scores.max() < hc.verify_min_score:
            return mog
        fits = scores >= hc.verify_min_score
        means = np.where(fits[:, None], moved, mog.means)
        weights = mog.weights * np.exp((scores - scores.max()) / hc.verify_temperature)
        return MoG(means, mog.sigmas, weights / weights.sum(), mog.beta, yaws=mog.yaws,
                   yaw_sigma=mog.yaw_sigma, groups=groups)
    n = int(groups.max()) + 1
    dens = mog.log_likelihood(mog.means)
    heads = np.array([np.flatnonzero(groups == g)[np.argmax(dens[groups == g])]
                      for g in range(n) if np.any(groups == g)])
    best = np.full(n, -np.inf)
    best[groups[heads]] = pose_scores(points, mog.means[heads], mog.yaws[heads], mesh_map,
                                      hc.verify_tau_m, hc.verify_points,
                                      hc.verify_shift_steps, hc.verify_max_shift_m)
    if best.max() < hc.verify_min_score:
        return mog      # no candidate fits the map: the scores say nothing, keep the gate's
    gain = np.exp((best - best.max()) / hc.verify_temperature)
    weights = mog.weights * gain[groups]
    return MoG(mog.means, mog.sigmas, weights / weights.sum(), mog.beta, yaws=mog.yaws,
               yaw_sigma=mog.yaw_sigma, groups=groups)
