"""Phases of a peg drop from its contact labels (errors are also scored per phase).

Outcomes (inserted, wedged, not inserted) and their comparison are in :mod:`task`.
"""

from __future__ import annotations

import numpy as np


def contact_phases(contact: np.ndarray) -> dict[str, np.ndarray]:
    """Masks (n_traj, n_steps) from true contact labels (n_traj, n_steps).

    ``free_flight``: before the first contact; ``in_contact``: a label > 0;
    ``after_first_impact``: every sample from the first contact on.
    """
    touching = contact > 0
    started = np.cumsum(touching, axis=1) > 0
    return {
        "free_flight": ~started,
        "in_contact": touching,
        "after_first_impact": started,
    }
