"""One peg drop under a zero-order-hold input force: one integration per run of equal
inputs.

``u[j]`` (N) acts on ``[t_j, t_{j+1})``; a piecewise-constant excitation holds each level
for hundreds of output intervals, so the integrator restarts only where the force jumps,
from the state the previous run ended on. The force of a run goes into the physics
array's ``P_FX, P_FY`` slots, so the right-hand side, its Jacobian and the ballistic
shortcut are the kernels of the autonomous drop; with a zero input the one run is the
autonomous integration itself, bit for bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from koopcli.systems.peg.geometry import NO_FORCE, P_FX, P_FY
from koopcli.systems.peg.rodas import rodas_one


@njit(cache=True)
def set_input_force(p, fx, fy):
    """Write the input force ``(fx, fy)`` (N) into the physics array ``p`` in place."""
    p[P_FX] = fx if fx != 0.0 else NO_FORCE
    p[P_FY] = fy if fy != 0.0 else NO_FORCE


@njit(cache=True)
def run_end(u, a):
    """End (exclusive) of the run of intervals equal to ``u[a]`` in ``u`` (n, 2)."""
    b = a + 1
    while b < u.shape[0] and u[b, 0] == u[a, 0] and u[b, 1] == u[a, 1]:
        b += 1
    return b


@njit(cache=True)
def rodas_forced(g, p, x0, t, u, rtol, atol, max_steps, out, stats):
    """:func:`rodas.rodas_one` for one drop under the inputs ``u`` (n - 1, 2), N.

    ``x0`` (6,), ``t`` (n,), ``out`` (n, 6); ``stats`` (4,) sums over the runs and
    ``max_steps`` bounds the whole drop. Returns rodas_one's status (0 on success).
    """
    q = p.copy()
    st = np.zeros(4, dtype=np.int64)
    for i in range(4):
        stats[i] = 0
    out[0] = x0
    a = 0
    status = 0
    while a < u.shape[0]:
        b = run_end(u, a)
        set_input_force(q, u[a, 0], u[a, 1])
        left = max_steps - (stats[1] + stats[2])
        # rodas_one copies its start before writing out[0]: out[a] may be its start.
        status = rodas_one(g, q, out[a], t[a : b + 1], rtol, atol, left, out[a : b + 1], st)
        for i in range(4):
            stats[i] += st[i]
        if status != 0:
            break
        a = b
    return status
