"""Where a deep fit's time goes: one fit of a study entry's deep model, timed per part.

Reads a simulated entry (``koop simulate`` into a scratch ``--data-dir``, plus ``koop
cluster-rbf --model combined`` for the combined model) the way ``koop train`` does and
fits one member with wall-clock timers around the parts of an epoch: window gathering,
the eq. (4) forward (encoder and k-step rollout), backward, Adam, the spectral bound,
validation (windows, then the whole-trajectory rollout), checkpoint writes, and, after the
last epoch, the export's refit and the final validation rollout. Usage::

    python benchmarks/bench_deep_epoch.py --data D --params P.yaml --entry peg --model dkn \
        --set max_epochs=2 --set batch_size=256

``--set key=value`` overrides ``train.<entry>.<model>`` (YAML values). It also prints the
fit's stop facts and the exported model's validation error (pose NRMSE of whole
validation windows, ``LinearKoopman.rollout``) when ``--score`` is given.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import yaml

TIMES: dict[str, float] = defaultdict(float)
COUNTS: dict[str, int] = defaultdict(int)


@contextlib.contextmanager
def timed(name: str) -> Iterator[None]:
    t0 = time.perf_counter()
    try:
        yield
    finally:
        TIMES[name] += time.perf_counter() - t0
        COUNTS[name] += 1


def wrap(owner: Any, attr: str, name: str | Callable[..., str]) -> None:
    fn = getattr(owner, attr)

    def inner(*args: Any, **kwargs: Any) -> Any:
        label = name(*args, **kwargs) if callable(name) else name
        with timed(label):
            return fn(*args, **kwargs)

    setattr(owner, attr, inner)


def wrap_gen(owner: Any, attr: str, name: str) -> None:
    fn = getattr(owner, attr)

    def inner(*args: Any, **kwargs: Any) -> Iterator[Any]:
        it = fn(*args, **kwargs)
        while True:
            with timed(name):
                try:
                    item = next(it)
                except StopIteration:
                    return
            yield item

    setattr(owner, attr, inner)


def instrument() -> None:
    import torch

    from koopcli.models.deep import export as deep_export
    from koopcli.models.deep import fit as deep_fit
    from koopcli.models.deep import source as deep_source
    from koopcli.models.deep import trainer as deep_trainer
    from koopcli.models.deep.net import DeepKoopmanNet

    grad = torch.is_grad_enabled
    wrap(deep_trainer, "multistep_loss",
         lambda *a, **k: "train forward (eq. 4)" if grad() else "val windows forward")
    wrap(DeepKoopmanNet, "encode",
         lambda *a, **k: "  of which encoder fwd (train)" if grad() else "  of which encoder "
         "fwd (no grad)")
    wrap(deep_trainer, "persistence_loss", "persistence (first batch)")
    wrap(torch.Tensor, "backward", "backward")
    wrap(torch.optim.Adam, "step", "adam step")
    wrap(torch.nn.utils, "clip_grad_norm_", "grad clip")
    wrap(deep_trainer.nn.utils, "clip_grad_norm_", "grad clip")
    for cls in (deep_source.MemoryWindows, deep_source.ChunkedWindows):
        wrap_gen(cls, "batches", "window gathering")
        wrap(cls, "rollout_error", "val rollout (torch, per epoch)")
    wrap(deep_trainer.Trainer, "bound_spectrum", "spectral bound")
    wrap(deep_trainer.Trainer, "run_epoch", "EPOCH total")
    wrap(deep_fit, "save_checkpoint", "checkpoint write")
    wrap(deep_export, "accumulate_gram", "refit: gram")
    wrap(deep_export, "solve_koopman", "refit: solve")
    wrap(deep_fit, "export_model", "EXPORT total")
    wrap(deep_fit, "val_rollout_nrmse", "final val rollout (numpy)")


def load(data_dir: Path, params_path: Path, entry: str, model: str, sets: list[str]) -> Any:
    from koopcli.io.artefacts import build_system, read_rbf, read_trajectories
    from koopcli.models import TrainingSet
    from koopcli.params import load_params

    raw = yaml.safe_load(params_path.read_text())
    node = raw["train"][entry].setdefault(model, {}) or {}
    raw["train"][entry][model] = node
    for s in sets:
        key, value = s.split("=", 1)
        node[key] = yaml.safe_load(value)
    tmp = Path(tempfile.mkdtemp()) / "params.yaml"
    tmp.write_text(yaml.safe_dump(raw))
    params = load_params(tmp)
    config = params.model_config_for(entry, model)
    data = read_trajectories(data_dir / entry / "trajectories.zarr", entry)
    split = data.train.strided(params.stride(entry))
    sim = build_system(data)
    train = TrainingSet(split.x, split.length(), sim.focus_mask(split.x, split.per_sample),
                        u=split.u)
    val = data.val.strided(params.stride(entry))
    rbf = None
    if model == "combined":
        rbf = read_rbf(data_dir / entry / "rbf" / f"{model}.zarr", entry, model).members[0]
    return params, config, train, (val, split, sim), rbf


def pose_scores(fitted: Any, val: Any, train: Any, sim: Any) -> dict[str, float]:
    """Pose NRMSE of the validation drops as ``evaluate`` scores it: per drop the RMS over
    steps 1..min(h, end) of the pose error in training std (end: the task window's last
    sample), then the mean over drops; h = 10, 50, 100 and the whole window ("end")."""
    x, end = val.x, val.length() - 1
    inside = np.arange(train.x.shape[1])[None, :] < train.length()[:, None]
    std = train.x[inside].std(axis=0)
    pose = [p.index for p in sim.reported_pose()]
    pred = fitted.rollout(x[:, 0], x.shape[1] - 1, getattr(val, "u", None))
    with np.errstate(over="ignore", invalid="ignore"):
        nerr = np.sqrt(np.mean(((pred - x) / std)[..., pose] ** 2, axis=-1))
    steps = np.arange(x.shape[1])[None, :]
    out = {}
    for key, h in (("h10", 10), ("h50", 50), ("h100", 100), ("end", None)):
        stop = end if h is None else np.minimum(end, h)
        m = (steps >= 1) & (steps <= stop[:, None])
        with np.errstate(over="ignore", invalid="ignore"):
            per = np.sqrt((np.where(m, nerr, 0.0) ** 2).sum(1) / np.maximum(m.sum(1), 1))
        out[key] = float(np.mean(per))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="scratch --data-dir")
    ap.add_argument("--params", type=Path, required=True)
    ap.add_argument("--entry", default="peg")
    ap.add_argument("--model", default="dkn")
    ap.add_argument("--set", action="append", default=[], help="key=value override")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--checkpoint", action="store_true", help="checkpoint every epoch")
    ap.add_argument("--no-timers", action="store_true", help="plain fit, total time only")
    ap.add_argument("--score", action="store_true", help="validation rollout error")
    ap.add_argument("--json", type=Path, help="write the summary here")
    args = ap.parse_args()

    from koopcli.models import FitContext, get_model

    params, config, train, val, rbf = load(args.data, args.params, args.entry, args.model,
                                           args.set)
    if not args.no_timers:
        instrument()
    workdir = Path(tempfile.mkdtemp()) if args.checkpoint else None
    def progress(epoch: int, cap: int, row: dict[str, float]) -> None:
        print(f"  epoch {epoch}/{cap} {time.perf_counter() - t0:7.1f} s  val_loss "
              f"{row['val_loss']:.4f}  val_rollout_nrmse {row['val_rollout_nrmse']:.3f}",
              flush=True)

    ctx = FitContext(seed=args.seed, rbf=rbf, workdir=workdir, device="cpu",
                     fingerprint="bench", params_path=f"train.{args.entry}.{args.model}",
                     progress=progress)
    t0 = time.perf_counter()
    fit = get_model(args.model).estimator(config).fit(train, ctx)
    total = time.perf_counter() - t0
    epochs = len(fit.history["epoch"])
    print(f"{args.entry}/{args.model} {' '.join(args.set)}: {total:.1f} s, {epochs} epochs")
    for name in sorted(TIMES, key=lambda n: -TIMES[n]):
        print(f"  {name:34s} {TIMES[name]:8.2f} s  {TIMES[name] / max(epochs, 1):7.3f} s/epoch"
              f"  ({COUNTS[name]} calls)")
    keys = ("stopped_epoch", "stop_reason", "best_epoch", "best_val_loss", "val_rollout_nrmse")
    summary: dict[str, Any] = {
        "total_s": total, "epochs": epochs, "sets": args.set,
        "train_seconds": fit.timing["train_seconds"],
        **{k: fit.info[k] for k in keys if k in fit.info},
        "val_loss": fit.history["val_loss"],
    }
    if args.score:
        summary["val_pose_nrmse"] = pose_scores(fit.model, *val)
    print(json.dumps({k: v for k, v in summary.items() if k != "val_loss"}))
    if args.json:
        args.json.write_text(json.dumps({**summary, "times": TIMES}))


if __name__ == "__main__":
    main()
