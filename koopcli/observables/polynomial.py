"""Monomials of the standardised state up to a total degree (the paper's open question:
"alternative functions, such as polynomials, could be included")."""

from __future__ import annotations

from itertools import combinations_with_replacement
from typing import Any, ClassVar

import numpy as np
from pydantic import Field

from koopcli.observables.base import Dictionary, DictionaryConfig, Lift, Tree
from koopcli.observables.scaling import StateScaling


def monomial_exponents(n_state: int, min_degree: int, max_degree: int) -> np.ndarray:
    """Exponent rows (n_monomials, n_state) of every monomial with degree in the range."""
    rows = []
    for degree in range(min_degree, max_degree + 1):
        for combo in combinations_with_replacement(range(n_state), degree):
            row = np.zeros(n_state, dtype=np.int64)
            for j in combo:
                row[j] += 1
            rows.append(row)
    return np.array(rows, dtype=np.int64).reshape(-1, n_state)


class PolynomialLift(Lift):
    """``prod_j s_j(x)^p_j`` for each exponent row ``p``, with ``s`` the standardised state."""

    kind: ClassVar[str] = "polynomial"

    def __init__(self, exponents: np.ndarray, scaling: StateScaling) -> None:
        exponents = np.asarray(exponents, dtype=np.int64)
        if exponents.ndim != 2 or exponents.shape[1] != np.asarray(scaling.mean).shape[0]:
            raise ValueError(f"exponents of shape {exponents.shape} do not match the scaling")
        if np.any(exponents < 0):
            raise ValueError("monomial exponents must be non-negative")
        self.exponents = exponents
        self.scaling = scaling
        self._max = int(exponents.max()) if exponents.size else 0

    @property
    def n_in(self) -> int:
        return int(self.exponents.shape[1])

    @property
    def n_out(self) -> int:
        return int(self.exponents.shape[0])

    def transform(self, x: np.ndarray) -> np.ndarray:
        s = self.scaling.apply(np.asarray(x, dtype=np.float64))
        # powers[..., j, p] = s_j^p, then one product over the states per monomial
        powers = s[..., :, None] ** np.arange(self._max + 1)
        out = np.ones((*s.shape[:-1], self.n_out))
        for j in range(self.n_in):
            out *= powers[..., j, :][..., self.exponents[:, j]]
        return out

    def to_arrays(self) -> Tree:
        return {"exponents": self.exponents, **self.scaling.to_arrays()}

    @classmethod
    def from_arrays(cls, arrays: Tree, attrs: dict[str, Any]) -> PolynomialLift:
        return cls(np.asarray(arrays["exponents"], np.int64), StateScaling.from_arrays(arrays))


class PolynomialConfig(DictionaryConfig):
    """Monomials of degree ``min_degree``..``degree`` of the standardised state."""

    degree: int = Field(3, ge=1, le=8, description="highest total degree")
    min_degree: int = Field(
        2, ge=0, description="lowest degree (2: the state and the constant come from their own "
        "dictionaries)",
    )


class Polynomial(Dictionary):
    """Monomials of the standardised state up to ``degree``."""

    Config: ClassVar[type[DictionaryConfig]] = PolynomialConfig
    config: PolynomialConfig

    def fit(self, x: np.ndarray, rng: np.random.Generator, focus: np.ndarray | None = None):
        cfg = self.config
        if cfg.min_degree > cfg.degree:
            raise ValueError(f"min_degree={cfg.min_degree} is above degree={cfg.degree}")
        scaling = StateScaling.fit(np.asarray(x, dtype=np.float64))
        return PolynomialLift(monomial_exponents(x.shape[-1], cfg.min_degree, cfg.degree), scaling)
