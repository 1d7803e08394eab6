"""Nearest-sample yardstick for prediction from a measured state.

The ``k`` training samples nearest (standardised) to the query state, taken from anywhere
inside a training task window, are each followed from their own time index and shifted to
start at the query: ``x_hat[j] = x0 + mean_nb(x_nb[t_nb + j] - x_nb[t_nb])``. It is what an
MPC's model must beat when it predicts h steps ahead from the state it has just measured:
"what did the training data do next from here". Not a Koopman model; it ignores the
inputs (like ``knn``).

Which samples serve a rollout of ``n`` steps: those with at least ``n`` further samples
inside their own task window. When fewer than ``k`` samples have that much future, the
threshold drops to the largest ``m < n`` that ``k`` samples reach; each neighbour then
holds its last increment (``x_nb[length - 1] - x_nb[t_nb]``) once its window ends, so the
prediction keeps the increment last available instead of extrapolating.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from pydantic import Field

from koopcli.models.base import (
    Estimator,
    FitContext,
    FitResult,
    FittedModel,
    ModelConfig,
    TrainingSet,
)
from koopcli.observables import Tree
from koopcli.observables.scaling import StateScaling

if TYPE_CHECKING:
    from scipy.spatial import cKDTree


class NearestSamples(FittedModel):
    """Training windows ``x`` (n_traj, n_steps, n_state) with their lengths (n_traj,) and
    the scaling of the states; predicts the shifted mean future of the ``k`` nearest
    samples.

    The windows are stored once; every sample is an index ``(trajectory, time)`` into them.
    The KD-trees (one per future threshold, see the module docstring) are built on first
    use and never stored.
    """

    kind: ClassVar[str] = "knn_state"

    def __init__(self, x: np.ndarray, length: np.ndarray, scaling: StateScaling, k: int
                 ) -> None:
        x = np.asarray(x, dtype=np.float64)
        length = np.asarray(length, dtype=np.int64)
        if x.ndim != 3 or x.shape[0] < 1:
            raise ValueError(f"windows must be (n_traj, n_steps, n_state), got {x.shape}")
        if length.shape != (x.shape[0],) or length.min() < 1 or length.max() > x.shape[1]:
            raise ValueError(f"lengths must be (n_traj,) = ({x.shape[0]},) in 1..{x.shape[1]}")
        self.x = x
        self.length = length
        self.scaling = scaling
        inside = np.arange(x.shape[1])[None, :] < length[:, None]
        self._traj, self._t = np.nonzero(inside)
        if not 1 <= k <= self._traj.size:
            raise ValueError(f"k={k} must be between 1 and the {self._traj.size} samples")
        self.k = int(k)
        self._future = length[self._traj] - 1 - self._t
        self._s = scaling.apply(x[self._traj, self._t])
        # the k-th largest future: the longest rollout that k samples can serve in full
        self._kth_future = int(np.partition(self._future, self._future.size - self.k)
                               [self._future.size - self.k])
        self._trees: dict[int, tuple[cKDTree, np.ndarray]] = {}

    @property
    def n_state(self) -> int:
        return int(self.x.shape[-1])

    @property
    def n_samples(self) -> int:
        return int(self._traj.size)

    def served_steps(self, n_steps: int) -> int:
        """Steps served in full for a rollout of ``n_steps``: ``n_steps`` when ``k`` samples
        have that much future, else the most that ``k`` samples have (then held)."""
        return min(int(n_steps), self._kth_future)

    def _tree(self, threshold: int) -> tuple[cKDTree, np.ndarray]:
        if threshold not in self._trees:
            from scipy.spatial import cKDTree  # here: loading params does not load scipy

            eligible = np.flatnonzero(self._future >= threshold)
            # sliding-midpoint splits: half the build time of median splits, same answers
            tree = cKDTree(self._s[eligible], balanced_tree=False)
            self._trees[threshold] = (tree, eligible)
        return self._trees[threshold]

    def neighbours(self, x0: np.ndarray, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
        """Trajectory and time indices (n, k) of the samples that serve a rollout of
        ``n_steps`` from each state of ``x0`` (n, n_state), nearest first."""
        s = self.scaling.apply(np.atleast_2d(np.asarray(x0, dtype=np.float64)))
        tree, eligible = self._tree(self.served_steps(n_steps))
        _, idx = tree.query(s, k=self.k)
        sample = eligible[np.asarray(idx).reshape(s.shape[0], self.k)]
        return self._traj[sample], self._t[sample]

    def rollout(self, x0: np.ndarray, n_steps: int, u: np.ndarray | None = None
                ) -> np.ndarray:
        # u is ignored: the yardstick follows what the training drops did, whatever the input
        x0 = np.atleast_2d(np.asarray(x0, dtype=np.float64))
        traj, t0 = self.neighbours(x0, n_steps)
        last = self.length[traj] - 1
        steps = np.minimum(t0[..., None] + np.arange(n_steps + 1), last[..., None])
        increments = self.x[traj[..., None], steps] - self.x[traj, t0][:, :, None]
        return x0[:, None] + increments.mean(axis=1)

    def to_arrays(self) -> Tree:
        return {"windows": self.x, "length": self.length, **self.scaling.to_arrays()}

    def attrs(self) -> dict[str, Any]:
        return {"k": self.k}

    @classmethod
    def from_arrays(cls, arrays: Tree, attrs: dict[str, Any]) -> NearestSamples:
        return cls(np.asarray(arrays["windows"]), np.asarray(arrays["length"]),
                   StateScaling.from_arrays(arrays), int(attrs["k"]))


class KnnStateConfig(ModelConfig):
    """``train.<system>.knn_state``."""

    k: int = Field(5, ge=1, description="training samples averaged; 1 follows the nearest "
                   "sample alone")


class KnnState(Estimator):
    """Keeps the training task windows; see :class:`NearestSamples`."""

    Config: ClassVar[type[ModelConfig]] = KnnStateConfig
    config: KnnStateConfig

    def fit(self, data: TrainingSet, context: FitContext) -> FitResult:
        length = np.asarray(data.length, dtype=np.int64)
        # only the windows are kept: columns past the longest window are never followed
        x = np.ascontiguousarray(data.x[:, : int(length.max())], dtype=np.float64)
        scaling = StateScaling.fit(data.samples())
        k = min(self.config.k, int(length.sum()))
        return FitResult(model=NearestSamples(x, length, scaling, k))
