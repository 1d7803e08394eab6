"""Stage ``evaluate``: every model of a study entry predicts every validation drop.

Each model (every member) is rolled out linearly from each validation trajectory's first
state, with no re-lifting, over the drop's task window. The headline error is the *pose*
error (the states the system names, e.g. x, y, theta of the peg) up to ``eval_end`` (the
first two-point contact of a peg drop): per step in physical units and as a normalised RMS
(each state divided by its training standard deviation). Per drop and horizon the RMS over
steps 1..min(h, eval_end) is the unit of the statistics: intervals over drops, the spread
over training seeds, and the paired difference of every pair of models on the same drops.

``measured`` (``koopcli.stages.measured``): as an MPC uses a model, every model also predicts
h steps ahead from states measured at drawn starts inside each drop; per drop the mean over
its starts is the unit of the same statistics. ``horizon_coverage`` counts the drops each
from-rest horizon covers in full.

Primary comparisons (:func:`primary_pairs`): per horizon family a small family declared before
the numbers are read, Holm within it (``stats.compare_all(primary=...)``); every other pair is
secondary evidence with its own Holm correction. ``pose_error``: each pose state's RMS error
in its display unit over the steps of the headline (from rest up to each drop's end; from
measured states over 1..h), with the headline's intervals: the report's answers table.
"""

from __future__ import annotations

import csv
import io
import json
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from koopcli import metrics as m
from koopcli.errors import KoopError
from koopcli.io.artefacts import (
    build_system,
    model_path,
    plots_path,
    read_model,
    read_trajectories,
    write_eval,
    write_timing,
)
from koopcli.io.store import write_file_atomic
from koopcli.metrics_schema import PAPER_ORDER, TO_END, parse_metrics
from koopcli.models import MODELS, LinearKoopman, multistep_name
from koopcli.models.bilinear import relifted_rollout
from koopcli.observables.rbf import StateScaling
from koopcli.params import EvaluateConfig, Params, dump
from koopcli.seeding import rng_for
from koopcli.stages import measured as ms
from koopcli.stages.contract import takes_params
from koopcli.stages.freshness import check_model, check_trajectories, evaluation_fingerprint
from koopcli.stats import compare_all, model_interval, pair_rng, score_diverged, seed_spread

PARAMS_KEYS = ("seed", "models", "rbf_models", "multistep", "bilinear", "evaluate",
               "train.{entry}")
"""The params keys ``run`` reads (``koopcli.stages.contract``): the study's models of the
entry, the evaluation settings, and every model's training block (staleness)."""
UPSTREAM_KEYS = ("systems.{entry}", "simulate.{entry}")
"""Read only to refuse stale trajectories (a DVC dependency of the stage)."""


def horizon_keys(horizons: tuple[int, ...]) -> list[str]:
    return [f"h{h}" for h in horizons] + [TO_END]


def per_drop_rms(nerr: np.ndarray, end: np.ndarray, horizon: int | None) -> np.ndarray:
    """RMS over steps 1..min(horizon, end_i) of ``nerr`` (..., n_drops, n_steps)."""
    steps = np.arange(nerr.shape[-1])
    stop = end if horizon is None else np.minimum(end, horizon)
    mask = (steps[None, :] >= 1) & (steps[None, :] <= stop[:, None])
    count = mask.sum(-1)
    with np.errstate(over="ignore", invalid="ignore"):
        sq = np.where(mask, nerr * nerr, 0.0).sum(-1)
        # an empty window scores nothing (NaN, left out), not a perfect 0
        return np.where(count > 0, np.sqrt(sq / np.maximum(count, 1)), np.nan)


def _interval(values: np.ndarray, confidence: float) -> dict[str, float | None]:
    """Mean over drops (of seed-averaged values) with its t-interval, plus the seed spread."""
    finite = np.all(np.isfinite(values), axis=0)
    ci = m.t_interval(values[:, finite].mean(axis=0), confidence)
    spread = seed_spread(values[:, finite])
    return m.json_safe(
        {
            "mean": float(ci.mean),
            "ci_low": float(ci.low),
            "ci_high": float(ci.high),
            "seed_low": spread.low,
            "seed_high": spread.high,
            "seed_std": spread.std,
            "n_drops": int(finite.sum()),
            "n_diverged": int((~finite).sum()),
        }
    )  # type: ignore[return-value]


