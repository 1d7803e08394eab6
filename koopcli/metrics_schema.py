"""The shape of ``data/<entry>/metrics.json`` as ``koop evaluate`` writes it.

The report and ``koop sweep-report`` read metrics through :func:`load_metrics`, never by
string keys into a raw dict, so a field renamed or added in ``stages/evaluate.py`` fails
here, once, with the field's path, instead of as a ``KeyError`` deep in a figure. Every
model is ``extra="forbid"``: drift is an error, not a silently ignored key. JSON has no
NaN, so every statistic that can be undefined (a model whose every drop diverged) is
``float | None``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, ValidationError, model_validator

from koopcli.errors import ArtefactError
from koopcli.params import EvaluateConfig

TO_END = "to_end"
"""Horizon key of the error up to each drop's ``eval_end`` (as in ``stages.evaluate``)."""

PAPER_ORDER = ("combined", "dkn", "rbf")
"""The paper's ordering on the peg (sec. V-C, Fig. 7): combined < DKN < RBF. Its adjacent
pairs are primary comparisons (``stages.evaluate.primary_pairs``)."""

QUESTIONS = ("ordering", "refinement", "yardstick")
"""Why a pair is primary: the paper's ordering, a multi-step fit against its base, the best
Koopman model against a yardstick."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Interval(_Strict):
    """Mean over drops (of seed-averaged values) with its t interval and the seed spread."""

    mean: float | None
    ci_low: float | None
    ci_high: float | None
    seed_low: float | None
    seed_high: float | None
    seed_std: float | None
    n_drops: int
    n_diverged: int
    n_seeds: int = 1
    """Training seeds (members) averaged per drop."""
    seeds_sampled: bool = False
    """The interval holds the seed spread (a two-level bootstrap over seeds and drops); else
    the t interval over drops (one seed, or a breakdown that keeps it)."""


class Phase(_Strict):
    """Full-state normalised RMSE over the samples of one phase (e.g. free flight)."""

    nrmse: float | None
    n_samples: int


class TaskOutcomes(_Strict):
    """Outcomes read off predicted vs true states (the peg: inserted, wedged, ...)."""

    classes: list[str]
    true: list[str]
    predicted: list[str]
    confusion: list[list[int]]
    accuracy: float
    base_rate: float
    majority_class: str
    true_depth: list[float | None]
    predicted_depth: list[float | None]
    depth_mae_mm: float | None
    n_depth_pairs: int
    n_diverged: int
    # every member scored, band rule (issue 21); None in metrics written before it
    accuracy_members: list[float] | None = None
    accuracy_low: float | None = None
    accuracy_high: float | None = None
    band_m: float | None = None
    n_members: int | None = None
    depth_cap_m: float | None = None
    n_contact_mismatch: int | None = None


class NoOutcomes(_Strict):
    """A system without task outcomes (the block) writes ``{}``."""


class ModelMetrics(_Strict):
    """One model's block under ``models.<name>``."""

    role: Literal["koopman", "yardstick"]
    description: str
    n_members: int
    n_lift: int | None
    """Lifted dimension (``None`` for a model without a lift, e.g. ``knn``)."""
    n_input: int = 0
    """Inputs the model takes (its ``B`` columns); 0: it ignores recorded inputs."""
    parameter_count: int | None
    spectral_radius_members: list[float | None] | None
    model_fingerprint: str
    pose_nrmse: dict[str, Interval]
    nrmse: dict[str, Interval]
    pose_rmse: dict[str, Interval]
    pose_units: dict[str, str]
    phases: dict[str, Phase]
    outcomes: TaskOutcomes | NoOutcomes
    # only for models with a spectrum (not knn)
    spectral_radius: float | None = None
    n_eig_outside_unit_circle: int | None = None
    pose_error: dict[str, Interval] | None = None
    """Pose state -> RMS error from rest in its display unit (``pose_units``) over steps
    1..eval_end (the steps of ``pose_nrmse["to_end"]``), intervals as ``pose_nrmse``'s
    (diverged drops capped, two-level with several seeds); ``pose_rmse`` is the same RMS with
    the t interval over drops. None in metrics written before it."""

    def headline(self, metric: str = "pose_nrmse", horizon: str = TO_END) -> Interval:
        """The interval of ``metric`` (``pose_nrmse`` or ``nrmse``) at ``horizon``."""
        table: dict[str, Interval] = getattr(self, metric)
        return table[horizon]


