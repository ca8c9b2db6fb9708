"""Exact DBSCAN on a voxel grid: the labels of ``sklearn.cluster.DBSCAN``, an order faster.

The particle estimate (paper Sec. III-E) clusters N = 1000 positions with eps = 1 m and
min_samples = 100. Once the filter has converged almost every particle is within 1 m of every
other, so any method that lists neighbourhoods (sklearn, KD-tree ball queries) touches ~N^2
pairs (sklearn: ~10 ms on this project's machines). This module gets the same labels without
listing them (~0.5 ms for a converged cloud).

Points are binned into cubic cells of side ``b = eps / (2 sqrt(3))``: any two points in the
same or in adjacent cells (3 x 3 x 3 block) are within eps of each other, and neighbours can
only lie in cells at most 4 cells away (:data:`_REACH_OFFSETS`).

* Core points (>= min_samples neighbours, itself included): a cell whose 3 x 3 x 3 block holds
  >= min_samples points has only core points; one whose reachable cells hold fewer has none
  (bounded first by super-cells, then exactly); only the points left are counted exactly
  (brute force, or a KD-tree returning lengths only).
* Clusters: core cells that are adjacent are connected (vectorised label propagation);
  components that come within reach of each other are joined when a KD-tree finds a pair of
  their core points within eps.
* Numbering and border points follow sklearn exactly: clusters are numbered in the order of
  their lowest-index core point, and a non-core point within eps of core points joins the
  lowest-numbered such cluster (the first whose expansion reaches it in sklearn).

Neighbourhoods use ``distance <= eps``, as in sklearn. Points spread so far that the grid's
integer cell keys would overflow (over ~10^5 km at eps = 1 m), or that the dense super-cell
count table would exceed :data:`_MAX_SUPER_CELLS` (e.g. particles scattered over kilometres),
are handed to sklearn itself (sparse clouds are cheap for it: few neighbours per point).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.distance import cdist
from scipy.spatial import cKDTree

#: Label of points in no cluster (sklearn's convention).
NOISE = -1
#: The cell side eps / (2 sqrt(3)) is shrunk by this factor, so that rounding can never put
#: two points more than eps apart into adjacent cells.
_CELL_SHRINK = 1.0 - 1e-9
#: Neighbours lie at most this many cells away (per axis) ...
_REACH = 4
#: Most cells a grid may span (its integer keys must not overflow int64).
_MAX_KEYS = 2.0 ** 62
#: Most super-cells (of 2 R + 1 cells a side) the dense count table of
#: :meth:`_Grid.super_block_counts` may hold (int64: 32 MB); past it sklearn clusters instead.
#: At eps = 1 m that is a padded extent of ~2.9e9 cells, e.g. 1.4 km x 1.4 km x 3 m.
_MAX_SUPER_CELLS = 4_000_000
#: Cell look-ups use a key -> cell table initialised to "empty" when the padded grid has at
#: most this many cells per point, an uninitialised one with a key check up to this many
#: cells in all, and binary search over the sorted keys beyond.
_DENSE_MAX_RATIO = 256
_DENSE_MAX_CELLS = 4_000_000
#: With at most this many touching-cell components, component pairs are pre-selected by their
#: bounding boxes (else by gathering the cells within reach).
_BBOX_MAX_COMPONENTS = 16
#: Below this many (cell, offset) look-ups the reachable-cell counts are gathered directly,
#: without the super-cell bound first.
_DIRECT_GATHER = 100_000
#: Exact ball counts by brute force up to this many point pairs (else a KD-tree).
_BRUTE_FORCE_PAIRS = 200_000
#: Exact reachable-cell counts are gathered for at most this many (cell, offset) pairs; past
#: it the undecided points go straight to the KD-tree.
_MAX_GATHER = 2_000_000


def _offsets() -> tuple[np.ndarray, np.ndarray]:
    r = np.arange(-_REACH, _REACH + 1)
    off = np.stack(np.meshgrid(r, r, r, indexing='ij'), axis=-1).reshape(-1, 3)
    adjacent = np.abs(off).max(axis=1) <= 1
    # ... and only where the nearest points of the two cells are within eps = 2 sqrt(3) b
    reach = (np.maximum(np.abs(off) - 1, 0) ** 2).sum(axis=1) <= 12
    return off[adjacent], off[reach & ~adjacent]


#: The 27 offsets of the 3 x 3 x 3 block (all pairs within eps) and the 466 further offsets
#: whose cells can hold neighbours.
_ADJ_OFFSETS, _REACH_OFFSETS = _offsets()


def dbscan(points: np.ndarray, eps: float, min_samples: int) -> np.ndarray:
    """Cluster labels of ``points`` ``(N, D)`` (D <= 3, metres): ``(N,)`` int64, 0..C-1 or
    :data:`NOISE`; identical to ``sklearn.cluster.DBSCAN(eps, min_samples=min_samples)``."""
    x = np.asarray(points, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] > 3:
        raise ValueError(f'dbscan needs (N, D<=3) points, got shape {x.shape}')
    if not eps > 0:
        raise ValueError(f'dbscan needs eps > 0, got {eps}')
    labels = np.full(len(x), NOISE, np.int64)
    if len(x) == 0:
        return labels
    if x.shape[1] < 3:
        x = np.pad(x, ((0, 0), (0, 3 - x.shape[1])))
    side = eps / (2.0 * np.sqrt(3.0)) * _CELL_SHRINK
    span = np.ptp(x, axis=0) / side + 2 * _REACH + 2          # padded cells per axis
    if np.prod(span) > _MAX_KEYS or np.prod(span / (2 * _REACH + 1) + 2) > _MAX_SUPER_CELLS:
        from sklearn.cluster import DBSCAN

        return DBSCAN(eps=eps, min_samples=min_samples).fit(x).labels_.astype(np.int64)
    grid = _Grid(x, side)
    core = _core_mask(grid, x, eps, min_samples)
    if not core.any():
        return labels
    cell_label = _cluster_cells(grid, x, core, eps)
    labels[core] = cell_label[grid.cell_of[core]]
    _label_border_points(x, core, labels, eps)
    return labels


class _Grid:
    """Points binned into cubic cells of side ``side``; cells are sorted integer keys."""

    def __init__(self, x: np.ndarray, side: float) -> None:
        self.ijk = np.floor((x - x.min(axis=0)) / side).astype(np.int64) + _REACH
        self.dims = self.ijk.max(axis=0) + _REACH + 1
        self.strides = np.array([self.dims[1] * self.dims[2], self.dims[2], 1], np.int64)
        self.keys, self.cell_of, self.counts = np.unique(
            self.ijk @ self.strides, return_inverse=True, return_counts=True)
        self.cell_of = self.cell_of.reshape(-1)
        size = int(np.prod(self.dims))
        self.table, self.checked = None, False
        if size <= _DENSE_MAX_RATIO * len(x):
            self.table = np.full(size, -1, np.int32)
        elif size <= _DENSE_MAX_CELLS:
            # a mostly empty grid: leave the table uninitialised (no memset) and accept a
            # look-up only where the cell it names has the key asked for
            self.table, self.checked = np.empty(size, np.int32), True
        if self.table is not None:
            self.table[self.keys] = np.arange(len(self.keys))

    def neighbours(self, cells: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """``(len(cells), len(offsets))`` index of the cell at each offset, -1 where empty."""
        nk = self.keys[cells][:, None] + (offsets @ self.strides)[None, :]
        if self.table is not None and not self.checked:
            return self.table[nk]
        if self.table is not None:
            idx = np.clip(self.table[nk], 0, len(self.keys) - 1)
        else:
            idx = np.minimum(np.searchsorted(self.keys, nk), len(self.keys) - 1)
        return np.where(self.keys[idx] == nk, idx, -1)

    def block_counts(self, cells: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """``(len(cells),)`` number of points in the cells at ``offsets`` around each cell."""
        nb = self.neighbours(cells, offsets)
        return np.where(nb >= 0, self.counts[np.maximum(nb, 0)], 0).sum(axis=1)

    def super_block_counts(self, cells: np.ndarray) -> np.ndarray:
        """Upper bound ``(len(cells),)`` of the points within reach of each cell, from
        super-cells of ``2 R + 1`` cells a side (the reach overlaps at most 2 per axis)."""
        w = 2 * _REACH + 1
        cell_ijk = np.stack(np.unravel_index(self.keys[cells], tuple(self.dims)), axis=1)
        sdims = tuple(self.dims // w + 2)
        scounts = np.bincount(np.ravel_multi_index((self.ijk // w).T, sdims),
                              minlength=int(np.prod(sdims)))
        lo, hi = (cell_ijk - _REACH) // w, (cell_ijk + _REACH) // w
        total = np.zeros(len(cells), np.int64)
        for corner in np.ndindex(2, 2, 2):
            pick = np.array(corner, bool)
            valid = np.all(~pick | (hi != lo), axis=1)   # a repeated super-cell: count once
            total += np.where(valid, scounts[np.ravel_multi_index(np.where(pick, hi, lo).T,
                                                                  sdims)], 0)
        return total


def _core_mask(grid: _Grid, x: np.ndarray, eps: float, min_samples: int) -> np.ndarray:
    """``(N,)`` bool: at least min_samples points (itself included) within eps."""
    cells = np.arange(len(grid.keys))
    if len(cells) * len(_REACH_OFFSETS) > _DIRECT_GATHER:
        cells = cells[grid.super_block_counts(cells) >= min_samples]
    sure = np.zeros(len(grid.keys), bool)
    sure[cells] = grid.block_counts(cells, _ADJ_OFFSETS) >= min_samples
    cells = cells[~sure[cells]]
    if 0 < len(cells) and len(cells) * len(_REACH_OFFSETS) <= _MAX_GATHER:
        reach = grid.block_counts(cells, _ADJ_OFFSETS) \
            + grid.block_counts(cells, _REACH_OFFSETS)
        cells = cells[reach >= min_samples]
    core = sure[grid.cell_of]
    if len(cells):
        undecided = np.zeros(len(grid.keys), bool)
        undecided[cells] = True
        idx = np.flatnonzero(undecided[grid.cell_of])
        core[idx] = _ball_counts(grid, x, cells, idx, eps) >= min_samples
    return core


def _ball_counts(grid: _Grid, x: np.ndarray, cells: np.ndarray, idx: np.ndarray,
                 eps: float) -> np.ndarray:
    """Exact ``(len(idx),)`` number of points within eps of the points ``idx`` (which lie in
    ``cells``), counted among the points of the cells within reach only."""
    if len(idx) * len(x) <= _BRUTE_FORCE_PAIRS:
        return (cdist(x[idx], x, 'sqeuclidean') <= eps * eps).sum(axis=1)
    near = np.zeros(len(grid.keys), bool)
    for offsets in (_ADJ_OFFSETS, _REACH_OFFSETS):
        nb = grid.neighbours(cells, offsets)
        near[nb[nb >= 0]] = True
    others = x[near[grid.cell_of]]
    if len(idx) * len(others) <= _BRUTE_FORCE_PAIRS:
        return (cdist(x[idx], others, 'sqeuclidean') <= eps * eps).sum(axis=1)
    return np.asarray(cKDTree(others).query_ball_point(x[idx], eps, return_length=True))


def _cluster_cells(grid: _Grid, x: np.ndarray, core: np.ndarray, eps: float) -> np.ndarray:
    """``(M,)`` cluster number of every cell holding core points (sklearn's numbering), -1
    elsewhere."""
    m = len(grid.keys)
    cells = np.unique(grid.cell_of[core])
    is_core_cell = np.zeros(m, bool)
    is_core_cell[cells] = True
    comp = _adjacent_components(grid, cells, is_core_cell)
    comp = _join_components_within_reach(grid, x, core, cells, is_core_cell, comp, eps)
    # a cluster's number: rank of its lowest core-point index (core points in index order:
    # the first occurrence of each component)
    core_comp = comp[grid.cell_of[np.flatnonzero(core)]]
    used, first = np.unique(core_comp, return_index=True)
    rank = np.full(int(comp.max()) + 1, NOISE, np.int64)
    rank[used[np.argsort(first)]] = np.arange(len(used))
    cell_label = np.full(m, NOISE, np.int64)
    cell_label[cells] = rank[comp[cells]]
    return cell_label


def _adjacent_components(grid: _Grid, cells: np.ndarray, is_core_cell: np.ndarray
                         ) -> np.ndarray:
    """``(M,)`` component id of every cell: core cells that touch (3 x 3 x 3 block) get the
    lowest index among their component's cells, every other cell its own index.

    Minimum-label propagation over the touching core cells with pointer jumping (a few
    vectorised rounds; no graph object)."""
    m = len(grid.keys)
    local = np.full(m, -1, np.int64)
    local[cells] = np.arange(len(cells))
    nb = grid.neighbours(cells, _ADJ_OFFSETS)
    nb = np.where(nb >= 0, local[np.maximum(nb, 0)], -1)    # -1: empty or not core
    nb = np.where(nb >= 0, nb, np.arange(len(cells))[:, None])
    lab = np.arange(len(cells))
    while True:
        new = lab[nb].min(axis=1)
        new = new[new]
        if np.array_equal(new, lab):
            break
        lab = new
    comp = np.arange(m)
    comp[cells] = cells[lab]
    return comp


def _join_components_within_reach(grid: _Grid, x: np.ndarray, core: np.ndarray,
                                  cells: np.ndarray, is_core_cell: np.ndarray,
                                  comp: np.ndarray, eps: float) -> np.ndarray:
    """Merge components ``comp`` (per cell) that have core points within eps of each other."""
    used = np.unique(comp[cells])
    if len(used) == 1:
        return comp
    core_comp = np.where(core, comp[grid.cell_of], -1)
    if len(used) <= _BBOX_MAX_COMPONENTS:
        # few components: only those whose core bounding boxes come within eps can touch
        lo = np.array([x[core_comp == c].min(axis=0) for c in used])
        hi = np.array([x[core_comp == c].max(axis=0) for c in used])
        gap = np.maximum(lo[:, None, :] - hi[None, :, :], lo[None, :, :] - hi[:, None, :])
        near = np.all(gap <= eps, axis=2) & (used[:, None] < used[None, :])
        a, b = np.nonzero(near)
        pairs = np.stack([used[a], used[b]], axis=1)
    else:
        nb = grid.neighbours(cells, _REACH_OFFSETS)
        ci = np.broadcast_to(comp[cells][:, None], nb.shape)
        cj = comp[np.maximum(nb, 0)]
        keep = (nb >= 0) & is_core_cell[np.maximum(nb, 0)] & (ci < cj)
        pairs = np.unique(np.stack([ci[keep], cj[keep]], axis=1), axis=0)
    if len(pairs) == 0:
        return comp
    parent = np.arange(comp.max() + 1)

    def find(c: int) -> int:
        while parent[c] != c:
            parent[c] = parent[parent[c]]
            c = parent[c]
        return int(c)

    trees: dict[int, tuple[np.ndarray, cKDTree]] = {}
    for a, b in pairs.tolist():
        ra, rb = find(a), find(b)
        if ra == rb:
            continue
        if b not in trees:
            trees[b] = (x[core_comp == b], cKDTree(x[core_comp == b]))
        if np.any(_within(x[core_comp == a], *trees[b], eps)):
            parent[max(ra, rb)] = min(ra, rb)
    roots = np.arange(len(parent))
    roots[used] = [find(int(c)) for c in used]
    return roots[comp]


def _label_border_points(x: np.ndarray, core: np.ndarray, labels: np.ndarray,
                         eps: float) -> None:
    """Give each non-core point within eps of a core point the lowest such cluster number."""
    todo = np.flatnonzero(~core)
    for c in range(int(labels.max()) + 1):
        if len(todo) == 0:
            return
        members = x[core & (labels == c)]
        if len(todo) * len(members) <= _BRUTE_FORCE_PAIRS:
            hit = np.any(cdist(x[todo], members, 'sqeuclidean') <= eps * eps, axis=1)
        else:
            hit = _within(x[todo], members, cKDTree(members), eps)
        labels[todo[hit]] = c
        todo = todo[~hit]


def _within(points: np.ndarray, others: np.ndarray, tree: cKDTree, eps: float) -> np.ndarray:
    """``(len(points),)`` bool: some point of ``others`` (indexed by ``tree``) lies within eps.

    The nearest neighbour comes from the KD-tree; the test itself compares the squared distance
    with eps^2, as sklearn does (a square root can round a pair just beyond eps onto eps)."""
    _, idx = tree.query(points, k=1, distance_upper_bound=eps * (1.0 + 1e-9))
    found = idx < len(others)
    d2 = np.full(len(points), np.inf)
    d2[found] = ((points[found] - others[idx[found]]) ** 2).sum(axis=1)
    return d2 <= eps * eps
