"""The artefact contract: what each stage writes and how it is read back.

- ``data/<system>/trajectories.zarr``: groups ``train``/``val`` with ``t`` (n_steps,) and
  ``x`` (n_traj, n_steps, n_state) float64, plus optional per-sample (n_traj, n_steps)
  and per-trajectory (n_traj,) arrays; attrs ``system``, ``state_names``, ``state_units``,
  ``dt``, ``params``.
- ``data/<system>/rbf.zarr``: ``centers`` (n_rbf, n_state) in state units, ``scale_mean``,
  ``scale_std``, attr ``eps``; the other centre sets as ``centers_<set>`` with ``eps_<set>``.
- ``data/<system>/models/<model>.zarr``: ``K``, ``C`` and what lifts a state; attrs with
  the model params.
- ``data/<system>/eval/<model>.zarr``: predicted states of every validation trajectory.

Every artefact also stores a ``fingerprint`` and the fingerprints of its ``inputs``, so a
reader can tell an artefact made from other upstream data (stale) from a current one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from koopcli.errors import ArtefactError
from koopcli.io.store import Artefact, open_group, write_group
from koopcli.models import ModelSpec
from koopcli.models.base import KoopmanModel
from koopcli.observables.rbf import RbfFeatures, StateScaling
from koopcli.systems import System, get_system

MAIN_RBF_SET = "kmeans"


def trajectories_path(data_dir: Path, system: str) -> Path:
    return data_dir / system / "trajectories.zarr"


def rbf_path(data_dir: Path, system: str) -> Path:
    return data_dir / system / "rbf.zarr"


def model_path(data_dir: Path, system: str, model: str) -> Path:
    return data_dir / system / "models" / f"{model}.zarr"


def eval_path(data_dir: Path, system: str, model: str) -> Path:
    return data_dir / system / "eval" / f"{model}.zarr"


def metrics_path(data_dir: Path, system: str, model: str) -> Path:
    return data_dir / system / "metrics" / f"{model}.json"


def plots_path(data_dir: Path, system: str, model: str) -> Path:
    return data_dir / system / "plots" / f"{model}.csv"


def history_path(data_dir: Path, system: str, model: str) -> Path:
    return data_dir / system / "plots" / f"{model}_train.csv"


# --- trajectories -------------------------------------------------------------------


@dataclass(frozen=True)
class Split:
    """One split of a trajectory set; ``x`` is (n_traj, n_steps, n_state)."""

    t: np.ndarray
    x: np.ndarray
    per_sample: dict[str, np.ndarray] = field(default_factory=dict)
    per_trajectory: dict[str, np.ndarray] = field(default_factory=dict)

    def strided(self, stride: int) -> Split:
        """Every ``stride``-th sample (model step = stride * dt)."""
        return Split(
            t=self.t[::stride],
            x=self.x[:, ::stride],
            per_sample={k: v[:, ::stride] for k, v in self.per_sample.items()},
            per_trajectory=dict(self.per_trajectory),
        )


@dataclass(frozen=True)
class TrajectorySet:
    path: Path
    train: Split
    val: Split
    attrs: dict[str, Any]

    @property
    def fingerprint(self) -> str:
        return str(self.attrs["fingerprint"])


def build_system(data: TrajectorySet) -> System:
    """The system that made ``data``, rebuilt from the params stored with it."""
    system = str(data.attrs["system"])
    cls = get_system(system)
    try:
        return cls(cls.Config.model_validate(data.attrs["params"]))
    except ValidationError as exc:
        raise ArtefactError(
            f"{data.path}: its stored params no longer validate ({exc.error_count()} errors); "
            f"rerun `koop simulate --system {system}`"
        ) from None


def _split_tree(split: Split) -> dict[str, Any]:
    tree: dict[str, Any] = {"t": split.t, "x": split.x}
    tree.update(split.per_sample)
    tree.update(split.per_trajectory)
    return tree


def write_trajectories(path: Path, train: Split, val: Split, attrs: dict[str, Any]) -> None:
    attrs = {
        **attrs,
        "per_sample": sorted(train.per_sample),
        "per_trajectory": sorted(train.per_trajectory),
    }
    write_group(path, "trajectories", {"train": _split_tree(train), "val": _split_tree(val)}, attrs)


def read_trajectories(path: Path, system: str) -> TrajectorySet:
    made_by = f"`koop simulate --system {system}`"
    art = open_group(path, "trajectories", made_by)
    if art.attr("system", str) != system:
        raise art.corrupt(f"holds system {art.attr('system')!r}, not {system!r}")
    n_state = len(art.attr("state_names", list))
    art.attr("state_units", list)
    art.attr("dt", (int, float))
    art.attr("params", dict)
    art.attr("fingerprint", str)
    splits = {}
    for name in ("train", "val"):
        t = art.array(f"{name}/t", ndim=1, dtype_kind="f")
        x = art.array(f"{name}/x", ndim=3, dtype_kind="f")
        if x.shape[1] != t.shape[0] or x.shape[2] != n_state:
            raise art.corrupt(f"{name}/x has shape {x.shape}, t has {t.shape[0]} steps")
        per_sample = {k: art.array(f"{name}/{k}", ndim=2) for k in art.attr("per_sample", list)}
        per_traj = {
            k: art.array(f"{name}/{k}", ndim=1) for k in art.attr("per_trajectory", list)
        }
        for key, value in {**per_sample, **per_traj}.items():
            if value.shape != x.shape[: value.ndim]:
                raise art.corrupt(f"{name}/{key} has shape {value.shape}, x has {x.shape}")
        splits[name] = Split(t, x, per_sample, per_traj)
    return TrajectorySet(path, splits["train"], splits["val"], art.attrs)


# --- RBF centres --------------------------------------------------------------------


@dataclass(frozen=True)
class RbfSets:
    path: Path
    sets: dict[str, RbfFeatures]
    attrs: dict[str, Any]

    @property
    def fingerprint(self) -> str:
        return str(self.attrs["fingerprint"])

    def get(self, name: str) -> RbfFeatures:
        if name not in self.sets:
            raise ArtefactError(
                f"{self.path}: has no centre set {name!r} (has {sorted(self.sets)}); "
                "rerun `koop cluster-rbf`"
            )
        return self.sets[name]


def write_rbf(path: Path, sets: dict[str, RbfFeatures], attrs: dict[str, Any]) -> None:
    main = sets[MAIN_RBF_SET]
    tree: dict[str, Any] = {
        "centers": main.centers,
        "scale_mean": main.scaling.mean,
        "scale_std": main.scaling.std,
    }
    set_attrs: dict[str, Any] = {"eps": float(main.eps), "sets": sorted(sets)}
    for name, feats in sets.items():
        if name != MAIN_RBF_SET:
            tree[f"centers_{name}"] = feats.centers
            set_attrs[f"eps_{name}"] = float(feats.eps)
    write_group(path, "rbf", tree, {**attrs, **set_attrs})


def read_rbf(path: Path, system: str) -> RbfSets:
    art = open_group(path, "rbf", f"`koop cluster-rbf --system {system}`")
    art.attr("fingerprint", str)
    art.attr("inputs", dict)
    if art.attr("system", str) != system:
        raise art.corrupt(f"holds system {art.attr('system')!r}, not {system!r}")
    mean = art.array("scale_mean", ndim=1, dtype_kind="f")
    std = art.array("scale_std", ndim=1, dtype_kind="f")
    scaling = StateScaling(mean=mean, std=std)
    if std.shape != mean.shape or np.any(std <= 0):
        raise art.corrupt("scale_std must match scale_mean and be positive")
    sets = {}
    for name in art.attr("sets", list):
        key = "centers" if name == MAIN_RBF_SET else f"centers_{name}"
        eps_key = "eps" if name == MAIN_RBF_SET else f"eps_{name}"
        centers = art.array(key, ndim=2, dtype_kind="f")
        if centers.shape[1] != mean.shape[0]:
            raise art.corrupt(f"{key} has shape {centers.shape}, scaling has {mean.shape[0]}")
        eps = float(art.attr(eps_key, (int, float)))
        if not eps > 0:
            raise art.corrupt(f"attribute {eps_key!r} must be positive, got {eps}")
        sets[name] = RbfFeatures(centers=centers, scaling=scaling, eps=eps)
    return RbfSets(path, sets, art.attrs)


# --- fitted models ------------------------------------------------------------------


def write_model(path: Path, model: KoopmanModel, attrs: dict[str, Any]) -> None:
    write_group(path, "model", model.to_arrays(), {**attrs, "model_attrs": model.attrs()})


@dataclass(frozen=True)
class LoadedModel:
    path: Path
    model: KoopmanModel
    attrs: dict[str, Any]


def read_model(path: Path, system: str, name: str, spec: ModelSpec) -> LoadedModel:
    art = _open_model(path, system, name)
    for key, kind in (("inputs", dict), ("stride", int), ("dt_model", (int, float)),
                      ("fit_seconds", (int, float)), ("fingerprint", str), ("model_attrs", dict)):
        art.attr(key, kind)
    if "trajectories" not in art.attrs["inputs"]:
        raise art.corrupt("attribute 'inputs' does not name its trajectories")
    arrays = {key: art.array(key) for key in art.group.array_keys()}
    for key in ("K", "C"):
        if key not in arrays or arrays[key].ndim != 2:
            raise art.corrupt(f"has no 2-D array {key!r}")
    try:
        model = spec.fitted.from_arrays(arrays, art.attr("model_attrs"))
    except (KeyError, ValueError, TypeError) as exc:
        raise art.corrupt(f"cannot be rebuilt as a {name!r} model ({exc})") from None
    return LoadedModel(path, model, art.attrs)


def _open_model(path: Path, system: str, name: str) -> Artefact:
    art = open_group(path, "model", f"`koop train --system {system} --model {name}`")
    for key, want in (("system", system), ("model", name)):
        if art.attr(key, str) != want:
            raise art.corrupt(f"holds {key} {art.attr(key)!r}, not {want!r}")
    return art


# --- evaluation rollouts --------------------------------------------------------------


def write_eval(
    path: Path, predicted: np.ndarray, t: np.ndarray, eigenvalues: np.ndarray, attrs: dict[str, Any]
) -> None:
    tree = {
        "x_pred": predicted,
        "t": t,
        "eig_real": eigenvalues.real.copy(),
        "eig_imag": eigenvalues.imag.copy(),
    }
    write_group(path, "eval", tree, attrs)


@dataclass(frozen=True)
class EvalRollouts:
    path: Path
    x_pred: np.ndarray
    t: np.ndarray
    eigenvalues: np.ndarray
    attrs: dict[str, Any]


def read_eval(path: Path, system: str, model: str) -> EvalRollouts:
    art = open_group(path, "eval", f"`koop evaluate --system {system} --model {model}`")
    art.attr("inputs", dict)
    art.attr("stride", int)
    x_pred = art.array("x_pred", ndim=3, dtype_kind="f")
    t = art.array("t", ndim=1, dtype_kind="f")
    if x_pred.shape[1] != t.shape[0]:
        raise art.corrupt(f"x_pred has {x_pred.shape[1]} steps, t has {t.shape[0]}")
    eig = art.array("eig_real", ndim=1) + 1j * art.array("eig_imag", ndim=1)
    return EvalRollouts(path, x_pred, t, eig, art.attrs)


def require_fresh(reader: str, upstream_name: str, recorded: Any, current: str) -> None:
    """Raise if an artefact was made from other upstream data than what is there now."""
    if recorded != current:
        raise ArtefactError(
            f"{reader}: stale, it was made from another {upstream_name} than the one on disk; "
            "rerun the stage that makes it (or `dvc repro`)"
        )