def check_refined(entry: str, model: str, loaded: Any, evaluated: dict[str, Any]) -> None:
    """A refined model (``<base>_ms``) was refined from the base model evaluated beside it
    (``evaluated``: model -> summary, holding ``model_fingerprint``; bases come first in
    the study's order)."""
    base = MODELS[model].refines
    if base is None or base not in evaluated:
        return
    if loaded.attrs["inputs"].get("base") != evaluated[base]["model_fingerprint"]:
        raise KoopError(
            f"{loaded.path}: stale, it was refined from another {base!r} model than the one "
            f"evaluated beside it; rerun `koop train --system {entry} --model {model}`"
        )


def relifted_diagnostic(members: list[Any], true: np.ndarray, u: np.ndarray, end: np.ndarray,
                        std: np.ndarray, pose_idx: list[int], linear: np.ndarray,
                        confidence: float) -> dict[str, Any] | None:
    """The re-lifted rollout of a Koopman model with inputs, ``x_{t+1} = C step(lift(x_t),
    u_t)`` (not a Koopman prediction): pose nRMSE up to each drop's end (mean over members,
    t interval over drops) and its paired difference from the model's own rollout
    (``linear``: (n_members, n_drops), the same drops). ``None`` for a model without B."""
    if not all(isinstance(mem, LinearKoopman) and mem.B is not None for mem in members):
        return None
    per_member = []
    for mem in members:
        pred = relifted_rollout(mem, true[:, 0], true.shape[1] - 1, u)
        with np.errstate(over="ignore", invalid="ignore"):
            scaled = (pred - true) / std
            pose_nerr = np.sqrt(np.mean(scaled[..., pose_idx] ** 2, axis=-1))
        per_member.append(per_drop_rms(pose_nerr, end, None))
    relift = np.mean(per_member, axis=0)
    own = np.mean(linear, axis=0)
    finite = np.isfinite(relift) & np.isfinite(own)
    ci = m.t_interval(relift[finite], confidence)
    diff = m.t_interval(relift[finite] - own[finite], confidence)
    return m.json_safe({
        "mean": float(ci.mean), "ci_low": float(ci.low), "ci_high": float(ci.high),
        "model_mean": float(own[finite].mean()) if finite.any() else None,
        "diff_mean": float(diff.mean), "diff_low": float(diff.low),
        "diff_high": float(diff.high), "n_drops": int(finite.sum()),
        "n_diverged": int((~np.isfinite(relift)).sum()),
    })


def family_intervals(errors: dict[str, np.ndarray], confidence: float, n_boot: int,
                     seed: int, family: str) -> dict[str, dict[str, Any]]:
    """Each model's mean over one family of errors (model -> (n_seeds, n_drops), the same
    drops), scored as the comparisons score it: a diverged drop counts as a failure at the
    family's worst finite error (``stats.score_diverged``), and with several seeds the
    interval is the two-level bootstrap over seeds and drops (``stats.model_interval``);
    one seed: the t interval over drops. ``n_diverged`` counts the capped drops."""
    if not errors:
        return {}
    capped, n_diverged, _ = score_diverged(errors)
    out = {}
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        for model, err in capped.items():
            ci = model_interval(err, confidence, n_boot, pair_rng(seed, model, family))
            spread = seed_spread(err)
            out[model] = m.json_safe({
                "mean": ci["mean"], "ci_low": ci["ci_low"], "ci_high": ci["ci_high"],
                "seed_low": spread.low, "seed_high": spread.high, "seed_std": spread.std,
                "n_drops": ci["n_drops"], "n_diverged": int(n_diverged[model]),
                "n_seeds": ci["n_seeds"], "seeds_sampled": ci["seeds_sampled"],
            })
    return out  # type: ignore[return-value]


def best_koopman(means: dict[str, float | None]) -> str | None:
    """The pre-declared "best Koopman model" of a horizon family: the model of role
    ``koopman`` with the lowest mean headline error (``means``: model -> the family
    interval's mean, diverged drops capped), the first in study order on a tie; None when no
    Koopman model has a finite mean."""
    scored = [(v, k, name) for k, (name, v) in enumerate(means.items())
              if name in MODELS and MODELS[name].role == "koopman" and v is not None
              and np.isfinite(v)]
    return min(scored)[2] if scored else None


