"""First pass of the preprocessor: simulate every PRT material of a scene and save the results.

As in the talk::

    for index in scene.prt_indices():
        receivers, blockers = scene.members(index)
        results = simulate(receivers, blockers)
        save(results)

:func:`bake` runs the stages in order:

1. resolution (:func:`sushi_prt.baking.resolve.resolve_scene`): every PRT index's members with
   their options, albedo, textures, normal maps and media loaded and checked, before any work
   (unimplemented options fail loudly, input errors name file, line and field);
2. reuse (:func:`reusable_sets`): the indices whose saved sets in ``out`` carry the same
   simulation key (:func:`~sushi_prt.baking.resolve.simulation_key`, a hash of the resolved
   inputs) are taken from the earlier bake;
3. planning (:func:`sushi_prt.baking.plan.plan_resolved`) and simulation
   (:func:`sushi_prt.baking.passes.simulate`) of the others;
4. result building (:func:`transfer_sets`): each receiver's passes summed into its stored
   :class:`~sushi_prt.baking.store.TransferSet` with its metadata — in :func:`bake`, block by
   block as the passes come, a large set (:data:`~sushi_prt.baking.store.STREAM_BYTES`)
   written straight into its file in ``out`` (:class:`~sushi_prt.baking.store.SetWriter`), so
   a million-sample result is never in memory whole;

and returns a :class:`BakeResult`, saved with :mod:`sushi_prt.baking.store` when ``out`` is
given.

Public names: :class:`BakeResult`, :func:`bake`, :func:`reusable_sets`, :func:`transfer_sets`,
:func:`simulation_key` (from :mod:`sushi_prt.baking.resolve`).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..base.errors import SushiPrtError
from ..config.scene import Scene
from ..sh.transfer import (
    ALBEDO_AT_RUNTIME,
    ALBEDO_IN_TRANSFER,
    albedo_at_runtime,
    to_channels,
)
from ..sss import tabulated
from . import journal, store
from .passes import Executor, stream_passes
from .plan import DEFAULT_CHUNK_POINTS, MemberPlan, SimulationPlan, plan_resolved
from .resolve import ESTIMATOR_VERSION, ResolvedSimulation, resolve_scene, simulation_key

__all__ = ["BakeResult", "bake", "reusable_sets", "simulation_key", "transfer_sets"]

log = logging.getLogger(__name__)

Progress = Callable[[int, int], None]  # (points done, points total)


class BakeResult:
    """Transfer sets of a bake, by (object name, PRT material index)."""

    def __init__(
        self,
        sets: list[store.TransferSet],
        meta: dict,
        seconds: dict | None = None,
        reused: list[int] | None = None,
    ):
        self.sets = {(ts.object, ts.prt_index): ts for ts in sets}
        self.meta = meta
        self.seconds: dict[tuple[str, int], float] = seconds or {}  # wall-clock (not saved)
        self.reused: list[int] = reused or []  # PRT indices taken from an earlier bake
        self.units: dict[str, int] = {}  # bake(): units "total", "resumed", "computed"

    def transfer(self, name: str, index: int = 0) -> np.ndarray:
        """``(V, C, order**2) float32`` transfer of object ``name`` for PRT material ``index``
        (V vertices, or texels with TexTargets; C = 3 with Spectral(1), else 1).

        Spectral(1) and SSS(1) sets hold ρ inside (exit radiance L·T, per channel). A mono
        opaque set (Spectral(0), the default) holds the transfer *without the receiver's own
        ρ*, for shading to multiply the RGB albedo in at run time: exit radiance ρ_rgb (L·T)
        (:mod:`sushi_prt.sh.transfer`; where ρ comes from: :mod:`sushi_prt.runtime.albedo`).
        ``sets[(name, index)].meta["settings"]["albedo"]["applied"]`` says which:
        ``"transfer"`` or ``"runtime"``.

        A set of :data:`~sushi_prt.baking.store.STREAM_BYTES` or more that a bake streamed to
        its output folder, or that :meth:`load` read, is a read-only ``numpy.memmap`` of its
        file (pages read as they are used; ``np.array(...)`` copies it into memory)."""
        try:
            return self.sets[(name, index)].transfer
        except KeyError:
            have = sorted(self.sets)
            raise KeyError(
                f"no transfer for object {name!r}, PRT index {index}; have {have}"
            ) from None

    def stats(self, name: str, index: int = 0) -> dict:
        return self.sets[(name, index)].meta["stats"]

    def save(self, out: str | os.PathLike) -> Path:
        unchanged = {key for key in self.sets if key[1] in self.reused}
        return store.save_sets(out, self.sets.values(), self.meta, unchanged)

    @classmethod
    def load(cls, out: str | os.PathLike) -> BakeResult:
        sets, manifest = store.load_sets(out)
        meta = {k: v for k, v in manifest.items() if k != "sets"}
        return cls(sets, meta)


def bake(
    scene: Scene,
    out: str | os.PathLike | None = None,
    seed: int = 0,
    progress: Progress | None = None,
    chunk_points: int | None = None,
    reuse: bool = True,
    executor: Executor | None = None,
) -> BakeResult:
    """Simulate every PRT material index of ``scene``; save into ``out`` when given.

    ``seed`` fixes every ray: the same inputs and seed give identical bytes, whatever
    ``chunk_points`` (points per simulation unit) is. ``progress(done, total)`` is called after
    each unit with counts of traced points. Wall-clock seconds per set are in
    ``result.seconds`` (kept out of the saved metadata so that bakes are reproducible).

    Every input is resolved and checked first (:mod:`sushi_prt.baking.resolve`), before any
    work. With ``reuse`` (the default) and an earlier bake in ``out``, a simulation whose key
    (:func:`simulation_key`: a hash of its resolved inputs, the library versions and
    :data:`~sushi_prt.baking.resolve.ESTIMATOR_VERSION`) matches the saved one is not run
    again: its sets are taken from the earlier bake (``result.reused`` lists those PRT
    indices). Any change to what a simulation consumes — a mesh, transform, option, an artist
    variable's value (in the scene file or the shader), a texture's pixels, a blocker — changes
    the key of exactly the simulations the object takes part in; whitespace and comments do
    not.

    With ``out``, each simulation unit is saved into ``out/units/`` as soon as it finishes
    (:mod:`sushi_prt.baking.journal`), so a bake killed at any moment is resumed by the next
    bake into ``out``: finished units are loaded, the others run, and the sets are the same
    bytes as an uninterrupted bake's (``result.units`` counts ``total``, ``resumed`` and
    ``computed`` units; without ``reuse`` no saved unit is taken). The journal is removed
    once the sets and manifest are written. An output folder that cannot be written
    (unwritable, disk full) raises :class:`~sushi_prt.base.errors.SushiPrtError` naming it;
    what it held stays intact.

    ``executor`` runs each pass's units (:data:`~sushi_prt.baking.passes.Executor`; default
    this machine, a Ray cluster with :class:`sushi_prt.baking.farm.RayExecutor`); whatever runs
    them, this process alone loads and writes the journal and the results.

    With ``out``, a set of :data:`~sushi_prt.baking.store.STREAM_BYTES` or more is written
    into its file as its last pass comes (under a temporary name, renamed into place with the
    others before the manifest) and ``result`` holds it as a read-only memory map; without
    ``out`` every set is in memory. The bytes are the same either way.

    ``chunk_points`` bounds a unit's points (default: the environment variable
    ``SUSHI_PRT_CHUNK_POINTS``, a testing and tuning knob, else :data:`DEFAULT_CHUNK_POINTS`);
    a unit also traces at most :data:`~sushi_prt.baking.plan.UNIT_RAYS` rays, which bounds
    what a killed bake loses.
    """
    if chunk_points is None:
        chunk_points = int(os.environ.get("SUSHI_PRT_CHUNK_POINTS", DEFAULT_CHUNK_POINTS))
    simulations = resolve_scene(scene, seed)
    previous = store.load_previous(out) if reuse else {}
    taken = reusable_sets(simulations, previous)
    plans = [
        plan_resolved(simulation, chunk_points)
        for index, simulation in simulations.items()
        if index not in taken and simulation.receivers
    ]
    total = sum(
        len(unit.point_ids) * plan.bounces
        for plan in plans
        for member in plan.members
        for sample_plan in member.sets.values()
        for unit in sample_plan.units
    ) + sum(  # the SS pass after each pass of an SSS(1) receiver counts its samples
        len(sample_plan.samples) * plan.bounces
        for plan in plans
        for member in plan.members
        if member.subsurface is not None
        for sample_plan in member.sets.values()
    )
    done = 0

    def advance(points: int) -> None:
        nonlocal done
        done += points
        if progress is not None:
            progress(done, total)

    if out is not None and not reuse:
        journal.remove(out)  # nothing of an earlier bake is taken, saved units neither
    if out is not None:
        store.remove_partial(out)  # temporary files of a killed bake: never complete
    journals = {} if out is None else _open_journals(out, plans)
    sets = [ts for reused in taken.values() for ts in reused]
    seconds = {}
    try:
        for plan in plans:
            start = time.perf_counter()
            built = _simulated_sets(plan, executor, advance, journals.get(plan.prt_index), out)
            elapsed = time.perf_counter() - start
            seconds.update({(ts.object, ts.prt_index): elapsed for ts in built})
            sets += built
    except BaseException:
        _discard_staged(sets)
        raise
    order = list(scene.objects)
    sets.sort(key=lambda ts: (ts.prt_index, order.index(ts.object)))
    meta = {"seed": seed, "scene": scene.name, "versions": store.versions()}
    result = BakeResult(sets, meta, seconds, sorted(taken))
    result.units = {
        "total": sum(_unit_count(plan) for plan in plans),
        "resumed": sum(j.resumed for j in journals.values()),
        "computed": sum(j.computed for j in journals.values()),
    }
    if out is not None:
        try:
            result.save(out)
        except OSError as exc:
            _discard_staged(sets)
            raise _unwritable(out, exc) from exc
        except BaseException:
            _discard_staged(sets)
            raise
        journal.remove(out)
    return result


def _unwritable(out, exc: OSError) -> SushiPrtError:
    return SushiPrtError(
        f"cannot write the bake folder {out} ({exc.strerror or exc}); earlier results "
        "there are intact, and a bake into it resumes from the units already saved"
    )


def _discard_staged(sets: list[store.TransferSet]) -> None:
    """Remove the temporary files of streamed sets not saved (a failed or interrupted bake)."""
    for ts in sets:
        if ts.staged is not None:
            ts.staged.unlink(missing_ok=True)


def _simulated_sets(
    plan: SimulationPlan,
    executor: Executor | None,
    progress: Callable[[int], None],
    unit_journal: journal.UnitJournal | None,
    out: str | os.PathLike | None,
) -> list[store.TransferSet]:
    """Simulate ``plan`` and build its receivers' sets as :func:`transfer_sets` does, summing
    the passes block by block as they come (:func:`~sushi_prt.baking.passes.stream_passes`);
    with ``out``, a set of :data:`~sushi_prt.baking.store.STREAM_BYTES` or more is streamed
    into its file (:class:`~sushi_prt.baking.store.SetWriter`) instead of held in memory."""
    builders = {}
    try:
        for member in plan.receivers:
            n = len(member.sets[member.target].samples)
            builders[member.obj.name] = _TransferBuilder(plan, member, n, out)
        rays = stream_passes(
            plan,
            lambda name, bounce, rows, total, block: builders[name].add(bounce, rows, block),
            executor,
            progress=progress,
            journal=unit_journal,
        )
        return _built_sets(plan, builders, rays)
    except OSError as exc:
        if out is None:
            raise
        raise _unwritable(out, exc) from exc
    finally:
        for builder in builders.values():
            builder.close()


def _unit_count(plan: SimulationPlan) -> int:
    """Units of every pass of ``plan``."""
    sample_plans = [sp for m in plan.members for sp in m.sets.values()]
    return plan.bounces * sum(len(sp.units) for sp in sample_plans + list(plan.extra.values()))


def _open_journals(out: str | os.PathLike, plans: list[SimulationPlan]) -> dict:
    """A :class:`~sushi_prt.baking.journal.UnitJournal` per plan, by PRT index; says how many
    units an interrupted bake left, and removes journals of other simulation keys (another
    scene, seed or code version: never resumed from)."""
    journals = {plan.prt_index: journal.UnitJournal(out, plan.resolved.key) for plan in plans}
    root = Path(out) / journal.UNITS_DIR
    keys = {j.simulation_key for j in journals.values()}
    stale = [d for d in root.iterdir() if d.name not in keys] if root.is_dir() else []
    for folder in stale:
        log.warning(
            "%s: unit journal not part of this bake (another scene, seed or version); removed",
            folder,
        )
        shutil.rmtree(folder, ignore_errors=True)
    saved = 0
    for plan in plans:
        units = [
            dataclasses.replace(unit, bounce=bounce)
            for m in plan.members
            for sp in m.sets.values()
            for unit in sp.units
            for bounce in range(1, plan.bounces + 1)
        ]
        saved += sum(journals[plan.prt_index].path(unit).is_file() for unit in units)
    if saved:
        total = sum(_unit_count(plan) for plan in plans)
        log.warning("%s: resuming an interrupted bake: %d of %d units saved", out, saved, total)
    return journals


def reusable_sets(
    simulations: dict[int, ResolvedSimulation],
    previous: dict[tuple[str, int], store.TransferSet],
) -> dict[int, list[store.TransferSet]]:
    """The PRT indices whose results can be taken from an earlier bake's sets ``previous``
    (:func:`~sushi_prt.baking.store.load_previous`), with those sets: every receiver of the
    simulation has a saved set whose ``input_hash`` is the simulation's key. A simulation
    without receivers has nothing to take."""
    taken = {}
    for index, simulation in simulations.items():
        key = simulation.key
        old = [previous.get((m.name, index)) for m in simulation.receivers]
        if old and all(ts is not None and ts.meta.get("input_hash") == key for ts in old):
            taken[index] = old
    return taken


def transfer_sets(
    plan: SimulationPlan, passes: dict[str, list[np.ndarray]], rays: dict[str, int]
) -> list[store.TransferSet]:
    """One simulation's results as stored sets: per receiver of ``plan``, the sum of its first
    ``Bounces`` passes (``passes`` and ``rays`` from :func:`~sushi_prt.baking.passes.simulate`)
    at its own SH order and channels, ``(N, C, n²) float32``, with its metadata (origin,
    settings, the simulation key as ``input_hash``, statistics) and texel layout. Raises
    :class:`~sushi_prt.base.errors.SushiPrtError` on non-finite transfer. (:func:`bake` builds
    the same sets block by block, as the passes come.)"""
    builders = {}
    for member in plan.receivers:
        own = passes[member.obj.name]
        builder = builders[member.obj.name] = _TransferBuilder(plan, member, len(own[0]), None)
        for bounce, transfer in enumerate(own, start=1):
            builder.add(bounce, slice(0, len(transfer)), transfer)
    return _built_sets(plan, builders, rays)


class _TransferBuilder:
    """One receiver's stored transfer, built from its passes block by block: the sum of its
    first ``Bounces`` passes (float64, in pass order, as ``sum(passes)``) at its own SH order
    and channels, ``(N, C, n²) float32``, non-finite rows counted.

    In memory, or (``out`` given and the transfer at least
    :data:`~sushi_prt.baking.store.STREAM_BYTES`) written into the set's file as the last
    pass's rows come (:class:`~sushi_prt.baking.store.SetWriter`); the partial sums of a
    receiver with several bounces then wait in a scratch file beside it
    (:class:`_RowFile`)."""

    def __init__(self, plan: SimulationPlan, member: MemberPlan, n: int, out):
        material = member.material
        self.member, self.bounces = member, material.bounces
        self.n2, self.channels = material.sh_order**2, (3 if material.spectral else 1)
        self.shape = (n, self.channels, self.n2)
        self.bad, self.first_bad = 0, None
        self.writer = self.partial = None
        self.transfer = None
        streamed = out is not None and 4 * int(np.prod(self.shape)) >= store.STREAM_BYTES
        if streamed:
            self.writer = store.SetWriter(out, member.obj.name, plan.prt_index, self.shape)
        else:
            self.transfer = np.empty(self.shape, np.float32)

    def add(self, bounce: int, rows: slice, block: np.ndarray) -> None:
        """Rows ``rows`` of pass ``bounce`` of the receiver's output ``(rows, C, n²) float64``."""
        if bounce > self.bounces:
            return
        part = block[:, :, : self.n2]  # sums and slices commute element by element
        total = 0 + part if bounce == 1 else self.partial.read(rows) + part  # as sum(passes)
        if bounce < self.bounces:
            if self.partial is None:
                where = None if self.writer is None else self.writer.path.with_suffix(".sum.tmp")
                self.partial = _RowFile(self.shape[0], total.shape[1:], where)
            self.partial.write(rows, total)
            return
        transfer = to_channels(total, self.channels).astype(np.float32)
        bad = ~np.isfinite(transfer).all(axis=(1, 2))
        if bad.any():
            if not self.bad:
                self.first_bad = rows.start + int(np.flatnonzero(bad)[0])
            self.bad += int(bad.sum())
        if self.writer is None:
            self.transfer[rows] = transfer
        else:
            self.writer.write(transfer)

    def build(self, meta: dict, layout) -> store.TransferSet:
        obj, material = self.member.obj, self.member.material
        if self.bad:
            raise SushiPrtError(
                f"non-finite transfer at {self.bad} vertices of {obj.name!r} "
                f"(PRT {material.index}), first vertex {self.first_bad}"
            )
        if self.writer is None:
            return store.TransferSet(obj.name, meta["prt_index"], self.transfer, meta, layout)
        built = self.writer.commit(meta, layout)
        self.writer = None
        return built

    def close(self) -> None:
        """Remove what was not committed: an unfinished set file, the partial sums."""
        if self.writer is not None:
            self.writer.abort()
            self.writer = None
        if self.partial is not None:
            self.partial.close()
            self.partial = None