class Comparison(_Strict):
    """The paired difference of two models on the same drops (``stats.PairedDifference``)."""

    model_a: str
    model_b: str
    mean: float | None
    t_low: float | None
    t_high: float | None
    boot_low: float | None
    boot_high: float | None
    n_drops: int
    seed_diffs: list[float | None]
    separated: bool
    verdict: str
    confidence: float
    p_value: float | None = None
    """Two-sided p of the paired t (with the seed variance when seeds were sampled)."""
    p_holm: float | None = None
    """Holm-adjusted over the pairs of the same horizon family."""
    family_size: int = 1
    separated_unadjusted: bool = False
    exploratory: bool = False
    df: float | None = None
    seeds_sampled: bool = False
    n_seeds_a: int = 0
    n_seeds_b: int = 0
    n_diverged_a: int = 0
    n_diverged_b: int = 0
    # issue 32: numerical tolerance, primary family, drop-level verdict; the defaults mean
    # "not recorded" (metrics written before them still load)
    primary: bool = False
    """In the primary family of its horizon (Holm within it); False: secondary evidence
    (``exploratory``) or a record from before primary families."""
    question: Literal["ordering", "refinement", "yardstick"] | None = None
    """Why the pair is primary (:data:`QUESTIONS`); None for the secondary pairs."""
    tolerance: float | None = None
    """Absolute numerical tolerance, ``stats.EQUAL_RTOL`` x the larger mean error."""
    equal: bool = False
    """``|mean| <= tolerance``: equal, never separated (``verdict`` "equal")."""
    equal_every_drop: bool = False
    """Every per-drop difference within the tolerance (a refinement that returned its base)."""
    drop_t_low: float | None = None
    drop_t_high: float | None = None
    drop_df: float | None = None
    drop_p_value: float | None = None
    drop_p_holm: float | None = None
    """The paired t over drops of the seed-mean errors (seed variance left out), Holm over
    the same family as ``p_holm``."""
    drop_separated: bool = False


class MeasuredModel(_Strict):
    """One model under ``measured.models``: pose nRMSE over steps 1..h after a measured
    start, per drop the mean over its starts, over the drops the horizon covers."""

    pose_nrmse: dict[str, Interval]
    pose_error: dict[str, dict[str, Interval]] | None = None
    """Horizon -> pose state -> RMS error in the state's display unit (``pose_units``) over
    steps 1..h, per drop the mean over its starts; intervals as ``pose_nrmse``'s. None in
    metrics written before it."""


class Measured(_Strict):
    """Prediction h steps ahead from measured states (``stages.measured``)."""

    starts_per_drop: int
    horizons: list[str]
    n_pairs: int
    """(drop, start) pairs drawn."""
    n_scored: dict[str, int]
    """Pairs scored at each horizon (``s + h`` inside the drop's task window)."""
    n_drops: dict[str, int]
    """Drops with at least one scored start at each horizon: the statistics' sample."""
    models: dict[str, MeasuredModel]
    comparisons: dict[str, list[Comparison]]

    @model_validator(mode="after")
    def _consistent(self) -> Measured:
        keys = set(self.horizons)
        for table in ("n_scored", "n_drops", "comparisons"):
            if set(getattr(self, table)) != keys:
                raise ValueError(f"measured.{table} has horizons {sorted(getattr(self, table))}"
                                 f", not the {sorted(keys)} of `measured.horizons`")
        for name, model in self.models.items():
            for table in ("pose_nrmse", "pose_error"):
                got = getattr(model, table)
                if got is not None and set(got) != keys:
                    raise ValueError(f"measured.models.{name}.{table} has horizons "
                                     f"{sorted(got)}, not {sorted(keys)}")
        return self


class EvalEndSteps(_Strict):
    min: int
    median: float
    max: int


class Relifted(_Strict):
    """A Koopman model with inputs rolled out re-lifted (``x <- C step(lift(x), u)``, a
    diagnostic, not a Koopman model): pose nRMSE up to each drop's end, with its t interval,
    and the paired difference (re-lifted - the model's own rollout) over the same drops."""

    mean: float | None
    ci_low: float | None
    ci_high: float | None
    model_mean: float | None
    diff_mean: float | None
    diff_low: float | None
    diff_high: float | None
    n_drops: int
    n_diverged: int


