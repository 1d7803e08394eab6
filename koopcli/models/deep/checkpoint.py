"""Per-epoch checkpoints of a deep fit: written atomically, read only if they match.

A checkpoint is written as every output is (:func:`koopcli.atomic.staged`): under its lock,
into a uniquely named temporary file beside it that is moved into place when complete, so
a crash, a full disk or a concurrent run never leaves a torn checkpoint under the real
name, and two runs never write the same temporary file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from koopcli.atomic import staged
from koopcli.errors import ArtefactError

CHECKPOINT_FORMAT = 1


def checkpoint_path(workdir: Path, family: str) -> Path:
    """Where the checkpoint of model family ``family`` lives in ``workdir``."""
    return Path(workdir) / f"{family}-checkpoint.pt"


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write ``payload`` to ``path`` atomically; the previous checkpoint survives a failure.

    Raises
    ------
    ArtefactError
        The write failed (e.g. the disk is full), or another process is writing the same
        checkpoint; the temporary file is removed.
    """
    try:
        with staged(path) as stage:
            torch.save(payload, stage.tmp)
    except RuntimeError as exc:
        # torch's zip writer reports a failed write (a full disk) as a RuntimeError
        if "writ" not in str(exc).lower():
            raise
        raise ArtefactError(
            f"could not write the training checkpoint {path} ({str(exc).splitlines()[0]}); "
            "check the free disk space and rerun"
        ) from None


def load_checkpoint(path: Path, fingerprint: str, structure: dict[str, Any]) -> dict | None:
    """The checkpoint at ``path`` if it belongs to this fit, else ``None``."""
    if not path.exists():
        return None
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # a torn or foreign file: start over rather than fail
        return None
    if (
        payload.get("format") != CHECKPOINT_FORMAT
        or payload.get("fingerprint") != fingerprint
        or payload.get("structure") != structure
    ):
        return None
    return payload
