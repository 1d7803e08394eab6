"""User-facing failures: each carries one line that says what went wrong and what to do.

The CLI prints ``error: <message>`` to stderr and exits with code 2 for any of these;
everything else is a bug and keeps its traceback.

Two helpers shape the "what to do" part of a message: :func:`did_you_mean` suggests the
closest valid name for a typo, and :func:`koop_command` writes a command to run with the
options the user gave the command that failed (``--params``, ``--data-dir``), which the CLI
records in :data:`COMMAND_OPTIONS` for the length of a command.
"""

from __future__ import annotations

import difflib
import shlex
from collections.abc import Iterable
from contextvars import ContextVar


class KoopError(Exception):
    """A failure caused by the user's input (params, paths, artefacts)."""


class ParamsError(KoopError):
    """params.yaml is missing, unreadable or invalid."""


class ArtefactError(KoopError):
    """An artefact is missing, corrupt, stale or of the wrong shape."""


class SimulationError(KoopError):
    """The integrator could not finish a trajectory with the given settings."""


class TrainingDivergedError(KoopError):
    """Training produced a NaN or exploding loss; nothing was written."""


COMMAND_OPTIONS: ContextVar[tuple[str, ...]] = ContextVar("COMMAND_OPTIONS", default=())
"""The options (``--params p.yaml``, ``--data-dir d``) the running ``koop`` command was given
that differ from their defaults, as argv words; set by the CLI, empty outside it."""


def koop_command(*args: str) -> str:
    """```koop <args> <the user's options>``` in backticks: a command a message tells the
    user to run, carrying the ``--params``/``--data-dir`` the failing command was given."""
    words = ["koop", *(str(a) for a in args), *COMMAND_OPTIONS.get()]
    return "`" + " ".join(shlex.quote(w) if w != "<entry>" and w != "<model>" else w
                          for w in words) + "`"


def closest(name: object, choices: Iterable[object]) -> str | None:
    """The choice most like ``name`` (a typo's intended word), or ``None`` if none is close."""
    options = [str(c) for c in choices]
    found = difflib.get_close_matches(str(name), options, n=1, cutoff=0.6)
    if not found:  # a case slip ("Peg") or a prefix ("rbf_lar") that difflib scores low
        found = [c for c in options if c.lower() == str(name).lower()] or [
            c for c in options if len(str(name)) >= 3 and c.startswith(str(name))][:1]
    return found[0] if found else None


def did_you_mean(name: object, choices: Iterable[object]) -> str:
    """``"; did you mean 'x'?"`` for the closest of ``choices`` to ``name``, else ``""``."""
    match = closest(name, choices)
    return f"; did you mean {match!r}?" if match is not None and match != str(name) else ""
