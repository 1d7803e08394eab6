"""The interface every Koopman model family implements.

An *estimator* holds hyperparameters (a pydantic ``Config``) and its ``fit`` returns a
*fitted model*: arrays only (``K``, ``C`` and whatever lifts a state), which is what the
``io`` layer writes and ``evaluate`` reads back. Rollouts are linear in the lifted space:
``z_0 = lift(x_0)``, ``z_{t+1} = K z_t``, ``y_t = C z_t``, with no re-lifting.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict

from koopcli.observables.rbf import RbfFeatures

Progress = Callable[[int, int, dict[str, float]], None]
"""Called as ``progress(done, total, info)`` during long fits (epochs, say)."""


def state_output_map(n_state: int, n_lift: int) -> np.ndarray:
    """``C = [I 0]`` of shape (n_state, n_lift): the states are the first observables."""
    return np.eye(n_state, n_lift)


class ModelConfig(BaseModel):
    """Base of every model family's hyperparameters (``train.<system>.<model>``)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


@dataclass(frozen=True)
class FitContext:
    """What a fit may use besides the training data.

    ``rbf`` holds the fixed k-means RBFs from ``cluster-rbf``; ``workdir`` is a folder
    for checkpoints that survives an interrupted run; ``device`` is ``cpu`` or ``cuda``.
    """

    seed: int
    rbf: RbfFeatures | None = None
    progress: Progress | None = None
    workdir: Path | None = None
    device: str = "cpu"
    fingerprint: str = ""
    params_path: str = ""
    """Where the model's params live (``train.block.dkn``), for error messages."""


class KoopmanModel(ABC):
    """A fitted lifted linear model: ``K`` (n_lift, n_lift), ``C`` (n_state, n_lift)."""

    family: ClassVar[str]

    def __init__(self, K: np.ndarray, C: np.ndarray) -> None:
        self.K = np.asarray(K, dtype=np.float64)
        self.C = np.asarray(C, dtype=np.float64)
        if self.K.ndim != 2 or self.K.shape[0] != self.K.shape[1]:
            raise ValueError(f"K must be square, got shape {self.K.shape}")
        if self.C.ndim != 2 or self.C.shape[1] != self.K.shape[0]:
            raise ValueError(f"C shape {self.C.shape} does not match K shape {self.K.shape}")

    @property
    def n_lift(self) -> int:
        return int(self.K.shape[0])

    @property
    def n_state(self) -> int:
        return int(self.C.shape[0])

    @abstractmethod
    def lift(self, x: np.ndarray) -> np.ndarray:
        """Lifted states of ``x`` (..., n_state), shape (..., n_lift)."""

    @abstractmethod
    def to_arrays(self) -> dict[str, np.ndarray]:
        """Every array needed to rebuild the model (``K`` and ``C`` included)."""

    @abstractmethod
    def attrs(self) -> dict[str, Any]:
        """JSON-plain description (architecture, scalars)."""

    @classmethod
    @abstractmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], attrs: dict[str, Any]) -> KoopmanModel:
        """Inverse of ``to_arrays``/``attrs``."""

    def parameter_count(self) -> int:
        """Number of stored floats, a model-size measure."""
        return int(sum(a.size for a in self.to_arrays().values()))

    def rollout_lifted(self, z0: np.ndarray, n_steps: int) -> np.ndarray:
        """Propagate lifted states ``z0`` (n_traj, n_lift) for ``n_steps``.

        Returns shape (n_traj, n_steps + 1, n_lift), the initial state first.
        """
        z = np.empty((z0.shape[0], n_steps + 1, self.n_lift))
        z[:, 0] = z0
        Kt = self.K.T
        with np.errstate(over="ignore", invalid="ignore"):
            for t in range(n_steps):
                z[:, t + 1] = z[:, t] @ Kt
        return z

    def rollout(self, x0: np.ndarray, n_steps: int) -> np.ndarray:
        """Predicted states from ``x0`` (n_traj, n_state): shape (n_traj, n_steps + 1, n_state)."""
        z = self.rollout_lifted(self.lift(np.atleast_2d(x0)), n_steps)
        return z @ self.C.T

    def spectrum(self) -> np.ndarray:
        """Eigenvalues of ``K`` (complex, shape (n_lift,))."""
        return np.linalg.eigvals(self.K)


@dataclass
class FitResult:
    """A fitted model and its training history (per-epoch columns, possibly empty)."""

    model: KoopmanModel
    history: dict[str, list[float]] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)


class Estimator(ABC):
    """Hyperparameters in, fitted model out."""

    Config: ClassVar[type[ModelConfig]]
    needs_rbf: ClassVar[bool] = False

    def __init__(self, config: ModelConfig) -> None:
        self.config = config

    @abstractmethod
    def fit(self, trajectories: np.ndarray, context: FitContext) -> FitResult:
        """Fit on training trajectories (n_traj, n_steps, n_state), already strided."""
