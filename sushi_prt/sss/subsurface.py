"""Subsurface scattering in the bake: the SS pass of ``SSS(1)`` receivers.

A stage of the transfer simulation (:mod:`sushi_prt.baking.passes` calls it after the direct pass
and after each bounce, the D3DX scheme: direct → A, SS(A → B); bounce: gather B → A, SS(A → B); only
the SS outputs B are summed). The physics is :mod:`sushi_prt.sss.dipole`; this module connects it to
scene objects and surface samples:

- :func:`dipole_material` resolves a receiver's coefficients: the scene file's ``sss_material``,
  else the header's ``SSSMaterial`` with ``ScatteringCoef`` / ``AbsorptionCoef`` /
  ``Refraction`` overriding it, else those options alone;
- :func:`sample_areas` is the surface area each sample stands for (a third of the adjacent
  triangles for a vertex, the texel's footprint on its triangle for a texel), the ``A_i`` of the
  dipole sum;
- :func:`scatter` turns irradiance transfer at a member's samples ``(N, n²)`` or ``(N, 3, n²)``
  into exit transfer ``(N, 3, n²)``: T = Σ K(|x_o − x_i|, A_i) t_E(x_i) over the member's own
  samples (light does not scatter from one object into another), in millimetres via the scene's
  ``mm_per_unit``, by the hierarchical sum (:mod:`sushi_prt.sss.hierarchy`, Jensen & Buhler's
  octree; the cut-off and exact sums of :mod:`sushi_prt.sss.dipole` on request);
- :func:`kernel_profile` is the kernel K those sums use, by the receiver's ``SSSModel``: the
  classical dipole of the coefficients (``dipole``, the default) or the Monte Carlo profile of
  the semi-infinite medium (``tabulated``, :mod:`sushi_prt.sss.tabulated`), one
  :data:`sushi_prt.sss.dipole.Profile` either way.

Public names: :data:`SCATTER_METHODS`, :data:`PROFILE_MODELS`, :func:`dipole_material`,
:func:`kernel_profile`, :func:`media`, :func:`sample_areas`, :func:`scatter`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np

from ..base import materials
from ..base.errors import InputError
from ..base.mesh import transform_points
from ..config.header import PrtMaterial
from ..config.scene import Scene, SceneObject
from ..surface.samples import SurfaceSamples
from . import dipole, hierarchy, tabulated

__all__ = [
    "PROFILE_MODELS",
    "SCATTER_METHODS",
    "dipole_material",
    "kernel_profile",
    "media",
    "sample_areas",
    "scatter",
]

SCATTER_METHODS = ("hierarchical", "cutoff", "exact")  # scatter(method=...)
PROFILE_MODELS = ("dipole", "tabulated")  # SSSModel values summed by a profile (kernel_profile)

log = logging.getLogger(__name__)


def dipole_material(obj: SceneObject, material: PrtMaterial) -> materials.DipoleMaterial:
    """The dipole coefficients (per mm) of ``obj``'s SSS(1) receiver ``material`` (module
    docstring for the order of precedence). Raises a located :class:`InputError` when there
    are none or they are not physical (σs' must be > 0)."""
    if obj.sss_material is not None:
        return materials.material(obj.sss_material)
    base = materials.material(material.sss_material) if material.sss_material else None
    sigma_s = material.scattering_coef
    sigma_a = material.absorption_coef
    if base is not None:
        sigma_s = base.sigma_s_prime if sigma_s is None else sigma_s
        sigma_a = base.sigma_a if sigma_a is None else sigma_a
    missing = [
        name
        for name, value in (("ScatteringCoef", sigma_s), ("AbsorptionCoef", sigma_a))
        if value is None
    ]
    if missing:
        raise InputError(
            f"object {obj.name!r}: {material.name} has SSS(1) but no {' or '.join(missing)} "
            "(give both, per mm, or SSSMaterial(name) in the header, or sss_material in the "
            "scene file)",
            file=material.file,
            line=material.line,
            field=missing[0],
        )
    eta = material.refraction
    if base is not None and "Refraction" not in material.explicit:
        eta = base.eta
    if min(sigma_s) <= 0:
        raise InputError(
            f"object {obj.name!r}: ScatteringCoef{tuple(sigma_s)} must be > 0 in every channel "
            "(a medium with σt = σs' + σa > 0 that scatters: every subsurface model needs one)",
            file=material.file,
            line=material.line,
            field="ScatteringCoef",
        )
    return materials.DipoleMaterial(np.array(sigma_s), np.array(sigma_a), eta)


def kernel_profile(material: materials.DipoleMaterial, model: str = "dipole") -> dipole.Profile:
    """The SS pass's kernel of a medium for ``SSSModel(model)``: ``material`` itself (the
    dipole) or its :func:`sushi_prt.sss.tabulated.thick_object_profile` (``tabulated``; its
    walk tables are computed on first use, or read from the on-disk cache). Raises
    ``ValueError`` for another model (``walk`` is not a profile)."""
    if model == "dipole":
        return material
    if model == "tabulated":
        return tabulated.thick_object_profile(material)
    raise ValueError(
        f"kernel_profile: model must be one of {', '.join(PROFILE_MODELS)}, got {model!r}"
    )


def media(scene: Scene, index: int) -> dict[str, materials.DipoleMaterial]:
    """The dipole material of every SSS(1) receiver of PRT material ``index``, by object name."""
    receivers, _ = scene.members(index)
    return {
        obj.name: dipole_material(obj, obj.shader.receiver(index))
        for obj in receivers
        if obj.shader.receiver(index).sss
    }


def sample_areas(obj: SceneObject, samples: SurfaceSamples) -> np.ndarray:
    """World-space area (scene units²) each sample stands for, ``(N,) float64``.

    Vertices: a third of the area of every triangle that uses them. Texels: the area of the
    texel's square on the triangle it samples (its UV footprint 1/(W·H) times the triangle's
    world/UV area ratio), so the areas of a chart add up to its surface area.
    """
    mesh = obj.mesh
    world = transform_points(obj.world_from_object, mesh.vertices)
    if samples.kind == "vertex":
        area = _triangle_areas(world[mesh.faces])
        out = np.zeros(len(world))
        for k in range(3):
            np.add.at(out, mesh.faces[:, k], area / 3.0)
        return out
    layout = samples.layout
    faces = layout.faces[layout.texels.face]
    world_area = _triangle_areas(world[layout.vmap[faces]])
    uv = layout.uvs[faces]
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    uv_area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    width, height = layout.texels.resolution
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(uv_area > 0, world_area / uv_area, 0.0)
    return ratio / (width * height)


def scatter(
    obj: SceneObject,
    samples: SurfaceSamples,
    irradiance: np.ndarray,
    material: materials.DipoleMaterial,
    mm_per_unit: float,
    *,
    method: str = "hierarchical",
    model: str = "dipole",
    progress: Callable[[int, int], None] | None = None,
) -> np.ndarray:
    """Exit transfer ``(N, 3, n²)`` of irradiance transfer ``(N, n²)`` (the same for every
    channel) or ``(N, C, n²)`` (C = 1 or 3) at ``samples`` of ``obj`` (module docstring).

    ``method`` is the scatter sum: ``"hierarchical"`` (default; the octree of
    :func:`sushi_prt.sss.hierarchy.hierarchical_scatter_sum`, relative RMS error ≲ 1e-3
    against the exact sum), ``"cutoff"`` (:func:`sushi_prt.sss.dipole.scatter_sum` with its
    energy cut-off) or ``"exact"`` (the all-pairs sum, O(N²): references and tests).
    ``model`` the kernel (:func:`kernel_profile`: ``"dipole"`` or ``"tabulated"``).
    ``progress(done, total)`` is called as samples are done (``total`` = N). Raises
    ``ValueError`` for another ``method`` or non-finite irradiance (naming ``obj``)."""
    if method not in SCATTER_METHODS:
        raise ValueError(
            f"scatter: method must be one of {', '.join(SCATTER_METHODS)}, got {method!r}"
        )
    values = np.asarray(irradiance, dtype=np.float64)
    if values.ndim == 2:
        values = values[:, None, :]
    if values.shape[1] == 1:
        values = np.broadcast_to(values, (len(values), 3, values.shape[2]))
    if not np.all(np.isfinite(values)):
        raise ValueError(f"object {obj.name!r}: non-finite irradiance transfer before the SS pass")
    profile = kernel_profile(material, model)
    areas = sample_areas(obj, samples)
    valid = np.linalg.norm(samples.normals, axis=1) > 0.5  # undefined samples take no part
    out = np.zeros((len(values), 3, values.shape[2]))
    total, skipped = len(values), int(len(values) - valid.sum())
    args = (samples.positions[valid], areas[valid], values[valid], profile)
    if method == "hierarchical":
        report = None if progress is None else lambda done, _: progress(skipped + done, total)
        out[valid] = hierarchy.hierarchical_scatter_sum(
            *args, mm_per_unit=mm_per_unit, progress=report
        )
        detail = f"hierarchy ε {hierarchy.DEFAULT_EPSILON}"
    else:
        exact = method == "exact"
        cutoff = None if exact else dipole.cutoff_radius(profile)
        out[valid] = dipole.scatter_sum(*args, cutoff, exact, mm_per_unit=mm_per_unit)
        detail = "exact all-pairs" if exact else f"cut-off {cutoff:.3g} mm"
        if progress is not None:
            progress(total, total)
    spacing = float(np.sqrt(np.median(areas[valid]))) * mm_per_unit if valid.any() else 0.0
    log.info(
        "%s: subsurface scattering (%s) over %d %s samples (spacing ~%.3g mm, diffusion "
        "length %s mm, %s)",
        obj.name,
        model,
        int(valid.sum()),
        samples.kind,
        spacing,
        np.array2string(1.0 / np.maximum(material.sigma_tr, 1e-30), precision=3),
        detail,
    )
    return out


def _triangle_areas(tri: np.ndarray) -> np.ndarray:
    """Areas of triangles ``(F, 3, 3)`` -> ``(F,)``."""
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
