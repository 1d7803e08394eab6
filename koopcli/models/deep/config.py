"""Hyperparameters shared by the deep Koopman families (``train.<system>.dkn|combined``).

Defaults are the paper's Table I (peg, combined model): 200 learned observables,
``gamma_y = 1``, ``gamma_g = 0.1``, ``k = 20`` steps, ``gamma_d = 0.95``; the optimiser
and budget defaults are sized so one fit takes a few minutes on a 2-core CPU.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, field_validator, model_serializer, model_validator

from koopcli.models.base import ModelConfig
from koopcli.models.linear_fit import check_ridge
from koopcli.observables.encoder import Activation


class DeepKoopmanConfig(ModelConfig):
    """Encoder, eq. (4) loss weights, optimiser, budget and stability of a deep model."""

    device: Literal["auto", "cpu", "cuda"] = Field(
        "auto", description="torch device of the fit; auto = cuda if torch sees a GPU"
    )
    n_observables: int = Field(200, gt=0, description="learned observables n_g (encoder outputs)")
    hidden_widths: tuple[int, ...] = Field(
        (128, 128),
        description="encoder hidden-layer widths; () makes g an affine map of the state",
    )
    activation: Activation = Field("elu", description="hidden-layer activation of the encoder")
    k: int = Field(20, ge=1, description="training horizon of eq. (4), model steps")
    gamma_y: float = Field(1.0, ge=0, description="weight of the state (output) error, eq. (4)")
    gamma_g: float = Field(0.1, ge=0, description="weight of the learned-observable error, eq. (4)")
    gamma_d: float = Field(
        0.95, gt=0, le=1, description="time decay per step of eq. (4), dimensionless"
    )
    lr: float = Field(1e-3, gt=0, description="Adam learning rate, per update")
    lr_schedule: Literal["cosine", "plateau", "constant"] = Field(
        "cosine",
        description="cosine: lr to lr*lr_min_factor over max_epochs; plateau: times "
        "plateau_factor after plateau_patience epochs without a better val loss",
    )
    lr_min_factor: float = Field(0.05, gt=0, le=1, description="final lr / lr of the cosine")
    plateau_factor: float = Field(0.5, gt=0, lt=1, description="lr factor of the plateau rule")
    plateau_patience: int = Field(2, ge=0, description="epochs without improvement, plateau")
    weight_decay: float = Field(0.0, ge=0, description="Adam L2 weight decay, per update")
    grad_clip: float | None = Field(
        1.0, gt=0, description="clip the gradient's global 2-norm to this; None: no clipping"
    )
    batch_size: int = Field(128, gt=0, description="windows per Adam update")
    windows_per_epoch: int = Field(
        8192, gt=0, description="windows of k+1 samples drawn (with replacement) per epoch"
    )
    max_epochs: int = Field(
        100, gt=0, description="cap on the epochs; early stopping (patience) ends a fit "
        "before it as a rule"
    )
    patience: int = Field(
        5, ge=1, description="stop after this many epochs without a better watched score "
        "(see monitor)"
    )
    min_delta: float = Field(
        0.0,
        ge=0,
        lt=1,
        description="relative improvement of the best validation loss that resets the "
        "patience (0: any improvement)",
    )
    monitor: Literal["refit_rollout", "eq4"] = Field(
        "refit_rollout",
        description="what early stopping (and the best epoch) watches: refit_rollout = the "
        "validation rollout NRMSE of the model that is exported (K, B refitted by least "
        "squares on the epoch's lift over monitor_trajectories training trajectories); "
        "eq4 = the eq. (4) loss on the validation windows. Without refit: eq4",
    )
    monitor_trajectories: int = Field(
        400, gt=0, description="training trajectories (evenly spread) whose pairs give the "
        "monitor's per-epoch refit"
    )
    val_fraction: float = Field(
        0.1,
        ge=0,
        lt=1,
        description="fraction of the training trajectories held out for early stopping; "
        "0 disables early stopping (the last epoch is kept)",
    )
    val_windows: int = Field(
        2048, gt=0, description="most validation windows, evenly spread over the held-out set"
    )
    spectral_radius_max: float | None = Field(
        1.0,
        gt=0,
        description="keep the spectral radius of K at most this: eigenvalues beyond it are "
        "pulled onto the circle after every epoch and at export; None: no bound",
    )
    refit: bool = Field(
        True,
        description="after training, refit K by least squares (EDMD) on the learned lift "
        "of all training pairs, then apply spectral_radius_max (measured: 300-step block "
        "error 0.36 -> 0.05); False keeps the K learned by eq. (4)",
    )
    refit_ridge: float = Field(
        1e-8, ge=0, description="Tikhonov weight of the refit, relative to the unit-scaled Gram "
        "diagonal (0 or at least 1e-14)"
    )
    precision: Literal["float32", "float64"] = Field(
        "float32", description="training precision; the fitted model is always float64"
    )
    stream_from_zarr: bool = Field(
        False,
        description="train from the zarr store chunk by chunk, memory bounded by the "
        "windows drawn per epoch rather than by the data set (the same model bit for bit)",
    )
    divergence_factor: float = Field(
        1e4,
        gt=1,
        description="a batch loss above this times the first batch loss counts as diverged",
    )

    @model_serializer(mode="wrap")
    def _route_left_out(self, handler: Any) -> dict[str, Any]:
        # the in-memory route dumps (and fingerprints) as before the zarr route existed;
        # both give the same model
        out = handler(self)
        if out.get("stream_from_zarr") is False:
            out.pop("stream_from_zarr")
        if out.get("min_delta") == 0.0:
            out.pop("min_delta")
        return out

    @field_validator("refit_ridge")
    @classmethod
    def _useful_ridge(cls, value: float) -> float:
        return check_ridge(value)

    @model_validator(mode="after")
    def _check(self) -> DeepKoopmanConfig:
        if any(w <= 0 for w in self.hidden_widths):
            raise ValueError(f"hidden_widths={self.hidden_widths} must all be positive")
        return self
