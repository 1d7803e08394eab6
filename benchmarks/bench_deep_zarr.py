"""Deep models trained from zarr chunk by chunk against the in-memory fit.

Synthetic friction-block trajectories (2 states, ``--steps`` samples) of each size are
written to a real trajectory store with ``koopcli.io.artefacts.write_trajectories``; each
fit then runs in a fresh child process that reads the store either whole
(``read_trajectories``, an in-memory ``TrainingSet``) or lazily
(``read_trajectories(..., lazy=True).train.strided(1).training_set()``, a
``ChunkedTrainingSet`` read through ``read_rows``), and reports the epoch throughput
(windows of k+1 samples per second, validation included), the whole fit's wall time
(scaling, epochs, refit, export) and the child's RSS: after reading the store, its peak to
the end of the last epoch, and its peak with the export (whose least-squares refit lifts
100,000 pairs at a time in both routes). Both fits of a size must give
the same ``K`` bit for bit. Usage::

    python benchmarks/bench_deep_zarr.py                     # 2,000 and 20,000 trajectories
    python benchmarks/bench_deep_zarr.py --sizes 2000 20000 100000 --no-refit
"""

from __future__ import annotations

import argparse
import hashlib
import json
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ENTRY = "block"


def synthetic(n_traj: int, n_steps: int, seed: int = 0, dt: float = 0.01) -> np.ndarray:
    """Blocks on springs with smooth friction (x'' = -10 x - 2 tanh(v/0.05)), RK4 with 4
    substeps: (n_traj, n_steps, 2)."""
    rng = np.random.default_rng(seed)
    s = rng.uniform(-2.0, 2.0, size=(n_traj, 2))
    out = np.empty((n_traj, n_steps, 2))
    out[:, 0] = s

    def rhs(s: np.ndarray) -> np.ndarray:
        return np.stack([s[:, 1], -10.0 * s[:, 0] - 2.0 * np.tanh(s[:, 1] / 0.05)], axis=1)

    h = dt / 4
    for t in range(1, n_steps):
        for _ in range(4):
            k1 = rhs(s)
            k2 = rhs(s + 0.5 * h * k1)
            k3 = rhs(s + 0.5 * h * k2)
            k4 = rhs(s + h * k3)
            s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out[:, t] = s
    return out


def write_store(path: Path, n_traj: int, n_steps: int) -> None:
    """A block trajectory store of ``n_traj`` training drops (and 10 validation drops)."""
    from koopcli.io.artefacts import Split, write_trajectories

    dt = 0.01
    t = np.arange(n_steps) * dt
    train = Split(t=t, x=synthetic(n_traj, n_steps, seed=0, dt=dt))
    val = Split(t=t, x=synthetic(10, n_steps, seed=1, dt=dt))
    write_trajectories(path, train, val, {
        "system": "block", "entry": ENTRY, "state_names": ["x", "xdot"],
        "state_units": ["m", "m/s"], "dt": dt, "params": {}, "fingerprint": "benchmark",
    })


def status_mib(key: str) -> float:
    """``VmRSS`` (now) or ``VmHWM`` (peak) of this process, MiB. Unlike ``ru_maxrss``, the
    peak belongs to this process image only: it does not inherit the parent's size."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(f"{key}:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def reset_peak() -> None:
    """Restart ``VmHWM`` from the current RSS (Linux ``clear_refs`` 5)."""
    Path("/proc/self/clear_refs").write_text("5")


def child(store: Path, route: str, epochs: int, refit: bool) -> dict:
    """One fit in this process: the figures as a dict."""
    from koopcli.io.artefacts import read_trajectories
    from koopcli.models.base import FitContext, TrainingSet
    from koopcli.models.dkn import Dkn, DknConfig

    t0 = time.perf_counter()
    data = read_trajectories(store, ENTRY, lazy=route == "zarr")
    split = data.train.strided(1)
    if route == "zarr":
        train = split.training_set()
        assert train.read_rows is not None
    else:
        train = TrainingSet(split.x, split.length())
    read_s = time.perf_counter() - t0
    before = status_mib("VmRSS")  # libraries and (in memory) the data set
    reset_peak()
    cfg = DknConfig(max_epochs=epochs, device="cpu", refit=refit)
    trained: list[float] = []  # the peak when the last epoch ends: before the export

    def progress(done: int, total: int, info: dict) -> None:
        trained.append(status_mib("VmHWM"))

    t0 = time.perf_counter()
    fit = Dkn(cfg).fit(train, FitContext(seed=0, device="cpu", progress=progress))
    fit_s = time.perf_counter() - t0
    return {
        "route": route,
        "read_seconds": read_s,
        "fit_seconds": fit_s,
        "epoch_seconds": fit.timing["train_seconds"] / fit.info["epochs_run"],
        "windows_per_second": fit.timing["windows_per_second"],
        "rss_before_mib": before,
        "rss_train_mib": trained[-1],
        "rss_peak_mib": status_mib("VmHWM"),
        "K_sha256": hashlib.sha256(fit.model.K.tobytes()).hexdigest()[:16],
    }


def cpu_model() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[2000, 20000])
    ap.add_argument("--steps", type=int, default=201, help="samples per trajectory")
    ap.add_argument("--epochs", type=int, default=2)
    ap.add_argument("--no-refit", action="store_true",
                    help="skip the export's least-squares refit (the same code in both routes)")
    ap.add_argument("--child", nargs=4, metavar=("STORE", "ROUTE", "EPOCHS", "REFIT"),
                    help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        store, route, epochs, refit = args.child
        print(json.dumps(child(Path(store), route, int(epochs), refit == "1")))
        return
    import os

    print(f"# {os.cpu_count()} CPUs ({cpu_model()}), python {platform.python_version()}")
    print(f"# refit {'off' if args.no_refit else 'on'}, {args.steps} samples a trajectory")
    print("| trajectories | route | windows/s | s/epoch | fit s | RSS before fit MiB "
          "| peak RSS to the last epoch MiB | peak RSS with export MiB | K sha256 |")
    print("|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.sizes:
            store = Path(tmp) / f"trajectories-{n}.zarr"
            write_store(store, n, args.steps)
            rows = []
            for route in ("memory", "zarr"):
                out = subprocess.run(
                    [sys.executable, __file__, "--child", str(store), route, str(args.epochs),
                     "0" if args.no_refit else "1"],
                    check=True, capture_output=True, text=True,
                )
                rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
            for r in rows:
                print(f"| {n:,} | {r['route']} | {r['windows_per_second']:,.0f} | "
                      f"{r['epoch_seconds']:.2f} | {r['fit_seconds']:.1f} | "
                      f"{r['rss_before_mib']:,.0f} | {r['rss_train_mib']:,.0f} | "
                      f"{r['rss_peak_mib']:,.0f} | {r['K_sha256']} |", flush=True)
            if rows[0]["K_sha256"] != rows[1]["K_sha256"]:
                print(f"WARNING: the two routes gave different K at {n} trajectories")


if __name__ == "__main__":
    main()