class _RowFile:
    """An ``(N, *row_shape) float64`` array read and written by row blocks: in memory, or in
    the file ``path`` (positioned reads and writes: the file's pages stay in the page cache,
    not in the process's resident memory as a memory map's would)."""

    def __init__(self, n: int, row_shape: tuple, path: Path | None):
        self.row_shape = tuple(row_shape)
        self.row_bytes = 8 * int(np.prod(self.row_shape))
        self.path = path
        if path is None:
            self.array = np.empty((n, *self.row_shape))
        else:
            self.fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o600)

    def write(self, rows: slice, block: np.ndarray) -> None:
        if self.path is None:
            self.array[rows] = block
            return
        data = np.ascontiguousarray(block, dtype=np.float64)
        view, offset = memoryview(data).cast("B"), rows.start * self.row_bytes
        while len(view):
            written = os.pwrite(self.fd, view, offset)
            view, offset = view[written:], offset + written

    def read(self, rows: slice) -> np.ndarray:
        if self.path is None:
            return self.array[rows]
        out = np.empty((rows.stop - rows.start, *self.row_shape))
        view, offset = memoryview(out).cast("B"), rows.start * self.row_bytes
        while len(view):
            got = os.preadv(self.fd, [view], offset)
            if got <= 0:
                raise OSError(f"{self.path}: short read")
            view, offset = view[got:], offset + got
        return out

    def close(self) -> None:
        if self.path is not None:
            os.close(self.fd)
            self.path.unlink(missing_ok=True)
            self.path = None
        self.array = None


