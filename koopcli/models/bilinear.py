"""Bilinear Koopman models: inputs that act through the lift.

EDMDc's ``z_{t+1} = K z_t + B u_t`` moves every lifted state by the same ``B u`` whatever
the state, but a force acts on an observable ``g(x)`` through ``dg/dx B_x u``, which
depends on where the state is. For a control-affine system the lifted model that keeps this
is bilinear (bilinear EDMDc; Bruder et al. 2021, Folkestad & Burdick 2021)::

    z_{t+1} = K z_t + B u_t + sum_i u_{t,i} N_i z_t,      x_t = C z_t,  z_0 = lift(x_0)

``<base>_bl`` keeps the base model's lift and ``C`` and fits the input term by the same
chunked Gram route as EDMD, on the features ``[z, u, u_1 z, .., u_m z]``:

- ``refit: joint`` (EDMD bases): ``[K B N_1 .. N_m]`` by one relative-ridge least squares,
  so ``<base>_bl`` against ``<base>`` is the bilinear term under the same criterion;
- ``refit: input_term`` (deep bases): ``K`` and ``B`` stay as trained and ``N`` is fitted to
  the one-step residual ``z_{t+1} - K z_t - B u_t``, so the learned dynamics are kept.

- ``refit: auto`` (default): both, each with its input term scaled by every factor of
  ``input_scales`` (``N <- alpha N``), and the candidate with the least multi-step error
  on a seeded subset of training drops is kept (``fit_info`` records which).

``K``'s spectral radius is bounded as for EDMD, but ``A(u) = K + sum_i u_i N_i`` is not: on
the peg a full-force corner of the input box reaches a spectral radius of 1.65 and half the
rollouts of the unscaled joint fit diverge. The scale is chosen on rollouts from each drop's
first state to the end of its window, the error normalised by the training states' standard
deviation, so a bilinear model that does not help its rollouts falls back towards its base
(``input_term`` with ``alpha = 0`` is the base model). For one input vector held fixed the
model is linear, ``A(u)``; the MPC linearises about its last plan.
"""

from __future__ import annotations

from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field, field_validator

from koopcli.models.base import (
    Estimator,
    FitContext,
    FitResult,
    LinearKoopman,
    ModelConfig,
)
from koopcli.models.linear_fit import (
    MIN_RIDGE,
    TrainingData,
    accumulate_gram,
    check_ridge,
    solve_koopman,
)
from koopcli.models.spectral import clip_spectral_radius
from koopcli.observables import Lift, Tree, lift_from_arrays


