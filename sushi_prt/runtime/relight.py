"""Run time: light a baked scene with its light groups, export coloured meshes and a preview.

Each light group's lights are projected into SH and summed into one signal per SH order
(:mod:`sushi_prt.sh.lights`). An object's exit radiance is the sum, over its receiver materials
i, of L_g(i) · T_i, where g(i) is the light group that lights PRT index i (the talk's indoor +
outdoor sum), times the RGB albedo of the sets whose ρ is applied at run time
(:mod:`sushi_prt.runtime.albedo`). A set whose receiver asks for CPCA (``PCAWeightVectors``) is
lit from its compressed data (:meth:`sushi_prt.runtime.cpca.Compressed.relight`, compressed as
export compresses it, on the simulation mesh), and the texel targets an object's ``bc3`` policy
chooses from their decoded BC3 texels (:func:`sushi_prt.runtime.bc3.stored_transfer`; for a
CPCA texel set the targets hold its weights, :func:`sushi_prt.runtime.bc3.stored_weights`), so
relighting shows what the runtime shows. The
results are written as PLY meshes with 8-bit sRGB vertex
colours (and the linear radiance as float properties) and as a preview PNG rendered by Mitsuba
through the scene's camera, each relit object an emitter of its radiance.

Public names: :func:`light_group_signals`, :func:`relight`, :func:`write_outputs`,
:func:`render_preview`.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..baking.preprocess import BakeResult
from ..base.atomic import atomic_write
from ..base.errors import SceneError
from ..base.imageio import write_exr, write_png
from ..base.mesh import MeshData, transform_points
from ..config.scene import Camera, LightGroup, Scene
from ..sh.transfer import exit_factor, exit_radiance
from ..surface import texel, textures
from . import bc3, cpca
from .albedo import RuntimeAlbedo, resample_image, runtime_albedo, shade_texel_image
from .blend import Blend, blend_coefficients, blended_mesh, check_blend_names, material_weight
from .export import texel_samples_of
from .instancing import check_autonomous, instance_lighting
from .lighting import (  # index_lighting, light_group_signals: re-exported public names
    check_group_names,
    check_group_scales,
    controlled_signal,
    index_lighting,
    light_group_signals,
)

__all__ = [
    "Relit",
    "index_lighting",
    "light_group_signals",
    "relight",
    "render_preview",
    "write_outputs",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Relit:
    """Exit radiance of one object: ``vertex (V, 3)`` linear RGB at its mesh vertices, and for
    objects with texel targets ``image (H, W, 3)`` over ``layout`` (the set's UV layout) — at
    the transfer's texel resolution, or finer where a run-time albedo map is (:func:`relight`)."""

    vertex: np.ndarray
    image: np.ndarray | None = None
    layout: dict | None = None
    mesh: MeshData | None = None  # the object-space mesh drawn (a blend of poses), if not rest


def relight(
    scene: Scene,
    result: BakeResult,
    blend: Blend | None = None,
    time: float | None = None,
    rotate_deg: float = 0.0,
    group_scales: dict[str, float] | None = None,
    rotate_groups: list[str] | tuple[str, ...] | None = None,
) -> dict[str, Relit]:
    """Light every receiving object with its light groups (pure blockers get no entry), and
    every instance: its source's transfer under the lighting carried into the source's frame
    (:mod:`sushi_prt.runtime.instancing`), an entry under the instance's name.

    Each set's exit radiance is L·T, times its RGB albedo where ρ is applied at run time
    (:mod:`sushi_prt.runtime.albedo`; mono opaque sets). Vertex-target sets add it at the
    vertices; texel-target sets add it per texel into the object's radiance image (dilated by 2
    texels), which is sampled (bilinearly, through the layout's UVs) at the vertices for the
    PLY; vertex contributions are interpolated into the image, so both views agree, and each
    set is counted once in each view.

    A texel-target set whose run-time albedo is a texture is not resampled to the transfer's
    texel grid: its dilated L·T image is sampled bilinearly at the texel centres of the radiance
    image and multiplied by the map there, and the radiance image takes the finer of the two
    resolutions in each axis (the albedo map's own, when it is at least as fine); the other
    parts are upsampled bilinearly to it. At the vertices such a set gives the L·T image times
    the map, each sampled at the vertex's UV.

    An object with blend keys weights each set by its key's coefficient
    (:mod:`sushi_prt.runtime.blend`): ``blend`` (``{"statue": (0, 1, 0.3)}``) where it names
    the object, else its track at ``time`` seconds (0 when None), else key 0; keys of bind
    frames also blend the drawn positions (:attr:`Relit.mesh`).

    The run-time controls (:mod:`sushi_prt.runtime.lighting`): the lighting of the groups in
    ``rotate_groups`` (None: every group; e.g. only the outdoor sky and sun, leaving the
    torches in place) rotated by ``rotate_deg`` about the vertical, and each group scaled by
    ``group_scales[name]`` (0 turns a group off; unnamed groups keep 1).
    """
    check_blend_names(scene, blend)
    check_group_scales(scene, group_scales)
    check_group_names(scene, rotate_groups, "--rotate-group")
    scales = group_scales or {}
    group_of: dict[int, LightGroup] = {}
    for group in scene.light_groups:
        for index in group.prt_indices:
            if index in group_of:
                raise SceneError(
                    f"PRT index {index} is lit by two light groups "
                    f"({group_of[index].name!r} and {group.name!r})",
                    file=scene.file,
                    field="prt_indices",
                )
            group_of[index] = group
    cache: dict[tuple[str, int], np.ndarray] = {}
    relit: dict[str, Relit] = {}
    for instance in scene.instances.values():
        check_autonomous(scene, instance)
    for obj in [*scene.objects.values(), *scene.instances.values()]:
        receivers = obj.shader.receivers
        if not receivers:
            continue
        vertex = np.zeros((len(obj.mesh.vertices), 3))
        coefficients = blend_coefficients(scene, obj, blend, time)
        texel_sum, samples, layout = None, None, None
        textured: list[tuple[np.ndarray, RuntimeAlbedo]] = []  # (L·T per texel, albedo map)
        for material in receivers:
            group = group_of.get(material.index)
            if group is None:
                log.warning(
                    "no light group lights PRT index %d (object %r)", material.index, obj.name
                )
                continue
            key = (group.name, material.sh_order)
            if key not in cache:
                turns = rotate_groups is None or group.name in rotate_groups
                cache[key] = controlled_signal(
                    group,
                    material.sh_order,
                    rotate_deg if turns else 0.0,
                    scales.get(group.name, 1.0),
                )
            baked = obj.instance_of or obj.name  # an instance shares its source's transfer
            ts = result.sets[(baked, material.index)]
            # an SSS receiver's outgoing Fresnel factor, averaged over views (no camera here)
            subsurface = ts.meta["settings"].get("subsurface")
            signal = cache[key]
            if obj.instance_of is not None:  # the world's lighting in the source's frame
                signal = instance_lighting(scene, obj, signal)
            # a CPCA set is lit from its compressed data, as the runtime lights it
            packed = cpca.compress_set(ts.transfer, material, seed=ts.meta.get("seed", 0))
            transfer = ts.transfer
            if ts.layout is not None and obj.bc3 != "none":
                # the chosen targets as the run time reads them: their BC3 decode (a CPCA
                # set's targets hold its weights)
                names = ts.meta["settings"]["tex_targets"]
                targets = (names, bc3.bc3_targets(obj.bc3, names), ts.meta["settings"]["dilation"])
                if packed is None:
                    transfer = bc3.stored_transfer(transfer, texel_samples_of(ts), *targets)
                else:
                    packed = bc3.stored_weights(packed, texel_samples_of(ts), *targets)
            radiance = (
                exit_radiance(transfer, signal) if packed is None else packed.relight(signal)
            ) * (exit_factor(subsurface) * material_weight(obj, material.index, coefficients))
            albedo = runtime_albedo(scene, ts)  # None: ρ is inside the transfer
            if ts.layout is None:
                if albedo is not None:
                    radiance = radiance * albedo.at_vertices(obj.mesh)
                vertex += radiance
                continue
            if samples is not None and not np.array_equal(ts.layout["texel_xy"], samples.xy):
                raise SceneError(f"object {obj.name!r}: texel sets of different layouts")
            samples, layout = texel_samples_of(ts), ts.layout
            if albedo is not None and albedo.texture is not None:
                textured.append((radiance, albedo))
                continue
            if albedo is not None:
                radiance = radiance * albedo.at_texels(samples, layout)
            texel_sum = radiance if texel_sum is None else texel_sum + radiance
        image = None
        if samples is not None:
            vertex, image = _with_texel_sets(vertex, texel_sum, textured, samples, layout)
        if not np.all(np.isfinite(vertex)) or (
            image is not None and not np.all(np.isfinite(image))
        ):
            raise SceneError(f"non-finite radiance for object {obj.name!r}")
        drawn = blended_mesh(obj, coefficients)
        relit[obj.name] = Relit(vertex, image, layout, None if drawn is obj.mesh else drawn)
    return relit


def _with_texel_sets(vertex, texel_sum, textured, samples, layout):
    """An object's vertex radiance and radiance image once its texel-target sets are added:
    ``vertex (V, 3)`` holds the vertex-target sets, ``texel_sum (T, 3)`` (or None) the texel
    sets shaded per texel, ``textured`` the (L·T per texel, albedo) of texel sets with an
    albedo map (:func:`relight`). Each part is dilated on the transfer grid, so a sum of parts
    is the dilation of their sum; every set is counted once at the vertices and once in the
    image."""
    faces, vmap = layout["layout_faces"], layout["layout_vmap"]

    def dilated(values):
        return texel.dilate(texel.samples_to_image(values, samples), samples.coverage, 2)[0]

    from_vertices = dilated(texel.interpolate(vertex[vmap], faces, samples))
    texel_image = None if texel_sum is None else dilated(texel_sum)
    image = from_vertices if texel_image is None else texel_image + from_vertices
    if texel_image is not None:  # the vertex part is already exact at the vertices
        vertex = vertex + _image_at_vertices(texel_image, layout, len(vertex))
    lit = []
    for radiance, albedo in textured:
        light = dilated(radiance)
        uvs = layout["layout_uvs"]
        at_uvs = _sample(light, uvs) * albedo.at(None, None, uvs)
        vertex = vertex + _layout_to_vertices(at_uvs, layout, len(vertex))
        lit.append((light, albedo))
    if lit:
        height, width = image.shape[:2]
        for _, albedo in lit:
            width = max(width, albedo.texture.resolution[0])
            height = max(height, albedo.texture.resolution[1])
        image = resample_image(image, (width, height))
        for light, albedo in lit:
            image = image + shade_texel_image(light, albedo, (width, height))
    return vertex, image


def _image_at_vertices(image, layout, count: int) -> np.ndarray:
    """The radiance image sampled (bilinear) at each layout vertex, averaged per mesh vertex."""
    return _layout_to_vertices(_sample(image, layout["layout_uvs"]), layout, count)


def _sample(image, uvs) -> np.ndarray:
    tex = textures.Texture(image=image.astype(np.float32), name="radiance")
    return textures.sample_bilinear(tex, uvs)


def _layout_to_vertices(values, layout, count: int) -> np.ndarray:
    """Per-layout-vertex ``values (L, 3)`` averaged per mesh vertex: ``(count, 3)``."""
    total = np.zeros((count, 3))
    hits = np.zeros(count)
    np.add.at(total, layout["layout_vmap"], values)
    np.add.at(hits, layout["layout_vmap"], 1.0)
    return total / np.maximum(hits, 1.0)[:, None]


def write_outputs(
    scene: Scene, relit: dict[str, Relit], out: str | os.PathLike, preview: bool = True
) -> list[Path]:
    """Write ``<out>/<object>.ply`` (world space, sRGB vertex colours and linear
    ``radiance_r/g/b``), ``<out>/<object>.radiance.exr`` for texel targets, and
    ``<out>/preview.png``."""
    import colour
    import trimesh

    out = Path(out)
    written = []
    for name, lit in relit.items():
        obj = scene.lookup(name)
        drawn = lit.mesh or obj.mesh
        rgb = lit.vertex
        srgb = np.asarray(colour.cctf_encoding(np.clip(rgb, 0.0, 1.0), function="sRGB"))
        rgba = np.hstack([np.round(srgb * 255), np.full((len(rgb), 1), 255)]).astype(np.uint8)
        mesh = trimesh.Trimesh(
            transform_points(obj.world_from_object, drawn.vertices),
            _front_faces(obj, drawn.faces),
            vertex_colors=rgba,
            process=False,
        )
        for k, channel in enumerate("rgb"):
            mesh.vertex_attributes[f"radiance_{channel}"] = rgb[:, k].astype(np.float32)
        path = out / f"{name}.ply"
        data = mesh.export(file_type="ply", encoding="binary")
        atomic_write(path, lambda tmp, data=data: Path(tmp).write_bytes(data))
        written.append(path)
        if lit.image is not None:
            write_exr(out / f"{name}.radiance.exr", lit.image.astype(np.float32))
            written.append(out / f"{name}.radiance.exr")
    if preview:
        path = out / "preview.png"
        render_preview(scene, relit, path)
        written.append(path)
    return written


def render_preview(
    scene: Scene,
    relit: dict[str, Relit],
    path: str | os.PathLike,
    camera: Camera | None = None,
    spp: int = 4,
) -> np.ndarray:
    """Render the relit objects through the scene's camera; writes a PNG, returns linear RGB.

    Each object becomes an emitter of its relit radiance (per-vertex colours, or its radiance
    image through the layout's UVs) shown by Mitsuba's ``path`` integrator at depth 1 (emitted
    radiance only)."""
    from ..base.backend import mitsuba
    from ..base.mitsuba_scene import mitsuba_mesh, sensor_dict

    mi = mitsuba()
    camera = camera or scene.camera or Camera()
    desc = {"type": "scene", "integrator": {"type": "path", "max_depth": 1}}  # emitters only
    desc["sensor"] = sensor_dict(mi, camera, spp)
    for k, (name, lit) in enumerate(relit.items()):
        obj = scene.lookup(name)
        world = transform_points(obj.world_from_object, (lit.mesh or obj.mesh).vertices)
        if lit.image is None:
            radiance = {"type": "mesh_attribute", "name": "vertex_radiance"}
            emitter = mi.load_dict({"type": "area", "radiance": radiance})
            faces = _front_faces(obj, obj.mesh.faces)
            mesh = mitsuba_mesh(mi, name, world, faces, emitter=emitter)
            mesh.add_attribute(
                "vertex_radiance", 3, mi.Float(lit.vertex.astype(np.float32).ravel())
            )
        else:
            bitmap = mi.Bitmap(np.ascontiguousarray(lit.image, dtype=np.float32))
            # clamped at the layout's border, as relight samples it (Mitsuba's default repeats)
            radiance = {"type": "bitmap", "bitmap": bitmap, "raw": True, "wrap_mode": "clamp"}
            emitter = mi.load_dict({"type": "area", "radiance": radiance})
            uvs = lit.layout["layout_uvs"] * [1.0, -1.0] + [0.0, 1.0]  # Mitsuba's v points down
            mesh = mitsuba_mesh(
                mi,
                name,
                world[lit.layout["layout_vmap"]],
                _front_faces(obj, lit.layout["layout_faces"]),
                texcoords=uvs,
                emitter=emitter,
            )
        desc[f"object{k}"] = mesh
    image = np.asarray(mi.render(mi.load_dict(desc)))[..., :3]
    write_png(path, image)
    return image


def _front_faces(obj, faces: np.ndarray) -> np.ndarray:
    """``faces`` with the winding reversed under a mirroring transform (det < 0), so that front
    faces (and the preview's one-sided emitters) stay in front, as in the bake's world shapes."""
    if np.linalg.det(obj.world_from_object[:3, :3]) < 0:
        return faces[:, ::-1]
    return faces
