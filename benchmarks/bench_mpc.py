"""Koopman MPC through stick-slip on the sliding block, against PID and nonlinear MPC.

Fits EDMDc (k-means RBF lift ``[x, 1, RBF]``) on random-excitation trajectories of the block
with a force input, runs Koopman MPC (OSQP), a grid-tuned PID and nonlinear MPC on the true
model in closed loop on the true simulator (LSODA, zero-order hold) from held-out start
states to targets inside and outside the sticking band ``|x| <= F_brk / k``, and times the
Koopman MPC step for lifted sizes 50..1000 and horizons 10..50.

    nice -n 10 .venv/bin/python benchmarks/bench_mpc.py [--quick]

One core: BLAS threads are pinned to 1 before numpy loads. Prints markdown tables.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from koopcli.control import (  # noqa: E402
    BlockNMPC,
    KoopmanMPC,
    MPCWeights,
    summarise,
    tracking_metrics,
    tune_pid,
)
from koopcli.control.closed_loop import run_many  # noqa: E402
from koopcli.control.edmdc import fit_edmdc  # noqa: E402
from koopcli.observables import state_lift  # noqa: E402
from koopcli.observables.rbf import Rbf, RbfConfig  # noqa: E402
from koopcli.systems.block import BlockConfig, SlidingBlock, random_excitation  # noqa: E402

DT = 0.01
Q = (100.0, 1.0)  # on (x - r) m^2 and xdot (m/s)^2
R, R_D = 1e-4, 1e-3  # on u N^2 and du N^2
HORIZON = 30  # 0.3 s
N_CENTERS = 225  # the paper's block RBF size: lifted size 228 is the default
RIDGE = 1e-8


def fit(block, X, U, n_centers, rng):
    cfg = RbfConfig(
        n_centers=n_centers,
        eps=0.6,
        placement="kmeans",
        kmeans_n_init=1,
        max_samples=20_000,
        replicates=1,
    )
    lift = state_lift(2, Rbf(cfg).fit(X.reshape(-1, 2), rng))
    return fit_edmdc(lift, X, U, RIDGE)


def fmt_row(name, s):
    return (
        f"| {name} | {s['rms_error'] * 1e3:.1f} | {s['final_error'] * 1e3:.1f} | "
        f"{s['settle_time_median']:.2f} | {s['violations']} | {s['success_rate'] * 100:.0f}% | "
        f"{s['solve_median_s'] * 1e3:.3f} | {s['solve_p95_s'] * 1e3:.3f} |"
    )


HEADER = (
    "| controller | RMS err (mm) | final err (mm) | settle (s, median) | violations | "
    "success | solve median (ms) | solve p95 (ms) |\n|---|---|---|---|---|---|---|---|"
)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="tiny sizes, a smoke run")
    ap.add_argument("--json", default="", help="also write the figures here")
    args = ap.parse_args()
    quick = args.quick
    rng = np.random.default_rng(2024)
    block = SlidingBlock(BlockConfig(breakaway_force=4.905, coulomb_force=3.924))
    cfg = block.config
    u_max = 2.0 * cfg.breakaway_force
    band = cfg.breakaway_force / cfg.stiffness
    n_train, n_steps_train = (20, 200) if quick else (150, 300)
    n_run = 100 if quick else 250
    out: dict = {"u_max": u_max, "band": band}

    # -- data and the default model ------------------------------------------------------
    t0 = time.perf_counter()
    t = np.arange(n_steps_train + 1) * DT
    x0 = block.sample_initial_states(n_train, rng)
    U = random_excitation(n_train, n_steps_train, DT, u_max, rng)
    X = block.simulate_input(x0, t, U)
    t_sim = time.perf_counter() - t0
    t0 = time.perf_counter()
    model = fit(block, X, U, 40 if quick else N_CENTERS, rng)
    t_fit = time.perf_counter() - t0
    xv = block.sample_initial_states(20, rng)
    uv = random_excitation(20, n_steps_train, DT, u_max, rng)
    Xv = block.simulate_input(xv, t, uv)
    P = model.rollout(xv, uv.shape[1], uv[..., None])
    pred = {
        h: float(np.sqrt(np.mean((P[:, : h + 1, 0] - Xv[:, : h + 1, 0]) ** 2)))
        for h in (30, 100, n_steps_train)
    }
    print(
        f"data: {n_train} x {n_steps_train} steps in {t_sim:.1f} s; "
        f"EDMDc n_lift={model.n_lift} in {t_fit:.1f} s"
    )
    print("open-loop prediction RMS x error (held-out, random excitation), m:", pred)
    out["pred_rms_m"] = pred

    # -- held-out tasks: targets inside and outside the sticking band ---------------------
    targets = np.array([0.15, -0.35, 0.0, 0.4, -0.2, 0.6, -0.7, 0.8, -0.9, 0.7])
    starts = np.column_stack(
        [rng.uniform(-1.5, 1.5, targets.size), rng.uniform(-1, 1, targets.size)]
    )
    inside = np.abs(targets) <= band
    # training tasks for the PID tuning: other starts, other targets
    tr_targets = np.array([0.3, -0.1, 0.75, -0.6, 0.5, -0.85])
    tr_starts = np.column_stack([rng.uniform(-1.5, 1.5, 6), rng.uniform(-1, 1, 6)])

    nmpc = BlockNMPC(block, DT, HORIZON, Q, R, R_D, u_max, n_sub=3, maxiter=30, ftol=1e-6)
    fast_plant = lambda x, u, dt: np.array(nmpc.interval(float(x[0]), float(x[1]), float(u))[:2])  # noqa: E731

    def pid_score(pid):
        runs = run_many(fast_plant, pid, tr_starts, tr_targets, n_run, DT)
        return float(
            np.mean(
                [
                    tracking_metrics(r, u_max).rms_error
                    + 2 * tracking_metrics(r, u_max).final_error
                    for r in runs
                ]
            )
        )

    t0 = time.perf_counter()
    grid = (
        ([20, 50], [0, 20], [2, 10])
        if quick
        else ([10, 20, 50, 100, 200, 400], [0, 10, 50, 200], [1, 3, 10, 30])
    )
    gains, score, _ = tune_pid(pid_score, DT, u_max, *grid)
    print(
        f"PID tuned on {len(tr_targets)} training tasks (RK4 true model) in "
        f"{time.perf_counter() - t0:.1f} s: {gains}"
    )
    out["pid_gains"] = gains.__dict__

    from koopcli.control import PID

    ctrls = {
        "Koopman MPC (EDMDc, OSQP)": KoopmanMPC(
            model, HORIZON, MPCWeights.diagonal(list(Q), R, R_D), u_max
        ),
        "PID (grid-tuned)": PID(gains, DT, u_max),
        "NMPC (true model, L-BFGS-B)": nmpc,
    }
    runs = {}
    for name, c in ctrls.items():
        t0 = time.perf_counter()
        runs[name] = run_many(block.step, c, starts, targets, n_run, DT)
        print(f"  {name}: {time.perf_counter() - t0:.1f} s")
    print(
        f"\n### Closed loop, {targets.size} held-out tasks, {n_run * DT:.1f} s each, "
        f"horizon {HORIZON}, |u| <= {u_max:.2f} N\n"
    )
    print(HEADER)
    out["closed_loop"] = {}
    for subset, mask in (
        ("all", np.ones_like(inside)),
        ("inside band", inside),
        ("outside band", ~inside),
    ):
        for name, rs in runs.items():
            s = summarise([r for r, m in zip(rs, mask, strict=True) if m], u_max)
            out["closed_loop"].setdefault(subset, {})[name] = s
            print(fmt_row(f"{name} [{subset}]", s))
    print("\nper task (final error mm / settle s):")
    for i, r in enumerate(targets):
        cells = []
        for rs in runs.values():
            m = tracking_metrics(rs[i], u_max)
            cells.append(f"{m.final_error * 1e3:.1f}/{m.settle_time:.2f}")
        print(
            f"  x0={starts[i].round(2).tolist()} r={r:+.2f} ({'in' if inside[i] else 'out'}): "
            + "  ".join(cells)
        )
    out["per_task"] = {
        name: [tracking_metrics(r, u_max).__dict__ for r in rs] for name, rs in runs.items()
    }
    out["tasks"] = {"targets": targets.tolist(), "starts": starts.tolist()}

    # -- solve-time sweep ------------------------------------------------------------------
    sizes = [20, 50] if quick else [50, 100, 228, 500, 1000]
    horizons = [10, 30] if quick else [10, 20, 30, 50]
    replay = [(r.x[:-1], r.target) for r in runs["Koopman MPC (EDMDc, OSQP)"][:4]]
    print("\n### Koopman MPC step time (lift + QP update + warm OSQP solve), ms: median / p95")
    print(
        "replayed on the states of 4 closed-loop runs (sparse: 1 run); "
        "closed-loop tracking at H=30\n"
    )
    print(
        "| n_lift | form | "
        + " | ".join(f"H={h}" for h in horizons)
        + " | closed loop H=30: RMS / final err (mm) / success |"
    )
    print("|---|---|" + "---|" * len(horizons) + "---|")
    out["sweep"] = {}
    for n in sizes:
        t0 = time.perf_counter()
        m_n = model if n == model.n_lift else fit(block, X, U, n - 3, rng)
        fit_s = time.perf_counter() - t0
        for form in ("condensed", "sparse"):
            cells = []
            for h in horizons:
                if form == "sparse" and (n > 50 or h > 20):
                    cells.append("-")  # N n^2 non-zeros: seconds per solve beyond this
                    continue
                c = KoopmanMPC(m_n, h, MPCWeights.diagonal(list(Q), R, R_D), u_max, form=form)
                ts = []
                for xs, r in replay if form == "condensed" else replay[:1]:
                    c.reset()
                    for xk in xs:
                        c.control(xk, r)
                        ts.append(c.last_solve_s)
                ts = np.array(ts)
                med, p95 = float(np.median(ts)), float(np.percentile(ts, 95))
                out["sweep"][f"{n}/{form}/{h}"] = {"median_s": med, "p95_s": p95}
                cells.append(f"{med * 1e3:.3f} / {p95 * 1e3:.3f}")
            extra = ""
            if form == "condensed":
                c = KoopmanMPC(m_n, HORIZON, MPCWeights.diagonal(list(Q), R, R_D), u_max)
                s = summarise(run_many(block.step, c, starts, targets, n_run, DT), u_max)
                out["sweep"][f"{n}/closed_loop"] = s
                extra = (
                    f"{s['rms_error'] * 1e3:.1f} / {s['final_error'] * 1e3:.1f} / "
                    f"{s['success_rate'] * 100:.0f}% (fit {fit_s:.0f} s)"
                )
            print(f"| {m_n.n_lift} | {form} | " + " | ".join(cells) + f" | {extra} |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1, default=float)


if __name__ == "__main__":
    main()
