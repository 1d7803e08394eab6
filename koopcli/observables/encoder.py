"""A trained encoder MLP exported to numpy: the learned observables of a deep Koopman model.

Fitted by training (``koopcli.models.deep``), not by a dictionary; as a :class:`Lift` it is
stored, loaded and concatenated like any other, and evaluates without torch.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar, Literal

import numpy as np

from koopcli.observables.base import Lift, Tree
from koopcli.observables.scaling import StateScaling

Activation = Literal["relu", "tanh", "elu", "softplus", "silu", "linear"]

_SOFTPLUS_THRESHOLD = 20.0  # torch.nn.functional.softplus returns x above this


def _softplus(a: np.ndarray) -> np.ndarray:
    # Same branch as torch so that both agree to round-off, not to exp(-20).
    with np.errstate(over="ignore"):
        return np.where(a > _SOFTPLUS_THRESHOLD, a, np.log1p(np.exp(a)))


def _silu(a: np.ndarray) -> np.ndarray:
    with np.errstate(over="ignore"):
        return a / (1.0 + np.exp(-a))


def _elu(a: np.ndarray) -> np.ndarray:
    return np.where(a > 0, a, np.expm1(np.minimum(a, 0.0)))


ACTIVATIONS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "relu": lambda a: np.maximum(a, 0.0),
    "tanh": np.tanh,
    "elu": _elu,
    "softplus": _softplus,
    "silu": _silu,
    "linear": lambda a: a,
}
"""numpy twins of the torch activations (``models.deep.net.TORCH_ACTIVATIONS``)."""


class EncoderLift(Lift):
    """``g(x)``: hidden layers with ``activation`` then a linear layer, on ``(x - mean)/std``.

    ``weights[i]`` has shape (out, in) like ``torch.nn.Linear.weight``.
    """

    kind: ClassVar[str] = "encoder"

    def __init__(
        self,
        weights: tuple[np.ndarray, ...],
        biases: tuple[np.ndarray, ...],
        activation: str,
        scaling: StateScaling,
    ) -> None:
        if len(weights) != len(biases) or not weights:
            raise ValueError("the encoder needs one bias per weight and at least one layer")
        if activation not in ACTIVATIONS:
            raise ValueError(
                f"unknown activation {activation!r}; choose one of {sorted(ACTIVATIONS)}"
            )
        self.weights = tuple(np.asarray(w, np.float64) for w in weights)
        self.biases = tuple(np.asarray(b, np.float64) for b in biases)
        for w_prev, w in zip(self.weights[:-1], self.weights[1:], strict=True):
            if w.shape[1] != w_prev.shape[0]:
                raise ValueError("encoder layer shapes do not chain")
        self.activation = activation
        self.scaling = scaling

    @property
    def n_in(self) -> int:
        return int(self.weights[0].shape[1])

    @property
    def n_out(self) -> int:
        return int(self.weights[-1].shape[0])

    @property
    def hidden_widths(self) -> tuple[int, ...]:
        return tuple(int(w.shape[0]) for w in self.weights[:-1])

    def transform(self, x: np.ndarray) -> np.ndarray:
        act = ACTIVATIONS[self.activation]
        h = self.scaling.apply(np.asarray(x, dtype=np.float64))
        for w, b in zip(self.weights[:-1], self.biases[:-1], strict=True):
            h = act(h @ w.T + b)
        return h @ self.weights[-1].T + self.biases[-1]

    def to_arrays(self) -> Tree:
        arrays = self.scaling.to_arrays("norm")
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            arrays[f"w{i}"] = w
            arrays[f"b{i}"] = b
        return arrays

    def attrs(self) -> dict[str, Any]:
        return {
            "activation": self.activation,
            "hidden_widths": list(self.hidden_widths),
            "n_layers": len(self.weights),
        }

    @classmethod
    def from_arrays(cls, arrays: Tree, attrs: dict[str, Any]) -> EncoderLift:
        n = int(attrs["n_layers"])
        enc = cls(
            weights=tuple(np.asarray(arrays[f"w{i}"], np.float64) for i in range(n)),
            biases=tuple(np.asarray(arrays[f"b{i}"], np.float64) for i in range(n)),
            activation=str(attrs["activation"]),
            scaling=StateScaling.from_arrays(arrays, "norm"),
        )
        if list(enc.hidden_widths) != list(attrs["hidden_widths"]):
            raise ValueError(
                f"encoder weights have hidden widths {enc.hidden_widths}, "
                f"attrs say {attrs['hidden_widths']}"
            )
        return enc