def primary_pairs(means: dict[str, float | None]) -> list[tuple[str, str, str]]:
    """The primary family of one horizon: ``(model_a, model_b, question)`` for

    * ``ordering``: the adjacent pairs of the paper's ordering (``PAPER_ORDER``: combined -
      dkn, dkn - rbf) whose two models are evaluated;
    * ``refinement``: every multi-step fit against its base (``<m>_ms`` - ``<m>``, from
      ``ModelSpec.refines``) where both are evaluated;
    * ``yardstick``: the best Koopman model (:func:`best_koopman`) against every model of role
      ``yardstick``.

    ``means``: model -> mean headline error of the family, in study order. A pair named twice
    keeps its first question.
    """
    names = list(means)
    out: list[tuple[str, str, str]] = []
    seen: set[frozenset[str]] = set()

    def add(a: str, b: str, question: str) -> None:
        if frozenset((a, b)) not in seen:
            seen.add(frozenset((a, b)))
            out.append((a, b, question))

    for a, b in zip(PAPER_ORDER[:-1], PAPER_ORDER[1:], strict=True):
        if a in names and b in names:
            add(a, b, "ordering")
    for name in names:
        base = MODELS[name].refines if name in MODELS else None
        if base is not None and base in names and name == multistep_name(base):
            add(name, base, "refinement")
    best = best_koopman(means)
    if best is not None:
        for y in names:
            if y in MODELS and MODELS[y].role == "yardstick":
                add(best, y, "yardstick")
    return out


def compare_family(errors: dict[str, np.ndarray], intervals: dict[str, dict[str, Any]],
                   config: EvaluateConfig, seed: int) -> list[dict[str, Any]]:
    """Every pair of one horizon family as records: the primary family (:func:`primary_pairs`
    on the family's means, ``question`` recorded) and the secondary pairs, each with its own
    Holm correction."""
    declared = primary_pairs({name: intervals[name]["mean"] for name in errors})
    why = {frozenset((a, b)): q for a, b, q in declared}
    records = compare_all(errors, confidence=config.confidence, n_boot=config.n_boot,
                          seed=seed, primary=[(a, b) for a, b, _ in declared])
    return [d.to_dict() | {"question": why.get(frozenset((d.model_a, d.model_b)))}
            for d in records]


def _curves_csv(
    pose_err: np.ndarray, pose_nerr: np.ndarray, full_nerr: np.ndarray, end: np.ndarray,
    pose_names: list[str], confidence: float,
) -> str:
    """Per-step means over the drops still before their ``eval_end``, with t-intervals.

    ``pose_err`` (n_members, n_drops, n_steps, n_pose) in display units; the normalised
    errors (n_members, n_drops, n_steps). Members are averaged per drop first.
    """
    n_steps = pose_nerr.shape[-1]
    cols = ["step", "n_drops", "pose_nrmse_mean", "pose_nrmse_low", "pose_nrmse_high",
            "nrmse_mean", "nrmse_ci_low", "nrmse_ci_high"]
    for name in pose_names:
        cols += [f"err_{name}_mean", f"err_{name}_low", f"err_{name}_high"]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(cols)
    with np.errstate(invalid="ignore", over="ignore"):
        pn, fn, pe = pose_nerr.mean(0), full_nerr.mean(0), pose_err.mean(0)
    for t in range(n_steps):
        live = (end >= t) & np.isfinite(pn[:, t])
        if live.sum() < 1:
            break
        row: list[Any] = [t, int(live.sum())]
        for series in (pn[live, t], fn[live, t], *(pe[live, t, j] for j in range(pe.shape[-1]))):
            ci = m.t_interval(series, confidence)
            row += [ci.mean, ci.low, ci.high]
        writer.writerow([row[0], row[1], *(f"{v:.6g}" for v in row[2:])])
    return buf.getvalue()


def horizon_coverage(end: np.ndarray, horizons: tuple[int, ...]) -> dict[str, int]:
    """Drops each from-rest horizon covers in full: ``eval_end >= h`` for ``h<h>``, and a
    window of at least one step (``eval_end >= 1``) for ``to_end``."""
    end = np.asarray(end)
    return {f"h{h}": int((end >= h).sum()) for h in horizons} | {TO_END: int((end >= 1).sum())}


def _measured_batch(params: Params, entry: str, true: np.ndarray, u: np.ndarray | None,
                    end: np.ndarray, last: np.ndarray) -> ms.MeasuredBatch:
    """The (drop, start) queries of the measured-state evaluation, drawn from the stream
    ``(seed, "evaluate", entry, "starts")``. A horizon longer than every task window is
    scored nowhere (its counts say 0), not an error: the defaults must fit short studies."""
    config = params.evaluate.measured
    rng = rng_for(params.seed, "evaluate", entry, "starts")
    return ms.prepare(true, u, end, last, config.horizons, config.starts_per_drop, rng)


