"""Atomic, checked zarr v3 groups: write to a temporary sibling, verify, then swap it in.

Writing (every output, through :func:`koopcli.atomic.staged`):
- A failed or interrupted write leaves the previous artefact untouched. A write error (a
  full disk, a read-only folder) becomes an ``ArtefactError`` that names the artefact, not
  its temporary sibling.
- Only one process writes an output at a time: ``output_lock`` holds an ``flock`` on a
  hidden lock file beside it. The holder removes what killed runs of the same output left
  behind (``.<name>.tmp-*``, ``.<name>.old-*``). Both live in :mod:`koopcli.atomic`
  (re-exported here), below ``io``, so the deep fits' checkpoints are written the same way.
- Arrays are chunked along their first axis into pieces of about ``CHUNK_BYTES``. Each
  chunk carries a CRC32C checksum, and each array records its shape, dtype, a BLAKE2b
  digest of its bytes and whether it is finite.
- Arrays can be written piece by piece (``GroupWriter.write``, or ``write_region`` from
  another process), so a writer holds one chunk in memory, not the whole artefact.
- A sealed artefact is packed into one file, a zip of the group's files (``pack``: members
  sorted, one fixed time stamp, stored as they are since zarr compressed the chunks), and
  that file is renamed into place. One file, not a folder of hundreds, is what DVC hashes
  and walks for each stage that lists the artefact (benchmarks/README.md), and the same
  arrays give the same bytes.

Reading (``open_group`` / ``Artefact``): a packed artefact (a zip) or a group folder.
- A file that is not a readable zip (truncated, overwritten) is an ``ArtefactError`` that
  names it and the command that remakes it.
- A ``zarr.json`` anywhere in the artefact (the root group, a subgroup, an array) that is
  empty, truncated or not a zarr v3 JSON document is an ``ArtefactError`` that names the
  file and the command that remakes it, before zarr parses any of them.
- A chunk that is missing, fails its checksum or no longer matches the digest is an
  ``ArtefactError`` that names the array and the command that remakes it.
- So is a non-finite value where the artefact promised finite values, or an array too big
  for the memory that is free.

Attributes are plain JSON.
"""

from __future__ import annotations

import hashlib
import json
import math
import zipfile
from collections.abc import AsyncIterator, Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.codecs import Crc32cCodec, ZstdCodec
from zarr.storage import ZipStore

from koopcli import __version__
from koopcli.atomic import lock_path as lock_path  # the CLI and tests take them from here
from koopcli.atomic import output_lock as output_lock
from koopcli.atomic import staged
from koopcli.errors import ArtefactError

SCHEMA_VERSION = 2
"""2: per-chunk CRC32C and per-array digests (1 had neither)."""

CHUNK_BYTES = 32 * 2**20
DIGEST = "blake2b-128"
MEMORY_HEADROOM = 0.8
"""An array may use at most this share of the memory that is free when it is loaded."""

Tree = Mapping[str, "np.ndarray | Tree"]


# --- writing ------------------------------------------------------------------------


