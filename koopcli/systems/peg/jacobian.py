"""Analytic Jacobian of the peg's right-hand side (:func:`contact.rhs`).

The Rosenbrock fast path needs an exact Jacobian every step (its order conditions
assume one), and ``solve_ivp`` needs a trustworthy one: both call :func:`_jac`. It
differentiates the same contact terms as ``rhs``, term by term, one state column at a
time; ``tests/test_peg_contact.py`` checks it against central differences.

Notation as in ``rhs``: state ``(X, Y, theta, VX, VY, omega)``; for a corner contact the
corner offset ``r = R b``, point ``P = X + r`` with velocity ``vP = V + omega J r``
(``J`` the quarter turn), outward normal ``n`` with ``dn/dP = (I - n n^T) / rho`` on a
rounded edge (``rho`` the distance of ``P`` from the rounding's centre) and zero on a
flat; for a disc-on-side contact the disc centre in the body frame ``xi = R^T (O - X)``,
with ``dxi/dtheta = -J xi``, and the window of length ``side_fade``. A sharp ``A``
(radius 0) never holds a corner inside its cone, and as a vertex on a side it is a
disc of radius 0: neither needs a curvature.
"""

from __future__ import annotations

import math

from numba import njit

from koopcli.systems.peg.contact import (
    CORNER_SX,
    CORNER_SY,
    F_ARC_A,
    F_ARC_C,
    disk_side_active,
    edge_disk,
    inside_lines,
    normal_force,
    peg_side,
    sd_block,
)
from koopcli.systems.peg.geometry import (
    G_FADE,
    G_L,
    G_RA,
    G_RC,
    G_W,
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


@njit(cache=True)
def _smoothstep2(z):
    """Quintic ramp, its first and second derivatives."""
    if z <= 0.0 or z >= 1.0:
        return (0.0 if z <= 0.0 else 1.0), 0.0, 0.0
    s = z * z * z * (10.0 + z * (-15.0 + 6.0 * z))
    d1 = 30.0 * z * z * (1.0 - z) * (1.0 - z)
    d2 = 60.0 * z * (1.0 - z) * (1.0 - 2.0 * z)
    return s, d1, d2


@njit(cache=True)
def _window2(u, length, fade):
    """Window ``W(u)`` of ``contact._window`` with ``W'`` and ``W''``."""
    s0, a0, b0 = _smoothstep2(u / fade)
    s1, a1, b1 = _smoothstep2((length - u) / fade)
    w = s0 * s1
    dw = (a0 * s1 - s0 * a1) / fade
    ddw = (b0 * s1 - 2.0 * a0 * a1 + s0 * b1) / (fade * fade)
    return w, dw, ddw


@njit(cache=True)
def _normal_force_grad(p, delta, ddelta):
    """Partial derivatives of the (unclamped) normal force w.r.t. delta and its rate."""
    if p[P_MODEL] == 0.0:
        return p[P_K], p[P_C]
    return p[P_K] * (1.0 + p[P_HC] * ddelta), p[P_K] * delta * p[P_HC]


@njit(cache=True)
def rhs_jacobian(g, p, y, f, jac):
    """Right-hand side ``f`` (6,) and its Jacobian ``jac`` (6, 6) at the state ``y`` (6,).

    ``f`` equals ``contact.rhs`` up to round-off; computing both in one pass
    shares the contact geometry.
    """
    for i in range(6):
        for j in range(6):
            jac[i, j] = 0.0
    jac[0, 3] = 1.0
    jac[1, 4] = 1.0
    jac[2, 5] = 1.0
    cth = math.cos(y[2])
    sth = math.sin(y[2])
    vx, vy, om = y[3], y[4], y[5]
    hw = 0.5 * g[G_W]
    hl = 0.5 * g[G_L]
    mu = p[P_MU]
    veps = p[P_VEPS]
    k = p[P_K]
    inv_m = 1.0 / p[P_M]
    inv_i = 1.0 / p[P_I]
    fx_all = 0.0
    fy_all = 0.0
    tq_all = 0.0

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
            sd, nx, ny, feature = sd_block(g, block, px, py)
            if sd >= 0.0:
                continue
            delta = -sd
            ddelta = -(nx * vpx + ny * vpy)
            n = normal_force(p, delta, ddelta)
            dn_dd, dn_ddd = _normal_force_grad(p, delta, ddelta)
            if n <= 0.0:
                dn_dd = 0.0
                dn_ddd = 0.0
            tx, ty = -ny, nx
            vt = tx * vpx + ty * vpy
            th = math.tanh(vt / veps)
            sech2 = 1.0 - th * th
            ft = -mu * n * th
            fx = n * nx + ft * tx
            fy = n * ny + ft * ty
            fx_all += fx
            fy_all += fy
            tq_all += rx * fy - ry * fx
            # Inside a rounding's cone rho = r - delta is the distance from its centre
            # (positive except at the centre itself; a sharp A's cone holds no inside point).
            curv = 0.0
            if feature == F_ARC_A or feature == F_ARC_C:
                rho = (g[G_RA] if feature == F_ARC_A else g[G_RC]) - delta
                if rho > 0.0:
                    curv = 1.0 / rho
            for col in range(6):
                # dP, dvP, dr for this state column.
                dpx = 1.0 if col == 0 else (-ry if col == 2 else 0.0)
                dpy = 1.0 if col == 1 else (rx if col == 2 else 0.0)
                if col == 2:
                    dvx, dvy = -om * rx, -om * ry
                elif col == 3:
                    dvx, dvy = 1.0, 0.0
                elif col == 4:
                    dvx, dvy = 0.0, 1.0
                elif col == 5:
                    dvx, dvy = -ry, rx
                else:
                    dvx, dvy = 0.0, 0.0
                drx = -ry if col == 2 else 0.0
                dry = rx if col == 2 else 0.0
                # dn = (I - n n^T) dP / rho on a rounded edge.
                npd = nx * dpx + ny * dpy
                dnx = curv * (dpx - nx * npd)
                dny = curv * (dpy - ny * npd)
                dtx, dty = -dny, dnx
                d_delta = -npd
                d_ddelta = -(dnx * vpx + dny * vpy) - (nx * dvx + ny * dvy)
                d_vt = dtx * vpx + dty * vpy + tx * dvx + ty * dvy
                d_n = dn_dd * d_delta + dn_ddd * d_ddelta
                d_ft = -mu * (th * d_n + n * sech2 * d_vt / veps)
                dfx = nx * d_n + n * dnx + tx * d_ft + ft * dtx
                dfy = ny * d_n + n * dny + ty * d_ft + ft * dty
                jac[3, col] += dfx * inv_m
                jac[4, col] += dfy * inv_m
                jac[5, col] += (drx * fy + rx * dfy - dry * fx - ry * dfx) * inv_i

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
            w, dw, ddw = _window2(u, length, g[G_FADE])
            qx = xi_x - d * mx
            qy = xi_y - d * my
            vqx = vbx - om * qy
            vqy = vby + om * qx
            ddelta = mx * vqx + my * vqy
            n = normal_force(p, delta, ddelta)
            dn_dd, dn_ddd = _normal_force_grad(p, delta, ddelta)
            if n <= 0.0:
                dn_dd = 0.0
                dn_ddd = 0.0
            vt = tx * vqx + ty * vqy
            th = math.tanh(vt / veps)
            sech2 = 1.0 - th * th
            wn = w * n
            ft = -mu * wn * th
            grad_t = dw * 0.5 * k * delta * delta
            bfx = -wn * mx + (grad_t + ft) * tx
            bfy = -wn * my + (grad_t + ft) * ty
            fwx = cth * bfx - sth * bfy
            fwy = sth * bfx + cth * bfy
            xi_m = xi_x * my - xi_y * mx
            xi_t = xi_x * ty - xi_y * tx
            q_t = qx * ty - qy * tx
            fx_all += fwx
            fy_all += fwy
            tq_all += -wn * xi_m + grad_t * xi_t + ft * q_t
            for col in range(6):
                if col == 0:
                    dxx, dxy = -cth, sth
                elif col == 1:
                    dxx, dxy = -sth, -cth
                elif col == 2:
                    dxx, dxy = xi_y, -xi_x
                else:
                    dxx, dxy = 0.0, 0.0
                if col == 2:
                    dvbx, dvby = vby, -vbx
                elif col == 3:
                    dvbx, dvby = cth, -sth
                elif col == 4:
                    dvbx, dvby = sth, cth
                else:
                    dvbx, dvby = 0.0, 0.0
                dom = 1.0 if col == 5 else 0.0
                d_d = mx * dxx + my * dxy
                d_delta = -d_d
                d_u = tx * dxx + ty * dxy
                dqx = tx * d_u
                dqy = ty * d_u
                dvqx = dvbx - dom * qy - om * dqy
                dvqy = dvby + dom * qx + om * dqx
                d_ddelta = mx * dvqx + my * dvqy
                d_vt = tx * dvqx + ty * dvqy
                d_n = dn_dd * d_delta + dn_ddd * d_ddelta
                d_wn = dw * d_u * n + w * d_n
                d_ft = -mu * (th * d_wn + wn * sech2 * d_vt / veps)
                d_grad = 0.5 * k * delta * (ddw * delta * d_u + 2.0 * dw * d_delta)
                dbfx = -mx * d_wn + tx * (d_grad + d_ft)
                dbfy = -my * d_wn + ty * (d_grad + d_ft)
                dfx = cth * dbfx - sth * dbfy
                dfy = sth * dbfx + cth * dbfy
                if col == 2:
                    # d(R)/dtheta R^T F = J F.
                    dfx -= fwy
                    dfy += fwx
                dtq = -d_wn * xi_m - wn * (dxx * my - dxy * mx)
                dtq += d_grad * xi_t + grad_t * (dxx * ty - dxy * tx)
                dtq += d_ft * q_t + ft * (dqx * ty - dqy * tx)
                jac[3, col] += dfx * inv_m
                jac[4, col] += dfy * inv_m
                jac[5, col] += dtq * inv_i
    f[0] = vx
    f[1] = vy
    f[2] = om
    # The input force is constant in the state: it enters f, not the Jacobian.
    f[3] = (fx_all + p[P_FX]) * inv_m
    f[4] = (fy_all + p[P_FY]) * inv_m - p[P_G]
    f[5] = tq_all * inv_i
