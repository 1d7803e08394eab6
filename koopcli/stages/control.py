"""Stage ``control``: Koopman MPC through stick-slip on the true simulator, against a tuned
PID and nonlinear MPC on the true model.

For one study entry of the block whose trajectories record inputs
(``simulate.<entry>.excitation``), params ``control.<entry>``:

1. the Koopman models ``control.<entry>.models`` as the train stage fitted them on the
   entry's excitation (``data/<entry>/models/<name>.zarr``, member 0; refused if stale or
   without ``B``), and each one's open-loop error on the validation runs with their
   recorded inputs;
2. held-out tasks (start state, target inside or outside the sticking band
   ``|r| <= F_brk / k``) and, from another seed stream, the PID's training tasks;
3. one Koopman MPC (OSQP) per model, the grid-tuned PID and NMPC on the same held-out tasks
   in closed loop on the true simulator, at the models' step.

The peg's insertion task (``control.<entry>.task: peg``) is
:func:`koopcli.stages.control_peg.run_peg`.

Writes ``data/<entry>/control/<controller>.zarr`` (states, inputs, targets, starts; byte-
stable, no wall times), ``data/<entry>/control_metrics.json`` (tracking metrics with
intervals over tasks; no wall times) and the solve times to the timing file, outside DVC's
outputs.
"""

from __future__ import annotations

import functools
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from koopcli.control import PID, BlockNMPC, MPCWeights, run_many, tune_pid
from koopcli.control.closed_loop import ClosedLoopRun
from koopcli.control.config import ControlConfig
from koopcli.control.metrics import tracking_metrics
from koopcli.control.mpc import mpc_for
from koopcli.errors import ParamsError
from koopcli.io.artefacts import (  # noqa: F401 - path helpers re-exported for callers
    TrajectorySet,
    control_dir,
    control_metrics_path,
    control_path,
    model_path,
    read_model,
    read_trajectories,
    trajectories_path,
    write_timing,
)
from koopcli.io.store import write_file_atomic, write_group
from koopcli.metrics import json_safe
from koopcli.models import LinearKoopman
from koopcli.params import Params, dump, fingerprint
from koopcli.progress import say
from koopcli.seeding import rng_for
from koopcli.stages.freshness import check_model, check_trajectories
from koopcli.stats import mean_interval, wilson_interval  # noqa: F401 - wilson re-exported
from koopcli.systems.block import SlidingBlock

CONTROLLERS: dict[str, str] = {
    "pid": "PID (grid-tuned)",
    "nmpc": "NMPC (true model, L-BFGS-B)",
}
"""The baselines' artefact name -> label; each Koopman MPC is ``koopman_mpc_<model>``,
before them in report order."""

SUBSETS = ("all", "inside", "outside")




# --- inputs ------------------------------------------------------------------------------


def _block(params: Params, entry: str, cfg: ControlConfig) -> SlidingBlock:
    module = params.module(entry)
    if module != "block":
        raise ParamsError(f"control.{entry}: system {module!r} has no control stage (block)")
    block = SlidingBlock(params.simulation(entry))
    exc = block.config.excitation
    if exc is None:
        raise ParamsError(f"control.{entry}: simulate.{entry} records no inputs; add "
                          f"simulate.{entry}.excitation so the models learn a B")
    if block.config.stiffness <= 0:
        raise ParamsError(f"simulate.{entry}.stiffness=0: the block has no sticking band "
                          "|x| <= F_brk / k to place the control targets around")
    if cfg.u_max * block.config.breakaway_force > exc.u_max[0] * (1 + 1e-12):
        raise ParamsError(
            f"control.{entry}.u_max: {cfg.u_max} F_brk = "
            f"{cfg.u_max * block.config.breakaway_force:.4g} N exceeds the excitation bound "
            f"simulate.{entry}.excitation.u_max = {exc.u_max[0]:.4g} N the models learned from")
    for name in cfg.models:
        if name not in params.models_of(entry):
            raise ParamsError(f"control.{entry}.models: {name!r} is not a model of the entry "
                              f"({', '.join(params.models_of(entry))})")
    return block


def controller_name(model: str) -> str:
    """Artefact name of the Koopman MPC that plans with ``model``."""
    return f"koopman_mpc_{model}"


def mpc_label(name: str, model: LinearKoopman) -> str:
    """The report label of the Koopman MPC that plans with ``model``."""
    if getattr(model, "kind", "linear") == "bilinear":
        return f"Koopman MPC ({name}, bilinear SQP, OSQP)"
    return f"Koopman MPC ({name}, OSQP)"


