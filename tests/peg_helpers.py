"""Helpers shared by the peg test modules: a finite-difference Jacobian and the
Dormand-Prince reference integrator, which lives outside the package in
``benchmarks/reference/`` (imported as ``reference.peg_dopri``, the name
``benchmarks/bench_peg.py`` sees it under, so both share one numba cache)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from koopcli.systems.peg.contact import rhs

_BENCHMARKS = str(Path(__file__).resolve().parents[1] / "benchmarks")
if _BENCHMARKS not in sys.path:
    sys.path.append(_BENCHMARKS)

from reference.peg_dopri import integrate_dopri  # noqa: E402

__all__ = ["fd_jacobian", "integrate_dopri"]


def fd_jacobian(g: np.ndarray, p: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Central-difference Jacobian (6, 6) of the peg's right-hand side at state ``y``."""
    jac = np.empty((6, 6))
    fp, fm = np.empty(6), np.empty(6)
    for j in range(6):
        h = 1e-10 if j < 3 else 1e-9
        yp, ym = y.copy(), y.copy()
        yp[j] += h
        ym[j] -= h
        rhs(g, p, yp, fp)
        rhs(g, p, ym, fm)
        jac[:, j] = (fp - fm) / (2 * h)
    return jac
