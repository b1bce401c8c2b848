"""Ground truth from Mitsuba's own path tracer under the same distant lighting.

:func:`path_traced_radiance` builds, for one PRT material index, a Mitsuba scene of the same
world-space meshes (receivers and blockers, flat-shaded) with diffuse BSDFs of the same
per-vertex reflectance, lit by a distant environment — a constant, a lat-long image in Mitsuba's
``envmap`` convention (:func:`sushi_prt.sh.project_latlong` projects the same image; this keeps
the full frequency content, so SH truncation error shows), or :class:`SHSky` coefficients (the
``sh_emitter`` plugin: exactly the band-limited lighting PRT integrates) — and evaluates the
outgoing radiance at surface points with the ``path`` integrator. Vertex normals averaged
across hard edges disagree with the flat geometry there: give meshes split vertices at hard
edges for comparisons. A PRT bake with ``Bounces(n)`` corresponds to ``max_depth = n + 1``
(Mitsuba counts the camera segment).

Rays start just above each point (along its normal, by ``lift`` × the scene extent) and look
back at it, so the path tracer's first hit is the point itself; radiance is averaged over
``spp`` samples and returned with its standard error, so comparisons can be made within the
reference's own noise.

Public names: :func:`path_traced_radiance`, :func:`path_traced_image`,
:class:`ReferenceRadiance`, :class:`SHSky`, :func:`traceable_sky`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..base.mitsuba_scene import camera_rays, mitsuba_mesh, mitsuba_rays
from ..config.scene import Camera, Scene, world_shape
from ..surface.samples import albedo_of, albedo_texture, world_normals

__all__ = [
    "ReferenceRadiance",
    "SHSky",
    "albedo_map_bsdf",
    "image_stop",
    "off_surface_points",
    "path_traced_image",
    "pixel_rays",
    "pixels_image",
    "path_traced_radiance",
    "trace_radiance",
    "traceable_sky",
]


@dataclass(frozen=True, eq=False)
class SHSky:
    """Distant lighting given by SH radiance coefficients ``coeffs (3, n²)``: the path tracer
    sees exactly this band-limited signal (the ``sh_emitter`` plugin); it must be
    non-negative (window it with :func:`sushi_prt.sh.dering` first)."""

    coeffs: np.ndarray


def traceable_sky(signal: np.ndarray) -> tuple[SHSky, float, float]:
    """The SH lighting ``signal (3, n²)`` as a sky the path tracer can sample: unchanged when its
    reconstruction is non-negative, else deringed (the weakest sinc window that keeps it >= 0),
    so that PRT and the reference see the same lighting. Returns the sky, the lowest radiance of
    ``signal`` and the window's cutoff (inf: none)."""
    from ..sh import dering, min_reconstruction

    lowest = float(min(min_reconstruction(signal)))
    windowed, cutoff = dering(signal) if lowest < 0 else (signal, float("inf"))
    return SHSky(windowed), lowest, cutoff


@dataclass(frozen=True)
class ReferenceRadiance:
    """Path-traced outgoing radiance at points: ``mean (P, 3)``, ``stderr (P, 3)``."""

    mean: np.ndarray
    stderr: np.ndarray
    spp: int
    max_depth: int


