"""The affine standardisation of states that the lifts, the encoder and the lookup yardsticks
share, and its one stored form.

A fitted object that standardises states stores the scaling as two float64 arrays
``<prefix>_mean`` and ``<prefix>_std`` beside its own arrays (``scale_*`` for the RBF and
polynomial lifts and the nearest-neighbour yardsticks, ``norm_*`` for the encoder); the
names are part of the artefact layout and of ``koop export``'s files.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from koopcli.observables.base import Tree


@dataclass(frozen=True)
class StateScaling:
    """Affine standardisation ``s(x) = (x - mean) / std``; shapes (n_state,)."""

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, x: np.ndarray) -> StateScaling:
        """Fit on samples ``x`` of shape (n_samples, n_state); constant states get std 1."""
        mean = x.mean(axis=0)
        std = x.std(axis=0)
        std = np.where(std > 0, std, 1.0)
        return cls(mean=mean, std=std)

    def apply(self, x: np.ndarray) -> np.ndarray:
        return (x - self.mean) / self.std

    def invert(self, s: np.ndarray) -> np.ndarray:
        return s * self.std + self.mean

    def to_arrays(self, prefix: str = "scale") -> Tree:
        """``{<prefix>_mean, <prefix>_std}``: float64 arrays (n_state,)."""
        return {
            f"{prefix}_mean": np.asarray(self.mean, np.float64),
            f"{prefix}_std": np.asarray(self.std, np.float64),
        }

    @classmethod
    def from_arrays(cls, arrays: Tree, prefix: str = "scale") -> StateScaling:
        """The scaling :meth:`to_arrays` stored under ``prefix`` in ``arrays``."""
        return cls(
            mean=np.asarray(arrays[f"{prefix}_mean"], np.float64),
            std=np.asarray(arrays[f"{prefix}_std"], np.float64),
        )