def _built_sets(
    plan: SimulationPlan, builders: dict[str, _TransferBuilder], rays: dict[str, int]
) -> list[store.TransferSet]:
    """The receivers' sets from their builders, with metadata (see :func:`transfer_sets`)."""
    if plan.resolved is None:
        raise ValueError(f"PRT {plan.prt_index}: the plan does not say what it was resolved from")
    versions = store.versions()
    sets = []
    for member in plan.receivers:
        obj, material = member.obj, member.material
        target = member.sets[member.target]
        stats = {
            "target": member.target,
            "points": len(target.samples),
            "traced_points": int(target.traced.sum()),
            "analytic_points": int((~target.traced).sum()),
            "rays_traced": rays[obj.name],
            "bounces": material.bounces,
        }
        if member.subsurface is not None and material.sss_model != "dipole":
            stats["sss_model"] = member.resolved.sss_model  # auto: what it chose, and why
            if member.resolved.model_reason is not None:
                stats["sss_model_reason"] = member.resolved.model_reason
        meta = {
            "schema_version": store.SCHEMA_VERSION,
            "estimator_version": ESTIMATOR_VERSION,
            "versions": versions,
            "seed": plan.resolved.seed,
            "object": obj.name,
            "prt_index": plan.prt_index,
            "header": material.header_text(),
            "settings": _settings(member, plan.mm_per_unit),
            "blockers": [b.name for b in plan.blockers],
            "receivers": [r.obj.name for r in plan.receivers],
            "input_hash": plan.resolved.key,
            "stats": stats,
        }
        log.info("%s / PRT %d: %s", obj.name, plan.prt_index, stats)
        layout = target.samples.layout
        if layout is not None:
            meta["uv_source"] = layout.uv_source
            meta["texel_resolution"] = list(layout.texels.resolution)
        sets.append(builders[obj.name].build(meta, _layout_arrays(layout)))
    return sets


