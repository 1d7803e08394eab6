"""The epoch loop of eq. (4): one fit's optimiser, its window sources, early stopping.

:class:`Trainer` owns everything an epoch boundary needs to resume bit-for-bit
(:class:`TrainState`, the optimiser, scheduler and generator states), which
:meth:`Trainer.payload` hands to :mod:`.checkpoint`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from koopcli.errors import TrainingDivergedError
from koopcli.models.deep.checkpoint import CHECKPOINT_FORMAT
from koopcli.models.deep.config import DeepKoopmanConfig
from koopcli.models.deep.loss import LossWeights, multistep_loss, persistence_loss
from koopcli.models.deep.net import DeepKoopmanNet
from koopcli.models.deep.source import WindowSource
from koopcli.models.spectral import clip_spectral_radius, spectral_radius

HISTORY_COLUMNS = (
    "epoch",
    "train_loss",
    "val_loss",
    "loss_y",
    "loss_g",
    "loss_rbf",
    "val_loss_y",
    "val_rollout_nrmse",
    "val_refit_nrmse",
    "lr",
    "spectral_radius",
    "spectral_radius_unclipped",
)


@dataclass
class TrainState:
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
    stop_reason: str = ""
    """Why the loop ended: "patience", "max_epochs" or "diverged" ("" while it runs)."""
    stopped_epoch: int = 0
    """The epoch the loop ended at (for "diverged", the epoch that diverged)."""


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


def _divergence_message(
    family: str, epoch: int, loss: float, cfg: DeepKoopmanConfig, where: str
) -> str:
    what = "became NaN" if math.isnan(loss) else f"exploded to {loss:.3g}"
    return (
        f"{family} training diverged at epoch {epoch}: the eq. (4) loss {what}. "
        f"The learning rate {where}.lr={cfg.lr:g} is likely too high; "
        f"lower it (or lower k={cfg.k}, or set grad_clip)"
    )


class Trainer:
    """One fit's optimiser, its train / validation windows, and the epoch loop of eq. (4).

    The windows come from :class:`~koopcli.models.deep.source.WindowSource` objects (whole
    tensors on the device, or read chunk by chunk); the validation windows are gathered
    once.
    """

    def __init__(
        self,
        cfg: DeepKoopmanConfig,
        net: DeepKoopmanNet,
        weights: LossWeights,
        family: str,
        seed: int,
        train: WindowSource,
        val: WindowSource,
        where: str,
        monitor: Callable[[DeepKoopmanNet], float] | None = None,
    ) -> None:
        self.cfg, self.net, self.weights, self.family = cfg, net, weights, family
        # the validation score of the exported model (lower is better) that early stopping
        # watches; None: the eq. (4) validation loss
        self.monitor = monitor
        self.where = where  # the params key named in error messages
        p = next(net.parameters())
        self.dtype, self.device = p.dtype, p.device
        self.gen = torch.Generator().manual_seed(seed)
        self.opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.sched = _make_scheduler(self.opt, cfg)
        self.train, self.val = train, val
        self.train_windows = train.sampler
        self.val_ids = val.sampler.spread(cfg.val_windows) if val.sampler.n_windows else None
        self.val_batches = (
            list(val.batches(self.val_ids, max(cfg.batch_size, 1024)))
            if self.val_ids is not None else []
        )
        self.state = TrainState(history={c: [] for c in HISTORY_COLUMNS})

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
        self.state = TrainState(**payload["state"])

    # -- one epoch -----------------------------------------------------------------------
    def train_epoch(self, epoch: int) -> tuple[dict[str, float], int]:
        """Adam over ``windows_per_epoch`` drawn windows: mean loss terms, window count."""
        cfg, net, st = self.cfg, self.net, self.state
        ids = self.train_windows.draw(cfg.windows_per_epoch, self.gen)
        sums = {"loss": 0.0, "y": 0.0, "g": 0.0, "rbf": 0.0}
        for xb, rb, ub in self.train.batches(ids, cfg.batch_size):
            loss, terms = multistep_loss(net, xb, rb, cfg.k, self.weights, u=ub)
            value = float(loss.detach())
            if st.ref_loss is None:
                st.ref_loss = max(value, persistence_loss(net, xb, rb, cfg.k, self.weights))
            if not math.isfinite(value) or value > cfg.divergence_factor * st.ref_loss:
                raise self._diverged(epoch, value)
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip is not None:
                nn.utils.clip_grad_norm_(net.parameters(), cfg.grad_clip)
            self.opt.step()
            sums["loss"] += value * len(xb)
            for key, term in terms.items():
                sums[key] += float(term.detach()) * len(xb)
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
            for xb, rb, ub in self.val_batches:
                loss, terms = multistep_loss(net, xb, rb, cfg.k, self.weights, u=ub)
                tot += float(loss) * len(xb)
                ly += float(terms["y"]) * len(xb)
            roll = self.val.rollout_error(net)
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
        objective = row["val_loss"] if has_val else row["train_loss"]
        watched = row["val_refit_nrmse"]
        # a diverged refit rollout (inf) is a bad epoch, never the best
        monitor = watched if self.monitor is not None and has_val else objective
        # an improvement must beat the best by min_delta (relative) to reset the patience
        if monitor < st.best_val - cfg.min_delta * abs(st.best_val) or (
            monitor < st.best_val and st.best_state is None
        ):
            st.best_val, st.best_epoch, st.bad_epochs = monitor, int(row["epoch"]), 0
            st.best_state = {k: v.detach().clone() for k, v in self.net.state_dict().items()}
        else:
            st.bad_epochs += 1
        self.step_schedule(objective)
        st.epoch_done = int(row["epoch"])
        if has_val and st.bad_epochs >= cfg.patience:
            self.stop("patience", st.epoch_done)
        elif st.epoch_done >= cfg.max_epochs:
            self.stop("max_epochs", st.epoch_done)

    def stop(self, reason: str, epoch: int) -> None:
        self.state.finished, self.state.stop_reason, self.state.stopped_epoch = (
            True, reason, epoch
        )

    def run_epoch(self, epoch: int) -> dict[str, float] | None:
        """One epoch, recorded; ``None`` when it diverged after a finished epoch (the fit
        then stops with ``stop_reason`` "diverged" and keeps its best state)."""
        t0 = time.perf_counter()
        lr = self.opt.param_groups[0]["lr"]
        try:
            means, n_windows = self.train_epoch(epoch)
            rho, rho_raw = self.bound_spectrum(epoch)
            val_loss, val_y, val_roll = self.validate()
            if self.val_ids is not None and math.isnan(val_loss):
                raise self._diverged(epoch, math.nan)
            val_refit = (
                self.monitor(self.net)
                if self.monitor is not None and self.val_ids is not None else math.nan
            )
        except TrainingDivergedError:
            if self.state.best_state is None:
                raise
            self.state.train_seconds += time.perf_counter() - t0
            self.stop("diverged", epoch)
            return None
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
            "val_refit_nrmse": val_refit,
            "lr": lr,
            "spectral_radius": rho,
            "spectral_radius_unclipped": rho_raw,
        }
        self.state.windows += n_windows
        self.end_epoch(row)
        return row
