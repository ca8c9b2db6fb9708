"""Methods under evaluation and their cached predictions.

A method is an :class:`~mesh_mcl_ros.filter.ObservationSource` (anything with
``predict(points) -> MoG``) plus the rule the filter applies to its output. The observation of
a scan does not depend on the filter, so each method's MoG is computed once per query scan and
reused by place recognition, both MCL modes and the recovery experiment.
"""

from __future__ import annotations

from dataclasses import dataclass
import logging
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
}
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
