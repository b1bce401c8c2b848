"""Baked radiance at ray hits, and what an SSS receiver's smooth boundary mirrors.

A bake's per-vertex / per-texel result is shaded wherever a ray meets one of its PRT index's
receivers (:class:`~sushi_prt.validate.pixels.PrimaryHits` of
:func:`~sushi_prt.validate.pixels.trace_members`): :func:`baked_at_hits` interpolates the
receiver's L·T at the hit with the hit's barycentric weights (vertex sets) or samples its texel
image bilinearly through the set's layout (texel sets), and multiplies in the RGB albedo at the
hit where the set's ρ is applied at run time (:mod:`sushi_prt.runtime.albedo`). The result is
view-independent: an SSS receiver's L·T still lacks its outgoing Fresnel factor.

The smooth dielectric boundary of an SSS receiver reflects (1 − F_t(η, n·ω_o)) of the radiance
arriving along reflect(ω_o) (``volpath`` contains it; the diffusion profiles do not).
:func:`boundary_mirror` traces those mirror rays against the index's members (receivers and
blockers) and takes, per ray:

- nothing hit: the SH sky L(reflect(ω_o)), unshadowed — what
  :func:`sushi_prt.sh.transfer.boundary_view_terms` gives for every ray;
- a receiver with a baked set: its baked radiance at the hit (:func:`baked_at_hits`); for an SSS
  receiver its view-independent exit radiance, L·T times its cosine-weighted mean outgoing
  Fresnel factor (:func:`~sushi_prt.sh.transfer.diffuse_transmittance`), as the bounce passes
  treat the light an SSS surface sends to others (its own mirror term is left out: second order);
- a blocker, or a receiver with no set: 0 — nothing baked says what leaves it (``volpath`` sees
  the blocker lit); :attr:`BoundaryMirror.counts` says how many rays that is, so a reader knows
  how much of the mirror term is unknown.

Mirror rays start at the point lifted along the normal as the bake's rays are
(``offsets`` plus :data:`mitsuba_plugins.prt_transfer.ORIGIN_OFFSET` of the largest coordinate).

Public names: :class:`BoundaryMirror`, :data:`MIRROR_SOURCES`, :func:`baked_at_hits`,
:func:`boundary_mirror`, :func:`interpolate_at_hits`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ..baking.store import TransferSet
from ..config.scene import Scene
from ..sh.transfer import boundary_view_terms, exit_factor, exit_radiance, mirror_direction
from .pixels import PrimaryHits, trace_members

__all__ = [
    "MIRROR_SOURCES",
    "BoundaryMirror",
    "baked_at_hits",
    "boundary_mirror",
    "interpolate_at_hits",
]

# what a mirror ray sees, by code: BoundaryMirror.source holds the index into this tuple
MIRROR_SOURCES = ("sky", "receivers", "blockers", "unbaked")


@dataclass(frozen=True, eq=False)
class BoundaryMirror:
    """The smooth boundary's view terms at N points (module docstring): ``fresnel (N,)``
    F_t(η, n·ω_o), which multiplies L·T; ``radiance (N, 3)`` (1 − F_t) × what the mirror ray
    sees; ``source (N,)`` int8 index into :data:`MIRROR_SOURCES` (sky, a baked receiver, a
    blocker, a receiver with no set)."""

    fresnel: np.ndarray
    radiance: np.ndarray
    source: np.ndarray

    @property
    def counts(self) -> dict[str, int]:
        """Rays per source, ``{"sky": k0, "receivers": k1, "blockers": k2, "unbaked": k3}``."""
        tally = np.bincount(self.source.astype(np.int64), minlength=len(MIRROR_SOURCES))
        return {name: int(k) for name, k in zip(MIRROR_SOURCES, tally, strict=True)}


def interpolate_at_hits(
    hits: PrimaryHits, member: int, faces: np.ndarray, values: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per-vertex ``values (V, K)`` interpolated through ``faces`` at every hit on simulation
    member ``member`` (its index among receivers then blockers): ``(N, K)`` (0 elsewhere) and
    the mask of those hits."""
    mine = hits.member == member
    corners = np.asarray(faces)[hits.prim[mine]]
    out = np.zeros((len(hits.member), values.shape[1]))
    out[mine] = (values[corners] * hits.barycentric[mine][:, :, None]).sum(axis=1)
    return out, mine


