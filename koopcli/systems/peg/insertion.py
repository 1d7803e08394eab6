"""The peg's insertion task (``control.<name>.task: peg``): guide the peg into the hole
through contact, in closed loop on the true simulator.

For a peg entry whose drops record inputs (``simulate.<entry>.excitation``): held-out
insertion tasks (starts across the chamfer and beyond it, the paper's tilts, some initial
velocity; :func:`~koopcli.systems.peg.insertion_rules.draw_starts`), the compliant PD's
training tasks from another seed stream, the passive drop, the grid-tuned PD
(:mod:`~koopcli.systems.peg.pd`), one Koopman MPC per model, and MPPI on the true simulator
(:mod:`~koopcli.systems.peg.mppi`, the ceiling) on the first ``ref_n_tasks`` tasks. Success
and the other outcomes: :class:`~koopcli.systems.peg.insertion_rules.InsertionRules`.

A new peg task family (other starts, rules or planner) is a subclass of
:class:`InsertionTask` in its own module with its own ``Config`` and one registry line.

Imported whenever params are validated: the plant, planners and plots are imported where
used.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from koopcli.control.cost import MPCSetup, MPCWeights
from koopcli.control.section import Item
from koopcli.control.task import Baseline, ControlTask, Streams, TaskSet, Tuning
from koopcli.errors import ParamsError
from koopcli.systems.peg.insertion_schema import OUTCOMES, InsertionResults


class InsertionConfig(BaseModel):
    """Peg insertion through contact: the start box, success rules, the shared MPC cost,
    Koopman MPC, the compliant PD baseline and the sampling MPC on the true simulator.

    Sized for about two minutes on 2 cores (see ``benchmarks/control.md``): 50 held-out
    tasks of 0.15 s, the reference planner on the first ``ref_n_tasks`` of them (all).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    task: Literal["peg"] = Field(description="the peg's insertion task")
    models: tuple[str, ...] = Field(
        ("rbf",), min_length=1,
        description="models of the entry that Koopman MPC plans with, one controller each "
        "(data/<entry>/models/<name>.zarr, member 0, with a B)")
    u_max: tuple[float, float] = Field(
        (0.3, 0.5), description="force bounds |Fx|, |Fy|, N; at most the excitation bounds "
        "the models learned from")
    # -- the cost, shared by Koopman MPC and the sampling reference ----------------------------
    horizon: int = Field(20, ge=1, le=500, description="Koopman MPC horizon, control "
                         "intervals (20 x 0.5 ms = 10 ms)")
    q: tuple[float, float, float, float, float, float] = Field(
        (1e6, 1e4, 1e3, 10.0, 10.0, 0.1),
        description="output weights on (x, y - y_ref, theta, xdot, ydot, thetadot) in SI "
        "units (1/m^2, 1/rad^2, s^2/m^2, s^2/rad^2): the lateral offset from the hole axis, "
        "the depth short of the insertion depth, the tilt and the rates")
    r_input: tuple[float, float] = Field((1.0, 1.0), description="weights on Fx^2, Fy^2, "
                                         "1/N^2")
    r_rate: tuple[float, float] = Field((0.1, 0.1), description="Koopman MPC weights on the "
                                        "force increments, 1/N^2")
    osqp_eps: float = Field(1e-4, gt=0, description="OSQP absolute and relative tolerance")
    osqp_max_iter: int = Field(200, ge=1, description="OSQP iteration cap per solve (a "
                               "capped solve is counted as not solved and still applied)")
    sqp_iterations: int = Field(1, ge=1, le=20, description="linearised QPs per step of a "
                                "bilinear model's MPC (<base>_bl), each about the last plan "
                                "(1: a real-time iteration from the shifted last plan)")
    # -- the tasks ------------------------------------------------------------------------------
    n_tasks: int = Field(50, ge=2, description="held-out insertion tasks")
    run_duration: float = Field(0.15, gt=0, description="time limit of a task, s")
    insert_depth: float = Field(8e-3, gt=0, description="success: the peg's lower bottom "
                                "corner this far below the level of C, centre between the "
                                "walls, m")
    wedge_window: float = Field(5e-3, gt=0, description="a run that ends on a two-point "
                                "contact having moved down less than simulate.<entry>."
                                "wedge_slide_max over this last stretch is wedged, s")
    start_offset: tuple[float, float] = Field(
        (0.0, 6.5e-3), description="|x| of the centre from the hole axis, stratified in "
        "[low, high], signs alternating, m (the chamfer spans 0.5-5.5 mm: beyond it an "
        "unguided drop lands on the top surface)")
    start_height: tuple[float, float] = Field(
        (4e-3, 15e-3), description="lower bottom corner above the top surface, m")
    tilt_max_deg: float = Field(3.0, ge=0, lt=20, description="start tilt uniform in "
                                "+-this, deg (the paper's)")
    start_xdot: tuple[float, float] = Field((-0.05, 0.05), description="start xdot, m/s")
    start_ydot: tuple[float, float] = Field((-0.2, 0.0), description="start ydot, m/s")
    # -- the compliant PD, tuned on training tasks ----------------------------------------------
    pd_n_tasks: int = Field(16, ge=1, description="training tasks the PD is tuned on "
                            "(another seed stream than the held-out tasks)")
    pd_kp: tuple[float, ...] = Field((30.0, 60.0, 120.0, 240.0), min_length=1,
                                     description="lateral gains tried, N/m")
    pd_kd: tuple[float, ...] = Field((1.0, 3.0), min_length=1,
                                     description="lateral damping gains tried, N s/m")
    pd_k_theta: tuple[float, ...] = Field((0.0, 3.0), min_length=1,
                                          description="tilt gains tried, N/rad")
    pd_fy: tuple[float, ...] = Field((-0.5,), min_length=1,
                                     description="constant vertical forces tried, N (a "
                                     "first grid of 0, -0.25, -0.5 N picked the full push)")
    # -- the reference planner: MPPI on the true simulator --------------------------------------
    ref_n_tasks: int = Field(50, ge=1, description="held-out tasks (the first ones) the "
                             "reference planner runs on; every controller is also scored "
                             "on this subset (all 50 take about 50 s on 2 cores)")
    ref_horizon: int = Field(40, ge=1, description="MPPI horizon, control intervals "
                             "(twice Koopman MPC's: 20 steps with 32 rollouts failed two "
                             "more of the first 20 tasks)")
    ref_replan: int = Field(5, ge=1, description="MPPI replans every this many intervals "
                            "and holds each input block as long (must divide ref_horizon)")
    ref_samples: int = Field(64, ge=2, description="MPPI rollouts per replan")
    ref_sigma: float = Field(1.0, gt=0, description="MPPI sampling spread, x u_max (-)")
    ref_temperature: float = Field(0.01, gt=0, description="MPPI temperature, x the best "
                                   "rollout's cost (-); 0.1 with sigma 0.5 averaged the "
                                   "samples to almost no force (13/20 inserted, as passive)")
    ref_iterations: int = Field(1, ge=1, description="MPPI updates per replan")
    confidence: float = Field(0.95, gt=0, lt=1, description="two-sided level of the "
                              "intervals over tasks (-)")

    @model_validator(mode="after")
    def _check(self) -> InsertionConfig:
        self._check_ranges(("start_offset", "start_height", "start_xdot", "start_ydot"))
        if self.start_offset[0] < 0:
            raise ValueError(f"start_offset={self.start_offset} is a distance: low >= 0")
        if self.start_height[0] <= 0:
            raise ValueError(f"start_height={self.start_height} must start above 0 m")
        self._check_planners()
        return self

    def _check_ranges(self, names: Sequence[str]) -> None:
        """Each (low, high) field named has low <= high."""
        for name in names:
            low, high = getattr(self, name)
            if not low <= high:
                raise ValueError(f"{name}=({low}, {high}) must have low <= high")

    def _check_planners(self) -> None:
        """The model list and the reference planner's settings (every peg task's)."""
        if len(set(self.models)) != len(self.models):
            raise ValueError(f"models={list(self.models)} lists a model twice")
        if self.ref_horizon % self.ref_replan:
            raise ValueError(f"ref_replan={self.ref_replan} must divide "
                             f"ref_horizon={self.ref_horizon}")
        if self.ref_n_tasks > self.n_tasks:
            raise ValueError(f"ref_n_tasks={self.ref_n_tasks} exceeds n_tasks={self.n_tasks}")


