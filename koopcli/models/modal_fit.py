"""Multi-step fit of a Koopman model in modal form (torch): stable by construction, O(n) a step.

From a fitted :class:`~koopcli.models.base.LinearKoopman` ``(K, B, C, lift)``, write
``K = P0 D0 P0^-1`` (:func:`koopcli.models.modal.decompose`) and fit

    K = P0 (I + E) D (I + E)^-1 P0^-1,        B = B0 + P0 dB,

with ``D`` block-diagonal: real modes ``sign exp(-softplus(nu))`` and pairs
``exp(-softplus(nu) +- i (phi0 + theta / T_s))``, so every ``|lambda| < 1`` whatever the
parameters, and ``C`` and the lift kept (a deep lift may train too: ``z0`` then depends on
the encoder). The basis moves relative to ``P0`` (``I + E``, ``E = 0`` at the start), so the
conditioning of ``P0`` is frozen into precomputed coordinates ``q0 = P0^-1 z0`` and ``C P0``
instead of being amplified by every step. ``theta / T_s`` puts a phase step in units of
the phase over ``T_s`` steps (the rollout length), so an Adam step of ``lr`` moves a mode's
phase at the end of a rollout by about ``lr``; ``softplus(nu)`` (the decay rate) moves by a
relative ``lr``.

Rollouts are closed-form: ``x_t = W D^t r0`` with ``r0 = (I+E)^-1 q0`` and ``W = C P0 (I+E)``
(every step at once, a product with the mode powers), plus the forced response
``sum_{s<t} W D^{t-1-s} B~ u_s`` as a causal convolution of the inputs with the impulse
response (by FFT). Nothing in the fit is random; on one machine and thread count it is
bit-identical.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn

from koopcli.models.modal import ModalForm


def _softplus_inv(tau: np.ndarray) -> np.ndarray:
    """``nu`` with ``softplus(nu) = tau`` (tau > 0)."""
    tau = np.asarray(tau, float)
    return np.where(tau > 20.0, tau, np.log(np.expm1(np.minimum(tau, 20.0))))


class ModalKoopman(nn.Module):
    """The parameters of a modal Koopman model and its closed-form rollouts.

    Shapes: ``n`` lifted, ``J`` outputs (rows of ``C`` kept), ``m`` inputs. ``W0 = C_J P0``
    (J, n); ``Bq0 = P0^-1 B0`` (n, m) or None.
    """

    def __init__(self, form: ModalForm, W0: np.ndarray, Bq0: np.ndarray | None,
                 phase_scale: float, dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        kw = {"dtype": dtype}
        self.n_real, self.n_pair, n = form.n_real, form.n_pair, form.n
        self.phase_scale = float(phase_scale)
        self.register_buffer("sign", torch.as_tensor(form.sign, **kw))
        self.register_buffer("phi0", torch.as_tensor(form.phi, **kw))
        self.register_buffer("W0", torch.as_tensor(W0, **kw))
        self.register_buffer("eye", torch.eye(n, **kw))
        self.nu_real = nn.Parameter(torch.as_tensor(_softplus_inv(form.tau), **kw))
        self.nu_pair = nn.Parameter(torch.as_tensor(_softplus_inv(form.tau_pair), **kw))
        self.theta = nn.Parameter(torch.zeros(self.n_pair, **kw))
        self.E = nn.Parameter(torch.zeros(n, n, **kw))
        self.n_input = 0 if Bq0 is None else int(Bq0.shape[1])
        if Bq0 is not None:
            self.register_buffer("Bq0", torch.as_tensor(Bq0, **kw))
            # dB in units of each input column's RMS, so its Adam step is relative
            scale = np.sqrt(np.mean(np.asarray(Bq0) ** 2, axis=0))
            self.register_buffer("b_scale", torch.as_tensor(np.where(scale > 0, scale, 1.0),
                                                            **kw))
            self.dB = nn.Parameter(torch.zeros(n, self.n_input, **kw))

    # -- the parameters as a model ----------------------------------------------------------
    def eigen(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Decay rates ``tau_real`` (n_real,), ``tau_pair``, phases ``phi`` (n_pair,), and
        the real modes' signs."""
        tau_r = nn.functional.softplus(self.nu_real)
        tau_c = nn.functional.softplus(self.nu_pair)
        phi = self.phi0 + self.theta * self.phase_scale
        return tau_r, tau_c, phi, self.sign

    def basis(self) -> torch.Tensor:
        """``I + E`` (n, n)."""
        return self.eye + self.E

    def input_matrix(self) -> torch.Tensor | None:
        """``Bq = P0^-1 B`` (n, m) in the P0 coordinates, or None."""
        if not self.n_input:
            return None
        return self.Bq0 + self.dB * self.b_scale

    def powers(self, steps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Mode powers at ``steps`` (T,): real (n_real, T), pair cos and sin (n_pair, T)."""
        tau_r, tau_c, phi, sign = self.eigen()
        t = steps.to(tau_r.dtype)[None, :]
        odd = (steps % 2 == 1)[None, :]
        flip = torch.where(odd & (sign[:, None] < 0), -1.0, 1.0).to(tau_r.dtype)
        real = flip * torch.exp(-tau_r[:, None] * t)
        mag = torch.exp(-tau_c[:, None] * t)
        ang = phi[:, None] * t
        return real, mag * torch.cos(ang), mag * torch.sin(ang)

    def response(self, c: torch.Tensor, W: torch.Tensor,
                 pw: tuple[torch.Tensor, torch.Tensor, torch.Tensor]) -> torch.Tensor:
        """``y[N, t, j] = sum_k W[j, k] (D^t c_N)_k`` for modal coefficients ``c`` (N, n)
        at the steps of ``pw`` (:meth:`powers`): (N, T, J).

        One product ``c @ G`` with ``G`` (n, J T) the outputs of each mode at each step: for a
        pair, ``a`` gives ``W_a cos - W_b sin`` and ``b`` gives ``W_b cos + W_a sin``."""
        nr, nc = self.n_real, self.n_pair
        wr, wa, wb = W[:, :nr], W[:, nr:nr + nc], W[:, nr + nc:]
        real, cos, sin = pw
        J, T = W.shape[0], real.shape[1] if nr else cos.shape[1]
        G = torch.cat([wr.T[:, :, None] * real[:, None, :],
                       wa.T[:, :, None] * cos[:, None, :] - wb.T[:, :, None] * sin[:, None, :],
                       wb.T[:, :, None] * cos[:, None, :] + wa.T[:, :, None] * sin[:, None, :]])
        return (c @ G.reshape(-1, J * T)).reshape(c.shape[0], J, T).transpose(1, 2)

    def rollout(self, q0: torch.Tensor, n_steps: int, u: torch.Tensor | None = None
                ) -> torch.Tensor:
        """Outputs at steps 1..n_steps from P0-coordinates ``q0`` (N, n) under inputs ``u``
        (N, n_steps, m): (N, n_steps, J)."""
        IE = self.basis()
        r0 = torch.linalg.solve(IE, q0.T).T
        W = self.W0 @ IE
        steps = torch.arange(1, n_steps + 1, device=q0.device)
        y = self.response(r0, W, self.powers(steps))
        if self.n_input and u is not None:
            Bt = torch.linalg.solve(IE, self.input_matrix())  # (n, m) in the r coordinates
            h = self.response(Bt.T, W, self.powers(steps - 1))  # (m, T, J): tau = 0..T-1
            y = y + causal_convolution(h, u[:, :n_steps])
        return y

    # -- export --------------------------------------------------------------------------
    def export(self, P0: np.ndarray, B0: np.ndarray | None) -> tuple[np.ndarray,
                                                                   np.ndarray | None]:
        """``K`` (n, n) and ``B`` (n, m) in the lifted coordinates, float64."""
        from koopcli.models.modal import assemble, block_matrix

        with torch.no_grad():
            tau_r, tau_c, phi, sign = (v.double().cpu().numpy() for v in self.eigen())
            IE = self.basis().double().cpu().numpy()
            dB = None if not self.n_input else (self.dB * self.b_scale).double().cpu().numpy()
        D = block_matrix(sign * np.exp(-tau_r), np.exp(-tau_c), phi)
        K = assemble(P0 @ IE, D)
        B = None if B0 is None else B0 + P0 @ dB
        return K, B


def causal_convolution(h: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """``y[N, t, j] = sum_i sum_{tau <= t} h[i, tau, j] u[N, t - tau, i]`` for ``h`` (m, T, J)
    and ``u`` (N, T, m): (N, T, J), by FFT (zero-padded, so not circular)."""
    T = u.shape[1]
    L = 1 << max(1, (2 * T - 1).bit_length())
    U = torch.fft.rfft(u, n=L, dim=1)  # (N, F, m)
    H = torch.fft.rfft(h, n=L, dim=1)  # (m, F, J)
    Y = torch.einsum("nfi,ifj->nfj", U, H)
    return torch.fft.irfft(Y, n=L, dim=1)[:, :T]


# --- the problems and the loss -------------------------------------------------------------


@dataclass
class Group:
    """Rollouts of one kind: start states, targets and masks.

    ``x0`` (N, n_state) start states; ``q0`` (N, n) their P0 coordinates (None while a
    trainable lift is in use); ``target`` (N, T, J) the true outputs after each start;
    ``mask`` (N, T) the steps inside the window; ``u`` (N, T, m) inputs or None.
    ``horizons``: None scores the whole mask (RMS over it), else one RMS per horizon ``h``
    over steps 1..h on the rows whose window holds all ``h`` steps.
    """

    x0: np.ndarray
    target: np.ndarray
    mask: np.ndarray
    u: np.ndarray | None
    horizons: tuple[int, ...] | None
    q0: np.ndarray | None = None
    z0: np.ndarray | None = None
    """(N, n) the base lift of ``x0`` (its fixed observables, for a trainable lift)."""

    @property
    def n(self) -> int:
        return int(self.x0.shape[0])

    @property
    def n_steps(self) -> int:
        return int(self.mask.shape[1])

    def keys(self, name: str) -> list[str]:
        return [name] if self.horizons is None else [f"{name}_h{h}" for h in self.horizons]


def group_terms(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor,
                horizons: tuple[int, ...] | None, inv_std: torch.Tensor
                ) -> list[tuple[torch.Tensor, int]]:
    """Per term ``(sum over rows of the per-row RMS, row count)`` of normalised output errors
    (the evaluation's statistic: the RMS over a rollout's steps, then the mean over rows)."""
    with torch.no_grad():
        finite = torch.isfinite(pred).all(-1) | ~mask
    err = torch.where(mask[..., None], (pred - target) * inv_std, torch.zeros_like(pred))
    sq = (err * err).mean(-1)  # (N, T)
    out = []
    if horizons is None:
        count = mask.sum(1)
        rows = count > 0
        rms = torch.sqrt(sq.sum(1)[rows] / count[rows] + 1e-300)
        out.append((rms.sum(), int(rows.sum())))
    else:
        for h in horizons:
            if h > mask.shape[1]:
                out.append((sq.sum() * 0.0, 0))
                continue
            rows = mask[:, h - 1]
            rms = torch.sqrt(sq[rows, :h].mean(1) + 1e-300)
            out.append((rms.sum(), int(rows.sum())))
    if not bool(finite.all()):
        out = [(s * math.inf, c) for s, c in out]
    return out


@dataclass
class FitSettings:
    """What :func:`fit_modal` needs beyond the model and the problems."""

    max_iters: int
    lr_modes: float
    lr_basis: float
    lr_input: float
    lr_lift: float
    warmup: int
    lr_final_factor: float
    grad_clip: float | None
    eval_every: int
    patience: int
    min_delta: float
    weights: dict[str, float]
    chunk: int
    guard: float
    """A held-out term may rise at most this (relative) above the base's for an iterate to
    be kept (0: never worse than the base on any term)."""
    power: float = 1.0
    """Exponent of the power mean of the relative terms (1: the weighted mean)."""
    batch_fraction: float = 1.0
    """Share of each group's training rows drawn for an iteration (1: every row)."""
    backoff: float = 0.1
    """Factor of the learning rates of the attempts after the first (the second on the same
    share of rollouts, the third on every rollout)."""
    max_backoffs: int = 2
    """Restarts from the base at most."""
    seed: int = 0
    """Seed of the row draws."""


@dataclass
class FitOutcome:
    """The best iterate's state, the history and why the fit stopped."""

    state: dict[str, torch.Tensor] | None
    """Parameters of the best iterate; None when the base (iterate 0) was kept."""
    best_iter: int
    stop_reason: str
    iters: int
    history: dict[str, list[float]] = field(default_factory=dict)
    base_terms: dict[str, float] = field(default_factory=dict)
    best_terms: dict[str, float] = field(default_factory=dict)
    backoffs: int = 0
    """Times the fit started again from the base with its learning rates times ``backoff``."""


EXACT = 1e-9
"""A normalised RMS error below this is exact to the fit: nothing left to refine."""

LiftFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
"""``q0 = lift_fn(x0, z0)``: P0 coordinates (N, n) of start states ``x0`` (N, n_state) whose
base lift is ``z0`` (N, n) (the trainable part replaced)."""


_FIELDS = ("x0", "q0", "z0", "target", "mask", "u")


class _Data:
    """One group as tensors on the device, rows sorted by their scored steps (longest first),
    so a chunk rolls out only as far as its longest row (a from-rest window is 35-100 % of
    the longest)."""

    def __init__(self, g: Group, dtype: torch.dtype, device: torch.device) -> None:
        kw = {"dtype": dtype, "device": device}
        self.horizons = g.horizons
        order = np.argsort(-g.mask.sum(1), kind="stable")
        for name in _FIELDS:
            value = getattr(g, name)
            if value is None:
                setattr(self, name, None)
            elif name == "mask":
                self.mask = torch.as_tensor(value[order], device=device)
            else:
                setattr(self, name, torch.as_tensor(value[order], **kw))
        self.steps = g.mask.sum(1)[order]

    @property
    def n(self) -> int:
        return int(self.x0.shape[0])

    def keys(self, name: str) -> list[str]:
        return [name] if self.horizons is None else [f"{name}_h{h}" for h in self.horizons]

    def subset(self, rows: np.ndarray) -> _Data:
        """The rows ``rows`` (sorted, so still longest first)."""
        out = object.__new__(_Data)
        out.horizons = self.horizons
        idx = torch.as_tensor(rows, device=self.x0.device)
        for name in _FIELDS:
            value = getattr(self, name)
            setattr(out, name, None if value is None else value[idx])
        out.steps = self.steps[rows]
        return out

    def count(self, key: str, name: str) -> int:
        """Rows scored in term ``key`` of this group (named ``name``)."""
        keys = self.keys(name)
        if self.horizons is None:
            return int((self.steps > 0).sum())
        h = self.horizons[keys.index(key)]
        return int((self.steps >= h).sum())

    def chunks(self, size: int) -> list[tuple[slice, int]]:
        """Row slices of at most ``size`` rows and the steps each must roll out."""
        if self.horizons is None:
            size = min(size, 128)  # windows of many lengths: tighter chunks
        out = []
        for i in range(0, self.n, size):
            sl = slice(i, min(i + size, self.n))
            out.append((sl, max(int(self.steps[sl].max()), 1)))
        return out


def _terms(model: ModalKoopman, data: dict[str, _Data], inv_std: torch.Tensor, chunk: int,
           lift_fn: LiftFn | None, backward_scale: dict[str, float] | None = None
           ) -> dict[str, float]:
    """Every term's mean (per-row RMS averaged over rows), by chunks of rows. With
    ``backward_scale`` (term -> weight / (base value x row count)), each chunk's weighted
    terms are back-propagated (gradients accumulate over chunks)."""
    sums: dict[str, float] = {}
    counts: dict[str, int] = {}
    for name, d in data.items():
        keys = d.keys(name)
        for sl, T in d.chunks(chunk):
            q0 = d.q0[sl] if lift_fn is None else lift_fn(d.x0[sl], d.z0[sl])
            u = None if d.u is None else d.u[sl, :T]
            pred = model.rollout(q0, T, u)
            terms = group_terms(pred, d.target[sl, :T], d.mask[sl, :T], d.horizons, inv_std)
            if backward_scale is not None:
                total = sum(s * backward_scale.get(k, 0.0) for k, (s, _) in zip(keys, terms,
                                                                        strict=True))
                if torch.is_tensor(total) and total.requires_grad and torch.isfinite(total):
                    total.backward()
            for k, (s, c) in zip(keys, terms, strict=True):
                sums[k] = sums.get(k, 0.0) + float(s.detach())
                counts[k] = counts.get(k, 0) + c
    return {k: (sums[k] / counts[k] if counts[k] else math.nan) for k in sums}


class Adam:
    """Adam (Kingma & Ba) over parameter groups, each with its own ``lr``: the update of
    ``torch.optim.Adam`` (bias-corrected moments, ``eps`` outside the square root), written
    out because constructing torch's optimiser imports its compiler stack (about 1.3 s of CPU
    a stage)."""

    def __init__(self, groups: list[dict[str, Any]], betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-8) -> None:
        self.param_groups = groups
        self.betas, self.eps, self.t = betas, eps, 0
        self.state = {id(p): (torch.zeros_like(p), torch.zeros_like(p))
                      for g in groups for p in g["params"]}

    def zero_grad(self) -> None:
        for g in self.param_groups:
            for p in g["params"]:
                p.grad = None

    @torch.no_grad()
    def step(self) -> None:
        self.t += 1
        b1, b2 = self.betas
        c1, c2 = 1.0 - b1 ** self.t, 1.0 - b2 ** self.t
        for g in self.param_groups:
            for p in g["params"]:
                if p.grad is None:
                    continue
                m, v = self.state[id(p)]
                m.mul_(b1).add_(p.grad, alpha=1.0 - b1)
                v.mul_(b2).addcmul_(p.grad, p.grad, value=1.0 - b2)
                p.addcdiv_(m, (v / c2).sqrt_().add_(self.eps), value=-g["lr"] / c1)


def _composite(terms: dict[str, float], base: dict[str, float], weights: dict[str, float],
               power: float = 1.0) -> float:
    """The weighted power mean ``(sum_k w_k r_k^p / sum_k w_k)^(1/p)`` of the terms relative
    to the base's, ``r_k = terms[k] / base[k]`` (``p = 1``: the weighted mean; larger ``p``
    leans towards the worst term)."""
    total = wsum = 0.0
    for k, w in weights.items():
        if k in terms and base.get(k, 0.0) > 0 and math.isfinite(base[k]):
            total += w * (terms[k] / base[k]) ** power
            wsum += w
    return (total / wsum) ** (1.0 / power) if wsum else math.nan


def _gradient_scale(terms: dict[str, float], base: dict[str, float],
                    weights: dict[str, float], counts: dict[str, int], power: float
                    ) -> dict[str, float]:
    """Per term, the factor of its summed per-row RMS in the backward pass: the derivative of
    :func:`_composite` at ``terms`` divided by the term's base value and row count."""
    ratio = {k: terms[k] / base[k] for k in weights
             if base.get(k, 0.0) > 0 and math.isfinite(base[k]) and math.isfinite(terms[k])}
    wsum = sum(weights[k] for k in ratio) or 1.0
    mean = sum(weights[k] * r ** power for k, r in ratio.items()) / wsum
    outer = mean ** (1.0 / power - 1.0) if mean > 0 else 1.0
    return {k: (weights[k] / wsum * r ** (power - 1.0) * outer / (base[k] * counts[k])
                if counts.get(k) else 0.0) for k, r in ratio.items()}


def fit_modal(
    model: ModalKoopman,
    train: dict[str, Group],
    val: dict[str, Group],
    inv_std: np.ndarray,
    settings: FitSettings,
    lift_fn: LiftFn | None = None,
    lift_params: Sequence[nn.Parameter] = (),
    progress: Callable[[int, int, dict[str, float]], None] | None = None,
) -> FitOutcome:
    """Adam on the weighted, base-relative rollout terms of ``train``; early stopping on
    ``val`` (every ``eval_every`` iterations; ``patience`` evaluations without a score better
    by ``min_delta`` end it); the kept iterate is the best *admissible* one, with no held-out
    term worse than the base's by more than ``guard``. Linear warm-up over ``warmup``
    iterations, then a cosine decay to ``lr_final_factor`` x lr."""
    s = settings
    p = next(model.parameters())
    dtype, device = p.dtype, p.device
    tdata = {k: _Data(g, dtype, device) for k, g in train.items()}
    vdata = {k: _Data(g, dtype, device) for k, g in val.items()}
    inv = torch.as_tensor(inv_std, dtype=dtype, device=device)
    groups = [
        {"params": [model.nu_real, model.nu_pair, model.theta], "lr": s.lr_modes},
        {"params": [model.E], "lr": s.lr_basis},
    ]
    if model.n_input:
        groups.append({"params": [model.dB], "lr": s.lr_input})
    if lift_params:
        groups.append({"params": list(lift_params), "lr": s.lr_lift})
    opt = Adam(groups)
    base_lr = [g["lr"] for g in opt.param_groups]

    with torch.no_grad():
        base_train = _terms(model, tdata, inv, s.chunk, lift_fn)
        base_val = _terms(model, vdata, inv, s.chunk, lift_fn)
    # a term the base already gets right (normalised error below EXACT) is left out: its
    # relative change is round-off
    weights = {k: w for k, w in s.weights.items()
               if w > 0 and base_train.get(k, 0.0) > EXACT and base_val.get(k, 0.0) > EXACT}
    if not weights:
        return FitOutcome(None, 0, "exact", 0, {"epoch": [0], "train_loss": [1.0],
                                                "val_loss": [1.0], "admissible": [1.0]},
                          base_val, dict(base_val))
    # "admissible": no held-out term worse than the base's (by more than the guard)
    history: dict[str, list[float]] = {"epoch": [0], "train_loss": [1.0], "val_loss": [1.0],
                                       "admissible": [1.0], "lr": [0.0], "lr_scale": [1.0],
                                       "batch_fraction": [s.batch_fraction],
                                       "spectral_radius": [_radius(model)]}
    for k in base_val:
        history[f"val_{k}"] = [base_val[k]]
    start = {k: v.detach().clone() for k, v in model.state_dict().items()}
    start_lift = [q.detach().clone() for q in lift_params]
    best = {"val": 1.0, "iter": 0, "state": None, "terms": dict(base_val)}
    done, lr_scale, attempt, fraction = 0, 1.0, 0, s.batch_fraction
    while True:
        reason, done = _attempt(model, opt, base_lr, lr_scale, fraction, done, s, tdata,
                                vdata, inv, lift_fn, lift_params, base_train, base_val,
                                weights, history, best,
                                np.random.default_rng([s.seed, attempt]), progress)
        if best["iter"] > 0 or attempt >= s.max_backoffs \
                or s.max_iters - done < s.warmup + s.eval_every:
            break
        # nothing admissible (the held-out score rose, or a term got worse): start again
        # from the base with smaller steps
        with torch.no_grad():
            model.load_state_dict(start)
            for q, q0 in zip(lift_params, start_lift, strict=True):
                q.copy_(q0)
        opt = Adam(opt.param_groups)
        attempt += 1
        # smaller steps first; then every rollout in every step too: the gradient noise of a
        # share was measured to spoil the most precise term (the block's h = 10, 0.04 % of
        # its range) while the others improve
        lr_scale = s.backoff
        fraction = s.batch_fraction if attempt == 1 else 1.0
    stop = "no admissible iterate" if reason == "backoff" else reason
    return FitOutcome(best["state"], int(best["iter"]), stop, done, history, base_val,
                      best["terms"], attempt)


def _attempt(model: ModalKoopman, opt: Adam, base_lr: list[float], lr_scale: float,
             fraction: float, done: int, s: FitSettings, tdata: dict[str, _Data],
             vdata: dict[str, _Data], inv: torch.Tensor, lift_fn: LiftFn | None,
             lift_params: Sequence[nn.Parameter],
             base_train: dict[str, float], base_val: dict[str, float],
             weights: dict[str, float], history: dict[str, list[float]],
             best: dict[str, Any], rng: np.random.Generator,
             progress: Callable[[int, int, dict[str, float]], None] | None
             ) -> tuple[str, int]:
    """One run of the schedule at ``lr_scale`` x the learning rates on a ``fraction`` of the
    training rollouts per iteration, its iterations counted from ``done``; updates
    ``history`` and ``best`` (the best admissible iterate). Returns why it ended
    (``max_iters``, ``patience``, ``diverged``, or ``backoff``: past the warm-up the held-out
    score is above the base's and nothing admissible was found, so the attempt is cut short)
    and the iterations counted so far."""

    n_iters = s.max_iters - done  # the attempts share one budget of iterations

    def lr_factor(it: int) -> float:
        if it <= s.warmup:
            return it / max(s.warmup, 1)
        frac = (it - s.warmup) / max(n_iters - s.warmup, 1)
        return s.lr_final_factor + (1 - s.lr_final_factor) * 0.5 * (1 + math.cos(math.pi * frac))

    terms = dict(base_train)  # the last training terms, where the gradient is weighted
    watched, bad = 1.0, 0  # the best held-out score of this attempt, admissible or not
    found = best["iter"] > 0
    for it in range(1, n_iters + 1):
        f = lr_factor(it) * lr_scale
        for g, lr in zip(opt.param_groups, base_lr, strict=True):
            g["lr"] = lr * f
        opt.zero_grad()
        batch = tdata
        if fraction < 1.0:  # a seeded share of each group's rows
            batch = {k: d.subset(np.sort(rng.choice(d.n, max(1, round(fraction * d.n)),
                                                    replace=False)))
                     for k, d in tdata.items()}
        # weighted at the last iteration's terms (the power mean's gradient, one step late)
        scale = _gradient_scale(terms, base_train, weights, _counts(batch), s.power)
        terms = _terms(model, batch, inv, s.chunk, lift_fn, backward_scale=scale)
        train_loss = _composite(terms, base_train, weights, s.power)
        if not math.isfinite(train_loss):
            return "diverged", done + it
        if s.grad_clip is not None:
            nn.utils.clip_grad_norm_([q for g in opt.param_groups for q in g["params"]],
                                     s.grad_clip)
        opt.step()
        if it % s.eval_every and it != n_iters:
            continue
        with torch.no_grad():
            vterms = _terms(model, vdata, inv, s.chunk, lift_fn)
        current = _composite(vterms, base_val, weights, s.power)
        guarded = all(vterms[k] <= base_val[k] * (1 + s.guard) for k in weights
                      if k in vterms and math.isfinite(base_val[k]))
        row = {"epoch": done + it, "train_loss": train_loss, "val_loss": current,
               "admissible": float(guarded), "lr": base_lr[0] * f, "lr_scale": lr_scale,
               "batch_fraction": fraction, "spectral_radius": _radius(model)}
        for k, v in row.items():
            history[k].append(v)
        for k in base_val:
            history[f"val_{k}"].append(vterms.get(k, math.nan))
        if progress is not None:
            progress(done + it, s.max_iters, {"val_loss": current})
        # the fit goes on while the held-out score improves (admissible or not); the kept
        # iterate is the best admissible one
        if math.isfinite(current) and current < watched * (1 - s.min_delta):
            watched, bad = current, 0
        else:
            bad += 1
        if math.isfinite(current) and guarded and current < best["val"] * (1 - s.min_delta):
            best.update(val=current, iter=done + it, terms=dict(vterms),
                        state={k: v.detach().clone() for k, v in model.state_dict().items()}
                        | {f"lift.{i}": q.detach().clone() for i, q in enumerate(lift_params)})
            found = True
        if not found and it >= s.warmup and not current <= 1.0:
            return "backoff", done + it
        if bad >= s.patience:
            return "patience", done + it
    return "max_iters", done + n_iters


def _counts(data: dict[str, _Data]) -> dict[str, int]:
    """Rows scored in each term of ``data``."""
    return {k: d.count(k, name) for name, d in data.items() for k in d.keys(name)}


def _radius(model: ModalKoopman) -> float:
    with torch.no_grad():
        tau_r, tau_c, _, _ = model.eigen()
        taus = torch.cat([tau_r, tau_c])
        return float(torch.exp(-taus.min())) if taus.numel() else 0.0


def settings_from(cfg: Any, seed: int = 0) -> FitSettings:
    """:class:`FitSettings` from a multi-step Config (field names as here)."""
    return FitSettings(
        max_iters=cfg.max_iters, lr_modes=cfg.lr_modes, lr_basis=cfg.lr_basis,
        lr_input=cfg.lr_input, lr_lift=cfg.lr_lift, warmup=cfg.warmup,
        lr_final_factor=cfg.lr_final_factor, grad_clip=cfg.grad_clip,
        eval_every=cfg.eval_every, patience=cfg.patience, min_delta=cfg.min_delta,
        weights={"rest": cfg.weight_rest,
                 **{f"measured_h{h}": cfg.weight_measured / len(cfg.horizons)
                    for h in cfg.horizons}},
        chunk=cfg.chunk, guard=cfg.guard, power=cfg.balance,
        batch_fraction=cfg.batch_fraction, backoff=cfg.backoff,
        max_backoffs=cfg.max_backoffs, seed=seed)


# --- a fitted model in, a fitted model out -------------------------------------------------


class TorchEncoder(nn.Module):
    """A trainable torch copy of an :class:`~koopcli.observables.encoder.EncoderLift`."""

    def __init__(self, enc: Any, dtype: torch.dtype, device: torch.device) -> None:
        super().__init__()
        from koopcli.models.deep.net import TORCH_ACTIVATIONS

        kw = {"dtype": dtype, "device": device}
        self.act = TORCH_ACTIVATIONS[enc.activation]()
        self.layers = nn.ModuleList()
        for w, b in zip(enc.weights, enc.biases, strict=True):
            lin = nn.Linear(w.shape[1], w.shape[0]).to(**kw)
            with torch.no_grad():
                lin.weight.copy_(torch.as_tensor(w, **kw))
                lin.bias.copy_(torch.as_tensor(b, **kw))
            self.layers.append(lin)
        self.register_buffer("mean", torch.as_tensor(enc.scaling.mean, **kw))
        self.register_buffer("std", torch.as_tensor(enc.scaling.std, **kw))
        self.activation, self.scaling = enc.activation, enc.scaling

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = (x - self.mean) / self.std
        for lin in self.layers[:-1]:
            h = self.act(lin(h))
        return self.layers[-1](h)

    def export(self) -> Any:
        from koopcli.observables.encoder import EncoderLift

        return EncoderLift(
            weights=tuple(m.weight.detach().double().cpu().numpy() for m in self.layers),
            biases=tuple(m.bias.detach().double().cpu().numpy() for m in self.layers),
            activation=self.activation, scaling=self.scaling)


def _encoder_part(lift: Any) -> tuple[int, slice] | None:
    """Where the encoder of a concatenated lift sits: (part index, its columns), or None."""
    from koopcli.observables.base import Concat
    from koopcli.observables.encoder import EncoderLift

    if not isinstance(lift, Concat):
        return None
    start = 0
    for i, part in enumerate(lift.parts):
        if isinstance(part, EncoderLift):
            return i, slice(start, start + part.n_out)
        start += part.n_out
    return None


def refine(base: Any, form: ModalForm, problems: Any, cfg: Any, context: Any,
           pose: list[int]) -> tuple[Any, dict[str, list[float]], dict[str, Any]]:
    """Fit ``base`` (a :class:`~koopcli.models.base.LinearKoopman`) in modal form on the
    rollouts of ``problems`` (``koopcli.models.multistep.Problems``) with the settings of
    ``cfg`` (a ``MultiStepConfig``). Returns the refined model (None when no iterate beat
    the base), the history (one row per held-out evaluation) and facts for ``fit_info``."""
    from koopcli.models.base import LinearKoopman
    from koopcli.models.deep.settings import torch_settings as _torch_settings
    from koopcli.observables.base import Concat

    device = torch.device(context.device)  # resolved by the train stage (auto -> cuda/cpu)
    dtype = torch.float64
    P0 = form.P
    W0 = base.C[pose] @ P0
    Bq0 = None if base.B is None else np.linalg.solve(P0, base.B)
    groups = {**{f"train:{k}": g for k, g in problems.train.items()},
              **{f"val:{k}": g for k, g in problems.val.items()}}
    where = _encoder_part(base.lift) if cfg.train_lift else None
    for g in groups.values():
        z0 = base.lift.transform(g.x0)
        g.q0 = np.linalg.solve(P0, z0.T).T
        g.z0 = z0 if where is not None else None
    with _torch_settings(device.type):
        model = ModalKoopman(form, W0, Bq0, 1.0 / max(problems.window, 1.0), dtype).to(device)
        lift_fn, lift_params, encoder = None, (), None
        if where is not None:
            index, cols = where
            encoder = TorchEncoder(base.lift.parts[index], dtype, device)
            lu = torch.linalg.lu_factor(torch.as_tensor(P0, dtype=dtype, device=device))

            def lift_fn(x0: torch.Tensor, z0: torch.Tensor) -> torch.Tensor:
                # the fixed observables are constants of the data (z0); the encoder's move
                z = torch.cat([z0[:, : cols.start], encoder(x0), z0[:, cols.stop:]], dim=1)
                return torch.linalg.lu_solve(*lu, z.T).T

            lift_params = tuple(encoder.parameters())
        outcome = fit_modal(model, problems.train, problems.val, problems.inv_std,
                            settings_from(cfg, context.seed), lift_fn, lift_params,
                            context.progress)
        fitted = None
        if outcome.state is not None:
            model.load_state_dict({k: v for k, v in outcome.state.items()
                                   if not k.startswith("lift.")})
            K, B = model.export(P0, base.B)
            lift = base.lift
            if encoder is not None:
                with torch.no_grad():
                    for i, q in enumerate(encoder.parameters()):
                        q.copy_(outcome.state[f"lift.{i}"])
                parts = list(base.lift.parts)
                parts[where[0]] = encoder.export()
                lift = Concat(parts)
            fitted = LinearKoopman(K, base.C, lift, B)
    info: dict[str, Any] = {
        "method": "modal",
        "stop_reason": outcome.stop_reason,
        "backoffs": int(outcome.backoffs),
        "stopped_epoch": int(outcome.iters),
        "best_epoch": int(outcome.best_iter),
        "returned_base": outcome.state is None,
        "trained_lift": encoder is not None,
        **{f"base_val_{k}": float(v) for k, v in outcome.base_terms.items()},
        **{f"best_val_{k}": float(v) for k, v in outcome.best_terms.items()},
    }
    return fitted, outcome.history, info
