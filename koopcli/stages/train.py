"""Stage ``train``: fit one model family on a system's training trajectories."""

from __future__ import annotations

import csv
import io
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from koopcli.errors import KoopError
from koopcli.io.artefacts import read_rbf, read_trajectories, require_fresh, write_model
from koopcli.io.store import write_file_atomic
from koopcli.models import FitContext, get_model
from koopcli.params import Params, dump, fingerprint
from koopcli.progress import progress_bar, say
from koopcli.seeding import int_seed_for


def resolve_device(requested: str) -> str:
    """``auto`` -> ``cuda`` when torch sees a GPU, else ``cpu``."""
    if requested == "cpu":
        return "cpu"
    import torch

    if requested == "cuda" and not torch.cuda.is_available():
        raise KoopError("train.device: cuda requested but torch sees no GPU; use auto or cpu")
    return "cuda" if torch.cuda.is_available() else "cpu"


def history_csv(history: dict[str, list[float]]) -> str:
    """Per-epoch columns as CSV text (empty string when there is no history)."""
    if not history:
        return ""
    columns = list(history)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for row in zip(*(history[c] for c in columns), strict=True):
        writer.writerow([f"{v:.8g}" if isinstance(v, float) else v for v in row])
    return buf.getvalue()


def run(
    params: Params,
    system: str,
    model: str,
    trajectories: Path,
    rbf: Path,
    out: Path,
    history_out: Path | None = None,
) -> dict[str, Any]:
    spec = get_model(model)
    config = params.model_config_for(system, model)
    stride = params.training(system).stride
    data = read_trajectories(trajectories, system)
    features = None
    inputs = {"trajectories": data.fingerprint}
    if spec.rbf_set is not None:
        centres = read_rbf(rbf, system)
        require_fresh(
            str(rbf), str(trajectories), centres.attrs["inputs"]["trajectories"], data.fingerprint
        )
        features = centres.get(spec.rbf_set)
        inputs["rbf"] = centres.fingerprint
    train = data.train.strided(stride).x
    if train.shape[1] < 2:
        raise KoopError(
            f"train.{system}.stride={stride} leaves fewer than 2 samples per trajectory"
        )
    device = resolve_device(params.train.device) if spec.uses_torch else "cpu"
    fp = fingerprint("train", system, model, params.seed, stride, dump(config), inputs)
    workdir = out.with_name(f".{out.name}.checkpoint")
    estimator = spec.estimator(config)
    say(
        f"train {model} on {system}: {train.shape[0]} trajectories x {train.shape[1]} steps"
        f" (stride {stride}), device {device}"
    )
    started = time.perf_counter()
    with progress_bar(f"train {system}/{model}", total=1) as advance:
        context = FitContext(
            seed=int_seed_for(params.seed, "train", system, model),
            rbf=features,
            progress=advance.set,
            workdir=workdir if spec.uses_torch else None,
            device=device,
            fingerprint=fp,
            params_path=f"train.{system}.{model}",
        )
        result = estimator.fit(train, context)
        advance.set(1, 1)
    fit_seconds = time.perf_counter() - started
    fitted = result.model
    radius = float(np.max(np.abs(fitted.spectrum()))) if fitted.n_lift else 0.0
    attrs = {
        "system": system,
        "model": model,
        "stride": stride,
        "dt_model": float(data.attrs["dt"]) * stride,
        "params": dump(config),
        "fit_seconds": fit_seconds,
        "spectral_radius": radius,
        "fit_info": {k: v for k, v in result.info.items() if isinstance(v, int | float | str)},
        "inputs": inputs,
        "fingerprint": fp,
    }
    write_model(out, fitted, attrs)
    if history_out is not None:
        write_file_atomic(history_out, history_csv(result.history) or "epoch\n")
    shutil.rmtree(workdir, ignore_errors=True)
    return {"n_lift": fitted.n_lift, "spectral_radius": radius, "fit_seconds": fit_seconds}