def summary(tasks: Sequence[Mapping[str, Any]], confidence: float) -> dict[str, Any]:
    """Over runs: outcome counts, success and wedge rates with Wilson intervals, time to
    insertion (over the inserted) and peak contact force, violations, steps not solved."""
    from koopcli.stats import mean_interval, wilson_interval

    n = len(tasks)
    counts = {o: sum(t["outcome"] == o for t in tasks) for o in OUTCOMES}

    def rate(k: int) -> dict[str, Any]:
        low, high = wilson_interval(k, n, confidence)
        return {"n": k, "rate": k / n if n else float("nan"), "low": low, "high": high}

    tti = np.array([t["time_to_insert_s"] for t in tasks if t["time_to_insert_s"] is not None])
    force = np.array([t["peak_contact_force_n"] for t in tasks
                      if t["peak_contact_force_n"] is not None])
    return {
        "n_tasks": n,
        "outcomes": counts,
        "success": rate(counts["inserted"]),
        "wedged": rate(counts["wedged"]),
        "time_to_insert_s": {"median": float(np.median(tti)) if tti.size else None,
                             **(mean_interval(tti, confidence) if tti.size > 1 else {})},
        "peak_contact_force_n": {"median": float(np.median(force)) if force.size else None,
                                 "max": float(force.max()) if force.size else None,
                                 **(mean_interval(force, confidence)
                                    if force.size > 1 else {})},
        "violations": int(sum(t["violations"] for t in tasks)),
        "steps_not_solved": int(sum(t["steps_not_solved"] for t in tasks)),
    }


