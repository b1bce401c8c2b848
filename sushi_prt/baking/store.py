"""The results store: transfer sets saved per (object, PRT material index), written atomically.

Layout of a bake folder::

    manifest.json                     schema version, versions, seed, one entry per set
    transfer/<object>.prt<index>.npz  'transfer' (N, C, n²) float32, 'meta' (JSON string)

``transfer[v, c, i]`` is coefficient i = l² + l + m of channel c (C = 3 with Spectral(1), else 1)
at vertex v of the object's mesh, in the mesh's own vertex order, world space; normalisation in
:mod:`sushi_prt.sh.transfer`. For a receiver with TexTargets, N counts texels instead and the file
also holds the layout: ``texel_xy (N, 2)`` (x right, y down), ``texel_resolution (2,)`` (W, H),
``layout_uvs (V2, 2)``, ``layout_faces (F, 3)`` and ``layout_vmap (V2,)`` (the mesh vertex of
each layout vertex; the identity unless the mesh was unwrapped with xatlas, which ``meta``
records as ``uv_source``). ``meta`` holds the schema version, the versions of sushi-prt and of
the libraries that compute numbers (:func:`versions`), the seed, the material's header settings,
``input_hash`` — the simulation's key, a hash of its resolved inputs
(:mod:`sushi_prt.baking.resolve`) — and bake statistics. Each file is written complete under a
temporary name first (fsync'd), the manifest's too, and only then are they renamed into place,
the manifest last: a reader that goes through it never sees a half-written bake, and a write
that fails (disk full) leaves the folder as it was.

A later bake into the same folder takes a simulation's sets from :func:`load_previous` when
every receiver's ``input_hash`` equals its new key.

Large sets (a transfer of :data:`STREAM_BYTES` or more) are not held in memory whole. A bake
streams them (:class:`SetWriter`): the transfer's rows go into the set's file as they are
computed, under a temporary name in ``transfer/`` (``.<file>.<random>.tmp``), flushed to disk
(``fsync``) when complete and renamed into place by :func:`save_sets`, with the other sets,
before the manifest; a bake killed before leaves only temporary files, which the next bake
into the folder removes (:func:`remove_partial`). The files are the same bytes as
``np.savez`` writes (entries stored uncompressed, in the same order), so the ``transfer``
entry of a large set is read back memory-mapped (:func:`open_transfer`): :func:`load_sets`
and a streaming bake's :class:`TransferSet` give a read-only ``numpy.memmap`` for it, whose
pages are read from the file as they are used.

Public names: :data:`SCHEMA_VERSION`, :data:`MANIFEST`, :data:`STREAM_BYTES`,
:class:`TransferSet`, :class:`SetWriter`, :func:`save_sets`, :func:`load_sets`,
:func:`load_previous`, :func:`open_transfer`, :func:`remove_partial`, :func:`versions`.
"""

from __future__ import annotations

import json
import logging
import os
import struct
import tempfile
import zipfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..base.atomic import _umask  # the permissions atomic_write gives
from ..base.errors import InputError

__all__ = [
    "MANIFEST",
    "SCHEMA_VERSION",
    "STREAM_BYTES",
    "SetWriter",
    "TransferSet",
    "load_previous",
    "load_sets",
    "open_transfer",
    "remove_partial",
    "save_sets",
    "versions",
]

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1
MANIFEST = "manifest.json"
# Packages whose version can change a stored number: sushi-prt, the ray tracer and its JIT, and
# the libraries of the numpy side (analytic transfer, the dipole's k-d tree, xatlas unwraps).
_VERSIONED = ("sushi-prt", "mitsuba", "drjit", "numpy", "scipy", "xatlas")
STREAM_BYTES = int(os.environ.get("SUSHI_PRT_STREAM_BYTES", 64 << 20))
"""Transfers of at least this many bytes are streamed to disk by a bake with an output folder
and read back memory-mapped (module docstring): 64 MiB, about 150 k vertices of SHOrder(6)
Spectral(1). A tuning and testing knob (environment variable ``SUSHI_PRT_STREAM_BYTES``); the
bytes saved do not depend on it."""
_PARTIAL = ".*.tmp"  # temporary names of files being written (see atomic_write)
_TRANSFER_ENTRY = "transfer.npy"


@dataclass(frozen=True, eq=False)
class TransferSet:
    """The transfer of one object for one PRT material index."""

    object: str
    prt_index: int
    transfer: np.ndarray  # (N, C, n²) float32: N vertices, or N texels of `layout`
    meta: dict
    layout: dict[str, np.ndarray] | None = None  # texel targets: texel_xy, layout_uvs, ...
    staged: Path | None = None  # streamed: the complete file under its temporary name

    @property
    def file_name(self) -> str:
        return _file_name(self.object, self.prt_index)


