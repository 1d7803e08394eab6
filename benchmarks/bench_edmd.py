"""EDMD on the block's shipped lift: speed of koop's chunked Gram route, and its accuracy
against a plain least-squares (lstsq / QR) solve on the same pairs, paired over drops.

    python benchmarks/bench_edmd.py [--params params.yaml] [--repeat 3]

Simulates the block with the shipped ``simulate.block`` params into a temporary folder (or
reads ``--trajectories``), fits its ``rbf`` set as ``cluster-rbf`` does, then

- times the lift + ``Z^T Z`` / ``Z^T Z'`` accumulation and the solve (best of ``--repeat``);
- solves the same lift three ways: koop's Jacobi-scaled relative ridge (the shipped ridge),
  the same route with ridge 0 (minimum-norm least squares), and ``numpy.linalg.lstsq`` on
  the stacked pairs (what pykoopman's EDMD does);
- rolls each out on the validation drops and prints the normalised RMSE over steps
  1..300 with 95% intervals, and the paired difference of each solve against koop's.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from koopcli.io.artefacts import read_rbf, read_trajectories
from koopcli.metrics import t_interval
from koopcli.models import LinearKoopman, TrainingSet
from koopcli.models.base import state_output_map
from koopcli.models.edmd import bounded
from koopcli.models.linear_fit import accumulate_gram, solve_koopman
from koopcli.observables import state_lift
from koopcli.observables.scaling import StateScaling
from koopcli.params import load_params
from koopcli.stages import cluster_rbf, simulate
from koopcli.stats import paired_difference

ENTRY = "block"
MODEL = "rbf"


def pairs(lift, data: TrainingSet) -> tuple[np.ndarray, np.ndarray]:
    """Stacked lifted pairs (n_pairs, n_lift) of every training window, for lstsq."""
    now, nxt = [], []
    for i in range(data.x.shape[0]):
        z = lift.transform(data.x[i, : data.length[i]])
        now.append(z[:-1])
        nxt.append(z[1:])
    return np.concatenate(now), np.concatenate(nxt)


def per_drop_nrmse(model: LinearKoopman, x: np.ndarray, std: np.ndarray, steps: int) -> np.ndarray:
    pred = model.rollout(x[:, 0], steps)
    with np.errstate(over="ignore", invalid="ignore"):
        nerr = np.sqrt(np.mean(((pred - x[:, : steps + 1]) / std) ** 2, axis=-1))
    return np.sqrt(np.mean(nerr[:, 1:] ** 2, axis=1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--params", type=Path, default=Path("params.yaml"))
    parser.add_argument("--trajectories", type=Path, default=None)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args()
    params = load_params(args.params)
    with tempfile.TemporaryDirectory() as tmp:
        traj = args.trajectories
        if traj is None:
            traj = Path(tmp) / "trajectories.zarr"
            started = time.perf_counter()
            simulate.run(params, ENTRY, traj)
            print(f"simulated the block in {time.perf_counter() - started:.1f} s")
        rbf_out = Path(tmp) / "rbf.zarr"
        cluster_rbf.run(params, ENTRY, MODEL, traj, rbf_out)
        data = read_trajectories(traj, ENTRY)
        rbf = read_rbf(rbf_out, ENTRY, MODEL).members[0]
    config = params.model_config_for(ENTRY, MODEL)
    train = TrainingSet(data.train.x, data.train.length())
    lift = state_lift(train.n_state, rbf)
    print(f"{train.n_pairs()} pairs, {lift.n_out} observables, ridge {config.ridge}")

    gram_s, solve_s = [], []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        G, A, _ = accumulate_gram(lift, train)
        t1 = time.perf_counter()
        K = solve_koopman(G, A, config.ridge)
        t2 = time.perf_counter()
        gram_s.append(t1 - t0)
        solve_s.append(t2 - t1)
    t0 = time.perf_counter()
    z_now, z_next = pairs(lift, train)
    K_lstsq = np.linalg.lstsq(z_now, z_next, rcond=None)[0].T
    lstsq_s = time.perf_counter() - t0
    print(f"koop lift + Gram {min(gram_s):.2f} s, solve {min(solve_s):.3f} s, total "
          f"{min(gram_s) + min(solve_s):.2f} s (best of {args.repeat}); stacked lift + lstsq "
          f"{lstsq_s:.2f} s")

    C = state_output_map(train.n_state, lift.n_out)
    solves = {
        f"koop ridge {config.ridge:g}": K,
        "koop ridge 0": solve_koopman(G, A, 0.0),
        "lstsq": K_lstsq,
    }
    in_window = np.arange(data.train.x.shape[1])[None, :] < data.train.length()[:, None]
    std = StateScaling.fit(data.train.x[in_window]).std
    errs = {}
    for name, k in solves.items():
        for bound, label in ((None, "raw"), (config.spectral_radius_max, "clipped")):
            model = LinearKoopman(k, C, lift)
            if bound is not None:
                model = bounded(model, bound)
            errs[f"{name} ({label})"] = per_drop_nrmse(model, data.val.x, std, args.steps)
    ref = next(iter(errs))
    print(f"\nNRMSE over steps 1..{args.steps} of {data.val.x.shape[0]} validation drops")
    print(f"| solve | mean [95% CI] | paired vs {ref} [95% CI] |")
    print("|---|---|---|")
    rng = np.random.default_rng(0)
    for name, err in errs.items():
        ci = t_interval(err[np.isfinite(err)])
        if name == ref:
            diff_text = "-"
        else:
            d = paired_difference(err, errs[ref], model_a=name, model_b=ref, rng=rng)
            diff_text = f"{d.mean:+.4f} [{d.t_low:+.4f}, {d.t_high:+.4f}]"
        print(f"| {name} | {ci.mean:.4f} [{ci.low:.4f}, {ci.high:.4f}] | {diff_text} |")


if __name__ == "__main__":
    main()
