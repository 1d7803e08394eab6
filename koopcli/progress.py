"""Progress bars on stderr for long loops (rich), silent when not on a terminal."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
)

_console = Console(stderr=True)


class Advance:
    """Callable handle on one bar: ``advance(n)``, or ``advance.set(done, total, info)``."""

    def __init__(self, bar: Progress, task: TaskID) -> None:
        self._bar, self._task = bar, task

    def __call__(self, n: int = 1, info: dict[str, float] | None = None) -> None:
        self._bar.update(self._task, advance=n, info=_fmt(info))

    def set(self, done: int, total: int, info: dict[str, float] | None = None) -> None:
        self._bar.update(self._task, completed=done, total=total, info=_fmt(info))


def _fmt(info: dict[str, float] | None) -> str:
    return " ".join(f"{k}={v:.3g}" for k, v in (info or {}).items())


@contextmanager
def progress_bar(description: str, total: int) -> Iterator[Advance]:
    """Yield an ``Advance`` handle; ``info`` (a dict) is shown beside the bar."""
    enabled = sys.stderr.isatty()
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("{task.fields[info]}"),
    )
    with Progress(*columns, console=_console, disable=not enabled, transient=False) as bar:
        task = bar.add_task(description, total=total, info="")
        yield Advance(bar, task)


def say(message: str) -> None:
    """One status line on stderr."""
    _console.print(message, highlight=False)
