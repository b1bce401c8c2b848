"""Per-pixel PRT: transfer computed at the primary hit of every camera pixel, shaded with L·T.

For one PRT material index, the camera's primary rays (Mitsuba's own ``perspective`` sensor, so
the image is pixel-aligned with a Mitsuba render of the same camera) are intersected with the
simulation's shapes; each hit on a receiver becomes a surface sample (position, interpolated
vertex normal, interpolated albedo, ray lift) and is simulated exactly like a receiver's vertex
— direct pass and bounces, with the simulation's settings (:func:`sushi_prt.baking.passes.simulate`,
``extra`` samples). As for a receiver whose ρ is applied at run time, the pixel's transfer is
that of the light arriving there and the pixel's RGB albedo (the albedo map at the hit's UV,
else the vertices' albedo interpolated) multiplies L·T: exact per channel for RGB transfer, and
the D3DX run-time-albedo model for mono transfer. The result separates the transfer's own error
from interpolation error: render per-vertex or per-texel results through the same camera to see
the latter.

Rays of any kind (camera rays, the mirror rays of :mod:`sushi_prt.validate.baked`) meet the
members of one index through one function, :func:`trace_members`.

Public names: :class:`PixelImage`, :class:`PrimaryHits`, :func:`camera_rays`,
:func:`mitsuba_rays`, :func:`trace_members`, :func:`primary_hits`, :func:`pixel_samples`,
:func:`render_pixels`, :func:`sensor_dict`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..baking.passes import simulate
from ..baking.plan import plan_simulation
from ..base.mitsuba_scene import camera_rays, mitsuba_rays, mitsuba_scene
from ..config.scene import Camera, Scene, world_shape
from ..sh.transfer import exit_radiance
from ..surface.samples import SurfaceSamples, albedo_of, vertex_samples

__all__ = [
    "PixelImage",
    "PrimaryHits",
    "pixel_samples",
    "primary_hits",
    "render_pixels",
    "trace_members",
]


@dataclass(frozen=True, eq=False)
class PixelImage:
    """``radiance (H, W, 3)`` linear RGB, ``valid (H, W)``: the pixel sees a receiver;
    ``object_index (H, W)``: index into the scene's objects of the hit (-1: none)."""

    radiance: np.ndarray
    valid: np.ndarray
    object_index: np.ndarray


@dataclass(frozen=True, eq=False)
class PrimaryHits:
    """What each of N rays hits first among a PRT index's members (receivers, then blockers):
    ``member (N,)`` (-1: nothing), ``prim (N,)`` the face, ``barycentric (N, 3)`` the weights
    of its three vertices in the order the object's mesh lists them (``mesh.faces[prim]``, also
    where a mirroring transform reverses the traced winding). For :func:`primary_hits` the rays
    are the pixel centres' (N = H·W, row-major)."""

    member: np.ndarray
    prim: np.ndarray
    barycentric: np.ndarray


def trace_members(
    scene: Scene, prt_index: int, origins: np.ndarray, directions: np.ndarray
) -> PrimaryHits:
    """First hits of the rays ``origins, directions (N, 3)`` (world space; directions need not
    be unit) on the members of ``prt_index`` (receivers, then blockers, flat triangles)."""
    from ..base.backend import mitsuba

    mi = mitsuba()
    receivers, blockers = scene.members(prt_index)
    members = receivers + blockers
    shapes = tuple(world_shape(obj) for obj in members)
    mscene = mitsuba_scene(shapes)
    hit = mscene.ray_intersect_preliminary(mitsuba_rays(mi, origins, directions))
    order = np.array([int(s.id().removeprefix("shape")) for s in mscene.shapes()])
    valid = np.asarray(hit.is_valid(), dtype=bool)
    member = np.where(valid, order[np.where(valid, np.asarray(hit.shape_index), 0)], -1)
    b1, b2 = np.asarray(hit.prim_uv.x), np.asarray(hit.prim_uv.y)
    barycentric = np.stack([1.0 - b1 - b2, b1, b2], 1)
    for k, (obj, shape) in enumerate(zip(members, shapes, strict=True)):
        if not np.array_equal(shape.faces, obj.mesh.faces):  # world_shape reversed the winding
            flipped = member == k
            barycentric[flipped] = barycentric[flipped, ::-1]
    return PrimaryHits(member, np.asarray(hit.prim_index), barycentric)


