"""The artefact contract: what each stage writes and how it is read back.

- ``data/<entry>/trajectories.zarr``: groups ``train``/``val`` with ``t`` (n_steps,) and
  ``x`` (n_traj, n_steps, n_state) float64, plus per-sample (n_traj, n_steps) and
  per-trajectory (n_traj,) arrays (``task_end``, ``eval_end``: the study's windows);
  attrs ``system`` (the module), ``entry``, ``state_names``, ``state_units``, ``dt``,
  ``params``.
- ``data/<entry>/rbf/<model>.zarr``: the model's RBF set, one member per replicate.
- ``data/<entry>/models/<model>.zarr``: the fitted model, one member per replicate.
- ``data/<entry>/eval.zarr``: per model, the first member's predicted validation states
  and every member's per-drop errors; ``data/<entry>/metrics.json`` the summaries.
- ``data/<entry>/timing/<stage>.json``: wall times and host facts, outside DVC's outputs,
  so every artefact above is byte-stable for the same inputs.

Every artefact also stores a ``fingerprint`` and the fingerprints of its ``inputs``, so a
reader can tell an artefact made from other upstream data (stale) from a current one.
"""

from __future__ import annotations

import json
import platform
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from koopcli.errors import ArtefactError, koop_command
from koopcli.io.store import Artefact, open_group, open_writer, write_file_atomic, write_group
from koopcli.models import FITTED, FittedModel
from koopcli.models.base import ChunkedTrainingSet
from koopcli.observables import lift_from_arrays
from koopcli.observables.rbf import RbfLift
from koopcli.params import fingerprint as fingerprint_of
from koopcli.systems import System, get_system
from koopcli.systems.excitation import strided_inputs

INDEX_KEYS = ("task_end", "eval_end", "first_two_point")
"""Per-trajectory arrays that hold sample indices (divided by the stride with the data)."""


def trajectories_path(data_dir: Path, entry: str) -> Path:
    return data_dir / entry / "trajectories.zarr"


def rbf_path(data_dir: Path, entry: str, model: str) -> Path:
    return data_dir / entry / "rbf" / f"{model}.zarr"


def model_path(data_dir: Path, entry: str, model: str) -> Path:
    return data_dir / entry / "models" / f"{model}.zarr"


def eval_path(data_dir: Path, entry: str) -> Path:
    return data_dir / entry / "eval.zarr"


def metrics_path(data_dir: Path, entry: str) -> Path:
    return data_dir / entry / "metrics.json"


def plots_path(data_dir: Path, entry: str, model: str) -> Path:
    """Per-step error curves of one model (``evaluate``)."""
    return data_dir / entry / "curves" / f"{model}.csv"


def history_path(data_dir: Path, entry: str, model: str) -> Path:
    return data_dir / entry / "plots" / f"{model}_train.csv"


def control_dir(data_dir: Path, entry: str) -> Path:
    return data_dir / entry / "control"


def control_path(data_dir: Path, entry: str, controller: str) -> Path:
    return control_dir(data_dir, entry) / f"{controller}.zarr"


def control_metrics_path(data_dir: Path, entry: str) -> Path:
    """Beside, not inside, the ``control`` folder: DVC cannot track a metrics file inside
    another output of the same stage."""
    return data_dir / entry / "control_metrics.json"


def code_dir(data_dir: Path) -> Path:
    """The digest of the code each stage family runs (``koop digest-code``)."""
    return data_dir / "code"


def params_dir(data_dir: Path) -> Path:
    """The params keys each stage reads, one file per stage (``koop digest-params``)."""
    return data_dir / "params"


def timing_path(data_dir: Path, entry: str, stage: str) -> Path:
    return data_dir / entry / "timing" / f"{stage}.json"


def write_timing(path: Path, facts: dict[str, Any]) -> None:
    """Wall times and host facts, beside (not inside) the cached artefacts."""
    facts = {**facts, "host": platform.node(), "machine": platform.machine()}
    write_file_atomic(path, json.dumps(facts, indent=2, sort_keys=True, default=float) + "\n")


