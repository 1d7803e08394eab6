"""The numpy side of the deep Koopman models: encoder forward pass, lift, fitted model.

Nothing here imports torch, so a fitted DKN or combined model loads and rolls out with
numpy alone; training lives in ``deep_train`` and is imported lazily by ``fit``.

The lift of a state ``x`` (n_state,) in state units is

``z = [x, g((x - mean) / std), RBF(x)]``

with the encoder ``g`` an MLP on the standardised state and the RBF block present only
in the combined model. Training runs in scaled coordinates ``[x / std, g, RBF]``; the
stored ``K`` is mapped back to state units by the diagonal similarity
``K = T K_s T^-1``, ``T = diag(std, 1, ..., 1)``, which keeps ``z_{t+1} = K z_t`` linear
(centring the state block would need an affine term) and leaves the spectrum unchanged.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np

from koopcli.models.base import KoopmanModel
from koopcli.observables.rbf import RbfFeatures, StateScaling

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
"""numpy twins of the torch activations (``deep_train.TORCH_ACTIVATIONS``)."""


@dataclass(frozen=True)
class NumpyEncoder:
    """The encoder MLP ``g``: hidden layers with ``activation``, a linear output layer.

    ``weights[i]`` has shape (out, in) like ``torch.nn.Linear.weight``; ``scaling`` is
    the training-set standardisation applied to the input state.
    """

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    activation: Activation
    scaling: StateScaling

    def __post_init__(self) -> None:
        if len(self.weights) != len(self.biases) or not self.weights:
            raise ValueError("the encoder needs one bias per weight and at least one layer")
        if self.activation not in ACTIVATIONS:
            raise ValueError(
                f"unknown activation {self.activation!r}; choose one of {sorted(ACTIVATIONS)}"
            )

    @property
    def n_state(self) -> int:
        return int(self.weights[0].shape[1])

    @property
    def n_observables(self) -> int:
        return int(self.weights[-1].shape[0])

    @property
    def hidden_widths(self) -> tuple[int, ...]:
        return tuple(int(w.shape[0]) for w in self.weights[:-1])

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Learned observables of states ``x`` (..., n_state): shape (..., n_observables)."""
        act = ACTIVATIONS[self.activation]
        h = self.scaling.apply(np.asarray(x, dtype=np.float64))
        for w, b in zip(self.weights[:-1], self.biases[:-1], strict=True):
            h = act(h @ w.T + b)
        return h @ self.weights[-1].T + self.biases[-1]

    def to_arrays(self) -> dict[str, np.ndarray]:
        arrays = {"norm_mean": self.scaling.mean, "norm_std": self.scaling.std}
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            arrays[f"enc_w{i}"] = w
            arrays[f"enc_b{i}"] = b
        return arrays

    def attrs(self) -> dict[str, Any]:
        return {
            "activation": self.activation,
            "hidden_widths": list(self.hidden_widths),
            "n_observables": self.n_observables,
            "n_layers": len(self.weights),
        }

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], attrs: dict[str, Any]) -> NumpyEncoder:
        n_layers = int(attrs["n_layers"])
        weights = tuple(np.asarray(arrays[f"enc_w{i}"], np.float64) for i in range(n_layers))
        biases = tuple(np.asarray(arrays[f"enc_b{i}"], np.float64) for i in range(n_layers))
        enc = cls(
            weights=weights,
            biases=biases,
            activation=attrs["activation"],
            scaling=StateScaling(
                mean=np.asarray(arrays["norm_mean"], np.float64),
                std=np.asarray(arrays["norm_std"], np.float64),
            ),
        )
        if list(enc.hidden_widths) != list(attrs["hidden_widths"]):
            raise ValueError(
                f"encoder weights have hidden widths {enc.hidden_widths}, "
                f"attrs say {attrs['hidden_widths']}"
            )
        return enc


def spectral_radius(K: np.ndarray) -> float:
    """Largest eigenvalue modulus of ``K``."""
    return float(np.max(np.abs(np.linalg.eigvals(K)))) if K.size else 0.0


