"""Report building blocks; ``SYSTEM_SECTIONS`` maps a system module to its own figures.

A system without an entry gets only the generic section every entry has (error curves,
tables, paired differences, phases, spectra), so a new system needs no report code.
``SYSTEM_WINDOWS`` says, from an entry's simulate params, where its scored window ends
(the peg: its first two-point contact; the block: the end of the run).
"""

from __future__ import annotations

from collections.abc import Callable

from koopcli.report.block import block_section
from koopcli.report.block import window_words as block_window
from koopcli.report.context import ModelResults, SystemContext
from koopcli.report.document import Document
from koopcli.report.peg import peg_section
from koopcli.report.peg import window_words as peg_window

SYSTEM_SECTIONS: dict[str, Callable[[Document, SystemContext], None]] = {
    "block": block_section,
    "peg": peg_section,
}

SYSTEM_WINDOWS: dict[str, Callable[[dict], str]] = {
    "block": block_window,
    "peg": peg_window,
}
DEFAULT_WINDOW = "the end of its task window"

__all__ = ["DEFAULT_WINDOW", "SYSTEM_SECTIONS", "SYSTEM_WINDOWS", "Document", "ModelResults",
           "SystemContext"]
