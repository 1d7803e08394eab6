"""Training of the deep Koopman models (torch): windows, the eq. (4) loss, the loop.

Imported lazily by ``Dkn.fit`` / ``Combined.fit`` only, so loading or evaluating a
fitted model never imports torch.

Training runs in scaled coordinates ``z_s = [x / std, 1, g((x - mean) / std), RBF(x)]``
(``mean``/``std`` from the training split); ``deep_net.scaled_to_state_units`` maps the
learned ``K`` back to state units at export.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from koopcli.errors import ParamsError, TrainingDivergedError
from koopcli.models.base import FitContext, FitResult, LinearKoopman, TrainingSet, state_output_map
from koopcli.models.deep_config import DeepKoopmanConfig
from koopcli.models.linear_fit import accumulate_gram, solve_koopman
from koopcli.models.spectral import (
    clip_spectral_radius,
    scaled_to_state_units,
    spectral_radius,
    state_units_to_scaled,
)
from koopcli.observables import Concat, state_lift
from koopcli.observables.encoder import EncoderLift
from koopcli.observables.rbf import RbfLift, StateScaling

TORCH_ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "elu": nn.ELU,
    "softplus": nn.Softplus,
    "silu": nn.SiLU,
    "linear": nn.Identity,
}

CHECKPOINT_FORMAT = 1
HISTORY_COLUMNS = (
    "epoch",
    "train_loss",
    "val_loss",
    "loss_y",
    "loss_g",
    "loss_rbf",
    "val_loss_y",
    "val_rollout_nrmse",
    "lr",
    "spectral_radius",
    "spectral_radius_unclipped",
)


class DeepKoopmanNet(nn.Module):
    """Encoder MLP ``g`` plus the bias-free linear layer ``K`` on ``z_s``.

    ``mean``/``std`` (n_state,) standardise the encoder input; ``rbf`` (optional) is
    the fixed RBF block, evaluated here only by :meth:`lift` (training feeds
    precomputed RBF values, which are constants of the data).
    """

    def __init__(
        self,
        n_state: int,
        n_observables: int,
        hidden_widths: tuple[int, ...],
        activation: str,
        scaling: StateScaling,
        rbf: RbfLift | None = None,
    ) -> None:
        super().__init__()
        widths = (n_state, *hidden_widths)
        layers: list[nn.Module] = []
        for w_in, w_out in zip(widths[:-1], widths[1:], strict=True):
            layers += [nn.Linear(w_in, w_out), TORCH_ACTIVATIONS[activation]()]
        layers.append(nn.Linear(widths[-1], n_observables))
        self.encoder = nn.Sequential(*layers)
        self.n_state = n_state
        self.n_observables = n_observables
        self.n_rbf = rbf.n_rbf if rbf is not None else 0
        # the state, the constant 1, the learned observables, the fixed RBFs
        self.n_lift = n_state + 1 + n_observables + self.n_rbf
        self.K = nn.Linear(self.n_lift, self.n_lift, bias=False)
        with torch.no_grad():
            # K = I: the rollout starts as "nothing moves", a bounded, well-scaled start.
            self.K.weight.copy_(torch.eye(self.n_lift))
        self.register_buffer("mean", torch.as_tensor(scaling.mean, dtype=torch.float64))
        self.register_buffer("std", torch.as_tensor(scaling.std, dtype=torch.float64))
        if rbf is not None:
            self.register_buffer(
                "rbf_centers_scaled",
                torch.as_tensor(rbf.scaling.apply(rbf.centers), dtype=torch.float64),
            )
            self.register_buffer("rbf_mean", torch.as_tensor(rbf.scaling.mean, dtype=torch.float64))
            self.register_buffer("rbf_std", torch.as_tensor(rbf.scaling.std, dtype=torch.float64))
            self.rbf_eps = float(rbf.eps)

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """Learned observables of raw states ``x`` (..., n_state)."""
        return self.encoder((x - self.mean) / self.std)

    def rbf_values(self, x: torch.Tensor) -> torch.Tensor:
        """The fixed RBFs of raw states ``x`` (same formula as ``RbfFeatures``)."""
        s = (x - self.rbf_mean) / self.rbf_std
        c = self.rbf_centers_scaled
        d2 = (s * s).sum(-1, keepdim=True) - 2.0 * s @ c.T + (c * c).sum(-1)
        return torch.exp(-torch.clamp(d2, min=0.0) / self.rbf_eps)

    def lift_scaled(self, x: torch.Tensor, rbf: torch.Tensor | None = None) -> torch.Tensor:
        """``z_s = [x/std, 1, g, RBF]``; ``rbf`` given (precomputed) or evaluated here."""
        parts = [x / self.std, torch.ones_like(x[..., :1]), self.encode(x)]
        if self.n_rbf:
            parts.append(self.rbf_values(x) if rbf is None else rbf)
        return torch.cat(parts, dim=-1)

    def lift(self, x: torch.Tensor) -> torch.Tensor:
        """Lift in state units ``[x, 1, g, RBF]``, the twin of the exported numpy lift."""
        parts = [x, torch.ones_like(x[..., :1]), self.encode(x)]
        if self.n_rbf:
            parts.append(self.rbf_values(x))
        return torch.cat(parts, dim=-1)


@dataclass(frozen=True)
class LossWeights:
    """The weights of eq. (4)."""

    gamma_y: float
    gamma_g: float
    gamma_rbf: float
    gamma_d: float


def multistep_loss(
    net: DeepKoopmanNet,
    x: torch.Tensor,
    rbf: torch.Tensor | None,
    k: int,
    w: LossWeights,
    persistence: bool = False,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Eq. (4) on windows ``x`` (B, k+1, n_state) of raw states (``rbf``: (B, k+1, n_rbf)).

    ``zhat_t = K^t z_0`` with ``z_0 = [x_0/std, 1, g(x_0), RBF(x_0)]``; the targets at
    ``t >= 1`` are ``x_t/std``, ``1``, ``g(x_t)`` with the current encoder (gradients flow
    through it) and the fixed ``RBF(x_t)``. Returns the total and the unweighted
    decayed sums ``sum_t gamma_d^(t-1) MSE_t`` of each block (``y``; ``g``, which holds
    the constant with the learned observables; ``rbf``).
    ``persistence=True`` scores ``zhat_t = z_0`` instead (the problem's natural scale).
    """
    n, ng = net.n_state, net.n_observables + 1
    s = x / net.std
    g = torch.cat([torch.ones_like(x[..., :1]), net.encode(x)], dim=-1)
    parts = [s, g] if rbf is None else [s, g, rbf]
    target = torch.cat(parts, dim=-1)  # (B, k+1, n_lift)
    z = target[:, 0]
    preds = []
    for _ in range(k):
        if not persistence:
            z = net.K(z)
        preds.append(z)
    err2 = (torch.stack(preds, dim=1) - target[:, 1:]) ** 2  # (B, k, n_lift)
    decay = w.gamma_d ** torch.arange(k, dtype=err2.dtype, device=err2.device)
    terms = {
        "y": (err2[..., :n].mean(dim=(0, 2)) * decay).sum(),
        "g": (err2[..., n : n + ng].mean(dim=(0, 2)) * decay).sum(),
    }
    total = w.gamma_y * terms["y"] + w.gamma_g * terms["g"]
    if net.n_rbf:
        terms["rbf"] = (err2[..., n + ng :].mean(dim=(0, 2)) * decay).sum()
        total = total + w.gamma_rbf * terms["rbf"]
    return total, terms


