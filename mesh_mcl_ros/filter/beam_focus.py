"""Beams that tell the filter's hypotheses apart (beyond the paper; ``filter.map_focus_*``).

On self-similar floors the cloud splits into a few modes -- the same x, y on two or three
storeys, or two rooms of the same plan -- whose scans agree in almost every beam: in the
stairwell, two storeys differ in 2-3 % of the rays (the landing, the top floor's ceiling,
a door). A random subset of ``filter.map_beams`` beams then holds one or two that separate
them, and the map likelihood's per-step evidence for the right mode is a fraction of a nat:
the filter sat up to 60 steps on a wrong storey (docs/results, ``walk_errors.png``).

The focus pass spends ``filter.map_focus_beams`` more beams where the modes disagree, in
the spirit of the active sensing of Fox, Burgard and Thrun (*Active Markov localization*,
1998) but passive -- it chooses which of the measured beams to read, not where to look:

1. the modes, by what the map says: the particle best weighted by its prior weight times the
   random beams' likelihood (the MoG left out: it is the evidence in doubt), then
   the next best at least ``filter.map_focus_sep_m`` from every mode taken, up to
   ``filter.map_focus_modes`` (:func:`distinct_modes`);
2. ``filter.map_focus_candidates`` beams of the scan (not among the random ones; the
   default 2048 is every beam of a preprocessed scan) are cast from every mode (some 16,000
   rays, against the 64,000 of the main pass);
3. a candidate separates two modes when their map ranges along it differ by more than
   ``filter.map_focus_min_sigmas`` x sigma(r); each pair counts by the product of its
   modes' weights, so the pairs the random beams left in doubt count most (two storeys at
   the same x, y: a fraction of a nat apart), pairs already told apart hardly (two x, y a
   metre apart: several nats); the beams with the highest sum are read (ties broken at
   random), and they score every particle with the same beam model.

The choice depends on the mesh's ranges at the modes only, never on the measured range of
a chosen beam, and the chosen beams are not among the random ones: each measurement still
counts once, so the sum stays a (tempered) likelihood of the beams read.

What it does, measured (docs/studies/beam_focus, evaluation seed 2, light as-built unless
said): per scan it works -- in the stairwell, for 100-particle clouds at the true x, y on
each storey, the true storey's lead grows from a median 0.03 to 0.75 nat and the wrong
storey wins 19 % of the scans instead of 45 %; in a filter whose MoG knows x, y but not the
storey (the stairwell model's failure, as an oracle) map-mode Continuous Recall@1 m rises
from 0.73 to 0.85 (5 filter seeds). With the shipped apartment model it costs: 0.90 -> 0.81
(3 seeds), while with the as-built identical to the map it is neutral (0.93 -> 0.93): the
beams that set two storeys apart are the partition walls and panels the as-built edits
remove and add, and reading 64 of them amplifies the edit. It is therefore off by default,
for buildings whose mesh is trusted where the storeys differ. Cost: a map-mode step 23 ->
76 ms (``mesh-mcl bench --only filter``, site world, 1000 particles, 2 AVX2 cores).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def distinct_modes(positions: np.ndarray, log_w: np.ndarray, count: int,
                   sep_m: float) -> np.ndarray:
    """Indices (<= ``count``) of the best-weighted particles at least ``sep_m`` apart.

    Greedy over ``log_w`` from the best: a particle is taken when it lies ``sep_m`` or more
    from every one taken before (positions ``(N, 3)`` in metres)."""
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    order = np.argsort(-np.asarray(log_w, dtype=np.float64), kind='stable')
    taken: list[int] = []
    for i in order:
        if len(taken) >= count:
            break
        if not np.isfinite(log_w[i]):
            break
        if not taken or np.min(np.linalg.norm(pos[taken] - pos[i], axis=1)) >= sep_m:
            taken.append(int(i))
    return np.asarray(taken, dtype=np.int64)


def separating_beams(mesh_map, modes: np.ndarray, dirs: np.ndarray, sigma: np.ndarray,
                     max_range_m: float, min_sigmas: float, count: int,
                     rng: np.random.Generator, log_w: np.ndarray | None = None) -> np.ndarray:
    """Indices (<= ``count``) of the candidate beams that separate the most mode pairs,
    each pair counted by the product of its modes' weights ``softmax(log_w)`` (None: all
    equal) -- the pairs the evidence so far leaves in doubt count most.

    Args:
        mesh_map: the map (``cast_fans``).
        modes: ``(R, 7)`` poses (map frame), R >= 2.
        dirs: ``(C, 3)`` unit beam directions, sensor frame.
        sigma: ``(C,)`` range sigma of each beam, metres.
        max_range_m: map ranges are clipped here (a miss reads as the maximum range).
        min_sigmas: two modes are told apart by a beam when their ranges differ by more.
        count: how many beams to return.
        rng: breaks ties.
        log_w: ``(R,)`` log weights of the modes.

    Candidates that separate no pair are never returned (fewer than ``count`` then)."""
    modes = np.asarray(modes, dtype=np.float64)
    rot = Rotation.from_quat(modes[:, 3:]).as_matrix()                      # (R, 3, 3)
    expected = mesh_map.cast_fans(modes[:, :3], dirs @ rot.transpose(0, 2, 1))
    expected = np.minimum(expected, max_range_m)                            # (R, C)
    diff = np.abs(expected[:, None, :] - expected[None, :, :])              # (R, R, C)
    p = np.ones(len(modes)) if log_w is None \
        else np.exp(np.asarray(log_w, float) - np.max(log_w))
    p = p / p.sum()
    upper = np.triu(np.ones((len(modes), len(modes)), bool), k=1)
    pair_w = np.outer(p, p)[upper]                                          # (pairs,)
    score = pair_w @ (diff[upper] > min_sigmas * sigma[None, :])           # (C,)
    best = np.lexsort((rng.random(len(score)), -score))[:count]             # random ties
    return best[score[best] > 0]
