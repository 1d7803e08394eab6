"""MuJoCo scenes as a system: an MJCF file, the state it is read as, its actuators as inputs.

``simulate.<entry>`` (:class:`MujocoConfig`) names the scene (default: the paper's peg and
chamfer, ``peg_chamfer.xml`` beside this module), which ``qpos``/``qvel`` components form the
state ``x = [qpos[state_qpos], qvel[state_qvel]]`` and its initial box, the pose (the
headline error), the actuators driven by the excitation, the output interval ``dt`` (a
whole number of the scene's ``timestep``). Every other ``qpos``/``qvel`` starts at the
scene's ``qpos0`` and rest. Each drop is stepped on its own from its own seeded initial
state (MuJoCo is deterministic on one machine), so chunks of drops and the Dask path give
the same bytes as one batch. ``contact`` (per sample) marks samples with an active contact.

MuJoCo is an optional dependency (``pip install -e '.[mujoco]'``), imported only to
simulate.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from pydantic import Field, model_validator

from koopcli.errors import SimulationError
from koopcli.systems.base import (
    ProgressCallback,
    ReportedState,
    SimulationConfig,
    SimulationResult,
    System,
)

SCENE = Path(__file__).with_name("peg_chamfer.xml")
"""The shipped scene: the peg (20 x 60 mm, 0.1 kg) over the 50-degree chamfered hole."""

PEG_NAMES = ("x", "z", "theta", "xdot", "zdot", "thetadot")
PEG_UNITS = ("m", "m", "rad", "m/s", "m/s", "rad/s")


class MujocoConfig(SimulationConfig):
    """A MuJoCo scene and how its drops are drawn and sampled (defaults: the peg scene)."""

    mjcf: str | None = Field(
        None, description="MJCF file of the scene, relative to the folder koop runs in; null: "
        "the shipped peg and chamfer (koopcli/systems/mujoco/peg_chamfer.xml)")
    state_qpos: tuple[int, ...] = Field((0, 1, 2), description="qpos indices in the state")
    state_qvel: tuple[int, ...] = Field((0, 1, 2), description="qvel indices in the state "
                                        "(after the qpos ones)")
    state_names: tuple[str, ...] = Field(PEG_NAMES, description="name of each state")
    state_units: tuple[str, ...] = Field(PEG_UNITS, description="unit of each state")
    pose: tuple[str, ...] = Field(("x", "z", "theta"),
                                  description="states whose error is the headline")
    qpos_low: tuple[float, ...] = Field((-0.004, 0.032, -0.05),
                                        description="initial box of state_qpos, low end")
    qpos_high: tuple[float, ...] = Field((0.004, 0.05, 0.05),
                                         description="initial box of state_qpos, high end")
    qvel_low: tuple[float, ...] = Field((0.0, 0.0, 0.0),
                                        description="initial box of state_qvel, low end")
    qvel_high: tuple[float, ...] = Field((0.0, 0.0, 0.0),
                                         description="initial box of state_qvel, high end")
    actuators: tuple[int | str, ...] = Field(
        ("fx",), description="actuators driven by the excitation, in the order of u (their "
        "ctrl units), each by its name, by the name of the joint it drives (for scenes whose "
        "actuators have no names), or by its index in the scene; ignored without an "
        "excitation")
    timestep: float | None = Field(
        None, gt=0, description="MuJoCo step, s; null: the scene's option timestep")
    duration: float = Field(0.3, gt=0, description="length of each drop, s")
    dt: float = Field(0.002, gt=0, description="output sample interval, s")
    n_train: int = Field(100, gt=0, description="training drops")
    n_val: int = Field(25, gt=0, description="validation drops")

    @property
    def input_names(self) -> tuple[str, ...]:
        """The inputs are the actuators the params name (``actuator<i>`` for an index)."""
        return tuple(a if isinstance(a, str) else f"actuator{a}" for a in self.actuators)

    @model_validator(mode="after")
    def _shapes(self) -> MujocoConfig:
        n = len(self.state_qpos) + len(self.state_qvel)
        if n == 0:
            raise ValueError("state_qpos and state_qvel name no state")
        if len(self.state_names) != n or len(self.state_units) != n:
            raise ValueError(f"state_names and state_units need {n} entries (state_qpos + "
                             f"state_qvel), got {len(self.state_names)} and "
                             f"{len(self.state_units)}")
        for low, high, idx, what in ((self.qpos_low, self.qpos_high, self.state_qpos, "qpos"),
                                     (self.qvel_low, self.qvel_high, self.state_qvel, "qvel")):
            if len(low) != len(idx) or len(high) != len(idx):
                raise ValueError(f"{what}_low and {what}_high need one bound per "
                                 f"state_{what} index ({len(idx)})")
            if any(hi < lo for lo, hi in zip(low, high, strict=True)):
                raise ValueError(f"{what}_high must be >= {what}_low")
        unknown = [p for p in self.pose if p not in self.state_names]
        if unknown:
            raise ValueError(f"pose: {unknown} are not states ({list(self.state_names)})")
        if self.excitation is not None and len(self.excitation.u_max) != len(self.actuators):
            raise ValueError(f"excitation.u_max has {len(self.excitation.u_max)} bound(s) for "
                             f"{len(self.actuators)} actuator(s) {list(self.actuators)}")
        return self

    def scene(self) -> Path:
        return SCENE if self.mjcf is None else Path(self.mjcf)


class MujocoScene(System):
    """A MuJoCo scene (default: the peg dropped on the 50-degree chamfer, in MJCF)."""

    name: ClassVar[str] = "mujoco"
    state_names: ClassVar[tuple[str, ...]] = PEG_NAMES
    state_units: ClassVar[tuple[str, ...]] = PEG_UNITS
    input_names: ClassVar[tuple[str, ...]] = ("fx",)
    input_units: ClassVar[tuple[str, ...]] = ("N",)
    Config: ClassVar[type[SimulationConfig]] = MujocoConfig
    config: MujocoConfig

    def __init__(self, config: MujocoConfig) -> None:  # type: ignore[override]
        # the names are the params' (the class ones are the shipped scene's)
        self.state_names = tuple(config.state_names)  # type: ignore[misc]
        self.state_units = tuple(config.state_units)  # type: ignore[misc]
        self.input_names = config.input_names  # type: ignore[misc]
        self.input_units = ("ctrl",) * len(config.actuators)  # type: ignore[misc]
        super().__init__(config)
        self._model: Any = None

    # --- the scene ----------------------------------------------------------------------

    def model(self) -> Any:
        """The compiled ``mujoco.MjModel`` (once per instance), checked against the params."""
        if self._model is not None:
            return self._model
        try:
            import mujoco
        except ImportError:
            raise SimulationError("the mujoco system needs MuJoCo: pip install -e "
                                  "'.[mujoco]'") from None
        cfg = self.config
        path = cfg.scene()
        if not path.is_file():
            raise SimulationError(f"{path}: MJCF file not found; give simulate.<entry>.mjcf")
        try:
            model = mujoco.MjModel.from_xml_path(str(path))
        except ValueError as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else "invalid"
            raise SimulationError(f"{path}: MuJoCo cannot load it ({first})") from None
        for idx, n, what in ((cfg.state_qpos, model.nq, "qpos"), (cfg.state_qvel, model.nv,
                                                                   "qvel")):
            bad = [i for i in idx if not 0 <= i < n]
            if bad:
                raise SimulationError(f"{path}: state_{what} {bad} out of range; the scene "
                                      f"has {n} {what} components")
        try:
            self._actuators = actuator_indices(model, cfg.actuators, path)
        except SimulationError:
            if cfg.excitation is not None:  # without inputs the actuators are not driven
                raise
            self._actuators = []
        if cfg.timestep is not None:
            model.opt.timestep = cfg.timestep
        ratio = cfg.dt / model.opt.timestep
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise SimulationError(f"simulate.<entry>.dt={cfg.dt} s is not a whole number of "
                                  f"MuJoCo steps of {model.opt.timestep} s; change dt or "
                                  "timestep")
        self._substeps = int(round(ratio))
        self._model = model
        return model

    # --- System -------------------------------------------------------------------------

    def sample_initial_states(self, n: int, rng: np.random.Generator) -> np.ndarray:
        cfg = self.config
        low = np.array([*cfg.qpos_low, *cfg.qvel_low], dtype=np.float64)
        high = np.array([*cfg.qpos_high, *cfg.qvel_high], dtype=np.float64)
        return low + (high - low) * rng.random((n, low.size))

    def reported_pose(self) -> tuple[ReportedState, ...]:
        names = self.config.pose or self.config.state_names
        return tuple(ReportedState(self.state_names.index(p),
                                   self.state_units[self.state_names.index(p)], 1.0)
                     for p in names)

    def attrs(self) -> dict[str, Any]:
        return {"mjcf": self.config.scene().name, "pose": list(self.config.pose)}

    def simulate(self, x0: np.ndarray, t: np.ndarray,
                 progress: ProgressCallback | None = None) -> SimulationResult:
        return self._run(x0, t, None, progress)

    def simulate_with_input(self, x0: np.ndarray, t: np.ndarray, u: np.ndarray,
                            progress: ProgressCallback | None = None) -> SimulationResult:
        u = np.asarray(u, dtype=np.float64)
        x0 = np.atleast_2d(x0)
        n_in = len(self.config.actuators)
        if u.shape != (x0.shape[0], np.asarray(t).size - 1, n_in):
            raise ValueError(f"u has shape {u.shape}; need ({x0.shape[0]}, "
                             f"{np.asarray(t).size - 1}, {n_in})")
        return self._run(x0, t, u, progress)

    def focus_mask(self, x: np.ndarray, per_sample: dict[str, np.ndarray]) -> np.ndarray:
        contact = per_sample.get("contact")
        return np.zeros(x.shape[:2], bool) if contact is None else np.asarray(contact, bool)

    def phase_masks(self, x: np.ndarray, per_sample: dict[str, np.ndarray]
                    ) -> dict[str, np.ndarray]:
        contact = self.focus_mask(x, per_sample)
        return {"free": ~contact, "contact": contact}

    def _run(self, x0: np.ndarray, t: np.ndarray, u: np.ndarray | None,
             progress: ProgressCallback | None) -> SimulationResult:
        import mujoco

        model = self.model()
        cfg = self.config
        t = np.asarray(t, dtype=np.float64)
        x0 = np.atleast_2d(np.asarray(x0, dtype=np.float64))
        if t.size > 1 and not np.allclose(np.diff(t), cfg.dt, rtol=1e-9, atol=0):
            raise ValueError(f"the output grid must be spaced by dt={cfg.dt} s")
        qp, qv = list(cfg.state_qpos), list(cfg.state_qvel)
        n_q = len(qp)
        x = np.empty((x0.shape[0], t.size, x0.shape[1]))
        contact = np.zeros((x0.shape[0], t.size), dtype=bool)
        data = mujoco.MjData(model)
        for i in range(x0.shape[0]):
            mujoco.mj_resetData(model, data)
            data.qpos[qp] = x0[i, :n_q]
            data.qvel[qv] = x0[i, n_q:]
            mujoco.mj_forward(model, data)
            x[i, 0] = x0[i]
            contact[i, 0] = data.ncon > 0
            for k in range(1, t.size):
                if u is not None:
                    data.ctrl[self._actuators] = u[i, k - 1]
                mujoco.mj_step(model, data, nstep=self._substeps)
                x[i, k, :n_q] = data.qpos[qp]
                x[i, k, n_q:] = data.qvel[qv]
                contact[i, k] = data.ncon > 0
            if not np.all(np.isfinite(x[i])):
                raise SimulationError(f"MuJoCo diverged from {x0[i].tolist()}; lower "
                                      "simulate.<entry>.timestep")
            if progress is not None:
                progress(1)
        return SimulationResult(t=t, x=x, per_sample={"contact": contact})


def actuators_of(model: Any) -> list[tuple[str | None, str | None]]:
    """``(actuator name, name of the joint it drives)`` of each actuator of a compiled
    ``mujoco.MjModel``, in index order (``None`` where a name is not set or the actuator
    drives no joint: a tendon, a site, a body)."""
    import mujoco

    out = []
    for i in range(model.nu):
        joint = None
        if int(model.actuator_trntype[i]) in (int(mujoco.mjtTrn.mjTRN_JOINT),
                                              int(mujoco.mjtTrn.mjTRN_JOINTINPARENT)):
            joint = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT,
                                      int(model.actuator_trnid[i, 0]))
        out.append((mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, i), joint))
    return out


def actuator_indices(model: Any, wanted: tuple[int | str, ...], path: Path) -> list[int]:
    """The ``ctrl`` index of each of ``wanted`` (an index, an actuator's name, or the name
    of the one joint an actuator drives); ``SimulationError`` listing the scene's actuators
    for one that is not there or is ambiguous."""
    found = actuators_of(model)
    listing = ", ".join(f"{i}: {name or '(no name)'}" + (f" on joint {joint}" if joint else "")
                        for i, (name, joint) in enumerate(found)) or "none"
    indices = []
    for want in wanted:
        if isinstance(want, int):
            if not 0 <= want < len(found):
                raise SimulationError(f"{path}: no actuator of index {want} (actuators: "
                                      f"{listing}); fix simulate.<entry>.actuators")
            indices.append(want)
            continue
        by_name = [i for i, (name, _) in enumerate(found) if name == want]
        by_joint = [i for i, (_, joint) in enumerate(found) if joint == want]
        match = by_name or by_joint
        if len(match) != 1:
            why = "several actuators drive joint" if len(by_joint) > 1 else "no actuator"
            raise SimulationError(f"{path}: {why} {want!r} (actuators: {listing}); name it by "
                                  "index, actuator name or the joint it drives in "
                                  "simulate.<entry>.actuators")
        indices.append(match[0])
    if len(set(indices)) != len(indices):
        raise SimulationError(f"{path}: simulate.<entry>.actuators {list(wanted)} names one "
                              f"actuator twice (actuators: {listing})")
    return indices


__all__ = ["SCENE", "MujocoConfig", "MujocoScene", "actuator_indices", "actuators_of"]
