"""Geometry and physics parameters of the peg-on-a-chamfer system (paper section V).

Frame: the vertical plane, ``x`` horizontal with the hole axis at ``x = 0``, ``y`` up
with the flat top surface at ``y = 0``; gravity along ``-y``. The peg is a rectangle of
width ``w`` (body ``x``) and length ``L`` (body ``y``); its pose is the centre of mass
``(x, y)`` and the tilt ``theta`` (rad, counter-clockwise, ``0`` = upright).

Each side of the hole is one convex block bounded by the top surface, the chamfer and
the vertical hole wall. The chamfer angle is measured **from the horizontal**: it runs
from its outer point ``A`` (on the top surface, ``chamfer_width`` out from the hole
edge) down to point ``C`` at the hole edge, ``chamfer_width * tan(angle)`` below the
top. The convex edge ``C`` is rounded (radius ``radius_c`` > 0, Fig. 4) so the contact
normal turns smoothly there; ``A`` is rounded too by default (``radius_a``) so a peg
landing near ``A`` sees no jump either, but may be sharp (``radius_a = 0``, as in
Fig. 4): the normal of a peg corner then jumps from the top's to the chamfer's across
the bisector at ``A``, and ``A`` pushes into a peg side as a vertex. A flat hole bottom
lies ``hole_depth`` below the top surface.

A rounded edge (a disc of radius ``r``, a point for a sharp ``A``) pressing into a flat
peg side pushes with the full ``k d`` until the contact comes within ``side_fade`` of a
peg corner, where its force fades out and the corner's own contact takes over. A rigid
rounded ``C`` at depth ``d`` in a side meets the peg corner itself when the contact is
about ``sqrt(2 r_C d)`` (0.05-0.3 mm for d = 1e-6 to 5e-5 m) from it, hence the default fade
of 0.2 mm.

The numba kernels read these parameters from flat float64 arrays; the ``G_*`` and
``P_*`` constants are the slots. The physics array also carries the input force
``(P_FX, P_FY)`` at the centre of mass, constant over one integration (zero-order hold).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np

ContactModel = Literal["kelvin_voigt", "hunt_crossley"]

# Slots of the geometry array (all lengths in m).
G_W = 0  # peg width
G_L = 1  # peg length
G_A = 2  # half width of the hole, (w + clearance) / 2
G_B = 3  # horizontal width of the chamfer
G_SIN = 4  # sin(chamfer angle); the chamfer's outward normal is (sin, cos) on the left
G_COS = 5
G_CCH = 6  # chamfer line of the left block: sin * x + cos * y = G_CCH
G_RA = 7
G_RC = 8
G_OAX = 9  # centre of the rounding at A, left block
G_OAY = 10
G_OCX = 11  # centre of the rounding at C, left block
G_OCY = 12
G_D = 13  # hole depth below the top surface
G_YC = 14  # height of the sharp point C
G_FADE = 15  # length over which a disc-on-side contact fades out at a peg corner
G_N = 16

# Slots of the physics array.
P_M = 0  # kg
P_I = 1  # kg m^2, about the centre of mass
P_K = 2  # N/m
P_C = 3  # N s/m (Kelvin-Voigt)
P_MODEL = 4  # 0 Kelvin-Voigt, 1 Hunt-Crossley
P_HC = 5  # s/m (Hunt-Crossley)
P_MU = 6
P_VEPS = 7  # m/s
P_G = 8  # m/s^2
P_FX = 9  # N, input force at the centre of mass, held over a segment (see below)
P_FY = 10  # N
P_N = 11

# No input force is stored as -0.0, the exact additive identity (x + -0.0 == x for every
# x, -0.0 included; +0.0 would turn a -0.0 velocity into +0.0): the forced kernels then
# do the very same arithmetic as without an input, bit for bit.
NO_FORCE = -0.0

_MODEL_CODES: dict[str, int] = {"kelvin_voigt": 0, "hunt_crossley": 1}


@dataclass(frozen=True)
class PegGeometry:
    """Shape of the peg and of the chamfered hole, SI units.

    Parameters
    ----------
    peg_width, peg_length : float
        Peg width ``w`` and length ``L``, m.
    clearance : float
        Hole width minus peg width, m (> 0).
    chamfer_width : float
        Horizontal extent of each chamfer, from ``C`` out to ``A``, m.
    chamfer_angle : float
        Chamfer angle from the horizontal, rad, in (0, pi/2).
    radius_a, radius_c : float
        Rounding radii of the convex edges ``A`` (>= 0; 0 is a sharp edge) and ``C``
        (> 0), m.
    hole_depth : float
        Depth of the flat hole bottom below the top surface, m.
    side_fade : float
        Distance from a peg corner over which a rounded edge pressing into the peg
        side fades out, m (> 0); see the module docstring.
    """

    peg_width: float = 0.02
    peg_length: float = 0.06
    clearance: float = 1e-3
    chamfer_width: float = 5e-3
    chamfer_angle: float = math.radians(50.0)
    radius_a: float = 1e-3
    radius_c: float = 1e-3
    hole_depth: float = 0.04
    side_fade: float = 2e-4

    def __post_init__(self) -> None:
        if not self.radius_a >= 0.0:
            raise ValueError(f"radius_a={self.radius_a} m must be >= 0 (0: a sharp A)")
        if not self.radius_c > 0.0:
            raise ValueError(f"radius_c={self.radius_c} m must be > 0")
        if not self.side_fade > 0.0:
            raise ValueError(f"side_fade={self.side_fade} m must be > 0")

    @classmethod
    def from_attrs(cls, attrs: dict[str, Any]) -> PegGeometry:
        """Rebuild from :meth:`to_attrs` output (extra keys are ignored).

        A field missing from ``attrs`` (written before the field existed, e.g.
        ``side_fade``) takes its default.
        """
        return cls(**{k: float(attrs[k]) for k in cls.__dataclass_fields__ if k in attrs})

    def to_attrs(self) -> dict[str, Any]:
        """Plain-JSON description: the fields plus derived points, all python floats."""
        out: dict[str, Any] = {k: float(v) for k, v in asdict(self).items()}
        out["chamfer_angle_convention"] = "from the horizontal, rad"
        out["frame"] = "hole axis x=0, top surface y=0, y up, gravity -y"
        out["hole_half_width"] = float(self.half_hole)
        out["chamfer_depth"] = float(self.chamfer_depth)
        out["point_A_left"] = [float(-(self.half_hole + self.chamfer_width)), 0.0]
        out["point_C_left"] = [float(-self.half_hole), float(-self.chamfer_depth)]
        out["point_A_right"] = [float(self.half_hole + self.chamfer_width), 0.0]
        out["point_C_right"] = [float(self.half_hole), float(-self.chamfer_depth)]
        out["min_two_point_depth"] = float(self.min_two_point_depth)
        return out

    @property
    def half_hole(self) -> float:
        """Half the hole width, ``(w + clearance) / 2``, m."""
        return 0.5 * (self.peg_width + self.clearance)

    @property
    def chamfer_depth(self) -> float:
        """Depth of ``C`` below the top surface, m."""
        return self.chamfer_width * math.tan(self.chamfer_angle)

    @property
    def min_two_point_depth(self) -> float:
        """Shortest insertion depth at which a two-point contact fits, m.

        A peg of width ``w`` touching both sides of a hole of width ``W`` needs
        ``sqrt(W**2 - w**2)`` of its length inside (Whitney's jamming geometry).
        """
        hole = self.peg_width + self.clearance
        return math.sqrt(hole * hole - self.peg_width * self.peg_width)

    def tangent_lengths(self) -> tuple[float, float]:
        """Distances from the sharp points ``A`` and ``C`` to where their roundings start, m."""
        turn_a = self.chamfer_angle
        turn_c = 0.5 * math.pi - self.chamfer_angle
        return self.radius_a * math.tan(0.5 * turn_a), self.radius_c * math.tan(0.5 * turn_c)

    def rounding_centres(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """Centres of the roundings at ``A`` and ``C`` of the left block, m.

        With ``radius_a = 0`` the centre at ``A`` is the sharp point ``A`` itself.
        """
        s, c = math.sin(self.chamfer_angle), math.cos(self.chamfer_angle)
        a = self.half_hole
        cch = -(a + self.chamfer_width) * s
        # Each centre sits one radius inside both lines that meet at its edge.
        oay = -self.radius_a
        oax = (cch - self.radius_a - c * oay) / s
        ocx = -a - self.radius_c
        ocy = (cch - self.radius_c - s * ocx) / c
        return (oax, oay), (ocx, ocy)

    def as_array(self) -> np.ndarray:
        """Flat float64 array read by the numba kernels, shape (G_N,)."""
        g = np.zeros(G_N, dtype=np.float64)
        s, c = math.sin(self.chamfer_angle), math.cos(self.chamfer_angle)
        (oax, oay), (ocx, ocy) = self.rounding_centres()
        g[G_W] = self.peg_width
        g[G_L] = self.peg_length
        g[G_A] = self.half_hole
        g[G_B] = self.chamfer_width
        g[G_SIN] = s
        g[G_COS] = c
        g[G_CCH] = -(self.half_hole + self.chamfer_width) * s
        g[G_RA] = self.radius_a
        g[G_RC] = self.radius_c
        g[G_OAX], g[G_OAY] = oax, oay
        g[G_OCX], g[G_OCY] = ocx, ocy
        g[G_D] = self.hole_depth
        g[G_YC] = -self.chamfer_depth
        g[G_FADE] = self.side_fade
        return g


@dataclass(frozen=True)
class PegPhysics:
    """Mass and contact law of the peg, SI units.

    Parameters
    ----------
    mass : float
        Peg mass, kg; the inertia is ``mass * (w**2 + L**2) / 12``.
    stiffness : float
        Contact spring, N/m.
    damping : float
        Kelvin-Voigt contact damper, N s/m.
    contact_model : {"kelvin_voigt", "hunt_crossley"}
        Normal law ``max(0, k d + c dd)`` or ``max(0, k d (1 + alpha dd))``, with
        penetration ``d`` (m) and its rate ``dd`` (m/s).
    hunt_crossley_damping : float
        ``alpha`` of the Hunt-Crossley law, s/m.
    friction_coefficient : float
        Coulomb ``mu``; friction is ``-mu N tanh(v_slip / friction_velocity)``.
    friction_velocity : float
        Slip speed over which friction builds up, m/s.
    gravity : float
        Gravitational acceleration along ``-y``, m/s^2.
    """

    mass: float = 0.1
    stiffness: float = 1e6
    damping: float = 200.0
    contact_model: ContactModel = "kelvin_voigt"
    hunt_crossley_damping: float = 1.5
    friction_coefficient: float = 0.4
    friction_velocity: float = 1e-3
    gravity: float = 9.81

    def inertia(self, geometry: PegGeometry) -> float:
        """Moment of inertia about the centre of mass, kg m^2."""
        return self.mass * (geometry.peg_width**2 + geometry.peg_length**2) / 12.0

    def contact_period(self) -> float:
        """Period of the free contact oscillation ``2 pi sqrt(m / k)``, s."""
        return 2.0 * math.pi * math.sqrt(self.mass / self.stiffness)

    def as_array(self, geometry: PegGeometry) -> np.ndarray:
        """Flat float64 array read by the numba kernels, shape (P_N,)."""
        p = np.zeros(P_N, dtype=np.float64)
        p[P_M] = self.mass
        p[P_I] = self.inertia(geometry)
        p[P_K] = self.stiffness
        p[P_C] = self.damping
        p[P_MODEL] = _MODEL_CODES[self.contact_model]
        p[P_HC] = self.hunt_crossley_damping
        p[P_MU] = self.friction_coefficient
        p[P_VEPS] = self.friction_velocity
        p[P_G] = self.gravity
        p[P_FX] = NO_FORCE
        p[P_FY] = NO_FORCE
        return p


def with_input_force(p: np.ndarray, fx: float, fy: float) -> np.ndarray:
    """A copy of the physics array ``p`` (P_N,) with the input force ``(fx, fy)``, N,
    acting at the centre of mass (a zero component stored as :data:`NO_FORCE`)."""
    q = np.array(p, dtype=np.float64)
    q[P_FX] = fx if fx != 0.0 else NO_FORCE
    q[P_FY] = fy if fy != 0.0 else NO_FORCE
    return q


def _arc(cx: float, cy: float, r: float, a0: float, a1: float, n: int) -> np.ndarray:
    phi = np.linspace(a0, a1, n)
    return np.column_stack([cx + r * np.cos(phi), cy + r * np.sin(phi)])


def chamfer_outline(geometry: PegGeometry, n_arc: int = 64) -> dict[str, np.ndarray]:
    """Polylines of the environment surface for plotting, m.

    Parameters
    ----------
    geometry : PegGeometry
    n_arc : int
        Points per rounded edge (a sharp ``A`` gives ``n_arc`` copies of ``A``, so the
        layout of the polylines does not depend on the radii).

    Returns
    -------
    dict of str to ndarray
        ``"left"`` and ``"right"``: top surface (one peg width beyond ``A``), rounded
        ``A``, chamfer, rounded ``C`` and hole wall down to the bottom, each (n, 2),
        ordered from the outside in; ``"bottom"``: the hole bottom, (2, 2);
        ``"surface"``: the whole profile from left to right, (n, 2).
    """
    s, c = math.sin(geometry.chamfer_angle), math.cos(geometry.chamfer_angle)
    a = geometry.half_hole
    (oax, oay), (ocx, ocy) = geometry.rounding_centres()
    far = -(a + geometry.chamfer_width + geometry.peg_width)
    # Normal directions: top (0, 1) = pi/2; chamfer (s, c) = pi/2 - angle; wall (1, 0) = 0.
    phi_ch = math.atan2(c, s)
    arc_a = _arc(oax, oay, geometry.radius_a, 0.5 * math.pi, phi_ch, n_arc)
    arc_c = _arc(ocx, ocy, geometry.radius_c, phi_ch, 0.0, n_arc)
    left = np.vstack(
        [
            [[far, 0.0]],
            arc_a,
            arc_c,
            [[-a, -geometry.hole_depth]],
        ]
    )
    right = left * np.array([-1.0, 1.0])
    bottom = np.array([[-a, -geometry.hole_depth], [a, -geometry.hole_depth]])
    surface = np.vstack([left, right[::-1]])
    return {"left": left, "right": right, "bottom": bottom, "surface": surface}
