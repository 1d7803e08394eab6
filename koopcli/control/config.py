"""``control.<entry>``: the closed-loop control stage of an entry with recorded inputs: the
block's tracking task (:class:`ControlConfig`, ``task: block``, the default) or the peg's
insertion task (:class:`PegControlConfig`, ``task: peg``).

The Koopman models are the study's own, trained on the entry's excitation
(``simulate.<entry>.excitation``); the control interval is their model step. Defaults
follow ``benchmarks/control.md`` (cost, horizon, OSQP tolerance, PID grid, NMPC settings,
task boxes), sized down so the whole stage runs in about two minutes on 2 cores: 30
held-out tasks of 2 s instead of 10 of 2.5 s, 4 PID training tasks of 2 s instead of 6 of
2.5 s.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag, model_validator


class ControlConfig(BaseModel):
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
    def _check(self) -> ControlConfig:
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


class PegControlConfig(BaseModel):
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
    def _check(self) -> PegControlConfig:
        for name in ("start_offset", "start_height", "start_xdot", "start_ydot"):
            low, high = getattr(self, name)
            if not low <= high:
                raise ValueError(f"{name}=({low}, {high}) must have low <= high")
        if self.start_offset[0] < 0:
            raise ValueError(f"start_offset={self.start_offset} is a distance: low >= 0")
        if self.start_height[0] <= 0:
            raise ValueError(f"start_height={self.start_height} must start above 0 m")
        if len(set(self.models)) != len(self.models):
            raise ValueError(f"models={list(self.models)} lists a model twice")
        if self.ref_horizon % self.ref_replan:
            raise ValueError(f"ref_replan={self.ref_replan} must divide "
                             f"ref_horizon={self.ref_horizon}")
        if self.ref_n_tasks > self.n_tasks:
            raise ValueError(f"ref_n_tasks={self.ref_n_tasks} exceeds n_tasks={self.n_tasks}")
        return self


CONTROL_TASKS: dict[str, str] = {"block": "block", "peg": "peg"}
"""System module -> the control task it provides (``control.<entry>.task``)."""


def _task_of(value: Any) -> str:
    if isinstance(value, dict):
        return str(value.get("task", "block"))
    return str(getattr(value, "task", "block"))


AnyControlConfig = Annotated[
    Annotated[ControlConfig, Tag("block")] | Annotated[PegControlConfig, Tag("peg")],
    Discriminator(_task_of),
]
"""``control.<entry>``: picked by its ``task`` key (absent: the block's)."""
