"""Ground truth for dipole subsurface scattering from Mitsuba's volumetric path tracer.

Mitsuba 3 has no dipole plugin, so the reference for a translucent object is the physical setup
the dipole approximates: the object's closed mesh with a smooth ``dielectric`` boundary
(``int_ior`` = η, ``ext_ior`` = 1) enclosing a ``homogeneous`` medium with an isotropic phase
function, scattering σs = σs' (the reduced coefficient used as the real one: isotropic
scattering with σs' has the same diffusion limit), albedo α' = σs' / σt' and extinction
σt' = σs' + σa, rendered with the ``volpath`` integrator. The other members of the PRT index
stay diffuse with their per-vertex (or texture) albedo, as in :mod:`sushi_prt.validate.reference`,
under the same distant environment (a constant, a lat-long image, or
:class:`~sushi_prt.validate.reference.SHSky`).

Units. :class:`~sushi_prt.base.materials.DipoleMaterial` coefficients are per mm; the medium gets
σt' · ``mm_per_unit`` per scene unit. Mitsuba reads an RGB ``sigma_t`` as a reflectance and
rejects values above 1 at load, so the medium is given ``sigma_t`` normalised to a maximum of 1
and that maximum as its (non-differentiable) ``scale``.

Working coordinates. Mitsuba offsets every ray it spawns from a surface by
(1 + max|p|) · 1.8e-4 scene units: an absolute floor that, in a scene in metres, is 0.18 mm, a
good part of a mean free path (skin1's blue: 0.67 mm), and made a 20 cm slab in metres come
out 2.5–8 % darker than the same slab in millimetres. So the Mitsuba scene is built in
micrometres, centred on the members' bounding box (x ↦ (x − centre) · mm_per_unit · 1000),
where the offset is relative to the distance from the centre only; the distant lights do not
change under that map, and query and camera rays are mapped the same way.

Interior medium. The medium is the ``interior`` of a ``mi.Mesh`` built in Python (its
``Properties`` take ``"bsdf"`` and ``"interior"`` like a shape in ``load_dict``), so the mesh
must be closed with outward-facing triangles (checked: positive signed volume) and cameras and
query rays must start outside every translucent object (they start in vacuum).

Sampling choices, measured with the furnace test (``tests/test_volpath.py``: a closed
non-absorbing object under L ≡ 1 sends out exactly 1 everywhere) and the slabs of
``benchmarks/sss_reference.py --variants``:

- Russian roulette is off by default (``rr_depth=None``). Mitsuba's survival probability is
  min(max(throughput) η², 0.95): in a medium of albedo above 0.95 every event past ``rr_depth``
  multiplies the weight by up to 1/0.95, so long diffusive paths carry huge weights with tiny
  probability and a finite sample underestimates: a non-absorbing 20 × 6 × 20 mm box
  (σs' = 4 mm⁻¹, η = 1.5) gave 0.71 ± 0.02 instead of 1 with Mitsuba's default
  ``rr_depth = 5``, a thick marble slab 0.66 instead of 0.80. Without it a path ends only when
  it leaves the scene or reaches ``max_depth``: a scene closed around its camera needs a finite
  ``max_depth``, and absorbing paths cost as much as non-absorbing ones. A path cut off by
  ``max_depth`` after k medium events carries at most α'^k of its light.
- Channels are traced separately (``split_channels=True``): three passes, each with a grey
  medium of one channel's coefficients, channel c of the result taken from pass c (three times
  the work; one pass where every medium is grey). In one RGB pass ``volpath`` samples
  distances in one channel and weights by all (spectral MIS), and over hundreds of events of
  different σt the weights become heavy-tailed: the box above with σs' = (2, 3, 5) mm⁻¹ gave
  0.75 ± 0.03 instead of 1 at 65536 samples, a marble slab's red 0.73 ± 0.02 instead of
  0.84 ± 0.006, and skin1's red had 7× the standard error. Split, a non-absorbing medium gives
  exactly 1 on every sample.
- ``sample_emitters`` is off in the media: a shadow ray from inside a dielectric boundary never
  reaches a light (the boundary is delta-refractive), so it only costs time.

``max_depth`` counts every interaction (surface and medium) and the camera segment, as in
Mitsuba; -1 is unbounded. Without Russian roulette a finite depth is the estimator's only
bias, and :func:`truncation_deficit` bounds it from a measurement: the same scene as a furnace
(every albedo 1, a constant sky of 1: radiance exactly 1) cut one interaction earlier sends
1 − D, D the share of throughput still alive past the cut, and the real image misses at most
L_max · D of light (:func:`environment_max`: the environment's largest radiance). In a
large object of high albedo the bound is loose (the furnace does not absorb, the marble
loses 0.1–0.2 % per event), but it is a guarantee; ``benchmarks/report_reference.py`` shows
both the bound and the light actually cut against an unbounded render.

Comparison with the dipole. For a flat semi-infinite slab under a uniform sky of radiance L the
dipole predicts, along the normal, L_o = F_t(η, 1) (1 − F_dr,ext) R_d,total L
(:func:`dipole_slab_radiance`, with 1 − F_dr,ext = 2 ∫_0^1 F_t(η, μ) μ dμ from
:func:`sushi_prt.sh.transfer.diffuse_transmittance`); the smooth boundary adds its mirror reflection
(1 − F_t(η, 1)) L, which the dipole does not model, and the volumetric path tracer includes
single scattering, which the dipole's diffusion profile does not separate out.
``benchmarks/sss_reference.py`` tabulates the two for :data:`~sushi_prt.base.materials.MATERIALS`.

Public names: :func:`volpath_radiance`, :func:`volpath_image`, :func:`truncation_deficit`,
:func:`environment_max`, :func:`dipole_slab_radiance`.

References: H. W. Jensen, S. R. Marschner, M. Levoy, P. Hanrahan, "A Practical Model for
Subsurface Light Transport", SIGGRAPH 2001; Mitsuba 3 plugin documentation (``volpath``,
``homogeneous``, ``dielectric``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from ..base.materials import DipoleMaterial, fresnel_transmittance
from ..base.mesh import signed_volume
from ..base.mitsuba_scene import mitsuba_mesh
from ..config.scene import Camera, Scene, SceneObject, world_shape
from ..sh.transfer import diffuse_transmittance
from ..surface.samples import albedo_of, albedo_texture
from .reference import (
    ReferenceRadiance,
    SHSky,
    albedo_map_bsdf,
    image_stop,
    off_surface_points,
    pixel_rays,
    pixels_image,
    trace_radiance,
)

__all__ = [
    "dipole_slab_radiance",
    "environment_max",
    "truncation_deficit",
    "volpath_image",
    "volpath_radiance",
]

log = logging.getLogger(__name__)

_BATCH = 1 << 20  # rays per integrator call (spp × points), bounds device memory
_WORK_MM = 1e-3  # the Mitsuba scenes' length unit (mm): micrometres (module docstring)
_NEVER = 2**31 - 1  # an rr_depth no path reaches: no Russian roulette


def volpath_radiance(
    scene: Scene,
    prt_index: int,
    points: np.ndarray,
    normals: np.ndarray,
    *,
    subsurface: Mapping[str, DipoleMaterial],
    mm_per_unit: float | None = None,
    environment: float | np.ndarray | SHSky = 1.0,
    spp: int = 1024,
    seed: int = 0,
    max_depth: int = -1,
    rr_depth: int | None = None,
    split_channels: bool = True,
    lift: float = 1e-4,
    batch: int = _BATCH,
    off_surface: str = "raise",
) -> ReferenceRadiance:
    """Radiance leaving ``points (P, 3)`` along their ``normals (P, 3)`` (world space, scene
    units) in the simulation of ``prt_index``, by Mitsuba's ``volpath`` integrator with the
    members named in ``subsurface`` translucent (module docstring).

    ===================  ====================================================================
    Argument             Meaning
    ===================  ====================================================================
    ``subsurface``       object name → :class:`~sushi_prt.base.materials.DipoleMaterial` (per mm);
                         each must be a member (receiver or blocker) of ``prt_index``
    ``mm_per_unit``      millimetres per scene unit, > 0 (default: the scene's)
    ``environment``      constant radiance, lat-long image (H, W, 3) or
                         :class:`~sushi_prt.validate.reference.SHSky`
    ``spp``              samples per point, >= 1
    ``max_depth``        Mitsuba's path depth (all interactions + camera segment), -1: none
    ``rr_depth``         depth where Russian roulette starts; None: never (module docstring)
    ``split_channels``   trace R, G, B as three grey passes (module docstring)
    ``lift``             rays start ``lift`` × the largest mesh extent above each point
    ``batch``            rays per integrator call
    ``off_surface``      "raise", or "nan" for points whose ray does not hit them first
    ===================  ====================================================================

    Returns mean and standard error ``(P, 3)`` over the ``spp`` samples."""
    from ..base.backend import mitsuba

    mi = mitsuba()
    import drjit as dr

    points = np.asarray(points, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or normals.shape != points.shape:
        raise ValueError(
            f"volpath_radiance: points and normals must both be (P, 3), got {points.shape} "
            f"and {normals.shape}"
        )
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(normals))):
        raise ValueError("volpath_radiance: points and normals must be finite")
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    if np.any(length == 0):
        raise ValueError("volpath_radiance: normals must be non-zero")
    normals = normals / length
    if not (np.isfinite(lift) and lift > 0):
        raise ValueError(f"volpath_radiance: lift must be finite and > 0, got {lift}")
    if off_surface not in ("raise", "nan"):
        raise ValueError(
            f"volpath_radiance: off_surface must be 'raise' or 'nan', got {off_surface!r}"
        )
    build = _volpath_scenes(
        mi,
        scene,
        prt_index,
        subsurface,
        mm_per_unit,
        environment,
        spp,
        max_depth,
        rr_depth,
        split_channels,
    )
    work = build.to_work(points)
    lifted = lift * build.extent  # working units
    off = off_surface_points(mi, build.passes[0][0], work, normals, lifted)
    if len(off) and off_surface == "raise":
        raise ValueError(
            f"{len(off)} query points are not on a front surface seen along their normal "
            f"(first: point {off[0]} at {points[off[0]]}); use points inside faces"
        )
    origins = work + normals * lifted
    mean, stderr = _trace_passes(mi, dr, build.passes, origins, -normals, spp, seed, batch)
    mean[off] = np.nan
    stderr[off] = np.nan
    return ReferenceRadiance(mean, stderr, spp, max_depth)


def volpath_image(
    scene: Scene,
    prt_index: int,
    camera: Camera,
    *,
    subsurface: Mapping[str, DipoleMaterial],
    mm_per_unit: float | None = None,
    environment: float | np.ndarray | SHSky = 1.0,
    spp: int = 256,
    seed: int = 0,
    max_depth: int = -1,
    rr_depth: int | None = None,
    split_channels: bool = True,
    batch: int = _BATCH,
    progress: Callable[[int, int], None] | None = None,
    stop: Callable[[np.ndarray, np.ndarray, int, list[int]], bool] | None = None,
    pixels: np.ndarray | None = None,
    black_blockers: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Volumetric path-traced radiance through the centre of every pixel of ``camera``:
    ``(H, W, 3)`` mean and standard error. The rays are those of
    :func:`sushi_prt.base.mitsuba_scene.camera_rays` (Mitsuba's sensor at pixel centres, no pixel
    filter), so the image lines up with per-pixel PRT and
    :func:`sushi_prt.validate.reference.path_traced_image`.
    The camera must be outside every translucent object. Arguments as in
    :func:`volpath_radiance`; members are flat-shaded. ``progress(done, total)`` is called after
    each batch of samples, in samples of all passes (``total`` = passes × ``spp``: three with
    ``split_channels``); it does not change the batches or seeds. ``stop(mean, stderr, done,
    channels)``, when given, is asked after each batch of each pass with the ``(H, W, 3)``
    estimates so far and the output channels that pass gives (one channel of a split pass, or
    all three), and ends that pass early when it returns True (``spp`` is then a cap, per
    pass: each channel stops on its own noise). ``pixels`` ``(H, W)`` bool, when given, traces
    only those pixels (the others are 0, mean and error): the report traces only the pixels
    its metrics look at. With ``black_blockers`` the index's blockers reflect nothing, they only
    occlude: what a bake of ``Bounces(1)`` sees of them (``max_depth`` counts medium events too,
    so it cannot limit the surface bounces as the path-traced references do)."""
    from ..base.backend import mitsuba

    mi = mitsuba()
    import drjit as dr

    build = _volpath_scenes(
        mi,
        scene,
        prt_index,
        subsurface,
        mm_per_unit,
        environment,
        spp,
        max_depth,
        rr_depth,
        split_channels,
        black_blockers=black_blockers,
    )
    width, height = camera.resolution
    origins, directions, chosen = pixel_rays(mi, camera, pixels)
    mean, stderr = _trace_passes(
        mi,
        dr,
        build.passes,
        build.to_work(origins),
        directions,
        spp,
        seed,
        batch,
        progress,
        stop,
        (height, width),
        chosen,
    )
    return pixels_image(mean, chosen, (height, width)), pixels_image(
        stderr, chosen, (height, width)
    )


def truncation_deficit(
    scene: Scene,
    prt_index: int,
    camera: Camera,
    *,
    subsurface: Mapping[str, DipoleMaterial],
    max_depth: int,
    mm_per_unit: float | None = None,
    spp: int = 4,
    seed: int = 0,
    batch: int = _BATCH,
    progress: Callable[[int, int], None] | None = None,
    pixels: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The light a ``volpath`` image of ``max_depth`` may miss, per pixel of ``camera``, as a
    share of the brightest radiance of its environment: ``(H, W, 3)`` mean and standard error.

    Without Russian roulette the only bias of :func:`volpath_image` is the paths cut at
    ``max_depth``: what they would still have collected, their throughput at the cut times
    the radiance arriving there, which is at most the environment's largest radiance L_max
    (every BSDF and medium conserves energy, so no radiance in the scene exceeds its
    sources'). This renders the same members and boundaries, with the same extinction σt'
    per channel, as a furnace: every albedo (diffuse and single-scattering) 1 and a constant
    environment 1, where the radiance is exactly 1 everywhere and an image cut at depth
    d sends 1 − D, D the share of throughput still alive past d. The paths are sampled as in
    the real scene (distances by σt', Fresnel choices, cosine-weighted bounces) and the real
    scene's weights are the furnace's times albedos ≤ 1, so the real image's truncated
    radiance is ≤ L_max · D per channel. D is measured at ``max_depth − 1``, one interaction
    shorter, so that the paths cut at exactly ``max_depth`` (where the last vertex's emitter
    sample is split by MIS) are counted as missing in full. Returns D (≥ 0 in expectation;
    a finite sample may dip below 0 where nothing is cut); ``pixels`` as in
    :func:`volpath_image` (D = 0 elsewhere)."""
    from ..base.backend import mitsuba

    mi = mitsuba()
    import drjit as dr

    if isinstance(max_depth, bool) or not isinstance(max_depth, (int, np.integer)):
        raise ValueError(f"volpath: max_depth must be an integer, got {max_depth!r}")
    if max_depth < 2:
        raise ValueError(
            f"truncation_deficit: max_depth must be >= 2 (the furnace runs at max_depth - 1), "
            f"got {max_depth}"
        )
    build = _volpath_scenes(
        mi,
        scene,
        prt_index,
        subsurface,
        mm_per_unit,
        1.0,
        spp,
        int(max_depth) - 1,
        None,
        True,
        furnace=True,
    )
    width, height = camera.resolution
    origins, directions, chosen = pixel_rays(mi, camera, pixels)
    mean, stderr = _trace_passes(
        mi, dr, build.passes, build.to_work(origins), directions, spp, seed, batch, progress
    )
    shape = (height, width)
    return pixels_image(1.0 - mean, chosen, shape), pixels_image(stderr, chosen, shape)


def environment_max(environment: float | np.ndarray | SHSky) -> np.ndarray:
    """The largest radiance per channel ``(3,)`` of a distant environment as
    :func:`volpath_image` takes it: a constant, a lat-long image ``(H, W, 3)`` (its largest
    texel; Mitsuba's ``envmap`` interpolates between texels, so never exceeds it) or an
    :class:`~sushi_prt.validate.reference.SHSky` (the maximum of its reconstruction over the
    sphere, :func:`sushi_prt.sh.min_reconstruction` of the negated signal)."""
    if isinstance(environment, SHSky):
        from ..sh import min_reconstruction

        return -np.asarray(min_reconstruction(-np.asarray(environment.coeffs)), dtype=np.float64)
    if np.isscalar(environment):
        return np.full(3, float(environment))
    image = np.asarray(environment, dtype=np.float64)
    return image[..., :3].reshape(-1, 3).max(axis=0)


def dipole_slab_radiance(material: DipoleMaterial, radiance: float = 1.0) -> np.ndarray:
    """The dipole's radiance leaving a flat semi-infinite slab along its normal under a uniform
    sky of ``radiance``: F_t(η, 1) (1 − F_dr,ext) R_d,total L per channel, ``(3,)``.

    The irradiance π L enters with the cosine-weighted transmittance 1 − F_dr,ext, re-emerges
    as radiant exitance R_d,total times that, and leaves along the normal with F_t(η, 1) / π.
    Subsurface light only: a smooth boundary also mirrors (1 − F_t(η, 1)) L."""
    transmitted = diffuse_transmittance(material.eta)
    exit_ = float(fresnel_transmittance(1.0, material.eta))
    return exit_ * transmitted * material.diffuse_reflectance() * float(radiance)


# ---- private helpers ----------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Build:
    """The Mitsuba scenes of one query: ``passes [(mscene, channels)]``, each giving the listed
    output channels (one RGB pass, or three grey-medium passes), in working coordinates
    (module docstring): scene point x ↦ (x − ``centre``) · ``factor``; ``extent`` the largest
    mesh extent in working units."""

    passes: list
    centre: np.ndarray
    factor: float
    extent: float

    def to_work(self, points: np.ndarray) -> np.ndarray:
        return (np.asarray(points, dtype=np.float64) - self.centre) * self.factor


def _volpath_scenes(
    mi,
    scene: Scene,
    prt_index: int,
    subsurface,
    mm_per_unit,
    environment,
    spp,
    max_depth,
    rr_depth,
    split_channels: bool,
    furnace: bool = False,
    black_blockers: bool = False,
) -> _Build:
    """Check the options and build the Mitsuba scenes to trace; with ``furnace`` every albedo
    is 1 and the environment must be the constant 1 (:func:`truncation_deficit`); with
    ``black_blockers`` the index's blockers reflect nothing (they only occlude)."""
    receivers, blockers = scene.members(prt_index)
    members = receivers + blockers
    if not members:
        raise ValueError(f"volpath: PRT index {prt_index} has no members")
    materials = _checked_subsurface(scene, prt_index, members, subsurface)
    scale = scene.mm_per_unit if mm_per_unit is None else mm_per_unit
    if isinstance(scale, bool) or not isinstance(scale, (int, float, np.floating, np.integer)):
        raise ValueError(f"volpath: mm_per_unit must be a number, got {scale!r}")
    scale = float(scale)
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"volpath: mm_per_unit must be finite and > 0, got {scale}")
    if isinstance(spp, bool) or not isinstance(spp, (int, np.integer)) or spp < 1:
        raise ValueError(f"volpath: spp must be an integer >= 1, got {spp!r}")
    if isinstance(max_depth, bool) or not isinstance(max_depth, (int, np.integer)):
        raise ValueError(f"volpath: max_depth must be an integer, got {max_depth!r}")
    if max_depth != -1 and max_depth < 1:
        raise ValueError(f"volpath: max_depth must be -1 (unbounded) or >= 1, got {max_depth}")
    if rr_depth is not None and (
        isinstance(rr_depth, bool) or not isinstance(rr_depth, (int, np.integer)) or rr_depth < 1
    ):
        raise ValueError(
            f"volpath: rr_depth must be None (off) or an integer >= 1, got {rr_depth!r}"
        )
    sky = _environment_dict(mi, environment)
    integrator = {
        "type": "volpath",
        "max_depth": int(max_depth),
        "rr_depth": int(rr_depth) if rr_depth is not None else _NEVER,
    }

    shapes = [world_shape(obj) for obj in members]
    lo = np.min([s.vertices.min(axis=0) for s in shapes], axis=0)
    hi = np.max([s.vertices.max(axis=0) for s in shapes], axis=0)
    centre = 0.5 * (lo + hi)
    factor = scale / _WORK_MM
    work = [(s.vertices - centre) * factor for s in shapes]
    extent = max(float(np.ptp(v, axis=0).max()) for v in work)

    grey = all(np.ptp(m.sigma_s_prime) == 0 and np.ptp(m.sigma_a) == 0 for m in materials.values())
    channels = [None] if grey or not split_channels else [0, 1, 2]
    passes = []
    for channel in channels:
        scene_dict: dict = {"type": "scene", "integrator": integrator, "sky": dict(sky)}
        for k, (obj, shape, vertices) in enumerate(zip(members, shapes, work, strict=True)):
            if obj.name in materials:
                material = materials[obj.name]
                medium = _medium_dict(material, _WORK_MM, channel, furnace)
                mesh = _translucent_mesh(mi, obj.name, vertices, shape.faces, material, medium)
            elif furnace:
                white = mi.load_dict({"type": "diffuse", "reflectance": 1.0})
                mesh = mitsuba_mesh(mi, obj.name, vertices, shape.faces, bsdf=white)
            elif black_blockers and k >= len(receivers):
                black = mi.load_dict({"type": "diffuse", "reflectance": 0.0})
                mesh = mitsuba_mesh(mi, obj.name, vertices, shape.faces, bsdf=black)
            else:
                mesh = _diffuse_mesh(mi, obj, vertices, shape.faces, prt_index)
            scene_dict[f"shape{k}"] = mesh
        passes.append((mi.load_dict(scene_dict), [0, 1, 2] if channel is None else [channel]))
    log.debug(
        "volpath: %d members (%d translucent), %d pass(es), max_depth %d, rr_depth %s",
        len(members),
        len(materials),
        len(passes),
        max_depth,
        rr_depth,
    )
    return _Build(passes, centre, factor, extent)


def _trace_passes(
    mi,
    dr,
    passes,
    origins,
    directions,
    spp,
    seed,
    batch,
    progress=None,
    stop=None,
    shape=None,
    chosen=None,
):
    """Mean and standard error ``(N, 3)`` along the rays, each channel from its pass;
    ``progress(done, len(passes) * spp)`` after each batch of each pass; ``stop`` as in
    :func:`volpath_image` with the rays as the pixels ``chosen`` (flat indices, None: all) of an
    image of ``shape`` (H, W)."""
    mean = np.zeros((len(origins), 3))
    stderr = np.zeros((len(origins), 3))
    total = len(passes) * int(spp)
    for k, (mscene, channels) in enumerate(passes):
        advance = None
        if progress is not None:
            advance = lambda done, _, k=k: progress(k * int(spp) + done, total)  # noqa: E731
        asked = None if stop is None else image_stop(stop, shape, channels, chosen)
        # the same seed in every pass: paths that never enter a medium are identical across
        # the passes, so the diffuse parts of an image have no chroma noise
        m, e = trace_radiance(
            mi,
            dr,
            mscene,
            origins,
            directions,
            int(spp),
            int(seed),
            int(batch),
            progress=advance,
            stop=asked,
        )
        mean[:, channels] = m[:, channels]
        stderr[:, channels] = e[:, channels]
    return mean, stderr


def _checked_subsurface(
    scene: Scene, prt_index: int, members: list[SceneObject], subsurface
) -> dict[str, DipoleMaterial]:
    if not isinstance(subsurface, Mapping):
        raise ValueError(
            "volpath: subsurface must map object names to DipoleMaterial, got "
            f"{type(subsurface).__name__}"
        )
    names = [obj.name for obj in members]
    out = {}
    for name, material in subsurface.items():
        if name not in names:
            where = (
                "is not a member of" if name in scene.objects else "is not an object; members of"
            )
            raise ValueError(
                f"volpath: subsurface object {name!r} {where} PRT index {prt_index} "
                f"(members: {', '.join(names) or 'none'})"
            )
        if not isinstance(material, DipoleMaterial):
            raise ValueError(
                f"volpath: subsurface[{name!r}] must be a DipoleMaterial, got "
                f"{type(material).__name__}"
            )
        shape = world_shape(scene.objects[name])
        volume = signed_volume(shape.vertices, shape.faces)
        if not volume > 0:
            raise ValueError(
                f"volpath: subsurface object {name!r} must be a closed mesh with outward-facing "
                f"triangles (its signed volume is {volume:.4g}); the medium is inside it"
            )
        out[name] = material
    return out


def _medium_dict(
    material: DipoleMaterial, mm_per_unit: float, channel: int | None, furnace: bool = False
) -> dict:
    """``homogeneous`` medium of ``material`` in units of ``mm_per_unit`` mm: RGB, or grey with
    the coefficients of ``channel``; sigma_t normalised to max 1 with the maximum as ``scale``;
    with ``furnace`` the same extinction at albedo 1."""
    sigma_t = material.sigma_t_prime * mm_per_unit  # per unit, (3,)
    albedo = np.ones(3) if furnace else material.alpha_prime
    if channel is not None:
        sigma_t = np.full(3, sigma_t[channel])
        albedo = np.full(3, albedo[channel])
    scale = float(sigma_t.max())
    return {
        "type": "homogeneous",
        "albedo": {"type": "rgb", "value": [float(a) for a in albedo]},
        "sigma_t": {"type": "rgb", "value": [float(s / scale) for s in sigma_t]},
        "scale": scale,
        "sample_emitters": False,
        "phase": {"type": "isotropic"},
    }


def _translucent_mesh(mi, name: str, vertices, faces, material: DipoleMaterial, medium: dict):
    """Flat-shaded ``mi.Mesh`` with a smooth dielectric boundary of ``material.eta`` and
    ``medium`` inside (what :func:`sushi_prt.base.mitsuba_scene.mitsuba_mesh` does, plus the
    medium)."""
    props = mi.Properties()
    props["bsdf"] = mi.load_dict({"type": "dielectric", "int_ior": material.eta, "ext_ior": 1.0})
    props["interior"] = mi.load_dict(medium)
    mesh = mi.Mesh(name, len(vertices), len(faces), props=props)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(np.ascontiguousarray(vertices, np.float32).ravel())
    params["faces"] = mi.UInt32(np.ascontiguousarray(faces, np.uint32).ravel())
    params.update()
    return mesh


def _diffuse_mesh(mi, obj: SceneObject, vertices, faces, prt_index: int):
    """Flat-shaded diffuse ``mi.Mesh`` of ``obj``'s albedo, as :mod:`sushi_prt.validate.reference`
    builds it (per-vertex attribute, or the albedo map through the UVs)."""
    material = obj.shader.material(prt_index)
    if material.diffuse_coef.kind == "texture":
        bsdf = albedo_map_bsdf(mi, albedo_texture(obj, material))
        uvs = obj.mesh.uvs * [1.0, -1.0] + [0.0, 1.0]
        return mitsuba_mesh(mi, obj.name, vertices, faces, texcoords=uvs, bsdf=bsdf)
    reflectance = {"type": "mesh_attribute", "name": "vertex_albedo"}
    bsdf = mi.load_dict({"type": "diffuse", "reflectance": reflectance})
    mesh = mitsuba_mesh(mi, obj.name, vertices, faces, bsdf=bsdf)
    albedo = np.ascontiguousarray(albedo_of(obj, material), np.float32)
    mesh.add_attribute("vertex_albedo", 3, mi.Float(albedo.ravel()))
    return mesh


def _environment_dict(mi, environment) -> dict:
    """The distant light as :mod:`sushi_prt.validate.reference` gives it: ``constant``,
    ``envmap`` of a lat-long image, or the ``sh_emitter`` of :class:`SHSky` coefficients."""
    if isinstance(environment, SHSky):
        from mitsuba_plugins.sh_emitter import sh_emitter_dict

        return sh_emitter_dict(environment.coeffs, negative="error")
    if np.isscalar(environment):
        value = float(environment)
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(
                f"volpath: a constant environment must be finite and >= 0, got {value}"
            )
        return {"type": "constant", "radiance": {"type": "rgb", "value": value}}
    image = np.ascontiguousarray(environment, dtype=np.float32)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise ValueError(f"volpath: a lat-long environment must be (H, W, 3), got {image.shape}")
    return {"type": "envmap", "bitmap": mi.Bitmap(image)}
