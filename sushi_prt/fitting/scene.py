"""``sushi-prt fit``: recover an SSS receiver's scattering coefficients from target images.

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

Targets: image files (EXR linear, PNG sRGB-decoded) at the camera's resolution, or rendered
here: by sushi-prt's own dipole at known coefficients (:func:`render_target`), or by Mitsuba's
volumetric path tracer (:func:`sushi_prt.validate.volpath.volpath_image`) of the scene's own material.
:func:`run_fit` writes ``fit.json`` (fitted and start coefficients, the loss, a header line to
paste), ``loss.png`` (the loss curve) and ``target / start / fitted`` images (EXR and PNG).

Public names: :func:`fit_problem`, :func:`with_target`, :func:`read_target`,
:func:`sss_receiver`,
:func:`run_fit`, :data:`CUTOFF_MARGIN`.
"""

from __future__ import annotations

import json
import logging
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
from ..sss.subsurface import dipole_material, sample_areas
from ..surface.samples import world_normals
from ..validate.pixels import primary_hits
from . import model as fit

__all__ = [
    "CUTOFF_MARGIN",
    "fit_problem",
    "read_target",
    "run_fit",
    "sss_receiver",
    "with_target",
]

log = logging.getLogger(__name__)

CUTOFF_MARGIN = 2.0  # pairs out to this many times the largest energy cut-off of the start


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
) -> tuple[fit.FitProblem, np.ndarray]:
    """The :class:`~sushi_prt.fitting.model.FitProblem` of object ``name`` (module docstring), with a
    zero target (set one with :func:`with_target`), and the mirror term ``(H, W, 3)``."""
    obj = sss_receiver(scene, name, index)
    material = obj.shader.receiver(index)
    width, height = camera.resolution
    medium = dipole_material(obj, material)
    plan = plan_simulation(scene, index, seed=seed)
    member = next(m for m in plan.members if m.obj.name == name)
    vertices = member.sets["vertex"] if "vertex" in member.sets else None
    if vertices is None:  # TexTargets without bounces: the fit still works on the vertices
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
    pair_exit, pair_sample, pair_r, rho = fit.build_pairs(positions, areas, positions, cutoff)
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
    problem = fit.FitProblem(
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
    problem: fit.FitProblem, target: np.ndarray, mirror: np.ndarray | None = None
) -> fit.FitProblem:
    """``problem`` fitting ``target (H, W, 3)`` (linear radiance at the camera's resolution),
    less the ``mirror`` term when the target contains it (images of the real boundary)."""
    import dataclasses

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
    problem: fit.FitProblem,
    start: materials.DipoleMaterial,
    out: str | Path,
    header: str,
    truth: materials.DipoleMaterial | None = None,
    iterations: int = 100,
    refine_iterations: int = 30,
) -> dict:
    """Fit, then write ``fit.json``, ``loss.png`` and the images into ``out`` (module
    docstring); ``header`` is the receiver's header line, whose coefficients the pasteable
    line replaces; ``truth`` (known coefficients of a synthetic target) adds the errors."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    result = fit.fit(problem, start, iterations=iterations, refine_iterations=refine_iterations)
    kept = [
        word
        for word in header.split()
        if not word.startswith(
            ("ScatteringCoef", "AbsorptionCoef", "AbsorbtionCoef", "SSSMaterial", "Refraction")
        )
    ]
    eta = f"Refraction({result.material.eta:.4g})"
    line = " ".join([*kept, result.header_options(), eta])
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
        summary["relative_error"] = {
            "sigma_s_prime": (result.material.sigma_s_prime / truth.sigma_s_prime - 1).tolist(),
            "sigma_a": (result.material.sigma_a / truth.sigma_a - 1).tolist(),
        }
    mask = problem.mask
    exposure = 1.0 / max(float(np.percentile(problem.target[mask], 99)), 1e-6)
    for tag, image in (
        ("target", problem.target),
        ("start", result.start_image),
        ("fitted", result.final_image),
    ):
        write_exr(out / f"{tag}.exr", image.astype(np.float32))
        write_png(out / f"{tag}.png", np.clip(image * exposure, 0, 1))
    figure, axes = plt.subplots(figsize=(5, 3))
    axes.semilogy(result.loss_history)
    axes.axvline(result.adam_iterations, color="grey", linestyle=":", label="Adam → LM")
    axes.set_xlabel("iteration")
    axes.set_ylabel("loss (mean squared relative error)")
    axes.legend()
    figure.tight_layout()
    figure.savefig(out / "loss.png", dpi=100)
    plt.close(figure)
    text = json.dumps(summary, indent=2)
    atomic_write(out / "fit.json", lambda tmp: Path(tmp).write_text(text))
    return summary


def _coefficients(material: materials.DipoleMaterial) -> dict:
    return {
        "sigma_s_prime": material.sigma_s_prime.tolist(),
        "sigma_a": material.sigma_a.tolist(),
        "eta": material.eta,
    }
