"""Running simulation units on this machine.

A :class:`~sushi_prt.baking.units.SimulationUnit` is self-contained (shapes, points, SH order,
rays, seed and, for a bounce, the previous pass); :func:`run_unit` runs a random-walk unit's
walks (:mod:`sushi_prt.sss.walk`) or loads the ``prt_transfer`` integrator
(:mod:`mitsuba_plugins.prt_transfer`; its adaptive estimator for a direct-pass unit with
``adaptive``) and traces it on the variant chosen in
:mod:`sushi_prt.base.backend`. Chunks of one simulation share one Mitsuba scene
(:func:`sushi_prt.base.mitsuba_scene.mitsuba_scene` caches it) and, for bounces, one set of
device buffers of the previous pass (cached here, matched by identity).

Public names: :func:`bounce_surface`, :func:`make_integrator`, :func:`run_unit`.
"""

from __future__ import annotations

import numpy as np

from ..base.backend import mitsuba
from ..base.mitsuba_scene import mitsuba_scene
from .units import SimulationUnit, UnitResult

__all__ = ["bounce_surface", "make_integrator", "run_unit"]


def make_integrator(
    sh_order: int, rays: int, seed: int, sampling: str = "lattice", eta: float = 0.0
):

    from mitsuba_plugins import prt_transfer

    mi = mitsuba()
    return mi.load_dict(
        {
            "type": prt_transfer.PLUGIN_NAME,
            "sh_order": sh_order,
            "rays": rays,
            "seed": seed,
            "sampling": sampling,
            "eta": float(eta),
        }
    )


def run_unit(unit: SimulationUnit) -> UnitResult:
    """Trace one unit on this machine."""
    if unit.walk_medium >= 0:
        return _run_walk(unit)
    integrator = make_integrator(unit.sh_order, unit.rays, unit.seed, eta=unit.eta)
    scene = mitsuba_scene(unit.shapes)
    args = (scene, unit.positions, unit.normals, unit.point_ids, unit.offsets, unit.stream)
    if unit.bounce == 1 and unit.adaptive:
        estimate = integrator.adaptive_projection(*args)
        return UnitResult(estimate.occluded, estimate.rays_traced)
    if unit.bounce == 1:
        values = integrator.occluded_projection(*args)
    else:
        values = integrator.gather_bounce(*args, bounce_surface(scene, unit))
    return UnitResult(values, integrator.rays_traced)


def _run_walk(unit: SimulationUnit) -> UnitResult:
    """A random-walk unit (:func:`sushi_prt.sss.walk.walk_transfer`): ``(P, 3·n²) float32``;
    its rays are the walks' events and exit rays. The medium was checked when the bake was
    resolved."""
    from ..sss.walk import walk_transfer

    result = walk_transfer(
        unit.shapes,
        unit.walk_medium,
        unit.positions,
        unit.normals,
        sigma_s=unit.walk_sigma_s,
        sigma_a=unit.walk_sigma_a,
        eta=unit.eta,
        sh_order=unit.sh_order,
        walks=unit.rays,
        seed=unit.seed,
        previous=unit.previous if unit.bounce > 1 else None,
        point_ids=unit.point_ids,
        stream=unit.stream,
        offsets=unit.offsets,
        check=False,
    )
    stats = result.statistics
    values = result.transfer.reshape(len(unit.positions), -1).astype(np.float32)
    return UnitResult(values, stats.events + stats.exits, stats.to_array())


_SURFACE_CACHE: list = []  # [(scene, previous, previous_albedo, surface)]: the last pass's


def bounce_surface(scene, unit: SimulationUnit):
    """The device buffers (:class:`~mitsuba_plugins.prt_transfer.BounceSurface`) a bounce unit
    gathers from in Mitsuba ``scene``, shared by the chunks of one pass. The cache
    holds the scene and the previous-pass arrays themselves and matches them by identity (an
    ``id()`` key could be reused by a later pass's array once the earlier one is freed)."""
    from mitsuba_plugins.prt_transfer import BounceSurface

    key = (scene, unit.previous, unit.previous_albedo)
    if _SURFACE_CACHE and all(a is b for a, b in zip(_SURFACE_CACHE[0][:3], key, strict=True)):
        return _SURFACE_CACHE[0][3]
    counts = [len(s.vertices) for s in unit.shapes]
    vertex_start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    face_start = np.concatenate([[0], np.cumsum([len(s.faces) for s in unit.shapes])[:-1]])
    surface = BounceSurface(
        scene,
        [f"shape{k}" for k in range(len(unit.shapes))],
        np.concatenate([s.vertices for s in unit.shapes]),
        np.concatenate([s.faces + v0 for s, v0 in zip(unit.shapes, vertex_start, strict=True)]),
        face_start,
        unit.previous,
        unit.previous_albedo,
    )
    _SURFACE_CACHE[:] = [(*key, surface)]
    return surface
