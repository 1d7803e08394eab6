"""What the report's sections receive: artefacts already read back."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from koopcli.io.artefacts import RbfSet, TrajectorySet
from koopcli.metrics_schema import Metrics, ModelMetrics
from koopcli.params import Params


@dataclass
class ModelResults:
    """One evaluated model: its metrics block, per-step curves, first-member predictions
    (n_val, n_steps, n_state), eigenvalues (or None) and training history."""

    name: str
    metrics: ModelMetrics
    curves: dict[str, np.ndarray]
    x_pred: np.ndarray
    eigenvalues: np.ndarray | None
    history: dict[str, np.ndarray]


@dataclass
class SystemContext:
    entry: str
    module: str
    data: TrajectorySet
    rbf: dict[str, RbfSet]
    results: list[ModelResults]
    summary: Metrics | None
    """metrics.json, validated (None before the entry is evaluated)."""
    t: np.ndarray
    params: Params

    def example_indices(self) -> np.ndarray:
        """The validation runs drawn in example figures (evenly spread, deterministic)."""
        n_val = self.data.val.x.shape[0]
        n = min(self.params.report.n_examples, n_val)
        return np.unique(np.linspace(0, n_val - 1, n).round().astype(int))

    def strided_truth(self) -> np.ndarray:
        stride = self.params.stride(self.entry)
        return self.data.val.x[:, ::stride][:, : self.t.size]
