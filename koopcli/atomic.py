"""Atomic replacement of an output, file or folder: one lock, one temporary sibling, one swap.

Every output koop writes (a packed artefact, metrics.json, a report, a folder of digests, a
training checkpoint) goes through :func:`staged`:

- Only one process writes an output at a time: :func:`output_lock` holds an ``flock`` on a
  hidden lock file beside it (``.<name>.lock``). The holder removes what killed runs of the
  same output left behind (``.<name>.tmp-*``, ``.<name>.old-*``; :func:`clean_leftovers`).
- The new content is written into a temporary sibling ``.<name>.tmp-<tag>`` and moved into
  place only when complete, so a failed or interrupted write leaves the previous output
  untouched; the temporary (and any scratch beside it) is removed whatever happens.
- A write error (a full disk, a read-only folder) becomes an ``ArtefactError`` that names
  the output, not its temporary sibling (:func:`write_error`).

Below ``io`` (it knows no zarr) so that the math packages' own outputs (the deep fits'
checkpoints) are written the same way.
"""

from __future__ import annotations

import errno
import fcntl
import os
import shutil
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from koopcli.errors import ArtefactError

# --- errors -------------------------------------------------------------------------


def _advice(exc: OSError) -> str:
    if exc.errno == errno.ENOSPC or exc.errno == errno.EDQUOT:
        return "free disk space and rerun"
    if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return "the folder is not writable; choose another path or fix its permissions"
    if exc.errno in (errno.ENOTDIR, errno.EEXIST):
        return "a file stands where a folder should be"
    return "check the path"


def write_error(path: Path, exc: OSError) -> ArtefactError:
    """The one-line error for a failed write of ``path`` (the artefact, not a temp file)."""
    why = exc.strerror or type(exc).__name__
    return ArtefactError(
        f"{path}: cannot be written ({why}); {_advice(exc)}; the previous {path.name}, "
        "if any, was kept"
    )


# --- locking and leftovers ----------------------------------------------------------

_HELD: dict[Path, tuple[int, int]] = {}
"""Locks this process holds: resolved output path -> (file descriptor, depth)."""


def lock_path(path: Path) -> Path:
    return path.with_name(f".{path.name}.lock")


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def clean_leftovers(path: Path) -> list[Path]:
    """Remove temporary and aside copies of ``path`` left by killed runs; call under the lock.

    A run killed between moving the old artefact aside and moving the new one in leaves no
    ``path`` and one ``.old-*`` copy: that copy is the last good artefact and is put back.
    """
    removed: list[Path] = []
    if not path.parent.is_dir():
        return removed
    aside = sorted(path.parent.glob(f".{path.name}.old-*"))
    if not path.exists() and len(aside) == 1:
        os.replace(aside[0], path)
    for pattern in (f".{path.name}.tmp-*", f".{path.name}.old-*"):
        for stale in path.parent.glob(pattern):
            _remove(stale)
            removed.append(stale)
    return removed


@contextmanager
def output_lock(path: str | Path) -> Iterator[None]:
    """Hold the write lock of output ``path`` (re-entrant within a process).

    A second process that asks for it gets an ``ArtefactError`` at once. The lock file is
    removed on release; a holder checks it locked the file that is on disk, so a release
    racing a new lock cannot let two writers in.
    """
    path = Path(path)
    key = path.resolve()
    if key in _HELD:
        fd, depth = _HELD[key]
        _HELD[key] = (fd, depth + 1)
        try:
            yield
        finally:
            fd, depth = _HELD[key]
            _HELD[key] = (fd, depth - 1)
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise write_error(path, exc) from None
    lock = lock_path(path)
    while True:
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise write_error(path, exc) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise ArtefactError(
                f"{path}: another koop process is writing it (lock {lock.name}); wait for it "
                "to finish"
            ) from None
        try:
            same = os.fstat(fd).st_ino == os.stat(lock).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the holder before us removed it between our open and lock
    _HELD[key] = (fd, 1)
    try:
        clean_leftovers(path)
        yield
    finally:
        fd, depth = _HELD.pop(key)
        lock.unlink(missing_ok=True)
        os.close(fd)


# --- staging ------------------------------------------------------------------------


def _swap(tmp: Path, path: Path, tag: str) -> None:
    """Move ``tmp`` to ``path``. A file over a file is one ``os.replace``; anything else
    (a folder, or a file where a folder stood) moves the old one aside first, so a run
    killed between the two moves leaves the ``.old-*`` copy :func:`clean_leftovers` puts
    back."""
    if not path.exists() or (path.is_file() and tmp.is_file()):
        os.replace(tmp, path)
        return
    old = path.with_name(f".{path.name}.old-{tag}")
    os.replace(path, old)
    try:
        os.replace(tmp, path)
    except BaseException:
        os.replace(old, path)
        raise
    _remove(old)


@dataclass
class Staging:
    """The temporaries of an output being written (see :func:`staged`)."""

    path: Path
    """The output."""
    tmp: Path
    """``.<name>.tmp-<tag>``: what the writer fills (a file or a folder)."""
    result: Path = field(init=False)
    """What is moved to :attr:`path` on a clean exit: :attr:`tmp`, unless the writer points
    it at one of its :meth:`sibling` temporaries (a packed artefact's zip)."""
    _siblings: list[Path] = field(default_factory=list, init=False)

    def __post_init__(self) -> None:
        self.result = self.tmp

    def sibling(self, suffix: str) -> Path:
        """A further temporary ``<tmp><suffix>`` (``.<name>.tmp-<tag>.zip``), removed with
        :attr:`tmp` at the end."""
        extra = self.tmp.with_name(f"{self.tmp.name}{suffix}")
        self._siblings.append(extra)
        return extra


@contextmanager
def staged(path: str | Path) -> Iterator[Staging]:
    """Replace output ``path`` atomically by what the block writes to ``staging.tmp``.

    Under the output's lock (:func:`output_lock`); on a clean exit ``staging.result`` is
    moved into place (:func:`_swap`), on any failure the previous ``path`` stays as it was.
    Either way the temporaries are removed. An ``OSError`` becomes :func:`write_error` of
    ``path``; any other exception passes through unchanged.
    """
    path = Path(path)
    tag = uuid.uuid4().hex[:8]
    stage = Staging(path, path.with_name(f".{path.name}.tmp-{tag}"))
    with output_lock(path):
        try:
            yield stage
            _swap(stage.result, path, tag)
        except OSError as exc:
            raise write_error(path, exc) from None
        finally:
            for leftover in (stage.tmp, *stage._siblings):
                _remove(leftover)