def clip_spectral_radius(K: np.ndarray, rho_max: float) -> np.ndarray:
    """``K`` with every eigenvalue outside the disc ``|lambda| <= rho_max`` pulled onto it.

    Each offending eigenvalue ``lambda_i`` (right/left eigenvectors ``v_i``, ``w_i``)
    moves radially to ``rho_max * lambda_i / |lambda_i|`` by the rank-one update
    ``(lambda_i' - lambda_i) v_i w_i^H``; conjugate pairs move together so ``K`` stays
    real and the other modes are untouched. If the eigenvector basis is too
    ill-conditioned for that to land (a defective ``K``), the whole matrix is scaled by
    ``rho_max / rho``, which always does.
    """
    K = np.asarray(K, dtype=np.float64)
    lam, V = np.linalg.eig(K)
    bad = np.abs(lam) > rho_max
    if not bad.any():
        return K.copy()
    try:
        W = np.linalg.inv(V)
    except np.linalg.LinAlgError:
        W = None
    out = K.copy()
    if W is not None:
        shift = (rho_max * lam[bad] / np.abs(lam[bad])) - lam[bad]
        out = K + np.real((V[:, bad] * shift) @ W[bad, :])
    rho = spectral_radius(out)
    if not np.isfinite(rho) or rho > rho_max * (1.0 + 1e-9):
        base = K if not np.isfinite(rho) else out
        out = base * (rho_max / spectral_radius(base))
    return out


def scaled_to_state_units(K_scaled: np.ndarray, std: np.ndarray) -> np.ndarray:
    """``T K_s T^-1``, ``T = diag(std, 1, ..)``: K on ``[x, ..]`` from K on ``[x/std, ..]``."""
    t = np.ones(K_scaled.shape[0])
    t[: std.size] = std
    return K_scaled * t[:, None] / t[None, :]


def state_units_to_scaled(K: np.ndarray, std: np.ndarray) -> np.ndarray:
    """Inverse of :func:`scaled_to_state_units`."""
    t = np.ones(K.shape[0])
    t[: std.size] = std
    return K * t[None, :] / t[:, None]


class DeepKoopmanModel(KoopmanModel):
    """A fitted model with a learned lift ``z = [x, g(x)]`` (plus ``RBF(x)`` if any).

    Subclasses fix ``family`` and whether the fixed RBF block is part of the lift.
    """

    uses_rbf: ClassVar[bool] = False

    def __init__(
        self,
        K: np.ndarray,
        C: np.ndarray,
        encoder: NumpyEncoder,
        rbf: RbfFeatures | None = None,
    ) -> None:
        super().__init__(K, C)
        if self.uses_rbf != (rbf is not None):
            need = "needs" if self.uses_rbf else "takes no"
            raise ValueError(f"the {self.family} model {need} RBF features")
        self.encoder = encoder
        self.rbf = rbf
        n_lift = encoder.n_state + encoder.n_observables + (rbf.n_rbf if rbf else 0)
        if n_lift != self.n_lift:
            raise ValueError(f"the lift has {n_lift} observables but K is {self.K.shape}")

    def lift(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        parts = [x, self.encoder(x)]
        if self.rbf is not None:
            parts.append(self.rbf.transform(x))
        return np.concatenate(parts, axis=-1)

    def to_arrays(self) -> dict[str, np.ndarray]:
        arrays = {"K": self.K, "C": self.C, **self.encoder.to_arrays()}
        if self.rbf is not None:
            arrays["rbf_centers"] = self.rbf.centers
            arrays["rbf_scale_mean"] = self.rbf.scaling.mean
            arrays["rbf_scale_std"] = self.rbf.scaling.std
        return arrays

    def attrs(self) -> dict[str, Any]:
        attrs: dict[str, Any] = {"n_state": self.n_state, **self.encoder.attrs()}
        if self.rbf is not None:
            attrs["eps"] = float(self.rbf.eps)
            attrs["n_rbf"] = self.rbf.n_rbf
        return attrs

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], attrs: dict[str, Any]) -> DeepKoopmanModel:
        rbf = None
        if cls.uses_rbf:
            rbf = RbfFeatures(
                centers=np.asarray(arrays["rbf_centers"], np.float64),
                scaling=StateScaling(
                    mean=np.asarray(arrays["rbf_scale_mean"], np.float64),
                    std=np.asarray(arrays["rbf_scale_std"], np.float64),
                ),
                eps=float(attrs["eps"]),
            )
        return cls(arrays["K"], arrays["C"], NumpyEncoder.from_arrays(arrays, attrs), rbf)
