"""Fitting from a scene: recover an SSS receiver's scattering coefficients from a target image.

Connects a scene to the differentiable dipole of :mod:`sushi_prt.fitting.model`. For one ``SSS(1)``
receiver of one PRT index, seen by the scene's camera under the light group of that index:

1. the irradiance transfer t_E at the object's vertices (the direct pass of the bake, with
   entry Fresnel and the shadows of everything in the simulation) is computed once and lit:
   E[i, c] = L_c·t_E (the transfer normalisation of :mod:`sushi_prt.sh.transfer`: the exit
   radiance is F_t Σ K E);
2. the (exit, sample) pairs are found once with a cut-off wide enough for every material the
   fit may visit (:data:`CUTOFF_MARGIN` × the start's and the scene's energy cut-off), so the
   neighbour structure is fixed during the fit;
3. each pixel whose primary hit is on the object is the barycentric mix of its triangle's
   vertices, times the outgoing Fresnel factor F_t(η, n·ω_o) (and the header's DiffuseCoef
   tint); the boundary's mirror reflection of the sky, which does not depend on the
   coefficients, is subtracted from the target
   (:func:`sushi_prt.sh.transfer.boundary_view_terms` gives both).

Targets: an image (an array, or an EXR file, linear, or PNG, sRGB-decoded: :func:`read_target`)
at the camera's resolution, or rendered here: by sushi-prt's own dipole at known coefficients
(:func:`sushi_prt.fitting.model.render` of the problem: no mirror term), or by Mitsuba's
volumetric path tracer (:func:`sushi_prt.validate.volpath.volpath_image`) of the scene with the
known material in the object.

:func:`fit` (``sushi_prt.fit``, and ``sushi-prt fit`` on the command line) does all of it:
builds the problem (:func:`fit_problem`), sets the target (:func:`with_target`) and runs
:func:`run_fit`, which writes ``fit.json`` (fitted and start coefficients, the loss, a header
line to paste), ``loss.png`` (the loss curve) and ``target / start / fitted`` images (EXR and
PNG) and returns the same summary as a dict.

Public names: :func:`fit`, :func:`fit_problem`, :func:`with_target`, :func:`read_target`,
:func:`sss_receiver`, :func:`run_fit`, :data:`CUTOFF_MARGIN`, :data:`TARGET_MODELS`.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from ..baking.passes import direct_transfer
from ..baking.plan import plan_simulation
from ..base import materials
from ..base.atomic import atomic_write
from ..base.errors import InputError
from ..base.imageio import read_exr, read_png_linear, write_exr, write_png
from ..base.mitsuba_scene import camera_rays
from ..config.scene import Camera, Scene, SceneObject
from ..runtime.relight import index_lighting
from ..sh.transfer import boundary_view_terms
from ..sss import dipole
from ..sss.subsurface import dipole_material, media, sample_areas
from ..surface.samples import world_normals
from ..validate.pixels import primary_hits
from . import model as dipole_fit
from . import search

__all__ = [
    "CUTOFF_MARGIN",
    "FIT_MODELS",
    "TARGET_MODELS",
    "fit",
    "fit_problem",
    "read_target",
    "run_comparison",
    "run_fit",
    "sss_receiver",
    "with_target",
]

log = logging.getLogger(__name__)

CUTOFF_MARGIN = 2.0  # pairs out to this many times the largest energy cut-off of the start
TARGET_MODELS = ("sushi-prt", "volpath")  # what renders a target when no image is given
FIT_MODELS = ("dipole", "walk")  # the model fitted (fit()'s model, sushi-prt fit --model)
# simplex size (u, v) where a walk fit's search stops: ≲ 1.5e-3 relative in σs', σa, far below
# the issue's 5 % and the walks' own noise; each halving costs ~4 evaluations per channel
SEARCH_X_TOLERANCE = 1e-3

# A material argument of fit(): a DipoleMaterial, a measured material's name, or a pair
# (σs' r,g,b; σa r,g,b) in mm⁻¹ with the η of the object's own material.
MaterialSpec = materials.DipoleMaterial | str | tuple[Sequence[float], Sequence[float]]


def fit(
    scene: Scene,
    name: str,
    out: str | Path,
    *,
    index: int = 0,
    target: np.ndarray | str | Path | None = None,
    target_noise: np.ndarray | None = None,
    target_model: str = "sushi-prt",
    model: str = "dipole",
    truth: MaterialSpec | None = None,
    start: MaterialSpec | None = None,
    camera: Camera | None = None,
    seed: int = 0,
    spp: int = 256,
    iterations: int = 100,
    refine_iterations: int = 30,
    walks: int = 64,
    progress: Callable[[str, int, int], None] | None = None,
) -> dict:
    """Fit the scattering coefficients of SSS receiver ``name`` to a target image and write the
    results into ``out`` (module docstring); returns the summary that ``fit.json`` holds.

    =====================  ==============  =================================================
    Argument               Default         Meaning
    =====================  ==============  =================================================
    ``scene``                              the scene (:class:`~sushi_prt.config.scene.Scene`)
    ``name``                               the object: an ``SSS(1)`` receiver of ``index``
    ``out``                                folder for ``fit.json``, ``loss.png``, images
    ``index``              0               its PRT material index
    ``target``             None            an image ``(H, W, 3)`` of linear radiance at the
                                           camera's resolution, or an EXR/PNG file, of the
                                           real object (its boundary's mirror reflection of
                                           the sky is subtracted); None: render one with
                                           ``target_model``
    ``target_noise``       None            the standard error ``(H, W, 3)`` of a ``target``
                                           image (a path tracer's), for the noise-removed
                                           image errors of a ``walk`` fit
    ``target_model``       ``sushi-prt``   without ``target``: ``"sushi-prt"`` (the fit's
                                           own model at the truth: the dipole of the
                                           problem; for ``walk``, walks with seed + 1) or
                                           ``"volpath"`` (Mitsuba's volumetric path tracer,
                                           ``spp``)
    ``model``              ``dipole``      the model fitted (:data:`FIT_MODELS`):
                                           ``"dipole"`` (Adam + Levenberg–Marquardt through
                                           the Dr.Jit dipole) or ``"walk"`` (per-pixel
                                           random walks, :mod:`sushi_prt.fitting.walk`, by
                                           Nelder–Mead, :mod:`sushi_prt.fitting.search`,
                                           relative error against the smoothed target, two
                                           independent walk estimates; the dipole is
                                           fitted beside it by the same search and both
                                           are reported side by side)
    ``truth``              None            the material of a rendered target (default: the
                                           object's own, from its header or the scene);
                                           given with a ``target`` image, the known answer:
                                           either way the summary gets the errors
    ``start``              None            where the fit starts (default: 2 σs' and σa / 2
                                           of ``truth``)
    ``camera``             None            the view (default: the scene's camera, else
                                           :class:`~sushi_prt.config.scene.Camera`)
    ``seed``               0               seed of the direct pass, of ``volpath`` and of
                                           the walks
    ``spp``                256             samples per pixel of a ``volpath`` target
    ``iterations``         100             Adam steps (:func:`sushi_prt.fitting.model.fit`;
                                           ``dipole`` only)
    ``refine_iterations``  30              at most this many Levenberg–Marquardt steps
                                           (``dipole`` only)
    ``walks``              64              walks per pixel and channel of each of the two
                                           estimates (``walk`` only)
    ``progress``           None            ``progress(stage, done, total)`` as
                                           :data:`sushi_prt.validate.report.StageProgress`:
                                           the problem's direct pass, a ``volpath`` target
                                           (in samples per pixel, after each batch) and the
                                           fit (steps, or model evaluations of the search);
                                           it changes no result
    =====================  ==============  =================================================

    Materials (``truth``, ``start``) are a :class:`~sushi_prt.base.materials.DipoleMaterial`,
    a measured material's name (``"skin1"``) or a pair ``(σs' (r, g, b), σa (r, g, b))`` in
    mm⁻¹ with the η of the object's own material. Raises :class:`InputError` for an object that
    is not an SSS(1) receiver, an unknown material or a target of the wrong size, and
    ``ValueError`` for an unknown ``model`` or ``target_model`` (before any work).
    """
    if model not in FIT_MODELS:
        raise ValueError(f"fit: model must be one of {FIT_MODELS}, got {model!r}")
    if model == "walk" and (
        isinstance(walks, bool) or not isinstance(walks, (int, np.integer)) or walks < 1
    ):
        raise InputError(f"walks per pixel must be an integer >= 1, got {walks!r}", field="walks")
    if target is None and target_model not in TARGET_MODELS:
        raise ValueError(f"fit: target_model must be one of {TARGET_MODELS}, got {target_model!r}")
    camera = camera or scene.camera or Camera()
    obj = sss_receiver(scene, name, index)
    material = obj.shader.receiver(index)
    own = dipole_material(obj, material)
    known = None if truth is None else _material(truth, own.eta, "truth")
    reference = known or own
    if start is None:  # a clearly different start: twice the scattering, half the absorption
        start = materials.DipoleMaterial(
            2.0 * reference.sigma_s_prime, 0.5 * reference.sigma_a, reference.eta
        )
    else:
        start = _material(start, own.eta, "start")

    def stage(text: str, done: int, total: int) -> None:
        if progress is not None:
            progress(text, done, total)

    stage("fit problem (direct pass)", 0, 1)
    problem, mirror = fit_problem(scene, name, index, camera, start, seed)
    view = None
    if model == "walk":
        from .walk import walk_view

        view = walk_view(scene, name, index, camera, start.eta, walks=walks, seed=seed)
    stage("fit problem (direct pass)", 1, 1)
    image, noise = None, None  # the target as given or rendered, with the mirror term
    if target is not None:
        image = target if isinstance(target, np.ndarray) else read_target(target)
        problem = with_target(problem, image, mirror)
        if target_noise is not None:
            noise = np.asarray(target_noise, dtype=np.float64)
            if noise.shape != problem.target.shape or not np.all(np.isfinite(noise)):
                raise InputError(
                    f"target_noise must be finite with the target's shape "
                    f"{problem.target.shape}, got {noise.shape}"
                )
    elif target_model == "sushi-prt" and view is None:  # the dipole's own image: no mirror
        problem = with_target(problem, dipole_fit.render(problem, reference))
    elif target_model == "sushi-prt":  # independent walks at the truth, plus the mirror term
        other = view.with_seed(seed + 1)
        walked = np.stack(
            [other(c, reference.sigma_s_prime[c], reference.sigma_a[c]) for c in range(3)], -1
        )
        image = walked + view.mirror
    else:
        from ..validate.reference import traceable_sky
        from ..validate.volpath import volpath_image

        image, noise = volpath_image(
            scene,
            index,
            camera,
            subsurface={**media(scene, index), name: reference},
            mm_per_unit=scene.mm_per_unit,
            environment=traceable_sky(index_lighting(scene, index, material.sh_order))[0],
            spp=spp,
            seed=seed,
            progress=None if progress is None else lambda d, t: stage("target (volpath)", d, t),
        )
        problem = with_target(problem, image, mirror)
    answer = reference if target is None else known
    if view is None:
        optimise = f"fit ({iterations} Adam + up to {refine_iterations} LM steps)"
        stage(optimise, 0, iterations + refine_iterations)
        return run_fit(
            problem,
            start,
            out,
            material.header_text(),
            truth=answer,
            iterations=iterations,
            refine_iterations=refine_iterations,
            progress=None if progress is None else lambda k, n, loss: stage(optimise, k, n),
        )
    if image is None:
        image = problem.target + mirror
    fits = {}
    for tag, channels, second, own_mirror in (
        ("walk", view, view.with_seed(seed + 2), view.mirror),  # seed + 1: a sushi-prt target
        ("dipole", search.dipole_channels(problem, start.eta), None, mirror),
    ):
        searching = f"fit {tag} (Nelder-Mead, model evaluations)"
        fits[tag] = (
            search.fit_search(
                with_target(problem, image, own_mirror),
                channels,
                start,
                second=second,
                weighting="smoothed",
                x_tolerance=SEARCH_X_TOLERANCE,
                progress=None if progress is None else lambda d, t, s=searching: stage(s, d, t),
            ),
            own_mirror,
        )
    return run_comparison(
        fits, image, problem.mask, noise, start, out, material.header_text(), answer, view
    )


def sss_receiver(scene: Scene, name: str, index: int) -> SceneObject:
    """Object ``name``, checked to be an SSS(1) receiver of PRT material ``index`` (else a
    located :class:`InputError`)."""
    if name not in scene.objects:
        raise InputError(
            f"no object {name!r} in the scene (have {', '.join(scene.objects)})", file=scene.file
        )
    obj = scene.objects[name]
    if index not in obj.shader.indices():
        raise InputError(f"object {name!r} has no PRT material {index}", file=obj.shader.file)
    material = obj.shader.material(index)
    if not (material.is_receiver and material.sss):
        raise InputError(
            f"object {name!r}: PRT material {index} is not an SSS(1) receiver; there is "
            "nothing to fit",
            file=material.file,
            line=material.line,
            field="SSS",
        )
    return obj


def fit_problem(
    scene: Scene,
    name: str,
    index: int,
    camera: Camera,
    start: materials.DipoleMaterial,
    seed: int = 0,
) -> tuple[dipole_fit.FitProblem, np.ndarray]:
    """The :class:`~sushi_prt.fitting.dipole_fit.FitProblem` of object ``name`` (module docstring),
    with a zero target (set one with :func:`with_target`), and the mirror term ``(H, W, 3)``."""
    obj = sss_receiver(scene, name, index)
    material = obj.shader.receiver(index)
    width, height = camera.resolution
    medium = dipole_material(obj, material)
    plan = plan_simulation(scene, index, seed=seed)
    member = next(m for m in plan.members if m.obj.name == name)
    vertices = member.sets["vertex"] if "vertex" in member.sets else None
    # TexTargets at Bounces(1) simulate texels only; with more bounces the plan holds the
    # vertices too (bounces gather from them) and the fit works on those.
    if vertices is None:
        raise InputError(
            f"object {name!r}: fitting a per-texel SSS receiver is not supported yet",
            file=material.file,
            line=material.line,
            field="TexTargets",
        )
    samples = vertices.samples
    order = material.sh_order
    visibility = direct_transfer(member, vertices, plan.order_of(member))
    lighting = index_lighting(scene, index, plan.order_of(member))
    irradiance = visibility @ lighting.T  # (N, 3): L_c · t_E
    tint = np.asarray(samples.albedo, dtype=np.float64)
    if not np.allclose(tint, tint[:1]):
        raise InputError(
            f"object {name!r}: fitting with a varying DiffuseCoef tint is not supported yet",
            file=material.file,
            line=material.line,
            field="DiffuseCoef",
        )
    mm = scene.mm_per_unit
    cutoff = CUTOFF_MARGIN * max(dipole.cutoff_radius(start), dipole.cutoff_radius(medium))
    positions = samples.positions * mm
    areas = sample_areas(obj, samples) * mm * mm
    pair_exit, pair_sample, pair_r, rho = dipole_fit.build_pairs(
        positions, areas, positions, cutoff
    )
    log.info(
        "%s: %d samples, %d pairs within %.3g mm (%.0f per sample), order %d",
        name,
        len(samples),
        len(pair_r),
        cutoff,
        len(pair_r) / max(len(samples), 1),
        order,
    )
    pixels, corners, weights, normals, view = _pixel_map(scene, index, camera, obj)
    fresnel, mirrored = boundary_view_terms(lighting, normals, view, medium.eta)
    exit_factor = np.zeros(width * height)
    exit_factor[pixels] = fresnel * tint[0].mean()
    mask = np.zeros(width * height, dtype=bool)
    mask[pixels] = True
    mirror = np.zeros((width * height, 3))
    mirror[pixels] = mirrored
    problem = dipole_fit.FitProblem(
        pair_exit=pair_exit,
        pair_sample=pair_sample,
        pair_r=pair_r,
        sample_rho=rho,
        irradiance=irradiance,
        pixel_index=np.repeat(pixels, 3),
        pixel_exit=corners.ravel(),
        pixel_weight=weights.ravel(),
        exit_factor=exit_factor,
        target=np.zeros((height, width, 3)),
        mask=mask.reshape(height, width),
    )
    return problem, mirror.reshape(height, width, 3)


def with_target(
    problem: dipole_fit.FitProblem, target: np.ndarray, mirror: np.ndarray | None = None
) -> dipole_fit.FitProblem:
    """``problem`` fitting ``target (H, W, 3)`` (linear radiance at the camera's resolution),
    less the ``mirror`` term when the target contains it (images of the real boundary)."""
    target = np.asarray(target, dtype=np.float64)
    if target.shape != problem.target.shape:
        raise InputError(
            f"target image is {target.shape[1]}x{target.shape[0]}, the camera renders "
            f"{problem.target.shape[1]}x{problem.target.shape[0]}"
        )
    if not np.all(np.isfinite(target)):
        raise InputError("target image has non-finite pixels")
    if mirror is not None:
        target = np.maximum(target - mirror, 0.0)
    return dataclasses.replace(problem, target=target)


def _pixel_map(scene, index, camera, obj):
    """Pixels on ``obj``: flat index (Q,), triangle corners (Q, 3), barycentrics (Q, 3), unit
    shading normals (Q, 3) and view directions (Q, 3)."""
    from ..base.backend import mitsuba

    receivers, blockers = scene.members(index)
    hits = primary_hits(scene, index, camera)
    mine = hits.member == (receivers + blockers).index(obj)
    pixels = np.flatnonzero(mine)
    if len(pixels) == 0:
        raise InputError(f"object {obj.name!r} is not visible from the camera")
    corners = obj.mesh.faces[hits.prim[pixels]]
    weights = hits.barycentric[pixels]
    normals = (world_normals(obj)[corners] * weights[:, :, None]).sum(axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    view = camera_rays(mitsuba(), camera)[1][pixels]
    return pixels, corners, weights, normals, view


def read_target(path: str | Path) -> np.ndarray:
    """A target image: EXR (linear) or PNG (sRGB, decoded to linear), ``(H, W, 3)``."""
    path = Path(path)
    if path.suffix.lower() == ".exr":
        image = read_exr(path)
    elif path.suffix.lower() == ".png":
        image = read_png_linear(path)
    else:
        raise InputError(f"target image must be .exr or .png, got {path.name}", file=str(path))
    return np.asarray(image, dtype=np.float64)[..., :3]


def run_fit(
    problem: dipole_fit.FitProblem,
    start: materials.DipoleMaterial,
    out: str | Path,
    header: str,
    truth: materials.DipoleMaterial | None = None,
    iterations: int = 100,
    refine_iterations: int = 30,
    progress: Callable[[int, int, float], None] | None = None,
) -> dict:
    """Fit, then write ``fit.json``, ``loss.png`` and the images into ``out`` (module
    docstring); ``header`` is the receiver's header line, whose coefficients the pasteable
    line replaces; ``truth`` (known coefficients of a synthetic target) adds the errors."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    result = dipole_fit.fit(
        problem,
        start,
        iterations=iterations,
        refine_iterations=refine_iterations,
        progress=progress,
    )
    line = _header_line(header, result.material)
    summary = {
        "fitted": _coefficients(result.material),
        "start": _coefficients(start),
        "loss_start": result.loss_history[0],
        "loss_final": result.loss,
        "iterations": result.iterations,
        "adam_iterations": result.adam_iterations,
        "refine_iterations": result.refine_iterations,
        "header": line,
    }
    if truth is not None:
        summary["truth"] = _coefficients(truth)
        summary["relative_error"] = _relative_errors(result.material, truth)
    mask = problem.mask
    exposure = 1.0 / max(float(np.percentile(problem.target[mask], 99)), 1e-6)
    for tag, image in (
        ("target", problem.target),
        ("start", result.start_image),
        ("fitted", result.final_image),
    ):
        write_exr(out / f"{tag}.exr", image.astype(np.float32))
        write_png(out / f"{tag}.png", np.clip(image * exposure, 0, 1))
    _plot_loss(result, out / "loss.png")
    text = json.dumps(summary, indent=2)
    atomic_write(out / "fit.json", lambda tmp: Path(tmp).write_text(text))
    return summary


def run_comparison(
    fits: dict[str, tuple[search.SearchResult, np.ndarray]],
    target: np.ndarray,
    mask: np.ndarray,
    noise: np.ndarray | None,
    start: materials.DipoleMaterial,
    out: str | Path,
    header: str,
    truth: materials.DipoleMaterial | None = None,
    view=None,
) -> dict:
    """Write the fits of several models to one target side by side: ``fit.json`` (the first
    model's fit at the top level, as :func:`run_fit` writes it, and every model's under
    ``models``) and the images ``target``, ``start`` and ``fitted`` (the first model's) and
    ``fitted_<model>`` (each), EXR and PNG; returns the summary.

    ``fits`` maps a model's name to its :class:`~sushi_prt.fitting.search.SearchResult` and
    its mirror term ``(H, W, 3)`` (added to its images: they compare with the target as it
    is); ``target (H, W, 3)`` the target with its mirror reflection, ``mask (H, W)`` the
    object's pixels, ``noise (H, W, 3)`` the target's standard error (a ``volpath`` target) or
    None; ``view`` the :class:`~sushi_prt.fitting.walk.WalkView` whose walk statistics go into
    the summary. Image errors are the report's relative RMSE
    (:func:`sushi_prt.validate.report.image_metrics`: RMS difference over the RMS of the
    target, over ``mask``), and, with ``noise``, that error with the target's own noise removed
    in quadrature: √(max(e² − n², 0)), n = RMS standard error / RMS target."""
    from ..validate.report import image_metrics

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    scale = float(np.sqrt(np.mean(target[mask] ** 2))) or 1.0
    noise_rmse = None if noise is None else float(np.sqrt(np.mean(noise[mask] ** 2)) / scale)
    models = {}
    for tag, (result, mirror) in fits.items():
        error = image_metrics(result.image + mirror, target, mask)["relative_rmse"]
        entry = {
            "fitted": _coefficients(result.material),
            "loss_start": result.start_loss,
            "loss_final": result.loss,
            "image_relative_rmse": error,
            "image_relative_rmse_noise_removed": None
            if noise_rmse is None
            else float(np.sqrt(max(error * error - noise_rmse * noise_rmse, 0.0))),
            "evaluations": result.evaluations.tolist(),
            "seconds": result.seconds,
            "seconds_per_evaluation": result.seconds / max(int(result.evaluations.sum()), 1),
            "simplex_start": {"u": result.begun[:, 0].tolist(), "v": result.begun[:, 1].tolist()},
            "header": _header_line(header, result.material, tag),
        }
        if truth is not None:
            entry["relative_error"] = _relative_errors(result.material, truth)
        models[tag] = entry
    first, (best, first_mirror) = next(iter(fits.items()))
    summary = {
        "model": first,
        "optimiser": "nelder-mead (scipy, per channel, brightness-matched start)",
        "fitted": models[first]["fitted"],
        "start": _coefficients(start),
        "loss_start": best.start_loss,
        "loss_final": best.loss,
        "header": models[first]["header"],
    }
    if truth is not None:
        summary["truth"] = _coefficients(truth)
        summary["relative_error"] = models[first]["relative_error"]
    summary["target_noise_relative_rmse"] = noise_rmse
    if view is not None:
        statistics = view.statistics
        walked = sum(s.walks for s in statistics)
        summary["walks_per_pixel"] = view.walks
        summary["pixels"] = int(len(view.pixels))
        summary["events_per_walk"] = sum(s.events for s in statistics) / max(walked, 1)
    summary["models"] = models
    exposure = 1.0 / max(float(np.percentile(target[mask], 99)), 1e-6)
    images = {"target": target, "start": best.start_image + first_mirror}
    images["fitted"] = best.image + first_mirror
    for tag, (result, mirror) in fits.items():
        images[f"fitted_{tag}"] = result.image + mirror
    for tag, image in images.items():
        write_exr(out / f"{tag}.exr", image.astype(np.float32))
        write_png(out / f"{tag}.png", np.clip(image * exposure, 0, 1))
    text = json.dumps(summary, indent=2)
    atomic_write(out / "fit.json", lambda tmp: Path(tmp).write_text(text))
    return summary


def _header_line(header: str, material: materials.DipoleMaterial, model: str = "dipole") -> str:
    """The receiver's ``header`` line with the fitted coefficients and η in place of its own
    (and ``SSSModel(model)`` for a model other than the dipole)."""
    kept = [
        word
        for word in header.split()
        if not word.startswith(
            ("ScatteringCoef", "AbsorptionCoef", "AbsorbtionCoef", "SSSMaterial", "Refraction")
            + (("SSSModel",) if model != "dipole" else ())
        )
    ]
    extra = [f"SSSModel({model})"] if model != "dipole" else []
    options = dipole_fit.header_options(material)
    return " ".join([*kept, options, f"Refraction({material.eta:.4g})", *extra])


def _relative_errors(fitted: materials.DipoleMaterial, truth: materials.DipoleMaterial) -> dict:
    return {
        "sigma_s_prime": (fitted.sigma_s_prime / truth.sigma_s_prime - 1).tolist(),
        "sigma_a": (fitted.sigma_a / truth.sigma_a - 1).tolist(),
    }


def _plot_loss(result: dipole_fit.FitResult, path: Path) -> None:
    """The loss curve as a PNG, through matplotlib's object API (no pyplot: no global figure
    state, and the caller's matplotlib back end is left alone)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(5, 3))
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    axes.semilogy(result.loss_history)
    axes.axvline(result.adam_iterations, color="grey", linestyle=":", label="Adam → LM")
    axes.set_xlabel("iteration")
    axes.set_ylabel("loss (mean squared relative error)")
    axes.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=100)


def _coefficients(material: materials.DipoleMaterial) -> dict:
    return {
        "sigma_s_prime": material.sigma_s_prime.tolist(),
        "sigma_a": material.sigma_a.tolist(),
        "eta": material.eta,
    }


def _material(value: MaterialSpec, eta: float, field: str) -> materials.DipoleMaterial:
    """A material argument of :func:`fit` (see there) as a DipoleMaterial; ``eta`` for a pair
    of coefficients. Raises :class:`InputError` naming ``field``."""
    if isinstance(value, materials.DipoleMaterial):
        return value
    if isinstance(value, str):
        try:
            return materials.material(value)
        except KeyError as exc:
            raise InputError(str(exc.args[0]), field=field) from None
    try:
        scattering, absorption = (np.asarray(v, dtype=np.float64) for v in value)
        return materials.DipoleMaterial(scattering, absorption, eta)
    except (TypeError, ValueError) as exc:
        raise InputError(
            f"expected a DipoleMaterial, a material name or (sigma_s_prime, sigma_a) r,g,b "
            f"per mm, got {value!r} ({exc})",
            field=field,
        ) from None
