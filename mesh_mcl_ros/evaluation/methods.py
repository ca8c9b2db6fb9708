"""Methods under evaluation and their cached predictions.

A method is an :class:`~mesh_mcl_ros.filter.ObservationSource` (anything with
``predict(points) -> MoG``) plus the rule the filter applies to its output. The observation of
a scan does not depend on the filter, so each method's MoG is computed once per query scan and
reused by place recognition, both MCL modes and the recovery experiment.
"""

from __future__ import annotations

from dataclasses import dataclass
import hashlib
import logging
import time
from typing import Any, Mapping

import numpy as np
from tqdm import tqdm

from mesh_mcl_ros.evaluation.sequences import QuerySequence

log = logging.getLogger(__name__)

#: The paper's methods, in the order of its tables (Table I has ``random`` first).
METHOD_ORDER = ('random', 'scancontext', 'diffusion', 'decoder', 'decoder_conf')
#: Table labels of the paper's rows.
METHOD_LABELS = {
    'random': 'Random',
    'scancontext': 'ScanContext++',
    'diffusion': 'Diffusion',
    'decoder': 'Transformer Decoder',
    'decoder_conf': 'Transformer Decoder w/ Confidence Pred.',
    'locate': 'Single-scan search, no model',
}
#: The model-free method beyond the paper (``mesh-mcl evaluate --locate``): every
#: (re-)initialisation of the filter seeded by the whole-floor search of that step's scan
#: (``mesh_mcl_ros.locate``), weighed by the map likelihood alone -- what the localizer does
#: without a ``node.model_file``. It has no MoG, so it has map-mode rows only.
SEARCH_METHOD = 'locate'
#: Methods whose filter uses kappa = kappa_s2r * beta (paper Sec. III-E); all others use
#: kappa = kappa_s2r.
CONFIDENCE_METHODS = frozenset({'decoder_conf'})
#: Scans per ``predict_batch`` call of batch-capable sources.
PREDICT_BATCH = 16


@dataclass
class Method:
    """``name`` (a results key), ``source`` (``predict(points (P, 3) float32) -> MoG``),
    ``use_confidence`` (filter kappa scaled by the MoG's beta) and ``seeder`` (None, or
    ``seeder(points) -> (poses (H, 7), weights (H,))``: every (re-)initialisation of the
    filter starts from these hypotheses of the scan, ``ParticleFilter.seed``, instead of
    the uniform prior -- a single-scan search, ``locate.seed_poses``)."""

    name: str
    source: Any
    use_confidence: bool = False
    seeder: Any = None

    def place_estimate(self, points: np.ndarray, mog) -> np.ndarray:
        """Single position (3,) for place recognition (``filter.place_estimate``: the MoG
        mean of highest density, or a retrieval source's ``best_position``)."""
        from mesh_mcl_ros.filter import place_estimate

        return place_estimate(self.source, points, mog)


