"""The rules of a peg insertion in closed loop: the reference pose, success (also upright:
:class:`UprightRules`), the outcome of a run (inserted, wedged, late, missed) and the start
states of the tasks (above the hole, or on the chamfer).

The peg state is ``[x, y, theta, xdot, ydot, thetadot]`` (m, m, rad, m/s, m/s, rad/s), the
hole axis is ``x = 0`` and the top surface ``y = 0``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from koopcli.systems.peg.contact import gap_lower_bound, inserted_batch
from koopcli.systems.peg.geometry import PegGeometry
from koopcli.systems.peg.task import band_two_point, default_band, depth_below_c


@dataclass(frozen=True)
class InsertionRules:
    """Success and failure rules of an insertion (SI units)."""

    geometry: PegGeometry
    insert_depth: float
    """success: the lower bottom corner this far below the level of C, the centre between
    the walls, m."""
    wedge_window: int
    """control intervals over which a stalled two-point contact is read at the end."""
    slide_max: float
    """moving down less than this over the wedge window on a two-point contact is wedged, m."""

    def reference(self) -> np.ndarray:
        """Output reference (6,): on the hole axis, upright, the centre of mass at the depth
        where the bottom reaches ``insert_depth`` below C, at rest."""
        geo = self.geometry
        y = -geo.chamfer_depth - self.insert_depth + 0.5 * geo.peg_length
        return np.array([0.0, y, 0.0, 0.0, 0.0, 0.0])

    def inserted(self, x: np.ndarray) -> np.ndarray:
        """Whether each state (n, 6) counts as inserted."""
        x = np.atleast_2d(np.asarray(x, float))
        safe = np.where(np.isfinite(x), x, 0.0)
        deep = depth_below_c(self.geometry, safe) >= self.insert_depth
        between = np.abs(safe[:, 0]) < self.geometry.half_hole
        return deep & between & np.all(np.isfinite(x), axis=1)

    def outcome(self, x: np.ndarray, failed: bool) -> str:
        """Outcome (one of :data:`~koopcli.systems.peg.insertion_schema.OUTCOMES`) of one
        run's states (n + 1, 6), NaN after a plant failure."""
        finite = x[np.all(np.isfinite(x), axis=1)]
        if failed or finite.shape[0] == 0:
            return "missed"
        if self.inserted(finite[-1:])[0]:
            return "inserted"
        geo = self.geometry
        end = finite[-1:]
        in_hole = np.empty(1, dtype=np.bool_)
        inserted_batch(geo.as_array(), np.ascontiguousarray(end), in_hole)
        if not in_hole[0]:
            return "missed"
        window = finite[-(self.wedge_window + 1):]
        flag, _ = band_two_point(geo, window, default_band(geo))
        slide = window[0, 1] - window[:, 1].min()
        if flag.any() and not slide > self.slide_max:
            return "wedged"
        return "late"


