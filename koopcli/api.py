"""The fitted models in your own code: ``koopcli.load_model(path)``.

A trained model artefact (``data/<entry>/models/<model>.zarr``) holds one fitted member per
training seed. :func:`load_model` reads one member back as a :class:`Model`::

    import koopcli
    model = koopcli.load_model("data/peg/models/rbf.zarr")   # member 0
    z = model.lift(x)                  # observables (..., n_lift) of states (..., n_state)
    model.K, model.B, model.C          # z+ = K z (+ B u), x = C z
    x_pred = model.rollout(x0, 100)    # (n_traj, 101, n_state) from initial states x0
    ahead = model.predict(x_now, 10)   # steps 1..10 from a measured state, as an MPC uses it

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


__all__ = ["Model", "load_model"]
