"""Dictionaries and their fitted lifts.

A *dictionary* holds settings (a pydantic ``Config``) and ``fit(x, rng, focus)`` returns a
*lift*: arrays only, with ``transform`` (states (..., n_state) -> observables (..., n_out)),
``to_arrays``/``attrs`` and the inverse ``from_arrays``. Lifts compose by concatenation
(:class:`Concat`), which is what every Koopman model lifts with, e.g. ``[x, 1, RBF(x)]``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict

Tree = dict[str, Any]
"""Nested mapping of arrays (a nested dict is a subgroup), what ``io`` writes to zarr."""


class DictionaryConfig(BaseModel):
    """Base of every dictionary's settings."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Lift(ABC):
    """A fitted map from states (..., n_state) to observables (..., n_out); arrays only."""

    kind: ClassVar[str]
    """Registry key in ``LIFTS``, stored with the arrays."""

    @property
    @abstractmethod
    def n_in(self) -> int:
        """Length of the state it lifts."""

    @property
    @abstractmethod
    def n_out(self) -> int:
        """Number of observables it returns."""

    @abstractmethod
    def transform(self, x: np.ndarray) -> np.ndarray:
        """Observables of states ``x`` (..., n_in): shape (..., n_out)."""

    def to_arrays(self) -> Tree:
        """Every array needed to rebuild the lift."""
        return {}

    def attrs(self) -> dict[str, Any]:
        """JSON-plain scalars needed to rebuild the lift (``kind`` is added by ``describe``)."""
        return {}

    @classmethod
    @abstractmethod
    def from_arrays(cls, arrays: Tree, attrs: dict[str, Any]) -> Lift:
        """Inverse of ``to_arrays`` / ``attrs``; raises ``ValueError`` on bad shapes."""

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "n_in": self.n_in, "n_out": self.n_out, **self.attrs()}

    def parameter_count(self) -> int:
        """Number of stored numbers, a size measure."""
        return tree_size(self.to_arrays())


def tree_size(tree: Any) -> int:
    """Number of numbers in a nested mapping of arrays (``to_arrays`` output)."""
    if isinstance(tree, dict):
        return sum(tree_size(v) for v in tree.values())
    return int(np.asarray(tree).size)


class Dictionary(ABC):
    """Settings in, fitted :class:`Lift` out."""

    Config: ClassVar[type[DictionaryConfig]]

    def __init__(self, config: DictionaryConfig) -> None:
        self.config = config

    @abstractmethod
    def fit(
        self, x: np.ndarray, rng: np.random.Generator, focus: np.ndarray | None = None
    ) -> Lift:
        """Fit on samples ``x`` (n_samples, n_state); ``focus`` (n_samples,) bool marks the
        samples where the dynamics switch (contact), for placements that use it."""


class Concat(Lift):
    """Observables of several lifts side by side: ``[f_1(x), f_2(x), ...]``."""

    kind: ClassVar[str] = "concat"

    def __init__(self, parts: list[Lift]) -> None:
        if not parts:
            raise ValueError("a concatenated lift needs at least one part")
        n_in = {p.n_in for p in parts}
        if len(n_in) != 1:
            raise ValueError(f"parts lift states of different lengths {sorted(n_in)}")
        self.parts = list(parts)

    @property
    def n_in(self) -> int:
        return self.parts[0].n_in

    @property
    def n_out(self) -> int:
        return sum(p.n_out for p in self.parts)

    def transform(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        return np.concatenate([p.transform(x) for p in self.parts], axis=-1)

    def slices(self) -> dict[str, slice]:
        """Where each part's observables sit, keyed ``<index>:<kind>``."""
        out, start = {}, 0
        for i, p in enumerate(self.parts):
            out[f"{i}:{p.kind}"] = slice(start, start + p.n_out)
            start += p.n_out
        return out

    def to_arrays(self) -> Tree:
        return {f"part{i}": p.to_arrays() for i, p in enumerate(self.parts)}

    def attrs(self) -> dict[str, Any]:
        return {"parts": [p.describe() for p in self.parts]}

    @classmethod
    def from_arrays(cls, arrays: Tree, attrs: dict[str, Any]) -> Concat:
        from koopcli.observables import lift_from_arrays

        parts = attrs.get("parts")
        if not isinstance(parts, list) or not parts:
            raise ValueError("a concatenated lift's attrs need a non-empty 'parts' list")
        return cls([lift_from_arrays(arrays.get(f"part{i}", {}), a) for i, a in enumerate(parts)])
