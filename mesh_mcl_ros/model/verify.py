"""Map verification of heading candidates (issue 9; beyond the paper).

The gate beta of a heading-canonical network tells a right heading from a wrong one only as
well as the network has learned to; in a building with rooms that look alike under a
rotation it cannot. The map can: placed at a candidate's pose -- a component mean ``mu`` and
the candidate's yaw ``psi`` -- the scan's points must lie on the mesh's surfaces. For every
candidate, :func:`verify` scores its MAP component (the highest density among its means) by
the mean of
``exp(-d^2 / (2 tau^2))`` over a subset of the scan's points, ``d`` their distance to the mesh
(Open3D ``compute_distance``), ``tau = heading.verify_tau_m`` -- after
``heading.verify_shift_steps`` translation-only point-to-point alignment steps against the
mesh's closest points (``compute_closest_points``; points within ``verify_max_shift_m`` of a
surface), because the component mean is a metre off the true position at times (the steps
only score; the MoG's means are left as the network predicted them) -- and re-weights the
candidates by
``exp((s_m - max s) / heading.verify_temperature)``; the weights inside a candidate stay the
network's. Roll and pitch are taken as zero (a few degrees, within ``tau`` for the near points
that dominate a scan).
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
                max_shift_m: float = 1.0) -> np.ndarray:
    """Soft inlier score ``(H,)`` in [0, 1] of a sensor-frame scan at ``H`` poses
    (``positions (H, 3)``, ``yaws (H,)``) against ``mesh_map`` (``MeshMap.distance``), after
    ``shift_steps`` translation-only alignment steps (module docstring)."""
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) > num_points:
        pts = pts[np.random.default_rng(VERIFY_SEED).choice(len(pts), num_points,
                                                            replace=False)]
    h = len(positions)
    world = np.einsum('hij,nj->hni', rotation_z(yaws), pts) + positions[:, None, :]
    for _ in range(shift_steps):
        target = mesh_map.closest_points(world.reshape(-1, 3)).reshape(world.shape)
        r = target - world
        near = (np.linalg.norm(r, axis=2) < max_shift_m)[..., None]
        shift = (r * near).sum(axis=1) / np.maximum(near.sum(axis=1), 1)
        world = world + shift[:, None, :]
    d = mesh_map.distance(world.reshape(-1, 3)).reshape(h, -1)
    return np.exp(-0.5 * (d / tau_m) ** 2).mean(axis=1)


def verify(mog: MoG, points: np.ndarray, mesh_map, hc: HeadingConfig) -> MoG:
    """``mog`` (grouped by candidate) with the candidate weights re-scored against the map
    (module docstring); a MoG without groups is returned unchanged."""
    if mog.groups is None or mog.yaws is None or mesh_map is None:
        return mog
    groups = mog.groups
    n = int(groups.max()) + 1
    dens = mog.log_likelihood(mog.means)
    heads = np.array([np.flatnonzero(groups == g)[np.argmax(dens[groups == g])]
                      for g in range(n) if np.any(groups == g)])
    best = np.full(n, -np.inf)
    best[groups[heads]] = pose_scores(points, mog.means[heads], mog.yaws[heads], mesh_map,
                                      hc.verify_tau_m, hc.verify_points,
                                      hc.verify_shift_steps, hc.verify_max_shift_m)
    gain = np.exp((best - best.max()) / hc.verify_temperature)
    weights = mog.weights * gain[groups]
    return MoG(mog.means, mog.sigmas, weights / weights.sum(), mog.beta, yaws=mog.yaws,
               yaw_sigma=mog.yaw_sigma, groups=groups)
