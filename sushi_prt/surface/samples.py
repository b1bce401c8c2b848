"""Surface samples: the points of a receiver (or blocker) that transfer is computed at.

Second stage of the pipeline. Without ``TexTargets`` the samples are the mesh's vertices (the
talk: "target is assumed to be in the vertex stream"); with them, the texels of the mesh's UV
layout at the object's ``texel_resolution`` (:mod:`sushi_prt.surface.texel`: texel centres,
conservative so thin triangles are not lost). A mesh without UVs is unwrapped with xatlas
(logged, and recorded as ``uv_source = "xatlas"``) unless the scene turns unwrapping off.

Each sample carries a world position, a unit normal (geometric/interpolated, or from the
``WSNormals`` world-space normal map, which is used as is: it is already in world space), the
diffuse reflectance from ``DiffuseCoef`` (literal, artist variable, ``VertexColor``, or an albedo
texture sampled through the UVs) and the ray-origin lift (a fraction of the local edge length).

What a material's samples are made of is resolved once, before any sample is taken
(:func:`surface_inputs`, called by the bake's resolution step, :mod:`sushi_prt.baking.resolve`):
the :class:`Albedo` (a constant linear RGB — a literal, or an artist variable's value with the
scene's override —, the mesh's vertex colours, or the albedo map, loaded), the world-space normal
map, loaded, and with texel samples the source of the UV layout. Every check on those inputs
happens there and raises an :class:`~sushi_prt.base.errors.InputError` naming the shader file,
the material's line and the option (``DiffuseCoef``, ``WSNormals``, ``TexTargets``); the
sampling functions below take the resolved inputs, or resolve them themselves when called
without.

Degenerate input: a receiver whose mesh has no proper triangle (none, or all degenerate, see
:func:`sushi_prt.base.mesh.degenerate_faces`) is an :class:`~sushi_prt.base.errors.InputError`
(it has no surface to compute transfer on); a blocker like it is kept and casts no shadow. With
``TexTargets``, UV triangles of zero area in texture space get no texels (a warning gives their
count), and a layout with no texel at all is an :class:`~sushi_prt.base.errors.InputError`.

Public names: :class:`SurfaceSamples`, :class:`TexelLayout`, :class:`Albedo`,
:class:`SurfaceInputs`, :func:`surface_inputs`, :func:`resolve_albedo`, :func:`vertex_samples`,
:func:`texel_samples`, :func:`albedo_of`, :func:`albedo_texture`, :func:`world_normals`.
"""

from __future__ import annotations

import logging
from collections.abc import Collection
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..base.errors import InputError
from ..base.mesh import (
    MeshData,
    degenerate_faces,
    mean_edge_length,
    transform_normals,
    transform_points,
    vertex_normals,
)
from ..config.header import PrtMaterial
from ..config.scene import SceneObject
from . import texel, textures

__all__ = [
    "Albedo",
    "SampleKind",
    "SurfaceInputs",
    "SurfaceSamples",
    "TexelLayout",
    "albedo_of",
    "albedo_texture",
    "resolve_albedo",
    "surface_inputs",
    "texel_samples",
    "vertex_samples",
    "world_normals",
]

log = logging.getLogger(__name__)

# Ray origins are lifted along the normal by this fraction of the mean length of the edges
# around the sample: far below the mesh's features, so the sky seen through an opening does not
# grow, yet above the facets of a curved surface.
ORIGIN_EDGE_FRACTION = 1e-4

SampleKind = Literal["vertex", "texel"]
AlbedoKind = Literal["constant", "vertex_color", "texture"]
UvSource = Literal["mesh", "xatlas"]


@dataclass(frozen=True, eq=False)
class TexelLayout:
    """The UV layout texel samples refer to (the mesh's own, or an xatlas unwrap of it)."""

    uvs: np.ndarray  # (V2, 2)
    faces: np.ndarray  # (F, 3) into uvs
    vmap: np.ndarray  # (V2,) mesh vertex of each layout vertex
    texels: texel.TexelSamples
    uv_source: str  # "mesh" or "xatlas"


@dataclass(frozen=True, eq=False)
class SurfaceSamples:
    """Points to simulate: ``positions, normals (N, 3)`` world, ``albedo (N, 3)`` linear RGB,
    ``offsets (N,)`` ray-origin lift, ``ids (N,)`` stable ids (vertex index, or y·W + x)."""

    kind: str  # "vertex" or "texel"
    positions: np.ndarray
    normals: np.ndarray
    albedo: np.ndarray
    offsets: np.ndarray
    ids: np.ndarray
    layout: TexelLayout | None = None

    def __len__(self) -> int:
        return len(self.positions)


