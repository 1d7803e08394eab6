"""Dictionaries of observables (``DICTIONARIES``) and the lifts they fit (``LIFTS``).

A new dictionary is one module with a ``Dictionary`` and its ``Lift``, and one line in each
registry below.
"""

from __future__ import annotations

from typing import Any

from koopcli.observables.base import Concat, Dictionary, DictionaryConfig, Lift, Tree
from koopcli.observables.constant import Constant, ConstantLift
from koopcli.observables.encoder import EncoderLift
from koopcli.observables.identity import Identity, IdentityLift
from koopcli.observables.polynomial import Polynomial, PolynomialLift
from koopcli.observables.rbf import Rbf, RbfLift
from koopcli.observables.scaling import StateScaling

DICTIONARIES: dict[str, type[Dictionary]] = {
    "identity": Identity,
    "constant": Constant,
    "rbf": Rbf,
    "polynomial": Polynomial,
}

LIFTS: dict[str, type[Lift]] = {
    cls.kind: cls
    for cls in (IdentityLift, ConstantLift, RbfLift, PolynomialLift, EncoderLift, Concat)
}


def lift_from_arrays(arrays: Tree, attrs: dict[str, Any]) -> Lift:
    """Rebuild a lift from ``Lift.to_arrays()`` and ``Lift.describe()``."""
    kind = attrs.get("kind")
    if kind not in LIFTS:
        raise ValueError(f"unknown lift kind {kind!r}; known: {sorted(LIFTS)}")
    lift = LIFTS[kind].from_arrays(arrays, attrs)
    if lift.n_out != attrs.get("n_out", lift.n_out) or lift.n_in != attrs.get("n_in", lift.n_in):
        raise ValueError(f"the {kind} lift's arrays do not match its recorded size")
    return lift


def state_lift(n_state: int, *extra: Lift) -> Concat:
    """``[x, 1, extra...]``: the state first (so ``C = [I 0]``), then the constant."""
    return Concat([IdentityLift(n_state), ConstantLift(n_state), *extra])


__all__ = [
    "DICTIONARIES",
    "LIFTS",
    "Concat",
    "Dictionary",
    "DictionaryConfig",
    "Lift",
    "RbfLift",
    "StateScaling",
    "Tree",
    "lift_from_arrays",
    "state_lift",
]
