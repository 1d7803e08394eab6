"""Stage ``control``: Koopman MPC through stick-slip on the true simulator, against a tuned
PID and nonlinear MPC on the true model.

For one study entry whose system takes an input (the block), params ``control.<entry>``:

1. random-excitation trajectories of the entry's block (``simulate.<entry>`` physics),
   seeded from ``(seed, "control", entry, ...)``;
2. EDMDc on ``[x, 1, RBF]`` with member 0 of the RBF set ``data/<entry>/rbf/<name>.zarr``
   (refused if stale for ``cluster_rbf.<entry>.<name>``), and its open-loop error;
3. held-out tasks (start state, target inside or outside the sticking band
   ``|r| <= F_brk / k``) and, from another seed stream, the PID's training tasks;
4. Koopman MPC (OSQP), the grid-tuned PID and NMPC on the same held-out tasks in closed loop
   on the true simulator.

Writes ``data/<entry>/control/<controller>.zarr`` (states, inputs, targets, starts; byte-
stable, no wall times), ``data/<entry>/control_metrics.json`` (tracking metrics with
intervals over tasks; no wall times) and the solve times to the timing file, outside DVC's
outputs.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from koopcli.control import PID, BlockNMPC, KoopmanMPC, MPCWeights, run_many, tune_pid
from koopcli.control.closed_loop import ClosedLoopRun
from koopcli.control.config import ControlConfig
from koopcli.control.edmdc import ControlledKoopman, fit_edmdc
from koopcli.control.metrics import tracking_metrics
from koopcli.errors import ArtefactError, KoopError, ParamsError
from koopcli.io.artefacts import (  # noqa: F401 - path helpers re-exported for callers
    RbfSet,
    control_dir,
    control_metrics_path,
    control_path,
    read_rbf,
    read_trajectory_fingerprint,
    write_timing,
)
from koopcli.io.store import open_group, write_file_atomic, write_group
from koopcli.metrics import json_safe, t_interval
from koopcli.observables import state_lift
from koopcli.params import Params, dump, fingerprint
from koopcli.progress import say
from koopcli.seeding import rng_for
from koopcli.stages.freshness import check_rbf, simulation_fingerprint
from koopcli.systems.block import SlidingBlock, random_excitation

CONTROLLERS: dict[str, str] = {
    "koopman_mpc": "Koopman MPC (EDMDc, OSQP)",
    "pid": "PID (grid-tuned)",
    "nmpc": "NMPC (true model, L-BFGS-B)",
}
"""Artefact name -> label, in report order."""

SUBSETS = ("all", "inside", "outside")




# --- inputs ------------------------------------------------------------------------------


def check_rbf_current(params: Params, entry: str, name: str, rbf_set: RbfSet,
                      trajectories: Path) -> None:
    """The RBF set is current: fitted on the trajectory set at ``trajectories`` (which the
    current ``simulate.<entry>`` made) with the current ``cluster_rbf.<entry>.<name>``
    params and seed. Only attributes are read, not the trajectories' arrays."""
    art = open_group(trajectories, "trajectories", f"`koop simulate --system {entry}`")
    if art.attrs.get("fingerprint") != simulation_fingerprint(params, entry):
        raise ArtefactError(
            f"{trajectories}: stale, it was simulated with other simulate.{entry} params (or "
            f"seed) than the params file holds; rerun `koop simulate --system {entry}`"
        )
    check_rbf(params, entry, name, rbf_set, read_trajectory_fingerprint(trajectories, entry))


def _block(params: Params, entry: str, cfg: ControlConfig) -> SlidingBlock:
    module = params.module(entry)
    if module != "block":
        raise ParamsError(f"control.{entry}: system {module!r} has no control stage (block)")
    if cfg.rbf_model not in params.top.rbf_models:
        raise ParamsError(
            f"control.{entry}.rbf_model: {cfg.rbf_model!r} is not in rbf_models "
            f"({', '.join(params.top.rbf_models) or 'none'}); name a model with an RBF set"
        )
    block = SlidingBlock(params.simulation(entry))
    if block.config.stiffness <= 0:
        raise ParamsError(f"simulate.{entry}.stiffness=0: the block has no sticking band "
                          "|x| <= F_brk / k to place the control targets around")
    return block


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


