"""Rosenbrock method RODAS (order 4, embedded 3, L-stable) for one peg drop.

The fast path's integrator. Contact makes the drop stiff in two ways: during an impact
the friction regularisation contributes ``mu N / (v_eps m_eff)`` ~ 1e6/s, and a peg
wedged in the hole keeps tens of newtons of normal force, so the same term stays at
~1e5/s for the rest of the drop. An explicit method must crawl through both; RODAS is
L-stable, so while the peg rests or creeps its step is set by accuracy alone. Each
step costs one analytic Jacobian, six right-hand sides and one 3x3 factorisation (the
Jacobian's position rows are ``[0 I]``, so the 6x6 stage systems reduce to 3x3).
Hairer & Wanner, Solving ODEs II, section IV.7; coefficients of ``rodas.f`` (METH 1)
with its order-3 dense output.

Step-size rules, besides the error estimate:

* out of contact, a step ends on or before the next output time, so it never exceeds
  the output interval and output intervals stay aligned for the ballistic shortcut;
* in contact, a step may span several output times (which are filled from the dense
  output) but moves no point of the peg further than 5% of the shortest length over
  which a contact force turns or fades (:func:`feature_length`), so no corner can
  skip across a rounded edge, nor a contact across a side's fade, between force
  evaluations.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from koopcli.systems.peg.contact import rhs
from koopcli.systems.peg.flight import ballistic, free_for
from koopcli.systems.peg.geometry import G_FADE, G_L, G_RA, G_RC, G_W
from koopcli.systems.peg.jacobian import rhs_jacobian

_GAMMA = 0.25
_A21 = 1.544
_A31, _A32 = 0.9466785280815826, 0.2557011698983284
_A41, _A42, _A43 = 3.314825187068521, 2.896124015972201, 0.9986419139977817
_A51, _A52, _A53, _A54 = (
    1.221224509226641,
    6.019134481288629,
    12.53708332932087,
    -0.6878860361058950,
)
_C21 = -5.6688
_C31, _C32 = -2.430093356833875, -0.2063599157091915
_C41, _C42, _C43 = -0.1073529058151375, -9.594562251023355, -20.47028614809616
_C51, _C52, _C53, _C54 = (
    7.496443313967647,
    -10.24680431464352,
    -33.99990352819905,
    11.70890893206160,
)
_C61, _C62, _C63, _C64, _C65 = (
    8.083246795921522,
    -7.981132988064893,
    -31.52159432874371,
    16.31930543123136,
    -6.058818238834054,
)

_D21, _D22, _D23, _D24, _D25 = (
    10.12623508344586,
    -7.487995877610167,
    -34.80091861555747,
    -7.992771707568823,
    1.025137723295662,
)
_D31, _D32, _D33, _D34, _D35 = (
    -0.6762803392801253,
    6.087714651680015,
    16.43084320892478,
    24.76722511418386,
    -6.594389125716872,
)

_SAFETY = 0.9
_FAC_MIN = 0.2
_FAC_MAX = 5.0
# A step straddling the Kelvin-Voigt damper's switch-on has error ~ h * jump whatever
# the order; a step this short is taken whatever its error estimate.
_H_MIN = 1e-13
# Longest step, in output intervals, and largest move of a peg point per step in
# contact, as a fraction of feature_length.
_H_MAX_INTERVALS = 50.0
_MOVE_FRACTION = 0.05


@njit(cache=True)
def feature_length(g):
    """Shortest length over which a contact force turns or fades, m.

    A corner crossing a rounded edge of radius ``r`` sees its normal turn over an arc
    of length ~``r``; a disc sliding along a peg side sees its weight fade over
    ``side_fade``. Those are what a step must not jump across unseen. A sharp ``A``
    (``radius_a = 0``) has no such length: its normal jumps across the bisector
    whatever the step, and the error estimate shortens the step over the jump as over
    the damper's switch-on. So ``radius_a`` counts only when positive (``radius_c`` and
    ``side_fade`` are always positive).
    """
    length = min(g[G_RC], g[G_FADE])
    if g[G_RA] > 0.0:
        length = min(length, g[G_RA])
    return length


@njit(cache=True)
def _factor(jac, diag, s, piv):
    """Factor the reduced stage matrix ``S = diag I - B - A / diag`` (3, 3) in place.

    ``jac = [[0, I], [A, B]]``; the full stage matrix is ``diag I - jac``.
    """
    for i in range(3):
        for j in range(3):
            s[i, j] = -jac[3 + i, 3 + j] - jac[3 + i, j] / diag
        s[i, i] += diag
    for k in range(3):
        p = k
        big = abs(s[k, k])
        for i in range(k + 1, 3):
            if abs(s[i, k]) > big:
                big = abs(s[i, k])
                p = i
        piv[k] = p
        if p != k:
            for j in range(3):
                tmp = s[k, j]
                s[k, j] = s[p, j]
                s[p, j] = tmp
        for i in range(k + 1, 3):
            s[i, k] /= s[k, k]
            for j in range(k + 1, 3):
                s[i, j] -= s[i, k] * s[k, j]


@njit(cache=True)
def _solve(jac, diag, s, piv, b):
    """Solve ``(diag I - jac) x = b`` (6,) in place, with ``S`` from :func:`_factor`."""
    # Velocity block: S x2 = b2 + A b1 / diag; then x1 = (b1 + x2) / diag.
    r0 = b[3] + (jac[3, 0] * b[0] + jac[3, 1] * b[1] + jac[3, 2] * b[2]) / diag
    r1 = b[4] + (jac[4, 0] * b[0] + jac[4, 1] * b[1] + jac[4, 2] * b[2]) / diag
    r2 = b[5] + (jac[5, 0] * b[0] + jac[5, 1] * b[1] + jac[5, 2] * b[2]) / diag
    p = piv[0]
    if p == 1:
        r0, r1 = r1, r0
    elif p == 2:
        r0, r2 = r2, r0
    if piv[1] == 2:
        r1, r2 = r2, r1
    r1 -= s[1, 0] * r0
    r2 -= s[2, 0] * r0 + s[2, 1] * r1
    r2 /= s[2, 2]
    r1 = (r1 - s[1, 2] * r2) / s[1, 1]
    r0 = (r0 - s[0, 1] * r1 - s[0, 2] * r2) / s[0, 0]
    b[0] = (b[0] + r0) / diag
    b[1] = (b[1] + r1) / diag
    b[2] = (b[2] + r2) / diag
    b[3] = r0
    b[4] = r1
    b[5] = r2


@njit(cache=True)
def rodas_one(g, p, x0, t, rtol, atol, max_steps, out, stats):
    """Integrate one drop from ``x0`` (6,) onto the grid ``t`` (n,) into ``out`` (n, 6).

    The right-hand side and its Jacobian are ``contact.rhs`` and
    ``jacobian.rhs_jacobian``, imported rather than passed in: numba 0.68 cannot cache
    a kernel that takes or passes a jitted function as an argument (the dispatcher is
    keyed by a per-process id), so every run would recompile the integrator.
    ``rtol`` is scalar, ``atol`` per state component (6,).

    ``stats`` (4,) receives RHS evaluations, accepted steps, rejected steps and
    ballistic intervals. Returns 0, or 2 if ``max_steps`` ran out, 3 if non-finite.
    """
    n = 6
    n_t = t.shape[0]
    y = x0.copy()
    f0 = np.empty(n)
    jac = np.empty((n, n))
    s = np.empty((3, 3))
    piv = np.empty(3, dtype=np.int64)
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    k5 = np.empty(n)
    k6 = np.empty(n)
    arg = np.empty(n)
    ynew = np.empty(n)
    out[0] = y
    dt0 = t[1] - t[0]
    h = dt0
    h_cap = _H_MAX_INTERVALS * dt0
    move = _MOVE_FRACTION * feature_length(g)
    half_diagonal = 0.5 * math.sqrt(g[G_W] * g[G_W] + g[G_L] * g[G_L])
    err_old = 1e-4
    n_rhs = 0
    n_acc = 0
    n_rej = 0
    n_free = 0
    status = 0
    tcur = t[0]
    m = 1
    aligned = True
    fresh = False
    rejected = False
    touching = False
    while m < n_t:
        if aligned and free_for(g, p, y, t[m] - tcur):
            ballistic(p, y, t[m] - tcur, ynew)
            y[:] = ynew
            tcur = t[m]
            out[m] = y
            m += 1
            n_free += 1
            fresh = False
            continue
        if n_acc + n_rej >= max_steps:
            status = 2
            break
        if not fresh:
            rhs_jacobian(g, p, y, f0, jac)
            n_rhs += 1
            # Only contact forces depend on the state: a zero force Jacobian means
            # nothing is touching (or only pressing with zero force).
            touching = False
            for i in range(3, 6):
                for j in range(6):
                    if jac[i, j] != 0.0:
                        touching = True
            fresh = True
        if touching:
            speed = math.sqrt(y[3] * y[3] + y[4] * y[4]) + abs(y[5]) * half_diagonal
            h_lim = min(h_cap, move / speed) if speed > 0.0 else h_cap
            t_land = t[n_t - 1]
        else:
            h_lim = np.inf
            t_land = t[m]
        # A step reaching t_land ends on it exactly (no round-off sliver left over).
        can_land = h_lim >= t_land - tcur
        if can_land:
            h_lim = t_land - tcur
        hs = h
        limited = False
        if hs >= h_lim:
            hs = h_lim
            limited = True
        diag = 1.0 / (_GAMMA * hs)
        _factor(jac, diag, s, piv)
        ih = 1.0 / hs
        for i in range(n):
            k1[i] = f0[i]
        _solve(jac, diag, s, piv, k1)
        for i in range(n):
            arg[i] = y[i] + _A21 * k1[i]
        rhs(g, p, arg, k2)
        for i in range(n):
            k2[i] += _C21 * k1[i] * ih
        _solve(jac, diag, s, piv, k2)
        for i in range(n):
            arg[i] = y[i] + _A31 * k1[i] + _A32 * k2[i]
        rhs(g, p, arg, k3)
        for i in range(n):
            k3[i] += (_C31 * k1[i] + _C32 * k2[i]) * ih
        _solve(jac, diag, s, piv, k3)
        for i in range(n):
            arg[i] = y[i] + _A41 * k1[i] + _A42 * k2[i] + _A43 * k3[i]
        rhs(g, p, arg, k4)
        for i in range(n):
            k4[i] += (_C41 * k1[i] + _C42 * k2[i] + _C43 * k3[i]) * ih
        _solve(jac, diag, s, piv, k4)
        for i in range(n):
            arg[i] = y[i] + _A51 * k1[i] + _A52 * k2[i] + _A53 * k3[i] + _A54 * k4[i]
        rhs(g, p, arg, k5)
        for i in range(n):
            k5[i] += (_C51 * k1[i] + _C52 * k2[i] + _C53 * k3[i] + _C54 * k4[i]) * ih
        _solve(jac, diag, s, piv, k5)
        # Stiffly accurate: stage 6 starts from the embedded solution arg + k5.
        for i in range(n):
            arg[i] += k5[i]
        rhs(g, p, arg, k6)
        for i in range(n):
            k6[i] += (_C61 * k1[i] + _C62 * k2[i] + _C63 * k3[i] + _C64 * k4[i] + _C65 * k5[i]) * ih
        _solve(jac, diag, s, piv, k6)
        n_rhs += 5
        err = 0.0
        for i in range(n):
            ynew[i] = arg[i] + k6[i]
            sc = atol[i] + rtol * max(abs(y[i]), abs(ynew[i]))
            err += (k6[i] / sc) * (k6[i] / sc)
        err = math.sqrt(err / n)
        if not math.isfinite(err):
            err = 1e10
        if err > 1.0 and hs > _H_MIN:
            # Same point: f0 and the Jacobian stay valid, only S is refactored.
            h = hs * max(_FAC_MIN, _SAFETY * err ** (-0.25))
            n_rej += 1
            rejected = True
            continue
        # Accepted. Gustafsson PI controller; no growth right after a rejection.
        fac = _FAC_MAX
        if err > 0.0:
            fac = _SAFETY * err ** (-0.7 / 4.0) * err_old ** (0.4 / 4.0)
        fac = min(_FAC_MAX, max(_FAC_MIN, fac))
        if rejected:
            fac = min(fac, 1.0)
        err_old = max(err, 1e-4)
        # A step cut short by a limit says nothing about growing the next one.
        h = min(h, hs * fac) if limited else hs * fac
        n_acc += 1
        rejected = False
        fresh = False
        t_new = t_land if limited and can_land else tcur + hs
        # Outputs inside the step from the dense output, the one it ends on exactly.
        while m < n_t and t[m] <= t_new:
            if t[m] == t_new:
                out[m] = ynew
            else:
                th = (t[m] - tcur) / hs
                for i in range(n):
                    c3 = _D21 * k1[i] + _D22 * k2[i] + _D23 * k3[i] + _D24 * k4[i] + _D25 * k5[i]
                    c4 = _D31 * k1[i] + _D32 * k2[i] + _D33 * k3[i] + _D34 * k4[i] + _D35 * k5[i]
                    out[m, i] = y[i] * (1.0 - th) + th * (ynew[i] + (1.0 - th) * (c3 + th * c4))
            m += 1
        aligned = t[m - 1] == t_new
        tcur = t_new
        for i in range(n):
            y[i] = ynew[i]
            if not math.isfinite(y[i]):
                status = 3
        if status != 0:
            break
    stats[0], stats[1], stats[2], stats[3] = n_rhs, n_acc, n_rej, n_free
    return status
