"""Resolution: a PRT material index of a scene, turned into what its simulation consumes.

The one step between the configuration and the simulation. :func:`resolve_simulation` takes a
scene and a PRT index and gives a :class:`ResolvedSimulation`, immutable: per member (the
receivers, then the blockers, in scene order) a :class:`ResolvedMember` with its material's
effective options, the sample sets it gets (``"vertex"``, ``"texel"``), its albedo (a constant
linear RGB — an artist variable's value, not its name —, the mesh's vertex colours, or the albedo
map, loaded), its world-space normal map, loaded, the source of its UV layout, its dipole medium
(``SSS(1)`` receivers), its world transform and mesh. Planning
(:mod:`sushi_prt.baking.plan`), the passes and the results store read the resolved simulation,
not the scene.

Every input check happens here, before any sample is taken or ray traced, and raises the error
located at the option at fault (file, line, field):

- options parsed but not implemented (:class:`~sushi_prt.base.errors.NotSupportedYetError`);
- ``BindFrame(n)``: the member's mesh is posed at frame n of its animation
  (:func:`posed_object`; a frame it does not have is an error), and every later stage — the
  key's mesh digest, samples, shapes — reads the posed mesh;
  options that have no effect log a warning;
- ``TexTargets`` that do not hold ``SHOrder`` × channels coefficients (with CPCA, one target
  per ``PCAWeightVectors``); CPCA options: more weights than coefficients, more clusters than
  samples, ``PCAClusters`` without ``PCAWeightVectors``;
- albedo sources, textures, normal maps and UV layouts
  (:func:`sushi_prt.surface.samples.surface_inputs`);
- subsurface coefficients (:func:`sushi_prt.sss.subsurface.dipole_material`) and model:
  ``SSSModel(auto)`` resolved per object (:func:`sushi_prt.sss.walk.choose_model`, logged), a
  walk receiver's mesh closed and facing outward (:func:`sushi_prt.sss.walk.check_medium`);
- ``AdaptiveRays(1)`` with fewer ``Rays`` than adaptive sampling's cap needs
  (:data:`mitsuba_plugins.prt_transfer.ADAPTIVE_MIN_RAYS`);
- the seed.

(Checks that need the rasterised texel layout — UVs outside the unit square, a layout that
covers no texel — run while planning, still before any ray.)

The **simulation key** (:attr:`ResolvedSimulation.key`, :func:`simulation_key`) is the SHA-256 of
the simulation's canonical content (:meth:`ResolvedSimulation.content`, JSON with sorted keys):
the schema version, :data:`ESTIMATOR_VERSION`, the versions of sushi-prt, Mitsuba, Dr.Jit and
the numpy-side libraries, the seed, the PRT index, the length scale (with an ``SSS(1)``
receiver), and per member its name, kind, the digest of its mesh (positions, faces, normals,
colours, UVs) and its world transform; and for a member with sample sets (every receiver, and
blockers where bounces gather from them) every option's effective value (but the CPCA
options, which only export reads), its sample sets, its resolved albedo (the RGB value, or
the albedo map's content digest), its normal map (content digest and encoding), its texel
resolution and UV source, and its medium (σs', σa, η; with ``SSSModel(auto)`` the model it
resolved to). A bake reuses a saved set only when its key is the same, so an edit that can
change a number changes the key (editing ``float3 cBase`` in the shader changes the albedo
value, not the header line), and an edit that cannot does not
(whitespace, comments, a moved shader file, the ``DiffuseCoef`` of a blocker no bounce reads,
the CPCA options).

Public names: :data:`ESTIMATOR_VERSION`, :class:`ResolvedMember`, :class:`ResolvedSimulation`,
:func:`posed_object`, :func:`resolve_simulation`, :func:`resolve_scene`, :func:`simulation_key`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from dataclasses import dataclass
from functools import cached_property

from ..base.errors import InputError, NotSupportedYetError
from ..base.materials import DipoleMaterial
from ..config.header import PrtMaterial, check_supported, ignored_options, option_values
from ..config.scene import Scene, SceneObject
from ..sss import tabulated
from ..sss.subsurface import dipole_material
from ..surface import texel
from ..surface.samples import Albedo, SampleKind, SurfaceInputs, surface_inputs
from ..surface.textures import default_normal_encoding
from . import store

__all__ = [
    "ESTIMATOR_VERSION",
    "ResolvedMember",
    "ResolvedSimulation",
    "posed_object",
    "resolve_scene",
    "resolve_simulation",
    "simulation_key",
]

log = logging.getLogger(__name__)

# Bump whenever an estimator changes the numbers a bake stores for the same inputs: the
# integrator's kernels and ray lattice (mitsuba_plugins/prt_transfer.py), the analytic part and
# the channel reduction (sushi_prt/sh/transfer.py), the passes and the albedo they apply
# (sushi_prt/baking/passes.py), the dipole (sushi_prt/sss), sample positions, normals and
# ray-origin lifts (sushi_prt/surface), the skipping of rays (sushi_prt/baking/plan.py).
# Earlier bakes are then simulated again instead of being reused.
# 2: the SS pass sums by the hierarchy (sushi_prt.sss.hierarchy); 3: blocked float32 + Kahan
# sums in the transfer kernels (issue 12 §4)
# 4: bounce 2 of a simulation without SSS gathers the direct pass factored (ρ and t per vertex,
# the products rounded in float32 in the kernel: BounceSurface)
ESTIMATOR_VERSION = 4

# Options only the second pass reads (CPCA compression at export): they change no baked number,
# so they are not part of the simulation key and editing them reuses the bake.
_SECOND_PASS_OPTIONS = frozenset({"HighQualityCPCA", "PCAWeightVectors", "PCAClusters"})


@dataclass(frozen=True, eq=False)
class ResolvedMember:
    """One object of a simulation with its PRT material of that index, resolved.

    ``kinds`` are the sample sets it gets: ``"vertex"`` (vertex targets, and every member of a
    simulation with bounces, which gather from vertices) and ``"texel"`` (receivers with
    ``TexTargets``); none for a blocker without bounces, which only casts shadows. ``surface``
    (albedo, normal map, UV source) is resolved for those sets only, ``None`` without any.
    """

    obj: SceneObject
    material: PrtMaterial
    kinds: tuple[SampleKind, ...]
    surface: SurfaceInputs | None
    medium: DipoleMaterial | None  # SSS(1) receivers: σs', σa (per mm) and η
    sss_model: str | None = None  # SSS(1): "dipole", "tabulated", "walk" (auto resolved)
    model_reason: str | None = None  # SSSModel(auto): why (sushi_prt.sss.walk.choose_model)

    @property
    def name(self) -> str:
        return self.obj.name

    @property
    def is_receiver(self) -> bool:
        return self.material.is_receiver

    @property
    def target(self) -> SampleKind:
        """Where a receiver's output goes: ``"texel"`` with TexTargets, else ``"vertex"``."""
        return "texel" if self.material.tex_targets else "vertex"

    def content(self) -> dict:
        """The member's canonical content for the simulation key (JSON values only): what the
        simulation reads of it. A blocker without sample sets is read as a shape only."""
        obj, surface, medium = self.obj, self.surface, self.medium
        shape = {
            "object": obj.name,
            "kind": self.material.kind,
            "mesh": obj.mesh.digest,
            "world_from_object": obj.world_from_object.tolist(),
        }
        if not self.kinds:
            return shape
        texels = None
        if "texel" in self.kinds:
            texels = {"resolution": list(obj.texel_resolution), "uv_source": surface.uv_source}
        return {
            **shape,
            "options": {
                name: value
                for name, value in option_values(self.material).items()
                if name not in _SECOND_PASS_OPTIONS
            },
            "samples": list(self.kinds),
            "albedo": _albedo_content(surface.albedo),
            "normal_map": _normal_map_content(surface),
            "texels": texels,
            "medium": None if medium is None else _medium_content(medium, self),
        }


