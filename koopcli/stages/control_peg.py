"""Stage ``control`` on the peg (``control.<entry>.task: peg``): Koopman MPC guides the peg
into the hole through contact, against the passive drop, a grid-tuned compliant PD and a
sampling MPC (MPPI) on the true simulator.

For one peg entry whose drops record inputs (``simulate.<entry>.excitation``):

1. the Koopman models ``control.<entry>.models`` (member 0, with ``B``), checked current,
   and each one's open-loop lateral error on the validation drops with their inputs;
2. held-out insertion tasks (starts across the chamfer and beyond it, the paper's tilts,
   some initial velocity) and, from another seed stream, the PD's training tasks;
3. every controller in closed loop on the true simulator at the models' step, on the same
   held-out tasks (the reference planner on the first ``ref_n_tasks`` of them).

Writes ``data/<entry>/control/<controller>.zarr`` (states, inputs, contact forces, starts,
outcomes; byte-stable), ``data/<entry>/control_metrics.json`` (success and wedge rates with
Wilson intervals, time to insertion, peak contact force, violations; no wall times) and
the solve times to the timing file.
"""

from __future__ import annotations

import itertools
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from koopcli.control.config import PegControlConfig
from koopcli.control.mpc import MPCWeights, mpc_for
from koopcli.control.peg import (
    OUTCOMES,
    CompliantPD,
    Passive,
    PDGains,
    PegMPPI,
    PegPlant,
    PegRun,
    PegTask,
    draw_starts,
    run_lockstep,
    run_metrics,
)
from koopcli.errors import ParamsError
from koopcli.io.artefacts import read_trajectories, trajectories_path, write_timing
from koopcli.io.store import write_file_atomic, write_group
from koopcli.metrics import json_safe
from koopcli.params import Params, dump, fingerprint
from koopcli.progress import say
from koopcli.seeding import int_seed_for, rng_for
from koopcli.stages.control import (
    controller_name,
    load_models,
    mpc_label,
    open_loop_error,
    solve_time_summary,
)
from koopcli.stages.freshness import check_trajectories
from koopcli.stats import mean_interval, wilson_interval

LABELS = {
    "passive": "No force (passive drop)",
    "pd": "Compliant PD (grid-tuned)",
    "mppi": "MPPI (true simulator)",
}
"""The baselines' artefact name -> label; each Koopman MPC is ``koopman_mpc_<model>``."""


def _peg(params: Params, entry: str, cfg: PegControlConfig) -> Any:
    from koopcli.systems.peg.system import Peg

    if params.module(entry) != "peg":
        raise ParamsError(f"control.{entry}.task: 'peg' needs a peg entry, not "
                          f"{params.module(entry)!r}")
    sim = params.simulation(entry)
    exc = sim.excitation
    if exc is None:
        raise ParamsError(f"control.{entry}: simulate.{entry} records no inputs; add "
                          f"simulate.{entry}.excitation so the models learn a B")
    for i, name in enumerate(("Fx", "Fy")):
        if cfg.u_max[i] > exc.u_max[i] * (1 + 1e-12):
            raise ParamsError(f"control.{entry}.u_max: |{name}| <= {cfg.u_max[i]} N exceeds "
                              f"the excitation bound {exc.u_max[i]} N the models learned "
                              f"from (simulate.{entry}.excitation.u_max)")
    for name in cfg.models:
        if name not in params.models_of(entry):
            raise ParamsError(f"control.{entry}.models: {name!r} is not a model of the entry "
                              f"({', '.join(params.models_of(entry))})")
    return Peg(sim)


def summary(tasks: list[dict[str, Any]], confidence: float) -> dict[str, Any]:
    """Over tasks: outcome counts, success and wedge rates with Wilson intervals, time to
    insertion (over the inserted) and peak contact force, violations, steps not solved."""
    n = len(tasks)
    counts = {o: sum(t["outcome"] == o for t in tasks) for o in OUTCOMES}

    def rate(k: int) -> dict[str, Any]:
        low, high = wilson_interval(k, n, confidence)
        return {"n": k, "rate": k / n if n else float("nan"), "low": low, "high": high}

    tti = np.array([t["time_to_insert_s"] for t in tasks if t["time_to_insert_s"] is not None])
    force = np.array([t["peak_contact_force_n"] for t in tasks
                      if t["peak_contact_force_n"] is not None])
    return {
        "n_tasks": n,
        "outcomes": counts,
        "success": rate(counts["inserted"]),
        "wedged": rate(counts["wedged"]),
        "time_to_insert_s": {"median": float(np.median(tti)) if tti.size else None,
                             **(mean_interval(tti, confidence) if tti.size > 1 else {})},
        "peak_contact_force_n": {"median": float(np.median(force)) if force.size else None,
                                 "max": float(force.max()) if force.size else None,
                                 **(mean_interval(force, confidence)
                                    if force.size > 1 else {})},
        "violations": int(sum(t["violations"] for t in tasks)),
        "steps_not_solved": int(sum(t["steps_not_solved"] for t in tasks)),
    }


