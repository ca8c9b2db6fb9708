"""The grid DBSCAN gives exactly sklearn's labels."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.cluster import DBSCAN

from mesh_mcl_ros.filter.dbscan import dbscan, NOISE


def _clouds(rng: np.random.Generator) -> dict[str, np.ndarray]:
    blob = rng.normal(0.0, [0.3, 0.3, 0.05], (1000, 3))
    return {
        'converged': blob,
        'spread': rng.uniform([0, 0, 0], [50, 30, 6], (1000, 3)),
        'two_far': np.concatenate([blob[:600], rng.normal(5.0, 0.3, (400, 3))]),
        # two blobs 2.2 m apart: joined or not only through a few close pairs
        'two_near': np.concatenate([rng.normal(0.0, [0.4, 0.4, 0.1], (500, 3)),
                                    rng.normal([2.2, 0, 0], [0.4, 0.4, 0.1], (500, 3))]),
        'corridor': np.c_[rng.uniform(0, 30, 1000), rng.normal(0, 0.2, 1000),
                          rng.normal(0, 0.05, 1000)],
        'duplicates': np.repeat(rng.normal(0.0, 1.0, (100, 3)), 10, axis=0),
        'mixed': np.concatenate([rng.normal(0, [0.5, 0.5, 0.1], (300, 3)),
                                 rng.uniform(-5, 5, (400, 3)),
                                 rng.normal([3, 3, 0], [0.6, 0.6, 0.1], (300, 3))]),
        'planar_2d': rng.normal(0.0, 0.8, (600, 2)),
    }


@pytest.mark.parametrize('min_samples', [100, 30, 5])
def test_dbscan_equals_sklearn(rng, min_samples):
    clouds = _clouds(rng)
    for k in range(6):   # random multi-modal clouds with touching modes
        centres, sigmas = rng.uniform(-4, 4, (4, 3)), rng.uniform(0.2, 1.0, 4)
        clouds[f'random_{k}'] = np.concatenate(
            [rng.normal(centres[i], sigmas[i], (250, 3)) for i in range(4)])
    for name, x in clouds.items():
        expected = DBSCAN(eps=1.0, min_samples=min_samples).fit(x).labels_
        got = dbscan(x, 1.0, min_samples)
        assert np.array_equal(got, expected), f'{name}: {(got != expected).sum()} labels differ'


@pytest.mark.parametrize('eps, min_samples', [(0.5, 1), (0.5, 2), (1.0, 3), (0.3, 1)])
def test_dbscan_ties_on_a_lattice(eps, min_samples):
    """Coordinates on a 0.1 m lattice put many pairs exactly eps apart: the tie must be
    decided on squared distances, as sklearn does (a square root rounds some onto eps)."""
    for seed in range(3):
        rng = np.random.default_rng(seed)
        x = np.round(rng.uniform(-3, 3, (int(rng.integers(20, 300)), 3)), 1)
        assert np.array_equal(dbscan(x, eps, min_samples),
                              DBSCAN(eps=eps, min_samples=min_samples).fit(x).labels_)


def test_dbscan_scale_and_edge_cases(rng):
    x = rng.normal(0.0, 1.5, (800, 3))
    assert np.array_equal(dbscan(x, 0.4, 8), DBSCAN(eps=0.4, min_samples=8).fit(x).labels_)
    assert dbscan(np.empty((0, 3)), 1.0, 10).shape == (0,)
    assert np.all(dbscan(np.zeros((5, 3)), 1.0, 10) == NOISE)
    assert np.all(dbscan(np.zeros((5, 3)), 1.0, 5) == 0)
    with pytest.raises(ValueError):
        dbscan(np.zeros((5, 4)), 1.0, 5)
    # far outliers: a sparse grid (1e4 m) and one too large for integer keys (1e9 m)
    blob = rng.normal(0.0, 0.3, (300, 3))
    for far in ([1e4, -3e4, 50.0], [1e9, 1e9, 1e9]):
        x = np.concatenate([blob, [far]])
        assert np.array_equal(dbscan(x, 1.0, 100),
                              DBSCAN(eps=1.0, min_samples=100).fit(x).labels_)


@pytest.mark.parametrize('dims', [2, 3])
def test_dbscan_particles_scattered_over_kilometres(rng, dims):
    """1000 particles over 1e6 m (a diverged filter): the dense super-cell table would need
    terabytes, so the grid hands over to sklearn -- same labels, no MemoryError. A tight blob
    of 200 particles among them must still come out as a cluster."""
    x = rng.uniform(0.0, 1e6, (1000, dims))
    if dims == 3:
        x[:, 2] = rng.uniform(0.0, 3.0, 1000)   # one storey high
    x[:200] = x[0] + rng.normal(0.0, 0.2, (200, dims))
    expected = DBSCAN(eps=1.0, min_samples=100).fit(x).labels_
    got = dbscan(x, 1.0, 100)
    assert np.array_equal(got, expected)
    assert np.all(got[:200] == 0) and np.all(got[200:] == NOISE)
