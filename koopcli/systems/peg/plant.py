"""The peg's true plant for closed loop: the simulator stepped one control interval at a
time for many runs at once, with the contact force it applies.

The input is ``(Fx, Fy)`` (N) at the centre of mass, held over each control interval ``dt``
(the Koopman models' step). A force at the centre of mass exerts no torque: the tilt moves
only through contact.
"""

from __future__ import annotations

import numpy as np

from koopcli.systems.peg.contact import rhs_batch
from koopcli.systems.peg.integrate import integrate_fast


class PegPlant:
    """The true simulator stepped one control interval at a time for many runs at once.

    ``step(x, u)`` integrates each state ``x`` (n, 6) under its held force ``u`` (n, 2) for
    ``dt`` s with ``n_sub`` output samples per interval, and returns the states after it
    and the largest contact force magnitude (N) at those samples (contact force = mass x
    (acceleration without input and gravity), from the simulator's own right-hand side).
    """

    def __init__(self, g: np.ndarray, p: np.ndarray, mass: float, gravity: float,
                 rtol: float, atol: np.ndarray, dt: float, n_sub: int) -> None:
        self.g, self.p, self.mass, self.gravity = g, p, float(mass), float(gravity)
        self.rtol, self.atol = float(rtol), np.asarray(atol, float)
        self.dt, self.n_sub = float(dt), int(n_sub)
        self.t = np.linspace(0.0, self.dt, self.n_sub + 1)

    def rollout(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """States (n, H + 1, 6) at the control intervals under inputs ``u`` (n, H, 2)."""
        h = u.shape[1]
        t = np.arange(h + 1) * self.dt
        return integrate_fast(self.g, self.p, x0, t, self.rtol, self.atol, u=u)

    def contact_force(self, x: np.ndarray) -> np.ndarray:
        """Contact force magnitude (N) at states (n, 6)."""
        x = np.ascontiguousarray(np.reshape(x, (-1, 6)))
        a = np.empty_like(x)
        rhs_batch(self.g, self.p, x, a)
        return self.mass * np.hypot(a[:, 3], a[:, 4] + self.gravity)

    def step(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = x.shape[0]
        uu = np.repeat(np.asarray(u, float)[:, None, :], self.n_sub, axis=1)
        out = integrate_fast(self.g, self.p, x, self.t, self.rtol, self.atol, u=uu)
        force = self.contact_force(out[:, 1:]).reshape(n, self.n_sub).max(axis=1)
        return out[:, -1], force
