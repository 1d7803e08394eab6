"""The block's tracking task (``control.<entry>.task: block``, the default): move the block
to a target position through stick-slip and hold it, in closed loop on the true simulator.

For an entry of the block whose trajectories record inputs (``simulate.<entry>.excitation``):
held-out tasks (a start state, a target inside or outside the sticking band
``|r| <= F_brk / k``), PID training tasks from another seed stream, one Koopman MPC per model,
the grid-tuned PID and NMPC on the true model (:mod:`koopcli.systems.block.nmpc`, the
ceiling) with the same cost. Success: the final error within ``success_tol``.

The models are the study's own, trained on the entry's excitation; the control interval is
their model step. Defaults follow ``benchmarks/control.md`` (cost, horizon, OSQP tolerance,
PID grid, NMPC settings, task boxes), sized down so the whole stage runs in about two
minutes on 2 cores: 30 held-out tasks of 2 s instead of 10 of 2.5 s, 4 PID training tasks
of 2 s instead of 6 of 2.5 s.

Imported whenever params are validated: solvers and plots are imported where used.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from koopcli.control.cost import MPCSetup, MPCWeights
from koopcli.control.section import Item
from koopcli.control.task import Baseline, ControlTask, Streams, TaskSet, Tuning
from koopcli.errors import ParamsError
from koopcli.systems.block.tracking_schema import TrackingResults


class TrackingConfig(BaseModel):
    """Excitation data, EDMDc, Koopman MPC, the PID and NMPC baselines, and the tasks."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    task: Literal["block"] = Field("block", description="the block's tracking task")
    # -- the lifted models ---------------------------------------------------------------------
    models: tuple[str, ...] = Field(
        ("rbf",), min_length=1,
        description="models of the entry that Koopman MPC plans with, one controller each: "
        "data/<entry>/models/<name>.zarr (member 0), trained by the train stage on the "
        "entry's recorded inputs, so each has a B (EDMDc, or a deep model's learned B)")
    u_max: float = Field(2.0, gt=0, description="input bound |u| <= u_max * F_brk, as a "
                         "multiple of the breakaway force (-); at most the excitation bound "
                         "the models learned from")
    # -- the MPC cost (shared by Koopman MPC and NMPC) ---------------------------------------
    horizon: int = Field(30, ge=1, le=500, description="prediction horizon, control "
                         "intervals (30 x 0.01 s = 0.3 s)")
    q_position: float = Field(100.0, ge=0, description="weight on (x - r)^2, 1/m^2")
    q_velocity: float = Field(1.0, ge=0, description="weight on xdot^2, s^2/m^2")
    r_input: float = Field(1e-4, ge=0, description="weight on u^2, 1/N^2")
    r_rate: float = Field(1e-3, ge=0, description="weight on (u_k - u_{k-1})^2, 1/N^2")
    osqp_eps: float = Field(1e-4, gt=0, description="OSQP absolute and relative "
                            "tolerance (-)")
    osqp_max_iter: int = Field(4000, ge=1, description="OSQP iteration cap per solve")
    sqp_iterations: int = Field(1, ge=1, le=20, description="linearised QPs per step of a "
                                "bilinear model's MPC (<base>_bl), each about the last plan "
                                "(1: a real-time iteration from the shifted last plan)")
    # -- PID baseline ---------------------------------------------------------------------------
    pid_kp: tuple[float, ...] = Field((10, 20, 50, 100, 200, 400), min_length=1,
                                      description="proportional gains tried, N/m")
    pid_ki: tuple[float, ...] = Field((0, 10, 50, 200), min_length=1,
                                      description="integral gains tried, N/(m s)")
    pid_kd: tuple[float, ...] = Field((1, 3, 10, 30), min_length=1,
                                      description="derivative gains tried, N s/m")
    pid_n_tasks: int = Field(4, ge=1, description="training tasks the PID is tuned on "
                             "(another seed stream than the held-out tasks)")
    pid_final_weight: float = Field(2.0, ge=0, description="tuning score = RMS error + "
                                    "this x final error (-)")
    # -- NMPC on the true model -------------------------------------------------------------------
    nmpc_n_sub: int = Field(3, ge=1, description="RK4 sub-steps per control interval")
    nmpc_maxiter: int = Field(30, ge=1, description="L-BFGS-B iterations per step")
    nmpc_ftol: float = Field(1e-6, gt=0, description="L-BFGS-B relative cost tolerance (-)")
    nmpc_move_block: int = Field(1, ge=1, description="intervals each NMPC decision is "
                                 "held over (must divide horizon)")
    # -- held-out tasks ---------------------------------------------------------------------------
    n_tasks: int = Field(30, ge=2, description="held-out closed-loop tasks")
    n_inside: int = Field(15, ge=1, description="of them, targets inside the sticking band "
                          "|r| <= F_brk / k; the rest outside")
    run_duration: float = Field(2.0, gt=0, description="closed-loop run length, s")
    start_position: tuple[float, float] = Field(
        (-1.5, 1.5), description="start x drawn uniformly in [low, high], m")
    start_velocity: tuple[float, float] = Field(
        (-1.0, 1.0), description="start xdot drawn uniformly in [low, high], m/s")
    target_inside: float = Field(0.9, gt=0, le=1, description="inside targets drawn in "
                                 "+-this x band (-)")
    target_outside: tuple[float, float] = Field(
        (1.2, 1.85), description="outside targets: |r| drawn in [low, high] x band, signs "
        "alternating (-)")
    success_tol: float = Field(0.02, gt=0, description="success: final |x - r| <= this, m")
    settle_band: float = Field(0.02, gt=0, description="settle time: last entry into "
                               "|x - r| <= this, m")
    confidence: float = Field(0.95, gt=0, lt=1, description="two-sided level of the "
                              "intervals over tasks (-)")

    @model_validator(mode="after")
    def _check(self) -> TrackingConfig:
        for name in ("start_position", "start_velocity", "target_outside"):
            low, high = getattr(self, name)
            if not low <= high:
                raise ValueError(f"{name}=({low}, {high}) must have low <= high")
        if len(set(self.models)) != len(self.models):
            raise ValueError(f"models={list(self.models)} lists a model twice")
        if self.target_outside[0] <= 1:
            raise ValueError(f"target_outside={self.target_outside} must lie beyond the band "
                             "(low > 1)")
        if self.n_inside >= self.n_tasks:
            raise ValueError(f"n_inside={self.n_inside} must be below n_tasks={self.n_tasks} "
                             "(some targets must lie outside the band)")
        if self.horizon % self.nmpc_move_block:
            raise ValueError(f"nmpc_move_block={self.nmpc_move_block} must divide "
                             f"horizon={self.horizon}")
        return self