def path_traced_radiance(
    scene: Scene,
    prt_index: int,
    points: np.ndarray,
    normals: np.ndarray,
    *,
    environment: float | np.ndarray | SHSky = 1.0,
    max_depth: int = 2,
    spp: int = 1024,
    seed: int = 0,
    lift: float = 1e-4,
    batch: int = 1 << 20,
    off_surface: str = "raise",
) -> ReferenceRadiance:
    """Radiance leaving ``points (P, 3)`` along their ``normals (P, 3)`` (world space) in the
    simulation of ``prt_index``, by Mitsuba's ``path`` integrator (module docstring).

    A query ray that does not hit its own point first (a point on a mesh border, or exactly on
    a vertex where the ray can slip between triangles) raises, or with ``off_surface="nan"``
    gives NaN radiance for that point."""
    from ..base.backend import mitsuba

    mi = mitsuba()
    import drjit as dr

    mscene, extent = _reference_scene(mi, scene, prt_index, environment, max_depth)

    points = np.asarray(points, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    off = off_surface_points(mi, mscene, points, normals, lift * extent)
    if len(off) and off_surface != "nan":
        raise ValueError(
            f"{len(off)} query points are not on a front surface seen along their normal "
            f"(first: point {off[0]} at {points[off[0]]}); use points inside faces"
        )
    mean, stderr = trace_radiance(
        mi, dr, mscene, points + normals * (lift * extent), -normals, spp, seed, batch
    )
    mean[off] = np.nan
    stderr[off] = np.nan
    return ReferenceRadiance(mean, stderr, spp, max_depth)


def trace_radiance(
    mi,
    dr,
    mscene,
    origins,
    directions,
    spp: int,
    seed: int,
    batch: int = 1 << 20,
    jitter: float = 0.0,
    progress: Callable[[int, int], None] | None = None,
    stop: Callable[[np.ndarray, np.ndarray, int], bool] | None = None,
):
    """Mean and standard error ``(N, 3)`` of the scene integrator's radiance along rays.

    The ``spp`` samples are traced in batches of at most ``batch`` rays, each with its own
    sampler seed (``seed`` + the samples done before it); ``progress(done, spp)`` is called
    after each batch (it does not change the batches, so results are the same with or without).
    ``stop(mean, stderr, done)`` (``(N, 3)`` so far), when given, is asked after each batch and
    ends the sampling early when it returns True (batches then grow by half the samples done,
    from 4, so it is asked often early and rarely late; ``spp`` is then a cap; the estimates are
    those of the ``done`` samples, and ``progress`` jumps to ``spp``). A rule that looks at
    the noise the samples themselves show biases nothing when it looks at many rays at once
    (the mean over an image's pixels), which is how the report uses it.

    ``jitter`` > 0 moves each sample's origin by up to that much across its ray and tilts it by
    up to 1e-3 rad, so a query aimed exactly at a mesh vertex or edge, or exactly along an axis
    (Embree's coherent mode, which the path integrator uses for its first segment, was seen
    missing such rays), spreads over a tiny disc and cone instead."""
    rng = np.random.default_rng(seed)
    tangent = np.cross(
        directions, np.where(np.abs(directions[:, :1]) > 0.9, [0.0, 1.0, 0.0], [1.0, 0.0, 0.0])
    )
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    bitangent = np.cross(directions, tangent)
    integrator = mscene.integrator()
    count = len(origins)
    total = np.zeros((count, 3))
    square = np.zeros((count, 3))
    per_batch = max(1, batch // max(count, 1))
    done = 0
    sampler = mi.load_dict({"type": "independent"})
    finished = False
    while done < spp and not finished:
        n = min(per_batch, spp - done)
        if stop is not None:  # ask at 4, 6, 9, 13, ... samples: ends at most 1.5x late
            n = min(n, max(4, done // 2))
        # sample-major: neighbouring lanes hold different points, so no 16-ray packet is made
        # of near-identical rays (Embree's coherent traversal was seen missing such packets)
        origin = np.tile(origins, (n, 1))
        direction = np.tile(directions, (n, 1))
        if jitter > 0:
            offset = rng.uniform(-1.0, 1.0, size=(len(origin), 2))
            across = offset[:, :1] * np.tile(tangent, (n, 1))
            across += offset[:, 1:] * np.tile(bitangent, (n, 1))
            origin = origin + jitter * across
            # tilt too: Embree's coherent traversal (Mitsuba's camera-ray path) lets exactly
            # axis-aligned rays slip through a mesh (seen: a ray straight down onto a plane)
            direction = direction + 1e-3 * across
            direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        ray = mitsuba_rays(mi, origin, direction)
        sampler.seed(seed + done, count * n)
        value, _, _ = integrator.sample(mscene, sampler, ray)
        dr.eval(value)
        rgb = np.stack([np.asarray(value[c]) for c in range(3)], axis=1).reshape(n, count, 3)
        total += rgb.sum(axis=0)
        square += (rgb.astype(np.float64) ** 2).sum(axis=0)
        done += n
        if stop is not None:
            finished = bool(stop(*_moments(total, square, done), done))
        if progress is not None:
            progress(spp if finished else done, spp)
    return _moments(total, square, done)


def _moments(total: np.ndarray, square: np.ndarray, count: int):
    """Mean and standard error of the mean from sums of ``count`` samples and their squares."""
    mean = total / count
    variance = np.maximum(square / count - mean**2, 0.0)
    return mean, np.sqrt(variance / count)


def off_surface_points(mi, mscene, points, normals, lift: float) -> np.ndarray:
    """Indices of query points whose ray does not hit the scene right at the point."""
    ray = mitsuba_rays(mi, points + normals * lift, -normals)
    t = np.asarray(mscene.ray_intersect_preliminary(ray).t)
    return np.flatnonzero(~(t < 3.0 * lift))


def _reference_scene(
    mi, scene: Scene, prt_index: int, environment, max_depth: int, smooth: bool = False
):
    """The Mitsuba scene of ``prt_index``'s members with diffuse BSDFs of their per-vertex
    albedo, under ``environment`` (a constant, a lat-long image, or :class:`SHSky`
    coefficients); flat-shaded, or with ``smooth`` PRT's own vertex normals as shading normals.
    Returns it and the largest mesh extent."""
    receivers, blockers = scene.members(prt_index)
    scene_dict: dict = {"type": "scene", "integrator": {"type": "path", "max_depth": max_depth}}
    extent = 0.0
    for k, obj in enumerate(receivers + blockers):
        shape = world_shape(obj)
        extent = max(extent, float(np.ptp(shape.vertices, axis=0).max()))
        material = obj.shader.material(prt_index)
        normals = world_normals(obj) if smooth else None
        if material.diffuse_coef.kind == "texture":  # the same albedo map, through the UVs
            bsdf = albedo_map_bsdf(mi, albedo_texture(obj, material))
            mesh = mitsuba_mesh(
                mi,
                obj.name,
                shape.vertices,
                shape.faces,
                normals=normals,
                texcoords=obj.mesh.uvs * [1.0, -1.0] + [0.0, 1.0],
                bsdf=bsdf,
            )
        else:
            reflectance = {"type": "mesh_attribute", "name": "vertex_albedo"}
            bsdf = mi.load_dict({"type": "diffuse", "reflectance": reflectance})
            mesh = mitsuba_mesh(
                mi, obj.name, shape.vertices, shape.faces, normals=normals, bsdf=bsdf
            )
            albedo = np.ascontiguousarray(albedo_of(obj, material), np.float32)
            mesh.add_attribute("vertex_albedo", 3, mi.Float(albedo.ravel()))
        scene_dict[f"shape{k}"] = mesh
    if isinstance(environment, SHSky):
        from mitsuba_plugins.sh_emitter import sh_emitter_dict

        scene_dict["sky"] = sh_emitter_dict(environment.coeffs, negative="error")
    elif np.isscalar(environment):
        radiance = {"type": "rgb", "value": float(environment)}
        scene_dict["sky"] = {"type": "constant", "radiance": radiance}
    else:
        image = np.ascontiguousarray(environment, dtype=np.float32)
        scene_dict["sky"] = {"type": "envmap", "bitmap": mi.Bitmap(image)}
    return mi.load_dict(scene_dict), extent


def path_traced_image(
    scene: Scene,
    prt_index: int,
    camera: Camera,
    *,
    environment: float | np.ndarray | SHSky = 1.0,
    max_depth: int = 2,
    spp: int = 256,
    seed: int = 0,
    smooth: bool = False,
    progress: Callable[[int, int], None] | None = None,
    stop: Callable[[np.ndarray, np.ndarray, int, list[int]], bool] | None = None,
    pixels: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Path-traced radiance through the centre of every pixel of ``camera``: ``(H, W, 3)`` mean
    and standard error. The rays are those of :func:`sushi_prt.validate.pixels.render_pixels`
    (the same Mitsuba sensor at pixel centres, no pixel filter), so the images line up pixel for
    pixel. ``smooth`` shades with PRT's interpolated vertex normals (as per-pixel PRT does)
    instead of the flat faces. ``progress(done_spp, spp)`` as in :func:`trace_radiance`;
    ``stop(mean, stderr, done, channels)`` as there with ``(H, W, 3)`` images and
    ``channels = [0, 1, 2]`` (the signature of :func:`~sushi_prt.validate.volpath.volpath_image`'s,
    whose passes may give one channel each); ``pixels`` ``(H, W)`` bool traces only those
    pixels (the others 0)."""
    from ..base.backend import mitsuba

    mi = mitsuba()
    import drjit as dr

    mscene, _ = _reference_scene(mi, scene, prt_index, environment, max_depth, smooth)
    origins, directions, chosen = pixel_rays(mi, camera, pixels)
    shape = (camera.resolution[1], camera.resolution[0])
    asked = None if stop is None else image_stop(stop, shape, [0, 1, 2], chosen)
    mean, stderr = trace_radiance(
        mi, dr, mscene, origins, directions, spp, seed, progress=progress, stop=asked
    )
    return pixels_image(mean, chosen, shape), pixels_image(stderr, chosen, shape)


def image_stop(stop, shape: tuple[int, int], channels: list[int], pixels=None):
    """:func:`trace_radiance`'s ``stop(mean (N, 3), stderr, done)`` from an image rule
    ``stop(mean (H, W, 3), stderr, done, channels)`` (``shape`` = (H, W)); with ``pixels``
    (flat indices of the N traced pixels) the others are 0 in the images it is given."""

    def asked(mean, stderr, done):
        images = pixels_image(mean, pixels, shape), pixels_image(stderr, pixels, shape)
        return stop(*images, done, channels)

    return asked


def pixel_rays(mi, camera: Camera, pixels=None):
    """The camera's pixel-centre rays (scene space), only those of ``pixels`` ``(H, W)`` bool
    when given; returns origins, directions ``(N, 3)`` and their flat pixel indices (None:
    all)."""
    origins, directions = camera_rays(mi, camera)
    if pixels is None:
        return origins, directions, None
    width, height = camera.resolution
    pixels = np.asarray(pixels, dtype=bool)
    if pixels.shape != (height, width):
        raise ValueError(f"pixels must be (H, W) = {(height, width)} bool, got {pixels.shape}")
    chosen = np.flatnonzero(pixels)
    return origins[chosen], directions[chosen], chosen


def pixels_image(values: np.ndarray, chosen, shape: tuple[int, int]) -> np.ndarray:
    """``(H, W, 3)`` of per-ray ``values (N, 3)`` at the flat pixel indices ``chosen`` (None:
    every pixel), 0 elsewhere."""
    height, width = shape
    if chosen is None:
        return values.reshape(height, width, 3)
    image = np.zeros((height * width, 3))
    image[chosen] = values
    return image.reshape(height, width, 3)


def albedo_map_bsdf(mi, texture):
    """A diffuse BSDF whose reflectance is ``texture`` (an albedo map, linear) read through the
    mesh's UVs, with edge texels clamped as the bake samples albedo maps
    (:func:`sushi_prt.surface.textures.sample_bilinear`; Mitsuba's default wrap is repeat)."""
    bitmap = {
        "type": "bitmap",
        "bitmap": mi.Bitmap(np.ascontiguousarray(texture.image[..., :3])),
        "raw": True,
        "wrap_mode": "clamp",
    }
    return mi.load_dict({"type": "diffuse", "reflectance": bitmap})
