"""The interface every model family implements.

An *estimator* holds hyperparameters (a pydantic ``Config``) and its ``fit`` returns a
*fitted model*: arrays only, which is what the ``io`` layer writes and ``evaluate`` reads
back. Koopman models are one type, :class:`LinearKoopman` ``(K, C, lift)``: rollouts are
linear in the lifted space, ``z_0 = lift(x_0)``, ``z_{t+1} = K z_t``, ``y_t = C z_t``, with
no re-lifting. Yardsticks that are not linear models (nearest neighbours) implement the
same :class:`FittedModel` interface.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict

from koopcli.observables import Lift, Tree, lift_from_arrays
from koopcli.observables.base import tree_size
from koopcli.observables.rbf import RbfLift

Progress = Callable[[int, int, dict[str, float]], None]
"""Called as ``progress(done, total, info)`` during long fits (epochs, say)."""


def state_output_map(n_state: int, n_lift: int) -> np.ndarray:
    """``C = [I 0]`` of shape (n_state, n_lift): the states are the first observables."""
    return np.eye(n_state, n_lift)


class ModelConfig(BaseModel):
    """Base of every model family's hyperparameters (``train.<system>.<model>``)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def pair_groups(length: np.ndarray, max_pairs: int = 200_000) -> Iterator[list[int]]:
    """Indices of the trajectories with at least one pair (``length >= 2``), in order, in
    groups of about ``max_pairs`` pairs: a group closes once it reaches ``max_pairs``.

    The one grouping every chunked pass over a training set uses, in memory or from disk,
    so the chunks (and a fit accumulated over them) are the same either way.
    """
    rows: list[int] = []
    count = 0
    for i, n in enumerate(length):
        if n < 2:
            continue
        rows.append(i)
        count += int(n) - 1
        if count >= max_pairs:
            yield rows
            rows, count = [], 0
    if rows:
        yield rows


def window_groups(
    blocks: Iterable[np.ndarray], length: np.ndarray, max_pairs: int = 200_000,
    drop: int = 0, copy: bool = False,
) -> Iterator[list[np.ndarray]]:
    """The leading ``length[i] - drop`` entries of each row ``i`` of consecutive row
    ``blocks`` (trajectory order), for the rows :func:`pair_groups` keeps, in its groups.

    ``drop=0`` on state blocks (n_rows, n_steps, n_state) gives the task windows, ``drop=1``
    on input blocks (n_rows, n_steps - 1, n_input) one input per pair. ``copy``: each
    window a copy, so a group holds no whole block (blocks read from disk).
    """
    closes = {rows[-1] for rows in pair_groups(length, max_pairs)}
    windows: list[np.ndarray] = []
    i = 0
    for block in blocks:
        for row in block:
            if i >= len(length):
                raise ValueError(f"the blocks hold more trajectories than the {len(length)} "
                                 "lengths")
            n = int(length[i])
            if n >= 2:
                windows.append(np.array(row[: n - drop]) if copy else row[: n - drop])
                if i in closes:
                    yield windows
                    windows = []
            i += 1
    if i != len(length):
        raise ValueError(f"the blocks held {i} trajectories, the lengths {len(length)}")


