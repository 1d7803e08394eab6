"""Stage ``evaluate``: multi-step prediction from each validation trajectory's first state.

The model is rolled out linearly over the whole (strided) validation horizon with no
re-lifting; the errors are summarised per step and over horizons with t-intervals.
"""

from __future__ import annotations

import csv
import io
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from koopcli import metrics as m
from koopcli.errors import KoopError
from koopcli.io.artefacts import (
    build_system,
    read_model,
    read_trajectories,
    require_fresh,
    write_eval,
)
from koopcli.io.store import write_file_atomic
from koopcli.models import get_model
from koopcli.models.base import KoopmanModel
from koopcli.observables.rbf import StateScaling
from koopcli.params import EvaluateConfig, Params, dump


def time_rollout(model: KoopmanModel, x0: np.ndarray, n_steps: int, repeats: int) -> float:
    """Best wall time per rollout step, s, for the whole validation batch."""
    best = np.inf
    for _ in range(repeats):
        started = time.perf_counter()
        model.rollout(x0, n_steps)
        best = min(best, time.perf_counter() - started)
    return float(best / max(n_steps, 1))


def summarise(
    pred: np.ndarray,
    true: np.ndarray,
    std: np.ndarray,
    config: EvaluateConfig,
    state_names: list[str],
) -> tuple[dict[str, Any], str]:
    """Metrics dict and per-step CSV text for predictions vs truths (n_traj, n_steps, n_state)."""
    nerr = m.normalised_error(pred, true, std)
    per_step = m.t_interval(nerr, config.confidence)
    rmse = m.rmse_per_state(pred, true)
    horizons: dict[str, Any] = {}
    for h in config.horizons:
        ci = m.t_interval(m.horizon_rmse(nerr, h), config.confidence)
        horizons[str(h)] = {
            "nrmse": m.finite_or_none(ci.mean),
            "ci_low": m.finite_or_none(ci.low),
            "ci_high": m.finite_or_none(ci.high),
        }
    full = m.t_interval(m.horizon_rmse(nerr, pred.shape[1] - 1), config.confidence)
    summary = {
        "n_trajectories": int(pred.shape[0]),
        "n_steps": int(pred.shape[1] - 1),
        "confidence": config.confidence,
        "interval": "Student-t interval of the mean over validation trajectories",
        "nrmse_full": m.finite_or_none(full.mean),
        "nrmse_full_ci": [m.finite_or_none(full.low), m.finite_or_none(full.high)],
        "horizons": horizons,
        "final_rmse": {name: m.finite_or_none(rmse[-1, j]) for j, name in enumerate(state_names)},
    }
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    rmse_cols = [f"rmse_{name}" for name in state_names]
    writer.writerow(["step", "nrmse_mean", "nrmse_ci_low", "nrmse_ci_high", *rmse_cols])
    for t in range(pred.shape[1]):
        row = [per_step.mean[t], per_step.low[t], per_step.high[t], *rmse[t]]
        writer.writerow([t, *(f"{v:.6g}" for v in row)])
    return summary, buf.getvalue()


def run(
    params: Params,
    system: str,
    model: str,
    trajectories: Path,
    model_file: Path,
    out: Path,
    metrics_out: Path,
    plots_out: Path,
) -> dict[str, Any]:
    config = params.evaluate
    data = read_trajectories(trajectories, system)
    loaded = read_model(model_file, system, model, get_model(model))
    require_fresh(
        str(model_file), str(trajectories), loaded.attrs["inputs"]["trajectories"], data.fingerprint
    )
    stride = int(loaded.attrs["stride"])
    val = data.val.strided(stride)
    true = val.x
    n_steps = true.shape[1] - 1
    too_long = [h for h in config.horizons if h > n_steps]
    if too_long:
        raise KoopError(
            f"evaluate.horizons: {too_long} exceed the {n_steps} model steps of the {system} "
            f"validation runs (duration / dt / stride); lower them or lengthen the runs"
        )
    pred = loaded.model.rollout(true[:, 0], n_steps)
    # per-state spread of the training states (constant states count as 1)
    std = StateScaling.fit(data.train.x.reshape(-1, true.shape[-1])).std
    state_names = list(data.attrs["state_names"])
    summary, per_step_csv = summarise(pred, true, std, config, state_names)

    sim = build_system(data)
    nerr = m.normalised_error(pred, true, std)
    phases = {}
    for name, mask in sim.phase_masks(true, val.per_sample).items():
        value, count = m.masked_rmse(nerr, mask)
        phases[name] = {"nrmse": m.finite_or_none(value), "n_samples": count}
    eig = loaded.model.spectrum()
    summary.update(
        {
            "system": system,
            "model": model,
            "dt_model": float(loaded.attrs["dt_model"]),
            "normalisation_std": [float(s) for s in std],
            "phases": phases,
            "outcomes": sim.outcome_metrics(pred, true, val.per_trajectory),
            **m.spectral_summary(eig),
            "n_lift": loaded.model.n_lift,
            "parameter_count": loaded.model.parameter_count(),
            "fit_seconds": float(loaded.attrs["fit_seconds"]),
            "rollout_seconds_per_step": time_rollout(
                loaded.model, true[:, 0], n_steps, config.timing_repeats
            ),
            "params_evaluate": dump(config),
            "model_fingerprint": loaded.attrs["fingerprint"],
        }
    )
    attrs = {
        "system": system,
        "model": model,
        "stride": stride,
        "inputs": {"trajectories": data.fingerprint, "model": loaded.attrs["fingerprint"]},
    }
    write_eval(out, pred, val.t, eig, attrs)
    summary = m.json_safe(summary)
    write_file_atomic(metrics_out, json.dumps(summary, indent=2, allow_nan=False) + "\n")
    write_file_atomic(plots_out, per_step_csv)
    return summary
