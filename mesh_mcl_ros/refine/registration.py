"""Scan-to-mesh registration: centimetres and a heading behind the filter (issue 11).

The filter knows the place to about a metre (the paper's best Recall@0.5 m is 0.78); the map
is an exact mesh, so the scan can be registered against the mesh itself, as mesh-based
localizers do (rmcl's MICP-L). :func:`register` runs point-to-plane ICP from the filter's
estimate:

* correspondences by ray casting (projective, as rmcl's MICP-L): every scan point is paired
  with the first mesh hit along its own beam from the current pose and that triangle's
  normal (Open3D ``RaycastingScene.cast_rays``: exact, no sampled model cloud). Closest points
  (``compute_closest_points``), tried first, pair a point shifted into a 0.1-0.2 m wall with
  the wall's *back* face: in the apartment a 0.15 m offset then cost 2 cm of residual and
  ICP stopped 15 cm off; the beam's first hit is always the face the sensor sees;
* residual ``r_i = n_i . (R p_i + t - c_i)``; a perturbation ``d = (v, w)`` in the map frame
  rotating about the sensor position, ``q_i <- t + v + Exp(w) (q_i - t)``, Jacobian
  ``[n_i, (q_i - t) x n_i]`` (lever arms are the ranges, so the problem stays well
  conditioned far from the map origin);
* a shrinking threshold: pairs farther than ``tau`` from the mesh are dropped, ``tau`` starts
  at ``refine.max_correspondence_m`` (the filter's error scale) and shrinks by
  ``refine.threshold_decay`` per iteration down to ``refine.min_correspondence_m``, so clutter
  and changed walls of the as-built building stop counting once the walls fit; a
  Geman-McClure kernel of scale ``refine.kernel_fraction * tau`` (KISS-ICP's choice) weighs
  what is left. (A threshold from the spread of the residuals, tried first, fails in
  buildings: floor and ceiling points, residual ~0 under a horizontal offset, are most of a
  scan, so the spread collapses and drops the very wall points that carry the offset.);
* degeneracy: eigen-directions of the normal matrix (rotations scaled by
  ``refine.rotation_scale_m``) weaker than ``refine.degenerate_ratio`` of the strongest are
  not updated (solution remapping, Zhang et al., ICRA 2016) and get
  ``refine.unconstrained_sigma_*`` in the covariance: a corridor reports its axis as unknown
  instead of a confident wrong position;
* covariance ``sigma^2 H^-1`` of the Gauss-Newton normal matrix ``H`` with ``sigma^2`` the
  weighted residual variance, in ROS order (x, y, z, rotation about x, y, z; map frame).

Acceptance (documented in :class:`~mesh_mcl_ros.config.RefineConfig`): converged, inlier
fraction, inlier RMS, step from the estimate. A rejected registration keeps the filter's pose
and says why (:attr:`Registration.reason`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from mesh_mcl_ros import geometry
from mesh_mcl_ros.config import RefineConfig
from mesh_mcl_ros.errors import InputError

#: Seed of the point subset (the same scan gives the same result).
SUBSET_SEED = 0


@dataclass
class Registration:
    """The result of :func:`register`.

    pose: ``(7,)`` registered sensor pose (map frame) -- the initial pose when not accepted;
    covariance: ``(6, 6)`` (x, y, z, rx, ry, rz; m^2, rad^2); accepted / reason: the
    acceptance checks' verdict ("" when accepted); inlier_fraction: points within
    ``refine.inlier_m`` of the mesh; rmse_m: their RMS distance; iterations; step_m /
    step_deg: how far it moved from the initial pose; degenerate: ``(D, 6)`` unit directions
    (scaled) the scan does not constrain.
    """

    pose: np.ndarray
    covariance: np.ndarray
    accepted: bool
    reason: str
    inlier_fraction: float
    rmse_m: float
    iterations: int
    step_m: float
    step_deg: float
    degenerate: np.ndarray


def _subset(points: np.ndarray, n: int) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) > n:
        pts = pts[np.random.default_rng(SUBSET_SEED).choice(len(pts), n, replace=False)]
    return pts


def _correspondences(pts: np.ndarray, ranges: np.ndarray, rot: np.ndarray, trans: np.ndarray,
                     mesh_map) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scan points in the map frame ``(P, 3)`` and, along each point's own beam from the
    sensor, the first mesh hit ``(P, 3)`` and its unit normal ``(P, 3)`` (a miss: the hit is
    put at infinity, so the pair is dropped)."""
    world = pts @ rot.T + trans
    dirs = (pts / np.maximum(ranges, 1e-9)[:, None]) @ rot.T
    t_hit, normals = mesh_map.cast_with_normals(np.broadcast_to(trans, dirs.shape), dirs)
    t_hit = np.where(np.isfinite(t_hit), t_hit, 1e9).astype(np.float64)
    hits = trans + dirs * t_hit[:, None]
    normals = np.asarray(normals, dtype=np.float64)
    return world, hits, normals / np.maximum(np.linalg.norm(normals, axis=1), 1e-9)[:, None]