def _persistence_loss(
    net: DeepKoopmanNet, x: torch.Tensor, rbf: torch.Tensor | None, k: int, w: LossWeights
) -> float:
    """Eq. (4) of the "nothing moves" prediction ``zhat_t = z_0``."""
    with torch.no_grad():
        loss, _ = multistep_loss(net, x, rbf, k, w, persistence=True)
    return max(float(loss), 1e-12)


class WindowSampler:
    """All windows of ``k+1`` consecutive samples inside each trajectory's task window.

    ``lengths`` (n_traj,) are the samples of each trajectory in the window; a trajectory
    shorter than ``k+1`` contributes no window.
    """

    def __init__(self, lengths: np.ndarray, k: int) -> None:
        starts = np.maximum(np.asarray(lengths, dtype=np.int64) - k, 0)
        self.k = k
        self.offsets = torch.arange(k + 1)
        # flat window id -> (trajectory, start) through the cumulative start counts
        self._cum = torch.as_tensor(np.concatenate([[0], np.cumsum(starts)]), dtype=torch.long)
        self._traj = torch.as_tensor(np.repeat(np.arange(starts.size), starts), dtype=torch.long)

    @property
    def n_windows(self) -> int:
        return int(self._cum[-1])

    def draw(self, n: int, gen: torch.Generator) -> torch.Tensor:
        """``n`` flat window ids drawn uniformly with replacement."""
        return torch.randint(self.n_windows, (n,), generator=gen)

    def spread(self, n: int) -> torch.Tensor:
        """At most ``n`` window ids evenly spread over all windows (deterministic)."""
        if n >= self.n_windows:
            return torch.arange(self.n_windows)
        return torch.linspace(0, self.n_windows - 1, n).round().long()

    def gather(self, data: torch.Tensor, ids: torch.Tensor) -> torch.Tensor:
        """Windows (len(ids), k+1, ...) of ``data`` (n_traj, n_steps, ...)."""
        traj = self._traj[ids]
        start = ids - self._cum[traj]
        dev = data.device
        return data[traj.to(dev)[:, None], (start[:, None] + self.offsets).to(dev)]