class SearchSeeder:
    """The ``seeder`` of :data:`SEARCH_METHOD`: ``locate.locate`` of a scan in the map (every
    standable floor cell, no model; search seed ``seed``), its registered hypotheses as the
    filter's start (``locate.seed_poses``). Each distinct scan is searched once (Continuous,
    Reinit and the recovery runs start on the same scans); a failed search returns None.

    ``found`` keeps, per searched scan (its bytes' sha1), the best hypothesis' pose (7,), or
    None when the search failed; ``seconds`` the search times."""

    def __init__(self, mesh_map, cfg, seed: int = 0) -> None:
        self.mesh_map, self.cfg, self.seed = mesh_map, cfg, int(seed)
        self.found: dict[str, np.ndarray | None] = {}
        self.seeds: dict[str, tuple[np.ndarray, np.ndarray] | None] = {}
        self.seconds: list[float] = []

    @staticmethod
    def key(points: np.ndarray) -> str:
        """The cache key of a scan (sha1 of its float32 bytes)."""
        return hashlib.sha1(np.ascontiguousarray(points, np.float32).tobytes()).hexdigest()

    def __call__(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """``(poses (H, 7), weights (H,))`` to seed from, or None when the search failed."""
        from mesh_mcl_ros.errors import InputError
        from mesh_mcl_ros.locate import locate, seed_poses

        key = self.key(points)
        if key not in self.seeds:
            t0 = time.perf_counter()
            try:
                result = locate(points, self.mesh_map, self.cfg, seed=self.seed)
                self.seeds[key] = seed_poses(result, self.cfg)
                self.found[key] = np.asarray(result.best.pose, float)
            except InputError as exc:
                log.warning('single-scan search failed: %s', exc)
                self.seeds[key], self.found[key] = None, None
            self.seconds.append(time.perf_counter() - t0)
        return self.seeds[key]

    def summary(self, sequences: list[QuerySequence], radii_m=(0.25, 1.0)) -> dict[str, Any]:
        """``{'searches', 'failures', 'median_s', 'total_s', 'within_<r>m'}``: how many scans
        were searched, how long a search took, and the share of searched scans whose best
        hypothesis is within each radius of the truth (a failed search counts as outside):
        the search's own place recognition on the scans it was asked about."""
        errors, seen = [], set()
        for seq in sequences:
            for t in range(len(seq)):
                key = self.key(seq.scans[t])
                if key in self.found and key not in seen:
                    seen.add(key)
                    pose = self.found[key]
                    errors.append(np.inf if pose is None else
                                  float(np.linalg.norm(pose[:3] - seq.truth[t, :3])))
        e = np.asarray(errors, float)
        out: dict[str, Any] = {
            'searches': len(self.seconds),
            'failures': int(sum(v is None for v in self.seeds.values())),
            'median_s': float(np.median(self.seconds)) if self.seconds else None,
            'total_s': float(np.sum(self.seconds)),
        }
        for r in radii_m:
            out[f'within_{r:g}m'] = float(np.mean(e < r)) if len(e) else None
        return out


def search_method(mesh_map, cfg, seed: int = 0) -> Method:
    """The :data:`SEARCH_METHOD` method: no source, a :class:`SearchSeeder`."""
    return Method(SEARCH_METHOD, None, False, SearchSeeder(mesh_map, cfg, seed))


def no_predictions(sequences: list[QuerySequence]) -> Predictions:
    """Predictions of a method without an observation source: no MoG for any scan (the
    filter weighs by the map likelihood alone), no place-recognition position."""
    return Predictions([[None] * len(s) for s in sequences],
                       [np.full((len(s), 3), np.nan) for s in sequences])


def make_methods(sources: Mapping[str, Any]) -> list[Method]:
    """Methods from ``{name: source}``, the paper's names in table order first."""
    names = sorted(sources, key=lambda n: (METHOD_ORDER.index(n) if n in METHOD_ORDER
                                           else len(METHOD_ORDER), n))
    return [Method(n, sources[n], n in CONFIDENCE_METHODS) for n in names]


@dataclass
class Predictions:
    """One method's outputs on every query: ``mogs[s][t]`` (MoG of scan t of sequence s) and
    ``places[s]`` (T, 3) place-recognition positions, map frame, metres."""

    mogs: list[list[Any]]
    places: list[np.ndarray]

    def betas(self) -> np.ndarray:
        """(Q,) beta of every query, sequences concatenated (1.0 where a MoG has none)."""
        return np.array([float(getattr(m, 'beta', 1.0)) for seq in self.mogs for m in seq])


def predict_all(method: Method, sequences: list[QuerySequence],
                progress: bool = True) -> Predictions:
    """Run the source once per query scan (the cache every experiment reads).

    A source with ``predict_batch(clouds) -> list[MoG]`` (``model.ObservationModel``) gets
    :data:`PREDICT_BATCH` scans per call; others get ``predict(points)`` per scan.
    """
    batched = getattr(method.source, 'predict_batch', None)
    mogs, places = [], []
    total = sum(len(s) for s in sequences)
    with tqdm(total=total, desc=f'predict {method.name}', unit='scan',
              disable=not progress) as bar:
        for seq in sequences:
            seq_mogs: list[Any] = []
            seq_places = np.empty((len(seq), 3))
            for start in range(0, len(seq), PREDICT_BATCH):
                chunk = seq.scans[start:start + PREDICT_BATCH]
                if callable(batched):
                    seq_mogs.extend(batched(chunk))
                    for i, points in enumerate(chunk):
                        seq_places[start + i] = method.place_estimate(points,
                                                                      seq_mogs[start + i])
                else:
                    for i, points in enumerate(chunk):  # retrieval sources cache one query
                        seq_mogs.append(method.source.predict(points))
                        seq_places[start + i] = method.place_estimate(points, seq_mogs[-1])
                bar.update(len(chunk))
            mogs.append(seq_mogs)
            places.append(seq_places)
    return Predictions(mogs, places)
