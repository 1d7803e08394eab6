"""Exact free flight of the peg, and the test that an output interval is contact-free."""

from __future__ import annotations

import math

from numba import njit

from koopcli.systems.peg.contact import gap_lower_bound
from koopcli.systems.peg.geometry import G_L, G_W, P_G


@njit(cache=True)
def ballistic(p, y, dt, out):
    """Advance state ``y`` (6,) by ``dt`` (s) of free flight into ``out`` (6,)."""
    g = p[P_G]
    out[0] = y[0] + y[3] * dt
    out[1] = y[1] + y[4] * dt - 0.5 * g * dt * dt
    out[2] = y[2] + y[5] * dt
    out[3] = y[3]
    out[4] = y[4] - g * dt
    out[5] = y[5]


@njit(cache=True)
def free_for(g, p, y, dt):
    """True if the peg cannot touch anything within ``dt`` (s) of free flight from ``y``.

    No point of the peg moves further than ``(|v| + g dt) dt + |omega| R dt`` (``R`` the
    half diagonal), so a clearance larger than that rules out contact.
    """
    speed = math.sqrt(y[3] * y[3] + y[4] * y[4]) + p[P_G] * dt
    half_diagonal = 0.5 * math.sqrt(g[G_W] * g[G_W] + g[G_L] * g[G_L])
    reach = speed * dt + abs(y[5]) * half_diagonal * dt + 1e-12
    return gap_lower_bound(g, y) > reach