class Metrics(_Strict):
    """The whole of ``metrics.json``."""

    entry: str
    system: str
    n_val: int
    inputs: list[str] = []
    """Inputs recorded with the trajectories (the rollouts used them); empty: none."""
    n_steps: int
    dt_model: float
    confidence: float
    horizons: list[str]
    pose_states: list[str]
    normalisation_std: list[float]
    eval_end_steps: EvalEndSteps
    left_domain: int
    params_evaluate: EvaluateConfig
    models: dict[str, ModelMetrics]
    comparisons: dict[str, list[Comparison]]
    horizon_coverage: dict[str, int]
    """Drops each from-rest horizon covers in full (``eval_end >= h``; ``to_end``: a window
    of at least one step)."""
    measured: Measured
    relifted: dict[str, Relifted] = {}
    """Entries with inputs: the re-lifted diagnostic of each Koopman model with a B."""

    @model_validator(mode="after")
    def _consistent(self) -> Metrics:
        keys = set(self.horizons)
        if set(self.comparisons) != keys:
            raise ValueError(f"comparisons has horizons {sorted(self.comparisons)}, "
                             f"not the {sorted(keys)} of `horizons`")
        if set(self.horizon_coverage) != keys:
            raise ValueError(f"horizon_coverage has horizons {sorted(self.horizon_coverage)}, "
                             f"not the {sorted(keys)} of `horizons`")
        if set(self.measured.models) != set(self.models):
            raise ValueError(f"measured.models has {sorted(self.measured.models)}, not the "
                             f"models {sorted(self.models)}")
        for name, model in self.models.items():
            for table in ("pose_nrmse", "nrmse"):
                if set(getattr(model, table)) != keys:
                    raise ValueError(f"models.{name}.{table} has horizons "
                                     f"{sorted(getattr(model, table))}, not {sorted(keys)}")
            if set(model.pose_rmse) != set(self.pose_states):
                raise ValueError(f"models.{name}.pose_rmse has states {sorted(model.pose_rmse)}"
                                 f", not the pose_states {self.pose_states}")
            if model.pose_error is not None and set(model.pose_error) != set(self.pose_states):
                raise ValueError(f"models.{name}.pose_error has states "
                                 f"{sorted(model.pose_error)}, not the pose_states "
                                 f"{self.pose_states}")
            measured = self.measured.models[name].pose_error or {}
            for key, states in measured.items():
                if set(states) != set(self.pose_states):
                    raise ValueError(f"measured.models.{name}.pose_error.{key} has states "
                                     f"{sorted(states)}, not the pose_states "
                                     f"{self.pose_states}")
        return self


def _first_error(exc: ValidationError) -> str:
    err = exc.errors()[0]
    where = ".".join(str(p) for p in err["loc"]) or "(top level)"
    more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
    return f"{where}: {err['msg']}{more}"


def parse_metrics(data: Any, source: str = "metrics.json") -> Metrics:
    """Validate a parsed metrics.json; a mismatch is an :class:`ArtefactError` naming the
    first bad field."""
    try:
        return Metrics.model_validate(data)
    except ValidationError as exc:
        raise ArtefactError(
            f"{source}: does not match the metrics schema ({_first_error(exc)}); rerun "
            "`koop evaluate` with this koopcli"
        ) from None


def load_metrics(path: Path) -> Metrics:
    """Read and validate ``data/<entry>/metrics.json``."""
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ArtefactError(f"{path}: missing; run `koop evaluate`") from None
    except (OSError, ValueError) as exc:
        raise ArtefactError(f"{path}: unreadable ({exc}); rerun `koop evaluate`") from None
    return parse_metrics(data, str(path))


# --- the scalar view `dvc exp show` / `dvc metrics show` carry --------------------------
# DVC keeps a metrics file's numbers and strings and drops lists and nulls (`horizons`,
# `outcomes: {}`, a knn's `n_lift: null`), so an experiment's metrics as `dvc exp show
# --json` reports them are read through these lenient models, not :class:`Metrics`.


class _View(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=True)


class IntervalView(_Strict):
    """:class:`Interval` with the nulls DVC dropped back as ``None``."""

    mean: float | None = None
    ci_low: float | None = None
    ci_high: float | None = None
    seed_low: float | None = None
    seed_high: float | None = None
    seed_std: float | None = None
    n_drops: int
    n_diverged: int
    n_seeds: int = 1
    seeds_sampled: bool = False


class ModelHeadlineView(_View):
    role: Literal["koopman", "yardstick"]
    n_members: int
    n_lift: int | None = None
    pose_nrmse: dict[str, IntervalView]
    nrmse: dict[str, IntervalView]

    def headline(self, metric: str = "pose_nrmse", horizon: str = TO_END) -> IntervalView:
        table: dict[str, IntervalView] = getattr(self, metric)
        return table[horizon]


class MetricsHeadlineView(_View):
    """What of metrics.json a sweep reads: entry, confidence and each model's headline."""

    entry: str
    confidence: float
    models: dict[str, ModelHeadlineView]

    @property
    def horizons(self) -> list[str]:
        return sorted({k for m in self.models.values() for k in m.pose_nrmse})


def parse_headline_view(data: Any, source: str = "metrics.json") -> MetricsHeadlineView:
    """Validate the scalar view of a metrics.json (``dvc exp show``'s ``metrics`` data)."""
    try:
        return MetricsHeadlineView.model_validate(data)
    except ValidationError as exc:
        raise ArtefactError(
            f"{source}: does not match the metrics schema ({_first_error(exc)}); rerun "
            "`koop evaluate` with this koopcli"
        ) from None
