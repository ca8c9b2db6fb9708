"""Mixture of Gaussians over the sensor position (numpy only, torch-free).

The observation model's output (paper Sec. III-C, Eq. 1):
``p_mog(r | f) = sum_i w_i N(r | mu_i, diag(sigma_xy^2, sigma_xy^2, sigma_z^2))``, in metres, in
the map frame, with the confidence gate ``beta`` of the confidence decoder (paper Sec. III-D;
``beta = 1`` for models without it).

Heading (beyond the paper, issue 9): a heading-canonical model gives every component the
sensor yaw ``psi_i`` of the candidate it came from. Evaluated at a pose with yaw ``psi``, the
component is multiplied by the kernel ``k(psi - psi_i) = exp((cos(psi - psi_i) - 1) /
yaw_sigma^2)`` (an unnormalised von Mises, 1 at the candidate's yaw, ~exp(-0.5 d^2 /
yaw_sigma^2) near it): a particle at the right place with the right heading weighs what it
weighs in the paper's position-only Eq. 4, one facing the wrong way is not credited with a
mode found for another heading. Without yaws (``yaws=None``) or heading queries the MoG is the
paper's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mesh_mcl_ros.errors import InputError

_LOG_2PI = float(np.log(2.0 * np.pi))


@dataclass
class MoG:
    """``K`` weighted axis-aligned Gaussians over ``(x, y, z)``.

    Attributes:
        means: ``(K, 3)`` component means, metres, map frame.
        sigmas: ``(K, 2)`` standard deviations ``[sigma_xy, sigma_z]``, metres, > 0.
        weights: ``(K,)`` mixture weights, >= 0, summing to 1.
        beta: confidence in ``[0, 1]`` (1 when the model has no confidence head).
    """

    means: np.ndarray
    sigmas: np.ndarray
    weights: np.ndarray
    beta: float = 1.0
    #: ``(K,)`` sensor yaw of every component, radians (None: position only).
    yaws: np.ndarray | None = None
    #: Heading kernel std-dev, radians (0: the heading is not used for weighting).
    yaw_sigma: float = 0.0
    #: ``(K,)`` candidate index of every component (heading-canonical models), None: one
    #: group. The MAP estimate is taken within the group of the largest total weight.
    groups: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.means = np.asarray(self.means, dtype=np.float64).reshape(-1, 3)
        k = len(self.means)
        self.sigmas = np.asarray(self.sigmas, dtype=np.float64).reshape(k, 2)
        self.weights = np.asarray(self.weights, dtype=np.float64).reshape(k)
        self.beta = float(self.beta)
        if k == 0:
            raise InputError('a MoG needs at least one component')
        if not (np.all(np.isfinite(self.means)) and np.all(self.sigmas > 0)
                and np.all(self.weights >= 0) and np.isfinite(self.weights.sum())):
            raise InputError('MoG parameters must be finite, with sigmas > 0 and weights >= 0')
        total = self.weights.sum()
        if total <= 0:
            raise InputError('MoG weights sum to zero')
        self.weights = self.weights / total
        if not 0.0 <= self.beta <= 1.0:
            raise InputError(f'MoG beta must lie in [0, 1], got {self.beta}')
        if self.yaws is not None:
            self.yaws = np.asarray(self.yaws, dtype=np.float64).reshape(-1)
            if len(self.yaws) != k or not np.all(np.isfinite(self.yaws)):
                raise InputError(f'MoG yaws must be {k} finite angles')
        if self.groups is not None:
            self.groups = np.asarray(self.groups, dtype=np.int64).reshape(-1)
            if len(self.groups) != k:
                raise InputError(f'MoG groups must have {k} entries')
        if not (np.isfinite(self.yaw_sigma) and self.yaw_sigma >= 0):
            raise InputError(f'MoG yaw_sigma must be >= 0, got {self.yaw_sigma}')

    @property
    def num_components(self) -> int:
        return len(self.means)

    @classmethod
    def from_hypotheses(cls, positions: np.ndarray, sigma_m: float, beta: float = 1.0) -> MoG:
        """Uniformly weighted MoG with ``sigma_xy = sigma_z = sigma_m`` around ``(K, 3)``
        positions (the retrieval / diffusion baselines, paper Sec. IV-B)."""
        positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        k = len(positions)
        return cls(positions, np.full((k, 2), float(sigma_m)), np.full(k, 1.0 / max(k, 1)), beta)

    @property
    def uses_heading(self) -> bool:
        """Components carry yaws and the heading kernel is on."""
        return self.yaws is not None and self.yaw_sigma > 0

    def _map_index(self) -> int:
        """Index of the MAP component (within the heaviest group, if grouped)."""
        dens = self.log_likelihood(self.means)
        if self.groups is not None:
            totals = np.bincount(self.groups, weights=self.weights)
            dens = np.where(self.groups == int(np.argmax(totals)), dens, -np.inf)
        return int(np.argmax(dens))

    def heading_estimate(self) -> float | None:
        """Yaw (radians) of the MAP component, None without yaws."""
        if self.yaws is None:
            return None
        return float(self.yaws[self._map_index()])

    def log_component_densities(self, positions: np.ndarray,
                                yaws: np.ndarray | None = None) -> np.ndarray:
        """``log(w_i N(r | mu_i, sigma_i) k(psi - psi_i))`` for ``(M, 3)`` positions (and
        ``(M,)`` yaws, radians: the heading kernel, module docstring) -> ``(M, K)``."""
        r = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        sxy2 = self.sigmas[:, 0] ** 2
        sz2 = self.sigmas[:, 1] ** 2
        d = r[:, None, :] - self.means[None, :, :]
        maha = (d[..., 0] ** 2 + d[..., 1] ** 2) / sxy2 + d[..., 2] ** 2 / sz2
        log_norm = -1.5 * _LOG_2PI - np.log(self.sigmas[:, 0]) * 2.0 - np.log(self.sigmas[:, 1])
        with np.errstate(divide='ignore'):
            log_w = np.log(self.weights)
        out = log_w + log_norm - 0.5 * maha
        if yaws is not None and self.uses_heading:
            d = np.asarray(yaws, dtype=np.float64).reshape(-1)[:, None] - self.yaws[None, :]
            out = out + (np.cos(d) - 1.0) / self.yaw_sigma ** 2
        return out

    def log_likelihood(self, positions: np.ndarray,
                       yaws: np.ndarray | None = None) -> np.ndarray:
        """``log p_mog(r)`` for ``(M, 3)`` positions in metres (and yaws: module docstring)
        -> ``(M,)`` (log m^-3)."""
        lc = self.log_component_densities(positions, yaws)
        top = lc.max(axis=1, keepdims=True)
        top = np.where(np.isfinite(top), top, 0.0)
        return (top + np.log(np.exp(lc - top).sum(axis=1, keepdims=True)))[:, 0]

    def likelihood(self, positions: np.ndarray) -> np.ndarray:
        """``p_mog(r)`` for ``(M, 3)`` positions -> ``(M,)`` densities, m^-3."""
        return np.exp(self.log_likelihood(positions))

    def map_estimate(self) -> np.ndarray:
        """The component mean with the highest mixture density (paper Sec. IV-D: "we
        approximate the MAP by evaluating the likelihood at the Gaussian means") -> ``(3,)``;
        for a grouped MoG (heading candidates) among the heaviest group's means -- the
        candidate the gate trusts most; a narrow component of another candidate would win
        the density comparison with a tiny weight."""
        return self.means[self._map_index()].copy()

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` positions drawn from the mixture -> ``(n, 3)`` metres."""
        comp = rng.choice(self.num_components, size=n, p=self.weights)
        scale = self.sigmas[comp][:, [0, 0, 1]]
        return self.means[comp] + rng.standard_normal((n, 3)) * scale