def excitation(block: SlidingBlock, cfg: ControlConfig, n: int, u_max: float,
               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """States (n, n_steps, 2) and the forces (n, n_steps - 1) N that drove them."""
    n_int = int(round(cfg.train_duration / cfg.dt))
    t = np.arange(n_int + 1) * cfg.dt
    x0 = block.sample_initial_states(n, rng)
    u = random_excitation(n, n_int, cfg.dt, u_max, rng, cfg.hold_range, cfg.p_zero)
    return block.simulate_input(x0, t, u), u


def open_loop_error(model: ControlledKoopman, x: np.ndarray, u: np.ndarray, horizon: int
                    ) -> dict[str, float]:
    """RMS position error (m) of the model's prediction from each trajectory's first state:
    over steps 1..horizon, at the horizon, and over the whole trajectory."""
    err = model.predict(x[:, 0], u)[..., 0] - x[..., 0]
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


def wilson_interval(k: int, n: int, confidence: float) -> tuple[float, float]:
    """Wilson score interval of a proportion ``k / n``."""
    if n == 0:
        return float("nan"), float("nan")
    z = float(stats.norm.ppf(0.5 + confidence / 2.0))
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def _mean_interval(values: np.ndarray, confidence: float) -> dict[str, float]:
    iv = t_interval(np.asarray(values, float), confidence)
    return {"mean": float(iv.mean), "low": float(iv.low), "high": float(iv.high)}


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
        "rms_error": _mean_interval(np.array([t["rms_error"] for t in tasks]), confidence),
        "final_error": _mean_interval(np.array([t["final_error"] for t in tasks]),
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


def run(
    params: Params,
    entry: str,
    rbf_path: Path,
    out_dir: Path,
    metrics_out: Path,
    timing: Path,
    trajectories: Path | None = None,
) -> dict[str, Any]:
    """``trajectories``: the entry's trajectory set the RBF set was fitted on (default:
    ``trajectories.zarr`` of the entry's data folder, two levels above ``rbf_path``)."""
    cfg = params.control(entry)
    block = _block(params, entry, cfg)
    rbf_set = read_rbf(rbf_path, entry, cfg.rbf_model)
    trajectories = trajectories or Path(rbf_path).parent.parent / "trajectories.zarr"
    check_rbf_current(params, entry, cfg.rbf_model, rbf_set, trajectories)
    bc = block.config
    u_max = cfg.u_max * bc.breakaway_force
    band = bc.breakaway_force / bc.stiffness
    out_dir.mkdir(parents=True, exist_ok=True)
    walls: dict[str, float] = {}
    t_start = time.perf_counter()

    say(f"control {entry}: {cfg.n_train} excitation trajectories of {cfg.train_duration} s")
    tic = time.perf_counter()
    X, U = excitation(block, cfg, cfg.n_train, u_max,
                      rng_for(params.seed, "control", entry, "excitation"))
    Xv, Uv = excitation(block, cfg, cfg.n_val, u_max,
                        rng_for(params.seed, "control", entry, "excitation-val"))
    walls["excitation_s"] = time.perf_counter() - tic
    tic = time.perf_counter()
    model = fit_edmdc(state_lift(2, rbf_set.members[0]), X, U, cfg.ridge)
    if not (np.all(np.isfinite(model.K)) and np.all(np.isfinite(model.B))):
        raise KoopError(f"control.{entry}: the EDMDc fit is not finite; raise "
                        f"control.{entry}.ridge")
    walls["fit_s"] = time.perf_counter() - tic
    open_loop = open_loop_error(model, Xv, Uv, cfg.horizon)
    open_loop["duration_s"] = cfg.train_duration

    starts, targets, inside = draw_tasks(cfg, band, cfg.n_tasks, cfg.n_inside,
                                         rng_for(params.seed, "control", entry, "tasks"))
    tr_starts, tr_targets, _ = draw_tasks(
        cfg, band, cfg.pid_n_tasks, (cfg.pid_n_tasks + 1) // 2,
        rng_for(params.seed, "control", entry, "pid-tasks"))
    n_steps = int(round(cfg.run_duration / cfg.dt))
    q = (cfg.q_position, cfg.q_velocity)
    try:
        nmpc = BlockNMPC(block, cfg.dt, cfg.horizon, q, cfg.r_input, cfg.r_rate, u_max,
                         n_sub=cfg.nmpc_n_sub, move_block=cfg.nmpc_move_block,
                         maxiter=cfg.nmpc_maxiter, ftol=cfg.nmpc_ftol)
    except ValueError as exc:
        raise ParamsError(f"control.{entry}.nmpc_n_sub: {exc}") from None

    def rk4_plant(x: np.ndarray, u: float, dt: float) -> np.ndarray:
        return np.array(nmpc.interval(float(x[0]), float(x[1]), float(u))[:2])

    def pid_score(pid: PID) -> float:
        runs = run_many(rk4_plant, pid, tr_starts, tr_targets, n_steps, cfg.dt)
        per = [tracking_metrics(r, u_max, cfg.settle_band, cfg.success_tol) for r in runs]
        return float(np.mean([m.rms_error + cfg.pid_final_weight * m.final_error
                              for m in per]))

    say(f"control {entry}: tuning the PID on {cfg.pid_n_tasks} training tasks "
        f"({len(cfg.pid_kp) * len(cfg.pid_ki) * len(cfg.pid_kd)} gains)")
    tic = time.perf_counter()
    gains, score, _ = tune_pid(pid_score, cfg.dt, u_max, cfg.pid_kp, cfg.pid_ki, cfg.pid_kd)
    walls["pid_tuning_s"] = time.perf_counter() - tic

    controllers = {
        "koopman_mpc": KoopmanMPC(
            model, cfg.horizon, MPCWeights.diagonal(list(q), cfg.r_input, cfg.r_rate), u_max,
            eps=cfg.osqp_eps, max_iter=cfg.osqp_max_iter),
        "pid": PID(gains, cfg.dt, u_max),
        "nmpc": nmpc,
    }
    inputs = {"rbf": rbf_set.fingerprint, "trajectories": simulation_fingerprint(params, entry)}
    fp = fingerprint("control", params.seed, entry, dump(cfg), dump(params.simulation(entry)),
                     inputs)
    results: dict[str, Any] = {}
    solve_times: dict[str, Any] = {}
    for name, controller in controllers.items():
        say(f"control {entry}: {CONTROLLERS[name]} on {cfg.n_tasks} tasks of "
            f"{cfg.run_duration} s")
        rec = _Recorder(controller)
        tic = time.perf_counter()
        runs = run_many(block.step, rec, starts, targets, n_steps, cfg.dt)
        walls[f"closed_loop_{name}_s"] = time.perf_counter() - tic
        tasks = per_task(runs, u_max, cfg)
        for task, bad in zip(tasks, rec.not_solved, strict=True):
            task["steps_not_solved"] = bad
        masks = {"all": np.ones_like(inside), "inside": inside, "outside": ~inside}
        results[name] = {
            "label": CONTROLLERS[name],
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
            {"entry": entry, "controller": name, "label": CONTROLLERS[name],
             "params": dump(cfg), "seed": params.seed, "inputs": inputs, "fingerprint": fp,
             "u_max": u_max, "band": band, "dt": cfg.dt},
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
        "dt": cfg.dt,
        "n_steps": n_steps,
        "confidence": cfg.confidence,
        "model": {"rbf_model": cfg.rbf_model, "n_lift": model.n_lift,
                  "open_loop": open_loop},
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
