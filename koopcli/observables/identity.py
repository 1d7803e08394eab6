"""The state itself as observables: ``x -> x``. With it first, ``C = [I 0]`` is exact."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from koopcli.observables.base import Dictionary, DictionaryConfig, Lift, Tree


class IdentityLift(Lift):
    kind: ClassVar[str] = "identity"

    def __init__(self, n_state: int) -> None:
        if n_state < 1:
            raise ValueError(f"n_state={n_state} must be positive")
        self._n = int(n_state)

    @property
    def n_in(self) -> int:
        return self._n

    @property
    def n_out(self) -> int:
        return self._n

    def transform(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if x.shape[-1] != self._n:
            raise ValueError(f"states have {x.shape[-1]} components, the lift takes {self._n}")
        return x.copy()

    def attrs(self) -> dict[str, Any]:
        return {"n_state": self._n}

    @classmethod
    def from_arrays(cls, arrays: Tree, attrs: dict[str, Any]) -> IdentityLift:
        return cls(int(attrs["n_state"]))


class IdentityConfig(DictionaryConfig):
    """No settings: the state is its own observable."""


class Identity(Dictionary):
    """The state itself, so the output map C reads x straight off the lift."""

    Config: ClassVar[type[DictionaryConfig]] = IdentityConfig

    def fit(self, x: np.ndarray, rng: np.random.Generator, focus: np.ndarray | None = None):
        return IdentityLift(x.shape[-1])
