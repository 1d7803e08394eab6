"""The fitted models and the trajectories in your own code: ``koopcli.load_model(path)``,
``koopcli.load_trajectories(entry, split)``.

A trained model artefact (``data/<entry>/models/<model>.zarr``) holds one fitted member per
training seed. :func:`load_model` reads one member back as a :class:`Model`::

    import koopcli
    model = koopcli.load_model("data/peg/models/rbf.zarr")   # member 0
    z = model.lift(x)                  # observables (..., n_lift) of states (..., n_state)
    model.K, model.B, model.C          # z+ = K z (+ B u), x = C z
    x_pred = model.rollout(x0, 100)    # (n_traj, 101, n_state) from initial states x0
    ahead = model.predict(x_now, 10)   # steps 1..10 from a measured state, as an MPC uses it

The trajectories are stored at the output interval ``simulate.<entry>.dt`` and a model steps
``stride`` of them (0.1 ms and 0.5 ms on the peg): :func:`load_trajectories` gives ``x`` and
``u`` on the model's step, so they line up with ``rollout``::

    data = koopcli.load_trajectories("peg", "val", model=model)   # or stride=5
    x_pred = model.rollout(data.x[:, 0], data.x.shape[1] - 1, data.u)
    err = x_pred - data.x                          # (n_traj, n_steps, n_state), on dt

Shapes follow the study's convention: states ``(n_traj, n_state)`` (a single state
``(n_state,)`` gives results without the leading axis), inputs ``(n_traj, n_steps,
n_input)`` with ``u[:, t]`` acting from step ``t`` to ``t + 1``; one step is ``dt`` seconds
(the output interval times the stride the model was trained on). ``koop export`` writes the
same arrays to NPZ or JSON for code that runs without koop (README, "Your own system").
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from koopcli.errors import ArtefactError
from koopcli.models import FittedModel, LinearKoopman
from koopcli.observables import Lift


@dataclass(frozen=True)
class Model:
    """One fitted member of a trained model artefact, with the names of what it predicts.

    ``fitted`` is the model itself (a :class:`~koopcli.models.LinearKoopman`, a bilinear
    one, or a yardstick such as ``knn``); ``dt`` the model step, s; ``state_names`` and
    ``state_units`` (and the input ones) come from the trajectory set it was trained on when
    that is found beside it, else they are empty.
    """

    fitted: FittedModel
    path: Path
    entry: str
    name: str
    member: int
    n_members: int
    dt: float
    fingerprint: str
    state_names: tuple[str, ...] = ()
    state_units: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()
    input_units: tuple[str, ...] = ()

    @property
    def kind(self) -> str:
        """``linear``, ``bilinear`` or a yardstick's kind (``knn``, ...)."""
        return self.fitted.kind

    @property
    def is_koopman(self) -> bool:
        """A lifted linear (or bilinear) model: it has ``lift``, ``K``, ``C``."""
        return isinstance(self.fitted, LinearKoopman)

    @property
    def n_state(self) -> int:
        return self.fitted.n_state

    @property
    def n_input(self) -> int:
        return self.fitted.n_input

    @property
    def n_lift(self) -> int | None:
        return self.fitted.n_lift

    def _koopman(self, what: str) -> LinearKoopman:
        if not isinstance(self.fitted, LinearKoopman):
            raise TypeError(f"{self.path}: {self.name!r} is a {self.kind!r} model, not a lifted "
                            f"linear one, so it has no {what}; use rollout/predict")
        return self.fitted

    @property
    def lift_map(self) -> Lift:
        """The fitted lift object (its ``transform`` is :meth:`lift`)."""
        return self._koopman("lift").lift

    def lift(self, x: np.ndarray) -> np.ndarray:
        """Observables ``z`` (..., n_lift) of states ``x`` (..., n_state)."""
        return self._koopman("lift").lift.transform(np.asarray(x, dtype=np.float64))

    @property
    def K(self) -> np.ndarray:
        """(n_lift, n_lift): ``z_{t+1} = K z_t + ...``."""
        return self._koopman("K").K

    @property
    def B(self) -> np.ndarray | None:
        """(n_lift, n_input), ``None`` for a model without inputs."""
        return self._koopman("B").B

    @property
    def C(self) -> np.ndarray:
        """(n_state, n_lift): ``x_t = C z_t``."""
        return self._koopman("C").C

    @property
    def N(self) -> np.ndarray | None:
        """(n_input, n_lift, n_lift) of a bilinear model (``+ sum_i u_i N_i z_t``), else
        ``None``."""
        value = self._koopman("N").to_arrays().get("N")
        return None if value is None else np.asarray(value, dtype=np.float64)

    def arrays(self) -> dict[str, np.ndarray]:
        """Every operator array of a Koopman model by name (``K``, ``C``, ``B``, ``N``)."""
        tree = self._koopman("operator arrays").to_arrays()
        return {k: np.asarray(v, dtype=np.float64) for k, v in tree.items() if k != "lift"}

    def rollout(self, x0: np.ndarray, n_steps: int, u: np.ndarray | None = None
                ) -> np.ndarray:
        """States from ``x0`` (n_traj, n_state) over ``n_steps`` steps, the initial one
        included: (n_traj, n_steps + 1, n_state); ``u`` (n_traj, >= n_steps, n_input) for a
        model with inputs. A single state (n_state,) gives (n_steps + 1, n_state)."""
        x0 = np.asarray(x0, dtype=np.float64)
        single = x0.ndim == 1
        x0 = np.atleast_2d(x0)
        if x0.ndim != 2 or x0.shape[1] != self.n_state:
            raise ValueError(f"x0 has shape {x0.shape}; need (n_traj, {self.n_state})")
        if n_steps < 0:
            raise ValueError(f"n_steps={n_steps} must be >= 0")
        if u is not None:
            u = np.asarray(u, dtype=np.float64)
            if single and u.ndim == 2:
                u = u[None]
        out = self.fitted.rollout(x0, int(n_steps), u)
        return out[0] if single else out

    def predict(self, x: np.ndarray, n_steps: int, u: np.ndarray | None = None
                ) -> np.ndarray:
        """The next ``n_steps`` states from a measured state ``x`` (lifted afresh, as an MPC
        uses the model): (n_traj, n_steps, n_state), or (n_steps, n_state) for one state."""
        pred = self.rollout(x, n_steps, u)
        return pred[1:] if pred.ndim == 2 else pred[:, 1:]


