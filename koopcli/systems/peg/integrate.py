"""Integration of many peg drops: the compiled fast path and the scipy reference path.

Fast path: one drop per numba thread (``prange``), each with its own adaptive
Rosenbrock integrator (:mod:`rodas`). Two safeguards:

* out of contact no step is longer than the output interval (in contact RODAS bounds
  instead how far a step moves the peg): after a long free flight a large step could
  carry a corner through the rounded tip at C without ever sampling a force;
* an output interval in which the peg provably cannot touch anything is advanced by
  the exact ballistic map (what a Runge-Kutta step would return up to round-off).

Reference path: ``scipy.integrate.solve_ivp`` per drop (LSODA or Radau) on the same
compiled right-hand side, with the analytic Jacobian (scipy's finite differences can
overflow after a long free flight, where the Jacobian's position columns vanish) and
the step capped at the output interval. (An explicit Dormand-Prince path, kept for
comparison, lives outside the package in ``benchmarks/reference/peg_dopri.py``.)

Both paths take an optional input force ``u`` (n_traj, n_steps - 1, 2), N, held over
each output interval: they integrate each run of equal inputs in one go with the force in
the physics array (:mod:`forcing`), so a zero input is the autonomous path bit for bit.

All kernels are compiled with ``cache=True``. numba's cache does not see edits to a
callee in another module: after changing ``contact``, ``jacobian``, ``flight``,
``rodas`` or ``forcing``, delete ``koopcli/systems/peg/__pycache__/*.nb[ic]`` or the
old kernels keep running.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numba import get_num_threads, njit, prange
from scipy.integrate import solve_ivp

from koopcli.systems.peg.contact import rhs
from koopcli.systems.peg.forcing import rodas_forced
from koopcli.systems.peg.geometry import with_input_force
from koopcli.systems.peg.jacobian import rhs_jacobian
from koopcli.systems.peg.rodas import rodas_one

STATUS_MESSAGES = {
    2: "it used up max_steps steps",
    3: "the state became non-finite",
}


class IntegrationError(RuntimeError):
    """A drop could not be integrated; the message says which and what to change."""


@njit(cache=True, parallel=True)
def _rodas_batch(g, p, x0, t, rtol, atol, max_steps, out, stats, status):
    for i in prange(x0.shape[0]):
        status[i] = rodas_one(g, p, x0[i], t, rtol, atol, max_steps, out[i], stats[i])


@njit(cache=True, parallel=True)
def _rodas_batch_forced(g, p, x0, t, u, rtol, atol, max_steps, out, stats, status):
    for i in prange(x0.shape[0]):
        status[i] = rodas_forced(g, p, x0[i], t, u[i], rtol, atol, max_steps, out[i], stats[i])


@njit(cache=True)
def _rhs_new(g, p, y):
    out = np.empty(6)
    rhs(g, p, y, out)
    return out


@njit(cache=True)
def _jac_new(g, p, y):
    f = np.empty(6)
    out = np.empty((6, 6))
    rhs_jacobian(g, p, y, f, out)
    return out


def integrate_fast(
    g: np.ndarray,
    p: np.ndarray,
    x0: np.ndarray,
    t: np.ndarray,
    rtol: float,
    atol: float | np.ndarray,
    progress: Callable[[int], None] | None = None,
    max_steps: int = 2_000_000,
    stats: np.ndarray | None = None,
    u: np.ndarray | None = None,
) -> np.ndarray:
    """Integrate many drops in parallel on all numba threads.

    Parameters
    ----------
    g, p : ndarray
        Geometry (G_N,) and physics (P_N,) arrays.
    x0 : ndarray, shape (n_traj, 6)
        Initial states.
    t : ndarray, shape (n_steps,)
        Increasing output times, s.
    rtol : float
        Relative tolerance of the local error estimate (RMS norm over the state).
    atol : float or ndarray, shape (6,)
        Absolute tolerance, SI units of each state component.
    progress : callable, optional
        Called with the number of drops just finished, after each chunk.
    max_steps : int
        Step budget per drop.
    stats : ndarray of int64, shape (n_traj, 4), optional
        Filled with RHS evaluations, accepted steps, rejected steps and ballistic
        intervals per drop.
    u : ndarray, shape (n_traj, n_steps - 1, 2), optional
        Input force ``(Fx, Fy)`` at the centre of mass, N, ``u[i, j]`` acting on
        ``[t_j, t_{j+1})`` (:func:`forcing.rodas_forced`); None: no input.

    Returns
    -------
    ndarray, shape (n_traj, n_steps, 6)
    """
    atol = np.ascontiguousarray(np.broadcast_to(np.asarray(atol, dtype=np.float64), (6,)))
    x0 = np.ascontiguousarray(x0, dtype=np.float64)
    t = np.ascontiguousarray(t, dtype=np.float64)
    if u is not None:
        u = np.ascontiguousarray(u, dtype=np.float64)
    n_traj = x0.shape[0]
    out = np.empty((n_traj, t.shape[0], 6))
    st = np.zeros((n_traj, 4), dtype=np.int64)
    status = np.zeros(n_traj, dtype=np.int64)
    # A few drops per thread per call: progress reports without idling threads long.
    chunk = max(1, 4 * get_num_threads())
    for lo in range(0, n_traj, chunk):
        hi = min(n_traj, lo + chunk)
        part = (out[lo:hi], st[lo:hi], status[lo:hi])
        if u is None:
            _rodas_batch(g, p, x0[lo:hi], t, rtol, atol, max_steps, *part)
        else:
            _rodas_batch_forced(g, p, x0[lo:hi], t, u[lo:hi], rtol, atol, max_steps, *part)
        bad = np.flatnonzero(status[lo:hi])
        if bad.size:
            i = lo + int(bad[0])
            raise IntegrationError(
                f"peg drop {i} (x0={x0[i].tolist()}) failed: "
                f"{STATUS_MESSAGES[int(status[i])]}; lower stiffness, raise "
                "friction_velocity or loosen rtol/atol"
            )
        if progress is not None:
            progress(hi - lo)
    if stats is not None:
        stats[...] = st
    return out


def input_runs(u: np.ndarray) -> list[tuple[int, int]]:
    """Runs of equal inputs in ``u`` (n_intervals, n_input): ``[a, b)`` interval indices."""
    jumps = np.flatnonzero(np.any(np.diff(u, axis=0) != 0.0, axis=1)) + 1
    edges = [0, *jumps.tolist(), u.shape[0]]
    return list(zip(edges[:-1], edges[1:], strict=True))


def _solve_ivp_one(
    g: np.ndarray,
    p: np.ndarray,
    y0: np.ndarray,
    t: np.ndarray,
    method: str,
    rtol: float,
    atol: np.ndarray,
    max_step: float,
) -> tuple[np.ndarray, int, str | None]:
    """One ``solve_ivp`` run from ``y0`` over the grid ``t``: states (n, 6), RHS
    evaluations and the failure message (None on success)."""

    def fun(_t: float, y: np.ndarray) -> np.ndarray:
        return _rhs_new(g, p, y)

    def jac(_t: float, y: np.ndarray) -> np.ndarray:
        return _jac_new(g, p, y)

    sol = solve_ivp(
        fun,
        (float(t[0]), float(t[-1])),
        y0,
        method=method,
        t_eval=t,
        rtol=rtol,
        atol=atol,
        max_step=max_step,
        jac=jac,
    )
    return sol.y.T, int(sol.nfev), None if sol.success else str(sol.message)


def integrate_reference(
    g: np.ndarray,
    p: np.ndarray,
    x0: np.ndarray,
    t: np.ndarray,
    method: str,
    rtol: float,
    atol: float | np.ndarray,
    progress: Callable[[int], None] | None = None,
    nfev: np.ndarray | None = None,
    u: np.ndarray | None = None,
) -> np.ndarray:
    """Integrate each drop with ``scipy.integrate.solve_ivp`` (slow; for checking).

    Parameters
    ----------
    method : {"LSODA", "Radau", "BDF"}
        Passed to ``solve_ivp``.
    nfev : ndarray, shape (n_traj,), optional
        Filled with right-hand-side evaluations per drop.
    u : ndarray, shape (n_traj, n_steps - 1, 2), optional
        Input force, N, zero-order hold: one ``solve_ivp`` per run of equal inputs.

    Other parameters and the return value are as for :func:`integrate_fast`.
    """
    x0 = np.atleast_2d(np.asarray(x0, dtype=np.float64))
    t = np.ascontiguousarray(t, dtype=np.float64)
    atol = np.broadcast_to(np.asarray(atol, dtype=np.float64), (6,))
    out = np.empty((x0.shape[0], t.shape[0], 6))
    max_step = float(np.min(np.diff(t)))
    for i, y0 in enumerate(x0):
        runs = [(0, t.shape[0] - 1)] if u is None else input_runs(u[i])
        evaluations = 0
        for a, b in runs:
            q = p if u is None else with_input_force(p, float(u[i, a, 0]), float(u[i, a, 1]))
            start = y0 if a == 0 else out[i, a].copy()
            seg, n_eval, failure = _solve_ivp_one(
                g, q, start, t[a : b + 1], method, rtol, atol, max_step
            )
            if failure is not None:
                raise IntegrationError(
                    f"peg drop {i} failed in solve_ivp({method}) on [{t[a]:.4g}, {t[b]:.4g}] s:"
                    f" {failure}; try integrator='lsoda' or loosen rtol/atol"
                )
            # The first run keeps solve_ivp's own first sample (what the autonomous path
            # returns); a later one starts where the previous run ended.
            lo = 0 if a == 0 else 1
            out[i, a + lo : b + 1] = seg[lo:]
            evaluations += n_eval
        if nfev is not None:
            nfev[i] = evaluations
        if progress is not None:
            progress(1)
    return out