@dataclass
class _TrainState:
    """Everything an epoch boundary needs to resume bit-for-bit."""

    epoch_done: int = 0
    history: dict[str, list[float]] | None = None
    best_val: float = math.inf
    best_epoch: int = 0
    best_state: dict[str, torch.Tensor] | None = None
    bad_epochs: int = 0
    ref_loss: float | None = None
    finished: bool = False
    train_seconds: float = 0.0
    windows: int = 0


@contextlib.contextmanager
def _torch_settings(device: str) -> Iterator[None]:
    """Use every CPU core and deterministic kernels for the fit, then restore."""
    threads = torch.get_num_threads()
    det = torch.are_deterministic_algorithms_enabled()
    det_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    try:
        if device == "cpu":
            torch.set_num_threads(max(1, len(os.sched_getaffinity(0))))
        torch.use_deterministic_algorithms(True, warn_only=True)
        yield
    finally:
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(det, warn_only=det_warn)


def _split(n_traj: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Train / validation trajectory indices (a seeded permutation)."""
    n_val = int(round(val_fraction * n_traj))
    if val_fraction > 0:
        n_val = min(max(n_val, 1), n_traj - 1)
    perm = np.random.default_rng(seed).permutation(n_traj)
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


def _make_scheduler(
    opt: torch.optim.Optimizer, cfg: DeepKoopmanConfig
) -> torch.optim.lr_scheduler.LRScheduler | torch.optim.lr_scheduler.ReduceLROnPlateau | None:
    if cfg.lr_schedule == "cosine":
        return torch.optim.lr_scheduler.CosineAnnealingLR(
            opt, T_max=cfg.max_epochs, eta_min=cfg.lr * cfg.lr_min_factor
        )
    if cfg.lr_schedule == "plateau":
        return torch.optim.lr_scheduler.ReduceLROnPlateau(
            opt, factor=cfg.plateau_factor, patience=cfg.plateau_patience
        )
    return None


def _checkpoint_path(workdir: Path, family: str) -> Path:
    return Path(workdir) / f"{family}-checkpoint.pt"


def _save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def _load_checkpoint(path: Path, fingerprint: str, structure: dict[str, Any]) -> dict | None:
    """The checkpoint at ``path`` if it belongs to this fit, else ``None``."""
    if not path.exists():
        return None
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # a torn or foreign file: start over rather than fail
        return None
    if (
        payload.get("format") != CHECKPOINT_FORMAT
        or payload.get("fingerprint") != fingerprint
        or payload.get("structure") != structure
    ):
        return None
    return payload


def _rollout_nrmse(net: DeepKoopmanNet, x: torch.Tensor, lengths: torch.Tensor) -> float:
    """RMSE of rollouts of trajectories ``x`` (n, n_steps, n_state) from their first states
    over their task windows (``lengths`` (n,)), in units of the training std."""
    n = net.n_state
    z = net.lift_scaled(x[:, 0])
    s = x / net.std
    err = torch.zeros((), dtype=x.dtype, device=x.device)
    count = 0
    for t in range(1, int(lengths.max())):
        z = net.K(z)
        live = lengths > t
        err = err + ((z[live, :n] - s[live, t]) ** 2).mean(dim=-1).sum()
        count += int(live.sum())
    value = float(torch.sqrt(err / max(count, 1)))
    return value if math.isfinite(value) else math.inf


def _divergence_message(
    family: str, epoch: int, loss: float, cfg: DeepKoopmanConfig, where: str
) -> str:
    what = "became NaN" if math.isnan(loss) else f"exploded to {loss:.3g}"
    return (
        f"{family} training diverged at epoch {epoch}: the eq. (4) loss {what}. "
        f"The learning rate {where}.lr={cfg.lr:g} is likely too high; "
        f"lower it (or lower k={cfg.k}, or set grad_clip)"
    )


_PROGRESS_KEYS = (
    "train_loss",
    "val_loss",
    "loss_y",
    "loss_g",
    "loss_rbf",
    "val_rollout_nrmse",
    "spectral_radius",
)


class _Trainer:
    """One fit's optimiser, data on the device, and the epoch loop of eq. (4)."""

    def __init__(
        self,
        cfg: DeepKoopmanConfig,
        net: DeepKoopmanNet,
        weights: LossWeights,
        family: str,
        seed: int,
        x_train: TrainingSet,
        x_val: TrainingSet,
        rbf: RbfLift | None,
        where: str,
    ) -> None:
        self.cfg, self.net, self.weights, self.family = cfg, net, weights, family
        self.where = where  # the params key named in error messages
        p = next(net.parameters())
        self.dtype, self.device = p.dtype, p.device
        self.gen = torch.Generator().manual_seed(seed)
        self.opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.sched = _make_scheduler(self.opt, cfg)
        self.xt, self.xv = self._tensor(x_train.x), self._tensor(x_val.x)
        self.lv = torch.as_tensor(x_val.length, device=self.device)
        # The RBF targets are data: computed once in float64, never part of the graph.
        self.rt = self._tensor(rbf.transform(x_train.x)) if rbf is not None else None
        self.rv = self._tensor(rbf.transform(x_val.x)) if rbf is not None else None
        self.train_windows = WindowSampler(x_train.length, cfg.k)
        self.val_windows = WindowSampler(x_val.length, cfg.k)
        self.val_ids = (
            self.val_windows.spread(cfg.val_windows) if self.val_windows.n_windows else None
        )
        self.state = _TrainState(history={c: [] for c in HISTORY_COLUMNS})

    def _tensor(self, a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(a, dtype=self.dtype, device=self.device)

    def _diverged(self, epoch: int, loss: float) -> TrainingDivergedError:
        return TrainingDivergedError(
            _divergence_message(self.family, epoch, loss, self.cfg, self.where)
        )

    # -- checkpoints ---------------------------------------------------------------------
    def payload(self, fingerprint: str, structure: dict[str, Any]) -> dict[str, Any]:
        return {
            "format": CHECKPOINT_FORMAT,
            "fingerprint": fingerprint,
            "structure": structure,
            "net": self.net.state_dict(),
            "opt": self.opt.state_dict(),
            "sched": self.sched.state_dict() if self.sched is not None else None,
            "gen": self.gen.get_state(),
            "state": vars(self.state),
        }

    def restore(self, payload: dict[str, Any]) -> None:
        self.net.load_state_dict(payload["net"])
        self.opt.load_state_dict(payload["opt"])
        if self.sched is not None:
            self.sched.load_state_dict(payload["sched"])
        self.gen.set_state(payload["gen"])
        self.state = _TrainState(**payload["state"])

    # -- one epoch -----------------------------------------------------------------------
    def train_epoch(self, epoch: int) -> tuple[dict[str, float], int]:
        """Adam over ``windows_per_epoch`` drawn windows: mean loss terms, window count."""
        cfg, net, st = self.cfg, self.net, self.state
        ids = self.train_windows.draw(cfg.windows_per_epoch, self.gen)
        sums = {"loss": 0.0, "y": 0.0, "g": 0.0, "rbf": 0.0}
        for batch in ids.split(cfg.batch_size):
            xb = self.train_windows.gather(self.xt, batch)
            rb = self.train_windows.gather(self.rt, batch) if self.rt is not None else None
            loss, terms = multistep_loss(net, xb, rb, cfg.k, self.weights)
            value = float(loss.detach())
            if st.ref_loss is None:
                st.ref_loss = max(value, _persistence_loss(net, xb, rb, cfg.k, self.weights))
            if not math.isfinite(value) or value > cfg.divergence_factor * st.ref_loss:
                raise self._diverged(epoch, value)
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip is not None:
                nn.utils.clip_grad_norm_(net.parameters(), cfg.grad_clip)
            self.opt.step()
            sums["loss"] += value * len(batch)
            for key, term in terms.items():
                sums[key] += float(term.detach()) * len(batch)
        return {k: v / len(ids) for k, v in sums.items()}, len(ids)

    def bound_spectrum(self, epoch: int) -> tuple[float, float]:
        """Pull eigenvalues of K beyond ``spectral_radius_max`` onto it: (after, before)."""
        K = self.net.K.weight.detach().double().cpu().numpy()
        rho_raw = spectral_radius(K)
        if not math.isfinite(rho_raw):
            raise self._diverged(epoch, math.nan)
        rho_max = self.cfg.spectral_radius_max
        if rho_max is None or rho_raw <= rho_max:
            return rho_raw, rho_raw
        K = clip_spectral_radius(K, rho_max)
        with torch.no_grad():
            self.net.K.weight.copy_(self._tensor(K))
        return spectral_radius(K), rho_raw

    def validate(self) -> tuple[float, float, float]:
        """Eq. (4) and its y term on the validation windows, and the full-rollout NRMSE."""
        if self.val_ids is None:
            return math.nan, math.nan, math.nan
        net, cfg = self.net, self.cfg
        net.eval()
        with torch.no_grad():
            tot, ly = 0.0, 0.0
            for chunk in self.val_ids.split(max(cfg.batch_size, 1024)):
                xb = self.val_windows.gather(self.xv, chunk)
                rb = self.val_windows.gather(self.rv, chunk) if self.rv is not None else None
                loss, terms = multistep_loss(net, xb, rb, cfg.k, self.weights)
                tot += float(loss) * len(chunk)
                ly += float(terms["y"]) * len(chunk)
            roll = _rollout_nrmse(net, self.xv, self.lv)
        net.train()
        n = len(self.val_ids)
        return tot / n, ly / n, roll

    def step_schedule(self, monitor: float) -> None:
        if isinstance(self.sched, torch.optim.lr_scheduler.ReduceLROnPlateau):
            self.sched.step(monitor)
        elif self.sched is not None:
            self.sched.step()

    def end_epoch(self, row: dict[str, float]) -> None:
        """Record ``row``; track the best state; decide on early stopping."""
        st, cfg = self.state, self.cfg
        for key, value in row.items():
            st.history[key].append(float(value))
        has_val = self.val_ids is not None
        monitor = row["val_loss"] if has_val else row["train_loss"]
        if monitor < st.best_val:
            st.best_val, st.best_epoch, st.bad_epochs = monitor, int(row["epoch"]), 0
            st.best_state = {k: v.detach().clone() for k, v in self.net.state_dict().items()}
        else:
            st.bad_epochs += 1
        self.step_schedule(monitor)
        st.epoch_done = int(row["epoch"])
        if (has_val and st.bad_epochs >= cfg.patience) or st.epoch_done >= cfg.max_epochs:
            st.finished = True

    def run_epoch(self, epoch: int) -> dict[str, float]:
        t0 = time.perf_counter()
        lr = self.opt.param_groups[0]["lr"]
        means, n_windows = self.train_epoch(epoch)
        rho, rho_raw = self.bound_spectrum(epoch)
        val_loss, val_y, val_roll = self.validate()
        if self.val_ids is not None and math.isnan(val_loss):
            raise self._diverged(epoch, math.nan)
        seconds = time.perf_counter() - t0
        self.state.train_seconds += seconds
        row = {
            "epoch": epoch,
            "train_loss": means["loss"],
            "val_loss": val_loss,
            "loss_y": means["y"],
            "loss_g": means["g"],
            "loss_rbf": means["rbf"],
            "val_loss_y": val_y,
            "val_rollout_nrmse": val_roll,
            "lr": lr,
            "spectral_radius": rho,
            "spectral_radius_unclipped": rho_raw,
        }
        self.state.windows += n_windows
        self.end_epoch(row)
        return row


def fit_deep_koopman(
    data: TrainingSet,
    context: FitContext,
    config: DeepKoopmanConfig,
    family: str,
    uses_rbf: bool,
    gamma_rbf: float = 0.0,
) -> FitResult:
    """Train the encoder and ``K`` on eq. (4) and export a float64 :class:`LinearKoopman`.

    ``data`` holds trajectories already strided (one model step per sample) and their task
    windows; training windows lie inside them. The RBF block (``context.rbf``) is used when
    ``uses_rbf``. With ``context.workdir`` set, every epoch is checkpointed there and a
    rerun with the same ``context.fingerprint`` resumes from the last finished epoch.
    """
    cfg = config
    x_all = np.asarray(data.x, dtype=np.float64)
    if x_all.ndim != 3:
        raise ValueError(f"trajectories must be (n_traj, n_steps, n_state), got {x_all.shape}")
    n_traj, n_steps, n_state = x_all.shape
    where = context.params_path or f"train.<system>.{family}"
    if int(data.length.max()) < cfg.k + 1:
        raise ParamsError(
            f"the task windows hold at most {int(data.length.max())} model steps, fewer than "
            f"k+1={cfg.k + 1}; lower {where}.k or the stride"
        )
    rbf = context.rbf if uses_rbf else None
    if uses_rbf and rbf is None:
        raise ValueError(f"the {family} model needs its RBF set from cluster-rbf")
    if cfg.val_fraction > 0 and n_traj < 2:
        raise ParamsError(
            f"val_fraction={cfg.val_fraction} needs at least 2 training trajectories; "
            f"got {n_traj} (set {where}.val_fraction=0)"
        )
    train_idx, val_idx = _split(n_traj, cfg.val_fraction, context.seed)
    part = lambda idx: TrainingSet(x_all[idx], data.length[idx])  # noqa: E731
    train, val = part(train_idx), part(val_idx)
    scaling = StateScaling.fit(train.samples())
    dtype = torch.float32 if cfg.precision == "float32" else torch.float64
    structure = {
        "family": family,
        "n_traj": n_traj,
        "n_steps": n_steps,
        "n_state": n_state,
        "n_observables": cfg.n_observables,
        "hidden_widths": list(cfg.hidden_widths),
        "n_rbf": rbf.n_rbf if rbf is not None else 0,
    }
    ckpt = _checkpoint_path(context.workdir, family) if context.workdir is not None else None

    with _torch_settings(context.device):
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(context.seed)
            net = DeepKoopmanNet(
                n_state, cfg.n_observables, cfg.hidden_widths, cfg.activation, scaling, rbf
            )
        net = net.to(device=torch.device(context.device), dtype=dtype)
        weights = LossWeights(cfg.gamma_y, cfg.gamma_g, gamma_rbf, cfg.gamma_d)
        trainer = _Trainer(cfg, net, weights, family, context.seed, train, val, rbf, where)
        payload = _load_checkpoint(ckpt, context.fingerprint, structure) if ckpt else None
        if payload is not None:
            trainer.restore(payload)
        resumed_from = trainer.state.epoch_done
        while not trainer.state.finished:
            row = trainer.run_epoch(trainer.state.epoch_done + 1)
            if ckpt is not None:
                _save_checkpoint(ckpt, trainer.payload(context.fingerprint, structure))
            if context.progress is not None:
                context.progress(
                    int(row["epoch"]), cfg.max_epochs, {k: row[k] for k in _PROGRESS_KEYS}
                )
        state = trainer.state
        if state.best_state is not None:
            net.load_state_dict(state.best_state)
        model, export_info = _export(net, train, scaling, rbf, cfg)
    if len(val_idx):
        # the exported float64 model's rollout on the held-out trajectories' windows
        pred = model.rollout(val.x[:, 0], n_steps - 1)
        mask = val.sample_mask()[..., None]
        with np.errstate(over="ignore", invalid="ignore"):
            sq = np.where(mask, ((pred - val.x) / scaling.std) ** 2, 0.0)
            err = np.sqrt(sq.sum() / (mask.sum() * n_state))
        export_info["val_rollout_nrmse"] = float(err) if np.isfinite(err) else math.inf

    info = {
        "spectral_radius": export_info.pop("spectral_radius"),
        "best_epoch": state.best_epoch,
        "best_val_loss": state.best_val,
        "epochs_run": state.epoch_done,
        "stopped_early": state.epoch_done < cfg.max_epochs,
        "resumed_from_epoch": resumed_from,
        "device": context.device,
        "n_lift": model.n_lift,
        "n_train_trajectories": int(len(train_idx)),
        "n_val_trajectories": int(len(val_idx)),
        "refit": cfg.refit,
        **export_info,
    }
    timing = {
        "train_seconds": state.train_seconds,
        "windows_per_second": state.windows / state.train_seconds if state.train_seconds else 0.0,
        "torch_threads": torch.get_num_threads(),
    }
    return FitResult(model=model, history=state.history, info=info, timing=timing)


def _numpy_encoder(net: DeepKoopmanNet, activation: str, scaling: StateScaling) -> EncoderLift:
    """Float64 numpy copy of the encoder of ``net``."""
    linears = [m for m in net.encoder if isinstance(m, nn.Linear)]
    return EncoderLift(
        weights=tuple(m.weight.detach().double().cpu().numpy() for m in linears),
        biases=tuple(m.bias.detach().double().cpu().numpy() for m in linears),
        activation=activation,
        scaling=scaling,
    )


def _export(
    net: DeepKoopmanNet,
    train: TrainingSet,
    scaling: StateScaling,
    rbf: RbfLift | None,
    cfg: DeepKoopmanConfig,
) -> tuple[LinearKoopman, dict[str, float]]:
    """Float64 arrays of the trained ``net`` (K optionally refitted, then clipped)."""
    encoder = _numpy_encoder(net, cfg.activation, scaling)
    lift = state_lift(train.n_state, encoder, *([rbf] if rbf is not None else []))
    K_s = net.K.weight.detach().double().cpu().numpy()
    info = {"spectral_radius_trained": spectral_radius(K_s)}
    if cfg.refit:
        G, A, _ = accumulate_gram(lift, train)
        K = solve_koopman(G, A, cfg.refit_ridge)
        K_s = state_units_to_scaled(K, scaling.std)
        info["spectral_radius_refit"] = spectral_radius(K_s)
    if cfg.spectral_radius_max is not None:
        K_s = clip_spectral_radius(K_s, cfg.spectral_radius_max)
    K = scaled_to_state_units(K_s, scaling.std)
    info["spectral_radius"] = spectral_radius(K)
    C = state_output_map(train.n_state, K.shape[0])
    return LinearKoopman(K, C, lift), info


def net_from_model(model: LinearKoopman) -> DeepKoopmanNet:
    """A float64 torch twin of a fitted deep model (for checks that both lifts agree)."""
    assert isinstance(model.lift, Concat)
    enc = next(p for p in model.lift.parts if isinstance(p, EncoderLift))
    rbf = next((p for p in model.lift.parts if isinstance(p, RbfLift)), None)
    net = DeepKoopmanNet(
        enc.n_in, enc.n_out, enc.hidden_widths, enc.activation, enc.scaling, rbf
    ).double()
    linears = [m for m in net.encoder if isinstance(m, nn.Linear)]
    with torch.no_grad():
        for lin, w, b in zip(linears, enc.weights, enc.biases, strict=True):
            lin.weight.copy_(torch.as_tensor(w))
            lin.bias.copy_(torch.as_tensor(b))
        net.K.weight.copy_(torch.as_tensor(state_units_to_scaled(model.K, enc.scaling.std)))
    return net
