"""Random smooth excitation: piecewise-constant inputs for identifying a system with an
input (EDMDc, and the deep models with a learned ``B``)."""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator


def random_excitation(
    n_traj: int,
    n_intervals: int,
    dt: float,
    u_max: float,
    rng: np.random.Generator,
    hold_range: tuple[float, float] = (0.05, 0.5),
    p_zero: float = 0.2,
) -> np.ndarray:
    """Piecewise-constant forces, N, shape (n_traj, n_intervals).

    Each trajectory is a run of levels drawn uniformly in ``[-u_max, u_max]`` (a level is 0
    with probability ``p_zero``, so the data also show the free block stopping and
    sticking), each held for a time drawn uniformly in ``hold_range`` s and rounded to whole
    intervals of ``dt`` s (at least one). Every draw comes from ``rng``.
    """
    if u_max < 0 or not 0 < hold_range[0] <= hold_range[1] or not 0 <= p_zero <= 1:
        raise ValueError(
            f"need u_max >= 0, 0 < hold_range[0] <= hold_range[1], 0 <= p_zero <= 1; got "
            f"u_max={u_max}, hold_range={hold_range}, p_zero={p_zero}"
        )
    out = np.empty((n_traj, n_intervals))
    for i in range(n_traj):
        j = 0
        while j < n_intervals:
            hold = max(1, int(round(rng.uniform(*hold_range) / dt)))
            level = 0.0 if rng.random() < p_zero else rng.uniform(-u_max, u_max)
            out[i, j : j + hold] = level
            j += hold
    return out


class ExcitationConfig(BaseModel):
    """Random piecewise-constant inputs recorded with the trajectories
    (``simulate.<entry>.excitation``): what EDMDc and the deep models with ``B`` learn from.

    One bound per input of the system (``System.input_names``), each channel drawn on its
    own as :func:`random_excitation` draws one.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    u_max: tuple[float, ...] = Field(
        description="largest |u| of each input, in the input's unit (N); one per input"
    )
    hold_range: tuple[float, float] = Field(
        (0.05, 0.5), description="each level is held for a time drawn in [low, high], s"
    )
    p_zero: float = Field(
        0.2, ge=0, le=1, description="chance that a level is 0 (the free system stopping)"
    )
    step_multiple: int = Field(
        1, ge=1, description="levels change only every this many output intervals: a "
        "multiple of train.<entry>.stride, so each model step holds one input"
    )

    @model_validator(mode="after")
    def _check(self) -> ExcitationConfig:
        if not self.u_max or any(u < 0 for u in self.u_max):
            raise ValueError(f"u_max={list(self.u_max)} needs one bound >= 0 per input")
        low, high = self.hold_range
        if not 0 < low <= high:
            raise ValueError(f"hold_range=({low}, {high}) needs 0 < low <= high")
        return self


def excitation_inputs(
    config: ExcitationConfig, n_traj: int, n_intervals: int, dt: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """Inputs (n_traj, n_intervals, n_input) drawn from ``rng``: channel after channel,
    each as :func:`random_excitation` on intervals of ``step_multiple * dt`` (so with
    ``step_multiple`` 1 one input is that function's draw), each level then repeated over
    its ``step_multiple`` output intervals."""
    q = config.step_multiple
    n_coarse = -(-n_intervals // q)
    channels = [
        random_excitation(n_traj, n_coarse, q * dt, u_max, rng, config.hold_range,
                          config.p_zero)
        for u_max in config.u_max
    ]
    u = np.stack(channels, axis=-1)
    return np.repeat(u, q, axis=1)[:, :n_intervals] if q > 1 else u


def strided_inputs(u: np.ndarray, stride: int) -> np.ndarray:
    """Inputs (n_traj, n_intervals, n_input) on the model step of ``stride`` output
    intervals: (n_traj, n_model_steps - 1, n_input) for ``n_intervals + 1`` samples.

    Raises ``ValueError`` if an input changes inside a model step (the excitation's
    ``step_multiple`` must be a multiple of the stride)."""
    if stride == 1:
        return u
    n_samples = u.shape[1] + 1
    n_pairs = -(-n_samples // stride) - 1
    blocks = u[:, : n_pairs * stride].reshape(u.shape[0], n_pairs, stride, u.shape[2])
    if not np.array_equal(blocks, np.broadcast_to(blocks[:, :, :1], blocks.shape)):
        raise ValueError(f"the inputs change inside a model step of {stride} intervals; "
                         f"record them with excitation.step_multiple a multiple of {stride}")
    return np.ascontiguousarray(blocks[:, :, 0])
