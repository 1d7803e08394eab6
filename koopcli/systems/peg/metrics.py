"""Pure functions of peg states: contact labels, insertion metrics, energy.

They take states of any origin, simulated or predicted by a Koopman model, as arrays
whose last axis is ``(x, y, theta, xdot, ydot, thetadot)`` (m, m, rad, m/s, m/s,
rad/s), and the :class:`~koopcli.systems.peg.geometry.PegGeometry` they live in.

Contact labels (int8): 0 no contact; 1 a single peg corner on the chamfer face AC;
2 a single contact at a rounded C, by a peg corner (or the side within half the geometry's
``side_fade`` of one); 3 anything else: the top surface, A, hole wall or bottom, a
rounded C pressing into the middle of a peg side, or two or more contact points. A state
with a non-finite pose (a diverged prediction) gets label 0, no two-point contact and
NaN penetration.
"""

from __future__ import annotations

import numpy as np

from koopcli.systems.peg.contact import (
    energy_batch,
    inserted_batch,
    rhs_batch,
    sample_info_batch,
    sd_batch,
)
from koopcli.systems.peg.geometry import PegGeometry, PegPhysics


def _flat_states(x: np.ndarray) -> tuple[np.ndarray, tuple[int, ...]]:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim < 1 or x.shape[-1] != 6:
        raise ValueError(f"peg states need a last axis of length 6, got shape {x.shape}")
    return np.ascontiguousarray(x.reshape(-1, 6)), x.shape[:-1]


def _sample_info(geometry: PegGeometry, x: np.ndarray):
    flat, lead = _flat_states(x)
    n = flat.shape[0]
    labels = np.empty(n, dtype=np.int8)
    two_point = np.empty(n, dtype=np.bool_)
    depth = np.empty(n, dtype=np.float64)
    pen = np.empty(n, dtype=np.float64)
    sample_info_batch(geometry.as_array(), flat, labels, two_point, depth, pen)
    return (
        labels.reshape(lead),
        two_point.reshape(lead),
        depth.reshape(lead),
        pen.reshape(lead),
    )


def contact_labels(geometry: PegGeometry, x: np.ndarray) -> np.ndarray:
    """Contact label of each state (see the module docstring).

    Parameters
    ----------
    geometry : PegGeometry
    x : ndarray, shape (..., 6)
        States.

    Returns
    -------
    ndarray of int8, shape (...)
    """
    return _sample_info(geometry, x)[0]


def penetration_depth(geometry: PegGeometry, x: np.ndarray) -> np.ndarray:
    """Deepest penetration of peg and environment in each state, m, shape (...)."""
    return _sample_info(geometry, x)[3]


def two_point_contact(geometry: PegGeometry, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Whether each state touches the hole (rounded C or wall) on both sides.

    Returns
    -------
    flag : ndarray of bool, shape (...)
    depth : ndarray of float64, shape (...)
        Insertion depth of the two-point contact: the distance along the peg axis from
        its bottom face to the highest of those contacts, m; NaN where ``flag`` is false.
    """
    _, flag, depth, _ = _sample_info(geometry, x)
    return flag, depth


def first_two_point_depth(geometry: PegGeometry, x_traj: np.ndarray) -> np.ndarray:
    """Insertion depth at the first two-point contact of each trajectory.

    Parameters
    ----------
    geometry : PegGeometry
    x_traj : ndarray, shape (n_traj, n_steps, 6)

    Returns
    -------
    ndarray of float64, shape (n_traj,)
        Depth in m (see :func:`two_point_contact`); NaN where no two-point contact.
    """
    x_traj = np.asarray(x_traj)
    if x_traj.ndim != 3:
        raise ValueError(f"x_traj must have shape (n_traj, n_steps, 6), got {x_traj.shape}")
    flag, depth = two_point_contact(geometry, x_traj)
    first = np.argmax(flag, axis=1)
    rows = np.arange(x_traj.shape[0])
    return np.where(flag[rows, first], depth[rows, first], np.nan)


def is_inserted(geometry: PegGeometry, x_traj: np.ndarray) -> np.ndarray:
    """Whether each trajectory ends with the peg in the hole.

    Inserted means, at the last sample, both bottom corners below the level of point C
    and the centre of mass between the hole walls.

    Parameters
    ----------
    geometry : PegGeometry
    x_traj : ndarray, shape (n_traj, n_steps, 6)

    Returns
    -------
    ndarray of bool, shape (n_traj,)
    """
    x_traj = np.asarray(x_traj)
    if x_traj.ndim != 3:
        raise ValueError(f"x_traj must have shape (n_traj, n_steps, 6), got {x_traj.shape}")
    last, _ = _flat_states(x_traj[:, -1, :])
    out = np.empty(last.shape[0], dtype=np.bool_)
    inserted_batch(geometry.as_array(), last, out)
    return out


def mechanical_energy(geometry: PegGeometry, physics: PegPhysics, x: np.ndarray) -> np.ndarray:
    """Kinetic + gravitational (zero at ``y = 0``) + contact-spring energy, J, shape (...)."""
    flat, lead = _flat_states(x)
    out = np.empty(flat.shape[0])
    energy_batch(geometry.as_array(), physics.as_array(geometry), flat, out)
    return out.reshape(lead)


def state_derivative(geometry: PegGeometry, physics: PegPhysics, x: np.ndarray) -> np.ndarray:
    """Right-hand side of the equations of motion, shape (..., 6), SI units."""
    flat, lead = _flat_states(x)
    out = np.empty_like(flat)
    rhs_batch(geometry.as_array(), physics.as_array(geometry), flat, out)
    return out.reshape(*lead, 6)


def signed_distance(
    geometry: PegGeometry, points: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Signed distance of points to the environment (negative inside the solid).

    Parameters
    ----------
    geometry : PegGeometry
    points : ndarray, shape (..., 2)
        Positions, m.

    Returns
    -------
    sd : ndarray, shape (...)
        Signed distance, m; exact outside the solid and, inside, for depths below the
        rounding radii.
    normal : ndarray, shape (..., 2)
        Outward unit normal at the nearest surface point.
    feature : ndarray of int64, shape (...)
        1 top, 2 rounded A, 3 chamfer, 4 rounded C, 5 wall, 6 bottom.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.shape[-1] != 2:
        raise ValueError(f"points need a last axis of length 2, got shape {pts.shape}")
    lead = pts.shape[:-1]
    flat = np.ascontiguousarray(pts.reshape(-1, 2))
    sd = np.empty(flat.shape[0])
    normal = np.empty((flat.shape[0], 2))
    feature = np.empty(flat.shape[0], dtype=np.int64)
    sd_batch(geometry.as_array(), flat, sd, normal, feature)
    return sd.reshape(lead), normal.reshape(*lead, 2), feature.reshape(lead)
