"""First pass of the preprocessor: simulate every PRT material of a scene and save the results.

As in the talk::

    for index in scene.prt_indices():
        receivers, blockers = scene.members(index)
        results = simulate(receivers, blockers)
        save(results)

:func:`bake` checks that every option used is implemented (failing loudly otherwise), plans each
simulation (:mod:`sushi_prt.baking.passes`), runs its units, turns the occluded estimates into
transfer (:mod:`sushi_prt.sh.transfer`), multiplies in the diffuse reflectance and returns a
:class:`BakeResult`, saved with :mod:`sushi_prt.baking.store` when ``out`` is given.

Public names: :class:`BakeResult`, :func:`bake`, :func:`check_scene`, :func:`simulation_key`.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..base.errors import InputError, SushiPrtError
from ..config.header import PrtMaterial, check_supported, ignored_options
from ..config.scene import Scene, SceneObject
from ..sh.transfer import to_channels
from ..surface import texel
from . import store
from .passes import simulate
from .plan import DEFAULT_CHUNK_POINTS, MemberPlan, plan_simulation

__all__ = ["BakeResult", "bake", "check_scene", "simulation_key"]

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

    def transfer(self, name: str, index: int = 0) -> np.ndarray:
        """``(V, C, order**2) float32`` transfer of object ``name`` for PRT material ``index``."""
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


def check_scene(scene: Scene) -> None:
    """Before any work: raise :class:`~sushi_prt.base.errors.NotSupportedYetError` for any
    unimplemented option; log a warning for options that have no effect. (Inputs such as
    albedo sources and textures are checked while planning, also before any ray.)"""
    for obj in scene.objects.values():
        for material in obj.shader:
            check_supported(material)
            if material.is_receiver and material.tex_targets:
                try:
                    texel.check_target_count(
                        material.tex_targets, 3 if material.spectral else 1, material.sh_order**2
                    )
                except InputError as exc:
                    raise InputError(
                        exc.message, file=material.file, line=material.line, field="TexTargets"
                    ) from exc
            for note in ignored_options(material):
                log.warning("%s (object %r): %s", material.file, obj.name, note)


def bake(
    scene: Scene,
    out: str | os.PathLike | None = None,
    seed: int = 0,
    progress: Progress | None = None,
    chunk_points: int = DEFAULT_CHUNK_POINTS,
    reuse: bool = True,
) -> BakeResult:
    """Simulate every PRT material index of ``scene``; save into ``out`` when given.

    ``seed`` fixes every ray: the same inputs and seed give identical bytes, whatever
    ``chunk_points`` (points per simulation unit) is. ``progress(done, total)`` is called after
    each unit with counts of traced points. Wall-clock seconds per set are in
    ``result.seconds`` (kept out of the saved metadata so that bakes are reproducible).

    With ``reuse`` (the default) and an earlier bake in ``out``, a simulation whose content
    hash (:func:`simulation_key`) matches the saved one is not run again: its sets are taken
    from the earlier bake (``result.reused`` lists those PRT indices). Changing a mesh,
    transform, header, variable, texture or blocker changes the hash of exactly the simulations
    the object takes part in.
    """
    check_scene(scene)
    if not isinstance(seed, int) or not 0 <= seed < 2**32:
        raise ValueError(f"seed must be an integer in [0, 2^32), got {seed!r}")
    keys = {index: simulation_key(scene, index, seed) for index in scene.prt_indices()}
    previous = _previous_sets(out) if reuse else {}
    sets, reused = [], []
    for index, key in keys.items():
        names = [obj.name for obj in scene.members(index)[0]]
        old = [previous.get((name, index)) for name in names]
        if all(ts is not None and ts.meta.get("input_hash") == key for ts in old):
            sets += old
            reused.append(index)
    plans = [
        plan_simulation(scene, index, seed=seed, chunk_points=chunk_points)
        for index in keys
        if index not in reused
    ]
    total = sum(
        len(unit.point_ids) * plan.bounces
        for plan in plans
        for member in plan.members
        for sample_plan in member.sets.values()
        for unit in sample_plan.units
    )
    versions = store.versions()
    done = 0

    def advance(points: int) -> None:
        nonlocal done
        done += points
        if progress is not None:
            progress(done, total)

    seconds = {}
    for plan in plans:
        start = time.perf_counter()
        passes, rays = simulate(plan, progress=advance)
        elapsed = time.perf_counter() - start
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
            seconds[(obj.name, plan.prt_index)] = elapsed
            meta = {
                "schema_version": store.SCHEMA_VERSION,
                "versions": versions,
                "seed": seed,
                "object": obj.name,
                "prt_index": plan.prt_index,
                "header": material.header_text(),
                "settings": _settings(member, scene.mm_per_unit),
                "blockers": [b.name for b in plan.blockers],
                "receivers": [r.obj.name for r in plan.receivers],
                "input_hash": keys[plan.prt_index],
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
    sets.sort(key=lambda ts: (ts.prt_index, list(scene.objects).index(ts.object)))
    meta = {"seed": seed, "scene": scene.name, "versions": versions}
    result = BakeResult(sets, meta, seconds, reused)
    if out is not None:
        result.save(out)
    return result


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
    tells shading to apply the outgoing Fresnel factor)."""
    material, medium = member.material, member.subsurface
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
    }


def simulation_key(scene: Scene, prt_index: int, seed: int) -> str:
    """Content hash of everything that affects the simulation of ``prt_index``: the schema and
    code versions, the seed, and for every member its name, header line (every explicit
    option), artist variables, mesh (geometry, normals, colours, UVs), transform, texel settings,
    subsurface material and length scale, and the bytes of every texture file its header
    names."""
    from ..surface.textures import resolve_texture

    receivers, blockers = scene.members(prt_index)
    h = hashlib.sha256()
    h.update(json.dumps([store.SCHEMA_VERSION, store.versions()["sushi-prt"], seed, prt_index]).encode())
    for obj in receivers + blockers:
        material = obj.shader.material(prt_index)
        entry = [
            obj.name,
            material.header_text(),
            sorted(obj.variables.items()),
            obj.mesh.digest,
            obj.world_from_object.tolist(),
            list(obj.texel_resolution) if material.tex_targets else None,
            obj.unwrap if material.tex_targets else None,
            [obj.sss_material, scene.mm_per_unit] if material.sss else None,
        ]
        h.update(json.dumps(entry).encode())
        names = [material.ws_normals]
        if material.diffuse_coef.kind == "texture":
            names.append(material.diffuse_coef.name)
        for name in filter(None, names):
            path = resolve_texture(name, obj.base_dir, obj.textures, source=material.file)
            h.update(hashlib.sha256(path.read_bytes()).digest())
    return h.hexdigest()


def _previous_sets(out: str | os.PathLike | None) -> dict[tuple[str, int], store.TransferSet]:
    """The sets of an earlier bake in ``out`` (empty when there is none or it is unreadable)."""
    if out is None or not (Path(out) / store.MANIFEST).is_file():
        return {}
    try:
        sets, _ = store.load_sets(out)
    except (InputError, OSError, ValueError, KeyError) as exc:
        log.warning("%s: earlier bake not reusable (%s); simulating again", out, exc)
        return {}
    return {(ts.object, ts.prt_index): ts for ts in sets}


def _check_finite(transfer: np.ndarray, obj: SceneObject, material: PrtMaterial) -> None:
    bad = ~np.isfinite(transfer).all(axis=(1, 2))
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise SushiPrtError(
            f"non-finite transfer at {int(bad.sum())} vertices of {obj.name!r} "
            f"(PRT {material.index}), first vertex {first}"
        )
