"""Contact kinematics and forces of the peg on the chamfer, compiled with numba.

The contact forces are the gradient of one potential plus purely dissipative terms, so
the total mechanical energy can only fall (and is conserved when damping and friction
are off). The potential is a sum of ``(k/2) * delta**2`` terms:

* each peg corner against each environment block (left, right, bottom), ``delta`` the
  depth of the corner inside the block. Each block is convex with rounded edges, so for
  depths below the rounding radius ``delta`` is C1 in the pose and its gradient is the
  surface normal at the nearest point (at a sharp ``A`` it is only continuous: the
  normal jumps from the top's to the chamfer's across the bisector);
* each rounded edge (``A`` and ``C`` of both blocks, a disc of radius ``r``; a sharp
  ``A``, ``r = 0``, is a vertex) against each peg side, ``delta = r - distance(centre,
  side line)``, weighted by a window ``W(u)`` of the position ``u`` of the contact along
  the side. ``W`` is 1 except within ``side_fade`` (geometry slot ``G_FADE``, default
  0.2 mm) of a peg corner, where it fades to zero and the corner term takes over;
  without it the force jumps when the contact point leaves the side. A rigid disc at
  depth ``delta`` in a side reaches the peg corner itself when the contact is about
  ``sqrt(2 r delta)`` from it (0.05-0.3 mm for the depths that occur), so a fade of
  that length leaves the side at full ``k delta`` almost up to the corner; a fade of
  one radius (1 mm) would act like a peg with 1 mm soft corners. The window's slope
  gives a tangential force, part of the exact gradient.

The normal force ``N = max(0, k delta + c ddelta)`` (Kelvin-Voigt) or
``max(0, k delta (1 + alpha ddelta))`` (Hunt-Crossley) never pulls; friction
``-mu N tanh(v_slip / v_eps)`` along the tangent is regularised so the right-hand side
stays continuous. Both act at the contact point on the peg. An input force
``(P_FX, P_FY)`` (physics slots, N) acts at the centre of mass.

State ``y = (x, y, theta, xdot, ydot, thetadot)`` (m, m, rad, m/s, m/s, rad/s).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from koopcli.systems.peg.geometry import (
    G_A,
    G_CCH,
    G_COS,
    G_D,
    G_FADE,
    G_L,
    G_OAX,
    G_OAY,
    G_OCX,
    G_OCY,
    G_RA,
    G_RC,
    G_SIN,
    G_W,
    G_YC,
    P_C,
    P_FX,
    P_FY,
    P_G,
    P_HC,
    P_I,
    P_K,
    P_M,
    P_MODEL,
    P_MU,
    P_VEPS,
)

# Environment features a contact can lie on.
F_TOP = 1
F_ARC_A = 2
F_CHAMFER = 3
F_ARC_C = 4
F_WALL = 5
F_BOTTOM = 6

# Per-sample contact labels.
LABEL_NONE = 0
LABEL_CHAMFER = 1
LABEL_ROUNDED_C = 2
LABEL_OTHER = 3

# Peg corners in body coordinates, as multiples of (w/2, L/2):
# 0 bottom-left, 1 bottom-right, 2 top-right, 3 top-left.
CORNER_SX = (-1.0, 1.0, 1.0, -1.0)
CORNER_SY = (-1.0, -1.0, 1.0, 1.0)
# Peg sides 0 bottom, 1 right, 2 top, 3 left: the corners at u = 0 and u = length.
_SIDE_START = (0, 1, 3, 0)
_SIDE_END = (1, 2, 2, 3)


@njit(cache=True)
def _sd_left(g, px, py):
    """Signed distance of a point to the left block (negative inside), m.

    Returns ``(sd, nx, ny, feature)`` with ``(nx, ny)`` the outward unit normal at the
    nearest surface point. Inside the cone of a rounded edge the distance is to the
    arc; elsewhere the largest line distance, which is exact near the surface. With a
    sharp ``A`` (``radius_a = 0``) its cone holds only outside points, whose distance
    is to the point ``A``; inside, the largest line distance is exact.
    """
    s = g[G_SIN]
    c = g[G_COS]
    # Rounded A: between the top normal (0, 1) and the chamfer normal (s, c).
    vx = px - g[G_OAX]
    vy = py - g[G_OAY]
    if vx >= 0.0 and vx * c - vy * s <= 0.0:
        r = math.sqrt(vx * vx + vy * vy)
        if r > 0.0:
            return r - g[G_RA], vx / r, vy / r, F_ARC_A
        return -g[G_RA], s, c, F_ARC_A
    # Rounded C: between the chamfer normal (s, c) and the wall normal (1, 0).
    vx = px - g[G_OCX]
    vy = py - g[G_OCY]
    if vy >= 0.0 and vy * s - vx * c <= 0.0:
        r = math.sqrt(vx * vx + vy * vy)
        if r > 0.0:
            return r - g[G_RC], vx / r, vy / r, F_ARC_C
        return -g[G_RC], s, c, F_ARC_C
    d_top = py
    d_ch = s * px + c * py - g[G_CCH]
    d_wall = px + g[G_A]
    if d_top >= d_ch and d_top >= d_wall:
        return d_top, 0.0, 1.0, F_TOP
    if d_ch >= d_wall:
        return d_ch, s, c, F_CHAMFER
    return d_wall, 1.0, 0.0, F_WALL


@njit(cache=True)
def sd_block(g, block, px, py):
    """``_sd_left`` for block 0 (left), 1 (right, the mirror image) or 2 (hole bottom)."""
    if block == 0:
        return _sd_left(g, px, py)
    if block == 1:
        sd, nx, ny, f = _sd_left(g, -px, py)
        return sd, -nx, ny, f
    return py + g[G_D], 0.0, 1.0, F_BOTTOM


@njit(cache=True)
def inside_lines(g, block, px, py):
    """Cheap necessary condition for the point to be inside ``block``.

    The roundings only remove material, so a point outside any of a block's bounding
    lines is outside the block.
    """
    if block == 2:
        return py + g[G_D] < 0.0
    x = px if block == 0 else -px
    return py < 0.0 and x + g[G_A] < 0.0 and g[G_SIN] * x + g[G_COS] * py < g[G_CCH]


@njit(cache=True)
def edge_disk(g, j):
    """Rounded edge ``j`` (0 A left, 1 C left, 2 A right, 3 C right): centre, radius.

    A sharp ``A`` is a disc of radius 0: its centre is the vertex.
    """
    if j == 0:
        return g[G_OAX], g[G_OAY], g[G_RA]
    if j == 1:
        return g[G_OCX], g[G_OCY], g[G_RC]
    if j == 2:
        return -g[G_OAX], g[G_OAY], g[G_RA]
    return -g[G_OCX], g[G_OCY], g[G_RC]


@njit(cache=True)
def peg_side(g, k, xi_x, xi_y):
    """A point ``xi`` (body frame) against peg side ``k`` (0 bottom, 1 right, 2 top, 3 left).

    Returns ``(d, u, length, mx, my, tx, ty, s_axis)``: signed distance of ``xi`` from
    the side line (positive outside), its position along the side from the side's first
    corner, the side length, the outward normal ``m`` and tangent ``t`` (``du/dxi``), and
    the distance along the peg axis from the bottom face, all body frame, m.
    """
    hw = 0.5 * g[G_W]
    hl = 0.5 * g[G_L]
    if k == 0:
        return -xi_y - hl, xi_x + hw, g[G_W], 0.0, -1.0, 1.0, 0.0, 0.0
    if k == 1:
        u = xi_y + hl
        return xi_x - hw, u, g[G_L], 1.0, 0.0, 0.0, 1.0, u
    if k == 2:
        return xi_y - hl, xi_x + hw, g[G_W], 0.0, 1.0, 1.0, 0.0, g[G_L]
    u = xi_y + hl
    return -xi_x - hw, u, g[G_L], -1.0, 0.0, 0.0, 1.0, u


@njit(cache=True)
def _smoothstep(z):
    """Quintic ramp 0 -> 1 on [0, 1] (C2) and its derivative."""
    if z <= 0.0:
        return 0.0, 0.0
    if z >= 1.0:
        return 1.0, 0.0
    return z * z * z * (10.0 + z * (-15.0 + 6.0 * z)), 30.0 * z * z * (1.0 - z) * (1.0 - z)


@njit(cache=True)
def _window(u, length, fade):
    """Weight of a disc-on-side contact at ``u`` along a side of ``length``, and dW/du.

    ``fade`` is the geometry's ``side_fade``; ``PegConfig`` keeps it below a quarter of
    the shorter side, so the two ramps never overlap.
    """
    s0, d0 = _smoothstep(u / fade)
    s1, d1 = _smoothstep((length - u) / fade)
    return s0 * s1, (d0 * s1 - s0 * d1) / fade


@njit(cache=True)
def disk_side_active(g, d, u, length, delta):
    """Does the disc (centre at distance ``d`` from the side line, foot at ``u``) press
    into this side?

    Only the side the disc centre is nearest to counts: ``d > -w/2`` rules out the far
    side, and a centre inside the peg (``d < 0``: a sharp ``A``, or a rounding pushed in
    deeper than its radius) counts for this side only while the side is nearer than
    the two sides meeting it (``-d < u`` and ``-d < length - u``); otherwise a vertex
    just inside the bottom face would also press, with a window barely above zero, on
    the whole width of a side wall. A centre outside (``d >= 0``) always passes these.
    """
    return (
        delta > 0.0 and d > -0.5 * g[G_W] and u > 0.0 and u < length and -d < u and -d < length - u
    )


@njit(cache=True)
def normal_force(p, delta, ddelta):
    """Normal force magnitude, N, clamped so contact never pulls."""
    if p[P_MODEL] == 0.0:
        n = p[P_K] * delta + p[P_C] * ddelta
    else:
        n = p[P_K] * delta * (1.0 + p[P_HC] * ddelta)
    return n if n > 0.0 else 0.0


@njit(cache=True)
def rhs(g, p, y, out):
    """Time derivative of the state ``y`` (6,) written into ``out`` (6,)."""
    cth = math.cos(y[2])
    sth = math.sin(y[2])
    vx, vy, om = y[3], y[4], y[5]
    hw = 0.5 * g[G_W]
    hl = 0.5 * g[G_L]
    k = p[P_K]
    mu = p[P_MU]
    veps = p[P_VEPS]
    fx = 0.0
    fy = 0.0
    tq = 0.0
    for i in range(4):
        bx = CORNER_SX[i] * hw
        by = CORNER_SY[i] * hl
        rx = cth * bx - sth * by
        ry = sth * bx + cth * by
        px = y[0] + rx
        py = y[1] + ry
        vpx = vx - om * ry
        vpy = vy + om * rx
        for block in range(3):
            if not inside_lines(g, block, px, py):
                continue
            sd, nx, ny, _ = sd_block(g, block, px, py)
            if sd >= 0.0:
                continue
            n = normal_force(p, -sd, -(nx * vpx + ny * vpy))
            ft = -mu * n * math.tanh((nx * vpy - ny * vpx) / veps)
            cfx = n * nx - ft * ny
            cfy = n * ny + ft * nx
            fx += cfx
            fy += cfy
            tq += rx * cfy - ry * cfx
    # Peg velocity in the body frame, R^T v.
    vbx = cth * vx + sth * vy
    vby = -sth * vx + cth * vy
    for j in range(4):
        ox, oy, r = edge_disk(g, j)
        dx = ox - y[0]
        dy = oy - y[1]
        xi_x = cth * dx + sth * dy
        xi_y = -sth * dx + cth * dy
        if abs(xi_x) > hw + r or abs(xi_y) > hl + r:
            continue
        for side in range(4):
            d, u, length, mx, my, tx, ty, _ = peg_side(g, side, xi_x, xi_y)
            delta = r - d
            if not disk_side_active(g, d, u, length, delta):
                continue
            w, dw = _window(u, length, g[G_FADE])
            qx = xi_x - d * mx
            qy = xi_y - d * my
            vqx = vbx - om * qy
            vqy = vby + om * qx
            n = normal_force(p, delta, mx * vqx + my * vqy)
            ft = -mu * w * n * math.tanh((tx * vqx + ty * vqy) / veps)
            # Along the normal: -W N (spring inside N); along the side: the window's
            # slope (gradient of W k delta^2 / 2, acting at xi) and friction (at q).
            grad_t = dw * 0.5 * k * delta * delta
            fnx = -w * n * mx
            fny = -w * n * my
            bfx = fnx + (grad_t + ft) * tx
            bfy = fny + (grad_t + ft) * ty
            tq += (xi_x * fny - xi_y * fnx) + grad_t * (xi_x * ty - xi_y * tx)
            tq += ft * (qx * ty - qy * tx)
            fx += cth * bfx - sth * bfy
            fy += sth * bfx + cth * bfy
    out[0] = vx
    out[1] = vy
    out[2] = om
    # The input force acts at the centre of mass: no moment.
    out[3] = (fx + p[P_FX]) / p[P_M]
    out[4] = (fy + p[P_FY]) / p[P_M] - p[P_G]
    out[5] = tq / p[P_I]


@njit(cache=True)
def _contact_potential(g, p, y):
    """Elastic energy stored in all contacts, J."""
    cth = math.cos(y[2])
    sth = math.sin(y[2])
    hw = 0.5 * g[G_W]
    hl = 0.5 * g[G_L]
    e = 0.0
    for i in range(4):
        bx = CORNER_SX[i] * hw
        by = CORNER_SY[i] * hl
        px = y[0] + cth * bx - sth * by
        py = y[1] + sth * bx + cth * by
        for block in range(3):
            sd, _, _, _ = sd_block(g, block, px, py)
            if sd < 0.0:
                e += 0.5 * p[P_K] * sd * sd
    for j in range(4):
        ox, oy, r = edge_disk(g, j)
        dx = ox - y[0]
        dy = oy - y[1]
        xi_x = cth * dx + sth * dy
        xi_y = -sth * dx + cth * dy
        for side in range(4):
            d, u, length, _, _, _, _, _ = peg_side(g, side, xi_x, xi_y)
            delta = r - d
            if disk_side_active(g, d, u, length, delta):
                w, _ = _window(u, length, g[G_FADE])
                e += 0.5 * p[P_K] * w * delta * delta
    return e


@njit(cache=True)
def gap_lower_bound(g, y):
    """Lower bound on the gap between peg and environment, m (<= 0 when touching)."""
    cth = math.cos(y[2])
    sth = math.sin(y[2])
    hw = 0.5 * g[G_W]
    hl = 0.5 * g[G_L]
    gap = np.inf
    for i in range(4):
        bx = CORNER_SX[i] * hw
        by = CORNER_SY[i] * hl
        px = y[0] + cth * bx - sth * by
        py = y[1] + sth * bx + cth * by
        for block in range(3):
            sd, _, _, _ = sd_block(g, block, px, py)
            gap = min(gap, sd)
    for j in range(4):
        ox, oy, r = edge_disk(g, j)
        dx = ox - y[0]
        dy = oy - y[1]
        ex = max(abs(cth * dx + sth * dy) - hw, 0.0)
        ey = max(abs(-sth * dx + cth * dy) - hl, 0.0)
        gap = min(gap, math.sqrt(ex * ex + ey * ey) - r)
    return gap


@njit(cache=True)
def _merge(tag, new):
    return new if tag == 0 or tag == new else LABEL_OTHER


@njit(cache=True)
def _sample_info(g, y):
    """Contact summary of one state.

    Returns ``(label, two_point, depth, penetration)``: the contact label; whether the
    peg touches the hole (rounded C or wall) on both sides; the largest distance along
    the peg axis from its bottom face to such a hole contact, m; the deepest
    penetration, m. A non-finite pose (a diverged prediction) gives
    ``(0, False, nan, nan)``.
    """
    if not (math.isfinite(y[0]) and math.isfinite(y[1]) and math.isfinite(y[2])):
        return LABEL_NONE, False, np.nan, np.nan
    cth = math.cos(y[2])
    sth = math.sin(y[2])
    hw = 0.5 * g[G_W]
    hl = 0.5 * g[G_L]
    tags = np.zeros(4, dtype=np.int64)
    n_side_points = 0
    hole_left = False
    hole_right = False
    depth = -np.inf
    pen = 0.0
    for i in range(4):
        bx = CORNER_SX[i] * hw
        by = CORNER_SY[i] * hl
        px = y[0] + cth * bx - sth * by
        py = y[1] + sth * bx + cth * by
        for block in range(3):
            sd, _, _, f = sd_block(g, block, px, py)
            if sd >= 0.0:
                continue
            pen = max(pen, -sd)
            if f == F_CHAMFER:
                tags[i] = _merge(tags[i], LABEL_CHAMFER)
            elif f == F_ARC_C:
                tags[i] = _merge(tags[i], LABEL_ROUNDED_C)
            else:
                tags[i] = LABEL_OTHER
            if block < 2 and (f == F_ARC_C or f == F_WALL):
                depth = max(depth, (by + hl))
                if block == 0:
                    hole_left = True
                else:
                    hole_right = True
    for j in range(4):
        ox, oy, r = edge_disk(g, j)
        dx = ox - y[0]
        dy = oy - y[1]
        xi_x = cth * dx + sth * dy
        xi_y = -sth * dx + cth * dy
        is_c = j == 1 or j == 3
        for side in range(4):
            d, u, length, _, _, _, _, s_axis = peg_side(g, side, xi_x, xi_y)
            delta = r - d
            if not disk_side_active(g, d, u, length, delta):
                continue
            pen = max(pen, delta)
            if is_c:
                depth = max(depth, s_axis)
                if j == 1:
                    hole_left = True
                else:
                    hole_right = True
            new = LABEL_ROUNDED_C if is_c else LABEL_OTHER
            # Within half a fade length of a corner the disc touches the corner region:
            # one contact point with that corner, not a second one.
            if u < 0.5 * g[G_FADE]:
                tags[_SIDE_START[side]] = _merge(tags[_SIDE_START[side]], new)
            elif length - u < 0.5 * g[G_FADE]:
                tags[_SIDE_END[side]] = _merge(tags[_SIDE_END[side]], new)
            else:
                n_side_points += 1
    n_points = n_side_points
    single = LABEL_NONE
    for i in range(4):
        if tags[i] != 0:
            n_points += 1
            single = tags[i]
    if n_points == 0:
        label = LABEL_NONE
    elif n_points == 1 and n_side_points == 0:
        label = single
    else:
        label = LABEL_OTHER
    two_point = hole_left and hole_right
    if not two_point:
        depth = np.nan
    return label, two_point, depth, pen


@njit(cache=True, parallel=True)
def sample_info_batch(g, x, labels, two_point, depth, pen):
    """``_sample_info`` over states ``x`` (n, 6), filling the (n,) outputs."""
    for i in prange(x.shape[0]):
        lab, tp, dep, pe = _sample_info(g, x[i])
        labels[i] = lab
        two_point[i] = tp
        depth[i] = dep
        pen[i] = pe


@njit(cache=True)
def _bottom_corners_in_hole(g, y):
    """Both bottom corners below the level of C and the centre between the walls."""
    cth = math.cos(y[2])
    sth = math.sin(y[2])
    hw = 0.5 * g[G_W]
    hl = 0.5 * g[G_L]
    for i in range(2):
        py = y[1] + sth * CORNER_SX[i] * hw - cth * hl
        if not py < g[G_YC]:
            return False
    return abs(y[0]) < g[G_A]


@njit(cache=True)
def rhs_batch(g, p, x, out):
    """``rhs`` over states ``x`` (n, 6) into ``out`` (n, 6)."""
    for i in range(x.shape[0]):
        rhs(g, p, x[i], out[i])


@njit(cache=True)
def energy_batch(g, p, x, out):
    """Kinetic + gravitational + contact energy of states ``x`` (n, 6) into ``out`` (n,), J."""
    m = p[P_M]
    for i in range(x.shape[0]):
        y = x[i]
        kin = 0.5 * m * (y[3] * y[3] + y[4] * y[4]) + 0.5 * p[P_I] * y[5] * y[5]
        out[i] = kin + m * p[P_G] * y[1] + _contact_potential(g, p, y)


@njit(cache=True)
def inserted_batch(g, x, out):
    """``_bottom_corners_in_hole`` over states ``x`` (n, 6) into ``out`` (n,)."""
    for i in range(x.shape[0]):
        out[i] = _bottom_corners_in_hole(g, x[i])


@njit(cache=True)
def sd_batch(g, pts, out_sd, out_n, out_f):
    """Signed distance of points (n, 2) to the whole environment: min over blocks."""
    for i in range(pts.shape[0]):
        best = np.inf
        for block in range(3):
            sd, nx, ny, f = sd_block(g, block, pts[i, 0], pts[i, 1])
            if sd < best:
                best = sd
                out_n[i, 0] = nx
                out_n[i, 1] = ny
                out_f[i] = f
        out_sd[i] = best
