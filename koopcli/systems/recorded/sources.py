"""Reading recorded trajectories and refusing bad ones, one trajectory at a time.

A source yields :class:`Raw` trajectories in a fixed order (a CSV folder sorted by file
name, an array file by row), each read on its own so an import holds one chunk of
trajectories, never the whole set. :func:`clean` turns a raw trajectory into states on the
uniform grid the study needs, or raises :class:`RecordedDataError` naming the file and the
line (CSV) or trajectory and sample (arrays), and the column.

The array formats (NPZ, zarr, HDF5) hold ``t`` (n_steps,) or (n_traj, n_steps), ``x``
(n_traj, n_steps, n_state), optionally ``u`` (n_traj, n_steps or n_steps - 1, n_input) and
``state_names``, ``state_units``, ``input_names``, ``input_units`` (arrays of strings, or
attributes of the zarr/HDF5 root). zarr and HDF5 are read a chunk of rows at a time; an NPZ
file is read whole (it is a zip: no partial reads).
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from koopcli.errors import KoopError
from koopcli.systems.recorded.config import RecordedConfig

_UNIT = re.compile(r"^\s*(.*?)\s*\[\s*(.*?)\s*\]\s*$")


class RecordedDataError(KoopError):
    """A recorded source that cannot be imported as it is."""


@dataclass(frozen=True)
class Raw:
    """One trajectory as read: ``t`` (n,), ``x`` (n, n_state), ``u`` (n or n - 1, n_input)
    or ``None``; ``where`` names it in errors (a file, or a file and a row); ``rows`` says
    how to name sample ``i`` (``line`` of a CSV file with a header, or ``sample``)."""

    where: str
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray | None
    rows: str = "sample"

    def row(self, i: int) -> str:
        return f"line {i + 2}" if self.rows == "line" else f"sample {i}"


def split_header(cell: str) -> tuple[str, str | None]:
    """``"x [m]"`` -> ``("x", "m")``; ``"x"`` -> ``("x", None)``."""
    match = _UNIT.match(cell)
    return (match.group(1), match.group(2)) if match else (cell.strip(), None)


def _check_units(where: str, kind: str, names: list[str], units: list[str | None],
                 wanted: dict[str, str]) -> None:
    for name, unit in zip(names, units, strict=True):
        if name in wanted and unit is not None and unit != wanted[name]:
            raise RecordedDataError(
                f"{where}: {kind} {name!r} is in {unit!r} but the params say "
                f"{wanted[name]!r}; convert the column or fix simulate.<entry>.units")


class Source:
    """A recorded source: how many trajectories, and each one in order."""

    def __init__(self, config: RecordedConfig) -> None:
        self.config = config
        self.path = Path(str(config.path))
        self.units = {config.time: "s", **dict(zip(config.states, config.units, strict=True)),
                      **dict(zip(config.inputs, config.input_units, strict=True))}

    @property
    def n_traj(self) -> int:
        raise NotImplementedError

    def trajectories(self) -> Iterator[Raw]:
        raise NotImplementedError


class CsvFolder(Source):
    """One CSV file per trajectory (``*.csv`` in the folder, sorted by name)."""

    def __init__(self, config: RecordedConfig) -> None:
        super().__init__(config)
        if not self.path.is_dir():
            raise RecordedDataError(f"{self.path}: a CSV source is a folder of .csv files, "
                                    "one trajectory each")
        self.files = sorted(self.path.glob("*.csv"))
        if not self.files:
            raise RecordedDataError(f"{self.path}: holds no .csv files")

    @property
    def n_traj(self) -> int:
        return len(self.files)

    def read(self, path: Path) -> Raw:
        cfg = self.config
        try:
            with open(path, newline="", encoding="utf-8-sig") as f:
                rows = list(csv.reader(f))
        except (OSError, UnicodeDecodeError, csv.Error) as exc:
            raise RecordedDataError(f"{path}: cannot be read as CSV ({exc})") from None
        if not rows:
            raise RecordedDataError(f"{path}: empty file; a header row names the columns")
        names, units = zip(*(split_header(c) for c in rows[0]), strict=True)
        names, units = list(names), list(units)
        want = [cfg.time, *cfg.states, *cfg.inputs]
        missing = [c for c in want if c not in names]
        if missing:
            raise RecordedDataError(f"{path}: no column {missing[0]!r} (columns: "
                                    f"{', '.join(names)}); rename it or fix the params")
        _check_units(str(path), "column", names, units, self.units)
        index = [names.index(c) for c in want]
        body = rows[1:]
        values = np.empty((len(body), len(want)))
        for i, row in enumerate(body):
            for j, col in enumerate(index):
                cell = row[col].strip() if col < len(row) else ""
                try:
                    value = float(cell) if cell else math.nan
                except ValueError:
                    raise RecordedDataError(
                        f"{path}: line {i + 2}, column {want[j]!r}: {cell!r} is not a "
                        "number") from None
                values[i, j] = value
        n_state = len(cfg.states)
        u = values[:, 1 + n_state:] if cfg.inputs else None
        return Raw(str(path), values[:, 0], values[:, 1:1 + n_state], u, rows="line")

    def trajectories(self) -> Iterator[Raw]:
        for path in self.files:
            yield self.read(path)


def _strings(value: Any) -> list[str] | None:
    if value is None:
        return None
    return [str(v) for v in np.asarray(value).reshape(-1).tolist()]


class ArrayFile(Source):
    """``t``, ``x`` and ``u`` arrays in an NPZ, zarr or HDF5 file."""

    def __init__(self, config: RecordedConfig, fmt: str, zip_store: Any = None) -> None:
        super().__init__(config)
        if not self.path.exists():
            raise RecordedDataError(f"{self.path}: not found; give simulate.<entry>.path")
        self.fmt = fmt
        # the read-only store class of a zipped zarr store (the importer passes koop's own,
        # which also reads the artefacts koop packs); default zarr's
        self.zip_store = zip_store
        self.arrays, self.attrs = self._open()
        cfg = self.config
        for key in (cfg.time, "x", *(("u",) if cfg.inputs else ())):
            if key not in self.arrays:
                raise RecordedDataError(f"{self.path}: no array {key!r} (holds "
                                        f"{', '.join(sorted(self.arrays))})")
        x = self.arrays["x"]
        if len(x.shape) != 3 or x.shape[2] != len(cfg.states):
            raise RecordedDataError(
                f"{self.path}: x has shape {tuple(x.shape)}; need (n_traj, n_steps, "
                f"{len(cfg.states)}) for the states {list(cfg.states)}")
        t = self.arrays[cfg.time]
        if tuple(t.shape) not in ((x.shape[1],), tuple(x.shape[:2])):
            raise RecordedDataError(f"{self.path}: {cfg.time} has shape {tuple(t.shape)}; need "
                                    f"({x.shape[1]},) or {tuple(x.shape[:2])} for x")
        if cfg.inputs:
            u = self.arrays["u"]
            if (len(u.shape) != 3 or u.shape[0] != x.shape[0]
                    or u.shape[1] not in (x.shape[1], x.shape[1] - 1)
                    or u.shape[2] != len(cfg.inputs)):
                raise RecordedDataError(
                    f"{self.path}: u has shape {tuple(u.shape)}; need ({x.shape[0]}, "
                    f"{x.shape[1]} or {x.shape[1] - 1}, {len(cfg.inputs)})")
        self._check_names("state", cfg.states, cfg.units)
        self._check_names("input", cfg.inputs, cfg.input_units)

    def _meta(self, key: str) -> list[str] | None:
        if key in self.arrays:
            return _strings(np.asarray(self.arrays[key]))
        return _strings(self.attrs.get(key))

    def _check_names(self, kind: str, names: tuple[str, ...], units: tuple[str, ...]) -> None:
        stored = self._meta(f"{kind}_names")
        if stored is not None and stored != list(names):
            missing = [n for n in names if n not in stored]
            what = f"no {kind} {missing[0]!r}" if missing else f"{kind}s in another order"
            raise RecordedDataError(f"{self.path}: {kind}_names {stored} has {what} than the "
                                    f"params ({list(names)})")
        stored_units = self._meta(f"{kind}_units")
        if stored_units is not None:
            if len(stored_units) != len(names):
                raise RecordedDataError(f"{self.path}: {kind}_units has {len(stored_units)} "
                                        f"entries for {len(names)} {kind}s")
            _check_units(str(self.path), kind, list(names), list(stored_units),
                         dict(zip(names, units, strict=True)))

    def _open(self) -> tuple[dict[str, Any], dict[str, Any]]:
        if self.fmt == "npz":
            try:
                with np.load(self.path, allow_pickle=False) as f:
                    return {k: f[k] for k in f.files}, {}
            except (OSError, ValueError) as exc:
                raise RecordedDataError(f"{self.path}: not a readable NPZ file ({exc})") from None
        if self.fmt == "zarr":
            import zarr

            try:
                if self.path.is_file():  # a zarr store zipped, as koop packs its artefacts
                    opener = self.zip_store or zarr.storage.ZipStore
                    store: Any = opener(self.path, mode="r")
                else:
                    store = str(self.path)
                group = zarr.open_group(store=store, mode="r")
            except Exception as exc:  # noqa: BLE001 - zarr raises several types
                raise RecordedDataError(
                    f"{self.path}: not a readable zarr group ({type(exc).__name__})") from None
            return {k: group[k] for k in group.array_keys()}, dict(group.attrs)
        try:
            import h5py
        except ImportError:
            raise RecordedDataError(f"{self.path}: reading HDF5 needs h5py; "
                                    "`pip install h5py` (or the koopcli[hdf5] extra)") from None
        try:
            f = h5py.File(self.path, "r")
        except OSError as exc:
            raise RecordedDataError(f"{self.path}: not a readable HDF5 file ({exc})") from None
        return ({k: f[k] for k in f.keys() if isinstance(f[k], h5py.Dataset)},
                {k: v for k, v in f.attrs.items()})

    @property
    def n_traj(self) -> int:
        return int(self.arrays["x"].shape[0])

    def trajectories(self) -> Iterator[Raw]:
        cfg = self.config
        rows = cfg.rows_per_chunk
        x_all, t_all = self.arrays["x"], self.arrays[cfg.time]
        u_all = self.arrays["u"] if cfg.inputs else None
        shared = len(t_all.shape) == 1
        t_shared = np.asarray(t_all[...], dtype=np.float64) if shared else None
        for lo in range(0, self.n_traj, rows):
            x = np.asarray(x_all[lo:lo + rows], dtype=np.float64)
            t = None if shared else np.asarray(t_all[lo:lo + rows], dtype=np.float64)
            u = None if u_all is None else np.asarray(u_all[lo:lo + rows], dtype=np.float64)
            for k in range(x.shape[0]):
                yield Raw(f"{self.path}: trajectory {lo + k}",
                          t_shared if t is None else t[k], x[k], None if u is None else u[k])


def open_source(config: RecordedConfig, zip_store: Any = None) -> Source:
    """The source ``config.path`` names, by ``format``; ``zip_store``: the read-only store
    class a zipped zarr source is opened with (default ``zarr.storage.ZipStore``)."""
    path = Path(str(config.path))
    if not path.exists():
        raise RecordedDataError(f"{path}: not found; give simulate.<entry>.path (a CSV folder "
                                "or an .npz/.zarr/.h5 file)")
    fmt = config.source_format()
    if fmt == "csv":
        return CsvFolder(config)
    if fmt in ("npz", "zarr", "hdf5"):
        return ArrayFile(config, fmt, zip_store)
    raise RecordedDataError(f"{path}: cannot tell its format from the suffix; set "
                            "simulate.<entry>.format to csv, npz, zarr or hdf5")


# --- checks ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Grid:
    """The uniform grid every trajectory of a set is put on: ``n_steps`` samples ``dt``
    apart, s (from the params, else from the first trajectory)."""

    dt: float
    n_steps: int


def _check_finite(raw: Raw, values: np.ndarray, names: list[str]) -> None:
    bad = ~np.isfinite(values)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        n_bad = int(bad.any(axis=1).sum())
        raise RecordedDataError(
            f"{raw.where}: {raw.row(int(i))}, column {names[int(j)]!r}: missing or NaN value "
            f"({n_bad} such row(s)); fill the gap or drop the trajectory")


def check_time(raw: Raw, config: RecordedConfig, dt: float | None) -> float:
    """The trajectory's sample interval, s, after refusing a time column that is not
    finite, repeats a time, goes back, or (without ``resample``) is not uniform to
    ``time_tolerance`` or not on ``dt``."""
    t = raw.t
    _check_finite(raw, t[:, None], [config.time])
    if t.shape[0] < 2:
        raise RecordedDataError(f"{raw.where}: {t.shape[0]} sample(s); a trajectory needs 2")
    step = np.diff(t)
    same = np.flatnonzero(step == 0)
    if same.size:
        i = int(same[0])
        raise RecordedDataError(
            f"{raw.where}: {raw.row(i)} and {raw.row(i + 1)} have the same time {float(t[i])!r} s "
            "(duplicate timestamp); drop one of them")
    back = np.flatnonzero(step < 0)
    if back.size:
        i = int(back[0]) + 1
        raise RecordedDataError(f"{raw.where}: {raw.row(i)}: time {float(t[i])!r} s is before the "
                                f"previous sample's {float(t[i - 1])!r} s; sort the rows by time")
    want = dt if dt is not None else (config.dt or float(np.median(step)))
    if config.resample:
        return want
    off = np.abs(step - want) > config.time_tolerance * want
    if off.any():
        i = int(np.flatnonzero(off)[0]) + 1
        raise RecordedDataError(
            f"{raw.where}: {raw.row(i)}: time step {step[i - 1]:.6g} s is not the sample "
            f"interval {want:.6g} s (a non-uniform or jittered time column); set "
            "simulate.<entry>.resample: true to interpolate onto a uniform grid, or fix the "
            "time column")
    return want


def _hold(t: np.ndarray, values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Zero-order hold of ``values`` (n, k) sampled at ``t`` onto ``grid``."""
    idx = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, t.shape[0] - 1)
    return values[idx]


