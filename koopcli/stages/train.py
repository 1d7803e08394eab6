"""Stage ``train``: fit one model family on a study entry's training trajectories.

A model fits one member per replicate: per replicate of its RBF set when it lifts with one,
else per its own ``replicates`` (deep models), else once. Only the task windows of the
trajectories are used (``task_end``).
"""

from __future__ import annotations

import csv
import io
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from koopcli.errors import KoopError
from koopcli.io.artefacts import (
    build_system,
    read_model,
    read_rbf,
    read_trajectories,
    write_model,
    write_timing,
)
from koopcli.io.store import write_file_atomic
from koopcli.models import FitContext, TrainingSet, get_model
from koopcli.params import Params, dump, fingerprint
from koopcli.progress import progress_bar, say
from koopcli.seeding import int_seed_for
from koopcli.stages.contract import takes_params
from koopcli.stages.freshness import check_model, check_rbf, check_trajectories

PARAMS_KEYS = ("seed", "train.{entry}.stride", "train.{entry}.{base}", "train.{entry}.{model}")
"""The params keys ``run`` reads (``koopcli.stages.contract``): a refinement
(``<base>_ms``, ``<base>_bl``) also reads its base's block, from which the base's artefact
it starts from was made."""
UPSTREAM_KEYS = ("systems.{entry}", "simulate.{entry}", "cluster_rbf.{entry}.{model}")
"""Read only to refuse stale trajectories and RBF sets (DVC dependencies of the stage)."""

RUN_FACTS = ("resumed_from_epoch", "device")
"""Fit facts that differ between runs of the same inputs: timing file, not artefact."""


def resolve_device(requested: str) -> str:
    """``auto`` -> ``cuda`` when torch sees a GPU, else ``cpu``."""
    if requested == "cpu":
        return "cpu"
    import torch

    if requested == "cuda" and not torch.cuda.is_available():
        raise KoopError("device: cuda requested but torch sees no GPU; use auto or cpu")
    return "cuda" if torch.cuda.is_available() else "cpu"


def history_csv(histories: list[dict[str, list[float]]]) -> str:
    """Per-epoch columns of every member as CSV text (a ``member`` column first)."""
    rows = [(i, h) for i, h in enumerate(histories) if h]
    if not rows:
        return "member,epoch\n"
    columns = list(rows[0][1])
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["member", *columns])
    for member, history in rows:
        for row in zip(*(history[c] for c in columns), strict=True):
            writer.writerow(
                [member, *(f"{v:.8g}" if isinstance(v, float) else v for v in row)]
            )
    return buf.getvalue()