def _measured_errors(members: list[Any], batch: ms.MeasuredBatch, std: np.ndarray,
                     pose_idx: list[int], shown_idx: list[int], scale: np.ndarray, path: Path,
                     entry: str, model: str
                     ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], float]:
    """Per-drop measured-state errors of every member by horizon key (pose nRMSE, and the RMS
    of each state shown in physical units, ``shown_idx``, in display units, (n_members,
    n_drops, n_shown)), and the wall time per (start, step) of the rollouts."""
    started = time.perf_counter()
    try:
        pred = ms.rollouts(members, batch)
    except ValueError as exc:
        raise KoopError(f"{path}: {exc}; retrain it on the current trajectories "
                        f"(`koop train --system {entry} --model {model}`)") from None
    seconds = (time.perf_counter() - started) / max(batch.n_pairs * batch.n_steps, 1)
    return (ms.score(pred, batch, std, pose_idx),
            ms.score_pose_error(pred, batch, shown_idx, scale), seconds)


def state_intervals(errors: dict[str, np.ndarray], states: list[str], confidence: float,
                    n_boot: int, seed: int, family: str) -> dict[str, dict[str, Any]]:
    """Model -> pose state -> interval of per-drop errors in display units (``errors``: model
    -> (n_seeds, n_drops, n_pose)), each state its own family of :func:`family_intervals`
    (``family/<state>``)."""
    out: dict[str, dict[str, Any]] = {name: {} for name in errors}
    for j, state in enumerate(states):
        per_state = {name: err[..., j] for name, err in errors.items()}
        for name, iv in family_intervals(per_state, confidence, n_boot, seed,
                                         f"{family}/{state}").items():
            out[name][state] = iv
    return out


def _measured_summary(batch: ms.MeasuredBatch, errors: dict[str, dict[str, np.ndarray]],
                      pose_errors: dict[str, dict[str, np.ndarray]], states: list[str],
                      config: EvaluateConfig, seed: int) -> dict[str, Any]:
    """``summary["measured"]``: per horizon the drops covered and, over them, each model's
    interval (pose nRMSE and each pose state in display units) and the paired comparisons
    (as from rest: a primary family and the secondary pairs)."""
    covered = {ms.horizon_key(h): batch.covered(h) for h in batch.horizons}
    models = next(iter(errors.values())).keys() if errors else []
    scored = {k: {model: err[:, covered[k]] for model, err in errors[k].items()}
              for k in batch.keys}
    by_key = {k: family_intervals(scored[k], config.confidence, config.n_boot, seed,
                                  f"measured-{k}")
              for k in batch.keys}
    physical = {k: state_intervals({name: e[:, covered[k]]
                                    for name, e in pose_errors[k].items()},
                                   states, config.confidence, config.n_boot, seed,
                                   f"measured-{k}")
                for k in batch.keys}
    return {
        "starts_per_drop": config.measured.starts_per_drop,
        "horizons": batch.keys,
        "n_pairs": batch.n_pairs,
        "n_scored": {ms.horizon_key(h): batch.n_scored(h) for h in batch.horizons},
        "n_drops": {k: int(c.sum()) for k, c in covered.items()},
        "models": {
            model: {"pose_nrmse": {k: by_key[k][model] for k in batch.keys},
                    "pose_error": {k: physical[k][model] for k in batch.keys}}
            for model in models
        },
        "comparisons": {k: compare_family(scored[k], by_key[k], config, seed)
                        for k in batch.keys},
    }


