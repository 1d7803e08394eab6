"""Nearest-trajectory yardstick: the mean of the ``k`` training trajectories whose initial
states are nearest (standardised) to the one to predict. Not a Koopman model: it tells the
reader what "good" means when the initial state determines the whole drop."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from pydantic import Field

from koopcli.models.base import (
    Estimator,
    FitContext,
    FitResult,
    FittedModel,
    ModelConfig,
    TrainingSet,
)
from koopcli.observables import Tree
from koopcli.observables.scaling import StateScaling


class NearestTrajectories(FittedModel):
    """Training trajectories ``x`` (n_traj, n_steps, n_state) and the scaling of their
    initial states; predicts the mean of the ``k`` nearest."""

    kind: ClassVar[str] = "knn"

    def __init__(self, x: np.ndarray, scaling: StateScaling, k: int) -> None:
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 3 or x.shape[0] < 1:
            raise ValueError(f"trajectories must be (n_traj, n_steps, n_state), got {x.shape}")
        if not 1 <= k <= x.shape[0]:
            raise ValueError(f"k={k} must be between 1 and the {x.shape[0]} trajectories")
        self.x = x
        self.scaling = scaling
        self.k = int(k)
        self._s0 = scaling.apply(x[:, 0])

    @property
    def n_state(self) -> int:
        return int(self.x.shape[-1])

    def neighbours(self, x0: np.ndarray) -> np.ndarray:
        """Indices (n, k) of the nearest training trajectories, nearest first."""
        s = self.scaling.apply(np.atleast_2d(x0))
        d2 = (s * s).sum(-1)[:, None] - 2.0 * s @ self._s0.T + (self._s0**2).sum(-1)[None, :]
        idx = np.argpartition(d2, self.k - 1, axis=1)[:, : self.k]
        order = np.take_along_axis(d2, idx, axis=1).argsort(axis=1, kind="stable")
        return np.take_along_axis(idx, order, axis=1)

    def rollout(self, x0: np.ndarray, n_steps: int, u: np.ndarray | None = None
                ) -> np.ndarray:
        if n_steps + 1 > self.x.shape[1]:
            raise ValueError(
                f"{n_steps} steps exceed the {self.x.shape[1] - 1} of the stored trajectories"
            )
        nb = self.neighbours(x0)
        return self.x[nb, : n_steps + 1].mean(axis=1)

    def to_arrays(self) -> Tree:
        return {"trajectories": self.x, **self.scaling.to_arrays()}

    def attrs(self) -> dict[str, Any]:
        return {"k": self.k}

    @classmethod
    def from_arrays(cls, arrays: Tree, attrs: dict[str, Any]) -> NearestTrajectories:
        return cls(np.asarray(arrays["trajectories"]), StateScaling.from_arrays(arrays),
                   int(attrs["k"]))


class KnnConfig(ModelConfig):
    """``train.<system>.knn``."""

    k: int = Field(5, ge=1, description="neighbours averaged; 1 is the nearest training drop")


class Knn(Estimator):
    Config: ClassVar[type[ModelConfig]] = KnnConfig
    config: KnnConfig

    def fit(self, data: TrainingSet, context: FitContext) -> FitResult:
        scaling = StateScaling.fit(data.x[:, 0])
        k = min(self.config.k, data.x.shape[0])
        return FitResult(model=NearestTrajectories(data.x, scaling, k))
