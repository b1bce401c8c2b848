"""The unit journal: each finished simulation unit saved at once, so a killed bake resumes.

Layout inside a bake folder while a bake runs::

    units/<simulation key>/<unit key>.npz   'values' (P, K), 'rays_traced', 'unit_key', 'check'

The *unit key* (:func:`unit_key`) is the SHA-256 of what a unit computes from: the simulation
key (:mod:`sushi_prt.baking.resolve`: every resolved input, the seed and the code versions), the
pass (``bounce``), the member's sample set (``receiver``), the chunk (a digest of its point ids),
the SH order, rays, seed, stream and η. A bounce unit's previous pass is not hashed: it is a
deterministic function of the earlier passes of the same simulation, whose units are in the
same journal with the same bytes.

The journal is the set of unit files itself — no separate log: each file is written to a
temporary name, flushed to disk (``fsync``) and renamed into place (:func:`~sushi_prt.base.
atomic.atomic_write`), so a file exists under its final name only when complete, and a kill
at any moment leaves finished units and at most a stray temporary file. A file also carries its
own key and a SHA-256 of its values (``check``); one that does not read back, or whose key or
check disagrees (a truncated or damaged file), is ignored with a warning and the unit is run
again. Files of other simulation keys (another scene, seed or code version) are never read.

Once the bake's sets and manifest are written, :func:`remove` deletes ``units/``: the sets hold
the same results, and the journal would otherwise cost as much disk as the result per pass.

Public names: :data:`UNITS_DIR`, :class:`UnitJournal`, :func:`unit_key`, :func:`remove`.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import zipfile
from pathlib import Path

import numpy as np

from ..base.atomic import atomic_write
from ..base.errors import SushiPrtError
from .units import SimulationUnit, UnitResult

__all__ = ["UNITS_DIR", "UnitJournal", "remove", "unit_key"]

log = logging.getLogger(__name__)

UNITS_DIR = "units"


def unit_key(simulation_key: str, unit: SimulationUnit) -> str:
    """SHA-256 (hex) of what ``unit`` of the simulation ``simulation_key`` computes from."""
    h = hashlib.sha256()
    head = (
        f"sushi-prt unit/{simulation_key}/{unit.prt_index}/{unit.receiver}/{unit.bounce}/"
        f"{unit.sh_order}/{unit.rays}/{unit.seed}/{unit.stream}/{unit.eta!r}/{len(unit.point_ids)}"
    )
    h.update(head.encode())
    h.update(np.ascontiguousarray(unit.point_ids, dtype=np.int64).tobytes())
    return h.hexdigest()


class UnitJournal:
    """The finished units of one simulation in bake folder ``out``.

    :meth:`load` gives a unit's saved result or ``None``; :meth:`save` writes one atomically.
    ``resumed`` and ``computed`` count the units loaded and saved by this journal.
    """

    def __init__(self, out: str | os.PathLike, simulation_key: str):
        self.out = Path(out)
        self.simulation_key = simulation_key
        self.folder = self.out / UNITS_DIR / simulation_key
        self.resumed = 0
        self.computed = 0

    def path(self, unit: SimulationUnit) -> Path:
        return self.folder / f"{unit_key(self.simulation_key, unit)}.npz"

    def load(self, unit: SimulationUnit) -> UnitResult | None:
        """The saved result of ``unit``, or ``None`` when it has none or the file is damaged."""
        path = self.path(unit)
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as data:
                values = np.array(data["values"])
                rays = int(data["rays_traced"])
                key, check = str(data["unit_key"]), str(data["check"])
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            log.warning("%s: damaged unit file, running the unit again (%s)", path, exc)
            return None
        if key != path.stem or check != _check(values, rays):
            log.warning("%s: unit file fails its check, running the unit again", path)
            return None
        self.resumed += 1
        return UnitResult(values, rays)

    def save(self, unit: SimulationUnit, result: UnitResult) -> None:
        """Write ``result`` of ``unit`` atomically (fsync'd before the rename). Raises
        :class:`~sushi_prt.base.errors.SushiPrtError` naming the folder when it cannot."""
        path = self.path(unit)
        values = np.ascontiguousarray(result.values)
        arrays = {
            "values": values,
            "rays_traced": np.array(result.rays_traced, np.int64),
            "unit_key": np.array(path.stem),
            "check": np.array(_check(values, result.rays_traced)),
        }

        def write(tmp):
            with open(tmp, "wb") as stream:
                np.savez(stream, **arrays)
                stream.flush()
                os.fsync(stream.fileno())

        try:
            atomic_write(path, write)
        except OSError as exc:
            raise SushiPrtError(
                f"cannot save simulation results into the bake folder {self.out} "
                f"({exc.strerror or exc}); earlier results there are intact, and a bake "
                "into it resumes from the units already saved"
            ) from exc
        self.computed += 1


def remove(out: str | os.PathLike) -> None:
    """Delete the unit journal of bake folder ``out`` (after its sets and manifest are saved)."""
    shutil.rmtree(Path(out) / UNITS_DIR, ignore_errors=True)


def _check(values: np.ndarray, rays: int) -> str:
    h = hashlib.sha256(f"{values.dtype.str}/{values.shape}/{rays}".encode())
    h.update(np.ascontiguousarray(values).tobytes())
    return h.hexdigest()
