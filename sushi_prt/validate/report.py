"""Error reports: PRT against Mitsuba's path tracer under the same distant lighting.

For each PRT material index of a scene (or the ones asked for), with the light group that lights
it projected into SH, :func:`make_report` renders through one camera, pixel for pixel:

- the path-traced reference under exactly the band-limited lighting PRT integrates (the
  ``sh_emitter`` plugin), twice with independent seeds, so the reference's
  own Monte Carlo noise is measured and shown instead of being mistaken for bias. A light group
  whose reconstruction goes negative (SH ringing of a sun) cannot be path traced as it is: the
  report deringes it (:func:`sushi_prt.sh.dering`) for both sides and says so;
- the per-pixel PRT image (transfer at each pixel's primary hit, :mod:`sushi_prt.validate.pixels`);
- the baked per-vertex / per-texel result interpolated at the same hits, so interpolation error
  is visible separately from transfer error;

For an index with ``SSS(1)`` receivers the reference is Mitsuba's volumetric path tracer
(:mod:`sushi_prt.validate.volpath`: a dielectric boundary around a homogeneous medium of the same
coefficients, all interreflections) and the PRT image is the baked transfer (the dipole sums
over a receiver's own samples, so there is no per-pixel simulation of it); PRT shades SSS
pixels with the outgoing Fresnel factor F_t(η, n·ω_o) and adds the boundary's mirror
reflection, F_r(η, n·ω_o) L_in(reflect(ω_o)), which the volumetric reference contains: the
mirror ray is traced against the index's members (:func:`~sushi_prt.validate.baked.boundary_mirror`)
and sees the SH sky, a receiver's baked radiance (an SSS receiver's times its mean F_t), or a
blocker, whose light nothing baked knows (0; the page and the summary's ``mirror_rays`` count
those pixels). The dipole's own error (thin parts, edges, absorbing channels) shows as
measured;

Cost (:class:`ReferenceSettings`). The PRT images come first; then each of the two reference
renders is sampled in growing batches and stopped by its :class:`NoiseRule` once its noise,
as the mean of the two, is at most max(``noise_floor``, ``noise_fraction`` × the PRT image's
error beyond that noise) over the receivers' pixels (``spp`` is the cap); the page and
``summary.json`` give the errors with the reference's noise removed in quadrature as well, so
a reference needs no more samples than it takes to measure that error. Only the pixels that
see a receiver are traced (the others are black in the reference image, as in the PRT ones).
``volpath`` stops at ``sss_max_depth`` interactions (default 4096: in the default scene's
1.5 m marble statue a path that enters wanders thousands of events before it leaves, and the
paths cut at 4096 have lost their light to absorption: under the indoor light the statue's
mean radiance is within 1e-4 (of 0.42, red) of the unbounded render's at 0.46× its CPU time,
``benchmarks/report_reference.py``), and the light it may cut off is
bounded by a furnace render (:func:`~sushi_prt.validate.volpath.truncation_deficit`) and
stated per channel, relative to the reference's mean radiance. Each index's summary has
``reference_sampling``: the samples per pixel each render and channel took, its noise, the
depth and the bound.

and writes ``<out>/report.html`` (side-by-side tonemapped images, false-colour error maps,
metrics, the bake settings, versions and seeds, plots), the images as EXR, and
``<out>/summary.json``. Metrics over the pixels that see a receiver: relative RMSE, mean relative
error, max error, ΔE2000 (colour-science, on display-referred sRGB), per object.

Public names: :func:`make_report`, :func:`image_metrics`, :class:`ReferenceSettings`,
:class:`NoiseRule`.
"""

from __future__ import annotations

import dataclasses
import html
import json
import logging
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..baking.preprocess import BakeResult, bake
from ..baking.store import versions
from ..base.atomic import atomic_write
from ..base.imageio import write_exr, write_png
from ..config.scene import Camera, Scene
from ..runtime.relight import light_group_signals
from ..sss.subsurface import media
from .pixels import PixelImage, primary_hits, render_pixels
from .reference import path_traced_image, traceable_sky
from .volpath import environment_max, truncation_deficit, volpath_image

__all__ = ["NoiseRule", "ReferenceSettings", "StageProgress", "image_metrics", "make_report"]

