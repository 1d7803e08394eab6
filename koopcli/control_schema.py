"""Read ``data/<entry>/control_metrics.json`` as its task's typed results.

The file names its task (``task``); the task's ``Results`` (a
:class:`~koopcli.control.schema.ControlResults`) validates it, so the report and the CLI
read control metrics through attributes, and a field renamed in a task fails here, once,
with its path. The counterpart of :mod:`koopcli.metrics_schema` for ``koop evaluate``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from koopcli.control.schema import ControlResults
from koopcli.errors import ArtefactError
from koopcli.systems import get_task

LEGACY_TASK = "block"
"""The task of a file without a ``task`` key (the block's, written before the schema)."""


def parse_control_metrics(data: Any, source: str = "control_metrics.json") -> ControlResults:
    """Validate a parsed ``control_metrics.json`` against its task's schema."""
    if not isinstance(data, dict):
        raise ArtefactError(f"{source}: not a JSON object; rerun `koop control`")
    name = str(data.get("task", LEGACY_TASK))
    try:
        task = get_task(name)
    except KeyError as exc:
        raise ArtefactError(f"{source}: {exc.args[0]}; rerun `koop control`") from None
    try:
        return task.Results.model_validate(data)  # type: ignore[return-value]
    except ValidationError as exc:
        where = "; ".join(f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}"
                          for e in exc.errors()[:5])
        raise ArtefactError(f"{source}: not the {name!r} task's control metrics ({where}); "
                            "rerun `koop control`") from None


def load_control_metrics(path: Path) -> ControlResults:
    """Read and validate ``data/<entry>/control_metrics.json``."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ArtefactError(f"{path}: missing; run `koop control`") from None
    except (OSError, ValueError) as exc:
        raise ArtefactError(f"{path}: unreadable ({exc}); rerun `koop control`") from None
    return parse_control_metrics(data, str(path))