@takes_params(PARAMS_KEYS, UPSTREAM_KEYS)
def run(
    params: Params,
    entry: str,
    data_dir: Path,
    trajectories: Path,
    out: Path,
    metrics_out: Path,
    timing: Path | None = None,
) -> dict[str, Any]:
    """Evaluate every model of ``entry``; model artefacts under ``data_dir/<entry>/models``."""
    config = params.evaluate
    data = read_trajectories(trajectories, entry)
    check_trajectories(params, entry, data)
    sim = build_system(data)
    stride = params.stride(entry)
    try:
        val = data.val.strided(stride)
    except ValueError as exc:
        raise KoopError(f"train.{entry}.stride: {exc}") from None
    n_steps = int(val.length().max()) - 1
    too_long = [h for h in config.horizons if h > n_steps]
    if too_long:
        raise KoopError(
            f"evaluate.horizons: {too_long} exceed the {n_steps} model steps of the {entry} "
            "validation task windows; lower them or lengthen the drops"
        )
    true = val.x[:, : n_steps + 1]
    # recorded inputs drive every model with a B; models without one ignore them
    u_val = None if val.u is None else val.u[:, :n_steps]
    end = np.minimum(val.per_trajectory.get("eval_end", np.full(true.shape[0], n_steps)),
                     n_steps)
    task_end = np.minimum(val.length() - 1, n_steps)
    train = data.train.strided(stride)
    in_window = np.arange(train.x.shape[1])[None, :] < train.length()[:, None]
    std = StateScaling.fit(train.x[in_window]).std
    pose_idx = [p.index for p in sim.reported_pose()]  # the headline (normalised) error
    # the states whose error is also given in physical units: the pose, and any states the
    # system adds (the block's velocity)
    pose = list(sim.reported_states())
    names = list(data.attrs["state_names"])
    shown_idx = [p.index for p in pose]
    pose_names = [names[j] for j in shown_idx]
    scale = np.array([p.scale for p in pose])
    dt_model = float(data.attrs["dt"]) * stride
    phases_true = sim.phase_masks(
        true, {k: v[:, : n_steps + 1] for k, v in val.per_sample.items()}
    )
    inside = np.arange(n_steps + 1)[None, :] <= end[:, None]
    # prediction h steps ahead from measured states (koopcli.stages.measured)
    batch = _measured_batch(params, entry, true, u_val, end, task_end)
    measured_errors: dict[str, dict[str, np.ndarray]] = {k: {} for k in batch.keys}
    measured_pose: dict[str, dict[str, np.ndarray]] = {k: {} for k in batch.keys}
    pose_errors: dict[str, np.ndarray] = {}  # model -> (n_members, n_drops, n_pose), to end
    measured_seconds: dict[str, float] = {}

    keys = horizon_keys(config.horizons)
    limits: dict[str, int | None] = {f"h{h}": h for h in config.horizons} | {TO_END: None}
    errors: dict[str, dict[str, np.ndarray]] = {k: {} for k in keys}
    summary_models: dict[str, Any] = {}
    tree: dict[str, Any] = {}
    plots: dict[str, str] = {}
    rollout_seconds: dict[str, float] = {}
    relifted: dict[str, Any] = {}
    for model in params.models_of(entry):
        path = model_path(data_dir, entry, model)
        loaded = read_model(path, entry, model)
        check_model(params, entry, model, loaded, data)
        check_refined(entry, model, loaded, summary_models)
        started = time.perf_counter()
        try:
            preds = np.stack([mem.rollout(true[:, 0], n_steps, u_val)
                              for mem in loaded.members])
        except ValueError as exc:
            raise KoopError(f"{path}: {exc}; retrain it on the current trajectories "
                            f"(`koop train --system {entry} --model {model}`)") from None
        rollout_seconds[model] = (time.perf_counter() - started) / max(n_steps, 1)
        merr, mpose, measured_seconds[model] = _measured_errors(
            loaded.members, batch, std, pose_idx, shown_idx, scale, path, entry, model)
        for key, value in merr.items():
            measured_errors[key][model] = value
            measured_pose[key][model] = mpose[key]
        with np.errstate(over="ignore", invalid="ignore"):
            diff = preds - true[None]
            scaled = diff / std
            full_nerr = np.sqrt(np.mean(scaled * scaled, axis=-1))
            pose_nerr = np.sqrt(np.mean(scaled[..., pose_idx] ** 2, axis=-1))
            pose_err = np.abs(diff[..., shown_idx]) * scale
        spec = MODELS[model]
        info: dict[str, Any] = {
            "role": spec.role,
            "description": spec.description,
            "n_members": len(loaded.members),
            "n_lift": loaded.members[0].n_lift,
            "n_input": loaded.members[0].n_input,
            "parameter_count": loaded.members[0].parameter_count(),
            "spectral_radius_members": loaded.attrs.get("spectral_radius"),
            "model_fingerprint": loaded.attrs["fingerprint"],
            "pose_nrmse": {},
            "nrmse": {},
            "pose_rmse": {},
        }
        for key in keys:
            per_drop = per_drop_rms(pose_nerr, end, limits[key])
            errors[key][model] = per_drop  # its interval: family_intervals, below
            info["nrmse"][key] = _interval(per_drop_rms(full_nerr, end, limits[key]),
                                           config.confidence)
        pose_errors[model] = np.stack([per_drop_rms(pose_err[..., j], end, None)
                                       for j in range(len(pose_names))], axis=-1)
        info["pose_rmse"] = {
            name: _interval(pose_errors[model][..., j], config.confidence)
            for j, name in enumerate(pose_names)
        }
        info["pose_units"] = {name: p.unit for name, p in zip(pose_names, pose, strict=True)}
        info["phases"] = {}
        for phase, mask in phases_true.items():
            mk = mask & inside
            value, count = m.masked_rmse(np.nanmean(full_nerr, axis=0), mk)
            info["phases"][phase] = {"nrmse": m.finite_or_none(value), "n_samples": count}
        info["outcomes"] = sim.outcome_metrics(preds, true, {"task_end": task_end}, dt_model)
        plots[model] = _curves_csv(pose_err, pose_nerr, full_nerr, end, pose_names,
                                   config.confidence)
        eig = loaded.members[0].spectrum()
        node: dict[str, Any] = {"x_pred": preds[0].astype(np.float32)}
        node.update({f"err_{k}": errors[k][model] for k in keys})
        node.update({f"merr_{k}": value for k, value in merr.items()})
        if eig is not None:
            node["eig_real"], node["eig_imag"] = eig.real.copy(), eig.imag.copy()
            info.update(m.spectral_summary(eig))
        tree[model] = node
        summary_models[model] = info
        if u_val is not None and spec.role == "koopman":
            diag = relifted_diagnostic(loaded.members, true, u_val, end, std, pose_idx,
                                       errors[TO_END][model], config.confidence)
            if diag is not None:
                relifted[model] = diag

    intervals = {key: family_intervals(errors[key], config.confidence, config.n_boot,
                                       params.seed, key) for key in keys}
    for key in keys:
        for model, interval in intervals[key].items():
            summary_models[model]["pose_nrmse"][key] = interval
    for model, states in state_intervals(pose_errors, pose_names, config.confidence,
                                         config.n_boot, params.seed, TO_END).items():
        summary_models[model]["pose_error"] = states
    comparisons = {key: compare_family(errors[key], intervals[key], config, params.seed)
                   for key in keys}
    summary = m.json_safe({
        "entry": entry,
        "system": str(data.attrs["system"]),
        "n_val": int(true.shape[0]),
        "inputs": list(data.attrs.get("input_names", [])),
        "n_steps": n_steps,
        "dt_model": dt_model,
        "confidence": config.confidence,
        "horizons": keys,
        "pose_states": pose_names,
        "normalisation_std": [float(s) for s in std],
        "eval_end_steps": {"min": int(end.min()), "median": float(np.median(end)),
                           "max": int(end.max())},
        "left_domain": int(np.sum(val.per_trajectory.get("left_domain", 0))),
        "params_evaluate": dump(config),
        "models": summary_models,
        "comparisons": comparisons,
        "horizon_coverage": horizon_coverage(end, config.horizons),
        "measured": _measured_summary(batch, measured_errors, measured_pose, pose_names,
                                      config, params.seed),
        "relifted": relifted,
    })
    inputs = {"trajectories": data.fingerprint,
              **{k: v["model_fingerprint"] for k, v in summary_models.items()}}
    attrs = {
        "entry": entry,
        "models": list(params.models_of(entry)),
        "stride": stride,
        "params": dump(config),
        "seed": params.seed,
        "inputs": inputs,
        "fingerprint": evaluation_fingerprint(params, entry, inputs),
    }
    parse_metrics(summary, str(metrics_out))  # the schema the report reads, before any write
    write_eval(out, {**tree, "t": val.t[: n_steps + 1], "eval_end": end,
                     "measured_starts": batch.starts}, attrs)
    write_file_atomic(metrics_out, json.dumps(summary, indent=2, allow_nan=False) + "\n")
    for model, text in plots.items():
        write_file_atomic(plots_path(data_dir, entry, model), text)
    if timing is not None:
        write_timing(timing, {"stage": f"evaluate@{entry}",
                              "rollout_seconds_per_step": rollout_seconds,
                              "measured_seconds_per_start_step": measured_seconds})
    return summary  # type: ignore[return-value]
