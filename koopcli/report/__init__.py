"""Report building blocks; ``SYSTEM_SECTIONS`` maps a system module to its own figures.

A system without an entry gets only the generic section every entry has (error curves,
tables, paired differences, phases, spectra), so a new system needs no report code.
"""

from __future__ import annotations

from collections.abc import Callable

from koopcli.report.block import block_section
from koopcli.report.context import ModelResults, SystemContext
from koopcli.report.document import Document
from koopcli.report.peg import peg_section

SYSTEM_SECTIONS: dict[str, Callable[[Document, SystemContext], None]] = {
    "block": block_section,
    "peg": peg_section,
}

__all__ = ["SYSTEM_SECTIONS", "Document", "ModelResults", "SystemContext"]
