"""Sliding block on a linear spring with Stribeck friction (paper section VI, eq. 6).

State ``(x, xdot)`` in (m, m/s); ``m xddot = -k x - f(xdot)`` with the Simscape
"Translational Friction" law, parameterised by the breakaway velocity ``v_brk``:
``v_st = v_brk * sqrt(2)`` and ``v_c = v_brk / 10``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator
from scipy.integrate import solve_ivp

from koopcli.errors import SimulationError
from koopcli.systems.base import (
    ProgressCallback,
    ReportedState,
    SimulationConfig,
    SimulationResult,
    System,
)

GRAVITY = 9.81  # m/s^2, used only to express friction defaults as multiples of m g


class BlockConfig(SimulationConfig):
    """Physics, initial-condition box and integration of the sliding block."""

    mass: float = Field(1.0, gt=0, description="block mass m, kg")
    stiffness: float = Field(10.0, ge=0, description="spring stiffness k to the origin, N/m")
    breakaway_force: float = Field(
        0.5 * GRAVITY, ge=0, description="breakaway friction F_brk, N (0.5 m g)"
    )
    coulomb_force: float = Field(
        0.4 * GRAVITY, ge=0, description="Coulomb friction F_c, N (0.4 m g)"
    )
    viscous_coefficient: float = Field(0.5, ge=0, description="viscous friction f_v, N s/m")
    breakaway_velocity: float = Field(0.1, gt=0, description="breakaway velocity v_brk, m/s")
    position_range: tuple[float, float] = Field(
        (-2.0, 2.0), description="initial x drawn uniformly in [low, high], m"
    )
    velocity_range: tuple[float, float] = Field(
        (-2.0, 2.0), description="initial xdot drawn uniformly in [low, high], m/s"
    )
    method: Literal["LSODA", "Radau", "BDF"] = Field(
        "LSODA", description="stiff-capable scipy integrator (analytic Jacobian supplied)"
    )

    @model_validator(mode="after")
    def _check(self) -> BlockConfig:
        if self.breakaway_force < self.coulomb_force:
            raise ValueError(
                f"breakaway_force={self.breakaway_force} N is below "
                f"coulomb_force={self.coulomb_force} N; the Stribeck peak must not be negative"
            )
        for name in ("position_range", "velocity_range"):
            low, high = getattr(self, name)
            if not low < high:
                raise ValueError(f"{name}=({low}, {high}) must have low < high")
        return self


@dataclass(frozen=True)
class StribeckFriction:
    """Eq. (6): smooth Stribeck friction force of the sliding velocity ``v`` (m/s), in N."""

    breakaway_force: float
    coulomb_force: float
    viscous_coefficient: float
    breakaway_velocity: float

    @property
    def stribeck_velocity(self) -> float:
        """v_st = sqrt(2) v_brk, m/s: where the Stribeck bump peaks."""
        return float(np.sqrt(2.0) * self.breakaway_velocity)

    @property
    def coulomb_velocity(self) -> float:
        """v_c = v_brk / 10, m/s: the tanh regularisation width."""
        return self.breakaway_velocity / 10.0

    def force(self, v: np.ndarray | float) -> np.ndarray:
        """f(v), N, elementwise."""
        v = np.asarray(v, dtype=np.float64)
        v_st, v_c = self.stribeck_velocity, self.coulomb_velocity
        r = v / v_st
        return (
            np.sqrt(2.0 * np.e) * (self.breakaway_force - self.coulomb_force) * r * np.exp(-r * r)
            + self.coulomb_force * np.tanh(v / v_c)
            + self.viscous_coefficient * v
        )

    def slope(self, v: np.ndarray | float) -> np.ndarray:
        """df/dv, N s/m, elementwise (for the integrator's Jacobian)."""
        v = np.asarray(v, dtype=np.float64)
        v_st, v_c = self.stribeck_velocity, self.coulomb_velocity
        r = v / v_st
        return (
            np.sqrt(2.0 * np.e)
            * (self.breakaway_force - self.coulomb_force)
            * (1.0 - 2.0 * r * r)
            * np.exp(-r * r)
            / v_st
            + self.coulomb_force / v_c * (1.0 - np.tanh(v / v_c) ** 2)
            + self.viscous_coefficient
        )


class SlidingBlock(System):
    """The block of Fig. 8: spring to the origin plus Stribeck friction with the ground."""

    name: ClassVar[str] = "block"
    state_names: ClassVar[tuple[str, ...]] = ("x", "xdot")
    state_units: ClassVar[tuple[str, ...]] = ("m", "m/s")
    Config: ClassVar[type[SimulationConfig]] = BlockConfig
    pose: ClassVar[tuple[ReportedState, ...]] = (ReportedState(0, "mm", 1e3),)
    config: BlockConfig

    def __init__(self, config: BlockConfig) -> None:
        super().__init__(config)
        self.friction = StribeckFriction(
            breakaway_force=config.breakaway_force,
            coulomb_force=config.coulomb_force,
            viscous_coefficient=config.viscous_coefficient,
            breakaway_velocity=config.breakaway_velocity,
        )

    def rhs(self, t: float, state: np.ndarray) -> np.ndarray:
        """d(x, xdot)/dt for one state (2,)."""
        x, v = state
        a = (-self.config.stiffness * x - float(self.friction.force(v))) / self.config.mass
        return np.array([v, a])

    def jacobian(self, t: float, state: np.ndarray) -> np.ndarray:
        """d rhs / d state, shape (2, 2)."""
        m = self.config.mass
        return np.array(
            [[0.0, 1.0], [-self.config.stiffness / m, -float(self.friction.slope(state[1])) / m]]
        )

    def energy(self, x: np.ndarray) -> np.ndarray:
        """Kinetic plus spring energy, J, of states (..., 2)."""
        return (
            0.5 * self.config.mass * x[..., 1] ** 2 + 0.5 * self.config.stiffness * x[..., 0] ** 2
        )

    def sample_initial_states(self, n: int, rng: np.random.Generator) -> np.ndarray:
        low = np.array([self.config.position_range[0], self.config.velocity_range[0]])
        high = np.array([self.config.position_range[1], self.config.velocity_range[1]])
        return rng.uniform(low, high, size=(n, 2))

    def simulate(
        self, x0: np.ndarray, t: np.ndarray, progress: ProgressCallback | None = None
    ) -> SimulationResult:
        x0 = np.atleast_2d(np.asarray(x0, dtype=np.float64))
        out = np.empty((x0.shape[0], t.size, 2))
        max_step = float(t[1] - t[0]) if t.size > 1 else np.inf
        for i, state0 in enumerate(x0):
            sol = solve_ivp(
                self.rhs,
                (float(t[0]), float(t[-1])),
                state0,
                method=self.config.method,
                t_eval=t,
                jac=self.jacobian,
                rtol=self.config.rtol,
                atol=self.config.atol,
                max_step=max_step,
            )
            if not sol.success:
                raise SimulationError(
                    f"simulate.block: trajectory {i} from {state0.tolist()} failed "
                    f"({sol.message}); try another simulate.block.method or a looser rtol"
                )
            out[i] = sol.y.T
            if progress is not None:
                progress(1)
        return SimulationResult(t=t, x=out)

    def attrs(self) -> dict[str, float]:
        return {
            "stribeck_velocity": self.friction.stribeck_velocity,
            "coulomb_velocity": self.friction.coulomb_velocity,
        }

    def focus_mask(self, x: np.ndarray, per_sample: dict[str, np.ndarray]) -> np.ndarray:
        """Samples slower than the Stribeck velocity, where friction switches."""
        return np.abs(x[..., 1]) < self.friction.stribeck_velocity

    def phase_masks(
        self, x: np.ndarray, per_sample: dict[str, np.ndarray]
    ) -> dict[str, np.ndarray]:
        """Sticking (|xdot| < v_c) and sliding samples of true states (n_traj, n_steps, 2)."""
        sticking = np.abs(x[..., 1]) < self.friction.coulomb_velocity
        return {"sticking": sticking, "sliding": ~sticking}
