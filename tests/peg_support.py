"""Helpers shared by the peg test modules."""

from __future__ import annotations

import numpy as np

from koopcli.systems.peg.contact import _rhs


def fd_jacobian(g: np.ndarray, p: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Central-difference Jacobian (6, 6) of the peg's right-hand side at state ``y``."""
    jac = np.empty((6, 6))
    fp, fm = np.empty(6), np.empty(6)
    for j in range(6):
        h = 1e-10 if j < 3 else 1e-9
        yp, ym = y.copy(), y.copy()
        yp[j] += h
        ym[j] -= h
        _rhs(g, p, yp, fp)
        _rhs(g, p, ym, fm)
        jac[:, j] = (fp - fm) / (2 * h)
    return jac