def input_products(z: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``[u_1 z, .., u_m z]`` of lifted states ``z`` (rows, n) and inputs ``u`` (rows, m):
    (rows, m n), input-major (the columns of ``[N_1 .. N_m]``)."""
    return (u[:, :, None] * z[:, None, :]).reshape(z.shape[0], -1)


class BilinearKoopman(LinearKoopman):
    """``z_{t+1} = K z_t + B u_t + sum_i u_{t,i} N_i z_t``, ``x_t = C z_t``; ``N`` is
    (n_input, n_lift, n_lift). Every :class:`LinearKoopman` method applies, with the input
    term added to each step."""

    kind: ClassVar[str] = "bilinear"

    def __init__(self, K: np.ndarray, C: np.ndarray, lift: Lift, B: np.ndarray,
                 N: np.ndarray) -> None:
        super().__init__(K, C, lift, B)
        self.N = np.asarray(N, dtype=np.float64)
        n, m = self.n_lift, self.n_input
        if m == 0 or self.N.shape != (m, n, n):
            raise ValueError(f"N has shape {self.N.shape}; need ({m}, {n}, {n}) for K "
                             f"{self.K.shape} and B {None if self.B is None else self.B.shape}")
        # z @ Nt -> (rows, m n): sum over i of u_i (N_i z) is one product and a reduction
        self._Nt = np.ascontiguousarray(self.N.transpose(2, 0, 1).reshape(n, m * n))

    def input_term(self, z: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``sum_i u_i N_i z`` for lifted states ``z`` (rows, n) and inputs ``u`` (rows, m)."""
        zn = (z @ self._Nt).reshape(z.shape[0], self.n_input, self.n_lift)
        return np.einsum("ri,rin->rn", u, zn)

    def step_lifted(self, z: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One step from lifted states ``z`` (rows, n) under inputs ``u`` (rows, m)."""
        return z @ self.K.T + u @ self.B.T + self.input_term(z, u)

    def transition(self, u: np.ndarray) -> np.ndarray:
        """``A(u) = K + sum_i u_i N_i`` (n, n) for one input vector ``u`` (m,)."""
        return self.K + np.tensordot(np.asarray(u, float), self.N, axes=1)

    def rollout_lifted(self, z0: np.ndarray, n_steps: int, u: np.ndarray | None = None
                       ) -> np.ndarray:
        u = self.input_steps(u, z0.shape[0], n_steps)
        z = np.empty((z0.shape[0], n_steps + 1, self.n_lift))
        z[:, 0] = z0
        with np.errstate(over="ignore", invalid="ignore"):
            for t in range(n_steps):
                z[:, t + 1] = self.step_lifted(z[:, t], u[:, t])
        return z

    def to_arrays(self) -> Tree:
        return {**super().to_arrays(), "N": self.N}

    @classmethod
    def from_arrays(cls, arrays: Tree, attrs: dict[str, Any]) -> BilinearKoopman:
        lift = lift_from_arrays(arrays.get("lift", {}), attrs["lift"])
        return cls(np.asarray(arrays["K"]), np.asarray(arrays["C"]), lift,
                   np.asarray(arrays["B"]), np.asarray(arrays["N"]))


def relifted_rollout(model: LinearKoopman, x0: np.ndarray, n_steps: int,
                     u: np.ndarray | None) -> np.ndarray:
    """The diagnostic ``x_{t+1} = C step(lift(x_t), u_t)``: the model's one step from the
    re-lifted predicted state, every step (no longer a linear model, so not a Koopman
    prediction). States (n_traj, n_steps + 1, n_state) from ``x0`` (n_traj, n_state)."""
    x0 = np.atleast_2d(np.asarray(x0, float))
    u = model.input_steps(u, x0.shape[0], n_steps)
    x = np.empty((x0.shape[0], n_steps + 1, model.n_state))
    x[:, 0] = x0
    Kt, Ct = model.K.T, model.C.T
    with np.errstate(over="ignore", invalid="ignore"):
        for t in range(n_steps):
            ok = np.all(np.isfinite(x[:, t]), axis=1)
            z = np.full((x0.shape[0], model.n_lift), np.nan)
            if ok.any():
                z[ok] = model.lift.transform(x[ok, t])
            if u is None:
                nxt = z @ Kt
            elif isinstance(model, BilinearKoopman):
                nxt = model.step_lifted(z, u[:, t])
            else:
                nxt = z @ Kt + u[:, t] @ model.B.T
            x[:, t + 1] = nxt @ Ct
    return x


class BilinearConfig(ModelConfig):
    """Hyperparameters of a bilinear fit (``train.<entry>.<base>_bl``)."""

    refit: Literal["auto", "joint", "input_term"] = Field(
        "auto", description="joint: [K B N] by least squares; input_term: the base's K and B "
        "kept, N fitted to their one-step residual; auto: the better of both on training "
        "rollouts")
    ridge: float = Field(
        1e-10, ge=0, description=f"Tikhonov weight relative to the unit-scaled Gram "
        f"diagonal; 0 (exact least squares) or at least {MIN_RIDGE}")
    spectral_radius_max: float | None = Field(
        1.0, gt=0, description="eigenvalues of K beyond this modulus are pulled onto it; "
        "null: K as fitted")
    input_scales: tuple[float, ...] = Field(
        (1.0, 0.5, 0.25, 0.125, 0.0), min_length=1, description="factors alpha of the input "
        "term tried (N <- alpha N); the one with the least training-rollout error is kept")
    n_select_drops: int = Field(100, ge=1, description="training drops (a seeded subset) "
                                "whose rollouts choose the fit and the scale")

    @field_validator("ridge")
    @classmethod
    def _useful_ridge(cls, value: float) -> float:
        return check_ridge(value)


def rollout_error(model: LinearKoopman, x: np.ndarray, u: np.ndarray, length: np.ndarray,
                  std: np.ndarray) -> float:
    """Mean over drops of the RMS normalised state error of the rollout from each drop's
    first state to the end of its window; ``inf`` when a rollout leaves the finite numbers.
    ``x`` (drops, steps, n_state), ``u`` (drops, steps - 1, m), ``length`` (drops,)."""
    with np.errstate(over="ignore", invalid="ignore"):
        pred = model.rollout(x[:, 0], x.shape[1] - 1, u)
        err = np.mean(((pred - x) / std) ** 2, axis=-1)
    inside = np.arange(x.shape[1])[None, :] < length[:, None]
    inside[:, 0] = False
    per_drop = np.sqrt(np.where(inside, err, 0.0).sum(1) / np.maximum(inside.sum(1), 1))
    value = float(np.mean(per_drop))
    return value if np.isfinite(value) else float("inf")


def _bilinear_gram(lift: Lift, data: TrainingData, n_input: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Gram matrices of ``[z, u, u (x) z]`` against ``z'`` over the training pairs, from the
    EDMDc Gram route (one chunk of windows lifted at a time)."""
    n = lift.n_out

    def features(z_now: np.ndarray, u_now: np.ndarray) -> np.ndarray:
        return np.concatenate([z_now, u_now, input_products(z_now, u_now)], axis=1)

    G, A, _ = accumulate_gram(lift, data, features=features)
    if G.shape[0] != n + n_input + n_input * n:
        raise ValueError(f"the bilinear Gram has {G.shape[0]} columns, expected "
                         f"{n + n_input + n_input * n}")
    return G, A


class Bilinear(Estimator):
    """Bilinear EDMDc on the lift of the base model (``context.base``)."""

    Config: ClassVar[type[ModelConfig]] = BilinearConfig
    chunked: ClassVar[bool] = True
    config: BilinearConfig

    def fit(self, data: TrainingData, context: FitContext) -> FitResult:
        base = context.base
        if not isinstance(base, LinearKoopman) or base.B is None:
            raise ValueError("a bilinear model starts from a linear Koopman model with inputs "
                             "(B); train its base on an entry whose simulate block has an "
                             "excitation")
        if data.n_input != base.n_input:
            raise ValueError(f"the training set has {data.n_input} input(s), the base model "
                             f"{base.n_input}")
        if data.n_pairs() == 0:
            raise ValueError("the training windows hold no consecutive pairs")
        G, A = _bilinear_gram(base.lift, data, base.n_input)
        fits: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        modes = ("joint", "input_term") if self.config.refit == "auto" else (self.config.refit,)
        for mode in modes:
            fits[mode] = self._solve(mode, base, G, A)
        rows = np.random.default_rng(context.seed).permutation(len(data.length))
        rows = np.sort(rows[: self.config.n_select_drops])
        x, u = data.rows(rows)
        x, u = np.asarray(x, np.float64), np.asarray(u, np.float64)
        length = np.asarray(data.length, np.int64)[rows]
        inside = np.arange(x.shape[1])[None, :] < length[:, None]
        std = x[inside].std(0)
        std = np.where(std > 0, std, 1.0)
        scores: dict[str, float] = {}
        best: tuple[float, str, float] | None = None
        for mode, (K, B, N) in fits.items():
            for alpha in self.config.input_scales:
                candidate = BilinearKoopman(K, base.C, base.lift, B, alpha * N)
                score = rollout_error(candidate, x, u, length, std)
                scores[f"{mode}@{alpha:g}"] = score
                if best is None or score < best[0]:
                    best = (score, mode, alpha)
        assert best is not None
        score, mode, alpha = best
        K, B, N = fits[mode]
        model = BilinearKoopman(K, base.C, base.lift, B, alpha * N)
        info: dict[str, Any] = {"refit": mode, "input_term_scale": alpha,
                                "selection_error": score,
                                "input_term_norm": float(np.linalg.norm(alpha * N))}
        info.update({f"selection_error[{k}]": v for k, v in scores.items()})
        return FitResult(model=model, info=info)

    def _solve(self, mode: str, base: LinearKoopman, G: np.ndarray, A: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(K, B, N)`` of one refit mode from the bilinear Gram matrices."""
        n, m = base.n_lift, base.n_input
        if mode == "joint":
            M = solve_koopman(G, A, self.config.ridge)
            K, B, Ncols = M[:, :n], M[:, n : n + m], M[:, n + m :]
        else:
            # residual target z' - K z - B u: A_res = W_N^T Z' - W_N^T [Z U] [K B]^T
            KB = np.concatenate([base.K, base.B], axis=1)
            rows = slice(n + m, None)
            A_res = A[rows] - G[rows, : n + m] @ KB.T
            Ncols = solve_koopman(G[rows, rows], A_res, self.config.ridge)
            K, B = base.K, base.B
        if not np.all(np.isfinite(Ncols)) or not np.all(np.isfinite(K)):
            raise ValueError("the bilinear least-squares solve gave non-finite matrices; check "
                             "the data and the lift")
        N = Ncols.reshape(n, m, n).transpose(1, 0, 2)  # column block i is N_i
        if self.config.spectral_radius_max is not None:
            K = clip_spectral_radius(K, self.config.spectral_radius_max)
        return K, B, N
