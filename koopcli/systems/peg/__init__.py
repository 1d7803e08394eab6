"""Dynamic peg insertion on a chamfer (paper section V): one package, one job per module.

``system`` (the :class:`Peg` and its params), ``geometry`` (shape and physics slots),
``contact`` (contact kinematics and forces), ``jacobian`` (their analytic Jacobian),
``rodas``/``flight``/``integrate`` (the compiled integrator and exact free flight),
``metrics`` (contact labels, two-point contact, energy), ``task`` (the study's task
windows and outcomes), ``outcomes`` (phases), ``dopri`` (the explicit reference
integrator kept for comparison).
"""

from koopcli.systems.peg.geometry import PegGeometry, PegPhysics, chamfer_outline
from koopcli.systems.peg.metrics import (
    contact_labels,
    first_two_point_depth,
    is_inserted,
    mechanical_energy,
    penetration_depth,
    signed_distance,
    state_derivative,
    two_point_contact,
)
from koopcli.systems.peg.system import Peg, PegConfig, geometry_from_config, physics_from_config

__all__ = [
    "Peg",
    "PegConfig",
    "PegGeometry",
    "PegPhysics",
    "chamfer_outline",
    "contact_labels",
    "first_two_point_depth",
    "geometry_from_config",
    "is_inserted",
    "mechanical_energy",
    "penetration_depth",
    "physics_from_config",
    "signed_distance",
    "state_derivative",
    "two_point_contact",
]
