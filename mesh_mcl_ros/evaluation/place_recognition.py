"""Place recognition evaluation (paper Table I).

Each method's single position per query scan (``Method.place_estimate``: the MoG mean with
the highest likelihood, ScanContext++'s best match, one uniform pose for ``random``) against
the ground-truth sensor position.
"""

from __future__ import annotations

import numpy as np

from mesh_mcl_ros.evaluation.methods import Predictions
from mesh_mcl_ros.evaluation.sequences import QuerySequence


def place_errors(preds: Predictions, sequences: list[QuerySequence]) -> np.ndarray:
    """(Q,) Euclidean 3-D error of every query's place estimate, metres, sequences
    concatenated in order."""
    return np.concatenate([np.linalg.norm(p - seq.truth[:, :3], axis=1)
                           for p, seq in zip(preds.places, sequences)])


def query_positions(sequences: list[QuerySequence]) -> np.ndarray:
    """(Q, 3) ground-truth positions of every query, in the order of :func:`place_errors`."""
    return np.concatenate([seq.truth[:, :3] for seq in sequences])