def clean(raw: Raw, config: RecordedConfig, grid: Grid | None
          ) -> tuple[Grid, np.ndarray, np.ndarray | None]:
    """States (n_steps, n_state) and inputs (n_steps - 1, n_input) of ``raw`` on ``grid``
    (``None``: the grid is set by this, the first trajectory), or ``RecordedDataError``."""
    dt = check_time(raw, config, None if grid is None else grid.dt)
    names = list(config.states)
    _check_finite(raw, raw.x, names)
    if raw.u is not None:
        n_u = raw.u.shape[0]
        _check_finite(raw, raw.u[: raw.t.shape[0] - 1] if n_u == raw.t.shape[0] else raw.u,
                      list(config.inputs))
    t, x, u = raw.t, raw.x, raw.u
    if config.resample:
        n_avail = int(math.floor((t[-1] - t[0]) / dt * (1 + 1e-12))) + 1
        times = t[0] + np.arange(n_avail) * dt
        x = np.stack([np.interp(times, t, x[:, j]) for j in range(x.shape[1])], axis=1)
        if u is not None:
            u = _hold(t[: u.shape[0]], u, times)
    n_have = x.shape[0]
    if grid is None:
        n_steps = config.n_steps or n_have
        grid = Grid(dt=dt, n_steps=n_steps)
    if n_have < grid.n_steps or (config.n_steps is None and n_have != grid.n_steps):
        hint = ("" if config.n_steps is not None else
                f"; set simulate.<entry>.n_steps to at most {min(n_have, grid.n_steps)} to "
                "keep that many leading samples of each")
        raise RecordedDataError(
            f"{raw.where}: {n_have} samples where the set has {grid.n_steps} (ragged "
            f"lengths){hint}")
    x = x[: grid.n_steps]
    if u is not None:
        u = u[: grid.n_steps - 1]
    return grid, np.ascontiguousarray(x, dtype=np.float64), (
        None if u is None else np.ascontiguousarray(u, dtype=np.float64))
