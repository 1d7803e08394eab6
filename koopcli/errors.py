"""User-facing failures: each carries one line that says what went wrong and what to do.

The CLI prints ``error: <message>`` to stderr and exits with code 2 for any of these;
everything else is a bug and keeps its traceback.
"""

from __future__ import annotations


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
