"""The peg's insertion decided in contact (``control.<name>.task: peg_contact``): the peg
starts on the chamfer, not above it, so what the controller does is decided by what contact
will do.

Each held-out start puts the peg's bottom corner on one side a few tenths of a millimetre
above that side's chamfer (:func:`~koopcli.systems.peg.insertion_rules.draw_on_chamfer`: no
flight to line the peg up in), tilted by ``tilt_min_deg``-``tilt_max_deg`` either way (the
training drops' range), under forces too small to lift it (``u_max`` below the weight of
0.98 N). A passive drop slides down the chamfer, pivots on its corner as it passes the hole
edge C and lands tilted on the wall, often on two points (wedged). Success needs the
insertion depth reached **upright**: the tilt within ``tilt_tol_deg`` at the depth, within the
time limit, so the controller has to turn the peg, which a force at the centre of mass does
only through contact (the corner on the chamfer, the walls). The cost every planner shares
weighs the tilt accordingly (``q``).

Controllers as for the insertion in flight (:mod:`~koopcli.systems.peg.insertion`): the
passive drop, the compliant PD grid-tuned on tasks of another seed stream, Koopman MPC on
every model listed, and the ceiling, sampling MPC on the true simulator
(:class:`~koopcli.systems.peg.mppi.PegMPPI`, ``ref_samples`` rollouts and ``ref_iterations``
updates per replan), on the first ``ref_n_tasks`` tasks. Every run steps all its tasks on
the plant together, one controller instance per task.

Imported whenever params are validated: the plant, planners and plots are imported where
used.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, Field, model_validator

from koopcli.control.section import Item
from koopcli.errors import ParamsError
from koopcli.systems.peg.insertion import InsertionConfig, InsertionTask
from koopcli.systems.peg.insertion_schema import InsertionResults


class ContactConfig(InsertionConfig):
    """Peg insertion decided in contact: starts on the chamfer, success upright at the depth
    within the time limit; the insertion's cost, Koopman MPC, compliant PD and sampling MPC
    settings, sized for about three minutes on 2 cores (see docs/control.md, "The peg's
    insertion decided in contact")."""

    task: Literal["peg_contact"] = Field(description="the peg's insertion decided in contact")
    # the in-flight task's start box does not apply: the starts lie on the chamfer
    start_offset: ClassVar[tuple[float, float]] = (0.0, 0.0)
    start_height: ClassVar[tuple[float, float]] = (0.0, 0.0)
    q: tuple[float, float, float, float, float, float] = Field(
        (1e6, 1e4, 1e4, 10.0, 10.0, 0.1),
        description="output weights on (x, y - y_ref, theta, xdot, ydot, thetadot) in SI "
        "units (1/m^2, 1/rad^2, s^2/m^2, s^2/rad^2); the tilt weighs ten times the in-flight "
        "task's, for the upright goal")
    n_tasks: int = Field(100, ge=2, description="held-out tasks (100: Wilson half-widths "
                         "under 10 points)")
    run_duration: float = Field(0.15, gt=0, description="time limit of a task, s (a passive "
                                "slide from the top of the chamfer takes 0.05-0.07 s)")
    start_fraction: tuple[float, float] = Field(
        (0.5, 0.9), description="where the bottom corner on the chamfer's side starts along it, "
        "stratified, C (0, the hole edge) to A (1, the top surface) (-): the upper half of "
        "the training drops' landing_fraction (0.1-0.9), where a passive slide pivots most")
    start_gap: tuple[float, float] = Field(
        (1e-4, 5e-4), description="that corner above the chamfer surface, m (0.1-0.5 "
        "mm: 5-10 ms of flight at most)")
    tilt_min_deg: float = Field(2.0, ge=0, description="|start tilt| at least this, deg")
    tilt_max_deg: float = Field(3.0, ge=0, lt=20, description="|start tilt| at most this, "
                                "deg, either way (within simulate.<entry>.tilt_max_deg, the "
                                "training drops' range)")
    start_xdot: tuple[float, float] = Field((0.0, 0.0), description="start xdot, m/s")
    start_ydot: tuple[float, float] = Field((0.0, 0.0), description="start ydot, m/s")
    start_thetadot: tuple[float, float] = Field((0.0, 0.0), description="|start thetadot|, "
                                                "rad/s, sign a fair coin")
    tilt_tol_deg: float = Field(1.0, gt=0, description="success also needs |tilt| within "
                                "this at the insertion depth, deg (upright: the walls allow "
                                "about 7 deg at 8 mm)")
    pd_kp: tuple[float, ...] = Field((60.0, 120.0, 240.0), min_length=1,
                                     description="lateral gains tried, N/m")
    pd_k_theta: tuple[float, ...] = Field((0.0, 3.0, 10.0, 30.0), min_length=1,
                                          description="tilt gains tried, N/rad (10 asks "
                                          "0.35 N for a 2 deg tilt, clipped to the 0.3 N "
                                          "bound)")
    pd_fy: tuple[float, ...] = Field((-0.5, 0.0, 0.5), min_length=1,
                                     description="constant vertical forces tried, N")
    ref_n_tasks: int = Field(100, ge=1, description="held-out tasks (the first ones) the "
                             "sampling planner runs on; every controller is also scored on "
                             "this subset")
    ref_samples: int = Field(64, ge=2, description="MPPI rollouts per update")
    ref_iterations: int = Field(1, ge=1, description="MPPI updates per replan")

    @model_validator(mode="after")
    def _check(self) -> ContactConfig:  # replaces the in-flight task's start checks
        self._check_ranges(("start_fraction", "start_gap", "start_xdot", "start_ydot",
                            "start_thetadot"))
        if not (0.0 <= self.start_fraction[0] and self.start_fraction[1] <= 1.0):
            raise ValueError(f"start_fraction={self.start_fraction} must lie in [0, 1] (C to A)")
        if self.start_gap[0] < 0:
            raise ValueError(f"start_gap={self.start_gap} is a height above the chamfer: >= 0")
        if self.start_thetadot[0] < 0:
            raise ValueError(f"start_thetadot={self.start_thetadot} is a magnitude: >= 0")
        if not self.tilt_min_deg <= self.tilt_max_deg:
            raise ValueError(f"tilt_min_deg={self.tilt_min_deg} exceeds "
                             f"tilt_max_deg={self.tilt_max_deg}")
        self._check_planners()
        return self


class ContactResults(InsertionResults):
    task: Literal["peg_contact"]  # type: ignore[assignment]


class ContactTask(InsertionTask):
    """Insert the peg upright from a start on the chamfer; see the module docstring."""

    name: ClassVar[str] = "peg_contact"
    system: ClassVar[str] = "peg"
    Config: ClassVar[type[BaseModel]] = ContactConfig
    Results: ClassVar[type[BaseModel]] = ContactResults

    cfg: ContactConfig

    @classmethod
    def check(cls, cfg: Any, system: Any, entry: str) -> None:
        super().check(cfg, system, entry)
        trained = float(system.config.tilt_max_deg)
        if cfg.tilt_max_deg > trained * (1 + 1e-12):
            raise ParamsError(f"control.{entry}.tilt_max_deg: {cfg.tilt_max_deg} deg exceeds "
                              f"the +-{trained:g} deg the entry's drops start with (its "
                              "simulate block's tilt_max_deg): the models never saw it")

    def _rules(self, geometry: Any, wedge_window: int, slide_max: float) -> Any:
        from koopcli.systems.peg.insertion_rules import UprightRules

        return UprightRules(geometry, self.cfg.insert_depth, wedge_window, slide_max,
                            math.radians(self.cfg.tilt_tol_deg))

    # -- tasks ------------------------------------------------------------------------

    def _draw(self, n: int, stream: str) -> np.ndarray:
        from koopcli.systems.peg.insertion_rules import draw_on_chamfer

        cfg = self.cfg
        return draw_on_chamfer(self.geometry, n, self.streams.rng(stream),
                               fraction=cfg.start_fraction, gap=cfg.start_gap,
                               tilt=(math.radians(cfg.tilt_min_deg),
                                     math.radians(cfg.tilt_max_deg)),
                               xdot=cfg.start_xdot, ydot=cfg.start_ydot,
                               thetadot=cfg.start_thetadot)

    # -- the closed loop --------------------------------------------------------------

    def run_fresh(self, make: Callable[[], Any], tasks: Any, idx: np.ndarray) -> list[Any]:
        """All tasks in lock step on the plant, one fresh controller per task (a stateless
        one shared): the plant integrates every active run in one parallel call."""
        from koopcli.systems.peg.closed_loop import run_lockstep

        first = make()
        controllers = ([first] * idx.size if getattr(first, "stateless", False)
                       else [first, *(make() for _ in range(idx.size - 1))])
        return run_lockstep(self.plant, controllers, tasks.starts[idx], self.rules,
                            self.n_steps)

    # -- the report -------------------------------------------------------------------

    @classmethod
    def section(cls, results: Any, runs: Mapping[str, Mapping[str, np.ndarray]],
                times: Mapping[str, Mapping[str, Any]]) -> list[Item]:
        from koopcli.systems.peg.contact_report import section

        return section(results, runs, times)
