"""Run-time albedo: the diffuse reflectance shading multiplies in where a set's transfer leaves it
out.

Which sets leave their own ρ out is decided at bake time by one rule,
:func:`sushi_prt.sh.transfer.albedo_at_runtime` (mono, opaque receivers: D3DX's
``MultiplyAlbedo`` off), and recorded in the set's ``meta["settings"]["albedo"]``; their exit
radiance is R = ρ_rgb (L·T). This module says where ρ_rgb comes from, for every consumer of baked
transfer (relight, the report, export, and the runtime scene and viewer to come):

- a literal or an artist variable (the scene's override included): one linear RGB;
- ``VertexColor``: the mesh's vertex colours (linear), interpolated like any vertex attribute;
- an albedo texture: the map itself, at its own resolution, sampled bilinearly (edge texels
  clamped, as the bake samples it) through the UVs the bake read it with — the mesh's UVs for
  vertex-target sets, the set's texel layout for texel-target sets. It is never resampled to
  the transfer's texel grid first: a texel-target radiance image is made at the finer of the
  two resolutions (:func:`shade_texel_image`).

Shapes: ``corners (N, 3)`` mesh vertex indices of the triangle a point lies in, ``weights
(N, 3)`` its barycentric coordinates, ``uvs (N, 2)`` its texture coordinates; every ρ returned
is ``(N, 3) float64`` linear RGB, finite and >= 0.

Public names: :class:`RuntimeAlbedo`, :func:`runtime_albedo`, :func:`shade_texel_image`,
:func:`resample_image`, :func:`grid_centres`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..baking.store import TransferSet
from ..base.errors import SceneError
from ..config.scene import Scene
from ..sh.transfer import set_albedo_at_runtime
from ..surface import texel, textures
from ..surface.samples import Albedo, resolve_albedo

__all__ = [
    "RuntimeAlbedo",
    "grid_centres",
    "resample_image",
    "runtime_albedo",
    "shade_texel_image",
]


@dataclass(frozen=True, eq=False)
class RuntimeAlbedo:
    """The RGB albedo shading multiplies into a set's L·T (module docstring).

    ``albedo`` is the material's resolved ``DiffuseCoef`` (kind ``"constant"``,
    ``"vertex_color"`` or ``"texture"``); ``vertex_colors (V, 3)`` the mesh's colours for
    ``"vertex_color"``; ``uv`` names the UVs a texture is read through (``"mesh"`` or
    ``"layout"``)."""

    albedo: Albedo
    vertex_colors: np.ndarray | None = None
    uv: str = "mesh"

    @property
    def kind(self) -> str:
        return self.albedo.kind

    @property
    def texture(self) -> textures.Texture | None:
        """The albedo map at its own resolution (kind ``"texture"``), else None."""
        return self.albedo.texture

    def at(
        self, corners: np.ndarray | None, weights: np.ndarray | None, uvs: np.ndarray | None
    ) -> np.ndarray:
        """ρ ``(N, 3)`` at surface points: a constant needs only the count (from whichever of
        ``corners`` / ``uvs`` is given), vertex colours ``corners`` and ``weights``, a texture
        ``uvs`` (bilinear at its own resolution)."""
        if self.kind == "texture":
            return textures.albedo_from_texture(self.texture, np.asarray(uvs, dtype=np.float64))
        if self.kind == "vertex_color":
            corners = np.asarray(corners, dtype=np.int64)
            return np.einsum("nk,nkc->nc", np.asarray(weights), self.vertex_colors[corners])
        count = len(corners if corners is not None else uvs)
        return np.broadcast_to(np.asarray(self.albedo.rgb, dtype=np.float64), (count, 3))

    def at_vertices(self, mesh) -> np.ndarray:
        """ρ ``(V, 3)`` at the mesh's own vertices (a texture read through the mesh's UVs), as
        the bake's vertex samples take it."""
        count = len(mesh.vertices)
        corners = np.repeat(np.arange(count)[:, None], 3, axis=1)
        weights = np.broadcast_to([1.0, 0.0, 0.0], (count, 3))
        return self.at(corners, weights, mesh.uvs)

    def at_texels(self, samples: texel.TexelSamples, layout: dict) -> np.ndarray:
        """ρ ``(T, 3)`` at the texel centres of a texel-target set's ``layout`` (the store's
        arrays), as the bake's texel samples take it."""
        vmap = np.asarray(layout["layout_vmap"], dtype=np.int64)
        faces = np.asarray(layout["layout_faces"], dtype=np.int64)
        corners = vmap[faces[samples.face]]
        return self.at(corners, samples.barycentric, texel.texel_centers(samples))


