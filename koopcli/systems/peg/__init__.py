"""Dynamic peg insertion on a chamfer (paper section V): one package, one job per module.

``system`` (the :class:`Peg` and its params), ``geometry`` (shape and physics slots),
``contact`` (contact kinematics and forces, the right-hand side ``rhs``), ``jacobian``
(its analytic Jacobian ``rhs_jacobian``), ``rodas`` (the Rosenbrock integrator of one
drop), ``flight`` (exact free flight), ``forcing`` (one drop under a zero-order-hold
input force), ``integrate`` (many drops on all cores, and the scipy reference path),
``metrics`` (contact labels, two-point contact, energy), ``task`` (the study's task
windows and outcomes), ``outcomes`` (phases). The names below are the package's public surface;
the compiled kernels that the modules share are public in their modules.
"""

from typing import Any

from koopcli.systems.peg.geometry import PegGeometry, PegPhysics, chamfer_outline
from koopcli.systems.peg.system import Peg, PegConfig, geometry_from_config, physics_from_config

_METRICS = ("contact_labels", "first_two_point_depth", "is_inserted", "mechanical_energy",
            "penetration_depth", "signed_distance", "state_derivative", "two_point_contact")
"""Names of ``metrics`` (numba kernels), imported on first use: validating a peg's params
loads no numba."""


def __getattr__(name: str) -> Any:
    if name in _METRICS:
        from koopcli.systems.peg import metrics

        return getattr(metrics, name)
    raise AttributeError(f"module 'koopcli.systems.peg' has no attribute {name!r}")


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