@dataclass(frozen=True, eq=False)
class Albedo:
    """A material's diffuse reflectance, resolved: ``kind`` ``"constant"`` (linear RGB ``rgb``,
    from a literal or an artist variable), ``"vertex_color"`` (the mesh's colours) or
    ``"texture"`` (the albedo map ``texture``, loaded, linear)."""

    kind: AlbedoKind
    rgb: tuple[float, float, float] | None = None
    texture: textures.Texture | None = None

    def values(self, mesh: MeshData, at_uvs: np.ndarray | None = None) -> np.ndarray:
        """``(N, 3) float64`` linear albedo at the mesh's vertices, or at ``at_uvs (N, 2)``
        (vertex colours are per vertex whatever ``at_uvs`` is)."""
        if self.kind == "vertex_color":
            return np.asarray(mesh.colors, dtype=np.float64)
        points = mesh.uvs if at_uvs is None else at_uvs
        if self.kind == "texture":
            return textures.albedo_from_texture(self.texture, points)
        count = len(mesh.vertices) if at_uvs is None else len(at_uvs)
        return np.broadcast_to(np.asarray(self.rgb, dtype=np.float64), (count, 3))


@dataclass(frozen=True, eq=False)
class SurfaceInputs:
    """What one material's samples are made of, loaded and checked (:func:`surface_inputs`)."""

    albedo: Albedo
    normal_map: textures.Texture | None = None  # WSNormals, raw stored values
    uv_source: UvSource | None = None  # texel samples: the mesh's UVs, or an xatlas unwrap


def surface_inputs(
    obj: SceneObject, material: PrtMaterial, kinds: Collection[SampleKind] = ("vertex",)
) -> SurfaceInputs:
    """Resolve and check everything ``material``'s samples of ``kinds`` need, before any is
    taken: a receiver has a surface; the albedo (:func:`resolve_albedo`); the ``WSNormals`` map
    (found, loaded, finite, three channels; with texel samples, 1:1 or an integer multiple of
    the object's ``texel_resolution``); UVs where vertex samples read a map; with texel samples
    a UV layout (the mesh's, or an unwrap). Raises :class:`InputError` located at the shader
    file, the material's line and the option."""
    _require_surface(obj, material)
    uv_source = _uv_source(obj, material) if "texel" in kinds else None
    albedo = resolve_albedo(obj, material, need_uvs="vertex" in kinds)
    normal_map = None
    if material.ws_normals is not None:
        if "vertex" in kinds:
            _require_uvs(obj, material, "WSNormals")
        normal_map = _texture(obj, material, material.ws_normals, "normal", "WSNormals")
        resolution = obj.texel_resolution if "texel" in kinds else None
        try:
            textures.check_normal_map(normal_map, resolution)
        except InputError as exc:
            raise _at_material(exc, material, "WSNormals", _where(normal_map)) from exc
    return SurfaceInputs(albedo, normal_map, uv_source)


def resolve_albedo(obj: SceneObject, material: PrtMaterial, need_uvs: bool = True) -> Albedo:
    """``material``'s ``DiffuseCoef`` resolved and checked: an artist variable's value (the
    scene's override, else the shader's), 3 finite values >= 0; vertex colours the mesh must
    have; an albedo map found, loaded and checked (and mesh UVs to read it through, with
    ``need_uvs``). Raises a located :class:`InputError` (``field="DiffuseCoef"``)."""
    source = material.diffuse_coef
    if source.kind == "vertex_color":
        if obj.mesh.colors is None:
            raise InputError(
                f"object {obj.name!r} uses DiffuseCoef(VertexColor) but its mesh has no vertex "
                "colours",
                file=material.file,
                line=material.line,
                field="DiffuseCoef",
            )
        return Albedo("vertex_color")
    if source.kind == "texture":
        if need_uvs:
            _require_uvs(obj, material, "DiffuseCoef")
        tex = _texture(obj, material, source.name, "color", "DiffuseCoef")
        try:
            textures.check_albedo_map(tex)
        except InputError as exc:
            raise _at_material(exc, material, "DiffuseCoef", _where(tex)) from exc
        return Albedo("texture", texture=tex)
    if source.kind == "variable":
        rgb = obj.variables.get(source.name, source.value)
        rgb = tuple(rgb) * 3 if len(rgb) == 1 else tuple(rgb)
    else:
        rgb = source.value
    values = np.asarray(rgb, dtype=np.float64)
    if values.shape != (3,) or np.any(values < 0) or not np.all(np.isfinite(values)):
        raise InputError(
            f"DiffuseCoef of {obj.name!r} must be 3 finite values >= 0, got {values}",
            file=material.file,
            line=material.line,
            field="DiffuseCoef",
        )
    return Albedo("constant", tuple(float(v) for v in values))


