"""Training throughput of the deep Koopman models (DKN, combined) at Table-I size.

Synthetic friction-block trajectories of the block's and the peg's sizes (block: 2
states, 200 x 301; peg: 6 states, 300 x 400 strided steps) feed a few epochs of
``fit``; the figure is the windows (of k+1 samples) processed per second of an epoch,
forward + backward + Adam, validation included. The export (least-squares refit on all
pairs, eigenvalues, float64 copy) is timed apart. Usage::

    python benchmarks/bench_deep.py                      # CPU, all cases
    python benchmarks/bench_deep.py --device cuda --out benchmarks/deep_results_cuda.md
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from koopcli.models.base import FitContext, TrainingSet
from koopcli.models.combined import Combined, CombinedConfig
from koopcli.models.dkn import Dkn, DknConfig
from koopcli.observables.rbf import RbfLift
from koopcli.observables.scaling import StateScaling


@dataclass(frozen=True)
class Case:
    system: str
    n_state: int
    n_traj: int
    n_steps: int


CASES = {
    "block": Case("block", 2, 200, 301),
    "peg": Case("peg", 6, 300, 400),
}


def synthetic(case: Case, seed: int = 0, dt: float = 0.01) -> np.ndarray:
    """Uncoupled blocks on springs with smooth friction (x'' = -10 x - 2 tanh(v/0.05)),
    one per pair of states, RK4 with 4 substeps: shapes like the real data sets."""
    rng = np.random.default_rng(seed)
    s = rng.uniform(-2.0, 2.0, size=(case.n_traj, case.n_state))
    out = np.empty((case.n_traj, case.n_steps, case.n_state))
    out[:, 0] = s

    def rhs(s: np.ndarray) -> np.ndarray:
        x, v = s[:, 0::2], s[:, 1::2]
        d = np.empty_like(s)
        d[:, 0::2], d[:, 1::2] = v, -10.0 * x - 2.0 * np.tanh(v / 0.05)
        return d

    h = dt / 4
    for t in range(1, case.n_steps):
        for _ in range(4):
            k1 = rhs(s)
            k2 = rhs(s + 0.5 * h * k1)
            k3 = rhs(s + 0.5 * h * k2)
            k4 = rhs(s + h * k3)
            s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out[:, t] = s
    return out


def random_rbf(x: np.ndarray, n_rbf: int, seed: int = 0) -> RbfLift:
    flat = x.reshape(-1, x.shape[-1])
    centers = flat[np.random.default_rng(seed).choice(len(flat), n_rbf, replace=False)]
    return RbfLift(centers, StateScaling.fit(flat), 1.0)


def machine() -> str:
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0))
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none"
    return (
        f"{cpu}, {cores} cores available; torch {torch.__version__}, "
        f"numpy {np.__version__}, Python {platform.python_version()}; GPU: {gpu}"
    )


def bench(
    model: str, case: Case, n_obs: int, device: str, epochs: int, windows: int, refit: bool
) -> dict[str, float]:
    x = synthetic(case)
    common = dict(
        n_observables=n_obs,
        max_epochs=epochs,
        windows_per_epoch=windows,
        patience=epochs + 1,
        refit=refit,
    )
    if model == "dkn":
        est, ctx = Dkn(DknConfig(**common, device=device)), FitContext(seed=0, device=device)
    else:
        est = Combined(CombinedConfig(**common, device=device))
        ctx = FitContext(seed=0, device=device, rbf=random_rbf(x, 50))
    t0 = time.perf_counter()
    fit = est.fit(TrainingSet.full(x), ctx)
    total = time.perf_counter() - t0
    # timings live in FitResult.timing (never in the artefact): totals over all epochs
    train_s = fit.timing["train_seconds"]
    return {
        "windows_per_s": fit.timing["windows_per_second"],
        "epoch_s": train_s / max(epochs, 1),
        "export_s": total - train_s,
        "n_lift": fit.model.n_lift,
        "params": fit.model.parameter_count(),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.add_argument("--systems", nargs="+", default=["block", "peg"], choices=sorted(CASES))
    p.add_argument("--models", nargs="+", default=["dkn", "combined"], choices=["dkn", "combined"])
    p.add_argument(
        "--n-observables",
        type=int,
        nargs="+",
        default=[200],
        help="learned observables (Table I: 200; paper block DKN: 1000)",
    )
    p.add_argument("--epochs", type=int, default=4, help="epochs per case (first is warm-up)")
    p.add_argument("--windows", type=int, default=8192, help="windows per epoch")
    p.add_argument(
        "--no-refit", action="store_true", help="skip the least-squares refit of K at export"
    )
    p.add_argument("--out", type=Path, default=None, help="write a markdown table here")
    args = p.parse_args()

    rows = []
    for system in args.systems:
        for model in args.models:
            for n_obs in args.n_observables:
                r = bench(
                    model,
                    CASES[system],
                    n_obs,
                    args.device,
                    args.epochs,
                    args.windows,
                    not args.no_refit,
                )
                load = os.getloadavg()[0]
                rows.append((system, model, n_obs, r, load))
                print(
                    f"{system:5s} {model:8s} n_g={n_obs:5d} n_lift={r['n_lift']:5d} "
                    f"{r['windows_per_s']:8.0f} windows/s, "
                    f"epoch {r['epoch_s']:.2f} s, export {r['export_s']:.2f} s, load {load:.1f}",
                    flush=True,
                )
    if args.out is not None:
        c = DknConfig()
        lines = [
            f"Machine: {machine()}; device {args.device}.",
            f"Per case: {args.epochs} epochs x {args.windows} windows, k={c.k}, "
            f"batch {c.batch_size}, hidden {list(c.hidden_widths)}, {c.precision}; "
            "mean over all epochs, validation included; export = refit + eigenvalues.",
            "",
            "| system (traj x steps x states) | model | n_g | n_lift | windows/s | "
            "s/epoch | export s | load avg |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for system, model, n_obs, r, load in rows:
            cs = CASES[system]
            lines.append(
                f"| {system} ({cs.n_traj}x{cs.n_steps}x{cs.n_state}) | {model} | {n_obs} | "
                f"{r['n_lift']} | {r['windows_per_s']:.0f} | "
                f"{r['epoch_s']:.2f} | {r['export_s']:.2f} | {load:.1f} |"
            )
        args.out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
