"""The sweep's data model: the experiments ``dvc exp show`` lists and the rows of a sweep
summary (``data/sweeps/<name>/summary.json``).

Below both sweep modules: :mod:`koopcli.sweep` builds and writes them, the report
(:mod:`koopcli.report.sweep`) draws and tabulates them; neither imports the other.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel, ConfigDict

from koopcli.errors import KoopError


class SweepError(KoopError):
    """No usable experiments, dvc missing or failing, or unreadable ``exp show`` JSON."""


@dataclass(frozen=True)
class Experiment:
    """One finished experiment (or baseline commit) of ``dvc exp show``.

    ``params`` maps dotted keys (``cluster_rbf.block.rbf.eps``; keys of params files
    other than params.yaml are prefixed with ``<file>:``) to values; ``metrics`` maps each
    metrics file (``data/block/metrics.json``) to its parsed content.
    """

    name: str
    rev: str
    baseline: str
    params: dict[str, Any]
    metrics: dict[str, Any]


@dataclass(frozen=True)
class Skipped:
    """An experiment left out of a summary, and why (queued, failed, no metrics ...)."""

    name: str
    reason: str



class Row(BaseModel):
    """One experiment x model of the sweep."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    experiment: str
    baseline: str
    rev: str
    params: dict[str, Any]
    model: str
    n_lift: int | None
    mean: float | None
    ci_low: float | None
    ci_high: float | None
    seed_low: float | None
    seed_high: float | None
    n_members: int
    n_drops: int


class Summary(BaseModel):
    """``data/sweeps/<name>/summary.json``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    entry: str
    metric: str
    horizon: str
    confidence: float | None
    swept: list[str]
    experiments: list[str]
    skipped: list[dict[str, str]]
    rows: list[Row]