class InsertionTask(ControlTask):
    """Insert the peg within a time limit; see the module docstring."""

    name: ClassVar[str] = "peg"
    system: ClassVar[str] = "peg"
    Config: ClassVar[type[BaseModel]] = InsertionConfig
    Results: ClassVar[type[BaseModel]] = InsertionResults
    order: ClassVar[tuple[str, ...]] = ("passive", "feedback", "model", "ceiling")
    tuning_stream: ClassVar[str] = "pd-tasks"
    passive_label: ClassVar[str | None] = "No force (passive drop)"
    run_keys: ClassVar[tuple[str, ...]] = ("states", "task", "steps", "outcome")

    cfg: InsertionConfig

    @classmethod
    def check(cls, cfg: Any, system: Any, entry: str) -> None:
        exc = system.config.excitation
        if exc is None:
            return
        for i, name in enumerate(system.input_names):
            if cfg.u_max[i] > exc.u_max[i] * (1 + 1e-12):
                raise ParamsError(f"control.{entry}.u_max: |{name}| <= {cfg.u_max[i]} N "
                                  f"exceeds the excitation bound {exc.u_max[i]} N the models "
                                  "learned from (the entry's simulate.<entry>.excitation."
                                  "u_max)")

    def __init__(self, cfg: Any, system: Any, *, dt: float, entry: str, streams: Streams,
                 stride: int = 1) -> None:
        from koopcli.systems.peg.plant import PegPlant

        super().__init__(cfg, system, dt=dt, entry=entry, streams=streams, stride=stride)
        sim, geo = system.config, system.geometry
        self.geometry = geo
        self.u_max = np.asarray(cfg.u_max, float)
        """(|Fx|, |Fy|) bounds, N."""
        atol = np.array([sim.atol] * 3 + [sim.velocity_atol] * 3)
        # one output sample of the simulation per stride step: the peak contact force is
        # read at the simulation's own rate
        self.plant = PegPlant(geo.as_array(), system.physics.as_array(geo), sim.peg_mass,
                              sim.gravity, sim.rtol, atol, self.dt, stride)
        self.rules = self._rules(geo, max(1, int(round(cfg.wedge_window / self.dt))),
                                 sim.wedge_slide_max)
        self._gains: Any = None

    def _rules(self, geometry: Any, wedge_window: int, slide_max: float) -> Any:
        """The success and outcome rules (``wedge_window`` control steps, ``slide_max`` m);
        a task with another success rule overrides this."""
        from koopcli.systems.peg.insertion_rules import InsertionRules

        return InsertionRules(geometry, self.cfg.insert_depth, wedge_window, slide_max)

    # -- tasks ------------------------------------------------------------------------

    def _draw(self, n: int, stream: str) -> np.ndarray:
        from koopcli.systems.peg.insertion_rules import draw_starts

        cfg = self.cfg
        try:
            return draw_starts(self.geometry, n, self.streams.rng(stream),
                               offset=cfg.start_offset, height=cfg.start_height,
                               tilt_max=math.radians(cfg.tilt_max_deg), xdot=cfg.start_xdot,
                               ydot=cfg.start_ydot)
        except ValueError as exc:
            raise ParamsError(f"control.{self.entry}.start_height: {exc}") from None

    def _tasks(self, starts: np.ndarray, subsets: dict[str, np.ndarray]) -> TaskSet:
        n = starts.shape[0]
        return TaskSet(starts, np.tile(self.rules.reference(), (n, 1)),
                       [{"start": s.tolist()} for s in starts], subsets)

    def held_out(self) -> TaskSet:
        n = self.cfg.n_tasks
        return self._tasks(self._draw(n, "tasks"),
                           {"all": np.ones(n, bool), "ref": np.arange(n) < self.cfg.ref_n_tasks})

    def tuning(self) -> TaskSet:
        n = self.cfg.pd_n_tasks
        return self._tasks(self._draw(n, self.tuning_stream), {"all": np.ones(n, bool)})

    # -- the controllers --------------------------------------------------------------

    def mpc(self) -> MPCSetup:
        cfg = self.cfg
        weights = MPCWeights(np.diag(cfg.q), np.diag(cfg.r_input), np.diag(cfg.r_rate))
        return MPCSetup(weights, cfg.horizon, self.u_max, cfg.osqp_eps, cfg.osqp_max_iter,
                        cfg.sqp_iterations)

    def tuning_note(self) -> str:
        cfg = self.cfg
        n_grid = len(cfg.pd_kp) * len(cfg.pd_kd) * len(cfg.pd_k_theta) * len(cfg.pd_fy)
        return f"the PD on {cfg.pd_n_tasks} training tasks ({n_grid} gains)"

    def tune(self, tasks: TaskSet) -> Tuning:
        """The PD's grid, every gain on every training task stepped on the plant together."""
        from koopcli.systems.peg.pd import tune_pd

        cfg = self.cfg
        gains, record = tune_pd(self.plant, self.rules, tasks.starts, self.n_steps, self.dt,
                                self.u_max, cfg.pd_kp, cfg.pd_kd, cfg.pd_k_theta, cfg.pd_fy)
        self._gains = gains
        return Tuning("pd", {"kp": gains.kp, "kd": gains.kd, "k_theta": gains.k_theta,
                             "fy": gains.fy, **record})

    def feedback(self) -> Baseline | None:
        if self._gains is None:
            return None
        from koopcli.systems.peg.pd import CompliantPD

        gains, u_max = self._gains, self.u_max
        return Baseline("pd", "Compliant PD (grid-tuned)", lambda: CompliantPD(gains, u_max))

    def ceiling(self) -> Baseline:
        cfg, u_max = self.cfg, self.u_max
        seed = self.streams.int_seed("mppi")

        def make() -> Any:
            from koopcli.systems.peg.mppi import PegMPPI

            return PegMPPI(self.plant, cfg.ref_horizon, cfg.ref_replan, cfg.ref_samples,
                           np.asarray(cfg.q), np.asarray(cfg.r_input), u_max,
                           cfg.ref_sigma * u_max, cfg.ref_temperature, cfg.ref_iterations, seed)

        return Baseline("mppi", "MPPI (true simulator)", make,
                        tasks=np.arange(cfg.ref_n_tasks))

    # -- the closed loop and its scores -----------------------------------------------

    def run(self, controller: Any, tasks: TaskSet, idx: np.ndarray) -> list[Any]:
        """All tasks in lock step for a controller that keeps no state between calls, else
        one task at a time."""
        from koopcli.systems.peg.closed_loop import run_lockstep

        if getattr(controller, "stateless", False):
            return run_lockstep(self.plant, [controller] * idx.size, tasks.starts[idx],
                                self.rules, self.n_steps)
        return [run_lockstep(self.plant, [controller], tasks.starts[i:i + 1], self.rules,
                             self.n_steps)[0] for i in idx]

    def score(self, run: Any, task: int) -> dict[str, Any]:
        from koopcli.systems.peg.closed_loop import run_metrics

        return run_metrics(run, self.dt, self.u_max) | {"task": int(task)}

    def summarise(self, records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
        return summary(records, self.cfg.confidence)

    def arrays(self, runs: Sequence[Any], tasks: TaskSet, idx: np.ndarray
               ) -> dict[str, np.ndarray]:
        return {"states": np.stack([r.x for r in runs]), "inputs": np.stack([r.u for r in runs]),
                "contact_force": np.stack([r.force for r in runs]),
                "starts": tasks.starts[idx], "task": idx.astype(np.int64),
                "steps": np.array([r.n_run for r in runs], np.int64),
                "outcome": np.array([OUTCOMES.index(r.outcome) for r in runs], np.int8)}

    def artefact_attrs(self) -> dict[str, Any]:
        return {"u_max": self.u_max.tolist(), "dt": self.dt, "outcomes": list(OUTCOMES)}

    def metrics_extra(self) -> dict[str, Any]:
        return {"u_max": self.u_max.tolist(), "reference": self.rules.reference().tolist(),
                "geometry": self.geometry.to_attrs(),
                "ref_tasks": np.arange(self.cfg.ref_n_tasks).tolist()}

    # -- the report -------------------------------------------------------------------

    @classmethod
    def section(cls, results: Any, runs: Mapping[str, Mapping[str, np.ndarray]],
                times: Mapping[str, Mapping[str, Any]]) -> list[Item]:
        from koopcli.systems.peg.insertion_report import section

        return section(results, runs, times)

    @classmethod
    def contrast(cls, results: Any, runs: Mapping[str, Mapping[str, np.ndarray]],
                 better: str, worse: str, tasks: Sequence[int]) -> list[Item]:
        from koopcli.systems.peg.insertion_report import contrast

        return contrast(results, runs, better, worse, tasks)