def _layout_arrays(layout) -> dict[str, np.ndarray] | None:
    """The texel layout a texel-target set refers to, as arrays for the store."""
    if layout is None:
        return None
    return {
        "texel_xy": layout.texels.xy,
        "texel_face": layout.texels.face,
        "texel_barycentric": layout.texels.barycentric,
        "texel_inside": layout.texels.inside,
        "texel_resolution": np.array(layout.texels.resolution),
        "layout_uvs": layout.uvs,
        "layout_faces": layout.faces,
        "layout_vmap": layout.vmap,
    }


def _settings(member: MemberPlan, mm_per_unit: float) -> dict:
    """The receiver's effective settings, for the metadata (and the runtime: ``subsurface``
    tells shading to apply the outgoing Fresnel factor; ``albedo`` whether shading multiplies
    the RGB albedo in — ``applied`` ``"runtime"``, by
    :func:`~sushi_prt.sh.transfer.albedo_at_runtime` — or ρ is inside the transfer
    (``"transfer"``), and where the albedo comes from: ``kind`` ``"constant"`` with ``rgb``,
    ``"vertex_color"``, or ``"texture"`` with the shader's ``texture`` name, its ``file``
    (relative to the object's folder) and the ``uv`` it is read through, ``"mesh"`` or
    ``"layout"`` (the set's texel layout))."""
    material, medium = member.material, member.subsurface
    source = member.resolved.surface.albedo  # resolved once, before any work
    texture = source.texture
    albedo = {
        "applied": (
            ALBEDO_AT_RUNTIME
            if albedo_at_runtime(material.spectral, medium is not None)
            else ALBEDO_IN_TRANSFER
        ),
        "kind": source.kind,
        "rgb": None if source.rgb is None else [float(v) for v in source.rgb],
        "texture": None if texture is None else material.diffuse_coef.name,
        "file": None
        if texture is None or texture.file is None
        else Path(os.path.relpath(texture.file, member.obj.base_dir)).as_posix(),
        "uv": None if texture is None else ("layout" if material.tex_targets else "mesh"),
    }
    subsurface = None
    if medium is not None:
        subsurface = {
            "sigma_s_prime": medium.sigma_s_prime.tolist(),
            "sigma_a": medium.sigma_a.tolist(),
            "eta": medium.eta,
            "mm_per_unit": mm_per_unit,
            "material": member.obj.sss_material or material.sss_material,
            "exit_fresnel": "applied at shading: F_t(eta, n.w_o)",
        }
        if material.sss_model != "dipole":  # dipole bakes' settings are as before the models
            subsurface["model"] = material.sss_model
        if member.resolved.sss_model == "tabulated":  # also auto's choice for thick objects
            subsurface["tables"] = tabulated.table_settings()
    return {
        "sh_order": material.sh_order,
        "rays": material.rays,
        "bounces": material.bounces,
        "spectral": material.spectral,
        "diffuse_coef": material.diffuse_coef.header_text(),
        "tex_targets": list(material.tex_targets),
        "dilation": material.dilation or 0,
        "channels": 3 if material.spectral else 1,
        "subsurface": subsurface,
        "albedo": albedo,
    }
