"""Farthest point sampling and ball query for the PointNet++ set abstraction layers.

Grouping indices carry no gradient, so they are computed outside autograd. Two
implementations give the same indices:

* a fast one for training workers and inference (:func:`group_cloud`, :func:`group_batch`):
  Open3D's compiled farthest point sampling (``PointCloud.farthest_point_down_sample``, which
  returns points, not indices) and one ``scipy.spatial.cKDTree`` query per level, whose nearest
  neighbour (distance 0) recovers the sampled point's index and whose ``k`` nearest within the
  radius are the ball;
* a pure-torch one (:func:`fps_torch`, :func:`ball_query_torch`, :func:`group_torch`),
  TorchScript-compatible, used by the exported module's ``forward(points)`` so that the file
  works on its own (slower).

Conventions (PointNet++ leaves the details to the implementation):

* FPS starts from index 0 (:data:`FPS_START`), as the reference CUDA kernel does; the random
  downsampling of every scan to 4096 points already randomises the start. Ties go to the lowest
  index; distances are computed in float64 in both implementations. The sampled indices are
  returned in ascending order (Open3D returns the sampled points in their original order);
  the next level's FPS therefore again starts from the same point, and the set abstraction is
  invariant to the order of its centroids.
* Ball query takes the ``nsample`` **nearest** points within the radius (not the first ones
  in index order as the reference kernel does: the result no longer depends on the point
  order), sorted by distance; when fewer exist, the remaining slots repeat the nearest one,
  which is the centroid itself (PointNet++ pads with the first found).
* Clouds with duplicated points (scans resampled with replacement) may yield a duplicate's
  index instead of the original's; the coordinates, hence the network output, are identical.
* A cloud with fewer distinct points than centroids (a sparse scan: a closet, a sensor
  facing a wall, heavy dropout) still gives exactly ``S_l`` centroids: Open3D's sampling stops
  at the distinct points, and the sampled ones are repeated in turn (:func:`_pad`) -- repeated
  centroids are harmless to the max-pooling set abstraction.

Index tensors per level ``l`` (0-based) refer to the points of the previous level:
``fps[l]`` is ``(B, S_l)`` int64 and ``ball[l]`` is ``(B, S_l, k_l)`` int64; level 0 indexes
the input cloud ``(B, N, 3)``, level ``l`` indexes ``points_l = points_{l-1}[fps[l-1]]``.
"""

from __future__ import annotations

from typing import List, Sequence, Tuple

import numpy as np
from scipy.spatial import cKDTree
import torch

from mesh_mcl_ros.errors import InputError

#: Index of the first farthest-point sample.
FPS_START = 0
#: Threads for the cKDTree ball query: one is faster than ``workers=-1`` for 2048 queries on the
#: 2-core machines this runs on (2.5 ms vs 3.5 ms measured), and training runs one grouping per
#: data-worker process anyway.
KDTREE_WORKERS = 1


# --------------------------------------------------------------------------- numpy / scipy
def _pad(idx: np.ndarray, n: int) -> np.ndarray:
    """``idx`` repeated in turn to exactly ``n`` entries (fewer distinct points than
    centroids)."""
    return idx if len(idx) >= n else np.resize(idx, n)


def fps_numpy(points: np.ndarray, num_samples: int, start: int = FPS_START) -> np.ndarray:
    """Farthest point sampling of ``(N, 3)`` points -> ``(num_samples,)`` int64 indices,
    ascending. Compiled (Open3D), starting at index ``start``.
    """
    import open3d as o3d  # lazy: only the fast grouping path needs it

    pts = np.ascontiguousarray(points, dtype=np.float64)
    if num_samples > len(pts):
        raise InputError(f'cannot sample {num_samples} points from a cloud of {len(pts)}; '
                         'lower model.sa_npoints or raise the number of input points')
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    sampled = np.asarray(cloud.farthest_point_down_sample(num_samples, start).points)
    _, idx = cKDTree(pts).query(sampled, k=1)
    return np.sort(_pad(idx.astype(np.int64), num_samples))


def group_cloud(points: np.ndarray, npoints: Sequence[int], radii: Sequence[float],
                nsamples: Sequence[int]) -> Tuple[List[np.ndarray], List[np.ndarray]]:
    """All set-abstraction indices of one ``(N, 3)`` cloud (metres).

    Returns ``(fps, ball)``: lists with one entry per level, ``(S_l,)`` and ``(S_l, k_l)``
    int64 arrays (module docstring).
    """
    import open3d as o3d

    pts = np.ascontiguousarray(points, dtype=np.float64)
    fps_out: List[np.ndarray] = []
    ball_out: List[np.ndarray] = []
    for s, r, k in zip(npoints, radii, nsamples):
        if s > len(pts):
            raise InputError(f'cannot sample {s} centroids from {len(pts)} points; lower '
                             'model.sa_npoints or raise the number of input points')
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        centroids = np.asarray(cloud.farthest_point_down_sample(int(s), FPS_START).points)
        if len(centroids) < s:   # fewer distinct points than centroids
            centroids = centroids[_pad(np.arange(len(centroids)), int(s))]
        tree = cKDTree(pts)
        kk = min(int(k), len(pts))
        _, idx = tree.query(centroids, k=kk, distance_upper_bound=float(r),
                            workers=KDTREE_WORKERS)
        idx = idx.reshape(len(centroids), kk)
        order = np.argsort(idx[:, 0], kind='stable')
        idx = idx[order]
        first = idx[:, :1]
        idx = np.where(idx >= len(pts), first, idx)
        if kk < k:
            idx = np.concatenate([idx, np.repeat(first, k - kk, axis=1)], axis=1)
        fps_out.append(first[:, 0].astype(np.int64))
        ball_out.append(idx.astype(np.int64))
        pts = pts[first[:, 0]]
    return fps_out, ball_out