def baked_at_hits(
    scene: Scene, ts: TransferSet, member: int, lighting: np.ndarray, hits: PrimaryHits
) -> tuple[np.ndarray, np.ndarray]:
    """The baked radiance of set ``ts`` (of receiver ``member`` of its index) under
    ``lighting (3, n²)`` at the ``hits (N)`` on that receiver: ``(N, 3)`` (0 elsewhere) and the
    mask of those hits. View-independent (module docstring): an SSS set's L·T without its
    outgoing Fresnel factor."""
    from ..runtime.albedo import runtime_albedo
    from ..runtime.export import texel_samples_of
    from ..surface.texel import samples_to_image
    from ..surface.textures import Texture, sample_bilinear

    obj = scene.objects[ts.object]
    radiance = exit_radiance(ts.transfer, lighting)
    if ts.layout is None:
        values, mine = interpolate_at_hits(hits, member, obj.mesh.faces, radiance)
        uv_faces, uv_values = obj.mesh.faces, obj.mesh.uvs
    else:
        baked = samples_to_image(radiance, texel_samples_of(ts)).astype(np.float32)
        layout = ts.layout
        uv, mine = interpolate_at_hits(hits, member, layout["layout_faces"], layout["layout_uvs"])
        values = np.zeros((len(uv), 3))
        values[mine] = sample_bilinear(Texture(image=baked, name="baked"), uv[mine])
        uv_faces, uv_values = layout["layout_faces"], layout["layout_uvs"]
    albedo = runtime_albedo(scene, ts)  # None: ρ is inside the transfer
    if albedo is not None and mine.any():
        corners = np.asarray(obj.mesh.faces)[hits.prim[mine]]
        weights = hits.barycentric[mine]
        uvs = None
        if albedo.texture is not None:
            uvs = interpolate_at_hits(hits, member, uv_faces, uv_values)[0][mine]
        values[mine] *= albedo.at(corners, weights, uvs)
    return values, mine


def boundary_mirror(
    scene: Scene,
    prt_index: int,
    sets: Mapping[tuple[str, int], TransferSet],
    lighting: np.ndarray,
    points: np.ndarray,
    normals: np.ndarray,
    view: np.ndarray,
    eta: float,
    offsets: np.ndarray | None = None,
) -> BoundaryMirror:
    """The boundary's view terms at ``points (N, 3)`` of an SSS receiver of ``prt_index`` with
    unit shading ``normals (N, 3)``, seen along unit ``view (N, 3)`` (towards the surface),
    relative index ``eta``, under ``lighting (3, n²)`` SH radiance, with the mirror rays traced
    against the index's members (module docstring). ``sets`` holds the baked sets by (object
    name, PRT index) (``BakeResult.sets``); ``offsets (N,)`` lift the rays' origins along the
    normal on top of the float32 margin (default 0)."""
    from mitsuba_plugins.prt_transfer import ORIGIN_OFFSET

    points = np.asarray(points, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    view = np.asarray(view, dtype=np.float64)
    fresnel, radiance = boundary_view_terms(lighting, normals, view, eta)  # the sky's part
    source = np.zeros(len(points), dtype=np.int8)
    if len(points) == 0:
        return BoundaryMirror(fresnel, radiance, source)
    mirrored = mirror_direction(normals, view)[1]
    lift = np.zeros(len(points)) if offsets is None else np.asarray(offsets, dtype=np.float64)
    lift = lift + ORIGIN_OFFSET * np.abs(points).max(axis=1)
    hits = trace_members(scene, prt_index, points + normals * lift[:, None], mirrored)
    receivers, _ = scene.members(prt_index)
    hit = hits.member >= 0
    source[hit] = MIRROR_SOURCES.index("blockers")
    seen = np.zeros((len(points), 3))
    for member, obj in enumerate(receivers):
        if not np.any(hits.member == member):  # no mirror ray sees it: nothing to interpolate
            continue
        ts = sets.get((obj.name, prt_index))
        if ts is None:
            source[hits.member == member] = MIRROR_SOURCES.index("unbaked")
            continue
        values, mine = baked_at_hits(scene, ts, member, lighting, hits)
        factor = exit_factor(ts.meta["settings"].get("subsurface"))  # mean F_t for SSS, else 1
        seen[mine] = factor * values[mine]
        source[mine] = MIRROR_SOURCES.index("receivers")
    radiance[hit] = (1.0 - fresnel[hit])[:, None] * seen[hit]
    return BoundaryMirror(fresnel, radiance, source)
