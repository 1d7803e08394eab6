"""Multi-step refinement of a linear Koopman model in modal form: ``<base>_ms``.

EDMD minimises the one-step error while the study scores rollouts of hundreds of steps, in
which the model feeds on its own predictions. ``<base>_ms`` starts from the fitted model
``<base>`` (its artefact: the lift, ``C``, ``K`` and ``B``) and fits ``K`` (and ``B``) in modal
form (:mod:`koopcli.models.modal_fit`: ``K = P0 (I + E) D (I + E)^-1 P0^-1`` with every
``|lambda| < 1`` by construction, closed-form rollouts, O(n) per step) on the study's two
uses of a model, scored as ``evaluate`` scores them:

* **from rest**: each training window rolled out from its first state to its end, the
  per-drop RMS of the normalised pose error over the window (``weight_rest``);
* **from measured states**: ``starts_per_drop`` states drawn along each window, rolled
  ``max(horizons)`` steps, the per-start RMS over steps 1..h for each ``h`` in ``horizons``
  (``weight_measured``, shared equally by the horizons).

Each term is divided by the base model's value, so the loss starts at 1 and no term's units
dominate. The pose (``FitContext.pose``, the states the study reports) is scored, each state
divided by its standard deviation over the training windows. A deep lift (an encoder in the
lift: ``dkn``, ``combined``) trains with it end to end when ``train_lift`` is set: the
encoder's weights move with the modes, ``C`` stays ``[I 0]``.

Adam (a learning rate per parameter group), linear warm-up, cosine decay, the gradient
norm clipped. Early stopping on held-out training drops: every ``eval_every`` iterations
the held-out terms are scored; an iterate is kept only if none of them is worse than the
base's (``guard``), and ``patience`` evaluations without a better weighted score end the
fit. When no iterate beats the base, the base model is returned unchanged (``best_epoch``
0), bit for bit. The drops are a seeded subset (``n_drops``) read once; on one machine and
thread count the fit is bit-identical.

Gradient steps on a dense ``K`` were tried first and are not shipped: its eigenvector basis
is ill-conditioned (condition ~1e5 for the peg's ``rbf``), so an equal step on every entry
wrecks it (Adam at 2e-5 on the 228 x 228 ``K`` of ``block_u`` sent a 300-step rollout to 1e3
times its loss). So was *data as demonstrator* (iterated least squares on the model's own
rollouts), which left the peg's ``rbf`` as it was from rest and worse from measured states
(``benchmarks/README.md``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from koopcli.models.base import (
    Estimator,
    FitContext,
    FitResult,
    LinearKoopman,
    ModelConfig,
)
from koopcli.models.linear_fit import TrainingData
from koopcli.models.spectral import clip_spectral_radius, spectral_radius


class MultiStepConfig(ModelConfig):
    """Hyperparameters of the modal multi-step fit (``train.<entry>.<base>_ms``)."""

    device: Literal["auto", "cpu", "cuda"] = Field(
        "auto", description="torch device of the fit; auto = cuda if torch sees a GPU")
    horizons: tuple[int, ...] = Field(
        (10, 20, 50), description="model steps h of the from-measured-state terms (RMS over "
        "steps 1..h after a start; as evaluate.measured.horizons)")
    starts_per_drop: int = Field(4, ge=0, description="states drawn along each training "
                                 "window for the from-measured-state terms")
    weight_rest: float = Field(1.0, ge=0, description="weight of the from-rest term (each "
                               "term is relative to the base model's)")
    weight_measured: float = Field(1.0, ge=0, description="weight of the from-measured-state "
                                   "terms, shared equally by the horizons")
    max_window: int | None = Field(None, ge=2, description="cap on the steps of a from-rest "
                                   "rollout (model steps); null: the whole window")
    n_drops: int = Field(400, ge=2, description="training drops used (a seeded subset, read "
                         "once); all when the set is smaller")
    val_fraction: float = Field(0.2, gt=0, lt=1, description="share of those drops held out "
                                "for early stopping")
    batch_fraction: float = Field(0.25, gt=0, le=1, description="share of the training "
                                  "rollouts drawn (seeded) for each iteration; 1: all of them")
    max_iters: int = Field(400, ge=1, description="Adam iterations at most (of every attempt "
                           "together)")
    eval_every: int = Field(20, ge=1, description="iterations between held-out evaluations")
    patience: int = Field(6, ge=1, description="held-out evaluations without a better score "
                          "that end the fit")
    min_delta: float = Field(1e-3, ge=0, lt=1, description="relative decrease of the "
                             "held-out score that counts as better")
    balance: float = Field(1.0, ge=1, description="exponent p of the power mean of the "
                           "relative terms that is minimised (1: their weighted mean; larger "
                           "p weighs the worst term more, so every term improves together)")
    guard: float = Field(0.0, ge=0, description="a held-out term may exceed the base's by "
                         "this (relative) in a kept iterate (0: never worse than the base)")
    lr_modes: float = Field(1e-3, gt=0, description="Adam learning rate of the eigenvalues "
                            "(decay rates relative, phases in radians over a window)")
    lr_basis: float = Field(1e-3, gt=0, description="Adam learning rate of the basis change E")
    lr_input: float = Field(1e-3, gt=0, description="Adam learning rate of B's change, in "
                            "units of each input column's RMS")
    lr_lift: float = Field(1e-5, gt=0, description="Adam learning rate of a trainable "
                           "(deep) lift's weights")
    backoff: float = Field(0.1, gt=0, lt=1, description="a fit that found no admissible "
                           "iterate (ended, or past the warm-up with a held-out score above "
                           "the base's) starts again from the base with every learning rate "
                           "times this; a third attempt also on every rollout per iteration")
    max_backoffs: int = Field(2, ge=0, description="such restarts at most")
    warmup: int = Field(40, ge=0, description="iterations of linear learning-rate warm-up")
    lr_final_factor: float = Field(0.05, gt=0, le=1, description="final / initial learning "
                                   "rate of the cosine decay")
    grad_clip: float | None = Field(1.0, gt=0, description="clip the gradient's global "
                                    "2-norm to this; null: no clipping")
    train_lift: bool = Field(False, description="train a deep lift's encoder with the modes "
                             "(end to end; measured no better than the lift as trained, and "
                             "unstable above lr_lift 1e-5: benchmarks/README.md); fixed "
                             "dictionaries stay as they are")
    chunk: int = Field(512, ge=1, description="rollouts per forward/backward pass (memory)")
    cond_max: float = Field(1e8, gt=1, description="largest condition number of the "
                            "eigenvector basis; above it the eigenvalues are separated "
                            "(a regularised basis, recorded)")

    @model_validator(mode="after")
    def _check(self) -> MultiStepConfig:
        h = list(self.horizons)
        if not h or min(h) < 1 or any(b <= a for a, b in zip(h, h[1:], strict=False)):
            raise ValueError(f"horizons={h} must be increasing positive step counts")
        if self.weight_rest == 0 and (self.weight_measured == 0 or self.starts_per_drop == 0):
            raise ValueError("weight_rest and weight_measured (with starts_per_drop) are both "
                             "0: nothing to fit")
        return self


@dataclass
class Problems:
    """The rollouts a fit scores: ``train`` and ``val`` groups by name (``rest``,
    ``measured``), the normalisation of the scored outputs and the drops they came from."""

    train: dict[str, Any]
    val: dict[str, Any]
    inv_std: np.ndarray
    """(J,) 1 / standard deviation of each scored output over the training windows."""
    n_drops: int
    n_val_drops: int
    window: float
    """Median training window, model steps (the phase unit of the modes)."""


def _groups(x: np.ndarray, u: np.ndarray | None, length: np.ndarray, cfg: MultiStepConfig,
            pose: list[int], rng: np.random.Generator) -> dict[str, Any]:
    """The from-rest and from-measured-state rollouts of windows ``x[i, :length[i]]``
    (states (n, n_steps, n_state), inputs (n, n_steps - 1, m) or None)."""
    from koopcli.models.modal_fit import Group

    def cut(rows: np.ndarray, start: np.ndarray, steps: np.ndarray, n_steps: int,
            horizons: tuple[int, ...] | None) -> Group:
        t = np.arange(1, n_steps + 1)[None, :]
        mask = t <= steps[:, None]
        idx = np.where(mask, start[:, None] + t, start[:, None])
        target = x[rows[:, None], idx][..., pose]
        inputs = None
        if u is not None:
            iu = np.where(mask, idx - 1, start[:, None])
            inputs = u[rows[:, None], np.minimum(iu, u.shape[1] - 1)]
        return Group(x[rows, start], target, mask, inputs, horizons)

    out: dict[str, Any] = {}
    rows = np.arange(x.shape[0])
    if cfg.weight_rest > 0:
        steps = length - 1
        if cfg.max_window is not None:
            steps = np.minimum(steps, cfg.max_window)
        out["rest"] = cut(rows, np.zeros_like(rows), steps, int(steps.max()), None)
    if cfg.weight_measured > 0 and cfg.starts_per_drop > 0:
        r = np.repeat(rows, cfg.starts_per_drop)
        last = length[r] - 2  # a start needs one step after it
        start = np.floor(rng.random(r.size) * (np.maximum(last, 0) + 1)).astype(np.int64)
        steps = np.minimum(max(cfg.horizons), length[r] - 1 - start)
        out["measured"] = cut(r, start, steps, max(cfg.horizons), cfg.horizons)
    return out


def build_problems(data: TrainingData, with_inputs: bool, cfg: MultiStepConfig,
                   pose: list[int], rng: np.random.Generator) -> Problems:
    """A seeded subset of ``cfg.n_drops`` training windows (read once), split into fitting
    and held-out drops, and their rollouts (:func:`_groups`)."""
    length_all = np.asarray(data.length, np.int64)
    usable = np.flatnonzero(length_all >= 2)
    if usable.size < 2:
        raise ValueError("a multi-step fit needs at least 2 training windows of 2 samples")
    chosen = np.sort(rng.choice(usable, size=min(cfg.n_drops, usable.size), replace=False))
    x, u = data.rows(chosen)
    x = np.asarray(x, np.float64)
    u = None if (u is None or not with_inputs) else np.asarray(u, np.float64)
    length = length_all[chosen]
    n_val = max(1, int(round(cfg.val_fraction * chosen.size)))
    order = rng.permutation(chosen.size)
    val_rows, fit_rows = np.sort(order[:n_val]), np.sort(order[n_val:])
    if fit_rows.size == 0:
        raise ValueError("no training drops left after the hold-out; raise n_drops")
    inside = np.arange(x.shape[1])[None, :] < length[:, None]
    std = x[fit_rows][inside[fit_rows]][:, pose].std(axis=0)
    std = np.where(std > 0, std, 1.0)

    def part(rows: np.ndarray, seed: int) -> dict[str, Any]:
        return _groups(x[rows], None if u is None else u[rows], length[rows], cfg, pose,
                       np.random.default_rng([int(rng.integers(2**31)), seed]))

    train, val = part(fit_rows, 0), part(val_rows, 1)
    return Problems(train, val, 1.0 / std, int(fit_rows.size), int(val_rows.size),
                    float(np.median(length[fit_rows])))


class MultiStep(Estimator):
    """``<base>_ms``: the fit of ``<base>`` refined on multi-step rollouts in modal form."""

    Config: ClassVar[type[ModelConfig]] = MultiStepConfig
    chunked: ClassVar[bool] = True
    config: MultiStepConfig

    def fit(self, data: TrainingData, context: FitContext) -> FitResult:
        base = context.base
        if not isinstance(base, LinearKoopman) or getattr(base, "kind", "") != "linear":
            raise ValueError("a multi-step model refines a fitted linear Koopman model; "
                             "train its base model first")
        if base.n_input and not data.n_input:
            raise ValueError("the base model takes inputs but the training set has none")
        started = time.perf_counter()
        cfg = self.config
        pose = list(context.pose) if context.pose is not None else list(range(base.n_state))
        problems = build_problems(data, base.n_input > 0, cfg, pose,
                                  np.random.default_rng(context.seed))
        from koopcli.models.modal import decompose

        try:
            form = decompose(base.K, cond_max=cfg.cond_max)
        except ValueError as exc:
            raise ValueError(f"{exc}; no modal form to refine") from None
        from koopcli.models.modal_fit import refine

        fitted, history, info = refine(base, form, problems, cfg, context, pose)
        info |= {
            "n_drops": problems.n_drops, "n_val_drops": problems.n_val_drops,
            "modal_n_real": form.n_real, "modal_n_pair": form.n_pair,
            "modal_condition": form.condition(), "modal_separation": form.delta,
            "modal_change": form.change,
        }
        if fitted is None:  # no iterate beat the base: the base, bit for bit
            model: LinearKoopman = base
        else:
            model = fitted
            if spectral_radius(model.K) > 1.0:  # round-off of the export (cond(P) eps)
                model = LinearKoopman(clip_spectral_radius(model.K, 1.0), model.C, model.lift,
                                      model.B)
        info["spectral_radius"] = spectral_radius(model.K)
        return FitResult(model=model, history=history, info=info,
                         timing={"fit_seconds": time.perf_counter() - started})
