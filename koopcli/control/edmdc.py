"""EDMD with control (EDMDc): ``z_{t+1} = K z_t + B u_t``, ``x_t = C z_t``, ``z = lift(x)``.

``[K B]`` minimises ``sum ||z_{t+1} - K z_t - B u_t||^2`` plus the relative ridge of
:func:`koopcli.models.linear_fit.solve_koopman`, which solves it on the stacked regressor
``[z_t; u_t]`` (the Jacobi scaling makes ``ridge`` independent of the units of ``u``): the
train stage's EDMD with inputs. The lift is any fitted :class:`~koopcli.observables.Lift`
that starts with the state (as :func:`koopcli.observables.state_lift` builds), so
``C = [I 0]`` is exact.
"""

from __future__ import annotations

import numpy as np

from koopcli.models.base import LinearKoopman, TrainingSet
from koopcli.models.linear_fit import fit_edmd
from koopcli.observables import Lift


def controlled(model: LinearKoopman) -> LinearKoopman:
    """``model``, checked to have an input matrix ``B`` (EDMDc in the train stage, or a
    deep model's ``B``): what Koopman MPC plans with."""
    if model.B is None:
        raise ValueError("the model has no input matrix B (it was fitted without inputs)")
    return model


def fit_edmdc(lift: Lift, x: np.ndarray, u: np.ndarray, ridge: float) -> LinearKoopman:
    """EDMDc on ``lift`` over the pairs of trajectories ``x`` (n_traj, n_steps, n_state)
    driven by ``u`` (n_traj, n_steps - 1) or (n_traj, n_steps - 1, n_input): the study's
    own fit (:func:`koopcli.models.linear_fit.fit_edmd` with inputs), a
    :class:`LinearKoopman` with ``B``.

    ``ridge`` is relative (see :func:`solve_koopman`); 0 gives minimum-norm least squares.
    """
    x = np.asarray(x, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    if u.ndim == 2:
        u = u[..., None]
    if x.ndim != 3 or u.shape[:2] != (x.shape[0], x.shape[1] - 1):
        raise ValueError(
            f"x {x.shape} and u {u.shape} do not pair up: need x (n_traj, n_steps, n_state) "
            "and u (n_traj, n_steps - 1[, n_input]), one input per interval"
        )
    if x.shape[1] < 2:
        raise ValueError("the trajectories hold no consecutive pairs")
    return controlled(fit_edmd(lift, TrainingSet.full(x, u), ridge))
