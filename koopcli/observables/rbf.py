"""Gaussian radial basis functions, eq. (2), with centres placed from data.

``RBF(x, c, eps) = exp(-||s(x) - s(c)||^2 / eps)`` where ``s`` standardises each state by
the training mean and standard deviation, so one ``eps`` fits states of different units.
Placements: ``kmeans`` (k-means on the training states, the paper's), ``contact`` (k-means
on the samples where the dynamics switch: "centers that are close to areas of state space
with contact"), ``uniform`` (drawn uniformly in the data box, pykoopman's default).
"""

from __future__ import annotations

from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field, field_validator

from koopcli.observables.base import Dictionary, DictionaryConfig, Lift, Tree
from koopcli.observables.scaling import StateScaling

EpsRule = Literal["median", "nearest"]
Placement = Literal["kmeans", "uniform", "contact"]


class RbfLift(Lift):
    """Fixed Gaussian RBFs: centres (n_rbf, n_state) in state units and dilation ``eps``."""

    kind: ClassVar[str] = "rbf"

    def __init__(self, centers: np.ndarray, scaling: StateScaling, eps: float) -> None:
        centers = np.asarray(centers, dtype=np.float64)
        if centers.ndim != 2 or centers.shape[1] != np.asarray(scaling.mean).shape[0]:
            raise ValueError(
                f"centres of shape {centers.shape} do not match a scaling of "
                f"{np.asarray(scaling.mean).shape[0]} states"
            )
        if np.asarray(scaling.std).shape != np.asarray(scaling.mean).shape or np.any(
            np.asarray(scaling.std) <= 0
        ):
            raise ValueError("the RBF scaling std must match its mean and be positive")
        if not eps > 0:
            raise ValueError(f"eps={eps} must be positive")
        self.centers = centers
        self.scaling = scaling
        self.eps = float(eps)
        self._c = scaling.apply(centers)
        self._c2 = (self._c * self._c).sum(-1)

    @property
    def n_rbf(self) -> int:
        return int(self.centers.shape[0])

    @property
    def n_in(self) -> int:
        return int(self.centers.shape[1])

    @property
    def n_out(self) -> int:
        return self.n_rbf

    def transform(self, x: np.ndarray) -> np.ndarray:
        """RBF values of states ``x`` (..., n_state), shape (..., n_rbf)."""
        s = self.scaling.apply(np.asarray(x, dtype=np.float64))
        # ||s-c||^2 = |s|^2 - 2 s.c + |c|^2, one matrix product instead of a broadcast cube,
        # then in place: the (n, n_rbf) block is the only large temporary.
        d2 = s @ (-2.0 * self._c.T)
        d2 += (s * s).sum(-1, keepdims=True)
        d2 += self._c2
        np.maximum(d2, 0.0, out=d2)
        d2 *= -1.0 / self.eps
        return np.exp(d2, out=d2)

    def to_arrays(self) -> Tree:
        return {"centers": self.centers, **self.scaling.to_arrays()}

    def attrs(self) -> dict[str, Any]:
        return {"eps": self.eps, "n_rbf": self.n_rbf}

    @classmethod
    def from_arrays(cls, arrays: Tree, attrs: dict[str, Any]) -> RbfLift:
        return cls(np.asarray(arrays["centers"], np.float64), StateScaling.from_arrays(arrays),
                   float(attrs["eps"]))


def _scaled_kmeans(s: np.ndarray, n_centers: int, seed: int, n_init: int) -> np.ndarray:
    from sklearn.cluster import KMeans

    km = KMeans(n_clusters=n_centers, n_init=n_init, random_state=seed)
    km.fit(s)
    return km.cluster_centers_


def kmeans_centers(
    samples: np.ndarray, n_centers: int, scaling: StateScaling, seed: int, n_init: int = 4
) -> np.ndarray:
    """k-means centres of ``samples`` (n_samples, n_state) in scaled space.

    Returns centres in state units, shape (n_centers, n_state), sorted lexicographically
    so the order does not depend on the k-means labelling.
    """
    if n_centers > samples.shape[0]:
        raise ValueError(
            f"n_centers={n_centers} is more than the {samples.shape[0]} samples to cluster"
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
    if c.shape[0] < 2:
        return 1.0
    d2 = ((c[:, None, :] - c[None, :, :]) ** 2).sum(-1)
    if rule == "nearest":
        np.fill_diagonal(d2, np.inf)
        return float(d2.min(axis=1).mean())
    iu = np.triu_indices(c.shape[0], k=1)
    return float(np.median(d2[iu]))


class RbfConfig(DictionaryConfig):
    """One RBF set (``cluster_rbf.<system>.<model>``): placement, size and dilation.

    ``n_centers``, ``eps`` and ``placement`` define the set and have no default: params.yaml
    always states them.
    """

    n_centers: int = Field(gt=0, description="number of RBFs (paper: 225 block, 50 peg)")
    eps: float | EpsRule = Field(
        description="dilation in standardised units, or a rule: 'nearest' = mean squared "
        "nearest-centre distance, 'median' = median squared pair distance",
    )
    placement: Placement = Field(
        description="kmeans: on the training states; contact: k-means on the samples in "
        "contact (where the dynamics switch); uniform: uniform in the data box",
    )
    kmeans_n_init: int = Field(2, gt=0, description="k-means restarts")
    max_samples: int = Field(
        50_000, gt=0, description="training states subsampled for k-means (speed)"
    )
    replicates: int = Field(
        1, ge=1, description="independently seeded sets; a model lifting with it fits one each"
    )

    @field_validator("eps")
    @classmethod
    def _positive(cls, value: float | str) -> float | str:
        if isinstance(value, float) and value <= 0:
            raise ValueError(f"must be > 0 (got {value})")
        return value


class Rbf(Dictionary):
    """Gaussian RBFs placed by ``placement`` on standardised states."""

    Config: ClassVar[type[DictionaryConfig]] = RbfConfig
    config: RbfConfig

    def fit(
        self, x: np.ndarray, rng: np.random.Generator, focus: np.ndarray | None = None
    ) -> RbfLift:
        cfg = self.config
        x = np.asarray(x, dtype=np.float64)
        scaling = StateScaling.fit(x)
        pool = x
        if cfg.placement == "contact":
            if focus is None or not np.any(focus):
                raise ValueError("placement 'contact' found no samples in contact to cluster")
            pool = x[np.asarray(focus, dtype=bool)]
        if pool.shape[0] > cfg.max_samples:
            pool = pool[np.sort(rng.choice(pool.shape[0], cfg.max_samples, replace=False))]
        if cfg.placement == "uniform":
            centers = uniform_centers(pool, cfg.n_centers, rng)
        else:
            seed = int(rng.integers(0, 2**31 - 1))
            centers = kmeans_centers(pool, cfg.n_centers, scaling, seed, cfg.kmeans_n_init)
        eps = cfg.eps if isinstance(cfg.eps, float) else default_eps(centers, scaling, cfg.eps)
        return RbfLift(centers, scaling, eps)
