"""The whole MCL loop on synthetic observations: convergence and recovery from collapse.

The world is a flat 12 m x 12 m floor; the robot walks a curve at 0.5 m per step (1 Hz) with
exact odometry. Each step's MoG has one mode at the truth (plus 0.15 m noise) and decoy modes
at random places, so a single MoG mostly points elsewhere and only the filter's temporal
consistency finds the truth.
"""

from __future__ import annotations

import numpy as np

from mesh_mcl_ros import geometry
from mesh_mcl_ros.config import Config
from mesh_mcl_ros.filter import ParticleFilter
from mesh_mcl_ros.model.mog import MoG

LO, HI = np.array([0.0, 0.0, 0.6]), np.array([12.0, 12.0, 0.8])
SIGMAS = [0.5, 0.2]


def uniform_sampler(n: int, rng: np.random.Generator) -> np.ndarray:
    """Poses uniform over the floor box, yaw uniform."""
    return geometry.make_pose(rng.uniform(LO, HI, (n, 3)),
                              geometry.quat_from_yaw(rng.uniform(-np.pi, np.pi, n)))


def walk(steps: int) -> np.ndarray:
    """(steps, 7) ground-truth sensor poses: 0.5 m forward and 0.12 rad left per step."""
    pose = geometry.make_pose([6.0, 3.0, 0.7], geometry.quat_from_yaw(0.3))
    inc = geometry.make_pose([0.5, 0.0, 0.0], geometry.quat_from_yaw(0.12))
    out = [pose]
    for _ in range(steps - 1):
        pose = geometry.compose(pose, inc)
        out.append(pose)
    return np.array(out)


def observation(truth: np.ndarray, decoy_weights: list[float], true_weight: float,
                rng: np.random.Generator) -> MoG:
    decoys = rng.uniform(LO, HI, (len(decoy_weights), 3))
    means = np.vstack([truth[:3] + rng.normal(0.0, 0.15, 3), decoys])
    return MoG(means, np.tile(SIGMAS, (len(means), 1)), [true_weight, *decoy_weights])


def run(pf: ParticleFilter, traj: np.ndarray, mogs: list[MoG]) -> tuple[np.ndarray, object]:
    errors = []
    for t in range(len(traj)):
        delta = geometry.IDENTITY if t == 0 else geometry.relative(traj[t - 1], traj[t])
        est = pf.step(delta, 0.0 if t == 0 else 1.0, mogs[t])
        errors.append(np.linalg.norm(est.position - traj[t, :3]))
    return np.array(errors), est


def test_filter_converges_where_single_scans_are_ambiguous():
    cfg = Config()
    rng = np.random.default_rng(7)
    traj = walk(30)
    # a decoy outweighs the true mode in every MoG
    mogs = [observation(p, [0.35, 0.2, 0.2], 0.25, rng) for p in traj]
    map_errors = np.array([np.linalg.norm(m.map_estimate() - p[:3]) for m, p in zip(mogs, traj)])
    assert np.mean(map_errors > 1.0) > 0.8
    pf = ParticleFilter(cfg.filter, cfg.motion, uniform_sampler, np.random.default_rng(8))
    errors, est = run(pf, traj, mogs)
    assert errors[0] > 1.0 or errors[1] > 0.5      # it did start lost (uniform over 144 m^2)
    assert errors[-10:].max() < 1.0
    assert est.converged and est.n_clusters >= 1
    yaw_err = np.angle(np.exp(1j * (est.yaw - geometry.yaw_of(traj[-1, 3:]))))
    assert abs(yaw_err) < 0.2


def _collapsed(cfg: Config, inject_k: int, traj: np.ndarray, seed: int) -> ParticleFilter:
    cfg.filter.inject_k = inject_k
    rng = np.random.default_rng(seed)
    pf = ParticleFilter(cfg.filter, cfg.motion, uniform_sampler, rng)
    n = cfg.filter.num_particles
    particles = np.tile(traj[0], (n, 1))        # true heading, wrong place (8 m away)
    particles[:, :3] = [10.0, 10.0, 0.7]
    particles[:, :2] += rng.normal(0.0, 0.3, (n, 2))
    pf.particles = particles
    return pf


def test_injection_recovers_from_collapse_and_plain_mcl_does_not():
    traj = walk(15)
    rng = np.random.default_rng(3)
    mogs = [observation(p, [0.2, 0.2], 0.6, rng) for p in traj]
    with_inj, _ = run(_collapsed(Config(), 5, traj, 11), traj, mogs)
    without, _ = run(_collapsed(Config(), 0, traj, 11), traj, mogs)
    assert with_inj[0] > 5.0 and without[0] > 5.0
    assert with_inj[-5:].max() < 1.0
    assert without[-5:].min() > 5.0
