"""Multi-step refinement of a linear Koopman model: fitted for the rollouts it is scored on.

EDMD minimises the one-step error ``sum ||z_{t+1} - K z_t - B u_t||^2`` while the study
scores rollouts of hundreds of steps, in which the model feeds on its own predictions.
``<base>_ms`` starts from the least-squares ``K`` (and ``B``) of the one-step model
``<base>`` (its artefact: same lift, same ``C``) and lowers the multi-step output error of
eq. (4)'s y-term,

    L = mean_t || (C z_t - x_t) / std ||^2,   z_0 = lift(x_s),  z_{t+1} = K z_t + B u_t,

over rollouts of the training task windows: from each window's first state to its end
(the from-rest task) and from ``starts_per_drop`` states along it for ``horizon`` steps
(prediction from measured states); ``std`` is the training states' standard deviation.

Method: *data as demonstrator* (Venkatraman, Hebert & Bagnell, AAAI 2015), on the lift.
Each iteration rolls the current model out over those problems and adds, for every
predicted lifted state ``z_hat_t``, the pair ``(z_hat_t [, u_t]) -> lift(x_{t+1})``: the
step the model should have taken from where its own rollout put it. ``[K B]`` is then the
relative-ridge least-squares solve (:func:`~koopcli.models.linear_fit.solve_koopman`) over
the one-step pairs plus every pair gathered so far, its eigenvalues beyond
``spectral_radius_max`` pulled onto the circle. Each solve is convex, so no step can blow a
rollout up; gradient steps on ``L`` do (measured on ``block_u``: one Adam step of 2e-5 on
the 228 x 228 ``K`` sends a 300-step rollout to 1e3 times its loss, and L-BFGS with a
line search reached a spectral radius of 737 in two iterations). After each solve the
multi-step loss is measured on held-out training drops; the best model is kept and
``patience`` iterations without a better one end the fit (early stopping). The drops are a
seeded subset read once (``n_drops``), so memory is of that subset whatever the training
set, and the fit is bit-identical on one machine and thread count.
"""

from __future__ import annotations

import time
from typing import Any, ClassVar

import numpy as np
from pydantic import Field, field_validator

from koopcli.models.base import (
    Estimator,
    FitContext,
    FitResult,
    LinearKoopman,
    ModelConfig,
)
from koopcli.models.linear_fit import TrainingData, check_ridge, solve_koopman
from koopcli.models.spectral import clip_spectral_radius, spectral_radius


class MultiStepConfig(ModelConfig):
    """Hyperparameters of the multi-step refinement (``train.<entry>.<base>_ms``)."""

    horizon: int = Field(50, ge=1, description="model steps of the rollouts from states "
                         "along the windows (the measured-state horizons the study scores)")
    from_first: bool = Field(True, description="also roll each window out from its first "
                             "state to its end (the from-rest task)")
    max_window: int | None = Field(
        None, ge=2, description="cap on the samples of a from-first rollout; null: whole window")
    n_drops: int = Field(150, ge=2, description="training drops used (a seeded subset, read "
                         "once); all when the set is smaller")
    val_fraction: float = Field(0.2, gt=0, lt=1,
                                description="share of those drops held out for early stopping")
    starts_per_drop: int = Field(3, ge=0, description="along-window starts per drop")
    max_iters: int = Field(15, ge=1, description="rollout-and-refit iterations at most")
    patience: int = Field(4, ge=1, description="iterations without a better validation loss "
                          "that end the fit")
    min_delta: float = Field(1e-3, ge=0, lt=1, description="relative decrease of the "
                             "validation loss that counts as better")
    rollout_weight: float = Field(0.05, gt=0, description="weight of each gathered rollout "
                                  "pair against a one-step pair")
    rollout_decay: float = Field(0.99, gt=0, le=1, description="a gathered pair t steps into "
                                 "its rollout is weighted rollout_decay**t (1: equal weights)")
    ridge: float = Field(1e-8, ge=0, description="Tikhonov weight of each solve, relative to "
                         "the unit-scaled Gram diagonal (0 or at least 1e-14)")
    spectral_radius_max: float = Field(1.0, gt=0, description="bound on the spectral radius "
                                       "of K after every solve")

    @field_validator("ridge")
    @classmethod
    def _useful_ridge(cls, value: float) -> float:
        return check_ridge(value)


def _windows(data: TrainingData, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray | None,
                                                           np.ndarray]:
    """States, inputs and window lengths of training trajectories ``idx``."""
    x, u = data.rows(idx)
    return np.asarray(x, np.float64), None if u is None else np.asarray(u, np.float64), \
        np.asarray(data.length, np.int64)[idx]


