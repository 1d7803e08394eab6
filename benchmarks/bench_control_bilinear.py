"""Bilinear Koopman MPC (sequential QPs about the last plan) against the linear one, on the
study's own peg_u / block_u models and the control stage's own tasks.

Reads ``data/<entry>/models/<name>.zarr`` (member 0) and ``params.yaml``'s
``control.<entry>``; runs the first ``--tasks`` held-out tasks of each entry in closed loop
on the true simulator with each named model (a ``<base>_bl`` plans with
:class:`koopcli.control.mpc.BilinearMPC`, ``sqp_iterations`` QPs per step), and prints
success and the per-step wall time (median, p95). BLAS is pinned to one thread before
numpy loads, as the timing figures in ``benchmarks/control.md`` are.

    nice -n 10 .venv/bin/python benchmarks/bench_control_bilinear.py --tasks 10
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from koopcli.control.peg import PegPlant, PegTask, draw_starts, run_lockstep  # noqa: E402

from koopcli.control import MPCWeights, run_many, tracking_metrics  # noqa: E402
from koopcli.control.mpc import mpc_for  # noqa: E402
from koopcli.io.artefacts import model_path, read_model  # noqa: E402
from koopcli.params import load_params  # noqa: E402
from koopcli.seeding import rng_for  # noqa: E402


def _row(name: str, ok: int, n: int, solve: np.ndarray, wall: float, bad: int) -> str:
    return (f"| {name} | {ok}/{n} | {np.median(solve) * 1e3:.3f} | "
            f"{np.percentile(solve, 95) * 1e3:.3f} | {bad} | {wall:.1f} |")


def peg(params, models: list[str], n: int, sqp: int) -> None:  # noqa: ANN001
    from koopcli.systems.peg.system import Peg

    cfg = params.control("peg_u")
    sim = params.simulation("peg_u")
    p = Peg(sim)
    geo = p.geometry
    dt = 1e-4 * params.stride("peg_u")
    atol = np.array([sim.atol] * 3 + [sim.velocity_atol] * 3)
    plant = PegPlant(geo.as_array(), p.physics.as_array(geo), sim.peg_mass, sim.gravity,
                     sim.rtol, atol, dt, params.stride("peg_u"))
    task = PegTask(geo, cfg.insert_depth, max(1, round(cfg.wedge_window / dt)),
                   sim.wedge_slide_max)
    starts = draw_starts(geo, cfg.n_tasks, rng_for(params.seed, "control", "peg_u", "tasks"),
                         cfg.start_offset, cfg.start_height, math.radians(cfg.tilt_max_deg),
                         cfg.start_xdot, cfg.start_ydot)[:n]
    w = MPCWeights(np.diag(cfg.q), np.diag(cfg.r_input), np.diag(cfg.r_rate))
    print(f"peg_u, first {n} held-out tasks, horizon {cfg.horizon}, {sqp} SQP iterations")
    print("| model | inserted | step median (ms) | step p95 (ms) | steps not solved | wall (s) |")
    print("|---|---|---|---|---|---|")
    for name in models:
        model = read_model(model_path(Path("data"), "peg_u", name), "peg_u", name).members[0]
        mpc = mpc_for(model, cfg.horizon, w, np.asarray(cfg.u_max), eps=cfg.osqp_eps,
                      max_iter=cfg.osqp_max_iter, sqp_iterations=sqp)
        tic = time.perf_counter()
        runs = [run_lockstep(plant, [mpc], starts[i:i + 1], task,
                             round(cfg.run_duration / dt))[0] for i in range(n)]
        solve = np.concatenate([r.solve_s[: r.n_run] for r in runs])
        print(_row(name, sum(r.outcome == "inserted" for r in runs), n, solve,
                   time.perf_counter() - tic, sum(r.not_solved for r in runs)), flush=True)


def block(params, models: list[str], n: int, sqp: int) -> None:  # noqa: ANN001
    from koopcli.stages.control import draw_tasks
    from koopcli.systems.block import SlidingBlock

    cfg = params.control("block_u")
    b = SlidingBlock(params.simulation("block_u"))
    bc = b.config
    u_max = cfg.u_max * bc.breakaway_force
    band = bc.breakaway_force / bc.stiffness
    starts, targets, _ = draw_tasks(cfg, band, cfg.n_tasks, cfg.n_inside,
                                    rng_for(params.seed, "control", "block_u", "tasks"))
    pick = np.r_[np.arange(n // 2), cfg.n_inside + np.arange(n - n // 2)]
    dt = bc.dt * params.stride("block_u")
    w = MPCWeights.diagonal([cfg.q_position, cfg.q_velocity], cfg.r_input, cfg.r_rate)
    print(f"block_u, {n} held-out tasks (half inside the band), horizon {cfg.horizon}, "
          f"{sqp} SQP iterations")
    print("| model | success | step median (ms) | step p95 (ms) | mean final error (mm) | "
          "wall (s) |")
    print("|---|---|---|---|---|---|")
    for name in models:
        model = read_model(model_path(Path("data"), "block_u", name), "block_u",
                           name).members[0]
        mpc = mpc_for(model, cfg.horizon, w, u_max, eps=cfg.osqp_eps,
                      max_iter=cfg.osqp_max_iter, sqp_iterations=sqp)
        tic = time.perf_counter()
        runs = run_many(b.step, mpc, starts[pick], targets[pick],
                        round(cfg.run_duration / dt), dt)
        per = [tracking_metrics(r, u_max, cfg.settle_band, cfg.success_tol) for r in runs]
        solve = np.concatenate([r.solve_s for r in runs])
        fin = float(np.mean([m.final_error for m in per])) * 1e3
        print(f"| {name} | {sum(m.success for m in per)}/{n} | "
              f"{np.median(solve) * 1e3:.3f} | {np.percentile(solve, 95) * 1e3:.3f} | "
              f"{fin:.1f} | {time.perf_counter() - tic:.1f} |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", type=int, default=10)
    ap.add_argument("--sqp", type=int, default=None, help="default: control.<entry>")
    ap.add_argument("--peg", nargs="*", default=["poly", "poly_bl", "rbf", "rbf_bl"])
    ap.add_argument("--block", nargs="*", default=["rbf", "rbf_bl"])
    a = ap.parse_args()
    params = load_params("params.yaml")
    if a.peg:
        peg(params, a.peg, a.tasks, a.sqp or params.control("peg_u").sqp_iterations)
    if a.block:
        block(params, a.block, a.tasks, a.sqp or params.control("block_u").sqp_iterations)


if __name__ == "__main__":
    main()