def tune_pd(cfg: PegControlConfig, plant: PegPlant, task: PegTask, starts: np.ndarray,
            n_steps: int, dt: float, u_max: np.ndarray) -> tuple[PDGains, dict[str, Any]]:
    """The grid point with the most insertions on the training ``starts``, ties broken by
    the shorter mean time to insertion, then grid order."""
    best: tuple[float, float] | None = None
    chosen = None
    for kp, kd, kth, fy in itertools.product(cfg.pd_kp, cfg.pd_kd, cfg.pd_k_theta, cfg.pd_fy):
        gains = PDGains(kp, kd, kth, fy)
        runs = run_lockstep(plant, [CompliantPD(gains, u_max)] * len(starts), starts, task,
                            n_steps)
        per = [run_metrics(r, dt, u_max) for r in runs]
        k = sum(m["success"] for m in per)
        tti = [m["time_to_insert_s"] for m in per if m["success"]]
        key = (-k, float(np.mean(tti)) if tti else math.inf)
        if best is None or key < best:
            best, chosen = key, gains
    assert chosen is not None and best is not None
    return chosen, {"n_inserted": -int(best[0]), "n_tasks": len(starts),
                    "mean_time_to_insert_s": best[1] if math.isfinite(best[1]) else None}


def run_peg(
    params: Params,
    entry: str,
    data_dir: Path,
    out_dir: Path,
    metrics_out: Path,
    timing: Path,
) -> dict[str, Any]:
    """Insertion runs of peg entry ``entry`` on its trained models under ``data_dir``."""
    cfg = params.control(entry)
    assert isinstance(cfg, PegControlConfig)
    peg = _peg(params, entry, cfg)
    sim, geo = peg.config, peg.geometry
    data = read_trajectories(trajectories_path(data_dir, entry), entry)
    check_trajectories(params, entry, data)
    stride = params.stride(entry)
    dt = float(data.attrs["dt"]) * stride
    n_steps = int(round(cfg.run_duration / dt))
    if n_steps < 2:
        raise ParamsError(f"control.{entry}.run_duration: {cfg.run_duration} s holds fewer "
                          f"than 2 control intervals of {dt:g} s")
    models, model_fps = load_models(params, entry, cfg, data_dir, data)  # type: ignore[arg-type]
    for name, model in models.items():
        if model.n_input != 2:
            raise ParamsError(f"control.{entry}.models: {name!r} has {model.n_input} inputs; "
                              "the peg takes (Fx, Fy)")
    u_max = np.asarray(cfg.u_max, float)
    atol = np.array([sim.atol] * 3 + [sim.velocity_atol] * 3)
    plant = PegPlant(geo.as_array(), peg.physics.as_array(geo), sim.peg_mass, sim.gravity,
                     sim.rtol, atol, dt, stride)
    task = PegTask(geo, cfg.insert_depth, max(1, int(round(cfg.wedge_window / dt))),
                   sim.wedge_slide_max)
    box = dict(offset=cfg.start_offset, height=cfg.start_height,
               tilt_max=math.radians(cfg.tilt_max_deg), xdot=cfg.start_xdot,
               ydot=cfg.start_ydot)
    try:
        starts = draw_starts(geo, cfg.n_tasks, rng_for(params.seed, "control", entry, "tasks"),
                             **box)
        tr_starts = draw_starts(geo, cfg.pd_n_tasks,
                                rng_for(params.seed, "control", entry, "pd-tasks"), **box)
    except ValueError as exc:
        raise ParamsError(f"control.{entry}.start_height: {exc}") from None
    out_dir.mkdir(parents=True, exist_ok=True)
    walls: dict[str, float] = {}
    t_start = time.perf_counter()
    try:
        val = data.val.strided(stride)
    except ValueError as exc:
        raise ParamsError(f"train.{entry}.stride: {exc}") from None
    open_loop = {}
    for name, model in models.items():
        open_loop[name] = open_loop_error(model, val.x, val.u, cfg.horizon)

    n_grid = len(cfg.pd_kp) * len(cfg.pd_kd) * len(cfg.pd_k_theta) * len(cfg.pd_fy)
    say(f"control {entry}: tuning the PD on {cfg.pd_n_tasks} training tasks ({n_grid} gains)")
    tic = time.perf_counter()
    gains, pd_score = tune_pd(cfg, plant, task, tr_starts, n_steps, dt, u_max)
    walls["pd_tuning_s"] = time.perf_counter() - tic

    weights = MPCWeights(np.diag(cfg.q), np.diag(cfg.r_input), np.diag(cfg.r_rate))
    labels = dict(LABELS) | {controller_name(n): mpc_label(n, m) for n, m in models.items()}
    order = ["passive", "pd", *(controller_name(n) for n in models), "mppi"]
    ref_idx = np.arange(cfg.ref_n_tasks)
    inputs = {"trajectories": data.fingerprint,
              **{f"model:{n}": fp for n, fp in model_fps.items()}}
    fp = fingerprint("control", params.seed, entry, dump(cfg), dump(sim), stride, inputs)
    results: dict[str, Any] = {}
    solve_times: dict[str, Any] = {}
    for name in order:
        idx = ref_idx if name == "mppi" else np.arange(cfg.n_tasks)
        say(f"control {entry}: {labels[name]} on {idx.size} tasks of {cfg.run_duration} s")
        tic = time.perf_counter()
        runs: list[PegRun]
        if name in ("passive", "pd"):  # no state between calls: all tasks in lock step
            ctrl: Any = Passive() if name == "passive" else CompliantPD(gains, u_max)
            runs = run_lockstep(plant, [ctrl] * idx.size, starts[idx], task, n_steps)
        else:
            if name == "mppi":
                ctrl = PegMPPI(plant, cfg.ref_horizon, cfg.ref_replan, cfg.ref_samples,
                               np.asarray(cfg.q), np.asarray(cfg.r_input), u_max,
                               cfg.ref_sigma * u_max, cfg.ref_temperature, cfg.ref_iterations,
                               int_seed_for(params.seed, "control", entry, "mppi"))
            else:
                ctrl = mpc_for(models[name.removeprefix("koopman_mpc_")], cfg.horizon,
                               weights, u_max, eps=cfg.osqp_eps, max_iter=cfg.osqp_max_iter,
                               sqp_iterations=cfg.sqp_iterations)
            runs = [run_lockstep(plant, [ctrl], starts[i:i + 1], task, n_steps)[0]
                    for i in idx]
        walls[f"closed_loop_{name}_s"] = time.perf_counter() - tic
        tasks = [run_metrics(r, dt, u_max) | {"task": int(i)} for r, i in zip(runs, idx,
                                                                            strict=True)]
        sub = [t for t in tasks if t["task"] < cfg.ref_n_tasks]
        results[name] = {"label": labels[name],
                         "subsets": {"all": summary(tasks, cfg.confidence),
                                     "ref": summary(sub, cfg.confidence)},
                         "per_task": tasks}
        solve_times[name] = solve_time_summary(runs)  # type: ignore[arg-type]
        write_group(
            out_dir / f"{name}.zarr", "control",
            {"states": np.stack([r.x for r in runs]), "inputs": np.stack([r.u for r in runs]),
             "contact_force": np.stack([r.force for r in runs]), "starts": starts[idx],
             "task": idx.astype(np.int64),
             "steps": np.array([r.n_run for r in runs], np.int64),
             "outcome": np.array([OUTCOMES.index(r.outcome) for r in runs], np.int8)},
            {"entry": entry, "controller": name, "label": labels[name], "params": dump(cfg),
             "seed": params.seed, "inputs": inputs, "fingerprint": fp,
             "u_max": u_max.tolist(), "dt": dt, "outcomes": list(OUTCOMES)},
            finite=False,  # a run holds NaN after it stopped (inserted, or the plant failed)
        )
    metrics = {
        "entry": entry,
        "task": "peg",
        "params": dump(cfg),
        "seed": params.seed,
        "inputs": inputs,
        "fingerprint": fp,
        "u_max": u_max.tolist(),
        "dt": dt,
        "n_steps": n_steps,
        "confidence": cfg.confidence,
        "reference": task.reference().tolist(),
        "geometry": geo.to_attrs(),
        "models": {n: {"controller": controller_name(n), "n_lift": m.n_lift,
                       "open_loop": open_loop[n]} for n, m in models.items()},
        "n_val_runs": int(val.x.shape[0]),
        "pd": {"kp": gains.kp, "kd": gains.kd, "k_theta": gains.k_theta, "fy": gains.fy,
               **pd_score},
        "order": order,
        "ref_tasks": ref_idx.tolist(),
        "tasks": [{"start": s.tolist()} for s in starts],
        "controllers": results,
    }
    write_file_atomic(metrics_out, json.dumps(json_safe(metrics), indent=1, sort_keys=True)
                      + "\n")
    walls["stage_s"] = time.perf_counter() - t_start
    write_timing(timing, {"stage": "control", "entry": entry, "fingerprint": fp,
                          "walls": walls, "solve_times": solve_times})
    return {"metrics": metrics, "solve_times": solve_times, "walls": walls}
