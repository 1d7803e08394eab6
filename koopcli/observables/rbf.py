"""Gaussian radial basis functions, eq. (2), with k-means-placed centres.

``RBF(x, c, eps) = exp(-||s(x) - s(c)||^2 / eps)`` where ``s`` standardises each state by
the training mean and standard deviation, so one ``eps`` fits states of different units.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

EpsRule = Literal["median", "nearest"]


@dataclass(frozen=True)
class StateScaling:
    """Affine standardisation ``s(x) = (x - mean) / std``; shapes (n_state,)."""

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, x: np.ndarray) -> StateScaling:
        """Fit on samples ``x`` of shape (n_samples, n_state); constant states get std 1."""
        mean = x.mean(axis=0)
        std = x.std(axis=0)
        std = np.where(std > 0, std, 1.0)
        return cls(mean=mean, std=std)

    def apply(self, x: np.ndarray) -> np.ndarray:
        return (x - self.mean) / self.std

    def invert(self, s: np.ndarray) -> np.ndarray:
        return s * self.std + self.mean


@dataclass(frozen=True)
class RbfFeatures:
    """Fixed Gaussian RBFs: centres (n_rbf, n_state) in state units and dilation ``eps``."""

    centers: np.ndarray
    scaling: StateScaling
    eps: float

    @property
    def n_rbf(self) -> int:
        return int(self.centers.shape[0])

    def transform(self, x: np.ndarray) -> np.ndarray:
        """RBF values of states ``x`` (..., n_state), shape (..., n_rbf)."""
        s = self.scaling.apply(x)
        c = self.scaling.apply(self.centers)
        # ||s-c||^2 = |s|^2 - 2 s.c + |c|^2, one matrix product instead of a broadcast cube.
        d2 = (s * s).sum(-1, keepdims=True) - 2.0 * s @ c.T + (c * c).sum(-1)
        return np.exp(-np.maximum(d2, 0.0) / self.eps)


def _scaled_kmeans(s: np.ndarray, n_centers: int, seed: int, n_init: int) -> np.ndarray:
    from sklearn.cluster import KMeans

    km = KMeans(n_clusters=n_centers, n_init=n_init, random_state=seed)
    km.fit(s)
    return km.cluster_centers_


def kmeans_centers(
    samples: np.ndarray,
    n_centers: int,
    scaling: StateScaling,
    seed: int,
    n_init: int = 4,
) -> np.ndarray:
    """k-means centres of ``samples`` (n_samples, n_state) in scaled space.

    Returns centres in state units, shape (n_centers, n_state), sorted
    lexicographically so the order does not depend on the k-means labelling.
    """
    if n_centers > samples.shape[0]:
        raise ValueError(
            f"n_centers={n_centers} is more than the {samples.shape[0]} training samples"
        )
    centers_scaled = _scaled_kmeans(scaling.apply(samples), n_centers, seed, n_init)
    order = np.lexsort(centers_scaled.T[::-1])
    return scaling.invert(centers_scaled[order])


def uniform_centers(samples: np.ndarray, n_centers: int, rng: np.random.Generator) -> np.ndarray:
    """Centres drawn uniformly in the bounding box of ``samples`` (pykoopman's default)."""
    lo, hi = samples.min(axis=0), samples.max(axis=0)
    return rng.uniform(lo, hi, size=(n_centers, samples.shape[1]))


def default_eps(centers: np.ndarray, scaling: StateScaling, rule: EpsRule) -> float:
    """Data-driven dilation from the centre spacing in scaled space.

    ``"nearest"``: eps = mean squared distance from each centre to its nearest neighbour,
    so neighbouring RBFs overlap at exp(-1). ``"median"``: eps = median squared distance
    over all centre pairs (the classic median heuristic, wider RBFs).
    """
    c = scaling.apply(centers)
    d2 = ((c[:, None, :] - c[None, :, :]) ** 2).sum(-1)
    if c.shape[0] < 2:
        return 1.0
    if rule == "nearest":
        np.fill_diagonal(d2, np.inf)
        return float(d2.min(axis=1).mean())
    iu = np.triu_indices(c.shape[0], k=1)
    return float(np.median(d2[iu]))