@dataclass(frozen=True, eq=False)
class ResolvedSimulation:
    """Everything one PRT material index's simulation consumes, checked.

    ``members`` are the receivers, then the blockers, in scene order. ``bounces`` and
    ``sh_order`` are the largest of the receivers', ``channels`` 3 when a receiver is
    Spectral(1), else 1, ``blocker_rays`` the largest receiver's ``Rays`` (what blockers'
    vertices trace with bounces); with no receiver, 1, 1, 1 and 0.
    """

    prt_index: int
    seed: int
    members: tuple[ResolvedMember, ...]
    bounces: int
    sh_order: int
    channels: int
    blocker_rays: int
    mm_per_unit: float  # the scene's length scale (subsurface coefficients are per mm)

    @property
    def receivers(self) -> tuple[ResolvedMember, ...]:
        return tuple(m for m in self.members if m.is_receiver)

    @property
    def blockers(self) -> tuple[ResolvedMember, ...]:
        return tuple(m for m in self.members if not m.is_receiver)

    def content(self) -> dict:
        """The canonical content the key hashes (module docstring), as JSON values."""
        translucent = any(m.medium is not None for m in self.members)
        return {
            "schema_version": store.SCHEMA_VERSION,
            "estimator_version": ESTIMATOR_VERSION,
            "versions": store.versions(),
            "seed": self.seed,
            "prt_index": self.prt_index,
            "mm_per_unit": self.mm_per_unit if translucent else None,
            "members": [m.content() for m in self.members],
        }

    @cached_property
    def key(self) -> str:
        """SHA-256 (hex) of :meth:`content`: the reuse key of the simulation's sets."""
        text = json.dumps(self.content(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


def resolve_simulation(scene: Scene, prt_index: int, seed: int = 0) -> ResolvedSimulation:
    """Resolve and check every member of ``prt_index`` (module docstring); raises the located
    input errors, and :class:`~sushi_prt.base.errors.NotSupportedYetError`, before any work."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**32:
        raise ValueError(f"seed must be an integer in [0, 2^32), got {seed!r}")
    receivers, blockers = scene.members(prt_index)
    materials = [obj.shader.material(prt_index) for obj in receivers + blockers]
    for obj, material in zip(receivers + blockers, materials, strict=True):
        _check_options(obj, material)
        posed_object(obj, material)  # bind frames in range, before any member is resolved
    settings = _simulation_settings([m for m in materials if m.is_receiver])
    members = tuple(
        _resolve_member(obj, material, settings[0], scene.mm_per_unit)
        for obj, material in zip(receivers + blockers, materials, strict=True)
    )
    return ResolvedSimulation(prt_index, seed, members, *settings, scene.mm_per_unit)


def resolve_scene(scene: Scene, seed: int = 0) -> dict[int, ResolvedSimulation]:
    """Every PRT material index of ``scene``, resolved (:func:`resolve_simulation`), ascending."""
    return {index: resolve_simulation(scene, index, seed) for index in scene.prt_indices()}


def simulation_key(scene: Scene, prt_index: int, seed: int) -> str:
    """The reuse key of ``prt_index``'s simulation: :attr:`ResolvedSimulation.key`."""
    return resolve_simulation(scene, prt_index, seed).key


def _check_options(obj: SceneObject, material: PrtMaterial) -> None:
    """Unimplemented options fail, options without effect warn, TexTargets must fit."""
    check_supported(material)
    for note in ignored_options(material):
        log.warning("%s (object %r): %s", material.file, obj.name, note)
    if material.is_receiver:
        _check_cpca(obj, material)
        _check_adaptive(obj, material)
    if material.is_receiver and material.tex_targets and material.pca_weight_vectors is None:
        try:
            texel.check_target_count(
                material.tex_targets, 3 if material.spectral else 1, material.sh_order**2
            )
        except InputError as exc:
            raise InputError(
                exc.message,
                file=material.file,
                line=material.line,
                field="TexTargets",
                expected=exc.expected,
            ) from exc


def _check_adaptive(obj: SceneObject, material: PrtMaterial) -> None:
    """``AdaptiveRays(1)``: ``Rays`` is the cap of the rays after a pilot, so it must leave room."""
    if not material.adaptive_rays:
        return
    from mitsuba_plugins.prt_transfer import ADAPTIVE_MIN_RAYS, ADAPTIVE_PILOT_RAYS

    if material.rays < ADAPTIVE_MIN_RAYS:
        raise InputError(
            f"object {obj.name!r}: AdaptiveRays(1) needs Rays >= {ADAPTIVE_MIN_RAYS} (Rays is "
            f"the cap of the rays after a {ADAPTIVE_PILOT_RAYS}-ray pilot), got "
            f"Rays({material.rays})",
            file=material.file,
            line=material.line,
            field="AdaptiveRays",
            expected=f"Rays(n) with n >= {ADAPTIVE_MIN_RAYS}, or AdaptiveRays(0)",
        )


def _check_cpca(obj: SceneObject, material: PrtMaterial) -> None:
    """CPCA options (compression in the second pass, :mod:`sushi_prt.runtime.cpca`): on with
    ``PCAWeightVectors(v)`` (4v weights, at most C·n²), ``PCAClusters`` (default 1) at most the
    samples (vertices of the mesh the set is exported on, or texels of the texture), and with
    texel targets one ``TexTargets`` name per weight vector."""
    v, clusters = material.pca_weight_vectors, material.pca_clusters

    def error(message: str, field: str, expected: str) -> InputError:
        return InputError(
            f"object {obj.name!r}: {message}",
            file=material.file,
            line=material.line,
            field=field,
            expected=expected,
        )

    if v is None:
        if clusters is not None:
            raise error(
                "PCAClusters needs PCAWeightVectors (the number of four-weight vectors)",
                "PCAWeightVectors",
                "PCAWeightVectors(v) beside PCAClusters",
            )
        return
    coefficients = (3 if material.spectral else 1) * material.sh_order**2
    if 4 * v > coefficients:
        raise error(
            f"PCAWeightVectors({v}) gives {4 * v} weights per sample, more than the "
            f"{coefficients} transfer coefficients",
            "PCAWeightVectors",
            f"at most {coefficients // 4}",
        )
    if material.tex_targets:
        width, height = obj.texel_resolution
        samples, where = width * height, f"the {width}x{height} texels"
    else:
        mesh = obj.runtime_mesh if obj.runtime_mesh is not None else obj.mesh
        samples, where = len(mesh.vertices), f"the {len(mesh.vertices)} vertices"
    if (clusters or 1) > samples:
        raise error(
            f"PCAClusters({clusters}) is more clusters than {where}",
            "PCAClusters",
            f"at most {samples}",
        )
    if material.tex_targets and len(material.tex_targets) != v:
        raise error(
            f"PCAWeightVectors({v}) needs {v} four-channel targets (one per weight vector), "
            f"TexTargets lists {len(material.tex_targets)}",
            "TexTargets",
            f"{v} names",
        )


def posed_object(obj: SceneObject, material: PrtMaterial) -> SceneObject:
    """``obj`` with its mesh posed at ``material``'s ``BindFrame(n)`` (itself without one):
    frame n of its animation (:class:`~sushi_prt.base.animation.MeshAnimation`). A frame
    beyond the animation, or a bind frame on a mesh without one, is an :class:`InputError`
    at the option (shader file and line) naming the object and the mesh file; an animation
    that cannot be posed yet (a skin with morph targets) is a :class:`NotSupportedYetError`
    naming both."""
    frame = material.bind_frame
    if frame is None:
        return obj
    animation = obj.animation

    def error(message: str, expected: str) -> InputError:
        return InputError(
            f"object {obj.name!r}: {message}",
            file=material.file,
            line=material.line,
            field="BindFrame",
            expected=expected,
        )

    if animation is None:
        raise error(
            f"BindFrame({frame}) on mesh {obj.mesh.source}, which has no animation",
            "a mesh list, or a glTF/GLB with morph targets, in the scene file",
        )
    if animation.unsupported is not None:
        raise NotSupportedYetError(
            f"{material.file}:{material.line}: {material.name} BindFrame({frame}) (object "
            f"{obj.name!r}): {animation.source}: {animation.unsupported}"
        )
    if isinstance(frame, str):
        try:
            return dataclasses.replace(obj, mesh=animation.frame_mesh(frame))
        except InputError as exc:
            raise error(
                f"BindFrame({frame!r}): {exc.message} ({animation.source})",
                "a frame name of the mesh, or a frame number",
            ) from exc
    if frame >= animation.frame_count:
        raise error(
            f"BindFrame({frame}) is beyond the {animation.frame_count} frames of "
            f"{animation.source}",
            f"a frame in [0, {animation.frame_count - 1}]",
        )
    return dataclasses.replace(obj, mesh=animation.pose(frame))


def _resolve_member(
    obj: SceneObject, material: PrtMaterial, bounces: int, scale: float
) -> ResolvedMember:
    obj = posed_object(obj, material)
    kinds: list[SampleKind] = []
    if bounces > 1 or (material.is_receiver and not material.tex_targets):
        kinds.append("vertex")
    if material.is_receiver and material.tex_targets:
        kinds.append("texel")
    surface = surface_inputs(obj, material, kinds) if kinds else None
    medium = dipole_material(obj, material) if material.is_receiver and material.sss else None
    model, reason = (None, None) if medium is None else _sss_model(obj, material, medium, scale)
    return ResolvedMember(obj, material, tuple(kinds), surface, medium, model, reason)


def _sss_model(
    obj: SceneObject, material: PrtMaterial, medium: DipoleMaterial, mm_per_unit: float
) -> tuple[str, str | None]:
    """The subsurface model of an SSS(1) receiver: its ``SSSModel``, ``auto`` resolved per object
    (:func:`sushi_prt.sss.walk.choose_model`, logged); a walk receiver's mesh must bound a medium
    (closed, outward), an :class:`InputError` at the option otherwise."""
    from ..config.scene import world_shape
    from ..sss import walk

    model, reason = material.sss_model, None
    if model not in ("auto", "walk"):
        return model, reason
    shape = world_shape(obj)
    if model == "auto":
        choice = walk.choose_model(shape, medium, mm_per_unit)
        model, reason = choice.model, choice.reason
        log.info("object %r: SSSModel(auto): %s", obj.name, reason)
    if model == "walk":
        try:
            walk.check_medium(obj.name, shape, *walk.medium_coefficients(medium, mm_per_unit))
        except InputError as exc:
            raise InputError(
                exc.message,
                file=material.file,
                line=material.line,
                field="SSSModel",
                expected="a closed mesh with outward-facing triangles, or SSSModel(dipole)",
            ) from exc
    return model, reason


def _simulation_settings(receivers: list[PrtMaterial]) -> tuple[int, int, int, int]:
    """``(bounces, sh_order, channels, blocker_rays)`` of a simulation of these receivers."""
    if not receivers:
        return 1, 1, 1, 0
    return (
        max(m.bounces for m in receivers),
        max(m.sh_order for m in receivers),
        3 if any(m.spectral for m in receivers) else 1,
        max(m.rays for m in receivers),
    )


def _albedo_content(albedo: Albedo) -> dict:
    if albedo.kind == "constant":
        return {"kind": "constant", "rgb": list(albedo.rgb)}
    if albedo.kind == "texture":
        return {"kind": "texture", "digest": albedo.texture.digest}
    return {"kind": albedo.kind}  # vertex colours: in the mesh digest


def _normal_map_content(surface: SurfaceInputs) -> dict | None:
    tex = surface.normal_map
    if tex is None:
        return None
    return {"digest": tex.digest, "encoding": default_normal_encoding(tex)}


def _medium_content(medium: DipoleMaterial, member: ResolvedMember) -> dict:
    content = {
        "sigma_s_prime": medium.sigma_s_prime.tolist(),
        "sigma_a": medium.sigma_a.tolist(),
        "eta": float(medium.eta),
        "material": member.obj.sss_material or member.material.sss_material,
    }
    if member.sss_model == "tabulated":  # the walk tables' settings (dipole: none)
        content["tables"] = tabulated.table_settings()
    if member.material.sss_model == "auto":  # what auto chose (the option alone says "auto")
        content["model"] = member.sss_model
    return content
