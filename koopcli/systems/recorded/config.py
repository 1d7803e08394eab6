"""``simulate.<entry>`` of a recorded entry: which file, which columns, which split.

The trajectory set an import writes must not depend on where the file lies: a renamed or
moved file with the same bytes gives the same artefact (and the same fingerprint), so DVC
reruns nothing downstream. The config therefore dumps (into the artefact's ``params`` and
its fingerprint) the *content* digest of the source, ``source_sha256``, in place of
``path``; see :func:`source_digest`. A stored config (``path`` absent, ``source_sha256``
present) validates again, so the pipeline's readers can rebuild the system from it.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_serializer, model_validator

Format = Literal["auto", "csv", "npz", "zarr", "hdf5"]
SUFFIXES: dict[str, str] = {".npz": "npz", ".zarr": "zarr", ".h5": "hdf5", ".hdf5": "hdf5",
                            ".csv": "csv"}

_DIGESTS: dict[tuple[Any, ...], str] = {}


def source_files(path: Path, fmt: str = "auto") -> list[Path]:
    """The files whose bytes make up the source: the file itself, a CSV folder's ``*.csv``
    (what the import reads), or every file below another folder (a zarr store), sorted by
    relative path."""
    if path.is_dir():
        found = path.glob("*.csv") if fmt == "csv" else path.rglob("*")
        return sorted((p for p in found if p.is_file()),
                      key=lambda p: p.relative_to(path).as_posix())
    return [path]


def source_digest(path: str | Path, fmt: str = "auto") -> str:
    """sha256 of the source's bytes (a folder: of each file's relative path and bytes, in
    sorted order), ``sha256:<hex>``; cached per process by path, size and mtime."""
    path = Path(path)
    files = source_files(path, fmt)
    stamp = tuple((str(p), (s := p.stat()).st_size, s.st_mtime_ns) for p in files)
    key = (str(path.absolute()), stamp)
    if key not in _DIGESTS:
        digest = hashlib.sha256()
        for p in files:
            if path.is_dir():
                digest.update(p.relative_to(path).as_posix().encode() + b"\0")
            with open(p, "rb") as f:
                while block := f.read(1 << 20):
                    digest.update(block)
        _DIGESTS[key] = f"sha256:{digest.hexdigest()}"
    return _DIGESTS[key]


class RecordedConfig(BaseModel):
    """Recorded trajectories as a study entry (``systems: {<entry>: recorded}``).

    A source is a folder of CSV files (one trajectory each, a header row naming the
    columns, optionally with units as ``x [m]``), or one NPZ, zarr or HDF5 file with ``t``
    (n_steps,) or (n_traj, n_steps) in s, ``x`` (n_traj, n_steps, n_state) and optionally
    ``u`` (n_traj, n_steps or n_steps - 1, n_input), ``state_names``/``state_units``
    (checked against these params when present).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    path: str | None = Field(
        None, description="the source: a CSV folder or an .npz/.zarr/.h5 file, relative to "
        "the folder koop runs in (required; not stored: the artefact records its digest)")
    format: Format = Field("auto", description="auto: by suffix (a folder is CSV)")
    time: str = Field("t", min_length=1, description="name of the time column or array, s")
    states: tuple[str, ...] = Field(
        min_length=1, description="state columns in the order of x (array files: names of "
        "x's components)")
    units: tuple[str, ...] = Field(description="unit of each state, as in the file's header")
    pose: tuple[str, ...] = Field(
        (), description="states whose error is the study's headline (the pose); empty: all")
    inputs: tuple[str, ...] = Field(
        (), description="input columns: u at row t acts from sample t to t + 1")
    input_units: tuple[str, ...] = Field((), description="unit of each input")
    val_every: int = Field(
        5, ge=2, description="every val_every-th trajectory (in file order; a CSV folder "
        "sorted by file name) is held out for validation, the rest train")
    n_steps: int | None = Field(
        None, ge=2, description="keep the first n_steps samples of each trajectory (a shorter "
        "one is refused); null: every trajectory must have the same length")
    dt: float | None = Field(
        None, gt=0, description="sample interval, s; null: the first trajectory's time step")
    time_tolerance: float = Field(
        1e-6, gt=0, lt=0.5, description="largest relative deviation of a time step from dt "
        "still taken as uniform")
    resample: bool = Field(
        False, description="a non-uniform (jittered) time column: false refuses it; true "
        "interpolates the states linearly (inputs: zero-order hold) onto t_0 + k dt")
    rows_per_chunk: int = Field(
        256, ge=1, description="trajectories read and written at once (memory of a chunk)")
    source_sha256: str | None = Field(
        None, description="optional pin of the source's digest (`koop simulate` prints it): "
        "a source with other bytes is refused, and changing the pin reruns the entry in DVC")

    @property
    def excitation(self) -> None:
        """Recorded inputs are data, not an excitation koop draws."""
        return None

    @model_validator(mode="after")
    def _consistent(self) -> RecordedConfig:
        if self.path is None and self.source_sha256 is None:
            raise ValueError("path: required (the CSV folder or the .npz/.zarr/.h5 file)")
        if len(self.units) != len(self.states):
            raise ValueError(f"units: {len(self.units)} given for {len(self.states)} states")
        if len(self.input_units) != len(self.inputs):
            raise ValueError(f"input_units: {len(self.input_units)} given for "
                             f"{len(self.inputs)} inputs")
        columns = [self.time, *self.states, *self.inputs]
        twice = sorted({c for c in columns if columns.count(c) > 1})
        if twice:
            raise ValueError(f"columns {twice} are named more than once (time, states, inputs)")
        unknown = [p for p in self.pose if p not in self.states]
        if unknown:
            raise ValueError(f"pose: {unknown} are not states ({list(self.states)})")
        return self

    @model_serializer(mode="wrap")
    def _content_not_path(self, handler: Any) -> dict[str, Any]:
        out = handler(self)
        path = out.pop("path", None)
        if path is not None and os.path.exists(path):
            out["source_sha256"] = source_digest(path, self.source_format())
        return out

    def source_format(self) -> str:
        """The source's format (``auto`` resolved by suffix; a folder is CSV)."""
        if self.format != "auto":
            return self.format
        path = Path(str(self.path))
        if path.suffix.lower() in SUFFIXES:
            return SUFFIXES[path.suffix.lower()]
        return "csv" if path.is_dir() else "unknown"