@dataclass(frozen=True)
class UprightRules(InsertionRules):
    """An insertion that counts only upright: the depth and the walls of
    :class:`InsertionRules`, and ``|tilt| <= tilt_tol`` (rad) at the same time."""

    tilt_tol: float = math.inf
    """largest |tilt| at the insertion depth that counts, rad."""

    def inserted(self, x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(np.asarray(x, float))
        upright = np.abs(np.where(np.isfinite(x[:, 2]), x[:, 2], np.inf)) <= self.tilt_tol
        return super().inserted(x) & upright


def draw_starts(
    geometry: PegGeometry,
    n: int,
    rng: np.random.Generator,
    offset: tuple[float, float],
    height: tuple[float, float],
    tilt_max: float,
    xdot: tuple[float, float],
    ydot: tuple[float, float],
) -> np.ndarray:
    """``n`` start states (n, 6) above the hole.

    The lateral offset ``|x|`` is stratified over ``offset`` (m; one draw per equal slice,
    slices shuffled, signs alternating), the lower bottom corner ``height`` (m) above the
    top surface, the tilt uniform in +-``tilt_max`` (rad), the velocities uniform in their
    ranges (m/s); the tilt rate is 0. Every start is out of contact.
    """
    strata = rng.permutation((np.arange(n) + rng.uniform(size=n)) / max(n, 1))
    sign = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    x = sign * (offset[0] + (offset[1] - offset[0]) * strata)
    theta = rng.uniform(-tilt_max, tilt_max, n)
    h = rng.uniform(*height, n)
    lowest_rel = -0.5 * geometry.peg_length * np.cos(theta) - 0.5 * geometry.peg_width * np.abs(
        np.sin(theta))
    out = np.zeros((n, 6))
    out[:, 0] = x
    out[:, 1] = h - lowest_rel
    out[:, 2] = theta
    out[:, 3] = rng.uniform(*xdot, n)
    out[:, 4] = rng.uniform(*ydot, n)
    g = geometry.as_array()
    for i in range(n):
        if gap_lower_bound(g, out[i]) <= 0.0:
            raise ValueError(f"start {i} {out[i].tolist()} touches the hole; raise the "
                             "start height")
    return out


def draw_on_chamfer(
    geometry: PegGeometry,
    n: int,
    rng: np.random.Generator,
    fraction: tuple[float, float],
    gap: tuple[float, float],
    tilt: tuple[float, float],
    xdot: tuple[float, float],
    ydot: tuple[float, float],
    thetadot: tuple[float, float],
    lift_step: float = 5e-5,
) -> np.ndarray:
    """``n`` start states (n, 6) with a bottom corner over one of the two chamfers.

    The side alternates (left first: x < 0, then right). Where along the chamfer is
    stratified over ``fraction`` (0 at C, the hole edge, 1 at A, the top of the chamfer;
    one draw per equal slice, slices shuffled); the corner on that side sits ``gap`` (m,
    uniform) above the chamfer surface (the other bottom corner, over the hole, lies up to
    ``peg_width * sin|tilt|`` higher or lower); ``|tilt|`` is uniform in ``tilt`` (rad, sign a fair
    coin), as are the speeds in their ranges (m/s) and ``|thetadot|`` in ``thetadot``
    (rad/s, sign a fair coin). A start whose peg would touch elsewhere (a side on the
    rounding at C, for a tilt towards the hole with the corner near C) is raised by
    ``lift_step`` (m) until clear: every start is out of contact, its corner within
    ``gap`` of the chamfer above a fraction of about 0.3 (within 2 mm below).
    """
    from koopcli.systems.peg.contact import gap_lower_bound

    side = np.where(np.arange(n) % 2 == 0, -1.0, 1.0)
    strata = rng.permutation((np.arange(n) + rng.uniform(size=n)) / max(n, 1))
    frac = fraction[0] + (fraction[1] - fraction[0]) * strata
    theta = rng.choice(np.array([-1.0, 1.0]), size=n) * rng.uniform(*tilt, size=n)
    h = rng.uniform(*gap, size=n)
    x_land = side * (geometry.half_hole + frac * geometry.chamfer_width)
    # the chamfer surface at that point, then straight up by the gap (the surface normal
    # differs by the chamfer angle: a gap of 0 touches)
    y_land = -(1.0 - frac) * geometry.chamfer_depth + h
    bx = side * 0.5 * geometry.peg_width
    by = -0.5 * geometry.peg_length
    c, s = np.cos(theta), np.sin(theta)
    out = np.zeros((n, 6))
    out[:, 0] = x_land - (c * bx - s * by)
    out[:, 1] = y_land - (s * bx + c * by)
    out[:, 2] = theta
    out[:, 3] = rng.uniform(*xdot, size=n)
    out[:, 4] = rng.uniform(*ydot, size=n)
    out[:, 5] = rng.choice(np.array([-1.0, 1.0]), size=n) * rng.uniform(*thetadot, size=n)
    g = geometry.as_array()
    for i in range(n):
        while gap_lower_bound(g, out[i]) <= 0.0:
            out[i, 1] += lift_step
    return out