def rows_per_chunk(shape: tuple[int, ...], itemsize: int) -> int:
    """Rows of an array of ``shape`` per zarr chunk: at most ``shape[0]`` and at most
    ``CHUNK_BYTES`` per chunk (at least one row)."""
    if not shape:
        return 1
    row_bytes = max(1, math.prod(shape[1:]) * itemsize)
    return max(1, min(max(1, shape[0]), CHUNK_BYTES // row_bytes))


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


def _pieces(array: zarr.Array) -> Iterator[np.ndarray]:
    """The array in row blocks of one chunk each (a 0-d array as one piece)."""
    if array.ndim == 0:
        yield np.asarray(array[...])
        return
    rows = array.chunks[0]
    for start in range(0, max(array.shape[0], 1), rows):
        yield np.asarray(array[start:start + rows])


def _scan(array: zarr.Array) -> tuple[str, bool]:
    """(digest of the C-order bytes, all values finite) of a stored array."""
    digest = hashlib.blake2b(digest_size=16)
    finite = True
    for piece in _pieces(array):
        digest.update(np.ascontiguousarray(piece).tobytes())
        if finite and piece.dtype.kind in "fc":
            finite = bool(np.isfinite(piece).all())
    return f"{DIGEST}:{digest.hexdigest()}", finite


def write_region(group_path: str | Path, name: str, start: int, values: np.ndarray) -> None:
    """Write rows ``start:start+len(values)`` of array ``name`` in a group being written.

    For other processes (Dask workers) that fill an artefact a ``GroupWriter`` created;
    regions should start on chunk boundaries so no two writers share a chunk.
    """
    array = zarr.open_array(store=str(Path(group_path) / name), mode="r+")
    # an all-fill-value chunk must still be stored, or a reader counts it as missing
    array = array.with_config({"write_empty_chunks": True})
    values = np.asarray(values)
    array[start:start + values.shape[0]] = values


class GroupWriter:
    """An artefact being written into a temporary group; see ``open_writer``."""

    def __init__(self, path: Path, tmp: Path, kind: str) -> None:
        self.path = path
        self.tmp = tmp
        self.kind = kind
        self.attrs: dict[str, Any] = {}
        self._root = zarr.open_group(store=str(tmp), mode="w", zarr_format=3)
        self._finite: dict[str, bool] = {}

    def create(
        self, name: str, shape: tuple[int, ...], dtype: Any, finite: bool = True,
        chunk_rows: int | None = None,
    ) -> int:
        """Create array ``name`` (``a/b`` makes subgroups); returns its rows per chunk.

        ``finite``: the array must hold only finite values (checked when the write ends).
        """
        dtype = np.dtype(dtype)
        shape = tuple(int(n) for n in shape)
        rows = chunk_rows or rows_per_chunk(shape, dtype.itemsize)
        chunks = (rows, *(max(1, n) for n in shape[1:])) if shape else ()
        parent, _, leaf = name.rpartition("/")
        group = self._root.require_group(parent) if parent else self._root
        group.create_array(
            leaf, shape=shape, dtype=dtype, chunks=chunks,
            compressors=[ZstdCodec(), Crc32cCodec()],
            # flat chunk keys (c.0.0 beside zarr.json, not c/0/0): a third of the folders,
            # which is what DVC walks per directory dep (benchmarks/README.md)
            chunk_key_encoding={"name": "default", "separator": "."},
            config={"write_empty_chunks": True},
        )
        self._finite[name] = finite and dtype.kind in "fc"
        return rows

    def write(self, name: str, start: int, values: np.ndarray) -> None:
        """Write rows ``start:`` of array ``name``."""
        write_region(self.tmp, name, start, values)

    def put(self, name: str, value: np.ndarray, finite: bool = True) -> None:
        """Create array ``name`` and write all of ``value``."""
        value = np.ascontiguousarray(value)
        self.create(name, value.shape, value.dtype, finite)
        if value.size:
            array = self._root[name].with_config({"write_empty_chunks": True})
            array[...] = value

    def put_tree(self, tree: Tree, prefix: str = "", finite: bool = True) -> None:
        """Every array of nested mapping ``tree`` (nested dicts become subgroups)."""
        for name, value in tree.items():
            full = f"{prefix}{name}"
            if isinstance(value, Mapping):
                self._root.require_group(full)
                self.put_tree(value, f"{full}/", finite)
            else:
                self.put(full, value, finite)

    def _seal(self) -> None:
        """Check every array is complete and finite where promised; record its digest."""
        for name, must_be_finite in self._finite.items():
            array = self._root[name]
            if array.size and array.nchunks_initialized != array.nchunks:
                raise ArtefactError(
                    f"{self.path}: array {name!r} was not completely written "
                    f"({array.nchunks_initialized} of {array.nchunks} chunks); nothing was "
                    "replaced"
                )
            digest, finite = _scan(array)
            if must_be_finite and not finite:
                raise ArtefactError(
                    f"{self.path}: array {name!r} holds non-finite values; nothing was "
                    "replaced"
                )
            array.attrs.update({"digest": digest, "shape": list(array.shape),
                                "dtype": str(array.dtype), "finite": finite})
        self._root.attrs.update({
            **_json_plain(self.attrs),
            "kind": self.kind,
            "schema_version": SCHEMA_VERSION,
            "koopcli_version": __version__,
        })


PACKED_TIME = (1980, 1, 1, 0, 0, 0)
"""The time stamp of every member of a packed artefact (the zip format's earliest)."""


def pack(folder: Path, target: Path) -> None:
    """Zip every file under group ``folder`` into ``target``, byte-stably: members sorted by
    their relative path, one time stamp and mode, stored uncompressed (each member is one
    zarr chunk, already compressed, or a small ``zarr.json``)."""
    files = sorted((p.relative_to(folder).as_posix(), p) for p in folder.rglob("*")
                   if p.is_file())
    with zipfile.ZipFile(target, "w", compression=zipfile.ZIP_STORED,
                         allowZip64=True) as archive:
        for name, file in files:
            info = zipfile.ZipInfo(name, date_time=PACKED_TIME)
            info.external_attr = 0o644 << 16
            info.compress_type = zipfile.ZIP_STORED
            archive.writestr(info, file.read_bytes())


@contextmanager
def open_writer(path: str | Path, kind: str) -> Iterator[GroupWriter]:
    """Write artefact ``path`` of type ``kind``: fill the writer, and on a clean exit it is
    sealed (digests, attrs), packed and swapped in (:func:`koopcli.atomic.staged`: under
    the output's lock, the previous artefact kept on any failure)."""
    path = Path(path)
    with staged(path) as stage:
        writer = GroupWriter(path, stage.tmp, kind)
        yield writer
        writer._seal()
        stage.result = stage.sibling(".zip")
        pack(stage.tmp, stage.result)


def write_group(
    path: str | Path, kind: str, tree: Tree, attrs: Mapping[str, Any], finite: bool = True
) -> None:
    """Write arrays ``tree`` (nested dicts = subgroups) and ``attrs`` atomically at ``path``.

    ``kind`` names the artefact type and is checked when reading back; ``finite``: every
    float array must be finite (else nothing is written).
    """
    attrs = _json_plain(attrs)
    with open_writer(path, kind) as writer:
        writer.put_tree(tree, finite=finite)
        writer.attrs.update(attrs)


def write_file_atomic(path: str | Path, text: str | bytes) -> None:
    """Write a text (or bytes) file atomically (:func:`koopcli.atomic.staged`)."""
    with staged(path) as stage:
        if isinstance(text, bytes):
            stage.tmp.write_bytes(text)
        else:
            stage.tmp.write_text(text)


def write_folder_atomic(path: str | Path, files: Mapping[str, str]) -> None:
    """Replace folder ``path`` by one holding exactly ``files`` (name -> text), atomically
    (:func:`koopcli.atomic.staged`)."""
    with staged(path) as stage:
        stage.tmp.mkdir(parents=True)
        for name, text in files.items():
            (stage.tmp / name).write_text(text)


# --- reading ------------------------------------------------------------------------


def size_text(n_bytes: float) -> str:
    """``n_bytes`` in the largest binary unit that keeps it at least 1 (``3.2 GiB``)."""
    for unit, scale in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n_bytes >= scale:
            return f"{n_bytes / scale:.1f} {unit}"
    return f"{int(n_bytes)} B"


def available_memory() -> int:
    """Bytes of memory free for new allocations now."""
    import psutil

    return int(psutil.virtual_memory().available)


class Artefact:
    """A zarr group read back with checks; arrays load eagerly on ``array``."""

    def __init__(self, path: Path, group: zarr.Group, made_by: str) -> None:
        self.path = path
        self.group = group
        self.made_by = made_by
        self.attrs: dict[str, Any] = dict(group.attrs)

    def _node(self, name: str) -> zarr.Array:
        try:
            node = self.group[name]
        except KeyError:
            raise self.corrupt(f"has no array {name!r}") from None
        except Exception as exc:  # noqa: BLE001 - broken metadata of any kind
            raise self.corrupt(f"array {name!r} has unreadable metadata ({exc})") from None
        if not isinstance(node, zarr.Array):
            raise self.corrupt(f"{name!r} is not an array")
        return node

    def _check_record(self, name: str, node: zarr.Array) -> dict[str, Any]:
        record = dict(node.attrs)
        if "digest" not in record:
            raise self.corrupt(f"array {name!r} has no digest")
        if record.get("shape") != list(node.shape) or record.get("dtype") != str(node.dtype):
            raise self.corrupt(
                f"array {name!r} is {node.dtype}{list(node.shape)}, it was written as "
                f"{record.get('dtype')}{record.get('shape')}"
            )
        if node.size and node.nchunks_initialized != node.nchunks:
            missing = node.nchunks - node.nchunks_initialized
            raise self.corrupt(f"array {name!r} is missing {missing} of {node.nchunks} chunks")
        return record

    def _check_values(self, name: str, record: dict[str, Any], digest: str, finite: bool,
                      want_finite: bool | None) -> None:
        if digest != record["digest"]:
            raise self.corrupt(f"array {name!r} differs from its digest (changed on disk)")
        if want_finite is None:
            want_finite = bool(record.get("finite", False))
        if want_finite and not finite:
            raise self.corrupt(f"array {name!r} holds non-finite values")

    def array(
        self, name: str, ndim: int | None = None, dtype_kind: str | None = None,
        finite: bool | None = None,
    ) -> np.ndarray:
        """Load array ``name`` (``a/b`` for subgroups), checking its chunks, digest, rank
        and dtype kind. ``finite``: True requires finite values, None requires them where
        the writer recorded them."""
        node = self._node(name)
        record = self._check_record(name, node)
        nbytes = node.size * node.dtype.itemsize
        free = available_memory()
        if nbytes > MEMORY_HEADROOM * free:
            raise self.corrupt(
                f"array {name!r} needs {size_text(nbytes)} of memory, more than "
                f"{MEMORY_HEADROOM:.0%} of the {size_text(free)} free",
                rerun=False,
            )
        try:
            value = np.asarray(node[...])
        except Exception as exc:  # noqa: BLE001 - any decode failure means a corrupt chunk
            raise self.corrupt(
                f"array {name!r} has a corrupt chunk ({type(exc).__name__}: {exc})"
            ) from None
        # a view of the bytes, not a copy: the memory check above allowed one array
        digest = hashlib.blake2b(np.ascontiguousarray(value).reshape(-1).view(np.uint8),
                                 digest_size=16)
        all_finite = value.dtype.kind not in "fc" or bool(np.isfinite(value).all())
        self._check_values(name, record, f"{DIGEST}:{digest.hexdigest()}", all_finite, finite)
        if ndim is not None and value.ndim != ndim:
            raise self.corrupt(f"array {name!r} has {value.ndim} dims, expected {ndim}")
        if dtype_kind is not None and value.dtype.kind not in dtype_kind:
            raise self.corrupt(f"array {name!r} has dtype {value.dtype}")
        return value

    def verified(self, name: str, finite: bool | None = None) -> zarr.Array:
        """Array ``name`` as a zarr array for chunk-wise reads, after checking every chunk
        and the digest one chunk at a time (memory of one chunk)."""
        node = self._node(name)
        record = self._check_record(name, node)
        try:
            digest, all_finite = _scan(node)
        except Exception as exc:  # noqa: BLE001 - any decode failure means a corrupt chunk
            raise self.corrupt(
                f"array {name!r} has a corrupt chunk ({type(exc).__name__}: {exc})"
            ) from None
        self._check_values(name, record, digest, all_finite, finite)
        return node

    def subgroup(self, name: str) -> zarr.Group:
        """Subgroup ``name`` (``a/b`` for nested ones)."""
        try:
            node = self.group[name]
        except KeyError:
            raise self.corrupt(f"has no group {name!r}") from None
        except Exception as exc:  # noqa: BLE001 - broken metadata of any kind
            raise self.corrupt(f"group {name!r} has unreadable metadata ({exc})") from None
        if not isinstance(node, zarr.Group):
            raise self.corrupt(f"{name!r} is not a group")
        return node

    def children(self, name: str) -> tuple[list[str], list[str]]:
        """(array names, subgroup names) of subgroup ``name``, sorted."""
        node = self.subgroup(name)
        try:
            return sorted(node.array_keys()), sorted(node.group_keys())
        except Exception as exc:  # noqa: BLE001 - a member's metadata is broken
            raise self.corrupt(f"group {name!r} has a member with unreadable metadata "
                               f"({exc})") from None

    def tree(self, prefix: str, finite: bool | None = None) -> dict[str, Any]:
        """Every array under subgroup ``prefix``, loaded into nested dicts."""
        arrays, groups = self.children(prefix)
        out: dict[str, Any] = {
            name: self.array(f"{prefix}/{name}", finite=finite) for name in arrays
        }
        for name in groups:
            out[name] = self.tree(f"{prefix}/{name}", finite)
        return out

    def attr(self, name: str, kind: type | tuple[type, ...] | None = None) -> Any:
        """Attribute ``name``, checked to exist and (if given) to be of type ``kind``."""
        if name not in self.attrs:
            raise self.corrupt(f"has no attribute {name!r}")
        value = self.attrs[name]
        if kind is not None and not isinstance(value, kind):
            raise self.corrupt(f"attribute {name!r} has the wrong type ({value!r})")
        return value

    def corrupt(self, why: str, rerun: bool = True) -> ArtefactError:
        tail = f"; rerun {self.made_by} to remake it" if rerun else ""
        return ArtefactError(f"{self.path}: {why}{tail}")


METADATA = "zarr.json"
NODE_TYPES = ("group", "array")


def _metadata_fault(read: Callable[[], bytes]) -> str | None:
    """What is wrong with zarr v3 metadata whose bytes ``read()`` returns, or ``None`` if it
    is sound."""
    try:
        raw = read()
    except OSError as exc:
        return f"cannot be read ({exc.strerror or type(exc).__name__})"
    except zipfile.BadZipFile as exc:
        return f"cannot be read ({exc})"
    if not raw.strip():
        return "is empty"
    try:
        doc = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        return "is not UTF-8 text (overwritten)"
    except json.JSONDecodeError as exc:
        return f"is not valid JSON (truncated or overwritten: {exc})"
    if not isinstance(doc, dict):
        return f"is JSON but not an object ({type(doc).__name__})"
    if doc.get("zarr_format") != 3 or doc.get("node_type") not in NODE_TYPES:
        return (f"is not zarr v3 metadata (zarr_format {doc.get('zarr_format')!r}, node_type "
                f"{doc.get('node_type')!r})")
    return None


def _metadata_files(path: Path, archive: zipfile.ZipFile | None
                    ) -> list[tuple[str, Callable[[], bytes]]]:
    """(relative name, reader of its bytes) of every ``zarr.json`` of artefact ``path``, a
    packed one (``archive``) or a group folder, sorted by name."""
    if archive is not None:
        return [(name, lambda name=name: archive.read(name)) for name in
                sorted(archive.namelist()) if name.rpartition("/")[2] == METADATA]
    return [(meta.relative_to(path).as_posix(), meta.read_bytes)
            for meta in sorted(path.rglob(METADATA))]


def check_metadata(path: Path, made_by: str, archive: zipfile.ZipFile | None = None) -> None:
    """Every ``zarr.json`` of artefact ``path`` (root, subgroups, arrays; in ``archive`` if
    it is packed) is a zarr v3 JSON object, or an ``ArtefactError`` names the first bad one
    and ``made_by``.

    zarr parses a node's metadata only when it is opened, deep inside a read and with
    ``JSONDecodeError``s of its own; reading every one first makes a damaged file anywhere
    one error line, whichever reader meets it.
    """
    files = _metadata_files(path, archive)
    if METADATA not in {name for name, _ in files}:
        raise ArtefactError(f"{path}: not a zarr group (no {METADATA}); rerun {made_by}")
    for where, read in files:
        fault = _metadata_fault(read)
        if fault is not None:
            raise ArtefactError(f"{path}: metadata file {where!r} {fault}; rerun {made_by} "
                                "to remake it")


class PackedStore(ZipStore):
    """zarr's read-only ``ZipStore`` with prefixes matched at path boundaries.

    zarr 3.1 counts an array's stored chunks by listing the keys that start with the
    array's path (``train/t``), and ``ZipStore`` matches that as a string, so the chunks of
    a sibling (``train/task_end/c.0``) were counted too and the count failed; a folder
    store lists the folder ``train/t/`` only.
    """

    async def list_prefix(self, prefix: str) -> AsyncIterator[str]:
        if not prefix or prefix.endswith("/"):
            async for key in super().list_prefix(prefix):
                yield key
            return
        async for key in super().list_prefix(prefix):
            if key == prefix or key.startswith(f"{prefix}/"):
                yield key


def _packed_store(path: Path, made_by: str) -> PackedStore:
    """The read-only zarr store of packed artefact ``path``, its metadata checked."""
    try:
        with zipfile.ZipFile(path) as archive:
            check_metadata(path, made_by, archive)
    except zipfile.BadZipFile:
        raise ArtefactError(f"{path}: not a packed zarr artefact (not a readable zip: "
                            f"truncated or overwritten); rerun {made_by}") from None
    return PackedStore(path, mode="r")


def open_group(path: str | Path, kind: str, made_by: str) -> Artefact:
    """Open an artefact written by ``write_group`` (packed, or a group folder), checking it
    exists, every metadata file parses, its kind and schema.

    ``made_by`` names the command that makes it, for the error message.
    """
    path = Path(path)
    if not path.exists():
        raise ArtefactError(f"{path}: not found; run {made_by} first")
    try:
        if path.is_dir():
            check_metadata(path, made_by)
            group = zarr.open_group(store=str(path), mode="r")
        else:
            group = zarr.open_group(store=_packed_store(path, made_by), mode="r")
    except ArtefactError:
        raise
    except OSError as exc:
        raise ArtefactError(f"{path}: cannot be read ({exc.strerror or type(exc).__name__}); "
                            f"rerun {made_by}") from None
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
