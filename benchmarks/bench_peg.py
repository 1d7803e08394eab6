"""Benchmark the peg simulator: fast path against per-drop scipy solve_ivp.

Plain script: ``python benchmarks/bench_peg.py --n 40 --dopri``. All integrators run
the same drops (sampled with ``--seed``) on the default geometry and physics: the fast
path (RODAS on all numba threads, and on one thread) at PegConfig's tolerances
(``atol`` on positions, ``velocity_atol`` on velocities), optionally Dormand-Prince at
1/100 of them, and per-drop ``solve_ivp`` LSODA at those tolerances and LSODA and Radau
at rtol 1e-8, atol 1e-10 on every component (``--ref-rtol``, ``--ref-atol``).

Reported per integrator: drops per second (wall clock, after numba compilation), the
ratio to LSODA at rtol 1e-8 / atol 1e-10, RHS evaluations per drop, and against Radau
at rtol 1e-8 (the reference): the largest position and tilt difference over every
sample of every drop, the largest insertion-depth difference, and how many drops
disagree on having a two-point contact or on ending inserted. The last column is the
position error against a far tighter fast-path run (``--truth-rtol``): it shows how
much of each difference is the reference's own error. Timings on a shared machine
move with its load; the load average is printed with the machine.

What it does not measure: every integrator here solves koop's own model (the same
compiled right-hand side and analytic Jacobian), so "vs LSODA" is the speed-up over
koop's own per-drop LSODA, not over an independent simulator, and the differences to
Radau are the convergence of one model's integration, not agreement with another model
of the peg.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numba
import numpy as np
import scipy
from reference.peg_dopri import integrate_dopri  # benchmarks/ is the script's folder

from koopcli.systems.peg import Peg, PegConfig, first_two_point_depth, is_inserted
from koopcli.systems.peg.integrate import integrate_fast, integrate_reference


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _errors(geo, x, ref, depth_ref, ins_ref):
    dpos = float(np.max(np.abs(x[:, :, :2] - ref[:, :, :2])))
    dth = float(np.max(np.abs(x[:, :, 2] - ref[:, :, 2])))
    depth = first_two_point_depth(geo, x)
    both = np.isfinite(depth) & np.isfinite(depth_ref)
    ddepth = float(np.max(np.abs(depth[both] - depth_ref[both]))) if both.any() else 0.0
    nan_mismatch = int(np.sum(np.isfinite(depth) != np.isfinite(depth_ref)))
    ins_mismatch = int(np.sum(is_inserted(geo, x) != ins_ref))
    return dpos, dth, ddepth, nan_mismatch, ins_mismatch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=20, help="drops (Radau takes ~5 s each)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=0.4, help="s")
    ap.add_argument("--fast-rtol", type=float, default=None, help="default: PegConfig's")
    ap.add_argument("--fast-atol", type=float, default=None, help="default: PegConfig's")
    ap.add_argument("--fast-velocity-atol", type=float, default=None, help="default: PegConfig's")
    ap.add_argument("--ref-rtol", type=float, default=1e-8)
    ap.add_argument("--ref-atol", type=float, default=1e-10)
    ap.add_argument("--truth-rtol", type=float, default=1e-11)
    ap.add_argument("--dopri", action="store_true", help="also time Dormand-Prince 5(4)")
    ap.add_argument("--skip-radau", action="store_true", help="use LSODA as the reference")
    args = ap.parse_args()

    cfg = PegConfig(duration=args.duration)
    fast_rtol = args.fast_rtol if args.fast_rtol is not None else cfg.rtol
    fast_atol = args.fast_atol if args.fast_atol is not None else cfg.atol
    fast_vatol = args.fast_velocity_atol
    if fast_vatol is None:
        fast_vatol = cfg.velocity_atol
    atol_vec = np.array([fast_atol] * 3 + [fast_vatol] * 3)
    fast_tol = f"rtol={fast_rtol:g} atol={fast_atol:g}/{fast_vatol:g}"
    peg = Peg(cfg)
    geo = peg.geometry
    g = geo.as_array()
    p = peg.physics.as_array(geo)
    t = cfg.time_grid()
    x0 = peg.sample_initial_states(args.n, np.random.default_rng(args.seed))

    # Compile (or load from cache) everything before timing.
    integrate_fast(g, p, x0[:1], t[:10], fast_rtol, atol_vec)
    integrate_dopri(g, p, x0[:1], t[:10], fast_rtol, atol_vec)
    integrate_reference(g, p, x0[:1], t[:10], "LSODA", args.ref_rtol, args.ref_atol)

    load = os.getloadavg()
    rows = []

    def run(name, fn, nfev_of):
        t0 = time.perf_counter()
        x = fn()
        wall = time.perf_counter() - t0
        rows.append((name, x, args.n / wall, nfev_of()))
        print(f"  {name}: {wall:.2f} s", flush=True)

    st = np.zeros((args.n, 4), dtype=np.int64)
    run(
        f"fast rodas {fast_tol}",
        lambda: integrate_fast(g, p, x0, t, fast_rtol, atol_vec, stats=st),
        lambda: float(st[:, 0].mean()),
    )
    n_threads = numba.get_num_threads()
    if n_threads > 1:
        numba.set_num_threads(1)
        st_1 = np.zeros((args.n, 4), dtype=np.int64)
        run(
            f"fast rodas, 1 thread, {fast_tol}",
            lambda: integrate_fast(g, p, x0, t, fast_rtol, atol_vec, stats=st_1),
            lambda: float(st_1[:, 0].mean()),
        )
        numba.set_num_threads(n_threads)
    if args.dopri:
        st_d = np.zeros((args.n, 4), dtype=np.int64)
        run(
            "fast dopri5 at 1/100 of those tolerances",
            lambda: integrate_dopri(g, p, x0, t, fast_rtol * 1e-2, atol_vec * 1e-2, stats=st_d),
            lambda: float(st_d[:, 0].mean()),
        )
    nf_lf = np.zeros(args.n, dtype=np.int64)
    run(
        f"LSODA per drop {fast_tol}",
        lambda: integrate_reference(g, p, x0, t, "LSODA", fast_rtol, atol_vec, nfev=nf_lf),
        lambda: float(nf_lf.mean()),
    )
    nf_l = np.zeros(args.n, dtype=np.int64)
    run(
        f"LSODA per drop rtol={args.ref_rtol:g} atol={args.ref_atol:g}",
        lambda: integrate_reference(g, p, x0, t, "LSODA", args.ref_rtol, args.ref_atol, nfev=nf_l),
        lambda: float(nf_l.mean()),
    )
    if not args.skip_radau:
        nf_r = np.zeros(args.n, dtype=np.int64)
        run(
            f"Radau per drop rtol={args.ref_rtol:g} atol={args.ref_atol:g}",
            lambda: integrate_reference(
                g, p, x0, t, "Radau", args.ref_rtol, args.ref_atol, nfev=nf_r
            ),
            lambda: float(nf_r.mean()),
        )
    ref = rows[-1][1]
    truth = integrate_fast(g, p, x0, t, args.truth_rtol, args.truth_rtol * 1e-3)

    lsoda_rate = rows[-2 if not args.skip_radau else -1][2]
    print()
    print(
        f"machine: {_cpu_name()}, {os.cpu_count()} cores, numba threads {n_threads}, "
        f"load average before the run {load[0]:.2f}; python {platform.python_version()}, numpy "
        f"{np.__version__}, scipy {scipy.__version__}, numba {numba.__version__}"
    )
    print(
        f"{args.n} drops of {args.duration} s at dt={cfg.dt} s (seed {args.seed}); "
        f"radius_a={cfg.radius_a:g} m, radius_c={cfg.radius_c:g} m, "
        f"side_fade={cfg.side_fade:g} m; "
        f"reference: {rows[-1][0]}; 'truth': fast rodas rtol={args.truth_rtol:g}; "
        f"'vs LSODA': against koop's own LSODA (same compiled RHS) at "
        f"rtol={args.ref_rtol:g} atol={args.ref_atol:g}"
    )
    print()
    cols = [
        "integrator",
        "drops/s",
        "vs LSODA",
        "RHS evals/drop",
        "max abs dpos vs ref (m)",
        "max abs dtheta vs ref (rad)",
        "max abs ddepth vs ref (m)",
        "depth NaN mismatches",
        "inserted mismatches",
        "max abs dpos vs truth (m)",
    ]
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    depth_ref = first_two_point_depth(geo, ref)
    ins_ref = is_inserted(geo, ref)
    depth_truth = first_two_point_depth(geo, truth)
    ins_truth = is_inserted(geo, truth)
    for name, x, rate, nfev in rows:
        dpos, dth, ddep, nanm, insm = _errors(geo, x, ref, depth_ref, ins_ref)
        tpos = _errors(geo, x, truth, depth_truth, ins_truth)[0]
        print(
            f"| {name} | {rate:.2f} | {rate / lsoda_rate:.1f}x | {nfev:.0f} | {dpos:.2e} "
            f"| {dth:.2e} | {ddep:.2e} | {nanm} | {insm} | {tpos:.2e} |"
        )


if __name__ == "__main__":
    main()
