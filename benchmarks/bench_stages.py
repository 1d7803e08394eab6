"""Time each pipeline stage on the shipped params (or a subset of its systems/models).

Usage: python benchmarks/bench_stages.py [--params params.yaml] [--systems block]
       [--models rbf rbf_uniform]
Runs in a temporary data folder; prints one row per stage with its wall time.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

from koopcli.io import artefacts as a
from koopcli.params import load_params
from koopcli.stages import cluster_rbf, evaluate, simulate, train


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", type=Path, default=Path("params.yaml"))
    parser.add_argument("--systems", nargs="*")
    parser.add_argument("--models", nargs="*")
    args = parser.parse_args()
    params = load_params(args.params)
    systems = args.systems or list(params.systems)
    models = args.models or list(params.models)
    rows: list[tuple[str, float]] = []
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp)

        def timed(name: str, fn, *fn_args) -> None:
            started = time.perf_counter()
            fn(*fn_args)
            rows.append((name, time.perf_counter() - started))
            print(f"{name:32s} {rows[-1][1]:8.2f} s", flush=True)

        for system in systems:
            traj = a.trajectories_path(data, system)
            rbf = a.rbf_path(data, system)
            timed(f"simulate@{system}", simulate.run, params, system, traj)
            timed(f"cluster-rbf@{system}", cluster_rbf.run, params, system, traj, rbf)
            for model in models:
                out = a.model_path(data, system, model)
                timed(f"train@{system}-{model}", train.run, params, system, model, traj, rbf,
                      out, a.history_path(data, system, model))
                timed(f"evaluate@{system}-{model}", evaluate.run, params, system, model, traj,
                      out, a.eval_path(data, system, model), a.metrics_path(data, system, model),
                      a.plots_path(data, system, model))
    print(f"\nmachine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}")
    print(f"total {sum(t for _, t in rows):.1f} s")


if __name__ == "__main__":
    main()