class SetWriter:
    """One set's file written as its transfer is computed: :meth:`write` the rows of the
    ``(N, C, n²)`` transfer in order, then :meth:`commit` with the metadata and layout.

    The file is ``out/transfer/.<file>.<random>.tmp`` until :func:`save_sets` renames it into
    place; :meth:`commit` fsyncs it and returns the :class:`TransferSet`, whose ``transfer``
    is a read-only memory map of the file (:func:`open_transfer`). :meth:`abort` (or an
    error) removes it. The bytes are those ``np.savez`` writes for the same arrays.
    """

    def __init__(self, out: str | os.PathLike, obj: str, prt_index: int, shape: tuple):
        self.object, self.prt_index = obj, prt_index
        self.shape = tuple(int(n) for n in shape)
        final = Path(out) / _file_name(obj, prt_index)
        final.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent)
        self.path = Path(tmp)
        self.rows = 0  # rows written so far
        self._row_bytes = int(np.prod(self.shape[1:], dtype=np.int64)) * 4
        self._stream = os.fdopen(fd, "wb")
        try:  # as numpy's savez: entries stored, zip64 allowed, each opened with force_zip64
            self._zip = zipfile.ZipFile(
                self._stream, mode="w", compression=zipfile.ZIP_STORED, allowZip64=True
            )
            self._entry = self._zip.open(_TRANSFER_ENTRY, "w", force_zip64=True)
            header = {
                "descr": np.lib.format.dtype_to_descr(np.dtype(np.float32)),
                "fortran_order": False,
                "shape": self.shape,
            }
            np.lib.format.write_array_header_1_0(self._entry, header)
        except BaseException:
            self.abort()
            raise

    def write(self, rows: np.ndarray) -> None:
        """Append the next rows ``(B, C, n²) float32`` of the transfer."""
        block = np.ascontiguousarray(rows, dtype=np.float32)
        if block.shape[1:] != self.shape[1:] or self.rows + len(block) > self.shape[0]:
            raise ValueError(f"rows {block.shape} do not continue a transfer of {self.shape}")
        self._entry.write(block)
        self.rows += len(block)

    def commit(self, meta: dict, layout: dict[str, np.ndarray] | None = None) -> TransferSet:
        """Finish the file (metadata and layout entries, fsync) and give its set."""
        try:
            if self.rows != self.shape[0]:
                raise ValueError(f"{self.rows} of {self.shape[0]} transfer rows written")
            self._entry.close()
            arrays = {"meta": np.array(json.dumps(meta, sort_keys=True)), **(layout or {})}
            for name, value in arrays.items():
                with self._zip.open(f"{name}.npy", "w", force_zip64=True) as entry:
                    np.lib.format.write_array(entry, np.asanyarray(value))
            self._zip.close()
            self._stream.flush()
            os.fsync(self._stream.fileno())
            self._stream.close()
            os.chmod(self.path, 0o666 & ~_umask())
        except BaseException:
            self.abort()
            raise
        transfer = open_transfer(self.path)
        if transfer is None:  # nothing to map (no rows)
            transfer = np.zeros(self.shape, np.float32)
        return TransferSet(self.object, self.prt_index, transfer, meta, layout, self.path)

    def abort(self) -> None:
        """Close and remove the temporary file."""
        for part in ("_entry", "_zip"):  # closed first: a zip left open writes when collected
            try:
                getattr(self, part).close()
            except (AttributeError, OSError, ValueError):
                pass
        try:
            self._stream.close()
        finally:
            self.path.unlink(missing_ok=True)


def open_transfer(path: str | os.PathLike) -> np.ndarray | None:
    """The ``transfer`` entry of a set file as a read-only ``numpy.memmap``, ``None`` when it
    cannot be mapped (a compressed entry, no rows). The map holds the file open: it stays valid
    after the file is renamed or replaced."""
    with zipfile.ZipFile(path) as archive:
        info = archive.getinfo(_TRANSFER_ENTRY)
    if info.compress_type != zipfile.ZIP_STORED:
        return None
    with open(path, "rb") as stream:
        stream.seek(info.header_offset)
        local = stream.read(30)  # the local file header: name and extra field lengths at 26
        if local[:4] != b"PK\x03\x04":
            raise ValueError(f"{path}: damaged zip entry {_TRANSFER_ENTRY}")
        name_length, extra_length = struct.unpack("<HH", local[26:30])
        stream.seek(info.header_offset + 30 + name_length + extra_length)
        version = np.lib.format.read_magic(stream)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(stream)
        else:
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(stream)
        offset = stream.tell()
    if fortran or dtype.hasobject or 0 in shape:
        return None
    return np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=shape)


def remove_partial(out: str | os.PathLike) -> None:
    """Remove what an interrupted write left in bake folder ``out``: temporary files of sets
    and of the manifest (never read: a file is complete only under its final name)."""
    out = Path(out)
    for folder in (out, out / "transfer"):
        for path in folder.glob(_PARTIAL) if folder.is_dir() else ():
            log.info("%s: removing a partial file of an interrupted bake", path)
            path.unlink(missing_ok=True)


def versions() -> dict[str, str]:
    """Versions of sushi-prt and the libraries that affect results (``"unknown"`` when a package
    has no metadata)."""
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for package in _VERSIONED:
        try:
            out[package] = version(package)
        except PackageNotFoundError:
            out[package] = "unknown"
    return out


