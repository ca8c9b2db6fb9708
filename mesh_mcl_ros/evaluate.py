"""The evaluation harness: the paper's Tables I and II and the recovery experiment.

``evaluate`` takes query sequences (``evaluation.sequences.make_query_sequences``) and
observation sources ``{name: source}`` with ``predict(points) -> MoG`` -- the CLI turns model
files into sources, tests pass exact synthetic ones -- and returns an
:class:`EvaluationResult` whose ``to_json()`` is the ``mesh-mcl evaluate --json`` object::

    {"place_recognition": {METHOD: {"recall@4", "recall@2", "recall@1", "recall@0.5",
                                    "mean_error_m"}},
     "mcl": {"continuous": {METHOD: {...}}, "reinit": {METHOD: {...}}},
     "recovery": {METHOD: {"with_injection": {"trials", "recovered_fraction", "mean_steps"},
                           "without_injection": {...}}},
     "meta": {...}}

Each method's MoG is computed once per query and shared by all experiments.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import logging
import time
from typing import Any, Mapping

import numpy as np

from mesh_mcl_ros.config import Config
from mesh_mcl_ros.errors import ConfigError
from mesh_mcl_ros.evaluation.mcl_runs import ModeRun, run_mode
from mesh_mcl_ros.evaluation.methods import (Method, make_methods, no_predictions,
                                             predict_all)
from mesh_mcl_ros.evaluation.place_recognition import place_errors, query_positions
from mesh_mcl_ros.evaluation.recovery import RecoveryRun, plan_trials, run_recovery
from mesh_mcl_ros.evaluation.sequences import QuerySequence, storey_of, storeys
from mesh_mcl_ros.metrics import RIGHT_STOREY_KEY, summarize_errors, summarize_yaw

log = logging.getLogger(__name__)

#: ``--quick``: what shrinks so a run takes minutes on two CPU cores (short trajectories, a
#: small ScanContext++ database, few recovery trials).
QUICK_OVERRIDES = {
    'eval.num_trajectories': 2,
    'eval.steps_per_trajectory': 30,
    'eval.scancontext_db_size': 200,
    'eval.recovery_trials': 4,
    'eval.recovery_budget_steps': 15,
}
#: Rows of the map-mode filter (``filter.map_likelihood``) are named ``<method>+map``.
MAP_SUFFIX = '+map'
#: Methods drawn in the particle-snapshot plots, first present wins.
SNAPSHOT_PREFERENCE = ('decoder_conf', 'decoder', 'diffusion', 'scancontext', 'random')


@dataclass
class EvaluationResult:
    """Everything the tables and plots need.

    place_errors / betas: ``{method: (Q,)}`` per query (sequences concatenated, in order of
    ``queries`` (Q, 3) truth positions); continuous / reinit: ``{method: ModeRun}``;
    recovery: ``{method: {'with_injection' | 'without_injection': RecoveryRun}}``;
    snapshot_plan: ``{storey: (sequence, steps)}`` of the particle snapshots kept in
    ``continuous[snapshot_method]``.
    """

    methods: list[str]
    radii_m: list[float]
    place_errors: dict[str, np.ndarray]
    betas: dict[str, np.ndarray]
    continuous: dict[str, ModeRun]
    reinit: dict[str, ModeRun]
    recovery: dict[str, dict[str, RecoveryRun]]
    queries: np.ndarray
    sequences: list[QuerySequence]
    snapshot_method: str
    snapshot_plan: dict[int, tuple[int, list[int]]]
    meta: dict[str, Any] = field(default_factory=dict)
    #: ``{method: (Q, 3)}`` place-recognition positions, in the order of ``queries``
    places: dict[str, np.ndarray] = field(default_factory=dict)
    #: storey floor heights of the map (m) and the sensor's mounting height: with more than
    #: one storey every row also reports ``right_storey``, the share of estimates on the
    #: true position's storey (``evaluation.sequences.storey_of``)
    floor_heights: np.ndarray | None = None
    sensor_height_m: float = 0.0

    def _right_storey(self, estimates: np.ndarray, truths: np.ndarray) -> dict[str, float]:
        h = self.floor_heights
        if h is None or len(np.asarray(h).reshape(-1)) < 2 or len(estimates) == 0:
            return {}
        ok = storey_of(estimates, h, self.sensor_height_m) == \
            storey_of(truths, h, self.sensor_height_m)
        return {RIGHT_STOREY_KEY: float(np.mean(ok))}

    def to_json(self) -> dict[str, Any]:
        """The DESIGN.md object (plain floats, ``None`` for undefined means)."""
        def table(errors: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
            return {m: {**summarize_errors(e, self.radii_m),
                        **(self._right_storey(self.places[m], self.queries)
                           if m in self.places else {})}
                    for m, e in errors.items()}

        def mcl(runs: dict[str, ModeRun]) -> dict[str, dict[str, float]]:
            out = {}
            for m, r in runs.items():
                out[m] = {**summarize_errors(r.all_errors(), self.radii_m),
                          **summarize_yaw(r.all_yaw_errors()),
                          **self._right_storey(*r.all_positions())}
            return out

        return {
            'place_recognition': table({m: self.place_errors[m] for m in self.methods}),
            'mcl': {'continuous': mcl(self.continuous), 'reinit': mcl(self.reinit)},
            'recovery': {m: {k: run.summary() for k, run in runs.items()}
                         for m, runs in self.recovery.items()},
            'meta': self.meta,
        }


def snapshot_plan(sequences: list[QuerySequence], floor_heights: np.ndarray, cfg: Config
                  ) -> dict[int, tuple[int, list[int]]]:
    """``{storey: (sequence, [1-based steps])}``: per storey the sequence with most steps on
    it, and ``eval.plot_snapshots`` evenly spaced steps of it on that storey."""
    plan: dict[int, tuple[int, list[int]]] = {}
    ids = [storey_of(seq.truth[:, :3], floor_heights, cfg.poses.height_mean_m)
           for seq in sequences]
    counts = np.array([np.bincount(i, minlength=len(floor_heights)) for i in ids])
    for j in range(len(floor_heights)):
        if counts[:, j].max() == 0:
            continue
        s = int(np.argmax(counts[:, j]))
        on = np.flatnonzero(ids[s] == j) + 1
        pick = np.unique(np.round(np.linspace(0, len(on) - 1, cfg.eval.plot_snapshots)))
        plan[j] = (s, [int(on[int(k)]) for k in pick])
    return plan


def evaluate(map_building, sequences: list[QuerySequence], sources: Mapping[str, Any],
             cfg: Config, seed: int | None = None, missing: Mapping[str, str] | None = None,
             meta: Mapping[str, Any] | None = None, progress: bool = True,
             search: Method | None = None) -> EvaluationResult:
    """Run place recognition, MCL Continuous / Reinit and recovery for every source.

    map_building: ``mesh.Building`` of the map (filter initialisation = its pose sampler,
    storeys, floor points); sequences: query sequences; sources: ``{method: source}``;
    seed: evaluation seed (default ``eval.seed``), identical streams for every method;
    missing: ``{method: reason}`` of methods not evaluated (listed in ``meta.missing``);
    search: None, or a method without a source that seeds the filter
    (``evaluation.methods.search_method``, ``mesh-mcl evaluate --locate``): it has no MoG, so
    no place-recognition row and no paper-filter row -- map-mode MCL and recovery only
    (``<name>+map``), and ``meta.search`` (searches, seconds, how often the searched scan's
    best hypothesis was right).

    Ctrl-C (KeyboardInterrupt) keeps what is finished: the methods done before it are
    returned, the interrupted one and those after it are named in ``meta.missing`` and
    ``meta.interrupted`` names the first; with none finished it propagates.
    """
    t0 = time.perf_counter()
    ev = cfg.eval
    seed = ev.seed if seed is None else seed
    if not sources and search is None:
        raise ConfigError('no observation source to evaluate; give at least one method')
    if search is not None and not cfg.filter.map_likelihood:
        raise ConfigError(f'the {search.name} method weighs by the map likelihood alone; '
                          'it needs filter.map_likelihood=true')
    if min(len(s) for s in sequences) < ev.reinit_every:
        raise ConfigError(f'sequences need at least eval.reinit_every={ev.reinit_every} steps '
                          'for the Reinit mode; raise eval.steps_per_trajectory')
    methods = make_methods(sources)
    sampler = map_building.sampler.sample
    heights = storeys(map_building)
    snap_method = next((m for m in SNAPSHOT_PREFERENCE if m in sources),
                       methods[0].name if methods else search.name + MAP_SUFFIX)
    snap_plan = snapshot_plan(sequences, heights, cfg)
    snap_steps: dict[int, list[int]] = {}
    for s, steps in snap_plan.values():
        snap_steps.setdefault(s, []).extend(steps)
    trials = plan_trials(sequences, map_building.floor_points, cfg, seed)
    if cfg.filter.inject_k == 0:
        log.warning('filter.inject_k = 0: the recovery runs "with injection" inject nothing')

    pr, betas, cont, reinit, recovery, places = {}, {}, {}, {}, {}, {}
    map_cont, map_reinit, map_recovery = {}, {}, {}
    interrupted = None     # Ctrl-C: the methods finished before it are kept
    for method in methods:
        name = method.name
        try:
            preds = predict_all(method, sequences, progress)
            pr[name] = place_errors(preds, sequences)
            places[name] = np.concatenate(preds.places)
            betas[name] = preds.betas()
            # the paper's filter (MoG weights only), then -- filter.map_likelihood -- map mode
            for mesh_map, c, r, rec, key in (
                    (None, cont, reinit, recovery, name),
                    (map_building.mesh_map, map_cont, map_reinit, map_recovery,
                     name + MAP_SUFFIX)):
                if mesh_map is not None and not cfg.filter.map_likelihood:
                    continue
                c[key], r[key], rec[key] = _filter_runs(
                    method, preds, sequences, cfg, sampler, seed, trials,
                    snap_steps if key == snap_method else None, progress, mesh_map)
            log.info('%s: place recognition mean error %.2f m, continuous %.2f m%s', name,
                     float(np.mean(pr[name])), float(np.mean(cont[name].all_errors())),
                     f', map mode {float(np.mean(map_cont[name + MAP_SUFFIX].all_errors())):.2f}'
                     ' m' if name + MAP_SUFFIX in map_cont else '')
        except KeyboardInterrupt:
            interrupted = name
            break
    if search is not None and interrupted is None:
        try:
            key, mesh_map, preds = search.name + MAP_SUFFIX, map_building.mesh_map, \
                no_predictions(sequences)
            map_cont[key], map_reinit[key], map_recovery[key] = _filter_runs(
                search, preds, sequences, cfg, sampler, seed, trials,
                snap_steps if key == snap_method else None, progress, mesh_map)
            log.info('%s: map mode continuous %.2f m', search.name,
                     float(np.mean(map_cont[key].all_errors())))
        except KeyboardInterrupt:
            interrupted = search.name
    missing = dict(missing or {})
    if interrupted is not None:
        order = [m.name for m in methods] + ([search.name] if search is not None else [])
        lost = _drop_interrupted(order, interrupted, missing, pr, places, betas, cont, reinit,
                                 recovery, map_cont, map_reinit, map_recovery)
        if search is not None and search.name in lost:
            search = None
        if snap_method not in cont and snap_method not in map_cont:
            # the first preferred method finished (no snapshots were kept for it)
            snap_method = next((m for m in SNAPSHOT_PREFERENCE if m in cont),
                               next(iter([*cont, *map_cont])))
            snap_plan = {}
    cont.update(map_cont)
    reinit.update(map_reinit)
    recovery.update(map_recovery)

    names = [m.name for m in methods if m.name in pr]
    info = {
        'seed': seed,
        'methods': names + ([search.name] if search is not None else []),
        'missing': missing,
        'num_trajectories': len(sequences),
        'steps_per_trajectory': [len(s) for s in sequences],
        'num_queries': int(sum(len(s) for s in sequences)),
        'rate_hz': ev.rate_hz,
        'reinit_every': ev.reinit_every,
        'reinit_scored_steps': sorted({int(k) for r in reinit.values() for st in r.steps
                                       for k in st}),
        'recovery': {'trials': len(trials), 'budget_steps': ev.recovery_budget_steps,
                     'radius_m': ev.recovery_radius_m, 'inject_k': cfg.filter.inject_k},
        'snapshot_method': snap_method,
        'map_likelihood': bool(cfg.filter.map_likelihood),
        'map_inject_storeys': float(cfg.filter.map_inject_storeys),
        'map_storey_weight': float(cfg.filter.map_storey_weight),
        'map_focus_beams': int(cfg.filter.map_focus_beams),
        'map_storey_test_beams': int(cfg.filter.map_storey_test_beams),
        'scancontext_heading': bool(ev.scancontext_heading),
        'elapsed_s': round(time.perf_counter() - t0, 2),
    }
    if interrupted is not None:
        info['interrupted'] = interrupted
    if search is not None and hasattr(search.seeder, 'summary'):
        info['search'] = search.seeder.summary(sequences)
    info.update(meta or {})
    return EvaluationResult(names, list(ev.recall_radii_m), pr, betas, cont, reinit, recovery,
                            query_positions(sequences), sequences, snap_method, snap_plan,
                            info, places, heights, cfg.poses.height_mean_m)


def _filter_runs(method: Method, preds, sequences: list[QuerySequence], cfg: Config, sampler,
                 seed: int, trials, snap_steps, progress: bool, mesh_map):
    """One method in one mode (the paper's filter: ``mesh_map`` None; map mode): its MCL
    Continuous run (keeping the snapshots of ``snap_steps``), its Reinit run and the recovery
    trials with and without injection -> ``(continuous, reinit, {label: recovery})``."""
    cont = run_mode(method, preds, sequences, cfg, sampler, seed, None, snap_steps, progress,
                    mesh_map)
    reinit = run_mode(method, preds, sequences, cfg, sampler, seed, cfg.eval.reinit_every,
                      progress=progress, mesh_map=mesh_map)
    recovery = {label: run_recovery(method, preds, sequences, trials, cfg, sampler, seed, k,
                                    progress, mesh_map)
                for label, k in (('with_injection', cfg.filter.inject_k),
                                 ('without_injection', 0))}
    return cont, reinit, recovery


def _drop_interrupted(order: list[str], interrupted: str, missing: dict[str, str],
                      *tables: dict) -> list[str]:
    """Ctrl-C during method ``interrupted``: remove its partial rows (and the
    ``+map`` ones) and those of the methods after it in ``order`` from ``tables``, name them
    in ``missing``, and return them; re-raise KeyboardInterrupt if no method finished."""
    lost = order[order.index(interrupted):]
    for table in tables:
        for m in lost:
            table.pop(m, None)
            table.pop(m + MAP_SUFFIX, None)
    if not any(tables):
        raise KeyboardInterrupt
    for m in lost:
        missing[m] = (f'interrupted (Ctrl-C) {"while" if m == interrupted else "before"} it '
                      'ran; evaluate it in a second call and join the two with '
                      'results_page --add')
    log.warning('interrupted during %s: keeping the finished %s', interrupted,
                ', '.join(m for m in order if m not in lost))
    return lost


def quick_config(cfg: Config) -> Config:
    """Apply :data:`QUICK_OVERRIDES` to ``cfg`` (in place) and return it."""
    for name, value in QUICK_OVERRIDES.items():
        cfg.set(name, value)
    return cfg


__all__ = ['EvaluationResult', 'Method', 'QUICK_OVERRIDES', 'evaluate', 'quick_config']