# --- trajectories -------------------------------------------------------------------


def _strided_per_trajectory(per_trajectory: dict[str, np.ndarray], stride: int
                            ) -> dict[str, np.ndarray]:
    return {
        k: (np.where(v >= 0, v // stride, v) if k in INDEX_KEYS else v)
        for k, v in per_trajectory.items()
    }


def _window_length(per_trajectory: dict[str, np.ndarray], n_traj: int, n_steps: int
                   ) -> np.ndarray:
    end = per_trajectory.get("task_end")
    if end is None:
        return np.full(n_traj, n_steps, dtype=np.int64)
    return np.minimum(np.asarray(end, dtype=np.int64) + 1, n_steps)


@dataclass(frozen=True)
class Split:
    """One split of a trajectory set; ``x`` is (n_traj, n_steps, n_state), ``u`` the
    inputs (n_traj, n_steps - 1, n_input) when the set records them."""

    t: np.ndarray
    x: np.ndarray
    per_sample: dict[str, np.ndarray] = field(default_factory=dict)
    per_trajectory: dict[str, np.ndarray] = field(default_factory=dict)
    u: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, int, int]:
        """(n_traj, n_steps, n_state)."""
        return tuple(int(n) for n in self.x.shape)  # type: ignore[return-value]

    def strided(self, stride: int) -> Split:
        """Every ``stride``-th sample (model step = stride * dt), and the input of each
        model step (``ValueError`` if one changes inside a step)."""
        return Split(
            t=self.t[::stride],
            x=self.x[:, ::stride],
            per_sample={k: v[:, ::stride] for k, v in self.per_sample.items()},
            per_trajectory=_strided_per_trajectory(self.per_trajectory, stride),
            u=None if self.u is None else strided_inputs(self.u, stride),
        )

    def length(self) -> np.ndarray:
        """Samples of each trajectory inside its task window, (n_traj,) int64."""
        return _window_length(self.per_trajectory, self.x.shape[0], self.x.shape[1])


@dataclass(frozen=True)
class LazySplit:
    """A split whose per-drop arrays stay on disk and are read one zarr chunk at a time.

    ``x`` (n_traj, n_steps_stored, n_state) and the per-sample arrays are digest-checked
    zarr arrays; ``t`` and the per-trajectory arrays are in memory, already on the stride;
    ``stride`` is applied to each block as it is read.
    """

    t: np.ndarray
    x: Any
    per_sample: dict[str, Any] = field(default_factory=dict)
    per_trajectory: dict[str, np.ndarray] = field(default_factory=dict)
    u: Any = None
    stride: int = 1

    @property
    def shape(self) -> tuple[int, int, int]:
        """(n_traj, n_steps, n_state) on the stride."""
        return int(self.x.shape[0]), int(self.t.shape[0]), int(self.x.shape[2])

    @property
    def n_input(self) -> int:
        return 0 if self.u is None else int(self.u.shape[2])

    def strided(self, stride: int) -> LazySplit:
        """Every ``stride``-th sample, as :meth:`Split.strided` (inputs are put on the
        step, and checked, block by block as they are read)."""
        return LazySplit(
            t=self.t[::stride],
            x=self.x,
            per_sample=self.per_sample,
            per_trajectory=_strided_per_trajectory(self.per_trajectory, stride),
            u=self.u,
            stride=self.stride * stride,
        )

    def length(self) -> np.ndarray:
        """Samples of each trajectory inside its task window, (n_traj,) int64."""
        n_traj, n_steps, _ = self.shape
        return _window_length(self.per_trajectory, n_traj, n_steps)

    def blocks(self) -> Iterator[np.ndarray]:
        """``x`` on the stride in consecutive row blocks of one zarr chunk each."""
        rows = int(self.x.chunks[0])
        for lo in range(0, self.x.shape[0], rows):
            yield np.asarray(self.x[lo:lo + rows])[:, ::self.stride]

    def input_blocks(self) -> Iterator[np.ndarray]:
        """``u`` on the model step in the row blocks of :meth:`blocks` (the set must
        record inputs)."""
        rows = int(self.x.chunks[0])
        for lo in range(0, self.u.shape[0], rows):
            yield strided_inputs(np.asarray(self.u[lo:lo + rows]), self.stride)

    def read_rows(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """States (len(idx), n_steps, n_state) on the stride and inputs of the trajectories
        ``idx``: only the zarr chunks holding them are read."""
        idx = np.asarray(idx, dtype=np.int64)
        x = np.asarray(self.x.get_orthogonal_selection((idx, slice(None), slice(None))))
        u = None if self.u is None else strided_inputs(np.asarray(
            self.u.get_orthogonal_selection((idx, slice(None), slice(None)))), self.stride)
        return x[:, ::self.stride], u

    def training_set(self) -> ChunkedTrainingSet:
        """The task windows as a training set read chunk by chunk (no focus mask)."""
        return ChunkedTrainingSet(
            self.blocks, self.length(), self.shape[2],
            input_blocks=self.input_blocks if self.u is not None else None,
            n_input=self.n_input, read_rows=self.read_rows,
        )


@dataclass(frozen=True)
class TrajectorySet:
    path: Path
    train: Split | LazySplit
    val: Split | LazySplit
    attrs: dict[str, Any]
    content: str = ""
    """Hash of the params fingerprint and every array's digest: what downstream records."""

    @property
    def fingerprint(self) -> str:
        """Identifies these very arrays (a re-simulation with other code differs)."""
        return self.content

    @property
    def params_fingerprint(self) -> str:
        """What ``simulate`` made them from (module, seed, params)."""
        return str(self.attrs["fingerprint"])


def _content_fingerprint(art: Artefact) -> str:
    digests = {}
    for split in ("train", "val"):
        arrays, _ = art.children(split)
        group = art.subgroup(split)
        for name in arrays:
            digests[f"{split}/{name}"] = dict(group[name].attrs).get("digest")
    return fingerprint_of(art.attr("fingerprint", str), digests)


def read_trajectory_fingerprint(path: Path, entry: str) -> str:
    """The content fingerprint of the trajectory set at ``path`` from its attributes alone
    (no array is read: readers of the arrays check them against these digests)."""
    art = open_group(path, "trajectories", koop_command("simulate", "--system", entry))
    if art.attr("entry", str) != entry:
        raise art.corrupt(f"holds study entry {art.attr('entry')!r}, not {entry!r}")
    return _content_fingerprint(art)


def build_system(data: TrajectorySet) -> System:
    """The system that made ``data``, rebuilt from the params stored with it."""
    module = str(data.attrs["system"])
    entry = str(data.attrs.get("entry", module))
    cls = get_system(module)
    try:
        return cls(cls.Config.model_validate(data.attrs["params"]))
    except ValidationError as exc:
        raise ArtefactError(
            f"{data.path}: its stored params no longer validate ({exc.error_count()} errors); "
            f"rerun {koop_command('simulate', '--system', entry)}"
        ) from None


def trajectory_attrs(
    attrs: dict[str, Any], per_sample: Any, per_trajectory: Any
) -> dict[str, Any]:
    """``attrs`` of a trajectory set plus the names of its per-sample and per-trajectory
    arrays (what ``read_trajectories`` loads)."""
    return {**attrs, "per_sample": sorted(per_sample), "per_trajectory": sorted(per_trajectory)}


def write_trajectories(path: Path, train: Split, val: Split, attrs: dict[str, Any]) -> None:
    """Write a trajectory set held in memory (``koop simulate`` streams instead).

    ``x`` and ``t`` must be finite; per-sample and per-trajectory arrays may hold NaN (the
    insertion depth of a drop without a two-point contact).
    """
    if (train.u is None) != (val.u is None):
        raise ValueError("train and val must both record inputs u, or neither")
    if train.u is not None and "input_names" not in attrs:
        raise ValueError("a trajectory set with inputs u needs attrs input_names (and "
                         "input_units)")
    with open_writer(path, "trajectories") as writer:
        for name, split in (("train", train), ("val", val)):
            writer.put_tree({"t": split.t, "x": split.x}, prefix=f"{name}/")
            if split.u is not None:
                writer.put(f"{name}/u", split.u)
            writer.put_tree({**split.per_sample, **split.per_trajectory}, prefix=f"{name}/",
                            finite=False)
        writer.attrs.update(trajectory_attrs(attrs, train.per_sample, train.per_trajectory))


def read_trajectories(path: Path, entry: str, lazy: bool = False) -> TrajectorySet:
    """The trajectory set at ``path``, checked to be of study entry ``entry``.

    ``lazy``: ``x`` and the per-sample arrays stay on disk (:class:`LazySplit`, digests
    checked one chunk at a time), so memory is of one chunk, not of the data.
    """
    made_by = koop_command("simulate", "--system", entry)
    art = open_group(path, "trajectories", made_by)
    if art.attr("entry", str) != entry:
        raise art.corrupt(f"holds study entry {art.attr('entry')!r}, not {entry!r}")
    art.attr("system", str)
    n_state = len(art.attr("state_names", list))
    art.attr("state_units", list)
    art.attr("dt", (int, float))
    art.attr("params", dict)
    art.attr("fingerprint", str)
    n_input = len(art.attr("input_names", list)) if "input_names" in art.attrs else 0
    splits: dict[str, Split | LazySplit] = {}
    for name in ("train", "val"):
        t = art.array(f"{name}/t", ndim=1, dtype_kind="f", finite=True)
        if lazy:
            x = art.verified(f"{name}/x", finite=True)
            if x.ndim != 3 or x.dtype.kind != "f":
                raise art.corrupt(f"{name}/x is {x.dtype}{list(x.shape)}, not 3-D float")
            per_sample = {k: art.verified(f"{name}/{k}") for k in art.attr("per_sample", list)}
            for key, value in per_sample.items():
                if value.ndim != 2:
                    raise art.corrupt(f"array {name}/{key!r} has {value.ndim} dims, expected 2")
        else:
            x = art.array(f"{name}/x", ndim=3, dtype_kind="f", finite=True)
            per_sample = {
                k: art.array(f"{name}/{k}", ndim=2) for k in art.attr("per_sample", list)
            }
        if x.shape[1] != t.shape[0] or x.shape[2] != n_state:
            raise art.corrupt(f"{name}/x has shape {x.shape}, t has {t.shape[0]} steps")
        u = None
        if n_input:
            u = (art.verified(f"{name}/u", finite=True) if lazy
                 else art.array(f"{name}/u", ndim=3, dtype_kind="f", finite=True))
            if tuple(u.shape) != (x.shape[0], x.shape[1] - 1, n_input):
                raise art.corrupt(f"{name}/u has shape {tuple(u.shape)}, expected "
                                  f"({x.shape[0]}, {x.shape[1] - 1}, {n_input})")
        per_traj = {
            k: art.array(f"{name}/{k}", ndim=1) for k in art.attr("per_trajectory", list)
        }
        for key, value in {**per_sample, **per_traj}.items():
            if tuple(value.shape) != tuple(x.shape[: value.ndim]):
                raise art.corrupt(f"{name}/{key} has shape {value.shape}, x has {x.shape}")
        splits[name] = (LazySplit if lazy else Split)(t, x, per_sample, per_traj, u)
    return TrajectorySet(path, splits["train"], splits["val"], art.attrs,
                         _content_fingerprint(art))


# --- members: RBF sets and fitted models, one per replicate --------------------------


def _member_tree(items: list[Any]) -> dict[str, Any]:
    return {f"member{i}": item.to_arrays() for i, item in enumerate(items)}


def write_rbf(path: Path, members: list[RbfLift], attrs: dict[str, Any]) -> None:
    """An RBF set: one fitted :class:`RbfLift` per replicate."""
    described = {"members": [m.describe() for m in members]}
    write_group(path, "rbf", _member_tree(members), {**attrs, **described})


@dataclass(frozen=True)
class RbfSet:
    path: Path
    members: list[RbfLift]
    attrs: dict[str, Any]

    @property
    def fingerprint(self) -> str:
        return str(self.attrs["fingerprint"])


def _members(art: Artefact) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    described = art.attr("members", list)
    if not described:
        raise art.corrupt("holds no members")
    out = []
    for i, attrs in enumerate(described):
        if not isinstance(attrs, dict):
            raise art.corrupt(f"member {i} has no description")
        out.append((art.tree(f"member{i}", finite=True), attrs))
    return out


def read_rbf(path: Path, entry: str, model: str) -> RbfSet:
    art = open_group(path, "rbf", koop_command("cluster-rbf", "--system", entry, "--model", model))
    art.attr("fingerprint", str)
    art.attr("inputs", dict)
    for key, want in (("entry", entry), ("model", model)):
        if art.attr(key, str) != want:
            raise art.corrupt(f"holds {key} {art.attr(key)!r}, not {want!r}")
    members = []
    for arrays, attrs in _members(art):
        try:
            lift = lift_from_arrays(arrays, attrs)
        except (KeyError, ValueError, TypeError) as exc:
            raise art.corrupt(f"cannot be rebuilt as RBFs ({exc})") from None
        if not isinstance(lift, RbfLift):
            raise art.corrupt(f"holds a {attrs.get('kind')!r} lift, not RBFs")
        members.append(lift)
    return RbfSet(path, members, art.attrs)


def write_model(path: Path, members: list[FittedModel], attrs: dict[str, Any]) -> None:
    described = {"members": [{"kind": m.kind, **m.attrs()} for m in members]}
    write_group(path, "model", _member_tree(members), {**attrs, **described})


@dataclass(frozen=True)
class LoadedModel:
    path: Path
    members: list[FittedModel]
    attrs: dict[str, Any]


def read_model(path: Path, entry: str, name: str) -> LoadedModel:
    art = open_group(path, "model", koop_command("train", "--system", entry, "--model", name))
    for key, want in (("entry", entry), ("model", name)):
        if art.attr(key, str) != want:
            raise art.corrupt(f"holds {key} {art.attr(key)!r}, not {want!r}")
    for key, kind in (("inputs", dict), ("stride", int), ("dt_model", (int, float)),
                      ("fingerprint", str)):
        art.attr(key, kind)
    if "trajectories" not in art.attrs["inputs"]:
        raise art.corrupt("attribute 'inputs' does not name its trajectories")
    members = []
    for arrays, attrs in _members(art):
        cls = FITTED.get(str(attrs.get("kind")))
        if cls is None:
            raise art.corrupt(f"holds an unknown model kind {attrs.get('kind')!r}")
        try:
            members.append(cls.from_arrays(arrays, attrs))
        except (KeyError, ValueError, TypeError) as exc:
            raise art.corrupt(f"cannot be rebuilt as a {name!r} model ({exc})") from None
    return LoadedModel(path, members, art.attrs)


# --- evaluation ----------------------------------------------------------------------


def write_eval(path: Path, tree: dict[str, Any], attrs: dict[str, Any]) -> None:
    """Per model: ``x_pred`` (n_val, n_steps, n_state) of the first member, per-drop errors
    ``err_<name>`` (n_members, n_val) and the eigenvalues of the first member's ``K``."""
    write_group(path, "eval", tree, attrs, finite=False)


@dataclass(frozen=True)
class EvalSet:
    path: Path
    t: np.ndarray
    eval_end: np.ndarray
    models: dict[str, dict[str, np.ndarray]]
    attrs: dict[str, Any]


def read_eval(path: Path, entry: str) -> EvalSet:
    art = open_group(path, "eval", koop_command("evaluate", "--system", entry))
    art.attr("inputs", dict)
    if art.attr("entry", str) != entry:
        raise art.corrupt(f"holds study entry {art.attr('entry')!r}, not {entry!r}")
    models = {name: art.tree(name) for name in art.attr("models", list)}
    t = art.array("t", ndim=1, dtype_kind="f")
    end = art.array("eval_end", ndim=1, dtype_kind="iu")
    return EvalSet(path, t, end, models, art.attrs)