def _exp(delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation matrix and translation of the small motion ``delta = (v, w)``."""
    return Rotation.from_rotvec(delta[3:]).as_matrix(), delta[:3]


def register(points: np.ndarray, initial_pose: np.ndarray, mesh_map,
             cfg: RefineConfig) -> Registration:
    """Register the sensor-frame scan ``points`` ``(P, 3)`` against ``mesh_map`` starting from
    ``initial_pose`` ``(7,)`` (map frame); see the module docstring."""
    pts = _subset(points, cfg.num_points)
    init = np.asarray(initial_pose, dtype=np.float64).reshape(7)
    if len(pts) < 6:
        raise InputError(f'registration needs at least 6 finite points, got {len(pts)}')
    rot = geometry.rotation(init).as_matrix()
    trans = init[:3].copy()
    tau = cfg.max_correspondence_m
    scale = np.array([1.0, 1.0, 1.0, cfg.rotation_scale_m, cfg.rotation_scale_m,
                      cfg.rotation_scale_m])
    converged = False
    iterations = 0
    # eigen-decomposition of the last (scaled) normal matrix: no pair yet = all unconstrained
    vals, vecs, strong = np.zeros(6), np.eye(6), np.zeros(6, bool)
    sigma2 = 0.0
    ranges = np.linalg.norm(pts, axis=1)
    for iterations in range(1, cfg.max_iterations + 1):
        world, closest, normals = _correspondences(pts, ranges, rot, trans, mesh_map)
        diff = world - closest
        dist = np.linalg.norm(diff, axis=1)
        r = np.einsum('ij,ij->i', diff, normals)
        tau = max(cfg.min_correspondence_m,
                  cfg.max_correspondence_m * cfg.threshold_decay ** (iterations - 1))
        use = dist < tau
        if use.sum() < 6:
            break
        k = cfg.kernel_fraction * tau
        ru = r[use]
        w = (k * k / (k * k + ru * ru)) ** 2                      # Geman-McClure
        # rotations about the sensor position (well conditioned: lever arms = ranges)
        jac = np.hstack([normals[use], np.cross(world[use] - trans, normals[use])])
        h = (jac * w[:, None]).T @ jac
        g = (jac * w[:, None]).T @ ru
        sigma2 = float(np.sum(w * ru * ru) / max(np.sum(w), 1e-9))
        # eigen-analysis on the scaled problem: rotations in metres at rotation_scale_m
        hs = h / np.outer(scale, scale)
        vals, vecs = np.linalg.eigh(hs)
        strong = vals >= cfg.degenerate_ratio * max(vals.max(), 1e-12)
        step_s = -vecs[:, strong] @ ((vecs[:, strong].T @ (g / scale)) / vals[strong])
        delta = step_s / scale
        d_rot, d_trans = _exp(delta)
        rot = d_rot @ rot
        trans = trans + d_trans
        if tau <= cfg.min_correspondence_m and np.linalg.norm(delta[:3]) < cfg.converged_m \
                and np.degrees(np.linalg.norm(delta[3:])) < cfg.converged_deg:
            converged = True
            break

    pose = geometry.make_pose(trans, Rotation.from_matrix(rot).as_quat())
    world, closest, _ = _correspondences(pts, ranges, rot, trans, mesh_map)
    dist = np.linalg.norm(world - closest, axis=1)
    inl = dist < cfg.inlier_m
    inlier_fraction = float(inl.mean())
    rmse = float(np.sqrt(np.mean(dist[inl] ** 2))) if inl.any() else float('inf')
    step_m = float(np.linalg.norm(trans - init[:3]))
    step_deg = float(np.degrees(geometry.angle_between(init[3:], pose[3:])))
    covariance = _covariance(vals, vecs, strong, max(sigma2, 1e-6), scale, cfg)
    degenerate = vecs[:, ~strong].T

    reason = ''
    if not converged:
        reason = f'not converged in {cfg.max_iterations} iterations'
    elif inlier_fraction < cfg.min_inlier_fraction:
        reason = (f'inlier fraction {inlier_fraction:.2f} < refine.min_inlier_fraction '
                  f'{cfg.min_inlier_fraction}')
    elif rmse > cfg.max_rmse_m:
        reason = f'inlier RMS {rmse:.3f} m > refine.max_rmse_m {cfg.max_rmse_m}'
    elif step_m > cfg.max_step_m or step_deg > cfg.max_step_deg:
        reason = (f'moved {step_m:.2f} m / {step_deg:.1f} deg from the estimate (limits '
                  f'refine.max_step_m {cfg.max_step_m}, max_step_deg {cfg.max_step_deg})')
    accepted = reason == ''
    return Registration(pose if accepted else init.copy(), covariance, accepted, reason,
                        inlier_fraction, rmse, iterations, step_m, step_deg, degenerate)


def _covariance(vals: np.ndarray, vecs: np.ndarray, strong: np.ndarray, sigma2: float,
                scale: np.ndarray, cfg: RefineConfig) -> np.ndarray:
    """``sigma^2 H^-1`` on the constrained subspace of the scaled normal matrix (eigenvalues
    ``vals``, eigenvectors ``vecs``, ``strong`` the constrained ones),
    ``unconstrained_sigma_*`` along the degenerate directions; back in metres / radians,
    order (v, w) = ROS (x..z, rx..rz)."""
    var = np.empty(6)
    var[strong] = sigma2 / vals[strong]
    # a degenerate direction: the larger of the two sigmas, in scaled units (metres)
    big = max(cfg.unconstrained_sigma_m,
              np.radians(cfg.unconstrained_sigma_deg) * cfg.rotation_scale_m)
    var[~strong] = big ** 2
    cov_s = (vecs * var) @ vecs.T
    return cov_s / np.outer(scale, scale)


def recenter(particles: np.ndarray, estimate: np.ndarray, registered: np.ndarray,
             radius_m: float) -> int:
    """Move, in place, the particles within ``radius_m`` of the ``estimate`` ``(7,)`` by the
    registration's correction (the rigid motion taking ``estimate`` to ``registered``, applied
    in the map frame), so the chosen cluster follows the registered pose
    (``refine.recenter``). Returns how many moved."""
    near = np.linalg.norm(particles[:, :3] - estimate[:3], axis=1) <= radius_m
    if not near.any():
        return 0
    correction = geometry.compose(registered, geometry.inverse(estimate))
    particles[near] = geometry.compose(correction, particles[near])
    return int(near.sum())
