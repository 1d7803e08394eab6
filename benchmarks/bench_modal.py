"""Cost and accuracy of the modal multi-step fit (``<base>_ms``) on a study's artefacts.

Plain script, after a ``dvc repro`` (or on any data folder holding an entry's trajectories
and a fitted base model)::

    python benchmarks/bench_modal.py --entry peg --model rbf [--iters 300] [--cfg JSON]
    python benchmarks/bench_modal.py --entry peg --model rbf --cost-only

``--cost-only`` times one iteration (forward and backward over every training rollout) of
the modal form against the dense form ``z_{t+1} = K z_t + B u_t`` (a Python loop over the
steps with autograd through every product), on the same rollouts, and stops. Otherwise it
also runs the fit with the study's settings (or ``--cfg``) and scores the base and the refined
model on the validation drops as ``koop evaluate`` does: the pose nRMSE from rest to each
drop's end and from 8 measured states per drop at h = 10, 20, 50.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from koopcli.io.artefacts import build_system, read_model, read_trajectories
from koopcli.models.base import FitContext, LinearKoopman
from koopcli.models.modal import decompose
from koopcli.models.modal_fit import ModalKoopman, group_terms
from koopcli.models.multistep import MultiStep, MultiStepConfig, build_problems
from koopcli.observables.rbf import StateScaling
from koopcli.seeding import rng_for
from koopcli.stages import measured as ms
from koopcli.stages.evaluate import per_drop_rms


def dense_rollout(K: torch.Tensor, B: torch.Tensor | None, z0: torch.Tensor, C: torch.Tensor,
                  n_steps: int, u: torch.Tensor | None) -> torch.Tensor:
    """Outputs (N, n_steps, J) of ``z_{t+1} = K z_t + B u_t``, step by step."""
    z, out = z0, []
    for t in range(n_steps):
        z = z @ K.T + (0.0 if B is None or u is None else u[:, t] @ B.T)
        out.append(z @ C.T)
    return torch.stack(out, dim=1)


def time_iteration(fn, repeats: int = 3) -> float:
    """Median wall time (s) of ``fn()`` (forward and backward)."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def cost(base: LinearKoopman, problems, pose: list[int]) -> dict[str, float]:
    """Seconds per iteration of the modal and the dense form on the training rollouts."""
    form = decompose(base.K)
    P0 = form.P
    W0 = base.C[pose] @ P0
    Bq0 = None if base.B is None else np.linalg.solve(P0, base.B)
    model = ModalKoopman(form, W0, Bq0, 1.0 / max(problems.window, 1.0))
    inv = torch.as_tensor(problems.inv_std)
    groups = []
    for g in problems.train.values():
        z0 = base.lift.transform(g.x0)
        groups.append((torch.as_tensor(np.linalg.solve(P0, z0.T).T), torch.as_tensor(z0),
                       torch.as_tensor(g.target), torch.as_tensor(g.mask),
                       None if g.u is None else torch.as_tensor(g.u), g))
    K = torch.as_tensor(base.K).requires_grad_(True)
    B = None if base.B is None else torch.as_tensor(base.B).requires_grad_(True)
    C = torch.as_tensor(base.C[pose])

    def modal() -> None:
        model.zero_grad()
        for q0, _, target, mask, u, g in groups:
            pred = model.rollout(q0, g.n_steps, u)
            sum(s for s, _ in group_terms(pred, target, mask, g.horizons, inv)).backward()

    def dense() -> None:
        K.grad = None
        for _, z0, target, mask, u, g in groups:
            pred = dense_rollout(K, B, z0, C, g.n_steps, u)
            sum(s for s, _ in group_terms(pred, target, mask, g.horizons, inv)).backward()

    rollouts = sum(g[-1].n for g in groups)
    steps = sum(g[-1].n * g[-1].n_steps for g in groups)
    out = {"n_lift": base.n_lift, "rollouts": rollouts, "steps": steps,
           "threads": torch.get_num_threads()}
    out["modal_s_per_iter"] = time_iteration(modal)
    out["dense_s_per_iter"] = time_iteration(dense)
    return out


def score(model: LinearKoopman, val, std: np.ndarray, pose: list[int], entry: str
          ) -> dict[str, float]:
    """Pose nRMSE from rest (to each drop's end) and from measured states (h10/20/50)."""
    n_steps = int(val.length().max()) - 1
    true = val.x[:, : n_steps + 1]
    u = None if val.u is None else val.u[:, :n_steps]
    end = np.minimum(val.per_trajectory.get("eval_end", np.full(true.shape[0], n_steps)),
                     n_steps)
    task_end = np.minimum(val.length() - 1, n_steps)
    batch = ms.prepare(true, u, end, task_end, (10, 20, 50), 8,
                       rng_for(0, "evaluate", entry, "starts"))
    pred = model.rollout(true[:, 0], n_steps, u)
    with np.errstate(all="ignore"):
        scaled = (pred - true) / std
        nerr = np.sqrt(np.mean(scaled[..., pose] ** 2, axis=-1))
    out = {"from_rest": float(np.nanmean(per_drop_rms(nerr[None], end, None)[0]))}
    for k, v in ms.score(ms.rollouts([model], batch), batch, std, pose).items():
        out[k] = float(np.nanmean(v))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--data-dir", type=Path, default=Path("data"))
    ap.add_argument("--entry", default="peg")
    ap.add_argument("--model", default="rbf")
    ap.add_argument("--stride", type=int, default=None, help="default: 5 for a peg, else 1")
    ap.add_argument("--member", type=int, default=0)
    ap.add_argument("--cfg", default="{}", help="MultiStepConfig fields as JSON")
    ap.add_argument("--cost-only", action="store_true")
    ap.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = ap.parse_args()
    path = args.data_dir / args.entry / "trajectories.zarr"
    data = read_trajectories(path, args.entry, lazy=True)
    sim = build_system(data)
    stride = args.stride or (5 if data.attrs["system"] == "peg" else 1)
    pose = [p.index for p in sim.reported_pose()]
    loaded = read_model(args.data_dir / args.entry / "models" / f"{args.model}.zarr",
                        args.entry, args.model)
    base = loaded.members[args.member]
    cfg = MultiStepConfig(**({"device": "cpu"} | json.loads(args.cfg)))
    train = data.train.strided(stride).training_set()
    result: dict[str, object] = {"entry": args.entry, "model": args.model,
                                 "config": cfg.model_dump(mode="json")}
    problems = build_problems(train, base.n_input > 0, cfg, pose, np.random.default_rng(1))
    result["cost"] = cost(base, problems, pose)
    print(json.dumps(result["cost"]))
    if not args.cost_only:
        t0 = time.perf_counter()
        fit = MultiStep(cfg).fit(train, FitContext(seed=1, base=base, pose=tuple(pose)))
        result["fit_seconds"] = time.perf_counter() - t0
        result["fit_info"] = fit.info
        full = read_trajectories(path, args.entry)
        tr, val = full.train.strided(stride), full.val.strided(stride)
        inside = np.arange(tr.x.shape[1])[None, :] < tr.length()[:, None]
        std = StateScaling.fit(tr.x[inside]).std
        result["base"] = score(base, val, std, pose, args.entry)
        result["refined"] = score(fit.model, val, std, pose, args.entry)
        for key in ("fit_seconds", "base", "refined"):
            print(key, json.dumps(result[key]))
        print("stop:", fit.info["stop_reason"], "best iteration", fit.info["best_epoch"],
              "of", fit.info["stopped_epoch"])
    if args.out is not None:
        args.out.write_text(json.dumps(result, indent=1, default=float) + "\n")


if __name__ == "__main__":
    main()