@dataclass(frozen=True)
class TrainingSet:
    """Training trajectories on the model's time step and the part of each in the task.

    ``x`` (n_traj, n_steps, n_state) in state units; ``length`` (n_traj,) the number of
    leading samples of each trajectory inside the study's task window (at least 1).
    ``focus`` (n_traj, n_steps) bool, optional: samples where the dynamics switch (contact).
    """

    x: np.ndarray
    length: np.ndarray
    focus: np.ndarray | None = None
    u: np.ndarray | None = None
    """Inputs (n_traj, n_steps - 1, n_input), ``u[i, t]`` acting from sample ``t`` to
    ``t + 1``; ``None`` for an autonomous system."""

    @classmethod
    def full(cls, x: np.ndarray, u: np.ndarray | None = None) -> TrainingSet:
        x = np.asarray(x, dtype=np.float64)
        return cls(x, np.full(x.shape[0], x.shape[1], dtype=np.int64),
                   u=None if u is None else np.asarray(u, dtype=np.float64))

    @property
    def n_state(self) -> int:
        return int(self.x.shape[-1])

    @property
    def n_input(self) -> int:
        return 0 if self.u is None else int(self.u.shape[-1])

    def rows(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """States (len(idx), n_steps, n_state) and inputs of trajectories ``idx``."""
        idx = np.asarray(idx, dtype=np.int64)
        return self.x[idx], None if self.u is None else self.u[idx]

    def sample_mask(self) -> np.ndarray:
        """(n_traj, n_steps) bool: samples inside the task window."""
        return np.arange(self.x.shape[1])[None, :] < self.length[:, None]

    def samples(self) -> np.ndarray:
        """Every state inside the task windows, (n_samples, n_state)."""
        return self.x[self.sample_mask()]

    def focus_samples(self) -> np.ndarray | None:
        if self.focus is None:
            return None
        return self.focus[self.sample_mask()]

    def n_pairs(self) -> int:
        return int(np.maximum(self.length - 1, 0).sum())

    def trajectory_chunks(self, max_pairs: int = 200_000) -> Iterator[list[int]]:
        """Indices of trajectories with at least one pair, in chunks of about ``max_pairs``
        pairs (:func:`pair_groups`)."""
        return pair_groups(self.length, max_pairs)

    def window_chunks(self, max_pairs: int = 200_000) -> Iterator[list[np.ndarray]]:
        """The task windows ``x[i, :length[i]]`` of the trajectories with a pair (views),
        grouped as :meth:`trajectory_chunks` groups them (:func:`window_groups`)."""
        return window_groups((self.x,), self.length, max_pairs)

    def input_chunks(self, max_pairs: int = 200_000) -> Iterator[list[np.ndarray]]:
        """The inputs ``u[i, :length[i] - 1]`` of the windows of :meth:`window_chunks`, in
        the same groups (one input per pair). Needs ``u``."""
        if self.u is None:
            raise ValueError("the training set has no inputs")
        return window_groups((self.u,), self.length, max_pairs, drop=1)

    def pair_chunks(self, max_pairs: int = 200_000) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        """Consecutive pairs ``(x_t, x_{t+1})`` inside the task windows, in chunks of whole
        trajectories of about ``max_pairs`` pairs."""
        for rows in self.trajectory_chunks(max_pairs):
            yield self._pairs(rows)

    def _pairs(self, rows: list[int]) -> tuple[np.ndarray, np.ndarray]:
        now = [self.x[i, : self.length[i] - 1] for i in rows]
        nxt = [self.x[i, 1 : self.length[i]] for i in rows]
        return np.concatenate(now), np.concatenate(nxt)


@dataclass(frozen=True)
class ChunkedTrainingSet:
    """Training trajectories that are read block by block (from disk), never all at once.

    ``blocks()`` yields consecutive row blocks of ``x`` (n_rows, n_steps, n_state) on the
    model's time step, in trajectory order; ``length`` (n_traj,) as for
    :class:`TrainingSet`. :meth:`window_chunks` groups the windows exactly as
    ``TrainingSet.window_chunks`` does, so a fit over the chunks is the in-memory fit, bit
    for bit, with memory of one group of windows. Estimators with ``chunked = True`` take
    it.
    """

    blocks: Callable[[], Iterable[np.ndarray]]
    length: np.ndarray
    n_state: int
    focus: None = None
    input_blocks: Callable[[], Iterable[np.ndarray]] | None = None
    """Row blocks of the inputs (n_rows, n_steps - 1, n_input) matching ``blocks``, or
    ``None`` for an autonomous system."""
    n_input: int = 0
    read_rows: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray | None]] | None = None
    """``read_rows(idx)``: states (len(idx), n_steps, n_state) on the model's step and
    inputs of the trajectories ``idx`` (sorted, unique), read from disk chunk by chunk."""

    @property
    def u(self) -> None:
        """Inputs are never held in memory here (see :meth:`input_chunks`)."""
        return None

    def n_pairs(self) -> int:
        return int(np.maximum(self.length - 1, 0).sum())

    def rows(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """States and inputs of trajectories ``idx`` (any order), through ``read_rows``."""
        if self.read_rows is None:
            raise ValueError("this chunked training set cannot read single trajectories")
        idx = np.asarray(idx, dtype=np.int64)
        order, inverse = np.unique(idx, return_inverse=True)
        x, u = self.read_rows(order)
        return x[inverse], None if u is None else u[inverse]

    def input_chunks(self, max_pairs: int = 200_000) -> Iterator[list[np.ndarray]]:
        """Inputs of the windows of :meth:`window_chunks`, in the same groups (copies)."""
        if self.input_blocks is None:
            raise ValueError("the training set has no inputs")
        return window_groups(self.input_blocks(), self.length, max_pairs, drop=1, copy=True)

    def window_chunks(self, max_pairs: int = 200_000) -> Iterator[list[np.ndarray]]:
        """Task windows of the trajectories with a pair, in the groups of
        :func:`pair_groups` (copies: a group holds no whole block)."""
        return window_groups(self.blocks(), self.length, max_pairs, copy=True)


@dataclass(frozen=True)
class FitContext:
    """What a fit may use besides the training data.

    ``rbf`` is the model's fixed RBF set (one replicate) from ``cluster-rbf``; ``workdir`` a
    folder for checkpoints that survives an interrupted run; ``device`` ``cpu`` or ``cuda``.
    """

    seed: int
    rbf: RbfLift | None = None
    progress: Progress | None = None
    workdir: Path | None = None
    device: str = "cpu"
    fingerprint: str = ""
    params_path: str = ""
    """Where the model's params live (``train.block.dkn``), for error messages."""
    dt: float | None = None
    """The model's time step, s (output interval times stride); ``None`` when unknown."""
    base: FittedModel | None = None
    """The fitted member a refining model starts from (the one-step fit of ``<base>_ms``)."""
    pose: tuple[int, ...] | None = None
    """Indices of the states the study reports (its headline error), for fits that score
    predictions as the evaluation does; ``None``: every state."""


class FittedModel(ABC):
    """A fitted predictor of state trajectories from an initial state."""

    kind: ClassVar[str]
    """Registry key in ``FITTED``, stored with the arrays."""

    @property
    @abstractmethod
    def n_state(self) -> int: ...

    @property
    def n_lift(self) -> int | None:
        """Lifted dimension of a linear model; ``None`` for other predictors."""
        return None

    @property
    def n_input(self) -> int:
        """Inputs the model takes (0: it predicts from the initial state alone)."""
        return 0

    @abstractmethod
    def rollout(self, x0: np.ndarray, n_steps: int, u: np.ndarray | None = None
                ) -> np.ndarray:
        """Predicted states from ``x0`` (n_traj, n_state): (n_traj, n_steps + 1, n_state).

        ``u`` (n_traj, >= n_steps, n_input): the inputs of each step, for a model with
        ``n_input > 0``; a model without inputs ignores them (a yardstick that does not
        know the input)."""

    @abstractmethod
    def to_arrays(self) -> Tree: ...

    @abstractmethod
    def attrs(self) -> dict[str, Any]: ...

    @classmethod
    @abstractmethod
    def from_arrays(cls, arrays: Tree, attrs: dict[str, Any]) -> FittedModel: ...

    def spectrum(self) -> np.ndarray | None:
        """Eigenvalues of ``K`` for a linear model, else ``None``."""
        return None

    def parameter_count(self) -> int:
        """Number of stored numbers, a model-size measure."""
        return tree_size(self.to_arrays())


class LinearKoopman(FittedModel):
    """``z_{t+1} = K z_t + B u_t``, ``x_t = C z_t``, ``z_0 = lift(x_0)``: every Koopman model
    here; ``B`` (n_lift, n_input) is ``None`` for an autonomous model (EDMDc otherwise)."""

    kind: ClassVar[str] = "linear"

    def __init__(self, K: np.ndarray, C: np.ndarray, lift: Lift,
                 B: np.ndarray | None = None) -> None:
        self.K = np.asarray(K, dtype=np.float64)
        self.C = np.asarray(C, dtype=np.float64)
        self.B = None if B is None else np.asarray(B, dtype=np.float64)
        if self.B is not None and (self.B.ndim != 2 or self.B.shape[0] != self.K.shape[0]):
            raise ValueError(f"B shape {self.B.shape} does not match K shape {self.K.shape}")
        if self.K.ndim != 2 or self.K.shape[0] != self.K.shape[1]:
            raise ValueError(f"K must be square, got shape {self.K.shape}")
        if self.C.ndim != 2 or self.C.shape[1] != self.K.shape[0]:
            raise ValueError(f"C shape {self.C.shape} does not match K shape {self.K.shape}")
        if lift.n_out != self.K.shape[0] or lift.n_in != self.C.shape[0]:
            raise ValueError(
                f"the lift maps {lift.n_in} states to {lift.n_out} observables but K is "
                f"{self.K.shape} and C {self.C.shape}"
            )
        self.lift = lift

    @property
    def n_state(self) -> int:
        return int(self.C.shape[0])

    @property
    def n_lift(self) -> int:
        return int(self.K.shape[0])

    @property
    def n_input(self) -> int:
        return 0 if self.B is None else int(self.B.shape[1])

    def input_steps(self, u: np.ndarray | None, n_traj: int, n_steps: int
                    ) -> np.ndarray | None:
        """``u`` checked for ``n_steps`` steps: (n_traj, n_steps, n_input), or ``None`` for
        an autonomous model. Raises ``ValueError`` when a model with inputs gets none."""
        if self.B is None:
            return None
        if u is None:
            raise ValueError(f"the model takes {self.n_input} input(s); give u for each step")
        u = np.asarray(u, dtype=np.float64)
        if u.ndim == 2:
            u = u[None]
        if u.ndim != 3 or u.shape[0] != n_traj or u.shape[1] < n_steps \
                or u.shape[2] != self.n_input:
            raise ValueError(f"u has shape {u.shape}; need ({n_traj}, >= {n_steps}, "
                             f"{self.n_input})")
        return u[:, :n_steps]

    def rollout_lifted(self, z0: np.ndarray, n_steps: int, u: np.ndarray | None = None
                       ) -> np.ndarray:
        """Propagate lifted states ``z0`` (n_traj, n_lift) under inputs ``u`` (n_traj,
        >= n_steps, n_input) when the model has ``B``: (n_traj, n_steps + 1, n_lift)."""
        u = self.input_steps(u, z0.shape[0], n_steps)
        z = np.empty((z0.shape[0], n_steps + 1, self.n_lift))
        z[:, 0] = z0
        Kt = self.K.T
        with np.errstate(over="ignore", invalid="ignore"):
            if u is None:
                for t in range(n_steps):
                    z[:, t + 1] = z[:, t] @ Kt
            else:
                Bu = u @ self.B.T
                for t in range(n_steps):
                    z[:, t + 1] = z[:, t] @ Kt + Bu[:, t]
        return z

    def rollout(self, x0: np.ndarray, n_steps: int, u: np.ndarray | None = None
                ) -> np.ndarray:
        z = self.rollout_lifted(self.lift.transform(np.atleast_2d(x0)), n_steps, u)
        with np.errstate(over="ignore", invalid="ignore"):
            return z @ self.C.T

    def spectrum(self) -> np.ndarray:
        return np.linalg.eigvals(self.K)

    def to_arrays(self) -> Tree:
        arrays: Tree = {"K": self.K, "C": self.C, "lift": self.lift.to_arrays()}
        if self.B is not None:
            arrays["B"] = self.B
        return arrays

    def attrs(self) -> dict[str, Any]:
        return {"lift": self.lift.describe()}

    @classmethod
    def from_arrays(cls, arrays: Tree, attrs: dict[str, Any]) -> LinearKoopman:
        lift = lift_from_arrays(arrays.get("lift", {}), attrs["lift"])
        B = arrays.get("B")
        return cls(np.asarray(arrays["K"]), np.asarray(arrays["C"]), lift,
                   None if B is None else np.asarray(B))


@dataclass
class FitResult:
    """A fitted model, its training history (per-epoch columns, possibly empty) and facts."""

    model: FittedModel
    history: dict[str, list[float]] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
    timing: dict[str, float] = field(default_factory=dict)
    """Wall times and host facts: never stored in the artefact (it must be byte-stable)."""


class Estimator(ABC):
    """Hyperparameters in, fitted model out."""

    Config: ClassVar[type[ModelConfig]]
    chunked: ClassVar[bool] = False
    """``fit`` also takes a :class:`ChunkedTrainingSet` (uses only ``n_state``,
    ``n_pairs`` and ``window_chunks``), so it can train from zarr chunk by chunk."""

    def __init__(self, config: ModelConfig) -> None:
        self.config = config

    @abstractmethod
    def fit(self, data: TrainingSet, context: FitContext) -> FitResult:
        """Fit on training trajectories already on the model's time step."""