def group_batch(points: np.ndarray, npoints: Sequence[int], radii: Sequence[float],
                nsamples: Sequence[int]) -> Tuple[List[np.ndarray], List[np.ndarray]]:
    """:func:`group_cloud` for a ``(B, N, 3)`` batch -> lists of ``(B, S_l)`` and
    ``(B, S_l, k_l)`` arrays."""
    per = [group_cloud(p, npoints, radii, nsamples) for p in points]
    fps = [np.stack([f[0][lvl] for f in per]) for lvl in range(len(npoints))]
    ball = [np.stack([f[1][lvl] for f in per]) for lvl in range(len(npoints))]
    return fps, ball


# --------------------------------------------------------------------------- pure torch
def fps_torch(points: torch.Tensor, num_samples: int, start: int = FPS_START) -> torch.Tensor:
    """Farthest point sampling of ``(B, N, 3)`` points -> ``(B, num_samples)`` int64, ascending.

    TorchScript-compatible; float64 distances, starting at index ``start``, ties to the
    lowest index (``argmax``) -- the same indices as :func:`fps_numpy`.
    """
    pts = points.to(torch.float64)
    b, n = pts.shape[0], pts.shape[1]
    out = torch.zeros((b, num_samples), dtype=torch.long, device=points.device)
    dist = torch.full((b, n), float('inf'), dtype=torch.float64, device=points.device)
    rows = torch.arange(b, device=points.device)
    cur = torch.full((b,), start, dtype=torch.long, device=points.device)
    for i in range(num_samples):
        out[:, i] = cur
        c = pts[rows, cur].unsqueeze(1)
        d = ((pts - c) ** 2).sum(-1)
        dist = torch.minimum(dist, d)
        cur = torch.argmax(dist, dim=1)
    return torch.sort(out, dim=1)[0]


def ball_query_torch(points: torch.Tensor, centroids: torch.Tensor, radius: float,
                     nsample: int) -> torch.Tensor:
    """The ``nsample`` nearest of ``(B, N, 3)`` points within ``radius`` (metres) of each of
    ``(B, S, 3)`` centroids -> ``(B, S, nsample)`` int64, padded with the nearest.

    TorchScript-compatible; float64 distances (the same sets as the cKDTree query).
    """
    p = points.to(torch.float64)
    c = centroids.to(torch.float64)
    d2 = (c * c).sum(-1).unsqueeze(-1) + (p * p).sum(-1).unsqueeze(-2) \
        - 2.0 * torch.matmul(c, p.transpose(1, 2))
    k = min(nsample, p.shape[1])
    vals, idx = torch.topk(d2, k, dim=-1, largest=False, sorted=True)
    first = idx[:, :, :1]
    idx = torch.where(vals > radius * radius, first.expand_as(idx), idx)
    if k < nsample:
        idx = torch.cat([idx, first.expand(-1, -1, nsample - k)], dim=-1)
    return idx


def gather_points(points: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``points (B, N, C)`` indexed by ``idx (B, ...)`` -> ``(B, ..., C)``.

    One ``index_select`` on the flattened ``(B * N, C)`` rows (forward + backward 3x faster on
    CPU than ``gather`` with an expanded index).
    """
    b, n, c = points.shape[0], points.shape[1], points.shape[2]
    offset = torch.arange(b, device=idx.device, dtype=idx.dtype) * n
    flat = (idx.reshape(b, -1) + offset.unsqueeze(1)).reshape(-1)
    out = points.reshape(b * n, c).index_select(0, flat)
    return out.reshape(list(idx.shape) + [c])


def group_torch(points: torch.Tensor, npoints: List[int], radii: List[float],
                nsamples: List[int]) -> Tuple[List[torch.Tensor], List[torch.Tensor]]:
    """All set-abstraction indices of a ``(B, N, 3)`` batch in pure torch (TorchScript)."""
    fps_out: List[torch.Tensor] = []
    ball_out: List[torch.Tensor] = []
    pts = points
    for lvl in range(len(npoints)):
        f = fps_torch(pts, npoints[lvl])
        centroids = gather_points(pts, f)
        ball_out.append(ball_query_torch(pts, centroids, radii[lvl], nsamples[lvl]))
        fps_out.append(f)
        pts = centroids
    return fps_out, ball_out
