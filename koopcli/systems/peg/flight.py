"""Exact free flight of the peg, and the test that an output interval is contact-free.

Out of contact the only forces are gravity and the input force ``(P_FX, P_FY)`` at the
centre of mass, both constant over an integration, so the flight is a parabola with
constant spin.
"""

from __future__ import annotations

import math

from numba import njit

from koopcli.systems.peg.contact import gap_lower_bound
from koopcli.systems.peg.geometry import G_L, G_W, P_FX, P_FY, P_G, P_M


@njit(cache=True)
def flight_acceleration(p):
    """Acceleration of the centre of mass out of contact, ``(ax, ay)``, m/s^2.

    With no input force (``NO_FORCE`` slots) this is ``(-0.0, -g)`` exactly, so the
    terms below reproduce the force-free formulas bit for bit.
    """
    return p[P_FX] / p[P_M], p[P_FY] / p[P_M] - p[P_G]


@njit(cache=True)
def ballistic(p, y, dt, out):
    """Advance state ``y`` (6,) by ``dt`` (s) of free flight into ``out`` (6,)."""
    ax, ay = flight_acceleration(p)
    out[0] = y[0] + y[3] * dt + 0.5 * ax * dt * dt
    out[1] = y[1] + y[4] * dt + 0.5 * ay * dt * dt
    out[2] = y[2] + y[5] * dt
    out[3] = y[3] + ax * dt
    out[4] = y[4] + ay * dt
    out[5] = y[5]


@njit(cache=True)
def free_for(g, p, y, dt):
    """True if the peg cannot touch anything within ``dt`` (s) of free flight from ``y``.

    No point of the peg moves further than ``(|v| + |a| dt) dt + |omega| R dt`` (``R``
    the half diagonal, ``|a| <= |ax| + |ay|``), so a clearance larger than that rules
    out contact.
    """
    ax, ay = flight_acceleration(p)
    speed = math.sqrt(y[3] * y[3] + y[4] * y[4]) + (abs(ax) + abs(ay)) * dt
    half_diagonal = 0.5 * math.sqrt(g[G_W] * g[G_W] + g[G_L] * g[G_L])
    reach = speed * dt + abs(y[5]) * half_diagonal * dt + 1e-12
    return gap_lower_bound(g, y) > reach
