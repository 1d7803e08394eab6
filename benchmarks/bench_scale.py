"""Scale benchmarks: streamed simulation in process and on a LocalCluster, and EDMD from
zarr chunk by chunk against the in-memory fit.

Each measured run is a fresh child process (so start-up, imports and kernel compilation
count the same for every runner), watched by a sampler that sums the resident memory of
the child and all its descendants (the Dask workers) every 0.1 s; ``ru_maxrss`` of the
children is reported too (the largest single process).

    python benchmarks/bench_scale.py simulate --n 20000 --runners local,2
    python benchmarks/bench_scale.py simulate --n 2240 --runners local,1,2
    python benchmarks/bench_scale.py edmd --data /tmp/koop-scale/n20000-local.zarr

Results print as JSON lines and are appended to ``--log`` (default
``/tmp/koop-scale/results.jsonl``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import resource
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]


# --- measuring a child process ---------------------------------------------------------


def _tree_rss(pid: int) -> int:
    import psutil

    try:
        proc = psutil.Process(pid)
        procs = [proc, *proc.children(recursive=True)]
    except psutil.NoSuchProcess:
        return 0
    total = 0
    for p in procs:
        try:
            total += p.memory_info().rss
        except psutil.NoSuchProcess:
            pass
    return total


def measured(cmd: list[str]) -> dict[str, Any]:
    """Run ``cmd``; its last stdout line is JSON. Adds wall time and peak memory."""
    started = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, cwd=ROOT)
    peak = [0]
    done = threading.Event()

    def sample() -> None:
        while not done.is_set():
            peak[0] = max(peak[0], _tree_rss(proc.pid))
            done.wait(0.1)

    watcher = threading.Thread(target=sample, daemon=True)
    watcher.start()
    out, _ = proc.communicate()
    done.set()
    watcher.join()
    wall = time.perf_counter() - started
    if proc.returncode != 0:
        raise SystemExit(f"{cmd} failed with exit code {proc.returncode}")
    result = json.loads(out.strip().splitlines()[-1])
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024
    result.update(wall_s=wall, peak_tree_rss_gib=peak[0] / 2**30,
                  max_child_maxrss_gib=children / 2**30)
    return result


def tree_digest(path: Path) -> str:
    digest = hashlib.sha256()
    for f in sorted(path.rglob("*")):
        if f.is_file():
            digest.update(str(f.relative_to(path)).encode())
            digest.update(hashlib.sha256(f.read_bytes()).digest())
    return digest.hexdigest()


def log(path: Path, record: dict[str, Any]) -> None:
    record = {"host": platform.node(), "nproc": os.cpu_count(), **record}
    print(json.dumps(record), flush=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as f:
        f.write(json.dumps(record) + "\n")


# --- children ---------------------------------------------------------------------------


def child_simulate(args: argparse.Namespace) -> None:
    from koopcli.params import load_params
    from koopcli.stages import simulate

    params = load_params(args.params)
    workers = 0 if args.runner == "local" else int(args.runner)
    started = time.perf_counter()
    summary = simulate.run(params, args.entry, Path(args.out), workers=workers)
    summary["run_s"] = time.perf_counter() - started
    print(json.dumps(summary))


def _lift(data: Any) -> Any:
    """250 Gaussian RBFs on states of the first chunk (the same lift for both fits)."""
    import numpy as np

    from koopcli.observables import state_lift
    from koopcli.observables.rbf import RbfLift
    from koopcli.observables.scaling import StateScaling

    first = next(iter(data.train.strided(5).blocks()))
    samples = first.reshape(-1, first.shape[-1])
    rng = np.random.default_rng(0)
    centers = samples[rng.choice(samples.shape[0], 250, replace=False)]
    return state_lift(samples.shape[1], RbfLift(centers, StateScaling.fit(samples), 1.0))


def child_edmd(args: argparse.Namespace) -> None:
    import numpy as np

    from koopcli.io.artefacts import read_trajectories
    from koopcli.models import TrainingSet
    from koopcli.models.linear_fit import fit_edmd

    entry = args.entry
    started = time.perf_counter()
    lazy = read_trajectories(Path(args.data), entry, lazy=True)
    lift = _lift(lazy)
    if args.mode == "chunked":
        data = lazy
        read_s = time.perf_counter() - started
        train = data.train.strided(5).training_set()
    else:
        data = read_trajectories(Path(args.data), entry)
        read_s = time.perf_counter() - started
        split = data.train.strided(5)
        train = TrainingSet(split.x, split.length())
    fit_started = time.perf_counter()
    model = fit_edmd(lift, train, 1e-10)
    fit_s = time.perf_counter() - fit_started
    np.save(args.k_out, model.K)
    print(json.dumps({"mode": args.mode, "n_train": int(data.train.shape[0]),
                      "n_pairs": train.n_pairs(), "n_lift": model.n_lift,
                      "read_s": read_s, "fit_s": fit_s}))


# --- drivers ----------------------------------------------------------------------------


def bench_params(n: int, entry: str, work: Path) -> Path:
    raw = yaml.safe_load((ROOT / "params.yaml").read_text())
    n_val = max(1, n // 10)
    raw["simulate"][entry].update(n_train=n - n_val, n_val=n_val)
    path = work / f"params-{entry}-{n}.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def drive_simulate(args: argparse.Namespace) -> None:
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    params = bench_params(args.n, args.entry, work)
    digests = {}
    for runner in args.runners.split(","):
        out = work / f"n{args.n}-{runner}.zarr"
        cmd = [sys.executable, __file__, "_simulate", "--params", str(params), "--entry",
               args.entry, "--out", str(out), "--runner", runner]
        result = measured(cmd)
        digests[runner] = tree_digest(out)
        result.update(bench="simulate", entry=args.entry, n=args.n, runner=runner,
                      drops_per_s=args.n / result["run_s"], digest=digests[runner][:16])
        log(Path(args.log), result)
        if not args.keep and runner != "local":
            import shutil

            shutil.rmtree(out)
    log(Path(args.log), {"bench": "simulate-identical", "n": args.n,
                         "identical": len(set(digests.values())) == 1, "runners": digests})


def drive_edmd(args: argparse.Namespace) -> None:
    import numpy as np

    work = Path(args.work)
    ks = {}
    for mode in ("in-memory", "chunked"):
        k_out = work / f"K-{mode}.npy"
        cmd = [sys.executable, __file__, "_edmd", "--data", args.data, "--entry", args.entry,
               "--mode", mode, "--k-out", str(k_out)]
        result = measured(cmd)
        ks[mode] = np.load(k_out)
        result.update(bench="edmd", data=args.data)
        log(Path(args.log), result)
    diff = float(np.max(np.abs(ks["chunked"] - ks["in-memory"])))
    log(Path(args.log), {"bench": "edmd-equal", "max_abs_diff_K": diff,
                         "bitwise": bool(np.array_equal(ks["chunked"], ks["in-memory"]))})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("simulate")
    s.add_argument("--n", type=int, default=20_000)
    s.add_argument("--runners", default="local,2", help="'local' and/or worker counts")
    e = sub.add_parser("edmd")
    e.add_argument("--data", required=True)
    for p in (s, e):
        p.add_argument("--entry", default="peg")
        p.add_argument("--work", default="/tmp/koop-scale")
        p.add_argument("--log", default="/tmp/koop-scale/results.jsonl")
    s.add_argument("--keep", action="store_true", help="keep every runner's artefact")
    cs = sub.add_parser("_simulate")
    for flag in ("--params", "--entry", "--out", "--runner"):
        cs.add_argument(flag, required=True)
    ce = sub.add_parser("_edmd")
    for flag in ("--data", "--entry", "--mode", "--k-out"):
        ce.add_argument(flag, required=True)
    args = parser.parse_args()
    {"simulate": drive_simulate, "edmd": drive_edmd, "_simulate": child_simulate,
     "_edmd": child_edmd}[args.cmd](args)


if __name__ == "__main__":
    main()