def draw_tasks(
    cfg: TrackingConfig, band: float, n: int, n_inside: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` tasks, the first ``n_inside`` with targets inside the band ``band`` (m): starts
    (n, 2) (m, m/s), targets (n,) m, inside (n,) bool."""
    inside = np.arange(n) < n_inside
    n_out = n - n_inside
    # Stratified draws (one per equal slice of the range, slices shuffled), so a few tasks
    # still cover the range: inside targets across the band, outside targets from just
    # beyond it to the far end, alternating in sign.
    def strata(k: int) -> np.ndarray:
        return rng.permutation((np.arange(k) + rng.uniform(size=k)) / max(k, 1))

    r_in = (2.0 * strata(n_inside) - 1.0) * cfg.target_inside * band
    low, high = cfg.target_outside
    sign = np.where(np.arange(n_out) % 2 == 0, 1.0, -1.0)
    r_out = (low + (high - low) * strata(n_out)) * band * sign
    targets = np.concatenate([r_in, r_out])
    starts = np.column_stack([rng.uniform(*cfg.start_position, n),
                              rng.uniform(*cfg.start_velocity, n)])
    return starts, targets, inside


def subset_summary(tasks: Sequence[Mapping[str, Any]], confidence: float) -> dict[str, Any]:
    """Over runs: mean RMS and final error with t intervals, median settle time (None when
    half or more never settle), total violations, success rate with its Wilson interval."""
    from koopcli.stats import mean_interval, wilson_interval

    n = len(tasks)
    settle = np.array([t["settle_time"] for t in tasks], float)
    k = int(sum(t["success"] for t in tasks))
    low, high = wilson_interval(k, n, confidence)
    median = float(np.median(settle)) if n else float("nan")
    return {
        "n_tasks": n,
        "rms_error": mean_interval(np.array([t["rms_error"] for t in tasks]), confidence),
        "final_error": mean_interval(np.array([t["final_error"] for t in tasks]),
                                      confidence),
        "settle_time_median": median if np.isfinite(median) else None,
        "n_settled": int(np.isfinite(settle).sum()),
        "violations": int(sum(t["violations"] for t in tasks)),
        "success": {"n": k, "rate": k / n if n else float("nan"), "low": low, "high": high},
    }


class TrackingTask(ControlTask):
    """Reach and hold a target position through stick-slip; see the module docstring."""

    name: ClassVar[str] = "block"
    system: ClassVar[str] = "block"
    Config: ClassVar[type[BaseModel]] = TrackingConfig
    Results: ClassVar[type[BaseModel]] = TrackingResults
    order: ClassVar[tuple[str, ...]] = ("model", "feedback", "ceiling")
    tuning_stream: ClassVar[str] = "pid-tasks"
    run_keys: ClassVar[tuple[str, ...]] = ("t", "states", "targets")

    cfg: TrackingConfig

    @classmethod
    def check(cls, cfg: Any, system: Any, entry: str) -> None:
        bc = system.config
        if bc.stiffness <= 0:
            raise ParamsError(f"simulate.{entry}.stiffness=0: the block has no sticking band "
                              "|x| <= F_brk / k to place the control targets around")
        exc = bc.excitation
        if exc is not None and cfg.u_max * bc.breakaway_force > exc.u_max[0] * (1 + 1e-12):
            raise ParamsError(
                f"control.{entry}.u_max: {cfg.u_max} F_brk = "
                f"{cfg.u_max * bc.breakaway_force:.4g} N exceeds the excitation bound "
                f"simulate.{entry}.excitation.u_max = {exc.u_max[0]:.4g} N the models learned "
                "from")

    def __init__(self, cfg: Any, system: Any, *, dt: float, entry: str, streams: Streams,
                 stride: int = 1) -> None:
        super().__init__(cfg, system, dt=dt, entry=entry, streams=streams, stride=stride)
        bc = system.config
        self.u_max = float(cfg.u_max * bc.breakaway_force)
        """|u| <= u_max, N."""
        self.band = float(bc.breakaway_force / bc.stiffness)
        """The sticking band F_brk / k, m."""
        self._nmpc: Any = None
        self._gains: Any = None

    # -- tasks ------------------------------------------------------------------------

    def _draw(self, n: int, n_inside: int, stream: str) -> TaskSet:
        starts, targets, inside = draw_tasks(self.cfg, self.band, n, n_inside,
                                             self.streams.rng(stream))
        records = [{"start": s.tolist(), "target": float(r), "inside": bool(i)}
                   for s, r, i in zip(starts, targets, inside, strict=True)]
        return TaskSet(starts, targets, records,
                       {"all": np.ones_like(inside), "inside": inside, "outside": ~inside})

    def held_out(self) -> TaskSet:
        return self._draw(self.cfg.n_tasks, self.cfg.n_inside, "tasks")

    def tuning(self) -> TaskSet:
        n = self.cfg.pid_n_tasks
        return self._draw(n, (n + 1) // 2, self.tuning_stream)

    # -- the controllers --------------------------------------------------------------

    def mpc(self) -> MPCSetup:
        cfg = self.cfg
        weights = MPCWeights.diagonal([cfg.q_position, cfg.q_velocity], cfg.r_input,
                                      cfg.r_rate)
        return MPCSetup(weights, cfg.horizon, self.u_max, cfg.osqp_eps, cfg.osqp_max_iter,
                        cfg.sqp_iterations)

    def nmpc(self) -> Any:
        """The NMPC on the true model (one object: its RK4 interval is also the PID's tuning
        plant)."""
        if self._nmpc is None:
            from koopcli.systems.block.nmpc import BlockNMPC

            cfg = self.cfg
            try:
                self._nmpc = BlockNMPC(self.system, self.dt, cfg.horizon,
                                       (cfg.q_position, cfg.q_velocity), cfg.r_input,
                                       cfg.r_rate, self.u_max, n_sub=cfg.nmpc_n_sub,
                                       move_block=cfg.nmpc_move_block,
                                       maxiter=cfg.nmpc_maxiter, ftol=cfg.nmpc_ftol)
            except ValueError as exc:
                raise ParamsError(f"control.{self.entry}.nmpc_n_sub: {exc}") from None
        return self._nmpc

    def tuning_note(self) -> str:
        cfg = self.cfg
        return (f"the PID on {cfg.pid_n_tasks} training tasks "
                f"({len(cfg.pid_kp) * len(cfg.pid_ki) * len(cfg.pid_kd)} gains)")

    def tune(self, tasks: TaskSet) -> Tuning:
        """Grid search of the PID on ``tasks``, scored on the NMPC's RK4 model of the block
        (RMS error + ``pid_final_weight`` x final error, mean over tasks)."""
        from koopcli.control.closed_loop import run_many
        from koopcli.control.metrics import tracking_metrics
        from koopcli.control.pid import PID, tune_pid

        cfg, dt, u_max, n_steps = self.cfg, self.dt, self.u_max, self.n_steps
        nmpc = self.nmpc()

        def rk4_plant(x: np.ndarray, u: float, dt: float) -> np.ndarray:
            return np.array(nmpc.interval(float(x[0]), float(x[1]), float(u))[:2])

        def pid_score(pid: PID) -> float:
            runs = run_many(rk4_plant, pid, tasks.starts, tasks.targets, n_steps, dt)
            per = [tracking_metrics(r, u_max, cfg.settle_band, cfg.success_tol) for r in runs]
            return float(np.mean([m.rms_error + cfg.pid_final_weight * m.final_error
                                  for m in per]))

        gains, score, _ = tune_pid(pid_score, dt, u_max, cfg.pid_kp, cfg.pid_ki, cfg.pid_kd)
        self._gains = gains
        return Tuning("pid", {"kp": gains.kp, "ki": gains.ki, "kd": gains.kd, "score": score})

    def feedback(self) -> Baseline | None:
        if self._gains is None:
            return None
        from koopcli.control.pid import PID

        gains, dt, u_max = self._gains, self.dt, self.u_max
        return Baseline("pid", "PID (grid-tuned)", lambda: PID(gains, dt, u_max))

    def ceiling(self) -> Baseline:
        return Baseline("nmpc", "NMPC (true model, L-BFGS-B)", self.nmpc)

    # -- the closed loop and its scores -----------------------------------------------

    def run(self, controller: Any, tasks: TaskSet, idx: np.ndarray) -> list[Any]:
        from koopcli.control.closed_loop import run_many

        return run_many(self.system.step, controller, tasks.starts[idx], tasks.targets[idx],
                        self.n_steps, self.dt)

    def score(self, run: Any, task: int) -> dict[str, Any]:
        from koopcli.control.metrics import tracking_metrics

        m = tracking_metrics(run, self.u_max, band=self.cfg.settle_band,
                             tol=self.cfg.success_tol)
        return {"rms_error": m.rms_error, "final_error": m.final_error,
                "settle_time": m.settle_time, "violations": m.violations,
                "success": m.success, "failed": run.failed,
                "steps_not_solved": run.not_solved}

    def summarise(self, records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
        return subset_summary(records, self.cfg.confidence)

    def arrays(self, runs: Sequence[Any], tasks: TaskSet, idx: np.ndarray
               ) -> dict[str, np.ndarray]:
        return {"t": runs[0].t, "states": np.stack([r.x for r in runs]),
                "inputs": np.stack([r.u for r in runs]), "targets": tasks.targets[idx],
                "starts": tasks.starts[idx],
                "inside": tasks.subsets["inside"][idx].astype(np.int8)}

    def artefact_attrs(self) -> dict[str, Any]:
        return {"u_max": self.u_max, "band": self.band, "dt": self.dt}

    def metrics_extra(self) -> dict[str, Any]:
        return {"u_max": self.u_max, "band": self.band}

    def open_loop(self, model: Any, x: np.ndarray, u: np.ndarray, t: np.ndarray
                  ) -> dict[str, Any]:
        return super().open_loop(model, x, u, t) | {"duration_s": float(t[-1] - t[0])}

    # -- the report -------------------------------------------------------------------

    @classmethod
    def section(cls, results: Any, runs: Mapping[str, Mapping[str, np.ndarray]],
                times: Mapping[str, Mapping[str, Any]]) -> list[Item]:
        from koopcli.systems.block.tracking_report import section

        return section(results, runs, times)
