"""Run time: light a baked scene with its light groups, export coloured meshes and a preview.

Each light group's lights are projected into SH and summed into one signal per SH order
(:mod:`sushi_prt.sh.lights`). An object's exit radiance is the sum, over its receiver materials
i, of L_g(i) · T_i, where g(i) is the light group that lights PRT index i (the talk's indoor +
outdoor sum). The results are written as PLY meshes with 8-bit sRGB vertex colours (and the
linear radiance as float properties) and as a preview PNG rendered by Mitsuba through the
scene's camera with the ``prt_transfer`` integrator's display of per-vertex radiance.

Public names: :func:`light_group_signals`, :func:`relight`, :func:`write_outputs`,
:func:`render_preview`.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from .atomic import atomic_write
from .config.scene import Camera, LightGroup, Scene
from .errors import SceneError
from .mesh import transform_points
from .preprocess import BakeResult
from .sh import lights as sh_lights
from .sh import projection as sh_projection
from .transfer import exit_radiance

__all__ = ["light_group_signals", "relight", "render_preview", "write_outputs"]

log = logging.getLogger(__name__)


def light_group_signals(group: LightGroup, order: int) -> np.ndarray:
    """One SH signal ``(3, order**2)``: the sum of the group's lights, windowed as asked."""
    lights = [sh_lights.light_from_dict(x, order, base_dir=group.base_dir) for x in group.lights]
    signal = sh_lights.sum_lights(lights, order=order)
    if group.window == "hann":
        signal = sh_projection.apply_window(signal, sh_projection.hann_window(order))
    elif group.window == "dering":
        signal, cutoff = sh_projection.dering(signal)
        log.info("light group %r, order %d: deringing cutoff %.3g", group.name, order, cutoff)
    return signal


def relight(scene: Scene, result: BakeResult) -> dict[str, np.ndarray]:
    """Exit radiance ``(V, 3)`` linear RGB per receiving object (objects with no receiver
    material, i.e. pure blockers, are not drawn and get no entry)."""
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
    radiance: dict[str, np.ndarray] = {}
    for obj in scene.objects.values():
        receivers = obj.shader.receivers
        if not receivers:
            continue
        total = np.zeros((len(obj.mesh.vertices), 3))
        for material in receivers:
            group = group_of.get(material.index)
            if group is None:
                log.warning(
                    "no light group lights PRT index %d (object %r)", material.index, obj.name
                )
                continue
            key = (group.name, material.sh_order)
            if key not in cache:
                cache[key] = light_group_signals(group, material.sh_order)
            total += exit_radiance(result.transfer(obj.name, material.index), cache[key])
        if not np.all(np.isfinite(total)):
            raise SceneError(f"non-finite radiance for object {obj.name!r}")
        radiance[obj.name] = total
    return radiance


def write_outputs(
    scene: Scene, radiance: dict[str, np.ndarray], out: str | os.PathLike, preview: bool = True
) -> list[Path]:
    """Write ``<out>/<object>.ply`` (world space, vertex colours) and ``<out>/preview.png``."""
    import colour
    import trimesh

    out = Path(out)
    written = []
    for name, rgb in radiance.items():
        obj = scene.objects[name]
        srgb = np.asarray(colour.cctf_encoding(np.clip(rgb, 0.0, 1.0), function="sRGB"))
        rgba = np.hstack([np.round(srgb * 255), np.full((len(rgb), 1), 255)]).astype(np.uint8)
        mesh = trimesh.Trimesh(
            transform_points(obj.world_from_object, obj.mesh.vertices),
            obj.mesh.faces,
            vertex_colors=rgba,
            process=False,
        )
        for k, channel in enumerate("rgb"):
            mesh.vertex_attributes[f"radiance_{channel}"] = rgb[:, k].astype(np.float32)
        path = out / f"{name}.ply"
        data = mesh.export(file_type="ply", encoding="binary")
        atomic_write(path, lambda tmp, data=data: Path(tmp).write_bytes(data))
        written.append(path)
    if preview:
        path = out / "preview.png"
        render_preview(scene, radiance, path)
        written.append(path)
    return written


def render_preview(
    scene: Scene,
    radiance: dict[str, np.ndarray],
    path: str | os.PathLike,
    camera: Camera | None = None,
    spp: int = 4,
) -> np.ndarray:
    """Render the relit objects through the scene's camera; writes a PNG, returns linear RGB."""
    from .backend import mitsuba
    from .imageio import write_png
    from .simulate import mitsuba_mesh

    mi = mitsuba()
    from mitsuba_plugins.prt_transfer import RADIANCE_ATTRIBUTE

    camera = camera or scene.camera or Camera()
    desc = {"type": "scene", "integrator": {"type": "prt_transfer"}}
    width, height = camera.resolution
    desc["sensor"] = {
        "type": "perspective",
        "fov": camera.fov,
        "fov_axis": "x",
        "to_world": mi.ScalarTransform4f().look_at(
            origin=list(camera.origin), target=list(camera.target), up=list(camera.up)
        ),
        "film": {"type": "hdrfilm", "width": width, "height": height, "rfilter": {"type": "box"}},
        "sampler": {"type": "independent", "sample_count": spp},
    }
    for k, (name, rgb) in enumerate(radiance.items()):
        obj = scene.objects[name]
        mesh = mitsuba_mesh(
            mi, name, transform_points(obj.world_from_object, obj.mesh.vertices), obj.mesh.faces
        )
        mesh.add_attribute(RADIANCE_ATTRIBUTE, 3, mi.Float(rgb.astype(np.float32).ravel()))
        desc[f"object{k}"] = mesh
    image = np.asarray(mi.render(mi.load_dict(desc)))[..., :3]
    write_png(path, image)
    return image
