"""Recovery from mode collapse (the paper's third claim, Sec. III-E and Fig. 6).

Every particle is forced onto one wrong pose far from the truth; the filter then runs on the
query sequence for ``eval.recovery_budget_steps`` steps and we count the steps until its
estimate is within ``eval.recovery_radius_m`` of the truth and stays there to the end of the
budget (``metrics.steps_to_recover``: a one-off lucky estimate does not count), with
hypothesis injection (``filter.inject_k`` MoG means replace random particle
positions after resampling) and without it (``inject_k = 0``: standard MCL, which can escape
only through motion noise). A method without a MoG that seeds the filter from a single-scan
search (``evaluate --locate``) has nothing to inject: "with injection" it searches again
after ``locate.seed_retry_updates`` lost updates, "without" it does not.

The wrong pose is "the same spot on another storey" when the map has one (self-similar
buildings: the particles' heading then fits the wrong mode too, so the collapsed particles
keep the true orientation), otherwise the floor point farthest from the truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from mesh_mcl_ros.config import Config
from mesh_mcl_ros.evaluation.mcl_runs import InitSampler, SeedRetry, make_filter, step_inputs
from mesh_mcl_ros.evaluation.methods import Method, Predictions
from mesh_mcl_ros.evaluation.sequences import QuerySequence
from mesh_mcl_ros.metrics import steps_to_recover

#: Seed sub-stream tag of the recovery experiment.
RECOVERY_STREAM = 3


@dataclass
class Trial:
    """Where a trial starts: sequence index, 0-based start step, number of steps it may run
    (the budget, cut at the sequence end), and the wrong position (3,) the particles start at."""

    sequence: int
    start: int
    budget: int
    wrong_position: np.ndarray


@dataclass
class RecoveryRun:
    """Per trial: 1-based step from which the estimate stays within the radius, or None when
    it is not within it at the end of the budget."""

    steps: list[int | None]

    def summary(self) -> dict:
        """``{'trials', 'recovered_fraction', 'mean_steps'}`` (mean over recovered trials;
        None when none recovered)."""
        done = [s for s in self.steps if s is not None]
        return {
            'trials': len(self.steps),
            'recovered_fraction': len(done) / len(self.steps) if self.steps else 0.0,
            'mean_steps': float(np.mean(done)) if done else None,
        }


def wrong_position(truth: np.ndarray, floor_points: np.ndarray, storey_gap_m: float,
                   height_m: float) -> np.ndarray:
    """A sensor position (3,) far from ``truth`` (3,): above the floor point of another storey
    nearest to it in (x, y) if any lies within the floor's extent, else above the floor point
    farthest from it. storey_gap_m: minimum height difference of another storey (m);
    height_m: sensor height put above the chosen floor point (m)."""
    floor_points = np.asarray(floor_points, float)
    ground = truth[2] - height_m
    other = floor_points[np.abs(floor_points[:, 2] - ground) >= storey_gap_m]
    if len(other):
        d_xy, i = cKDTree(other[:, :2]).query(truth[:2])
        if d_xy <= storey_gap_m:
            return other[i] + np.array([0.0, 0.0, height_m])
    far = floor_points[np.argmax(np.linalg.norm(floor_points - truth, axis=1))]
    return far + np.array([0.0, 0.0, height_m])


def plan_trials(sequences: list[QuerySequence], floor_points: np.ndarray, cfg: Config,
                seed: int) -> list[Trial]:
    """``eval.recovery_trials`` trials over the sequences in turn, random start steps."""
    ev = cfg.eval
    rng = np.random.default_rng([seed, RECOVERY_STREAM])
    trials = []
    for i in range(ev.recovery_trials):
        s = i % len(sequences)
        seq = sequences[s]
        budget = min(ev.recovery_budget_steps, len(seq))
        start = int(rng.integers(0, len(seq) - budget + 1))
        wrong = wrong_position(seq.truth[start, :3], floor_points, cfg.floors.min_clearance_m,
                               cfg.poses.height_mean_m)
        trials.append(Trial(s, start, budget, wrong))
    return trials


def collapse(pf, trial: Trial, truth_pose: np.ndarray, jitter_m: float,
             rng: np.random.Generator) -> None:
    """Put every particle of ``pf`` at the wrong position (+ N(0, jitter_m) in x, y) with the
    true orientation, weights uniform."""
    n = len(pf.particles)
    particles = np.tile(np.asarray(truth_pose, float), (n, 1))
    particles[:, :3] = trial.wrong_position
    particles[:, :2] += rng.normal(0.0, jitter_m, (n, 2))
    pf.particles = particles
    pf.weights = np.full(n, 1.0 / n)


def run_recovery(method: Method, preds: Predictions, sequences: list[QuerySequence],
                 trials: list[Trial], cfg: Config, init_sampler: InitSampler, seed: int,
                 inject_k: int, progress: bool = True, mesh_map=None) -> RecoveryRun:
    """Run every trial for ``method`` with ``filter.inject_k = inject_k`` (``mesh_map``: see
    ``run_mode``)."""
    radius = cfg.eval.recovery_radius_m
    # a seeded method (no MoG to inject) recovers by searching again: with injection its
    # retry rule is on (locate.seed_retry_updates), without it off
    retry = cfg.locate.seed_retry_updates if inject_k > 0 else 0
    out: list[int | None] = []
    label = f'recovery {method.name} k={inject_k}'
    for i, trial in enumerate(tqdm(trials, desc=label, unit='trial', disable=not progress)):
        seq = sequences[trial.sequence]
        rng = np.random.default_rng([seed, RECOVERY_STREAM, i])
        pf = make_filter(method, cfg, init_sampler, rng, mesh_map, inject_k=inject_k)
        collapse(pf, trial, seq.truth[trial.start], cfg.eval.recovery_jitter_m, rng)
        seeding = SeedRetry(method, retry)
        errors = np.empty(trial.budget)
        for k in range(trial.budget):
            t = trial.start + k
            replaced = seeding.start(pf, seq.scans[t], fresh=False)
            delta, dt = step_inputs(seq, t, fresh=k == 0 or replaced)
            est = pf.step(delta, dt, preds.mogs[trial.sequence][t], seq.scans[t])
            seeding.record(pf, est)
            errors[k] = np.linalg.norm(np.asarray(est.position, float) - seq.truth[t, :3])
        recovered = steps_to_recover(errors, radius)
        out.append(recovered)
    return RecoveryRun(out)
