"""Report building blocks; ``SYSTEM_SECTIONS`` maps a system to its own figures."""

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