def _names(attrs: dict[str, Any], key: str) -> tuple[str, ...]:
    value = attrs.get(key)
    return tuple(str(v) for v in value) if isinstance(value, list) else ()


def _trajectory_names(path: Path | None) -> dict[str, Any]:
    """State and input names of the trajectory set at ``path`` (attributes only)."""
    if path is None or not path.exists():
        return {}
    from koopcli.io.store import open_group

    art = open_group(path, "trajectories", "`koop simulate`")
    return {key: _names(art.attrs, key)
            for key in ("state_names", "state_units", "input_names", "input_units")}


def load_model(path: str | Path, member: int = 0, trajectories: str | Path | None = None
               ) -> Model:
    """Read member ``member`` of the trained model artefact at ``path``.

    ``trajectories``: the trajectory set it was trained on, for the state names (default:
    ``trajectories.zarr`` two folders up, where the pipeline puts it). Raises
    :class:`~koopcli.errors.ArtefactError` for a missing, damaged or foreign artefact or a
    member it does not hold.
    """
    from koopcli.io.artefacts import read_model
    from koopcli.io.store import open_group

    path = Path(path)
    made_by = "`koop train --system <entry> --model <model>`"
    art = open_group(path, "model", made_by)
    entry, name = art.attr("entry", str), art.attr("model", str)
    loaded = read_model(path, entry, name)
    if not 0 <= member < len(loaded.members):
        raise ArtefactError(f"{path}: member {member} does not exist; it holds "
                            f"{len(loaded.members)} (0..{len(loaded.members) - 1})")
    source = Path(trajectories) if trajectories is not None else (
        path.parent.parent / "trajectories.zarr")
    names = _trajectory_names(source)
    n_state = loaded.members[member].n_state
    if names and len(names["state_names"]) != n_state:
        raise ArtefactError(f"{source}: names {len(names['state_names'])} states but "
                            f"{path} predicts {n_state}; give the trajectories it was "
                            "trained on")
    return Model(
        fitted=loaded.members[member],
        path=path,
        entry=entry,
        name=name,
        member=member,
        n_members=len(loaded.members),
        dt=float(loaded.attrs["dt_model"]),
        fingerprint=str(loaded.attrs["fingerprint"]),
        **names,
    )