class _Batches:
    """Rollout problems (start states, targets, masks) drawn from a subset of windows."""

    def __init__(self, x: np.ndarray, u: np.ndarray | None, length: np.ndarray,
                 config: MultiStepConfig) -> None:
        self.x, self.u, self.length, self.cfg = x, u, length, config

    def problems(self, rows: np.ndarray, rng: np.random.Generator
                 ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]]:
        """``(x0 (b, n), targets (b, T, n), inputs (b, T, m) | None, mask (b, T))`` groups:
        one from-first group and one along-window group (``T`` steps after the start)."""
        cfg = self.cfg
        out = []
        if cfg.from_first:
            n = self.length[rows]
            if cfg.max_window is not None:
                n = np.minimum(n, cfg.max_window)
            out.append(self._group(rows, np.zeros_like(rows), n - 1))
        if cfg.starts_per_drop:
            r = np.repeat(rows, cfg.starts_per_drop)
            last = self.length[r] - 2  # a start needs one step after it
            start = np.floor(rng.random(r.size) * (np.maximum(last, 0) + 1)).astype(np.int64)
            steps = np.minimum(cfg.horizon, self.length[r] - 1 - start)
            out.append(self._group(r, start, steps))
        return [g for g in out if g[3].any()]

    def _group(self, rows: np.ndarray, start: np.ndarray, steps: np.ndarray):
        T = int(max(steps.max(), 1))
        b, n = rows.size, self.x.shape[-1]
        t = start[:, None] + np.arange(1, T + 1)[None, :]
        mask = np.arange(1, T + 1)[None, :] <= steps[:, None]
        t = np.where(mask, t, start[:, None])
        targets = self.x[rows[:, None], t]
        inputs = None
        if self.u is not None:
            tu = np.where(mask, t - 1, start[:, None])
            inputs = self.u[rows[:, None], np.minimum(tu, self.u.shape[1] - 1)]
        return self.x[rows, start].reshape(b, n), targets, inputs, mask


class MultiStep(Estimator):
    """``<base>_ms``: the one-step fit of ``<base>`` refined on multi-step rollouts."""

    Config: ClassVar[type[ModelConfig]] = MultiStepConfig
    chunked: ClassVar[bool] = True
    config: MultiStepConfig

    def fit(self, data: TrainingData, context: FitContext) -> FitResult:
        base = context.base
        if not isinstance(base, LinearKoopman):
            raise ValueError("a multi-step model refines a fitted linear Koopman model; "
                             "train its base model first")
        if base.n_input and not data.n_input:
            raise ValueError("the base model takes inputs but the training set has none")
        started = time.perf_counter()
        cfg = self.config
        rng = np.random.default_rng(context.seed)
        usable = np.flatnonzero(np.asarray(data.length) >= 2)
        if usable.size < 2:
            raise ValueError("a multi-step fit needs at least 2 training windows of 2 samples")
        chosen = np.sort(rng.choice(usable, size=min(cfg.n_drops, usable.size), replace=False))
        x, u, length = _windows(data, chosen)
        if base.n_input == 0:
            u = None
        n_val = max(1, int(round(cfg.val_fraction * chosen.size)))
        order = rng.permutation(chosen.size)
        val_rows, train_rows = np.sort(order[:n_val]), np.sort(order[n_val:])
        if train_rows.size == 0:
            raise ValueError("no training drops left after the hold-out; raise n_drops")
        batches = _Batches(x, u, length, cfg)
        inside = np.arange(x.shape[1])[None, :] < length[:, None]
        std = x[train_rows][inside[train_rows]].std(axis=0)
        std = np.where(std > 0, std, 1.0)
        train_groups = batches.problems(train_rows, np.random.default_rng([context.seed, 2]))
        val_groups = batches.problems(val_rows, np.random.default_rng([context.seed, 1]))
        lift = base.lift

        def loss(model: LinearKoopman, groups: list) -> float:
            total, count = 0.0, 0
            for x0, targets, inputs, mask in groups:
                pred = model.rollout(x0, mask.shape[1], inputs)[:, 1:]
                err = (pred - targets) / std
                total += float(np.sum((err * err).sum(-1) * mask))
                count += int(mask.sum()) * x.shape[-1]
            return total / max(count, 1)

        G, A, _ = one_step_gram(lift, x[train_rows], None if u is None else u[train_rows],
                                length[train_rows])
        model = _bounded(base.K, base.B, base, cfg.spectral_radius_max)
        first_val = best_val = loss(model, val_groups)
        best, best_iter, bad = model, 0, 0
        history: dict[str, list[float]] = {
            "epoch": [0], "train_loss": [], "val_loss": [first_val],
            "spectral_radius": [spectral_radius(model.K)]}
        stop_reason, it = "max_iters", 0
        for it in range(1, cfg.max_iters + 1):
            sq, count = 0.0, 0
            for group in train_groups:
                g, a, s, c = rollout_gram(model, group, std, cfg.rollout_decay)
                G += cfg.rollout_weight * g
                A += cfg.rollout_weight * a
                sq, count = sq + s, count + c
            history["train_loss"].append(sq / max(count, 1))  # of the model rolled out
            M = solve_koopman(G, A, cfg.ridge)
            if not np.all(np.isfinite(M)):
                stop_reason = "diverged"
                break
            n = lift.n_out
            model = _bounded(M[:, :n], M[:, n:] if M.shape[1] > n else None, base,
                             cfg.spectral_radius_max)
            current = loss(model, val_groups)
            history["epoch"].append(it)
            history["val_loss"].append(current)
            history["spectral_radius"].append(spectral_radius(model.K))
            if context.progress is not None:
                context.progress(it, cfg.max_iters, {"val_loss": current})
            if current < best_val * (1.0 - cfg.min_delta):
                best_val, best, best_iter, bad = current, model, it, 0
            else:
                bad += 1
                if bad >= cfg.patience:
                    stop_reason = "patience"
                    break
        # train_loss[i] is the loss of iterate i (rolled out to gather pairs); the last
        # iterate was only scored on the held-out drops
        if len(history["train_loss"]) < len(history["epoch"]):
            history["train_loss"].append(loss(model, train_groups))
        info: dict[str, Any] = {
            "stop_reason": stop_reason,
            "stopped_epoch": int(it),
            "best_epoch": int(best_iter),
            "initial_val_loss": float(first_val),
            "best_val_loss": float(best_val),
            "n_drops": int(chosen.size),
            "n_val_drops": int(val_rows.size),
        }
        return FitResult(model=best, history=history, info=info,
                         timing={"fit_seconds": time.perf_counter() - started})


