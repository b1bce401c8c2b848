"""The random-walk forward model of a fit: walks from each pixel's primary hit, per channel.

The accurate model for small and thin objects (where the dipole's semi-infinite assumption
fails): for every pixel whose primary hit is on the fitted receiver, random walks
(:func:`sushi_prt.sss.walk.walk_transfer`) start at the hit, just inside the boundary, along
the *refracted camera ray*, so that the estimate is the radiance ``volpath``
(:func:`sushi_prt.validate.volpath.volpath_image`) computes for that pixel, up to noise:

    pixel[p, c] = F_t(η, n_f·ω_o) · L_c · T_c(x_p, d_p) · tint  +  mirror[p, c]

with n_f the hit triangle's own (geometric) normal — the path tracer's meshes are flat-shaded —,
d_p the camera ray refracted through it, L the SH lighting of the PRT index as the target sees it
(:func:`sushi_prt.validate.reference.traceable_sky`: deringed where the projection rings
negative) and ``mirror`` the boundary's mirror reflection of that sky
(:func:`sushi_prt.sh.transfer.boundary_view_terms`, with n_f), which does not depend on the
coefficients and is subtracted from the target instead
(:func:`sushi_prt.fitting.scene.with_target`).
Exit rays are shadowed by every member of the PRT index (blockers, other receivers, the object
itself). Light reflected by other objects (a ground plane's bounce) is not gathered: the fit is
exact for an object alone under the distant light, and otherwise misses that light, like the
dipole problem of :func:`sushi_prt.fitting.scene.fit_problem` (direct pass only).

Common random numbers: every evaluation uses the same ``seed`` (and the walk kernel hashes its
random numbers from the seed, the point and the walk), so the image is a smooth function of
σs', σa for the simplex of :mod:`sushi_prt.fitting.search`.

Public names: :class:`WalkView`, :func:`walk_view`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from ..base.errors import InputError
from ..config.scene import Camera, Scene, world_shape
from ..runtime.lighting import index_lighting
from ..sh.transfer import boundary_view_terms
from ..surface.samples import albedo_of

__all__ = ["WalkView", "walk_view"]

log = logging.getLogger(__name__)


@dataclass(eq=False)
class WalkView:
    """The per-pixel walk model of one receiver seen by one camera (module docstring).

    ==================  ============  ==================================================
    Field               Shape         Meaning
    ==================  ============  ==================================================
    ``shapes``          tuple         every member of the PRT index, world space
    ``medium``          int           index of the receiver in ``shapes``
    ``pixels``          (Q,) int      flat pixel index (row-major) of each hit on it
    ``positions``       (Q, 3)        the hits, world space (scene units)
    ``normals``         (Q, 3)        their triangles' outward unit normals
    ``directions``      (Q, 3)        the refracted camera rays (into the medium)
    ``exit_factor``     (Q,)          F_t(η, n_f·ω_o) · tint
    ``mirror``          (H, W, 3)     the boundary's mirror reflection of the sky
    ``lighting``        (3, n²)       the SH lighting the walks' exits are lit by
    ``shape``           (H, W)        image size
    ``eta``, ``mm_per_unit``, ``sh_order``, ``walks``, ``seed``: as named
    ==================  ============  ==================================================

    Calling it as ``view(c, σs', σa)`` (per mm) gives channel ``c``'s image ``(H, W)`` without
    the mirror term: the ``ChannelModel`` of :func:`sushi_prt.fitting.search.fit_search`.
    """

    shapes: tuple
    medium: int
    pixels: np.ndarray
    positions: np.ndarray
    normals: np.ndarray
    directions: np.ndarray
    exit_factor: np.ndarray
    mirror: np.ndarray
    lighting: np.ndarray
    shape: tuple[int, int]
    eta: float
    mm_per_unit: float
    sh_order: int
    walks: int
    seed: int
    statistics: list = field(default_factory=list)  # WalkStatistics of each evaluation

    def __call__(self, c: int, sigma_s_prime: float, sigma_a: float) -> np.ndarray:
        from ..sss.walk import walk_transfer

        result = walk_transfer(
            self.shapes,
            self.medium,
            self.positions,
            self.normals,
            sigma_s=np.array([float(sigma_s_prime) * self.mm_per_unit]),
            sigma_a=np.array([float(sigma_a) * self.mm_per_unit]),
            eta=self.eta,
            sh_order=self.sh_order,
            walks=self.walks,
            seed=self.seed,
            stream=c,  # each channel its own random numbers, the same at every evaluation
            directions=self.directions,
            check=not self.statistics,  # the medium and mesh are checked at the first call
        )
        self.statistics.append(result.statistics)
        radiance = result.transfer[:, 0, :] @ self.lighting[c]  # (Q,) L_c·T
        image = np.zeros(self.shape[0] * self.shape[1])
        image[self.pixels] = self.exit_factor * radiance
        return image.reshape(self.shape)

    def with_seed(self, seed: int) -> WalkView:
        """The same view with other random numbers (an independent estimate)."""
        return WalkView(**{**self.__dict__, "seed": int(seed), "statistics": []})


def walk_view(
    scene: Scene,
    name: str,
    index: int,
    camera: Camera,
    eta: float,
    *,
    walks: int = 64,
    seed: int = 0,
) -> WalkView:
    """The :class:`WalkView` of SSS receiver ``name`` of PRT index ``index`` seen by ``camera``
    (module docstring), ``walks`` walks per pixel and channel, random numbers from ``seed``.
    Raises :class:`InputError` when the object is not visible or ``walks`` < 1."""
    from ..base.backend import mitsuba
    from ..base.mitsuba_scene import camera_rays
    from ..validate.pixels import primary_hits
    from ..validate.reference import traceable_sky

    if isinstance(walks, bool) or not isinstance(walks, (int, np.integer)) or walks < 1:
        raise InputError(f"fit: walks per pixel must be an integer >= 1, got {walks!r}")
    obj = scene.objects[name]
    material = obj.shader.receiver(index)
    receivers, blockers = scene.members(index)
    members = receivers + blockers
    medium = members.index(obj)
    shapes = tuple(world_shape(m) for m in members)
    hits = primary_hits(scene, index, camera)
    pixels = np.flatnonzero(hits.member == medium)
    if len(pixels) == 0:
        raise InputError(f"object {name!r} is not visible from the camera")
    own = shapes[medium]
    corners = own.vertices[own.faces[hits.prim[pixels]]]  # (Q, 3 corners, 3)
    positions = np.einsum("qk,qkd->qd", hits.barycentric[pixels], corners)
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    view = camera_rays(mitsuba(), camera)[1][pixels]
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    lighting = traceable_sky(index_lighting(scene, index, material.sh_order))[0].coeffs
    fresnel, mirrored = boundary_view_terms(lighting, normals, view, eta)
    cos_in = np.clip(-np.sum(normals * view, axis=1), 0.0, 1.0)
    directions = _refracted(view, normals, cos_in, eta)
    tint = float(albedo_of(obj, material).mean())  # uniform: fit_problem refuses a varying one
    width, height = camera.resolution
    mirror = np.zeros((height * width, 3))
    mirror[pixels] = mirrored
    log.info("%s: walk model over %d pixels, %d walks each", name, len(pixels), walks)
    return WalkView(
        shapes=shapes,
        medium=medium,
        pixels=pixels,
        positions=positions,
        normals=normals,
        directions=directions,
        exit_factor=fresnel * tint,
        mirror=mirror.reshape(height, width, 3),
        lighting=np.asarray(lighting, dtype=np.float64),
        shape=(height, width),
        eta=float(eta),
        mm_per_unit=float(scene.mm_per_unit),
        sh_order=int(material.sh_order),
        walks=int(walks),
        seed=int(seed),
    )


def _refracted(view: np.ndarray, normals: np.ndarray, cos_in: np.ndarray, eta: float):
    """The unit directions ``view (Q, 3)`` (towards the surface) take through a boundary of
    relative index ``eta`` with outward ``normals``; −n where the ray is totally reflected
    (η < 1; F_t = 0 there, so the walk's value does not count)."""
    tangent = (view + cos_in[:, None] * normals) / eta
    inside = 1.0 - np.sum(tangent * tangent, axis=1)
    refracted = tangent - np.sqrt(np.maximum(inside, 0.0))[:, None] * normals
    refracted[inside <= 0] = -normals[inside <= 0]
    grazing = np.sum(refracted * normals, axis=1) >= -1e-9  # a tangent ray: push it inwards
    refracted[grazing] = refracted[grazing] - 1e-6 * normals[grazing]
    return refracted / np.linalg.norm(refracted, axis=1, keepdims=True)
