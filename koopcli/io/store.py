"""Atomic zarr v3 groups: write to a temporary sibling, then swap it in.

A failed or interrupted write leaves the previous artefact untouched. Attributes are
plain JSON. Arrays are chunked along their first axis into pieces of about
``CHUNK_BYTES``, so even big trajectory sets stay a handful of files for DVC.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import uuid
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from koopcli import __version__
from koopcli.errors import ArtefactError

SCHEMA_VERSION = 1
CHUNK_BYTES = 32 * 2**20

Tree = Mapping[str, "np.ndarray | Tree"]


def _chunks(array: np.ndarray) -> tuple[int, ...]:
    if array.ndim == 0 or array.nbytes <= CHUNK_BYTES:
        return tuple(max(1, n) for n in array.shape)
    row_bytes = max(1, array.nbytes // array.shape[0])
    rows = max(1, CHUNK_BYTES // row_bytes)
    return (rows, *(max(1, n) for n in array.shape[1:]))


def _finite_or_none(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite_or_none(v) for v in value]
    return value


def _json_plain(attrs: Mapping[str, Any]) -> dict[str, Any]:
    # Round-trip through strict JSON so numpy integers fail here, not inside zarr, and
    # inf/NaN (which strict readers reject) become null.
    try:
        return json.loads(json.dumps(_finite_or_none(dict(attrs)), allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise TypeError(f"artefact attributes must be plain JSON: {exc}") from None


def _write_tree(group: zarr.Group, tree: Tree) -> None:
    for name, value in tree.items():
        if isinstance(value, Mapping):
            _write_tree(group.create_group(name), value)
            continue
        array = np.ascontiguousarray(value)
        out = group.create_array(name, shape=array.shape, dtype=array.dtype, chunks=_chunks(array))
        if array.size:
            out[...] = array


@contextmanager
def _swap_in(path: Path) -> Iterator[Path]:
    path.parent.mkdir(parents=True, exist_ok=True)
    tag = uuid.uuid4().hex[:8]
    tmp = path.with_name(f".{path.name}.tmp-{tag}")
    try:
        yield tmp
        if path.exists():
            old = path.with_name(f".{path.name}.old-{tag}")
            os.replace(path, old)
            try:
                os.replace(tmp, path)
            except BaseException:
                os.replace(old, path)
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def write_group(path: str | Path, kind: str, tree: Tree, attrs: Mapping[str, Any]) -> None:
    """Write arrays ``tree`` (nested dicts = subgroups) and ``attrs`` atomically at ``path``.

    ``kind`` names the artefact type and is checked when reading back.
    """
    full_attrs = {
        **_json_plain(attrs),
        "kind": kind,
        "schema_version": SCHEMA_VERSION,
        "koopcli_version": __version__,
    }
    with _swap_in(Path(path)) as tmp:
        root = zarr.open_group(store=str(tmp), mode="w", zarr_format=3)
        _write_tree(root, tree)
        root.attrs.update(full_attrs)


def write_file_atomic(path: str | Path, text: str) -> None:
    """Write a text file via a temporary sibling and rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:8]}")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


class Artefact:
    """A zarr group read back with checks; arrays load eagerly on ``array``."""

    def __init__(self, path: Path, group: zarr.Group, made_by: str) -> None:
        self.path = path
        self.group = group
        self.made_by = made_by
        self.attrs: dict[str, Any] = dict(group.attrs)

    def array(
        self, name: str, ndim: int | None = None, dtype_kind: str | None = None
    ) -> np.ndarray:
        """Load array ``name`` (``a/b`` for subgroups), checking its rank and dtype kind."""
        try:
            node = self.group[name]
        except KeyError:
            raise self.corrupt(f"has no array {name!r}") from None
        except Exception as exc:  # noqa: BLE001 - broken metadata of any kind
            raise self.corrupt(f"array {name!r} has unreadable metadata ({exc})") from None
        if not isinstance(node, zarr.Array):
            raise self.corrupt(f"{name!r} is not an array")
        try:
            value = np.asarray(node[...])
        except Exception as exc:  # noqa: BLE001 - any decode failure means a corrupt chunk
            raise self.corrupt(f"array {name!r} cannot be read ({type(exc).__name__})") from None
        if ndim is not None and value.ndim != ndim:
            raise self.corrupt(f"array {name!r} has {value.ndim} dims, expected {ndim}")
        if dtype_kind is not None and value.dtype.kind not in dtype_kind:
            raise self.corrupt(f"array {name!r} has dtype {value.dtype}")
        return value

    def tree(self, prefix: str) -> dict[str, Any]:
        """Every array under subgroup ``prefix``, loaded into nested dicts."""
        try:
            node = self.group[prefix]
        except KeyError:
            raise self.corrupt(f"has no group {prefix!r}") from None
        if not isinstance(node, zarr.Group):
            raise self.corrupt(f"{prefix!r} is not a group")
        out: dict[str, Any] = {name: self.array(f"{prefix}/{name}") for name in node.array_keys()}
        for name in node.group_keys():
            out[name] = self.tree(f"{prefix}/{name}")
        return out

    def attr(self, name: str, kind: type | tuple[type, ...] | None = None) -> Any:
        """Attribute ``name``, checked to exist and (if given) to be of type ``kind``."""
        if name not in self.attrs:
            raise self.corrupt(f"has no attribute {name!r}")
        value = self.attrs[name]
        if kind is not None and not isinstance(value, kind):
            raise self.corrupt(f"attribute {name!r} has the wrong type ({value!r})")
        return value

    def corrupt(self, why: str) -> ArtefactError:
        return ArtefactError(f"{self.path}: {why}; rerun {self.made_by} to remake it")


def open_group(path: str | Path, kind: str, made_by: str) -> Artefact:
    """Open an artefact written by ``write_group``, checking it exists, its kind and schema.

    ``made_by`` names the command that makes it, for the error message.
    """
    path = Path(path)
    if not path.exists():
        raise ArtefactError(f"{path}: not found; run {made_by} first")
    try:
        group = zarr.open_group(store=str(path), mode="r")
    except Exception as exc:  # noqa: BLE001 - zarr raises several types for bad stores
        raise ArtefactError(
            f"{path}: not a readable zarr group ({type(exc).__name__}); rerun {made_by}"
        ) from None
    art = Artefact(path, group, made_by)
    if art.attrs.get("kind") != kind:
        raise art.corrupt(f"is a {art.attrs.get('kind')!r} artefact, expected {kind!r}")
    version = art.attrs.get("schema_version")
    if version != SCHEMA_VERSION:
        raise art.corrupt(f"has schema_version {version!r}, this koop reads {SCHEMA_VERSION}")
    return art