StageProgress = Callable[[str, int, int], None]
"""``progress(stage, done, total)``: ``stage`` names the work (``"PRT 3 reference (volpath)
1/2"``); within a stage ``done`` rises to ``total`` (its units: samples per pixel, traced
points, steps), and stages follow one another."""

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ReferenceSettings:
    """How the report's references are sampled (module docstring, "Cost").

    ====================  ===================================================================
    Field                 Meaning
    ====================  ===================================================================
    ``noise_floor``       stop a reference once the relative noise of the mean of its two
                          renders (RMS standard error / RMS radiance over the receivers'
                          pixels, per channel pass) is at most this, >= 0 (default 0.05)
    ``noise_fraction``    ... or at most this fraction of the compared image's error beyond
                          the reference noise, >= 0 (default 0.5: the error measured before
                          the noise is removed is then at most √1.25 = 1.12 × the error
                          beyond it; 0: the floor alone)
    ``min_spp``           samples per pixel before the rule may stop, >= 1 (default 4)
    ``sss_max_depth``     ``volpath``'s max_depth for SSS indices, >= 2 or -1 (unbounded);
                          default 4096 (``benchmarks/report_reference.py``)
    ``bound_spp``         samples per pixel of the furnace that bounds the truncated light
                          (:func:`~sushi_prt.validate.volpath.truncation_deficit`), >= 1
    ``traced_pixels``     "receivers": trace only the pixels the metrics use (the others
                          black), or "all"
    ====================  ===================================================================

    ``spp`` (the report's argument) caps each render; ``noise_floor = 0`` with
    ``noise_fraction = 0`` traces exactly ``spp`` (the rule never stops early)."""

    noise_floor: float = 0.05
    noise_fraction: float = 0.5
    min_spp: int = 4
    sss_max_depth: int = 4096
    bound_spp: int = 2
    traced_pixels: str = "receivers"

    def __post_init__(self):
        for name in ("noise_floor", "noise_fraction"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise ValueError(f"ReferenceSettings.{name} must be finite and >= 0, got {value!r}")
        for name in ("min_spp", "bound_spp"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"ReferenceSettings.{name} must be an integer >= 1, got {value!r}")
        depth = self.sss_max_depth
        if isinstance(depth, bool) or not isinstance(depth, int) or not (depth == -1 or depth >= 2):
            raise ValueError(
                f"ReferenceSettings.sss_max_depth must be -1 (unbounded) or >= 2, got {depth!r}"
            )
        if self.traced_pixels not in ("receivers", "all"):
            raise ValueError(
                "ReferenceSettings.traced_pixels must be 'receivers' or 'all', got "
                f"{self.traced_pixels!r}"
            )


class NoiseRule:
    """The report's stopping rule for one render of a reference (a ``stop`` callback of
    :func:`~sushi_prt.validate.volpath.volpath_image` and
    :func:`~sushi_prt.validate.reference.path_traced_image`).

    Over the pixels of ``mask (H, W)`` and the channels of the pass, with s the RMS radiance
    of the render so far: the noise of the mean of ``copies`` such renders is
    n = RMS(standard error) / (s √copies); the error of ``test (H, W, 3)`` (the PRT image, None:
    none) beyond the render's noise is e = √max(RMS(test − render)² / s² − copies · n², 0). It
    stops (returns True) once ``done`` >= ``min_spp`` and n <= max(``floor``, ``fraction`` · e).
    The report removes the reference's noise from its errors in quadrature, so a reference
    whose noise is a fraction of the error it measures is enough; a PRT image that is exact
    needs the floor. ``spp`` (per channel) and ``noise`` (n, per channel) keep the last values
    seen."""

    def __init__(self, mask, test, floor: float, fraction: float, min_spp: int, copies: int = 2):
        self.mask = np.asarray(mask, dtype=bool)
        self.test = None if test is None else np.asarray(test, dtype=np.float64)
        self.floor, self.fraction, self.min_spp, self.copies = floor, fraction, min_spp, copies
        self.spp: dict[int, int] = {}
        self.noise: dict[int, float] = {}

    def __call__(self, mean, stderr, done: int, channels: list[int]) -> bool:
        m = np.asarray(mean)[self.mask][:, channels]
        e = np.asarray(stderr)[self.mask][:, channels]
        scale = float(np.sqrt(np.mean(m**2))) if m.size else 0.0
        noise = float(np.sqrt(np.mean(e**2))) / (scale * np.sqrt(self.copies)) if scale else 0.0
        for c in channels:
            self.spp[c], self.noise[c] = int(done), noise
        if done < self.min_spp:
            return False
        target = self.floor
        if self.test is not None and self.fraction > 0 and scale:
            error2 = float(np.mean((self.test[self.mask][:, channels] - m) ** 2)) / scale**2
            excess = np.sqrt(max(error2 - self.copies * noise**2, 0.0))
            target = max(target, self.fraction * excess)
        return noise <= target

    def record(self) -> dict:
        return {
            "spp": [self.spp.get(c) for c in range(3)],
            "noise": [self.noise.get(c) for c in range(3)],
        }


def image_metrics(test: np.ndarray, ref: np.ndarray, mask: np.ndarray) -> dict:
    """Error of ``test`` against ``ref`` ``(H, W, 3)`` over ``mask (H, W)``."""
    import colour

    a, b = test[mask], ref[mask]
    if len(a) == 0:
        return {"pixels": 0}
    scale = float(np.sqrt(np.mean(b**2))) or 1.0
    err = np.abs(a - b)
    lum_ref = b.mean(axis=1)
    rel = err.mean(axis=1) / np.maximum(lum_ref, 1e-3 * scale)

    def lab(rgb):
        srgb = np.clip(rgb, 0.0, 1.0)
        return colour.XYZ_to_Lab(colour.sRGB_to_XYZ(srgb, apply_cctf_decoding=False))

    delta_e = colour.delta_E(lab(a), lab(b), method="CIE 2000")
    return {
        "pixels": int(len(a)),
        "relative_rmse": float(np.sqrt(np.mean((a - b) ** 2)) / scale),
        "mean_relative_error": float(np.mean(rel)),
        "max_abs_error": float(err.max()),
        "delta_e2000_mean": float(np.mean(delta_e)),
        "delta_e2000_max": float(np.max(delta_e)),
    }


def _tonemap(image: np.ndarray, exposure: float) -> np.ndarray:
    return np.clip(image * exposure, 0.0, 1.0)


def _false_colour(error: np.ndarray, mask: np.ndarray, limit: float) -> np.ndarray:
    import matplotlib

    cmap = matplotlib.colormaps["inferno"]
    value = np.clip(error / max(limit, 1e-12), 0.0, 1.0)
    rgb = cmap(value)[..., :3]
    rgb[~mask] = 0.0
    return rgb.astype(np.float32)


@dataclass(frozen=True, eq=False)
class _Renders:
    """The images of one PRT index through the report's camera, ``(H, W, 3)`` linear RGB."""

    ref_a: np.ndarray  # reference, first seed
    ref_b: np.ndarray  # reference, independent second seed
    prt: PixelImage  # per-pixel PRT (for SSS indices: the baked result as pixels)
    baked: np.ndarray  # baked per-vertex / per-texel result at the same hits
    translucent: dict  # object name -> DipoleMaterial of the index's SSS receivers
    sampling: dict  # how the references were sampled: spp, noise, depth, truncation bound
    mirror_rays: dict  # what the SSS pixels' mirror rays see: source -> pixels (baked.py)

    @property
    def reference(self) -> np.ndarray:
        return 0.5 * (self.ref_a + self.ref_b)


def make_report(
    scene: Scene,
    out: str | os.PathLike,
    *,
    result: BakeResult | None = None,
    camera: Camera | None = None,
    indices: list[int] | None = None,
    spp: int = 512,
    rays: int | None = None,
    seed: int = 0,
    progress: StageProgress | None = None,
    reference: ReferenceSettings | None = None,
    max_pixels: int | None = 64_000,
) -> dict:
    """Render and compare (module docstring); returns the summary written to ``summary.json``.
    ``spp`` caps each reference render; ``reference`` (:class:`ReferenceSettings`, default
    its defaults) says when a render stops earlier, how deep ``volpath`` goes and which
    pixels are traced. A camera of more than ``max_pixels`` pixels (None: no limit) is
    rendered at its resolution divided by the smallest integer that brings it within
    (the default scene's 640 × 400 at 320 × 200); the summary's ``camera`` gives the
    resolution used and the camera's own.

    Per PRT index: render (:func:`_render`), measure (:func:`_metrics`), write the images and
    the histogram (:func:`_write_images`, :func:`_histogram`), then the summary and the page.
    ``progress`` (:data:`StageProgress`) hears each stage: the bake (when ``result`` is None,
    in points), per index the two references (in samples per pixel, after each batch), the
    per-pixel PRT image (in points), the metrics and images (one step); it changes no result."""
    report = _stage_reporter(progress)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    camera = camera or scene.camera or Camera()
    full_resolution = tuple(camera.resolution)
    camera = _within(camera, max_pixels)
    reference = reference or ReferenceSettings()
    result = result or bake(scene, seed=seed, progress=report("bake"))
    groups = {i: g for g in scene.light_groups for i in g.prt_indices}
    indices = indices if indices is not None else [i for i in scene.prt_indices() if i in groups]
    summary: dict = {
        "scene": scene.name,
        "versions": versions(),
        "seed": seed,
        "spp": spp,
        "reference_settings": dataclasses.asdict(reference),
        "camera": {
            "origin": camera.origin,
            "target": camera.target,
            "fov": camera.fov,
            "resolution": camera.resolution,
            "camera_resolution": full_resolution,
        },
        "indices": {},
    }
    sections = []
    for index in indices:
        receivers, _ = scene.members(index)
        materials = [r.shader.receiver(index) for r in receivers]
        order = max(m.sh_order for m in materials)
        bounces = max(m.bounces for m in materials)
        # both sides must see the same lighting: a reconstruction that goes negative cannot be
        # path traced, so it is deringed (the weakest sinc window that keeps it >= 0)
        sky, negative, cutoff = traceable_sky(light_group_signals(groups[index], order))
        renders = _render(
            scene, result, index, sky, bounces, camera, spp, rays, seed, report, reference
        )
        images = report(f"PRT {index} metrics and images")
        if images is not None:
            images(0, 1)
        metrics = _metrics(scene, renders)
        metrics.update(sky_min_radiance=negative, dering_cutoff=cutoff)
        files, limit = _write_images(out, index, renders)
        files["histogram"] = _histogram(out, index, renders)
        summary["indices"][str(index)] = {
            "receivers": [r.name for r in receivers],
            "settings": [m.header_text() for m in materials],
            "subsurface": {
                name: {
                    "sigma_s_prime": m.sigma_s_prime.tolist(),
                    "sigma_a": m.sigma_a.tolist(),
                    "eta": m.eta,
                }
                for name, m in renders.translucent.items()
            },
            "mm_per_unit": scene.mm_per_unit,
            "bounces": bounces,
            "sh_order": order,
            "light_group": groups[index].name,
            "reference_sampling": renders.sampling,
            "mirror_rays": renders.mirror_rays,
            "metrics": metrics,
            "files": files,
        }
        sections.append(_section(index, summary["indices"][str(index)], limit))
        if images is not None:
            images(1, 1)
    text = json.dumps(summary, indent=2, sort_keys=True)
    atomic_write(out / "summary.json", lambda tmp: Path(tmp).write_text(text))
    page = _page(scene.name, summary, sections)
    atomic_write(out / "report.html", lambda tmp: Path(tmp).write_text(page))
    return summary


def _within(camera: Camera, max_pixels: int | None) -> Camera:
    """``camera`` at its resolution divided by the smallest integer k that makes it at most
    ``max_pixels`` pixels (unchanged when it is, or when ``max_pixels`` is None)."""
    if max_pixels is None:
        return camera
    if isinstance(max_pixels, bool) or not isinstance(max_pixels, int) or max_pixels < 1:
        raise ValueError(f"make_report: max_pixels must be an integer >= 1, got {max_pixels!r}")
    width, height = camera.resolution
    k = 1
    while (width // k) * (height // k) > max_pixels:
        k += 1
    if k == 1:
        return camera
    return dataclasses.replace(camera, resolution=(max(width // k, 1), max(height // k, 1)))


def _stage_reporter(progress: StageProgress | None):
    """``report(stage)`` -> a ``(done, total)`` callback that tells ``progress`` about
    ``stage`` (None without ``progress``)."""

    def report(stage: str):
        if progress is None:
            return None
        return lambda done, total: progress(stage, done, total)

    return report


def _render(
    scene, result, index, sky, bounces, camera, spp, rays, seed, report, settings
) -> _Renders:
    """The PRT images of ``index`` under ``sky`` first, then the reference twice (independent
    seeds), each render stopped by its :class:`NoiseRule` against the PRT image (module
    docstring: ``volpath`` and the baked image for SSS, with a finite depth whose missing
    light is bounded by a furnace); ``report`` as :func:`_stage_reporter`'s, ``settings`` a
    :class:`ReferenceSettings`."""
    signal = sky.coeffs
    translucent = media(scene, index)
    hits = primary_hits(scene, index, camera)  # traced once, shared below
    baked, mirror_rays = _baked_image(scene, result, index, signal, camera, hits)
    if translucent:
        prt = _baked_as_pixels(scene, index, camera, hits, baked)
    else:
        prt = render_pixels(
            scene,
            index,
            signal,
            camera,
            rays=rays,
            seed=seed,
            progress=report(f"PRT {index} per-pixel PRT"),
        )
    pixels = prt.valid if settings.traced_pixels == "receivers" else None
    rules = [
        NoiseRule(
            prt.valid,
            prt.radiance,
            settings.noise_floor,
            settings.noise_fraction,
            settings.min_spp,
        )
        for _ in range(2)
    ]
    sampling: dict = {"traced_pixels": settings.traced_pixels, "spp_cap": spp}
    if translucent:
        depth = settings.sss_max_depth
        common = {"environment": sky, "spp": spp, "subsurface": translucent, "pixels": pixels}
        # Bounces(1): blockers only occlude in the bake; volpath's max_depth cannot cut the
        # surface bounces (it counts medium events), so the blockers are made black instead
        common["black_blockers"] = bounces == 1
        common.update(mm_per_unit=scene.mm_per_unit, max_depth=depth)
        stage = f"PRT {index} reference (volpath)"
        ref_a, _ = volpath_image(
            scene,
            index,
            camera,
            seed=seed,
            progress=report(f"{stage} 1/2"),
            stop=rules[0],
            **common,
        )
        ref_b, _ = volpath_image(
            scene,
            index,
            camera,
            seed=seed + 7919,
            progress=report(f"{stage} 2/2"),
            stop=rules[1],
            **common,
        )
        sampling["max_depth"] = depth
        if depth != -1:
            sampling["truncation"] = _truncation(
                scene, index, camera, sky, translucent, depth, settings, seed, prt, report,
                0.5 * (ref_a + ref_b),
            )  # fmt: skip
    else:
        # smooth: the reference shades with the vertex normals per-pixel PRT interpolates
        common = {"environment": sky, "max_depth": bounces + 1, "spp": spp, "smooth": True}
        common["pixels"] = pixels
        stage = f"PRT {index} reference (path)"
        ref_a, _ = path_traced_image(
            scene, index, camera, seed=seed, progress=report(f"{stage} 1/2"), stop=rules[0],
            **common,
        )  # fmt: skip
        ref_b, _ = path_traced_image(
            scene, index, camera, seed=seed + 7919, progress=report(f"{stage} 2/2"),
            stop=rules[1], **common,
        )  # fmt: skip
        sampling["max_depth"] = bounces + 1
    sampling["renders"] = [rule.record() for rule in rules]
    return _Renders(ref_a, ref_b, prt, baked, translucent, sampling, mirror_rays)


def _truncation(
    scene, index, camera, sky, translucent, depth, settings, seed, prt, report, reference
) -> dict:
    """The light ``volpath`` at ``depth`` may miss over the receivers' pixels, from the
    furnace of :func:`~sushi_prt.validate.volpath.truncation_deficit`: per channel, bound =
    L_max · (mean D + 3 standard errors of that mean), also relative to the reference's mean
    radiance there."""
    mask = prt.valid
    deficit, error = truncation_deficit(
        scene,
        index,
        camera,
        subsurface=translucent,
        max_depth=depth,
        mm_per_unit=scene.mm_per_unit,
        spp=settings.bound_spp,
        seed=seed + 15485863,
        progress=report(f"PRT {index} truncation bound (furnace)"),
        pixels=mask,
    )
    count = max(int(mask.sum()), 1)
    mean = deficit[mask].mean(axis=0) if mask.any() else np.zeros(3)
    spread = np.sqrt((error[mask] ** 2).sum(axis=0)) / count
    lmax = environment_max(sky)
    bound = lmax * np.maximum(mean + 3.0 * spread, 0.0)
    signal = reference[mask].mean(axis=0) if mask.any() else np.ones(3)
    return {
        "furnace_spp": settings.bound_spp,
        "deficit_mean": mean.tolist(),
        "deficit_stderr": spread.tolist(),
        "environment_max": lmax.tolist(),
        "bound": bound.tolist(),
        "bound_relative": (bound / np.maximum(signal, 1e-12)).tolist(),
    }


def _metrics(scene: Scene, renders: _Renders) -> dict:
    """Errors of the per-pixel and baked images against the reference, over the pixels that
    see a receiver and per object, with the reference's own noise."""
    prt, reference, translucent = renders.prt, renders.reference, renders.translucent
    mask = prt.valid
    noise = image_metrics(renders.ref_a, renders.ref_b, mask)
    metrics = {
        "reference": "volpath" if translucent else "path",
        "per_pixel": None if translucent else image_metrics(prt.radiance, reference, mask),
        "baked": image_metrics(renders.baked, reference, mask),
        # the difference of two renders has twice the variance of one; the mean of the two
        # has half of one: relative RMSE of the mean = that of the difference / 2
        "reference_noise_relative_rmse": noise.get("relative_rmse", 0.0) / 2.0,
        "per_object": {},
    }
    # the errors with the reference's noise removed in quadrature: what the PRT images miss
    reference_noise = metrics["reference_noise_relative_rmse"]
    for tag in ("per_pixel", "baked"):
        value = (metrics[tag] or {}).get("relative_rmse")
        metrics[f"{tag}_beyond_noise"] = (
            None if value is None else float(np.sqrt(max(value**2 - reference_noise**2, 0.0)))
        )
    names = list(scene.objects)
    for k in np.unique(prt.object_index[mask]):
        sel = mask & (prt.object_index == k)
        metrics["per_object"][names[k]] = {
            "per_pixel": None if translucent else image_metrics(prt.radiance, reference, sel),
            "baked": image_metrics(renders.baked, reference, sel),
        }
    return metrics


def _write_images(out: Path, index: int, renders: _Renders) -> tuple[dict, float]:
    """EXR and tonemapped PNG of each image and false-colour error maps; returns the files
    by tag and the error maps' scale (10 % of the reference's RMS radiance)."""
    reference, mask = renders.reference, renders.prt.valid
    exposure = 1.0 / max(float(np.percentile(reference[mask], 99)) if mask.any() else 1.0, 1e-6)
    limit = 0.1 * float(np.sqrt(np.mean(reference[mask] ** 2))) if mask.any() else 1.0
    images = {"reference": reference, "prt": renders.prt.radiance, "baked": renders.baked}
    files = {}
    for tag, image in images.items():
        write_exr(out / f"prt{index}_{tag}.exr", image.astype(np.float32))
        write_png(out / f"prt{index}_{tag}.png", _tonemap(image, exposure))
        files[tag] = f"prt{index}_{tag}.png"
    for tag in ("prt", "baked"):
        error = np.abs(images[tag] - reference).mean(axis=2)
        write_png(out / f"prt{index}_{tag}_error.png", _false_colour(error, mask, limit))
        files[f"{tag}_error"] = f"prt{index}_{tag}_error.png"
    return files, limit


def _histogram(out: Path, index: int, renders: _Renders) -> str:
    """Histogram of the per-pixel relative errors (matplotlib's object API: no global state,
    no backend switch on the caller's process); returns the PNG's file name."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    reference, mask = renders.reference, renders.prt.valid
    figure = Figure(figsize=(5, 3))
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    for tag, image, other in (
        ("per-pixel PRT", renders.prt.radiance, reference),
        ("baked", renders.baked, reference),
        ("reference noise", renders.ref_a, renders.ref_b),
    ):
        rel = (np.abs(image - other).mean(axis=2) / np.maximum(other.mean(axis=2), 1e-6))[mask]
        axes.hist(np.clip(rel, 0, 0.2), bins=50, histtype="step", label=tag)
    axes.set_xlabel("relative error per pixel (clipped at 0.2)")
    axes.set_ylabel("pixels")
    axes.legend()
    figure.tight_layout()
    name = f"prt{index}_histogram.png"
    atomic_write(out / name, lambda tmp: figure.savefig(tmp, dpi=100, format="png"))
    return name


def _baked_image(scene, result, index, signal, camera, hits) -> tuple[np.ndarray, dict]:
    """The baked per-vertex / per-texel radiance interpolated at each pixel's primary hit
    (``hits``, :func:`~sushi_prt.validate.pixels.primary_hits` of ``camera``;
    :func:`~sushi_prt.validate.baked.baked_at_hits`: with the RGB albedo at the hit where ρ is
    applied at run time, as a pixel shader would), and the counts of what the SSS pixels'
    mirror rays see (:attr:`~sushi_prt.validate.baked.BoundaryMirror.counts`, summed over the
    index's SSS receivers). SSS receivers' pixels get the outgoing Fresnel factor and the
    boundary's mirror reflection of what the mirror ray meets: the SH sky, a baked receiver, or
    nothing known (a blocker: 0) (:func:`~sushi_prt.validate.baked.boundary_mirror`)."""
    from ..base.backend import mitsuba
    from ..base.mesh import mean_edge_length
    from ..base.mitsuba_scene import camera_rays
    from ..config.scene import world_shape
    from ..surface.samples import ORIGIN_EDGE_FRACTION, world_normals
    from .baked import MIRROR_SOURCES, baked_at_hits, boundary_mirror, interpolate_at_hits

    width, height = camera.resolution
    image = np.zeros((height * width, 3))
    counts = dict.fromkeys(MIRROR_SOURCES, 0)
    directions = None
    receivers = scene.members(index)[0]
    for member, obj in enumerate(receivers):
        ts = result.sets[(obj.name, index)]
        values, mine = baked_at_hits(scene, ts, member, signal, hits)
        subsurface = ts.meta["settings"].get("subsurface")
        if subsurface and mine.any():
            if directions is None:
                directions = camera_rays(mitsuba(), camera)[1]
            faces = obj.mesh.faces
            normals, _ = interpolate_at_hits(hits, member, faces, world_normals(obj))
            normals = normals[mine] / np.linalg.norm(normals[mine], axis=1, keepdims=True)
            vertices = world_shape(obj).vertices
            points = interpolate_at_hits(hits, member, faces, vertices)[0][mine]
            lift = ORIGIN_EDGE_FRACTION * mean_edge_length(vertices, faces)
            offsets = interpolate_at_hits(hits, member, faces, lift[:, None])[0][mine, 0]
            mirror = boundary_mirror(
                scene, index, result.sets, signal, points, normals, directions[mine],
                subsurface["eta"], offsets,
            )  # fmt: skip
            values[mine] = mirror.fresnel[:, None] * values[mine] + mirror.radiance
            for name, k in mirror.counts.items():
                counts[name] += k
        image[mine] = values[mine]
    return image.reshape(height, width, 3), counts


def _baked_as_pixels(scene, index, camera, hits, baked) -> PixelImage:
    """The baked image in the shape of a per-pixel result (the receivers' pixels valid)."""
    receivers, _ = scene.members(index)
    width, height = camera.resolution
    valid = (hits.member >= 0) & (hits.member < len(receivers))
    names = list(scene.objects)
    members = receivers + scene.members(index)[1]
    object_index = np.full(len(valid), -1)
    object_index[valid] = [names.index(members[m].name) for m in hits.member[valid]]
    return PixelImage(baked, valid.reshape(height, width), object_index.reshape(height, width))


def _section(index: int, entry: dict, limit: float) -> str:
    m = entry["metrics"]
    window = ""
    if m["sky_min_radiance"] < 0:
        window = (
            f" (deringed with cutoff {m['dering_cutoff']:.3g}, so that both sides see the same "
            "non-negative lighting)"
        )

    def row(name, d):
        if d is None:
            return f"<tr><td>{html.escape(name)}</td><td colspan=5>not available</td></tr>"
        if not d.get("pixels"):
            return f"<tr><td>{html.escape(name)}</td><td colspan=5>no pixels</td></tr>"
        return (
            f"<tr><td>{html.escape(name)}</td><td>{d['relative_rmse']:.4f}</td>"
            f"<td>{d['mean_relative_error']:.4f}</td><td>{d['max_abs_error']:.4f}</td>"
            f"<td>{d['delta_e2000_mean']:.3f}</td><td>{d['delta_e2000_max']:.3f}</td></tr>"
        )

    rows = [row("per-pixel PRT", m["per_pixel"]), row("baked (interpolated)", m["baked"])]
    for name, d in m["per_object"].items():
        rows.append(row(f"{name}: per-pixel", d["per_pixel"]))
        rows.append(row(f"{name}: baked", d["baked"]))
    files = entry["files"]
    images = "".join(
        f'<figure><img src="{files[k]}"><figcaption>{label}</figcaption></figure>'
        for k, label in [
            ("reference", "path tracer (mean of two seeds)"),
            ("prt", "per-pixel PRT"),
            ("baked", "baked, interpolated"),
            ("prt_error", "|PRT − reference|"),
            ("baked_error", "|baked − reference|"),
            ("histogram", "error histogram"),
        ]
    )
    settings = "<br>".join(html.escape(s) for s in entry["settings"])
    return f"""
<h2>PRT material {index} — light group {html.escape(entry["light_group"])}</h2>
<p>Receivers: {html.escape(", ".join(entry["receivers"]))}; SH order {entry["sh_order"]},
{entry["bounces"]} bounce(s). Settings:<br><code>{settings}</code></p>
<p>{_sampling_text(entry["reference_sampling"])}{_mirror_text(entry)}</p>
<p>Reference noise (relative RMSE of the mean of two renders):
{m["reference_noise_relative_rmse"]:.4f}; relative RMSE with it removed in quadrature:
per-pixel PRT {_maybe(m["per_pixel_beyond_noise"])}, baked {_maybe(m["baked_beyond_noise"])}.
Lowest radiance of the SH sky: {m["sky_min_radiance"]:.4f}
{window}.
Error maps scale: black 0, white ≥ {limit:.4g}.</p>
<div class="row">{images}</div>
<table><tr><th></th><th>relative RMSE</th><th>mean relative error</th><th>max |error|</th>
<th>ΔE2000 mean</th><th>ΔE2000 max</th></tr>{"".join(rows)}</table>
"""


def _mirror_text(entry: dict) -> str:
    """One HTML sentence for an index with SSS receivers: what their pixels' mirror rays see,
    and the share whose reflected light PRT does not know (blockers, unbaked receivers: 0)."""
    counts = entry.get("mirror_rays") or {}
    total = sum(counts.values())
    if not entry.get("subsurface") or not total:
        return ""
    unknown = counts.get("blockers", 0) + counts.get("unbaked", 0)
    return (
        f" Mirror rays of the SSS pixels: {counts['sky']} see the sky, {counts['receivers']} a "
        f"baked receiver, {counts['blockers']} a blocker, {counts['unbaked']} a receiver with "
        f"no set; the mirror term of {unknown} ({100.0 * unknown / total:.1f} %) is unknown "
        "and left out (0)."
    )


def _maybe(value) -> str:
    return "n/a" if value is None else f"{value:.4f}"


def _rule_text(summary: dict) -> str:
    r = summary["reference_settings"]
    return (
        f"(noise of the mean ≤ max({r['noise_floor']:g}, {r['noise_fraction']:g} × the error "
        f"beyond it), from {r['min_spp']} spp"
    ) + ")"


def _sampling_text(sampling: dict) -> str:
    """One HTML sentence: the references' samples per pixel (per channel, both renders), depth
    and truncation bound."""
    spp = " and ".join(
        "/".join("–" if n is None else str(n) for n in render["spp"])
        for render in sampling["renders"]
    )
    depth = "unbounded" if sampling["max_depth"] == -1 else str(sampling["max_depth"])
    text = (
        f"Reference samples per pixel (R/G/B, first and second render): {spp} (cap "
        f"{sampling['spp_cap']}); max_depth {depth}; traced pixels: "
        f"{html.escape(sampling['traced_pixels'])}."
    )
    truncation = sampling.get("truncation")
    if truncation:
        bound = ", ".join(f"{b:.3g}" for b in truncation["bound_relative"])
        text += (
            f" Light cut off at max_depth ≤ {bound} (R, G, B) of the reference's mean radiance "
            f"(furnace bound, {truncation['furnace_spp']} spp, 3σ)."
        )
    return text


def _page(name: str, summary: dict, sections: list[str]) -> str:
    versions_text = ", ".join(f"{k} {v}" for k, v in summary["versions"].items())
    return f"""<!doctype html>
<html><head><meta charset="utf-8"><title>sushi-prt report: {html.escape(name)}</title>
<style>body{{font-family:sans-serif;margin:2em}} figure{{display:inline-block;margin:4px}}
img{{image-rendering:pixelated;width:320px}} table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:2px 6px;text-align:right}}</style></head><body>
<h1>sushi-prt report: {html.escape(name)}</h1>
<p>{html.escape(versions_text)}; seed {summary["seed"]}; reference two renders of at most
{summary["spp"]} spp each, stopped by the noise rule {html.escape(_rule_text(summary))}.</p>
<p>To turn the lighting and see the PRT result move, export the bake
(<code>sushi-prt export SCENE BAKE</code>) and run <code>sushi-prt view BAKE</code>: it serves the
WebGL viewer of the runtime scene over local HTTP and prints its URL (a page opened from
<code>file://</code> cannot load its modules or <code>scene.glb</code>).</p>
{"".join(sections)}
</body></html>
"""
