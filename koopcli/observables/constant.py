"""The constant observable ``1``: lets a linear model hold an affine map (free flight under
gravity is exactly affine in the state)."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from koopcli.observables.base import Dictionary, DictionaryConfig, Lift, Tree


class ConstantLift(Lift):
    kind: ClassVar[str] = "constant"

    def __init__(self, n_state: int) -> None:
        self._n = int(n_state)

    @property
    def n_in(self) -> int:
        return self._n

    @property
    def n_out(self) -> int:
        return 1

    def transform(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        return np.ones((*x.shape[:-1], 1))

    def attrs(self) -> dict[str, Any]:
        return {"n_state": self._n}

    @classmethod
    def from_arrays(cls, arrays: Tree, attrs: dict[str, Any]) -> ConstantLift:
        return cls(int(attrs["n_state"]))


class ConstantConfig(DictionaryConfig):
    """No settings."""


class Constant(Dictionary):
    """The constant observable 1 (lets a linear model carry offsets such as gravity)."""

    Config: ClassVar[type[DictionaryConfig]] = ConstantConfig

    def fit(self, x: np.ndarray, rng: np.random.Generator, focus: np.ndarray | None = None):
        return ConstantLift(x.shape[-1])