def world_normals(obj: SceneObject) -> np.ndarray:
    """Unit world-space vertex normals: the file's where it has usable ones, else angle-weighted
    normals of the faces (a documented repair for zero or non-finite normals, with a warning)."""
    mesh = obj.mesh
    normals = vertex_normals(mesh.vertices, mesh.faces)
    if mesh.normals is not None:
        given = mesh.normals
        bad = ~np.isfinite(given).all(axis=1) | (np.linalg.norm(given, axis=1) < 1e-12)
        if bad.any():
            log.warning(
                "%s: %d vertex normals are zero or not finite; using face normals there",
                mesh.source,
                int(bad.sum()),
            )
        normals = np.where(bad[:, None], normals, np.nan_to_num(given))
    return transform_normals(obj.world_from_object, normals)


def vertex_samples(
    obj: SceneObject, material: PrtMaterial, inputs: SurfaceInputs | None = None
) -> SurfaceSamples:
    """The object's vertices in world space, in the mesh's own order; ``inputs`` as resolved by
    :func:`surface_inputs` (resolved here when not given)."""
    mesh = obj.mesh
    inputs = inputs or surface_inputs(obj, material, ("vertex",))
    positions = transform_points(obj.world_from_object, mesh.vertices)
    normals = world_normals(obj)
    if inputs.normal_map is not None:
        mapped, valid = textures.normals_at_uvs(inputs.normal_map, mesh.uvs)
        normals = np.where(valid[:, None], mapped, normals)
    albedo = inputs.albedo.values(mesh)
    offsets = ORIGIN_EDGE_FRACTION * mean_edge_length(positions, mesh.faces)
    ids = np.arange(len(positions), dtype=np.uint32)
    return SurfaceSamples("vertex", positions, normals, albedo, offsets, ids)


def texel_samples(
    obj: SceneObject, material: PrtMaterial, inputs: SurfaceInputs | None = None
) -> SurfaceSamples:
    """The texels of the object's UV layout at its ``texel_resolution`` (module docstring);
    ``inputs`` as resolved by :func:`surface_inputs` (resolved here when not given)."""
    mesh = obj.mesh
    inputs = inputs or surface_inputs(obj, material, ("texel",))
    layout = _layout(obj, inputs.uv_source or _uv_source(obj, material))
    samples, vmap, faces = layout.texels, layout.vmap, layout.faces
    world = transform_points(obj.world_from_object, mesh.vertices)
    positions = texel.interpolate(world[vmap], faces, samples)
    normals = texel.interpolate_normals(world_normals(obj)[vmap], faces, samples, vanishing="zero")
    if inputs.normal_map is not None:
        tex = inputs.normal_map
        coverage = None
        if tex.resolution != samples.resolution:
            coverage = texel.rasterize_uv(layout.uvs, faces, tex.resolution).coverage
        mapped, valid = textures.normals_at_texels(tex, coverage, samples.resolution, samples.xy)
        normals = np.where(valid[:, None], mapped, normals)
    centres = texel.texel_centers(samples)
    albedo = inputs.albedo.values(mesh, at_uvs=centres)
    if inputs.albedo.kind == "vertex_color":
        albedo = texel.interpolate(np.asarray(mesh.colors)[vmap], faces, samples)
    edges = mean_edge_length(world, mesh.faces)[vmap]
    offsets = ORIGIN_EDGE_FRACTION * texel.interpolate(edges, faces, samples)
    width = samples.resolution[0]
    ids = (samples.xy[:, 1] * width + samples.xy[:, 0]).astype(np.uint32)
    return SurfaceSamples("texel", positions, normals, albedo, offsets, ids, layout)