def save_sets(
    out: str | os.PathLike, sets: Iterable[TransferSet], bake_meta: dict, unchanged=()
) -> Path:
    """Write ``sets`` and the manifest into folder ``out``; returns the manifest path.

    Sets whose ``(object, prt_index)`` is in ``unchanged`` were read from this folder and are
    not written again (only listed in the new manifest). Every file is first written complete
    under a temporary name (and fsync'd; a streamed set already is, by its
    :class:`SetWriter`), the manifest's too; only then are they renamed into place, the
    manifest last. A write that fails (disk full) leaves the folder as it was."""
    out = Path(out)
    entries, moves = [], []  # moves: (temporary file, final path), the manifest's last
    try:
        for ts in sets:
            final = out / ts.file_name
            if (ts.object, ts.prt_index) in unchanged and final.is_file():
                entries.append(_entry(ts))
                continue
            if ts.staged is not None and ts.staged.parent == final.parent and ts.staged.is_file():
                moves.append((ts.staged, final))  # streamed, checked and fsync'd
                entries.append(_entry(ts))
                continue
            if not np.all(np.isfinite(ts.transfer)):
                raise ValueError(
                    f"refusing to save non-finite transfer of {ts.object}/{ts.prt_index}"
                )
            meta_text = json.dumps(ts.meta, sort_keys=True)

            def write(stream, ts=ts, meta_text=meta_text):
                arrays = dict(transfer=ts.transfer, meta=np.array(meta_text), **(ts.layout or {}))
                np.savez(stream, **arrays)

            moves.append((_write_staged(final, write), final))
            entries.append(_entry(ts))
        manifest = dict(bake_meta, schema_version=SCHEMA_VERSION, sets=entries)
        text = json.dumps(manifest, indent=2, sort_keys=True)
        moves.append((_write_staged(out / MANIFEST, lambda s: s.write(text.encode())), None))
    except BaseException:
        streamed = {ts.staged for ts in sets if ts.staged is not None}
        for tmp, _ in moves:
            if tmp not in streamed:  # a streamed set's file is its bake's to keep or remove
                tmp.unlink(missing_ok=True)
        raise
    for tmp, final in moves:
        os.replace(tmp, out / MANIFEST if final is None else final)
    return out / MANIFEST


def _write_staged(path: Path, write) -> Path:
    """``write(stream)`` the content of ``path`` into a temporary file beside it, flushed to
    disk, with the usual permissions (as :func:`~sushi_prt.base.atomic.atomic_write`); returns
    the temporary file, removed if anything fails."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as stream:
            write(stream)
            stream.flush()
            os.fsync(stream.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return Path(tmp)


def _entry(ts: TransferSet) -> dict:
    return {
        "object": ts.object,
        "prt_index": ts.prt_index,
        "file": ts.file_name,
        "shape": list(ts.transfer.shape),
        "input_hash": ts.meta.get("input_hash"),
    }


def load_sets(out: str | os.PathLike) -> tuple[list[TransferSet], dict]:
    """Read a bake folder written by :func:`save_sets`: (sets, manifest). A transfer of
    :data:`STREAM_BYTES` or more is a read-only memory map of its file (:func:`open_transfer`)."""
    out = Path(out)
    path = out / MANIFEST
    try:
        manifest = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"not a sushi-prt bake folder: {exc}", file=str(path)) from exc
    if manifest.get("schema_version") != SCHEMA_VERSION:
        raise InputError(
            f"schema version {manifest.get('schema_version')} is not {SCHEMA_VERSION}",
            file=str(path),
            field="schema_version",
        )
    sets = []
    for entry in manifest["sets"]:
        path = out / entry["file"]
        with np.load(path, allow_pickle=False) as data:
            layout = {k: data[k] for k in data.files if k not in ("transfer", "meta")}
            transfer = None
            if 4 * int(np.prod(entry.get("shape") or [0])) >= STREAM_BYTES:
                transfer = open_transfer(path)
            sets.append(
                TransferSet(
                    entry["object"],
                    int(entry["prt_index"]),
                    data["transfer"] if transfer is None else transfer,
                    json.loads(str(data["meta"])),
                    layout or None,
                )
            )
    return sets, manifest


def load_previous(out: str | os.PathLike | None) -> dict[tuple[str, int], TransferSet]:
    """The sets of an earlier bake in ``out`` by ``(object, prt_index)``; empty when there is
    none, or when it cannot be read (logged: the bake then simulates again)."""
    if out is None or not (Path(out) / MANIFEST).is_file():
        return {}
    try:
        sets, _ = load_sets(out)
    except (InputError, OSError, ValueError, KeyError) as exc:
        log.warning("%s: earlier bake not reusable (%s); simulating again", out, exc)
        return {}
    return {(ts.object, ts.prt_index): ts for ts in sets}


def _file_name(obj: str, prt_index: int) -> str:
    return f"transfer/{obj}.prt{prt_index}.npz"