def runtime_albedo(scene: Scene, ts: TransferSet) -> RuntimeAlbedo | None:
    """The albedo shading multiplies into set ``ts``'s L·T, or None when its ρ is inside the
    transfer (Spectral(1) and SSS(1) sets, and sets saved before the flag existed)."""
    if not set_albedo_at_runtime(ts.meta["settings"]):
        return None
    obj = scene.objects.get(ts.object)
    if obj is None:
        raise SceneError(f"transfer set of {ts.object!r}: no such object in scene {scene.name!r}")
    material = obj.shader.receiver(ts.prt_index)
    textured = ts.layout is not None
    albedo = resolve_albedo(obj, material, need_uvs=not textured)
    colors = None
    if albedo.kind == "vertex_color":
        colors = np.asarray(obj.mesh.colors, dtype=np.float64)
    return RuntimeAlbedo(albedo, colors, "layout" if textured else "mesh")


def shade_texel_image(
    radiance: np.ndarray, albedo: RuntimeAlbedo, resolution: tuple[int, int] | None = None
) -> np.ndarray:
    """ρ (L·T) over a texel-target set's UV layout for an albedo map, without resampling the map
    to the transfer's grid: the (dilated) L·T image ``radiance (H, W, 3)`` is sampled bilinearly
    (as relight samples its images) at the texel centres of an image of ``resolution`` (W', H')
    and multiplied by the map sampled there. The default resolution is the finer of the two in
    each axis, so a map at least as fine as the transfer is used at its own texels exactly.
    Returns ``(H', W', 3) float64``."""
    tex = albedo.texture
    if tex is None:
        raise ValueError("shade_texel_image needs an albedo texture")
    height, width = radiance.shape[:2]
    if resolution is None:
        resolution = (max(width, tex.resolution[0]), max(height, tex.resolution[1]))
    light = resample_image(radiance, resolution).reshape(-1, radiance.shape[2])
    rho = albedo.at(None, None, grid_centres(resolution))
    return (light * rho).reshape(resolution[1], resolution[0], 3)


def resample_image(image: np.ndarray, resolution: tuple[int, int]) -> np.ndarray:
    """``image (H, W, K)`` bilinearly at the texel centres of a ``resolution`` (W', H') grid:
    ``(H', W', K) float64`` (the image itself when the resolutions are equal)."""
    height, width, channels = np.asarray(image).shape
    w2, h2 = (int(v) for v in resolution)
    if (width, height) == (w2, h2):
        return np.asarray(image, dtype=np.float64)
    tex = textures.Texture(image=np.asarray(image, dtype=np.float32), name="radiance")
    return textures.sample_bilinear(tex, grid_centres((w2, h2))).reshape(h2, w2, channels)


def grid_centres(resolution: tuple[int, int]) -> np.ndarray:
    """UVs ``(H·W, 2)`` of the texel centres of a ``resolution`` (W, H) image, row by row from
    the top (the texture convention of :mod:`sushi_prt.surface.textures`)."""
    width, height = (int(v) for v in resolution)
    xs, ys = np.meshgrid(np.arange(width), np.arange(height))
    return np.column_stack([(xs.ravel() + 0.5) / width, 1.0 - (ys.ravel() + 0.5) / height])