def _bounded(K: np.ndarray, B: np.ndarray | None, base: LinearKoopman, rho_max: float
             ) -> LinearKoopman:
    return LinearKoopman(clip_spectral_radius(K, rho_max), base.C, base.lift, B)


def one_step_gram(lift: Any, x: np.ndarray, u: np.ndarray | None, length: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, int]:
    """EDMD(c) Gram matrices ``W^T W`` and ``W^T Z'`` of the one-step pairs of the windows
    ``x[i, :length[i]]`` (``W = [Z U]`` with inputs)."""
    n, m = lift.n_out, 0 if u is None else u.shape[-1]
    G, A, count = np.zeros((n + m, n + m)), np.zeros((n + m, n)), 0
    for i in range(x.shape[0]):
        z = lift.transform(x[i, : length[i]])
        w = z[:-1] if u is None else np.concatenate([z[:-1], u[i, : length[i] - 1]], axis=1)
        G += w.T @ w
        A += w.T @ z[1:]
        count += w.shape[0]
    return G, A, count


def rollout_gram(model: LinearKoopman, group: tuple, std: np.ndarray, decay: float = 1.0
                 ) -> tuple[np.ndarray, np.ndarray, float, int]:
    """Gram matrices of the pairs ``(z_hat_t [, u_t]) -> lift(x_{t+1})`` along the model's
    own rollouts of ``group`` (start states, targets, inputs, mask as ``_Batches`` makes),
    the pair ``t`` steps into its rollout weighted ``decay**t``, and the summed squared
    normalised output error of those rollouts with its count."""
    x0, targets, inputs, mask = group
    T = mask.shape[1]
    z = model.rollout_lifted(model.lift.transform(x0), T, inputs)
    with np.errstate(over="ignore", invalid="ignore"):
        err = (z[:, 1:] @ model.C.T - targets) / std
    sq = float(np.sum((err * err).sum(-1) * mask))
    keep = mask.reshape(-1)
    z_now = z[:, :-1].reshape(-1, z.shape[-1])[keep]
    z_next = model.lift.transform(targets.reshape(-1, targets.shape[-1])[keep])
    if inputs is not None:
        z_now = np.concatenate([z_now, inputs.reshape(-1, inputs.shape[-1])[keep]], axis=1)
    if decay != 1.0:
        steps = np.broadcast_to(np.arange(T), mask.shape).reshape(-1)[keep]
        root = np.sqrt(decay ** steps)[:, None]
        z_now, z_next = z_now * root, z_next * root
    return z_now.T @ z_now, z_now.T @ z_next, sq, int(mask.sum()) * targets.shape[-1]
