"""Training of the deep Koopman models (torch): the fit that ``Dkn`` / ``Combined`` call.

Imported lazily by ``Dkn.fit`` / ``Combined.fit`` only, so loading or evaluating a
fitted model never imports torch. One module per job: the net (:mod:`.net`), the eq. (4)
loss (:mod:`.loss`), the window sampler (:mod:`.windows`), the epoch loop
(:mod:`.trainer`), checkpoints (:mod:`.checkpoint`) and the export to numpy
(:mod:`.export`); this module splits the data, runs them and reports.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
import torch

from koopcli.errors import ParamsError
from koopcli.models.base import FitContext, FitResult, LinearKoopman
from koopcli.models.deep.checkpoint import checkpoint_path, load_checkpoint, save_checkpoint
from koopcli.models.deep.config import DeepKoopmanConfig
from koopcli.models.deep.export import export_model
from koopcli.models.deep.loss import LossWeights
from koopcli.models.deep.net import DeepKoopmanNet
from koopcli.models.deep.settings import torch_settings
from koopcli.models.deep.source import Layout, Trajectories, split_data
from koopcli.models.deep.trainer import Trainer
from koopcli.models.linear_fit import TrainingData

_PROGRESS_KEYS = (
    "train_loss",
    "val_loss",
    "loss_y",
    "loss_g",
    "loss_rbf",
    "val_rollout_nrmse",
    "val_refit_nrmse",
    "spectral_radius",
)


def _split(n_traj: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Train / validation trajectory indices (a seeded permutation)."""
    n_val = int(round(val_fraction * n_traj))
    if val_fraction > 0:
        n_val = min(max(n_val, 1), n_traj - 1)
    perm = np.random.default_rng(seed).permutation(n_traj)
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


def val_rollout_nrmse(
    model: LinearKoopman, groups: Iterable[Trajectories], std: np.ndarray
) -> float:
    """RMSE of the float64 model's rollouts of the validation trajectories from their first
    states (under their inputs) over their task windows, in units of the training ``std``;
    accumulated over ``groups`` of trajectories (one group: the one-shot value)."""
    sq_sum, count = 0.0, 0
    for x, u, length in groups:
        pred = model.rollout(x[:, 0], x.shape[1] - 1, u)
        mask = (np.arange(x.shape[1])[None, :] < length[:, None])[..., None]
        with np.errstate(over="ignore", invalid="ignore"):
            sq = np.where(mask, ((pred - x) / std) ** 2, 0.0)
            sq_sum = sq_sum + sq.sum()
        count += int(mask.sum()) * x.shape[2]
    err = np.sqrt(sq_sum / count) if count else math.inf
    return float(err) if np.isfinite(err) else math.inf


def fit_deep_koopman(
    data: TrainingData,
    context: FitContext,
    config: DeepKoopmanConfig,
    family: str,
    uses_rbf: bool,
    gamma_rbf: float = 0.0,
) -> FitResult:
    """Train the encoder and ``K`` (and ``B`` when ``data`` carry inputs) on eq. (4) and
    export a float64 :class:`LinearKoopman`.

    ``data`` holds trajectories already strided (one model step per sample) and their task
    windows; training windows lie inside them. In memory (:class:`TrainingSet`) the train
    part sits on the device; a :class:`ChunkedTrainingSet` is read a group of trajectories
    at a time (memory of the windows drawn per epoch) and trains the same net bit for bit.
    The RBF block (``context.rbf``) is used when ``uses_rbf``. With ``context.workdir``
    set, every epoch is checkpointed there and a rerun with the same
    ``context.fingerprint`` resumes from the last finished epoch.
    """
    cfg = config
    n_traj, n_state, n_input = int(data.length.shape[0]), int(data.n_state), int(data.n_input)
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
    parts = split_data(data, train_idx, val_idx, cfg.windows_per_epoch * (cfg.k + 1))
    scaling, n_steps = parts.scaling, parts.n_steps
    dtype = torch.float32 if cfg.precision == "float32" else torch.float64
    structure = {
        "family": family,
        "n_traj": n_traj,
        "n_steps": n_steps,
        "n_state": n_state,
        "n_input": n_input,
        "n_observables": cfg.n_observables,
        "hidden_widths": list(cfg.hidden_widths),
        "n_rbf": rbf.n_rbf if rbf is not None else 0,
    }
    ckpt = checkpoint_path(context.workdir, family) if context.workdir is not None else None

    with torch_settings(context.device):
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(context.seed)
            net = DeepKoopmanNet(
                n_state, cfg.n_observables, cfg.hidden_widths, cfg.activation, scaling, rbf,
                n_input=n_input,
            )
        net = net.to(device=torch.device(context.device), dtype=dtype)
        weights = LossWeights(cfg.gamma_y, cfg.gamma_g, gamma_rbf, cfg.gamma_d)
        layout = Layout(cfg.k, rbf, dtype, torch.device(context.device))
        monitor = None
        if cfg.monitor == "refit_rollout" and cfg.refit and len(val_idx):
            monitor_set = parts.train_subset(cfg.monitor_trajectories)

            def monitor(trained: DeepKoopmanNet) -> float:
                # the validation rollouts of what would be exported now, refitted on a
                # fixed subset of the training pairs (the export refits on all of them)
                # (a lift that cannot be refitted, e.g. non-finite, is no better epoch)
                try:
                    model, _ = export_model(trained, monitor_set, scaling, rbf, cfg)
                except (np.linalg.LinAlgError, ValueError):
                    return math.inf
                return val_rollout_nrmse(model, parts.val_trajectories(), scaling.std)

        trainer = Trainer(cfg, net, weights, family, context.seed,
                          parts.windows("train", layout), parts.windows("val", layout), where,
                          monitor)
        payload = load_checkpoint(ckpt, context.fingerprint, structure) if ckpt else None
        if payload is not None:
            trainer.restore(payload)
        resumed_from = trainer.state.epoch_done
        while not trainer.state.finished:
            row = trainer.run_epoch(trainer.state.epoch_done + 1)
            if ckpt is not None:
                save_checkpoint(ckpt, trainer.payload(context.fingerprint, structure))
            if row is not None and context.progress is not None:
                context.progress(
                    int(row["epoch"]), cfg.max_epochs, {k: row[k] for k in _PROGRESS_KEYS}
                )
        state = trainer.state
        if state.best_state is not None:
            net.load_state_dict(state.best_state)
        model, export_info = export_model(net, parts.train, scaling, rbf, cfg)
    if len(val_idx):
        export_info["val_rollout_nrmse"] = val_rollout_nrmse(
            model, parts.val_trajectories(), scaling.std
        )

    info = {
        "spectral_radius": export_info.pop("spectral_radius"),
        "best_epoch": state.best_epoch,
        "best_val_loss": state.best_val,
        "monitor": "refit_rollout" if monitor is not None else "eq4",
        "epochs_run": state.epoch_done,
        "stopped_epoch": state.stopped_epoch,
        "stop_reason": state.stop_reason,
        "stopped_early": state.stop_reason != "max_epochs",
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
