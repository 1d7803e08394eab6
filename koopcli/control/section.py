"""What a control task's report section is made of, as plain data: paragraphs, tables,
figures and the place of the solve-time figure. The report renders them
(:mod:`koopcli.report.control`); a task builds them from its typed metrics without knowing the
report's document type."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Paragraph:
    text: str


@dataclass(frozen=True)
class Table:
    header: Sequence[str]
    rows: Sequence[Sequence[object]]


@dataclass(frozen=True)
class Figure:
    figure: Any
    """A matplotlib figure (the report closes it once drawn)."""
    caption: str


@dataclass(frozen=True)
class SolveTimes:
    """The solve-time histograms of every controller, with ``caption``, where the machine
    that renders the report recorded them (else a line that says so)."""

    caption: str


Item = Paragraph | Table | Figure | SolveTimes
"""One piece of a control task's report section."""