def load_models(params: Params, entry: str, cfg: ControlConfig, data_dir: Path,
                data: TrajectorySet) -> tuple[dict[str, LinearKoopman], dict[str, str]]:
    """Member 0 of each of ``cfg.models``, checked current for the trajectories ``data``
    and to have an input matrix, and each model artefact's fingerprint."""
    out, fingerprints = {}, {}
    for name in cfg.models:
        loaded = read_model(model_path(data_dir, entry, name), entry, name)
        check_model(params, entry, name, loaded, data)
        member = loaded.members[0]
        if not isinstance(member, LinearKoopman) or member.B is None:
            raise ParamsError(f"control.{entry}.models: {name!r} has no input matrix B "
                              "(a yardstick that ignores the input); name a Koopman model")
        out[name] = member
        fingerprints[name] = str(loaded.attrs["fingerprint"])
    return out, fingerprints


def draw_tasks(
    cfg: ControlConfig, band: float, n: int, n_inside: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` tasks, the first ``n_inside`` with targets inside the band: starts (n, 2) (m,
    m/s), targets (n,) m, inside (n,) bool."""
    inside = np.arange(n) < n_inside
    n_out = n - n_inside
    # Stratified draws (one per equal slice of the range, slices shuffled), so a few tasks
    # still cover the range: inside targets across the band, outside targets from just
    # beyond it to the far end, alternating in sign.
    def strata(k: int) -> np.ndarray:
        return rng.permutation((np.arange(k) + rng.uniform(size=k)) / max(k, 1))

    r_in = (2.0 * strata(n_inside) - 1.0) * cfg.target_inside * band
    low, high = cfg.target_outside
    sign = np.where(np.arange(n_out) % 2 == 0, 1.0, -1.0)
    r_out = (low + (high - low) * strata(n_out)) * band * sign
    targets = np.concatenate([r_in, r_out])
    starts = np.column_stack([rng.uniform(*cfg.start_position, n),
                              rng.uniform(*cfg.start_velocity, n)])
    return starts, targets, inside


def open_loop_error(model: LinearKoopman, x: np.ndarray, u: np.ndarray, horizon: int
                    ) -> dict[str, float]:
    """RMS position error (m) of the model's prediction from each trajectory's first state:
    over steps 1..horizon, at the horizon, and over the whole trajectory."""
    err = model.rollout(x[:, 0], x.shape[1] - 1, u)[..., 0] - x[..., 0]
    h = min(horizon, err.shape[1] - 1)
    return {
        "horizon_steps": h,
        "rms_x_to_horizon_m": float(np.sqrt(np.mean(err[:, 1:h + 1] ** 2))),
        "rms_x_at_horizon_m": float(np.sqrt(np.mean(err[:, h] ** 2))),
        "rms_x_to_end_m": float(np.sqrt(np.mean(err[:, 1:] ** 2))),
    }


class _Recorder:
    """A controller that also counts the steps whose solver did not report "solved"."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.not_solved: list[int] = []

    def reset(self) -> None:
        self.inner.reset()
        self.not_solved.append(0)

    def control(self, x: np.ndarray, target: float) -> float:
        u = self.inner.control(x, target)
        status = getattr(self.inner, "last_status", "solved")
        if status != "solved":
            self.not_solved[-1] += 1
        return u


# --- metrics -----------------------------------------------------------------------------


def per_task(runs: Sequence[ClosedLoopRun], u_max: float, cfg: ControlConfig
             ) -> list[dict[str, Any]]:
    out = []
    for run in runs:
        m = tracking_metrics(run, u_max, band=cfg.settle_band, tol=cfg.success_tol)
        out.append({"rms_error": m.rms_error, "final_error": m.final_error,
                    "settle_time": m.settle_time, "violations": m.violations,
                    "success": m.success, "failed": run.failed})
    return out


def subset_summary(tasks: list[dict[str, Any]], confidence: float) -> dict[str, Any]:
    """Over tasks: mean RMS and final error with t intervals, median settle time (None when
    half or more never settle), total violations, success rate with its Wilson interval."""
    n = len(tasks)
    settle = np.array([t["settle_time"] for t in tasks], float)
    k = int(sum(t["success"] for t in tasks))
    low, high = wilson_interval(k, n, confidence)
    median = float(np.median(settle)) if n else float("nan")
    return {
        "n_tasks": n,
        "rms_error": mean_interval(np.array([t["rms_error"] for t in tasks]), confidence),
        "final_error": mean_interval(np.array([t["final_error"] for t in tasks]),
                                      confidence),
        "settle_time_median": median if np.isfinite(median) else None,
        "n_settled": int(np.isfinite(settle).sum()),
        "violations": int(sum(t["violations"] for t in tasks)),
        "success": {"n": k, "rate": k / n if n else float("nan"), "low": low, "high": high},
    }


def solve_time_summary(runs: Sequence[ClosedLoopRun]) -> dict[str, Any]:
    """Median, p95 and a log-spaced histogram of the per-step wall times, s."""
    s = np.concatenate([r.solve_s[np.isfinite(r.solve_s)] for r in runs])
    edges = np.geomspace(1e-6, 1.0, 61)
    counts, _ = np.histogram(np.clip(s, edges[0], edges[-1]), bins=edges)
    return {
        "n_steps": int(s.size),
        "median_s": float(np.median(s)),
        "p95_s": float(np.percentile(s, 95)),
        "mean_s": float(np.mean(s)),
        "max_s": float(np.max(s)),
        "quantiles_s": {f"p{q}": float(np.percentile(s, q)) for q in (5, 25, 50, 75, 95, 99)},
        "hist_edges_s": edges.tolist(),
        "hist_counts": counts.tolist(),
    }


# --- the stage ---------------------------------------------------------------------------


def _one_blas_thread(fn: Any) -> Any:
    """Run ``fn`` with BLAS on one thread: the closed loops are small products beside the
    numba simulator's threads, and several BLAS threads per product only oversubscribe the
    cores (a bilinear MPC step took 9.4 ms with them, 5.3 ms without). The solve times are
    then one core's, as in ``benchmarks/control.md``."""

    @functools.wraps(fn)
    def inner(*args: Any, **kwargs: Any) -> Any:
        from threadpoolctl import threadpool_limits  # scikit-learn's dependency

        with threadpool_limits(1, user_api="blas"):
            return fn(*args, **kwargs)

    return inner


@_one_blas_thread
def run(
    params: Params,
    entry: str,
    data_dir: Path,
    out_dir: Path,
    metrics_out: Path,
    timing: Path,
) -> dict[str, Any]:
    """Control runs of study entry ``entry`` on its trained models under ``data_dir``: the
    block's tracking task or the peg's insertion task (``control.<entry>.task``)."""
    cfg = params.control(entry)
    if cfg.task == "peg":
        from koopcli.stages.control_peg import run_peg

        return run_peg(params, entry, data_dir, out_dir, metrics_out, timing)
    block = _block(params, entry, cfg)
    data = read_trajectories(trajectories_path(data_dir, entry), entry)
    check_trajectories(params, entry, data)
    stride = params.stride(entry)
    dt = float(data.attrs["dt"]) * stride
    if cfg.run_duration < 2 * dt:
        raise ParamsError(f"control.{entry}.run_duration: {cfg.run_duration} s holds fewer "
                          f"than 2 control intervals of {dt:g} s")
    models, model_fps = load_models(params, entry, cfg, data_dir, data)
    bc = block.config
    u_max = cfg.u_max * bc.breakaway_force
    band = bc.breakaway_force / bc.stiffness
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
        open_loop[name]["duration_s"] = float(val.t[-1] - val.t[0])

    starts, targets, inside = draw_tasks(cfg, band, cfg.n_tasks, cfg.n_inside,
                                         rng_for(params.seed, "control", entry, "tasks"))
    tr_starts, tr_targets, _ = draw_tasks(
        cfg, band, cfg.pid_n_tasks, (cfg.pid_n_tasks + 1) // 2,
        rng_for(params.seed, "control", entry, "pid-tasks"))
    n_steps = int(round(cfg.run_duration / dt))
    q = (cfg.q_position, cfg.q_velocity)
    try:
        nmpc = BlockNMPC(block, dt, cfg.horizon, q, cfg.r_input, cfg.r_rate, u_max,
                         n_sub=cfg.nmpc_n_sub, move_block=cfg.nmpc_move_block,
                         maxiter=cfg.nmpc_maxiter, ftol=cfg.nmpc_ftol)
    except ValueError as exc:
        raise ParamsError(f"control.{entry}.nmpc_n_sub: {exc}") from None

    def rk4_plant(x: np.ndarray, u: float, dt: float) -> np.ndarray:
        return np.array(nmpc.interval(float(x[0]), float(x[1]), float(u))[:2])

    def pid_score(pid: PID) -> float:
        runs = run_many(rk4_plant, pid, tr_starts, tr_targets, n_steps, dt)
        per = [tracking_metrics(r, u_max, cfg.settle_band, cfg.success_tol) for r in runs]
        return float(np.mean([m.rms_error + cfg.pid_final_weight * m.final_error
                              for m in per]))

    say(f"control {entry}: tuning the PID on {cfg.pid_n_tasks} training tasks "
        f"({len(cfg.pid_kp) * len(cfg.pid_ki) * len(cfg.pid_kd)} gains)")
    tic = time.perf_counter()
    gains, score, _ = tune_pid(pid_score, dt, u_max, cfg.pid_kp, cfg.pid_ki, cfg.pid_kd)
    walls["pid_tuning_s"] = time.perf_counter() - tic

    weights = MPCWeights.diagonal(list(q), cfg.r_input, cfg.r_rate)
    controllers: dict[str, Any] = {
        controller_name(name): mpc_for(model, cfg.horizon, weights, u_max, eps=cfg.osqp_eps,
                                       max_iter=cfg.osqp_max_iter,
                                       sqp_iterations=cfg.sqp_iterations)
        for name, model in models.items()
    }
    controllers |= {"pid": PID(gains, dt, u_max), "nmpc": nmpc}
    labels = {controller_name(n): mpc_label(n, m) for n, m in models.items()} | {
        "pid": CONTROLLERS["pid"], "nmpc": CONTROLLERS["nmpc"]}
    inputs = {"trajectories": data.fingerprint,
              **{f"model:{n}": fp for n, fp in model_fps.items()}}
    fp = fingerprint("control", params.seed, entry, dump(cfg), dump(params.simulation(entry)),
                     stride, inputs)
    results: dict[str, Any] = {}
    solve_times: dict[str, Any] = {}
    for name, controller in controllers.items():
        say(f"control {entry}: {labels[name]} on {cfg.n_tasks} tasks of "
            f"{cfg.run_duration} s")
        rec = _Recorder(controller)
        tic = time.perf_counter()
        runs = run_many(block.step, rec, starts, targets, n_steps, dt)
        walls[f"closed_loop_{name}_s"] = time.perf_counter() - tic
        tasks = per_task(runs, u_max, cfg)
        for task, bad in zip(tasks, rec.not_solved, strict=True):
            task["steps_not_solved"] = bad
        masks = {"all": np.ones_like(inside), "inside": inside, "outside": ~inside}
        results[name] = {
            "label": labels[name],
            "subsets": {s: subset_summary([t for t, m in zip(tasks, masks[s], strict=True)
                                           if m], cfg.confidence) for s in SUBSETS},
            "per_task": tasks,
        }
        solve_times[name] = solve_time_summary(runs)
        write_group(
            out_dir / f"{name}.zarr", "control",
            {"t": runs[0].t, "states": np.stack([r.x for r in runs]),
             "inputs": np.stack([r.u for r in runs]), "targets": targets, "starts": starts,
             "inside": inside.astype(np.int8)},
            {"entry": entry, "controller": name, "label": labels[name],
             "params": dump(cfg), "seed": params.seed, "inputs": inputs, "fingerprint": fp,
             "u_max": u_max, "band": band, "dt": dt},
            finite=False,  # a run whose plant failed holds NaN after the failure
        )
    metrics = {
        "entry": entry,
        "params": dump(cfg),
        "seed": params.seed,
        "inputs": inputs,
        "fingerprint": fp,
        "u_max": u_max,
        "band": band,
        "dt": dt,
        "n_steps": n_steps,
        "confidence": cfg.confidence,
        "models": {n: {"controller": controller_name(n), "n_lift": m.n_lift,
                       "open_loop": open_loop[n]} for n, m in models.items()},
        "n_val_runs": int(val.x.shape[0]),
        "pid": {"kp": gains.kp, "ki": gains.ki, "kd": gains.kd, "score": score},
        "tasks": [{"start": s.tolist(), "target": float(r), "inside": bool(i)}
                  for s, r, i in zip(starts, targets, inside, strict=True)],
        "controllers": results,
    }
    write_file_atomic(metrics_out, json.dumps(json_safe(metrics), indent=1, sort_keys=True)
                      + "\n")
    walls["stage_s"] = time.perf_counter() - t_start
    write_timing(timing, {"stage": "control", "entry": entry, "fingerprint": fp,
                          "walls": walls, "solve_times": solve_times})
    return {"metrics": metrics, "solve_times": solve_times, "walls": walls}
