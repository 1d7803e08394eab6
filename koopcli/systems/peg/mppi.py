"""Sampling MPC (MPPI) on the peg's true simulator: the insertion task's ceiling."""

from __future__ import annotations

import numpy as np

from koopcli.systems.peg.plant import PegPlant


class PegMPPI:
    """Sampling MPC (MPPI) on the true simulator: the accuracy reference.

    Every ``replan`` control intervals it rolls out ``n_samples`` perturbations of the
    shifted last plan (inputs held over blocks of ``replan`` intervals, ``horizon``
    intervals long) through the true simulator, weights them by
    ``exp(-(cost - min) / temperature)`` and keeps the weighted mean; between replans it
    plays the plan. The stage cost is Koopman MPC's: ``(y - r)^T Q (y - r) + u^T R u``.
    """

    def __init__(self, plant: PegPlant, horizon: int, replan: int, n_samples: int,
                 q: np.ndarray, r: np.ndarray, u_max: np.ndarray, sigma: np.ndarray,
                 temperature: float, iterations: int, seed: int) -> None:
        if horizon % replan:
            raise ValueError(f"replan={replan} must divide horizon={horizon}")
        self.plant, self.H, self.replan, self.S = plant, int(horizon), int(replan), int(n_samples)
        self.q, self.r = np.asarray(q, float), np.asarray(r, float)
        self.u_max, self.sigma = np.asarray(u_max, float), np.asarray(sigma, float)
        self.temperature, self.iterations, self.seed = float(temperature), int(iterations), seed
        self.n_blocks = self.H // self.replan
        self.reset()

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.seed)
        self.plan = np.zeros((self.n_blocks, 2))
        self.k = 0
        self.last_status = "solved"
        self.last_solve_s = float("nan")

    def _cost(self, xs: np.ndarray, u: np.ndarray, target: np.ndarray) -> np.ndarray:
        e = xs[:, 1:] - target
        c = np.einsum("shi,i,shi->s", e, self.q, e) + np.einsum("shi,i,shi->s", u, self.r, u)
        return np.where(np.isfinite(c), c, np.inf)

    def control(self, x: np.ndarray, target: np.ndarray) -> np.ndarray:
        if self.k % self.replan == 0:
            self.plan = np.vstack([self.plan[1:], self.plan[-1:]])
            for _ in range(self.iterations):
                noise = self.rng.normal(size=(self.S, self.n_blocks, 2)) * self.sigma
                noise[0] = 0.0  # keep the mean plan itself among the samples
                blocks = np.clip(self.plan[None] + noise, -self.u_max, self.u_max)
                u = np.repeat(blocks, self.replan, axis=1)
                try:
                    xs = self.plant.rollout(np.repeat(x[None], self.S, axis=0), u)
                    cost = self._cost(xs, u, target)
                except Exception:  # a failed rollout scores inf; the planner keeps going
                    cost = np.full(self.S, np.inf)
                if not np.isfinite(cost).any():
                    self.last_status = "no finite rollout"
                    break
                w = np.exp(-(cost - cost.min()) / (self.temperature * max(cost.min(), 1e-12)))
                w /= w.sum()
                self.plan = np.einsum("s,sbi->bi", w, blocks)
        u0 = self.plan[0]  # the block now playing
        self.k += 1
        return np.clip(u0, -self.u_max, self.u_max)