def primary_hits(scene: Scene, prt_index: int, camera: Camera) -> PrimaryHits:
    """First hits of the pixel-centre rays of ``camera`` on the members of ``prt_index``."""
    from ..base.backend import mitsuba

    return trace_members(scene, prt_index, *camera_rays(mitsuba(), camera))


def pixel_samples(scene: Scene, prt_index: int, camera: Camera) -> tuple[SurfaceSamples, dict]:
    """Surface samples at the primary hits of pixel centres on receivers of ``prt_index``.

    Returns the samples (ids = y·W + x) and ``{"valid": (H, W), "object_index": (H, W)}``.
    """
    receivers, blockers = scene.members(prt_index)
    members = receivers + blockers
    width, height = camera.resolution
    hits = primary_hits(scene, prt_index, camera)
    member, prim, bary = hits.member, hits.prim, hits.barycentric
    valid = (member >= 0) & (member < len(receivers))

    rows = np.flatnonzero(valid)
    positions = np.zeros((len(rows), 3))
    normals = np.zeros((len(rows), 3))
    albedo = np.zeros((len(rows), 3))
    offsets = np.zeros(len(rows))
    for k, obj in enumerate(receivers):
        mine = member[rows] == k
        if not mine.any():
            continue
        at = rows[mine]
        vs = vertex_samples(obj, obj.shader.receiver(prt_index))
        corners = obj.mesh.faces[prim[at]]  # (n, 3) vertex indices
        w = bary[at][:, :, None]
        positions[mine] = (vs.positions[corners] * w).sum(axis=1)
        mixed = (vs.normals[corners] * w).sum(axis=1)
        normals[mine] = mixed / np.maximum(np.linalg.norm(mixed, axis=1, keepdims=True), 1e-300)
        material = obj.shader.receiver(prt_index)
        if material.diffuse_coef.kind == "texture":  # the albedo map at the hit's UV
            uvs = (obj.mesh.uvs[corners] * w).sum(axis=1)
            albedo[mine] = albedo_of(obj, material, at_uvs=uvs)
        else:
            albedo[mine] = (np.asarray(vs.albedo)[corners] * w).sum(axis=1)
        offsets[mine] = (vs.offsets[corners] * w[:, :, 0]).sum(axis=1)
    object_names = list(scene.objects)
    object_index = np.full(height * width, -1)
    object_index[valid] = [object_names.index(members[m].name) for m in member[valid]]
    samples = SurfaceSamples("pixel", positions, normals, albedo, offsets, rows.astype(np.uint32))
    return samples, {
        "valid": valid.reshape(height, width),
        "object_index": object_index.reshape(height, width),
    }


def render_pixels(
    scene: Scene,
    prt_index: int,
    lighting: np.ndarray,
    camera: Camera | None = None,
    rays: int | None = None,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> PixelImage:
    """The per-pixel PRT image of ``prt_index`` under ``lighting (3, m²)`` SH radiance:
    ρ_rgb (L·T) with T the transfer of the light arriving at the pixel's hit (module docstring).

    Uses the simulation's settings (largest SH order and bounces of its receivers; RGB when one
    is Spectral(1)); ``rays`` per pixel (default: the largest receiver's).
    ``progress(done, total)`` is called after each simulation unit, in traced points (the
    pixels' and the members' own, × bounces), ending at ``(total, total)``.
    """
    camera = camera or scene.camera or Camera()
    samples, maps = pixel_samples(scene, prt_index, camera)
    plan = plan_simulation(scene, prt_index, seed=seed, extra={"pixels": samples}, extra_rays=rays)
    passes, _ = simulate(plan, progress=_counter(plan, progress))
    transfer = sum(passes["pixels"])
    width, height = camera.resolution
    image = np.zeros((height * width, 3))
    image[samples.ids] = exit_radiance(transfer, lighting) * samples.albedo  # ρ left out so far
    return PixelImage(image.reshape(height, width, 3), maps["valid"], maps["object_index"])


def _counter(plan, progress: Callable[[int, int], None] | None):
    """``simulate``'s per-unit callback (points just finished) as ``progress(done, total)``
    over every unit of ``plan`` × its bounces; None without ``progress``."""
    if progress is None:
        return None
    sample_plans = [sp for m in plan.members for sp in m.sets.values()]
    sample_plans += list(plan.extra.values())
    total = plan.bounces * sum(len(u.point_ids) for sp in sample_plans for u in sp.units)
    done = 0

    def advance(points: int) -> None:
        nonlocal done
        done = min(done + points, total)
        progress(done, total)

    return advance