@dataclass(frozen=True)
class Trajectories:
    """One split of a study entry's trajectory set on a model's step.

    ``x`` (n_traj, n_steps, n_state) in ``state_units``; ``u`` (n_traj, n_steps - 1,
    n_input) in ``input_units``, ``u[:, t]`` acting from step ``t`` to ``t + 1`` (``None``
    when the set records no input); ``t`` (n_steps,) s from 0; ``dt`` the step, s
    (``stride`` output intervals of ``data_dt``); ``length`` (n_traj,) the samples of each
    trajectory inside its task window (the study scores a drop up to there);
    ``per_trajectory`` the per-drop arrays (``task_end``, ``eval_end``: sample indices on
    this step).
    """

    entry: str
    split: str
    path: Path
    x: np.ndarray
    u: np.ndarray | None
    t: np.ndarray
    dt: float
    data_dt: float
    stride: int
    length: np.ndarray
    per_trajectory: dict[str, np.ndarray]
    state_names: tuple[str, ...]
    state_units: tuple[str, ...]
    input_names: tuple[str, ...] = ()
    input_units: tuple[str, ...] = ()


def _stride_of(dt_model: float, data_dt: float, what: str) -> int:
    ratio = dt_model / data_dt
    stride = int(round(ratio))
    if stride < 1 or abs(ratio - stride) > 1e-9 * max(ratio, 1.0):
        raise ArtefactError(f"{what} steps {dt_model} s, not a whole number of the "
                            f"trajectories' {data_dt} s samples")
    return stride


def _params_stride(params: str | Path, entry: str) -> int:
    from koopcli.errors import KoopError
    from koopcli.params import load_params

    if not Path(params).is_file():
        raise KoopError(f"{params}: params file not found; give stride= or model= to "
                        "load_trajectories (the model step is train.<entry>.stride)")
    return load_params(params, keys=(f"train.{entry}.stride",)).stride(entry)


def load_trajectories(entry: str, split: str = "val", *, model: Model | str | Path | None = None,
                      stride: int | None = None, data_dir: str | Path = "data",
                      params: str | Path = "params.yaml", path: str | Path | None = None
                      ) -> Trajectories:
    """Split ``split`` (``"train"`` or ``"val"``) of study entry ``entry`` on a model's step.

    The step is ``model``'s (a :class:`Model` or the path of a model artefact: its ``dt``
    over the trajectories' output interval), else ``stride`` output intervals, else the
    study's ``train.<entry>.stride`` from ``params``. ``path``: the trajectory set (default
    ``<data_dir>/<entry>/trajectories.zarr``). Raises
    :class:`~koopcli.errors.KoopError` for a missing or damaged set, a step that is not a
    whole number of samples, or inputs that change inside a step.
    """
    from koopcli.errors import KoopError
    from koopcli.io.artefacts import read_trajectories, trajectories_path

    if split not in ("train", "val"):
        raise KoopError(f"split: {split!r} is not a split; choose 'train' or 'val'")
    source = Path(path) if path is not None else trajectories_path(Path(data_dir), entry)
    data = read_trajectories(source, entry)
    data_dt = float(data.attrs["dt"])
    if isinstance(model, str | Path):
        model = load_model(model)
    steps = {}
    if model is not None:
        steps["model"] = _stride_of(model.dt, data_dt, f"{model.path}")
    if stride is not None:
        if int(stride) != stride or stride < 1:
            raise KoopError(f"stride={stride!r} must be an integer >= 1")
        steps["stride"] = int(stride)
    if len(set(steps.values())) > 1:
        raise KoopError(f"model= steps {steps['model']} samples but stride={stride}; give one")
    step = next(iter(steps.values())) if steps else _params_stride(params, entry)
    try:
        on_step = getattr(data, split).strided(step)
    except ValueError as exc:
        raise KoopError(f"{source}: {exc}") from None
    names = {k: _names(data.attrs, k)
             for k in ("state_names", "state_units", "input_names", "input_units")}
    return Trajectories(
        entry=entry, split=split, path=source, x=np.asarray(on_step.x),
        u=None if on_step.u is None else np.asarray(on_step.u),
        t=np.asarray(on_step.t), dt=data_dt * step, data_dt=data_dt,
        stride=step, length=on_step.length(), per_trajectory=dict(on_step.per_trajectory),
        **names,
    )


__all__ = ["Model", "Trajectories", "load_model", "load_trajectories"]
