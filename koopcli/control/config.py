"""``control.<entry>``: the closed-loop control stage of a block entry with recorded inputs.

The Koopman models are the study's own, trained on the entry's excitation
(``simulate.<entry>.excitation``); the control interval is their model step. Defaults
follow ``benchmarks/control.md`` (cost, horizon, OSQP tolerance, PID grid, NMPC settings,
task boxes), sized down so the whole stage runs in about a minute on 2 cores: 8 held-out
tasks of 2 s instead of 10 of 2.5 s, 4 PID training tasks of 2 s instead of 6 of 2.5 s.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator


class ControlConfig(BaseModel):
    """Excitation data, EDMDc, Koopman MPC, the PID and NMPC baselines, and the tasks."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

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
    n_tasks: int = Field(8, ge=2, description="held-out closed-loop tasks")
    n_inside: int = Field(4, ge=1, description="of them, targets inside the sticking band "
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
