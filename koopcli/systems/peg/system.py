"""Dynamic peg insertion on a chamfer (O'Neill & Asada, section V).

A rigid rectangular peg is dropped close to upright onto one of the two 50-degree
chamfers of a hole and bounces, slides and falls in (or not) under viscoelastic
contact with regularised Coulomb friction. Geometry conventions are in
:mod:`koopcli.systems.peg.geometry`, the contact model in
:mod:`koopcli.systems.peg.contact`, the integrators in
:mod:`koopcli.systems.peg.integrate`.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from koopcli.systems.base import (
    ProgressCallback,
    ReportedState,
    SimulationConfig,
    SimulationResult,
    System,
)
from koopcli.systems.peg.geometry import (
    ContactModel,
    PegGeometry,
    PegPhysics,
)
from koopcli.systems.peg.outcomes import contact_phases

# The numba kernels (contact, integrate, metrics, task) are imported where they run: a params
# check of a peg entry, or a stage of another entry, does not load numba.

# The output interval must sample the contact oscillation at least this often.
_SAMPLES_PER_CONTACT_PERIOD = 8

Range = tuple[float, float]


class PegConfig(SimulationConfig):
    """Peg-on-chamfer physics, initial-condition box and integrator (``simulate.peg``).

    SI units throughout, except the two angles, which are in degrees (``_deg``).
    """

    n_train: int = Field(300, gt=0, description="training drops")
    n_val: int = Field(60, gt=0, description="held-out validation drops")
    duration: float = Field(0.4, gt=0, description="length of each drop, s")
    dt: float = Field(1e-4, gt=0, description="output sample interval, s")
    rtol: float = Field(1e-8, gt=0, lt=1, description="integrator relative tolerance")
    atol: float = Field(
        1e-10, gt=0, description="integrator absolute tolerance of x, y (m) and theta (rad)"
    )
    velocity_atol: float = Field(
        1e-8,
        gt=0,
        description="integrator absolute tolerance of xdot, ydot (m/s) and thetadot (rad/s); "
        "a 1e-8 m/s error held over a 0.4 s drop moves the peg 4e-9 m",
    )
    integrator: Literal["fast", "lsoda", "radau"] = Field(
        "fast",
        description="'fast': compiled Rosenbrock (RODAS) per drop on all cores; "
        "'lsoda'/'radau': scipy solve_ivp per drop (slow reference)",
    )

    peg_width: float = Field(0.02, gt=0, description="peg width w, m")
    peg_length: float = Field(0.06, gt=0, description="peg length L, m")
    peg_mass: float = Field(0.1, gt=0, description="peg mass, kg")
    clearance: float = Field(
        1e-3, gt=0, description="hole width minus peg width, m (> 0: the peg must fit)"
    )
    chamfer_width: float = Field(5e-3, gt=0, description="horizontal extent of each chamfer, m")
    chamfer_angle_deg: float = Field(
        50.0, gt=0, lt=90, description="chamfer angle measured from the horizontal, deg"
    )
    radius_c: float = Field(1e-3, gt=0, description="rounding radius of the hole edge C, m")
    radius_a: float = Field(
        1e-3, ge=0, description="rounding radius of the chamfer top A, m (0: a sharp A)"
    )
    side_fade: float = Field(
        2e-4,
        gt=0,
        description="distance from a peg corner over which a rounded edge pressing into a "
        "peg side fades out (the corner's own contact takes over), m; a rigid C at depth "
        "d meets the corner about sqrt(2 radius_c d) = 0.05-0.3 mm from it",
    )
    hole_depth: float = Field(0.04, gt=0, description="hole bottom below the top surface, m")

    stiffness: float = Field(1e6, gt=0, description="contact stiffness k, N/m")
    damping: float = Field(200.0, ge=0, description="Kelvin-Voigt contact damping c, N s/m")
    contact_model: ContactModel = Field(
        "kelvin_voigt",
        description="'kelvin_voigt': N = max(0, k d + c d'); 'hunt_crossley': "
        "N = max(0, k d (1 + alpha d'))",
    )
    hunt_crossley_damping: float = Field(
        1.5, ge=0, description="Hunt-Crossley alpha, s/m (hunt_crossley only)"
    )
    friction_coefficient: float = Field(0.4, ge=0, description="Coulomb friction mu, -")
    friction_velocity: float = Field(
        1e-3, gt=0, description="slip speed of the tanh friction regularisation, m/s"
    )
    gravity: float = Field(9.81, ge=0, description="gravitational acceleration along -y, m/s^2")

    drop_height: Range = Field(
        (0.002, 0.02),
        description="range of the landing corner's height above the chamfer below it, m",
    )
    landing_fraction: Range = Field(
        (0.1, 0.9),
        description="range of where the landing corner is above the chamfer, as a "
        "fraction of its width from C (0) to A (1), -",
    )
    tilt_max_deg: float = Field(
        3.0, ge=0, lt=45, description="initial tilt drawn from [-tilt_max, tilt_max], deg"
    )
    xdot_range: Range = Field((0.0, 0.0), description="initial horizontal velocity range, m/s")
    ydot_range: Range = Field((0.0, 0.0), description="initial vertical velocity range, m/s")
    thetadot_range: Range = Field((0.0, 0.0), description="initial tilt rate range, rad/s")

    # The study's task (peg_task): the paper's regime by default.
    settle_after_two_point: float | None = Field(
        0.005,
        ge=0,
        description="the task window ends this long after the first two-point contact, s "
        "(the outcome is read there); null: the whole drop is the task and is scored",
    )
    domain_tilt_max_deg: float | None = Field(
        20.0,
        gt=0,
        lt=90,
        description="a drop whose tilt exceeds this leaves the study's domain (small tilts, "
        "paper sec. V-A): its window ends there and it is counted; null: no limit, deg",
    )
    wedge_slide_max: float = Field(
        5e-4,
        gt=0,
        description="a peg that moves down less than this in the settle after its first "
        "two-point contact is wedged, m",
    )

    @field_validator(
        "drop_height", "landing_fraction", "xdot_range", "ydot_range", "thetadot_range"
    )
    @classmethod
    def _ordered(cls, v: Range) -> Range:
        if v[0] > v[1]:
            raise ValueError(f"range {list(v)} has its lower end above its upper end")
        return v

    @field_validator("drop_height")
    @classmethod
    def _above_chamfer(cls, v: Range) -> Range:
        if v[0] <= 0:
            raise ValueError(f"range {list(v)} must start above 0 m so drops begin in free flight")
        return v

    @field_validator("landing_fraction")
    @classmethod
    def _on_chamfer(cls, v: Range) -> Range:
        if v[0] < 0 or v[1] > 1:
            raise ValueError(f"range {list(v)} must lie within [0, 1] (C to A)")
        return v

    @model_validator(mode="after")
    def _geometry_fits(self) -> PegConfig:
        geo = geometry_from_config(self)
        t_a, t_c = geo.tangent_lengths()
        chamfer_len = geo.chamfer_width / math.cos(geo.chamfer_angle)
        if t_a + t_c >= chamfer_len:
            raise ValueError(
                f"radius_a={self.radius_a} m and radius_c={self.radius_c} m round off the "
                f"whole chamfer ({chamfer_len:.4g} m long); lower them or widen chamfer_width"
            )
        if geo.hole_depth <= geo.chamfer_depth + t_c:
            raise ValueError(
                f"hole_depth={self.hole_depth} m leaves no hole wall below the chamfer "
                f"(which ends {geo.chamfer_depth + t_c:.4g} m down); raise hole_depth"
            )
        shorter_side = min(self.peg_width, self.peg_length)
        if self.side_fade > 0.25 * shorter_side:
            raise ValueError(
                f"side_fade={self.side_fade} m exceeds a quarter of the peg's shorter side "
                f"({shorter_side} m); the fades at both ends of a side need room between them"
            )
        return self

    @model_validator(mode="after")
    def _dt_resolves_contact(self) -> PegConfig:
        period = physics_from_config(self).contact_period()
        dt_max = period / _SAMPLES_PER_CONTACT_PERIOD
        if self.dt > dt_max:
            raise ValueError(
                f"dt={self.dt:.3g} s cannot resolve the contact oscillation: its period "
                f"2*pi*sqrt(peg_mass/stiffness) = {period:.3g} s needs dt <= period/"
                f"{_SAMPLES_PER_CONTACT_PERIOD} = {dt_max:.3g} s; lower dt (or lower stiffness)"
            )
        return self


def geometry_from_config(config: PegConfig) -> PegGeometry:
    """The :class:`PegGeometry` described by ``config``."""
    return PegGeometry(
        peg_width=config.peg_width,
        peg_length=config.peg_length,
        clearance=config.clearance,
        chamfer_width=config.chamfer_width,
        chamfer_angle=math.radians(config.chamfer_angle_deg),
        radius_a=config.radius_a,
        radius_c=config.radius_c,
        hole_depth=config.hole_depth,
        side_fade=config.side_fade,
    )


def physics_from_config(config: PegConfig) -> PegPhysics:
    """The :class:`PegPhysics` described by ``config``."""
    return PegPhysics(
        mass=config.peg_mass,
        stiffness=config.stiffness,
        damping=config.damping,
        contact_model=config.contact_model,
        hunt_crossley_damping=config.hunt_crossley_damping,
        friction_coefficient=config.friction_coefficient,
        friction_velocity=config.friction_velocity,
        gravity=config.gravity,
    )


class Peg(System):
    """A peg dropped onto a chamfered hole; see :class:`PegConfig`."""

    name: ClassVar[str] = "peg"
    state_names: ClassVar[tuple[str, ...]] = ("x", "y", "theta", "xdot", "ydot", "thetadot")
    state_units: ClassVar[tuple[str, ...]] = ("m", "m", "rad", "m/s", "m/s", "rad/s")
    input_names: ClassVar[tuple[str, ...]] = ("Fx", "Fy")
    """Horizontal and vertical force at the centre of mass (a gripper guiding the peg)."""
    input_units: ClassVar[tuple[str, ...]] = ("N", "N")
    Config: ClassVar[type[SimulationConfig]] = PegConfig
    pose: ClassVar[tuple[ReportedState, ...]] = (
        ReportedState(0, "mm", 1e3),
        ReportedState(1, "mm", 1e3),
        ReportedState(2, "deg", 180.0 / math.pi),
    )

    config: PegConfig

    def __init__(self, config: PegConfig) -> None:
        super().__init__(config)
        self.geometry = geometry_from_config(config)
        self.physics = physics_from_config(config)

    def sample_initial_states(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Drops from rest (by default) above one of the two chamfers.

        The chamfer side is a fair coin; the tilt is uniform in +-``tilt_max_deg``; the
        lower corner on that side sits above the chamfer at ``landing_fraction`` of its
        width from C and ``drop_height`` above the chamfer surface; velocities are
        uniform in their ranges.

        Returns
        -------
        ndarray, shape (n, 6)
        """
        cfg = self.config
        geo = self.geometry
        side = rng.choice(np.array([-1.0, 1.0]), size=n)
        theta = rng.uniform(-1.0, 1.0, size=n) * math.radians(cfg.tilt_max_deg)
        frac = rng.uniform(*cfg.landing_fraction, size=n)
        height = rng.uniform(*cfg.drop_height, size=n)
        x_land = side * (geo.half_hole + frac * geo.chamfer_width)
        y_land = -(1.0 - frac) * geo.chamfer_depth + height
        # Body position of the bottom corner on the chamfer side.
        bx = side * 0.5 * geo.peg_width
        by = -0.5 * geo.peg_length
        c, s = np.cos(theta), np.sin(theta)
        x0 = np.empty((n, 6))
        x0[:, 0] = x_land - (c * bx - s * by)
        x0[:, 1] = y_land - (s * bx + c * by)
        x0[:, 2] = theta
        x0[:, 3] = rng.uniform(*cfg.xdot_range, size=n)
        x0[:, 4] = rng.uniform(*cfg.ydot_range, size=n)
        x0[:, 5] = rng.uniform(*cfg.thetadot_range, size=n)
        from koopcli.systems.peg.contact import gap_lower_bound

        g = geo.as_array()
        touching = [i for i in range(n) if gap_lower_bound(g, x0[i]) <= 0.0]
        if touching:
            raise ValueError(
                f"{len(touching)} sampled drops start in contact (first: {x0[touching[0]]}); "
                "raise drop_height, lower tilt_max_deg or narrow landing_fraction"
            )
        return x0

    def simulate(
        self,
        x0: np.ndarray,
        t: np.ndarray,
        progress: ProgressCallback | None = None,
    ) -> SimulationResult:
        """Integrate each drop and sample it at ``t``.

        Parameters
        ----------
        x0 : ndarray, shape (n_traj, 6)
            Initial states.
        t : ndarray, shape (n_steps,)
            Increasing output times, s.
        progress : callable, optional
            Called with the number of drops just finished.

        Returns
        -------
        SimulationResult
            ``x`` (n_traj, n_steps, 6); ``per_sample["contact"]`` int8 (n_traj, n_steps);
            ``per_trajectory["insertion_depth"]`` float64 (n_traj,), m, NaN without a
            two-point contact; ``per_trajectory["inserted"]`` bool (n_traj,).
        """
        x0, t = self._check_grid(x0, t)
        return self._result(t, self._integrate(x0, t, None, progress))

    def simulate_with_input(
        self,
        x0: np.ndarray,
        t: np.ndarray,
        u: np.ndarray,
        progress: ProgressCallback | None = None,
    ) -> SimulationResult:
        """Integrate each drop under a zero-order-hold force at the centre of mass.

        Parameters
        ----------
        x0 : ndarray, shape (n_traj, 6)
            Initial states.
        t : ndarray, shape (n_steps,)
            Increasing output times, s.
        u : ndarray, shape (n_traj, n_steps - 1, 2)
            ``(Fx, Fy)``, N, ``u[i, j]`` acting on ``[t_j, t_{j+1})``; the integrator
            restarts only where the force jumps. An all-zero ``u`` gives
            :meth:`simulate`'s bytes.
        progress : callable, optional
            Called with the number of drops just finished.

        Returns
        -------
        SimulationResult
            As :meth:`simulate`, the labels computed on the forced trajectories.
        """
        x0, t = self._check_grid(x0, t)
        u = self._check_input(u, (x0.shape[0], t.shape[0] - 1, self.n_input))
        return self._result(t, self._integrate(x0, t, u, progress))

    def step(self, x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        """The state (6,) after ``dt`` s from ``x`` (6,) under the constant force ``u``
        (2,) N: one zero-order-hold interval of the true simulator, for closed loop."""
        x0, t = self._check_grid(np.reshape(x, (1, -1)), np.array([0.0, float(dt)]))
        uu = self._check_input(np.reshape(u, (1, 1, -1)), (1, 1, self.n_input))
        return self._integrate(x0, t, uu, None)[0, -1]

    @staticmethod
    def _check_grid(x0: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x0 = np.atleast_2d(np.asarray(x0, dtype=np.float64))
        t = np.asarray(t, dtype=np.float64)
        if x0.ndim != 2 or x0.shape[1] != 6:
            raise ValueError(f"x0 must have shape (n_traj, 6), got {x0.shape}")
        if t.ndim != 1 or t.shape[0] < 2 or np.any(np.diff(t) <= 0):
            raise ValueError("t must be an increasing 1-D grid of at least two times")
        return x0, t

    @staticmethod
    def _check_input(u: np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
        u = np.asarray(u, dtype=np.float64)
        if u.shape != shape:
            raise ValueError(
                f"u has shape {u.shape}; the peg needs {shape} = (n_traj, n_steps - 1, 2): "
                "one (Fx, Fy) in N per output interval"
            )
        if not np.all(np.isfinite(u)):
            raise ValueError("u holds a NaN or an infinite force")
        return u

    def _integrate(
        self,
        x0: np.ndarray,
        t: np.ndarray,
        u: np.ndarray | None,
        progress: ProgressCallback | None,
    ) -> np.ndarray:
        """States (n_traj, n_steps, 6) from the configured integrator; ``u`` None: no input."""
        from koopcli.systems.peg.integrate import integrate_fast, integrate_reference

        cfg = self.config
        g = self.geometry.as_array()
        p = self.physics.as_array(self.geometry)
        atol = np.array([cfg.atol] * 3 + [cfg.velocity_atol] * 3)
        if cfg.integrator == "fast":
            return integrate_fast(g, p, x0, t, cfg.rtol, atol, progress, u=u)
        method = {"lsoda": "LSODA", "radau": "Radau"}[cfg.integrator]
        return integrate_reference(g, p, x0, t, method, cfg.rtol, atol, progress, u=u)

    def _result(self, t: np.ndarray, x: np.ndarray) -> SimulationResult:
        """Trajectories with their contact labels and per-drop outcomes."""
        from koopcli.systems.peg.metrics import contact_labels, first_two_point_depth, is_inserted

        return SimulationResult(
            t=t,
            x=x,
            per_sample={"contact": contact_labels(self.geometry, x)},
            per_trajectory={
                "insertion_depth": first_two_point_depth(self.geometry, x),
                "inserted": is_inserted(self.geometry, x),
            },
        )

    def phase_masks(
        self, x: np.ndarray, per_sample: dict[str, np.ndarray]
    ) -> dict[str, np.ndarray]:
        """Free flight, in contact and after the first impact, from the true labels."""
        contact = per_sample.get("contact")
        if contact is None:
            from koopcli.systems.peg.metrics import contact_labels

            contact = contact_labels(self.geometry, x)
        return contact_phases(contact)

    def settle_samples(self, dt: float) -> int | None:
        """The settle after the first two-point contact in samples of ``dt``, s."""
        settle = self.config.settle_after_two_point
        return None if settle is None else int(math.ceil(settle / dt - 1e-9))

    def task_windows(self, result: SimulationResult) -> dict[str, np.ndarray]:
        """Windows of the paper's regime (``peg_task``): up to the first two-point contact
        plus the settle, cut where the tilt leaves the domain."""
        from koopcli.systems.peg import task as peg_task

        tilt = self.config.domain_tilt_max_deg
        return peg_task.task_windows(
            self.geometry,
            result.x,
            self.settle_samples(float(result.t[1] - result.t[0])),
            None if tilt is None else math.radians(tilt),
        )

    def focus_mask(self, x: np.ndarray, per_sample: dict[str, np.ndarray]) -> np.ndarray:
        """Samples in contact (any contact label)."""
        contact = per_sample.get("contact")
        if contact is None:
            from koopcli.systems.peg.metrics import contact_labels

            contact = contact_labels(self.geometry, x)
        return contact > 0

    def outcome_metrics(
        self,
        x_pred: np.ndarray,
        x_true: np.ndarray,
        per_trajectory: dict[str, np.ndarray],
        dt: float,
    ) -> dict[str, Any]:
        """Inserted / wedged / not inserted read off every member's predicted states and
        the true ones, with the same band rule, and the insertion depths (``peg_task``).

        ``x_pred`` has shape (n_members, n_traj, n_steps, 6), one set per member (a single
        (n_traj, n_steps, 6) set is one member); ``x_true`` (n_traj, n_steps, 6); ``dt``
        is their sample interval, s. Returns :func:`peg_task.outcome_metrics`' dict."""
        settle = self.settle_samples(dt) or 0
        end = per_trajectory.get("task_end")
        if end is None:
            end = np.full(x_true.shape[0], x_true.shape[1] - 1)
        end = np.minimum(end, x_true.shape[1] - 1)
        from koopcli.systems.peg import task as peg_task

        return peg_task.outcome_metrics(
            self.geometry, x_pred, x_true, end, settle, self.config.wedge_slide_max
        )

    def attrs(self) -> dict[str, Any]:
        """Geometry, physics and integrator as plain JSON (floats, strings, lists)."""
        out = self.geometry.to_attrs()
        phys = self.physics
        out.update(
            mass=float(phys.mass),
            inertia=float(phys.inertia(self.geometry)),
            stiffness=float(phys.stiffness),
            damping=float(phys.damping),
            contact_model=str(phys.contact_model),
            hunt_crossley_damping=float(phys.hunt_crossley_damping),
            friction_coefficient=float(phys.friction_coefficient),
            friction_velocity=float(phys.friction_velocity),
            gravity=float(phys.gravity),
            integrator=str(self.config.integrator),
        )
        return out
