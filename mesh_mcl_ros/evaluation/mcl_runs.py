"""MCL evaluation runs (paper Table II): *Continuous* and *Reinit*.

*Continuous*: the filter is initialised once per sequence and scored at every step.
In map mode (the ``+map`` rows) a converged estimate is scored after scan-to-mesh
registration (``refine``) when that is on; every scored step also records the heading error.
*Reinit*: it is re-initialised every ``eval.reinit_every`` steps and scored at the last step of
each segment, i.e. at steps R, 2R, ... (1-based; R = 10 in the paper: "reinitialized every 10
steps and metrics are reported at step 10"). A trailing segment shorter than R is not scored.

Every method sees the same sequences, the same odometry and the same filter seeds (one per
sequence and mode), so differences come from the observation model alone.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from tqdm import tqdm

from mesh_mcl_ros import geometry
from mesh_mcl_ros.config import Config, FilterConfig
from mesh_mcl_ros.evaluation.methods import Method, Predictions
from mesh_mcl_ros.evaluation.sequences import QuerySequence

#: Sub-stream tags of the evaluation seed (``numpy.random.default_rng([seed, TAG, ...])``).
CONTINUOUS_STREAM = 1
REINIT_STREAM = 2

#: ``init_sampler(n, rng) -> (n, 7)`` sensor poses (``mesh.PoseSampler.sample``).
InitSampler = Callable[[int, np.random.Generator], np.ndarray]


@dataclass
class Snapshot:
    """The filter after step ``step`` (1-based): particle positions (N, 3), estimate (3,),
    truth (3,), metres, map frame."""

    step: int
    particles: np.ndarray
    estimate: np.ndarray
    truth: np.ndarray


@dataclass
class ModeRun:
    """One method in one mode: per sequence, the scored 1-based ``steps`` (S,) and the
    position ``errors`` (S,) in metres; ``snapshots[s]`` for the sequences asked for."""

    steps: list[np.ndarray]
    errors: list[np.ndarray]
    snapshots: dict[int, list[Snapshot]] = field(default_factory=dict)
    #: per sequence, the heading error (degrees) of every scored step
    yaw_errors: list[np.ndarray] = field(default_factory=list)
    #: scored steps whose estimate the registration refined (map mode with ``refine``)
    refined: int = 0
    #: per sequence, the scored estimates (S, 3) and the true positions (S, 3), metres
    estimates: list[np.ndarray] = field(default_factory=list)
    truths: list[np.ndarray] = field(default_factory=list)

    def all_errors(self) -> np.ndarray:
        """(sum S,) every scored error, sequences concatenated."""
        return np.concatenate(self.errors) if self.errors else np.empty(0)

    def all_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """((sum S, 3) estimates, (sum S, 3) truths) of every scored step."""
        if not self.estimates:
            return np.empty((0, 3)), np.empty((0, 3))
        return np.concatenate(self.estimates), np.concatenate(self.truths)

    def all_yaw_errors(self) -> np.ndarray:
        """(sum S,) every scored heading error in degrees, sequences concatenated."""
        return np.concatenate(self.yaw_errors) if self.yaw_errors else np.empty(0)


def filter_config(method: Method, cfg: FilterConfig, **changes) -> FilterConfig:
    """The filter section for ``method``: kappa = kappa_s2r, times beta for confidence models."""
    return dataclasses.replace(cfg, use_confidence=method.use_confidence, **changes)


def make_filter(method: Method, cfg: Config, init_sampler: InitSampler,
                rng: np.random.Generator, mesh_map=None, **filter_changes):
    """A fresh ``filter.ParticleFilter`` for ``method`` (``filter_changes`` edit its section);
    with ``filter.map_likelihood`` and the map's ``mesh_map`` it also weighs by the scan's
    beam likelihood in the mesh (``filter.map_likelihood``)."""
    from mesh_mcl_ros.filter import ParticleFilter
    from mesh_mcl_ros.filter.map_likelihood import BeamLikelihood
    from mesh_mcl_ros.filter.storeys import storey_hedge

    fc = filter_config(method, cfg.filter, **filter_changes)
    mapped = fc.map_likelihood and mesh_map is not None
    map_model = BeamLikelihood(mesh_map, fc, rng) if mapped else None
    return ParticleFilter(fc, cfg.motion, init_sampler, rng, map_model=map_model,
                          storey_hedge=storey_hedge(mesh_map, cfg, fc) if mapped else None)


def yaw_error_deg(pose: np.ndarray, truth: np.ndarray) -> float:
    """|yaw(pose) - yaw(truth)| of two ``(7,)`` poses in degrees, wrapped to [0, 180]."""
    from mesh_mcl_ros.metrics import yaw_errors_deg

    return float(yaw_errors_deg(geometry.yaw_of(np.asarray(pose)[None, 3:]),
                                geometry.yaw_of(np.asarray(truth)[None, 3:]))[0])


def refined_pose(est, points: np.ndarray, cfg: Config, mesh_map,
                 pf=None) -> tuple[np.ndarray, bool]:
    """The scored pose of a step: in map mode (``mesh_map`` given) with ``refine.enabled``, a
    converged estimate registered against the mesh (kept when the registration is
    rejected; with ``refine.recenter`` the filter ``pf``'s cluster follows it); else the
    filter's estimate. Returns (pose (7,), whether it was refined)."""
    if mesh_map is None or not cfg.refine.enabled or not est.converged:
        return est.pose, False
    from mesh_mcl_ros.refine import recenter, register

    reg = register(points, est.pose, mesh_map, cfg.refine)
    if reg.accepted and cfg.refine.recenter and pf is not None:
        recenter(pf.particles, est.pose, reg.pose, cfg.filter.dbscan_eps_m)
    return reg.pose, bool(reg.accepted)


def step_inputs(seq: QuerySequence, t: int, fresh: bool) -> tuple[np.ndarray, float]:
    """Odometry delta (7,) and dt (s) for step index t; a freshly initialised filter gets the
    identity (its particles already stand for the current time)."""
    if fresh or t == 0:
        return geometry.IDENTITY.copy(), 0.0
    return seq.deltas[t], float(seq.dt[t])


class SeedRetry:
    """The localizer's seeding rule for a method with a ``seeder``: the filter starts from the
    search of the scan at every (re-)initialisation, and searches again after ``retry``
    (``locate.seed_retry_updates``; 0: never) updates in a row that are lost
    (``ParticleFilter.lost``: no converged estimate, or a converged cloud the scans no longer
    fit). A failed search (the seeder returns None) leaves the particles; at an
    initialisation the filter then starts from the uniform prior."""

    def __init__(self, method: Method, retry: int) -> None:
        self.seeder, self.retry, self.lost = method.seeder, int(retry), 0

    def due(self) -> bool:
        """Whether the next step searches again (the retry, not an initialisation)."""
        return self.seeder is not None and self.retry > 0 and self.lost >= self.retry

    def start(self, pf, points: np.ndarray, fresh: bool) -> bool:
        """Before a step: seed ``pf`` from ``points`` when ``fresh`` (initialisation) or
        :meth:`due`; without a seeder a fresh filter is re-initialised. Returns whether the
        particles were replaced (the step then takes no motion)."""
        if self.seeder is not None and (fresh or self.due()):
            self.lost = 0
            seed = self.seeder(points)
            if seed is not None:
                pf.seed(*seed)
                return True
        if fresh:
            pf.initialize()
        return fresh

    def record(self, pf, est) -> None:
        """After a step: count it when ``pf``'s estimate ``est`` is lost."""
        self.lost = self.lost + 1 if pf.lost(est) else 0


def run_mode(method: Method, preds: Predictions, sequences: list[QuerySequence], cfg: Config,
             init_sampler: InitSampler, seed: int, reinit_every: int | None,
             snapshot_sequences: dict[int, list[int]] | None = None,
             progress: bool = True, mesh_map=None) -> ModeRun:
    """Run one method through every sequence.

    reinit_every: None for *Continuous* (scored every step), R for *Reinit* (initialised at
    steps 1, R+1, 2R+1, ..., scored at steps R, 2R, ...). snapshot_sequences: ``{s: [steps]}``
    1-based steps of sequence s whose particles are kept for plots. mesh_map: the map's
    ``MeshMap`` for ``filter.map_likelihood`` (the query scans are then weighed in it too).
    """
    stream = CONTINUOUS_STREAM if reinit_every is None else REINIT_STREAM
    snapshot_sequences = snapshot_sequences or {}
    run = ModeRun([], [])
    mode = 'continuous' if reinit_every is None else 'reinit'
    total = sum(len(s) for s in sequences)
    with tqdm(total=total, desc=f'mcl {mode} {method.name}', unit='step',
              disable=not progress) as bar:
        for s, seq in enumerate(sequences):
            pf = make_filter(method, cfg, init_sampler, np.random.default_rng([seed, stream, s]),
                             mesh_map)
            steps, errors, yaw_errors, snaps, estimates = [], [], [], [], []
            feedback = cfg.refine.recenter
            wanted = set(snapshot_sequences.get(s, ()))
            seeding = SeedRetry(method, cfg.locate.seed_retry_updates)
            for t in range(len(seq)):
                fresh = t == 0 or (reinit_every is not None and t % reinit_every == 0)
                # the constructor initialised the filter for t = 0
                replaced = seeding.start(pf, seq.scans[t], fresh and (
                    t > 0 or method.seeder is not None))
                delta, dt = step_inputs(seq, t, fresh or replaced)
                est = pf.step(delta, dt, preds.mogs[s][t], seq.scans[t])
                seeding.record(pf, est)
                step = t + 1
                scored = reinit_every is None or step % reinit_every == 0
                # with refine.recenter the registration feeds the filter: run it every step
                pose, refined = est.pose, False
                if scored or (feedback and mesh_map is not None):
                    pose, refined = refined_pose(est, seq.scans[t], cfg, mesh_map, pf)
                if scored:
                    run.refined += refined
                    steps.append(step)
                    errors.append(float(np.linalg.norm(pose[:3] - seq.truth[t, :3])))
                    yaw_errors.append(yaw_error_deg(pose, seq.truth[t]))
                    estimates.append(np.asarray(pose[:3], float))
                position = np.asarray(pose[:3], float)
                if step in wanted:
                    snaps.append(Snapshot(step, np.array(pf.particles[:, :3], float),
                                          position, seq.truth[t, :3].copy()))
                bar.update()
            run.steps.append(np.array(steps, int))
            run.errors.append(np.array(errors, float))
            run.yaw_errors.append(np.array(yaw_errors, float))
            run.estimates.append(np.array(estimates, float).reshape(-1, 3))
            run.truths.append(seq.truth[np.asarray(steps, int) - 1, :3].reshape(-1, 3))
            if snaps:
                run.snapshots[s] = snaps
    return run
