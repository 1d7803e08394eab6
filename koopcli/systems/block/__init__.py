"""Sliding block on a linear spring with Stribeck friction (paper section VI, eq. 6).

State ``(x, xdot)`` in (m, m/s); ``m xddot = -k x - f(xdot) + u`` with the Simscape
"Translational Friction" law, parameterised by the breakaway velocity ``v_brk``:
``v_st = v_brk * sqrt(2)`` and ``v_c = v_brk / 10``. ``u`` (N) is an optional horizontal
force on the block, held constant over each output interval (zero-order hold); without it
(``simulate``) the block is the paper's autonomous system.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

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
from koopcli.systems.excitation import random_excitation

__all__ = ["BlockConfig", "SlidingBlock", "StribeckFriction", "random_excitation"]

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
    integrator: Literal["LSODA", "Radau", "BDF"] = Field(
        "LSODA", description="stiff-capable scipy integrator (analytic Jacobian supplied)"
    )

    @model_validator(mode="before")
    @classmethod
    def _renamed(cls, data: Any) -> Any:
        # the key was `method` until issue 33 gave the block and the peg one name
        if isinstance(data, dict) and "method" in data:
            raise ValueError("unknown key 'method'; did you mean 'integrator'? (renamed, as "
                             "the peg calls it)")
        return data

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

    def force_and_slope(self, v: float) -> tuple[float, float]:
        """``(f(v), df/dv)`` of one float velocity, with ``math`` instead of numpy: the same
        eq. (6), ~20x faster per call, for integrators that step one state at a time."""
        v_st = math.sqrt(2.0) * self.breakaway_velocity
        v_c = self.breakaway_velocity / 10.0
        a = math.sqrt(2.0 * math.e) * (self.breakaway_force - self.coulomb_force)
        r = v / v_st
        g = math.exp(-r * r)
        th = math.tanh(v / v_c)
        force = a * r * g + self.coulomb_force * th + self.viscous_coefficient * v
        slope = (
            a * (1.0 - 2.0 * r * r) * g / v_st
            + self.coulomb_force / v_c * (1.0 - th * th)
            + self.viscous_coefficient
        )
        return force, slope


class SlidingBlock(System):
    """The block of Fig. 8: spring to the origin plus Stribeck friction with the ground."""

    name: ClassVar[str] = "block"
    state_names: ClassVar[tuple[str, ...]] = ("x", "xdot")
    state_units: ClassVar[tuple[str, ...]] = ("m", "m/s")
    Config: ClassVar[type[SimulationConfig]] = BlockConfig
    pose: ClassVar[tuple[ReportedState, ...]] = (ReportedState(0, "mm", 1e3),)
    also_reported: ClassVar[tuple[ReportedState, ...]] = (ReportedState(1, "m/s", 1.0),)
    """The velocity's error in m/s beside the position's (the report's answers table)."""
    input_names: ClassVar[tuple[str, ...]] = ("u",)
    input_units: ClassVar[tuple[str, ...]] = ("N",)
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

    def rhs_input(self, t: float, state: np.ndarray, u: float) -> np.ndarray:
        """d(x, xdot)/dt for one state (2,) under the horizontal force ``u``, N."""
        x, v = state
        a = (-self.config.stiffness * x - float(self.friction.force(v)) + u) / self.config.mass
        return np.array([v, a])

    def _solve(self, state0: np.ndarray, t: np.ndarray, u: float, max_step: float) -> np.ndarray:
        """Integrate one state (2,) over ``t`` under the constant force ``u``: (t.size, 2).

        ``u == 0`` integrates :meth:`rhs` itself, so the autonomous block takes exactly the
        code path (and gives exactly the bytes) it always did. The Jacobian does not depend
        on a constant force. Raises ``RuntimeError`` with the integrator's message.
        """
        # imported here: a stage that only reads the block's data does not load scipy
        from scipy.integrate import solve_ivp

        fun = self.rhs if u == 0.0 else (lambda tt, s: self.rhs_input(tt, s, u))
        sol = solve_ivp(
            fun,
            (float(t[0]), float(t[-1])),
            state0,
            method=self.config.integrator,
            t_eval=t,
            jac=self.jacobian,
            rtol=self.config.rtol,
            atol=self.config.atol,
            max_step=max_step,
        )
        if not sol.success:
            raise RuntimeError(sol.message)
        return sol.y.T

    def simulate(
        self, x0: np.ndarray, t: np.ndarray, progress: ProgressCallback | None = None
    ) -> SimulationResult:
        x0 = np.atleast_2d(np.asarray(x0, dtype=np.float64))
        out = np.empty((x0.shape[0], t.size, 2))
        max_step = float(t[1] - t[0]) if t.size > 1 else np.inf
        for i, state0 in enumerate(x0):
            try:
                out[i] = self._solve(state0, t, 0.0, max_step)
            except RuntimeError as err:
                raise SimulationError(
                    f"simulate.block: trajectory {i} from {state0.tolist()} failed "
                    f"({err}); try another simulate.block.integrator or a looser rtol"
                ) from None
            if progress is not None:
                progress(1)
        return SimulationResult(t=t, x=out)

    def simulate_input(self, x0: np.ndarray, t: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Trajectories under a zero-order-hold force.

        ``x0`` (n_traj, 2) or (2,); ``t`` (n_steps,) s, uniform; ``u`` (n_traj, n_steps - 1)
        or (n_steps - 1,) N, ``u[i, j]`` acting on ``[t_j, t_{j+1})``. Each run of equal
        inputs is one integration (a piecewise-constant excitation restarts the integrator
        only where the force jumps); an all-zero ``u`` is :meth:`simulate` bit for bit.
        Returns states (n_traj, n_steps, 2).
        """
        x0 = np.atleast_2d(np.asarray(x0, dtype=np.float64))
        t = np.asarray(t, dtype=np.float64)
        u = np.asarray(u, dtype=np.float64)
        if u.ndim == 1:
            u = np.broadcast_to(u, (x0.shape[0], u.size))
        if u.shape != (x0.shape[0], t.size - 1):
            raise ValueError(
                f"u has shape {u.shape}; for {x0.shape[0]} trajectories on {t.size} samples "
                f"it needs ({x0.shape[0]}, {t.size - 1}): one force per output interval"
            )
        if not np.all(np.isfinite(u)):
            raise ValueError("u holds a NaN or an infinite force")
        out = np.empty((x0.shape[0], t.size, 2))
        max_step = float(t[1] - t[0]) if t.size > 1 else np.inf
        for i, state0 in enumerate(x0):
            # Runs of equal force: [start, stop) interval indices.
            jumps = np.flatnonzero(np.diff(u[i]) != 0.0) + 1
            starts = np.concatenate([[0], jumps])
            stops = np.concatenate([jumps, [u.shape[1]]])
            state = state0
            for a, b in zip(starts, stops, strict=True):
                try:
                    seg = self._solve(state, t[a : b + 1], float(u[i, a]), max_step)
                except RuntimeError as err:
                    raise SimulationError(
                        f"block with input: trajectory {i} failed on [{t[a]:.3f}, {t[b]:.3f}] s "
                        f"under u={u[i, a]:.3f} N ({err}); try another integrator or a looser "
                        "rtol"
                    ) from None
                # The first segment keeps the integrator's own first sample (LSODA's t_eval
                # interpolation can differ from x0 by an ulp): what simulate() returns.
                lo = 0 if a == 0 else 1
                out[i, a + lo : b + 1] = seg[lo:]
                state = seg[-1]
        return out

    def simulate_with_input(
        self,
        x0: np.ndarray,
        t: np.ndarray,
        u: np.ndarray,
        progress: ProgressCallback | None = None,
    ) -> SimulationResult:
        """:meth:`simulate_input` with ``u`` (n_traj, n_steps - 1, 1) N, as a result."""
        u = np.asarray(u, dtype=np.float64)
        if u.ndim != 3 or u.shape[-1] != 1:
            raise ValueError(f"u has shape {u.shape}; the block takes (n_traj, n_steps - 1, 1)")
        x0 = np.atleast_2d(np.asarray(x0, dtype=np.float64))
        out = np.empty((x0.shape[0], np.asarray(t).size, 2))
        for i in range(x0.shape[0]):
            out[i] = self.simulate_input(x0[i : i + 1], t, u[i : i + 1, :, 0])[0]
            if progress is not None:
                progress(1)
        return SimulationResult(t=np.asarray(t, dtype=np.float64), x=out)

    def step(self, x: np.ndarray, u: float, dt: float) -> np.ndarray:
        """The state (2,) after ``dt`` s from ``x`` (2,) under the constant force ``u`` (N):
        one zero-order-hold interval of the true simulator, for closed loop."""
        t = np.array([0.0, float(dt)])
        try:
            return self._solve(np.asarray(x, dtype=np.float64), t, float(u), float(dt))[-1]
        except RuntimeError as err:
            raise SimulationError(
                f"block step from {np.asarray(x).tolist()} under u={u} N failed ({err})"
            ) from None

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
