"""What the filter needs from an observation model.

Anything with ``predict(points) -> MoG`` is an observation source: the trained decoder
(``model.ObservationModel``), the diffusion head and the baselines (``baselines``). The filter
itself only reads the MoG (``log_likelihood``, ``means``, ``beta``).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable, TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # model/ is the layer above; only the type is needed here
    from mesh_mcl_ros.model.mog import MoG


@runtime_checkable
class ObservationSource(Protocol):
    """Maps one scan to a Mixture of Gaussians over the sensor position."""

    def predict(self, points: np.ndarray) -> MoG:
        """points: ``(P, 3)`` float32, sensor frame, metres -> MoG in the map frame."""
        ...


def place_estimate(source: object, points: np.ndarray, mog: MoG | None = None) -> np.ndarray:
    """Single position ``(3,)`` (map frame, metres) for place recognition (paper Sec. IV-E).

    A retrieval source (ScanContext++) that offers ``best_position(points)`` gives its most
    similar database pose ("we select the position with the highest similarity score"); any
    other source gives the MoG mean of highest mixture density (``MoG.map_estimate``). ``mog``
    is that source's prediction for ``points`` when the caller already has it.
    """
    best = getattr(source, 'best_position', None)
    if callable(best):
        return np.asarray(best(points), float).reshape(3)
    if mog is None:
        mog = source.predict(points)
    return np.asarray(mog.map_estimate(), float).reshape(3)