def albedo_of(
    obj: SceneObject, material: PrtMaterial, at_uvs: np.ndarray | None = None
) -> np.ndarray:
    """Linear diffuse reflectance ``(N, 3)`` from the material's DiffuseCoef: at the object's
    vertices, or at the texture coordinates ``at_uvs (N, 2)`` (texel centres)."""
    albedo = resolve_albedo(obj, material, need_uvs=at_uvs is None)
    return albedo.values(obj.mesh, at_uvs)


def _uv_source(obj: SceneObject, material: PrtMaterial) -> UvSource:
    """Where texel samples take their UV layout from; an error when there is none."""
    if obj.mesh.uvs is not None:
        return "mesh"
    if obj.unwrap:
        return "xatlas"
    raise InputError(
        f"object {obj.name!r} has TexTargets but its mesh has no UVs and unwrapping is off "
        "(set unwrap = true in the scene file, or give the mesh texture coordinates)",
        file=material.file,
        line=material.line,
        field="TexTargets",
    )


def _layout(obj: SceneObject, source: UvSource) -> TexelLayout:
    mesh = obj.mesh
    if source == "mesh":
        vmap = np.arange(len(mesh.vertices))
        uvs, faces = mesh.uvs, mesh.faces
    else:
        vmap, faces, uvs = texel.unwrap(mesh.vertices, mesh.faces)
        log.warning(
            "%s: mesh %s has no UVs; unwrapped with xatlas for TexTargets (%d charts' vertices)",
            obj.name,
            mesh.source,
            len(uvs),
        )
    try:
        samples = texel.rasterize_uv(uvs, faces, obj.texel_resolution)
    except InputError as exc:
        raise InputError(f"object {obj.name!r}: {exc}", file=mesh.source, field="uvs") from exc
    flat = degenerate_faces(np.column_stack([uvs, np.zeros(len(uvs))]), faces)
    if len(samples) == 0:
        raise InputError(
            f"object {obj.name!r} has TexTargets but no texel of its {samples.resolution[0]}x"
            f"{samples.resolution[1]} layout is covered ({int(flat.sum())} of {len(faces)} UV "
            "triangles have zero area in texture space)",
            file=mesh.source,
            field="uvs",
        )
    if flat.any():
        log.warning(
            "%s: %d of %d UV triangles of mesh %s have zero area in texture space and get no "
            "texels",
            obj.name,
            int(flat.sum()),
            len(faces),
            mesh.source,
        )
    return TexelLayout(uvs, faces, vmap, samples, source)


def _require_surface(obj: SceneObject, material: PrtMaterial) -> None:
    """A receiver needs at least one proper (non-degenerate) triangle."""
    mesh = obj.mesh
    if material.is_receiver and degenerate_faces(mesh.vertices, mesh.faces).all():
        raise InputError(
            f"receiver {obj.name!r} has no triangle of non-zero area ({len(mesh.faces)} faces, "
            "none proper): there is no surface to compute transfer on",
            file=mesh.source,
            field="faces",
        )


def _require_uvs(obj: SceneObject, material: PrtMaterial, option: str) -> np.ndarray:
    if obj.mesh.uvs is None:
        raise InputError(
            f"object {obj.name!r}: {option} names a texture but the mesh has no UVs",
            file=material.file,
            line=material.line,
            field=option,
        )
    return obj.mesh.uvs


def albedo_texture(obj: SceneObject, material: PrtMaterial) -> textures.Texture:
    """The albedo map a ``DiffuseCoef("name")`` material names, loaded (linear)."""
    return _texture(obj, material, material.diffuse_coef.name, "color", "DiffuseCoef")


def _texture(
    obj: SceneObject, material: PrtMaterial, name: str, kind: str, option: str
) -> textures.Texture:
    """Texture ``name`` of ``option``, found and loaded; errors located at the material."""
    try:
        path = textures.resolve_texture(name, obj.base_dir, obj.textures, source=material.file)
    except InputError as exc:
        raise _at_material(exc, material, option, "") from exc
    try:
        return textures.load_texture(path, kind=kind, name=name)
    except InputError as exc:
        raise _at_material(exc, material, option, f"texture {name!r} ({path}): ") from exc


def _where(texture: textures.Texture) -> str:
    return f"texture {texture.name!r} ({texture.file}): "


def _at_material(exc: InputError, material: PrtMaterial, option: str, prefix: str) -> InputError:
    """``exc`` located at ``material``'s shader file, line and ``option``."""
    return InputError(
        prefix + exc.message,
        file=material.file,
        line=material.line,
        field=option,
        expected=exc.expected,
        suggestion=exc.suggestion,
    )
