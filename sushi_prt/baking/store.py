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
(:mod:`sushi_prt.baking.resolve`) — and bake statistics. Each file is written to a temporary
name and renamed into place; the manifest is written last, so a reader that goes through it
never sees a half-written bake.

A later bake into the same folder takes a simulation's sets from :func:`load_previous` when
every receiver's ``input_hash`` equals its new key.

Public names: :data:`SCHEMA_VERSION`, :data:`MANIFEST`, :class:`TransferSet`, :func:`save_sets`,
:func:`load_sets`, :func:`load_previous`, :func:`versions`.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..base.atomic import atomic_write
from ..base.errors import InputError

__all__ = [
    "MANIFEST",
    "SCHEMA_VERSION",
    "TransferSet",
    "load_previous",
    "load_sets",
    "save_sets",
    "versions",
]

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1
MANIFEST = "manifest.json"
# Packages whose version can change a stored number: sushi-prt, the ray tracer and its JIT, and
# the libraries of the numpy side (analytic transfer, the dipole's k-d tree, xatlas unwraps).
_VERSIONED = ("sushi-prt", "mitsuba", "drjit", "numpy", "scipy", "xatlas")


@dataclass(frozen=True, eq=False)
class TransferSet:
    """The transfer of one object for one PRT material index."""

    object: str
    prt_index: int
    transfer: np.ndarray  # (N, C, n²) float32: N vertices, or N texels of `layout`
    meta: dict
    layout: dict[str, np.ndarray] | None = None  # texel targets: texel_xy, layout_uvs, ...

    @property
    def file_name(self) -> str:
        return f"transfer/{self.object}.prt{self.prt_index}.npz"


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
    not written again (only listed in the new manifest)."""
    out = Path(out)
    entries = []
    for ts in sets:
        if (ts.object, ts.prt_index) in unchanged and (out / ts.file_name).is_file():
            entries.append(_entry(ts))
            continue
        if not np.all(np.isfinite(ts.transfer)):
            raise ValueError(f"refusing to save non-finite transfer of {ts.object}/{ts.prt_index}")
        meta_text = json.dumps(ts.meta, sort_keys=True)

        def write(tmp, ts=ts, meta_text=meta_text):
            with open(tmp, "wb") as stream:
                np.savez(
                    stream, transfer=ts.transfer, meta=np.array(meta_text), **(ts.layout or {})
                )

        atomic_write(out / ts.file_name, write)
        entries.append(_entry(ts))
    manifest = dict(bake_meta, schema_version=SCHEMA_VERSION, sets=entries)
    text = json.dumps(manifest, indent=2, sort_keys=True)
    atomic_write(out / MANIFEST, lambda tmp: Path(tmp).write_text(text))
    return out / MANIFEST


def _entry(ts: TransferSet) -> dict:
    return {
        "object": ts.object,
        "prt_index": ts.prt_index,
        "file": ts.file_name,
        "shape": list(ts.transfer.shape),
        "input_hash": ts.meta.get("input_hash"),
    }


def load_sets(out: str | os.PathLike) -> tuple[list[TransferSet], dict]:
    """Read a bake folder written by :func:`save_sets`: (sets, manifest)."""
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
        with np.load(out / entry["file"], allow_pickle=False) as data:
            layout = {k: data[k] for k in data.files if k not in ("transfer", "meta")}
            sets.append(
                TransferSet(
                    entry["object"],
                    int(entry["prt_index"]),
                    data["transfer"],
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
