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
   :class:`~sushi_prt.baking.store.TransferSet` with its metadata;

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
from ..config.header import PrtMaterial
from ..config.scene import Scene, SceneObject
from ..sh.transfer import (
    ALBEDO_AT_RUNTIME,
    ALBEDO_IN_TRANSFER,
    albedo_at_runtime,
    to_channels,
)
from . import journal, store
from .passes import simulate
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
        ``"transfer"`` or ``"runtime"``."""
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
    journals = {} if out is None else _open_journals(out, plans)
    sets = [ts for reused in taken.values() for ts in reused]
    seconds = {}
    for plan in plans:
        start = time.perf_counter()
        passes, rays = simulate(plan, progress=advance, journal=journals.get(plan.prt_index))
        elapsed = time.perf_counter() - start
        built = transfer_sets(plan, passes, rays)
        seconds.update({(ts.object, ts.prt_index): elapsed for ts in built})
        sets += built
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
            raise SushiPrtError(
                f"cannot write the bake folder {out} ({exc.strerror or exc}); earlier results "
                "there are intact, and a bake into it resumes from the units already saved"
            ) from exc
        journal.remove(out)
    return result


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
    :class:`~sushi_prt.base.errors.SushiPrtError` on non-finite transfer."""
    if plan.resolved is None:
        raise ValueError(f"PRT {plan.prt_index}: the plan does not say what it was resolved from")
    versions = store.versions()
    sets = []
    for member in plan.receivers:
        obj, material = member.obj, member.material
        n2 = material.sh_order**2
        total_transfer = sum(passes[obj.name][: material.bounces])[:, :, :n2]
        channels = 3 if material.spectral else 1
        transfer = to_channels(total_transfer, channels).astype(np.float32)
        _check_finite(transfer, obj, material)
        target = member.sets[member.target]
        stats = {
            "target": member.target,
            "points": len(target.samples),
            "traced_points": int(target.traced.sum()),
            "analytic_points": int((~target.traced).sum()),
            "rays_traced": rays[obj.name],
            "bounces": material.bounces,
        }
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
        sets.append(
            store.TransferSet(obj.name, plan.prt_index, transfer, meta, _layout_arrays(layout))
        )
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


def _check_finite(transfer: np.ndarray, obj: SceneObject, material: PrtMaterial) -> None:
    bad = ~np.isfinite(transfer).all(axis=(1, 2))
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise SushiPrtError(
            f"non-finite transfer at {int(bad.sum())} vertices of {obj.name!r} "
            f"(PRT {material.index}), first vertex {first}"
        )