@takes_params(PARAMS_KEYS, UPSTREAM_KEYS)
def run(
    params: Params,
    entry: str,
    model: str,
    trajectories: Path,
    rbf: Path | None,
    out: Path,
    history_out: Path | None = None,
    timing: Path | None = None,
    base: Path | None = None,
) -> dict[str, Any]:
    """Fit ``model`` on ``entry``; ``base`` is the artefact of the model it refines
    (``<base>_ms``), one member refined per base member."""
    spec = get_model(model)
    config = params.model_config_for(entry, model)
    stride = params.stride(entry)
    # EDMD-family fits read the training set chunk by chunk (memory of the lift, not of
    # the data) and give the in-memory fit bit for bit; a deep model does when asked
    chunked = spec.estimator.chunked or bool(getattr(config, "stream_from_zarr", False))
    data = read_trajectories(trajectories, entry, lazy=chunked)
    check_trajectories(params, entry, data)
    inputs: dict[str, str] = {"trajectories": data.fingerprint}
    rbf_members: list[Any] = [None]
    if spec.uses_rbf:
        if rbf is None:
            raise KoopError(f"--rbf: {model!r} lifts with an RBF set; give its path")
        rbf_set = read_rbf(rbf, entry, model)
        check_rbf(params, entry, model, rbf_set, data.fingerprint)
        rbf_members = list(rbf_set.members)
        inputs["rbf"] = rbf_set.fingerprint
    base_members: list[Any] = [None]
    if spec.refines is not None:
        if base is None:
            raise KoopError(f"--base: {model!r} refines {spec.refines!r}; give its model path")
        loaded = read_model(base, entry, spec.refines)
        check_model(params, entry, spec.refines, loaded, data)
        base_members = list(loaded.members)
        inputs["base"] = loaded.attrs["fingerprint"]
    replicates = (len(rbf_members) if spec.uses_rbf else len(base_members)
                  if spec.refines is not None else int(getattr(config, "replicates", 1)))
    try:
        split = data.train.strided(stride)
    except ValueError as exc:
        raise KoopError(f"train.{entry}.stride: {exc}") from None
    n_traj, n_steps, _ = split.shape
    if n_steps < 2:
        raise KoopError(f"train.{entry}.stride={stride} leaves fewer than 2 samples per "
                        f"trajectory")
    sim = build_system(data)
    if chunked:
        train = split.training_set()
    else:
        train = TrainingSet(split.x, split.length(), sim.focus_mask(split.x, split.per_sample),
                            u=split.u)
    if train.n_pairs() == 0:
        raise KoopError(f"train.{entry}.stride={stride} leaves no consecutive pairs inside the "
                        f"task windows; lower it")
    device = resolve_device(config.device) if hasattr(config, "device") else "cpu"
    fp = fingerprint("train", entry, model, params.seed, stride, dump(config), inputs)
    estimator = spec.estimator(config)
    with_inputs = f", {train.n_input} input(s)" if train.n_input else ""
    say(f"train {model} on {entry}: {n_traj} trajectories, {train.n_pairs()} pairs "
        f"in the task windows (stride {stride}){with_inputs}, {replicates} member(s), "
        f"device {device}")
    members, histories, infos, timings = [], [], [], []
    started = time.perf_counter()
    workdir = out.with_name(f".{out.name}.checkpoint")
    with progress_bar(f"train {entry}/{model}", total=replicates) as advance:
        for r in range(replicates):
            context = FitContext(
                seed=int_seed_for(params.seed, "train", entry, model, str(r)),
                rbf=rbf_members[r] if spec.uses_rbf else None,
                workdir=workdir / f"member{r}" if spec.deep else None,
                device=device,
                fingerprint=f"{fp}-{r}",
                params_path=f"train.{entry}.{model}",
                dt=float(data.attrs["dt"]) * stride,
                base=base_members[r] if spec.refines is not None else None,
                pose=tuple(p.index for p in sim.reported_pose()),
            )
            try:
                result = estimator.fit(train, context)
            except (ValueError, np.linalg.LinAlgError) as exc:
                raise KoopError(f"train.{entry}.{model}: {exc}") from None
            members.append(result.model)
            histories.append(result.history)
            # how this run went (resumed, on which device) is not part of the model's bytes
            run_facts = {k: result.info[k] for k in RUN_FACTS if k in result.info}
            infos.append({k: v for k, v in result.info.items()
                          if isinstance(v, int | float | str | bool) and k not in RUN_FACTS})
            timings.append({**result.timing, **run_facts})
            advance(1)
    fit_seconds = time.perf_counter() - started
    radii = [float(np.max(np.abs(s))) if (s := m.spectrum()) is not None and s.size else None
             for m in members]
    attrs = {
        "entry": entry,
        "model": model,
        "stride": stride,
        "dt_model": float(data.attrs["dt"]) * stride,
        "params": dump(config),
        "seed": params.seed,
        "spectral_radius": radii,
        "fit_info": infos,
        "inputs": inputs,
        "fingerprint": fp,
    }
    write_model(out, members, attrs)
    if history_out is not None:
        write_file_atomic(history_out, history_csv(histories))
    if timing is not None:
        write_timing(timing, {"stage": f"train@{entry}-{model}", "fit_seconds": fit_seconds,
                              "device": device, "members": timings})
    shutil.rmtree(workdir, ignore_errors=True)
    return {"n_lift": members[0].n_lift, "members": len(members), "spectral_radius": radii,
            "fit_seconds": fit_seconds}
