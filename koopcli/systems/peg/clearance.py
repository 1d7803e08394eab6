"""Signed gaps between the peg and the two sides of the hole, compiled with numba.

The *hole boundary* of one side is that block's vertical wall together with its rounded
edge ``C``: the surfaces whose contact :func:`~koopcli.systems.peg.metrics.two_point_contact`
counts as a hole contact. The gap of the peg to it is the smallest of

* the signed distance of each peg corner to the block, where the nearest block feature
  is the rounded ``C`` or the wall (a corner over the chamfer or the top is no hole
  contact), and
* the distance of the ``C`` rounding (a disc) to each peg side, less its radius, where
  the disc's foot lies on the side (the condition the contact kernel applies).

Outside the block both are exact distances, so the gap is the true clearance between
peg and hole boundary; inside it is minus the penetration as the contact forces see it.
An upright peg centred in the hole has a gap of ``clearance / 2`` on both sides; moved
by ``d`` to the right, ``clearance / 2 + d`` on the left and ``clearance / 2 - d`` on
the right. Each gap comes with the distance along the peg axis from the bottom face to
the nearest approach (0 for a bottom corner, the foot for a side), the depth of that
contact. A non-finite pose (a diverged prediction) has gaps ``+inf`` and position NaN.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from koopcli.systems.peg.contact import (
    CORNER_SX,
    CORNER_SY,
    F_ARC_C,
    F_WALL,
    edge_disk,
    peg_side,
    sd_block,
)
from koopcli.systems.peg.geometry import G_L, G_W, PegGeometry


@njit(cache=True)
def _left_gap(g, px0, py0, th):
    """Gap of the peg at ``(px0, py0, th)`` to the left hole boundary, m, and the axis
    position of the nearest approach from the peg's bottom face, m."""
    cth = math.cos(th)
    sth = math.sin(th)
    hw = 0.5 * g[G_W]
    hl = 0.5 * g[G_L]
    best = np.inf
    where = np.nan
    for i in range(4):
        bx = CORNER_SX[i] * hw
        by = CORNER_SY[i] * hl
        px = px0 + cth * bx - sth * by
        py = py0 + sth * bx + cth * by
        sd, _, _, f = sd_block(g, 0, px, py)
        if (f == F_ARC_C or f == F_WALL) and sd < best:
            best = sd
            where = by + hl
    ox, oy, r = edge_disk(g, 1)
    dx = ox - px0
    dy = oy - py0
    xi_x = cth * dx + sth * dy
    xi_y = -sth * dx + cth * dy
    for side in range(4):
        d, u, length, _, _, _, _, s_axis = peg_side(g, side, xi_x, xi_y)
        # the contact kernel's test of which side a disc presses into (disk_side_active)
        if d > -hw and u > 0.0 and u < length and -d < u and -d < length - u:
            gap = d - r
            if gap < best:
                best = gap
                where = s_axis
    return best, where


@njit(cache=True, parallel=True)
def hole_gaps_batch(g, x, gap_left, gap_right, at_left, at_right):
    """Gaps of states ``x`` (n, >=3) to the left and right hole boundary, (n,) each, m,
    and where along the peg axis they are, m. The right side is the left side of the
    mirrored pose ``(-x, y, -theta)``."""
    for i in prange(x.shape[0]):
        px, py, th = x[i, 0], x[i, 1], x[i, 2]
        if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(th)):
            gap_left[i] = np.inf
            gap_right[i] = np.inf
            at_left[i] = np.nan
            at_right[i] = np.nan
            continue
        gap_left[i], at_left[i] = _left_gap(g, px, py, th)
        gap_right[i], at_right[i] = _left_gap(g, -px, py, -th)


def hole_gaps(
    geometry: PegGeometry, x: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Signed gaps of peg states to the left and right hole boundary (module docstring).

    Parameters
    ----------
    geometry : PegGeometry
    x : ndarray, shape (..., n_state)
        Peg states; only the pose ``(x, y, theta)`` (m, m, rad) is read.

    Returns
    -------
    gap_left, gap_right : ndarray of float64, shape (...)
        Clearance to the left (``x < 0``) and right hole boundary, m; negative when the
        peg penetrates it; ``+inf`` for a non-finite pose or when no peg corner lies over
        that side's wall or rounded C (no peg corner has them as its nearest feature of
        the block and the C presses on no peg side's span).
    at_left, at_right : ndarray of float64, shape (...)
        Distance along the peg axis from its bottom face to the nearest approach, m (NaN
        where the gap is ``+inf``).
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim < 1 or x.shape[-1] < 3:
        raise ValueError(f"peg states need a last axis holding (x, y, theta), got {x.shape}")
    lead = x.shape[:-1]
    flat = np.ascontiguousarray(x.reshape(-1, x.shape[-1])[:, :3])
    n = flat.shape[0]
    out = [np.empty(n, dtype=np.float64) for _ in range(4)]
    hole_gaps_batch(geometry.as_array(), flat, *out)
    return tuple(a.reshape(lead) for a in out)  # type: ignore[return-value]
