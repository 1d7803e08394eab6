"""What the report's per-system sections receive: artefacts already read back."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from koopcli.io.artefacts import EvalRollouts, RbfSets, TrajectorySet
from koopcli.params import Params


@dataclass
class ModelResults:
    """One evaluated model: metrics JSON, per-step CSV columns, rollouts, training history."""

    name: str
    metrics: dict[str, Any]
    per_step: dict[str, np.ndarray]
    rollouts: EvalRollouts
    history: dict[str, np.ndarray]


@dataclass
class SystemContext:
    system: str
    data: TrajectorySet
    rbf: RbfSets | None
    results: list[ModelResults]
    params: Params

    def example_indices(self) -> np.ndarray:
        """The validation runs drawn in example figures (evenly spread, deterministic)."""
        n_val = self.data.val.x.shape[0]
        n = min(self.params.report.n_examples, n_val)
        return np.unique(np.linspace(0, n_val - 1, n).round().astype(int))

    def strided_truth(self, stride: int) -> np.ndarray:
        return self.data.val.x[:, ::stride]
