"""Dormand-Prince 5(4) for peg drops: an explicit reference for the Rosenbrock fast path.

Not part of koopcli: ``benchmarks/bench_peg.py`` times it against
:mod:`koopcli.systems.peg.rodas` and ``tests/test_peg_dynamics.py`` checks that the two
agree. Explicit, so during impacts and sustained wedging its step is bounded by the
friction regularisation's stiffness (``mu N / (v_eps m_eff)`` up to ~1e6/s).

Compiled with ``cache=True`` (cache in ``benchmarks/reference/__pycache__``); numba's
cache does not see edits to the peg kernels it calls: after changing them delete
``__pycache__/*.nb[ic]`` here too.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from koopcli.systems.peg.contact import rhs
from koopcli.systems.peg.flight import ballistic, free_for
from koopcli.systems.peg.integrate import STATUS_MESSAGES, IntegrationError

# Tableau: Hairer, Norsett & Wanner, Solving ODEs I, Table II.5.2.
_A21 = 1.0 / 5.0
_A31, _A32 = 3.0 / 40.0, 9.0 / 40.0
_A41, _A42, _A43 = 44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0
_A51, _A52, _A53, _A54 = 19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, -212.0 / 729.0
_A61, _A62, _A63 = 9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0
_A64, _A65 = 49.0 / 176.0, -5103.0 / 18656.0
_B1, _B3, _B4, _B5, _B6 = 35.0 / 384.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0
_E1, _E3, _E4 = 71.0 / 57600.0, -71.0 / 16695.0, 71.0 / 1920.0
_E5, _E6, _E7 = -17253.0 / 339200.0, 22.0 / 525.0, -1.0 / 40.0

_SAFETY = 0.9
_FAC_MIN = 0.2
_FAC_MAX = 5.0
# The Kelvin-Voigt damper switches on with a jump in force at first touch; a step
# straddling it has error ~ h * jump whatever the order, so a step this short is taken
# whatever its error estimate (its error is then ~1e-9 m/s at most).
_H_MIN = 1e-13


@njit(cache=True)
def dopri_one(g, p, x0, t, rtol, atol, max_steps, out, stats):
    """Integrate one drop from ``x0`` (6,) onto the grid ``t`` (n,) into ``out`` (n, 6).

    ``rtol`` is scalar, ``atol`` per state component (6,).

    Steps end on every output time, so none is longer than the output interval.
    ``stats`` (4,) receives RHS evaluations, accepted steps, rejected steps and
    ballistic intervals. Returns 0, or 2 if ``max_steps`` ran out, 3 if non-finite.
    """
    n = 6
    y = x0.copy()
    ynew = np.empty(n)
    ytmp = np.empty(n)
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    k5 = np.empty(n)
    k6 = np.empty(n)
    k7 = np.empty(n)
    out[0] = y
    h = t[1] - t[0]
    err_old = 1e-4
    n_rhs = 0
    n_acc = 0
    n_rej = 0
    n_free = 0
    status = 0
    have_k1 = False
    tcur = t[0]
    for m in range(1, t.shape[0]):
        t_end = t[m]
        dt_out = t_end - tcur
        if free_for(g, p, y, dt_out):
            ballistic(p, y, dt_out, ynew)
            y[:] = ynew
            tcur = t_end
            out[m] = y
            have_k1 = False
            n_free += 1
            continue
        if not have_k1:
            rhs(g, p, y, k1)
            n_rhs += 1
            have_k1 = True
        rejected = False
        while tcur < t_end and status == 0:
            if n_acc + n_rej >= max_steps:
                status = 2
                break
            last = False
            hs = h
            if hs >= t_end - tcur:
                hs = t_end - tcur
                last = True
            for i in range(n):
                ytmp[i] = y[i] + hs * _A21 * k1[i]
            rhs(g, p, ytmp, k2)
            for i in range(n):
                ytmp[i] = y[i] + hs * (_A31 * k1[i] + _A32 * k2[i])
            rhs(g, p, ytmp, k3)
            for i in range(n):
                ytmp[i] = y[i] + hs * (_A41 * k1[i] + _A42 * k2[i] + _A43 * k3[i])
            rhs(g, p, ytmp, k4)
            for i in range(n):
                ytmp[i] = y[i] + hs * (_A51 * k1[i] + _A52 * k2[i] + _A53 * k3[i] + _A54 * k4[i])
            rhs(g, p, ytmp, k5)
            for i in range(n):
                ytmp[i] = y[i] + hs * (
                    _A61 * k1[i] + _A62 * k2[i] + _A63 * k3[i] + _A64 * k4[i] + _A65 * k5[i]
                )
            rhs(g, p, ytmp, k6)
            for i in range(n):
                ynew[i] = y[i] + hs * (
                    _B1 * k1[i] + _B3 * k3[i] + _B4 * k4[i] + _B5 * k5[i] + _B6 * k6[i]
                )
            rhs(g, p, ynew, k7)
            n_rhs += 6
            err = 0.0
            for i in range(n):
                e = hs * (
                    _E1 * k1[i]
                    + _E3 * k3[i]
                    + _E4 * k4[i]
                    + _E5 * k5[i]
                    + _E6 * k6[i]
                    + _E7 * k7[i]
                )
                sc = atol[i] + rtol * max(abs(y[i]), abs(ynew[i]))
                err += (e / sc) * (e / sc)
            err = math.sqrt(err / n)
            if not math.isfinite(err):
                err = 1e10
            if err <= 1.0 or hs <= _H_MIN:
                # Gustafsson PI controller; no growth right after a rejection.
                fac = _FAC_MAX
                if err > 0.0:
                    fac = _SAFETY * err ** (-0.7 / 5.0) * err_old ** (0.4 / 5.0)
                fac = min(_FAC_MAX, max(_FAC_MIN, fac))
                if rejected:
                    fac = min(fac, 1.0)
                err_old = max(err, 1e-4)
                tcur = t_end if last else tcur + hs
                for i in range(n):
                    y[i] = ynew[i]
                    k1[i] = k7[i]
                n_acc += 1
                rejected = False
                # A step shortened to land on t_end says nothing about the next one.
                if not (last and hs < h):
                    h = hs * fac
            else:
                h = hs * max(_FAC_MIN, _SAFETY * err ** (-0.2))
                n_rej += 1
                rejected = True
        if status != 0:
            break
        # Growth during a free flight must not carry over past one output interval.
        h = min(h, dt_out)
        for i in range(n):
            if not math.isfinite(y[i]):
                status = 3
        out[m] = y
        if status != 0:
            break
    stats[0], stats[1], stats[2], stats[3] = n_rhs, n_acc, n_rej, n_free
    return status


@njit(cache=True, parallel=True)
def _dopri_batch(g, p, x0, t, rtol, atol, max_steps, out, stats, status):
    for i in prange(x0.shape[0]):
        status[i] = dopri_one(g, p, x0[i], t, rtol, atol, max_steps, out[i], stats[i])


def integrate_dopri(
    g: np.ndarray,
    p: np.ndarray,
    x0: np.ndarray,
    t: np.ndarray,
    rtol: float,
    atol: float | np.ndarray,
    max_steps: int = 2_000_000,
    stats: np.ndarray | None = None,
) -> np.ndarray:
    """Integrate drops ``x0`` (n_traj, 6) onto ``t`` (n_steps,) in parallel.

    Arguments and result as for :func:`koopcli.systems.peg.integrate.integrate_fast`
    (without its progress callback); returns (n_traj, n_steps, 6).
    """
    atol = np.ascontiguousarray(np.broadcast_to(np.asarray(atol, dtype=np.float64), (6,)))
    x0 = np.ascontiguousarray(x0, dtype=np.float64)
    t = np.ascontiguousarray(t, dtype=np.float64)
    out = np.empty((x0.shape[0], t.shape[0], 6))
    st = np.zeros((x0.shape[0], 4), dtype=np.int64)
    status = np.zeros(x0.shape[0], dtype=np.int64)
    _dopri_batch(g, p, x0, t, rtol, atol, max_steps, out, st, status)
    bad = np.flatnonzero(status)
    if bad.size:
        i = int(bad[0])
        raise IntegrationError(
            f"peg drop {i} (x0={x0[i].tolist()}) failed in Dormand-Prince: "
            f"{STATUS_MESSAGES[int(status[i])]}"
        )
    if stats is not None:
        stats[...] = st
    return out
