"""Projection of lighting onto SH, reconstruction, and windowing against ringing.

SH signals are ``(C, order**2)`` float64 arrays: ``C`` channels (3 = RGB), coefficient index
``l*l + l + m`` (:func:`sushi_prt.sh.basis.sh_index`), basis of :mod:`sushi_prt.sh.basis`.

Public names and shapes:

- :func:`sample_sphere_quadrature` ``n_theta -> (directions (N, 3), weights (N,))``, the
  product rule Gauss–Legendre in ``z = cos(theta)`` x uniform ``phi``; exact for spherical
  polynomials of degree ``<= min(2 n_theta - 1, n_phi - 1)``.
- :func:`project_function` ``(f, order) -> (C, order**2)``; :func:`reconstruct`
  ``(coeffs (C, n*n), directions (N, 3)) -> (N, C)``.
- Lat-long maps (Mitsuba ``envmap`` convention, see :func:`latlong_directions`):
  :func:`latlong_directions` ``(H, W) -> (H, W, 3)``, :func:`latlong_solid_angles`
  ``(H, W) -> (H, W)``, :func:`project_latlong` ``(H, W, C) -> (C, n*n)``,
  :func:`project_envmap_file` ``path -> (C, n*n)``.
- Cube maps (D3D face order and orientation, see :func:`cubemap_directions`):
  :func:`cubemap_directions` ``S -> (6, S, S, 3)``, :func:`cubemap_weights`
  ``S -> (6, S, S)``, :func:`project_cubemap` ``(6, S, S, C) -> (C, n*n)``.
- Windowing: :func:`hann_window`, :func:`sinc_window` ``-> (order,)`` per-band weights,
  :func:`apply_window`, :func:`min_reconstruction` ``-> (C,)``, :func:`dering`
  ``-> (windowed (C, n*n), cutoff)``.

References: Microsoft DirectXMath ``DirectXSHD3D11.cpp`` (``SHProjectCubeMap``); Mitsuba 3
``src/emitters/envmap.cpp``; Filament ``libs/ibl/src/CubemapSH.cpp`` (``sincWindow``,
``windowSH``); P.-P. Sloan, "Stupid Spherical Harmonics (SH) Tricks" (2008) and
"Deringing Spherical Harmonics" (2017).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .basis import check_order, degrees, eval_basis

__all__ = [
    "apply_window",
    "cubemap_directions",
    "cubemap_weights",
    "dering",
    "hann_window",
    "latlong_directions",
    "latlong_solid_angles",
    "min_reconstruction",
    "order_of",
    "project_cubemap",
    "project_envmap_file",
    "project_function",
    "project_latlong",
    "reconstruct",
    "sample_sphere_quadrature",
    "sinc_window",
]

CUBE_FACES = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")
"""Cube-map face order (D3D / D3DX): index 0..5."""

DERING_CUTOFF_TOLERANCE = 1e-4
"""Relative width at which :func:`dering`'s bisection on the sinc cutoff stops."""

_CHUNK_ELEMENTS = 1 << 22  # basis values per block when projecting large images (32 MiB)
_POLISH_STARTS = 16  # lowest grid samples refined by the local search of min_reconstruction
_POLISH_MIN_STEP = 1e-8  # radians; the local search stops below this step


# --------------------------------------------------------------------------------------------
# Quadrature, projection, reconstruction
# --------------------------------------------------------------------------------------------


def sample_sphere_quadrature(
    n_theta: int, n_phi: int | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Product quadrature on the unit sphere: ``(directions (N, 3), weights (N,))``.

    ``n_theta`` Gauss–Legendre nodes in ``z = cos(theta)`` times ``n_phi`` (default
    ``2 * n_theta``) uniform azimuths ``phi_k = 2 pi (k + 1/2) / n_phi``; ``N = n_theta n_phi``,
    row-major over (theta, phi). ``sum(weights) = 4 pi``. Integrates spherical polynomials of
    degree ``<= min(2 n_theta - 1, n_phi - 1)`` exactly, so the product of two band-limited
    functions of degrees ``L1, L2`` is exact when ``n_theta > (L1 + L2) / 2`` and
    ``n_phi > L1 + L2``.
    """
    if int(n_theta) != n_theta or n_theta < 1:
        raise ValueError(f"n_theta must be a positive integer, got {n_theta!r}")
    n_theta = int(n_theta)
    n_phi = 2 * n_theta if n_phi is None else int(n_phi)
    if n_phi < 1:
        raise ValueError(f"n_phi must be a positive integer, got {n_phi!r}")
    z, w_z = np.polynomial.legendre.leggauss(n_theta)
    phi = 2.0 * math.pi * (np.arange(n_phi) + 0.5) / n_phi
    r = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    directions = np.stack(
        [
            np.outer(r, np.cos(phi)),
            np.outer(r, np.sin(phi)),
            np.repeat(z[:, None], n_phi, axis=1),
        ],
        axis=-1,
    ).reshape(-1, 3)
    weights = np.repeat(w_z * (2.0 * math.pi / n_phi), n_phi)
    return directions, weights


def project_function(
    f: Callable[[NDArray[np.float64]], ArrayLike], order: int, n_theta: int | None = None
) -> NDArray[np.float64]:
    """SH projection ``(C, order**2)`` of ``f``: directions ``(N, 3)`` -> ``(N,)`` or ``(N, C)``.

    Uses :func:`sample_sphere_quadrature` with ``n_theta`` (default ``2 * order + 2``) nodes,
    exact for ``f`` band-limited to degree ``<= n_theta + 1`` (default: ``2 order + 3``). An
    ``(N,)`` result is one channel: the output is then ``(1, order**2)``.
    """
    order = check_order(order)
    n_theta = 2 * order + 2 if n_theta is None else n_theta
    directions, weights = sample_sphere_quadrature(n_theta)
    values = np.asarray(f(directions), dtype=np.float64)
    if values.ndim == 1:
        values = values[:, None]
    if values.ndim != 2 or values.shape[0] != directions.shape[0]:
        raise ValueError(
            f"f must map ({directions.shape[0]}, 3) directions to ({directions.shape[0]},) "
            f"or ({directions.shape[0]}, C), got {values.shape}"
        )
    if not np.all(np.isfinite(values)):
        raise ValueError("f returned non-finite values")
    return (values * weights[:, None]).T @ eval_basis(directions, order)


def reconstruct(coeffs: ArrayLike, directions: ArrayLike) -> NDArray[np.float64]:
    """Evaluate SH signals ``coeffs (C, n*n)`` (or ``(n*n,)``, one channel) at ``directions
    (N, 3)``: returns ``(N, C)``."""
    c = _as_signal(coeffs)
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    return eval_basis(d, order_of(c)) @ c.T


def order_of(coeffs: ArrayLike) -> int:
    """SH order of a signal ``(..., n*n)``: ``n``; ValueError when the size is not a square."""
    size = np.shape(coeffs)[-1]
    order = math.isqrt(size)
    if order * order != size:
        raise ValueError(f"{size} coefficients is not order**2 for any SH order")
    return check_order(order)


# --------------------------------------------------------------------------------------------
# Latitude-longitude environment maps (Mitsuba's envmap convention)
# --------------------------------------------------------------------------------------------


def latlong_directions(height: int, width: int) -> NDArray[np.float64]:
    """World directions ``(H, W, 3)`` that the texels of a lat-long map show in Mitsuba.

    Mitsuba's ``envmap`` (identity ``to_world``, Y up) shows in direction
    ``d = (sin phi sin theta, cos theta, -cos phi sin theta)`` the bilinear interpolant of the
    texels at ``u = phi / (2 pi)``, ``v = theta / pi`` with **column** ``j`` centred at
    ``u = (j + 1/2) / W`` (periodic) but **row** ``i`` at ``v = i / (H - 1)``: the first row
    is the zenith (+Y), the last the nadir (-Y) (``envmap.cpp``: ``uv.y * (res.y - 1)``). So
    texel ``(i, j)`` has ``theta = pi i / (H - 1)``, ``phi = 2 pi (j + 1/2) / W``. This is not
    the cell-centre rule ``theta = pi (i + 1/2) / H``; tests check it against Mitsuba itself.
    Requires ``H >= 3``, ``W >= 2`` (as Mitsuba does).
    """
    theta, phi = _latlong_angles(height, width)
    st = np.sin(theta)[:, None]
    return np.stack(
        [
            np.sin(phi)[None, :] * st,
            np.repeat(np.cos(theta)[:, None], width, axis=1),
            -np.cos(phi)[None, :] * st,
        ],
        axis=-1,
    )


def latlong_solid_angles(height: int, width: int) -> NDArray[np.float64]:
    """Solid angle ``(H, W)`` carried by each texel of a lat-long map; sums to ``4 pi``.

    The exact integral of the texel's bilinear "hat" (the interpolation weight Mitsuba gives
    it) over the sphere: ``(2 pi / W) * int hat_i(theta) sin(theta) dtheta`` with row spacing
    ``h = pi / (H - 1)``, i.e. ``(2 pi / W) sin(theta_i) 4 sin^2(h/2) / h`` for inner rows
    and ``(2 pi / W) (1 - sin(h) / h)`` for the two pole rows.
    """
    theta, _ = _latlong_angles(height, width)
    h = math.pi / (height - 1)
    per_row = np.sin(theta) * (4.0 * math.sin(0.5 * h) ** 2 / h)
    per_row[0] = per_row[-1] = 1.0 - math.sin(h) / h
    return np.repeat((per_row * (2.0 * math.pi / width))[:, None], width, axis=1)


def project_latlong(image: ArrayLike, order: int) -> NDArray[np.float64]:
    """SH projection ``(C, order**2)`` of a lat-long map ``(H, W, C)`` or ``(H, W)`` (C = 1).

    Sum over texels of value x :func:`latlong_solid_angles` x ``Y(latlong_directions)``: the
    sky exactly as Mitsuba's ``envmap`` shows it, up to the texel-scale quadrature error of
    the bilinear interpolant (``O(h^2)``, ``h = pi / (H - 1)``: about 1e-3 of the value on
    band 2 at 65x128 for a constant map, 6e-2 at 9x16). The DC of a constant map is exact,
    ``sqrt(4 pi) value``. Works in row blocks, so 4k maps at order 30 fit in memory.
    """
    order = check_order(order)
    pixels = np.asarray(image, dtype=np.float64)
    if pixels.ndim == 2:
        pixels = pixels[..., None]
    if pixels.ndim != 3:
        raise ValueError(f"lat-long image must be (H, W, C) or (H, W), got {pixels.shape}")
    if not np.all(np.isfinite(pixels)):
        raise ValueError("lat-long image has non-finite values")
    height, width, n_channels = pixels.shape
    directions = latlong_directions(height, width).reshape(-1, 3)
    weights = latlong_solid_angles(height, width).reshape(-1)
    return _weighted_projection(pixels.reshape(-1, n_channels), weights, directions, order)


def project_envmap_file(path: str | os.PathLike, order: int) -> NDArray[np.float64]:
    """Read a lat-long EXR (Mitsuba ``envmap`` convention) and project it: ``(C, order**2)``.

    C is the file's channel count, except that an alpha channel (R, G, B, A) is dropped, as
    Mitsuba's ``envmap`` does. Raises :class:`sushi_prt.base.errors.InputError` naming the file.
    """
    from ..base.errors import InputError
    from ..base.imageio import read_exr

    image = read_exr(path)
    if image.shape[-1] == 4:
        image = image[..., :3]
    if image.shape[0] < 3 or image.shape[1] < 2:
        raise InputError(
            f"environment map is {image.shape[1]}x{image.shape[0]} texels; "
            "Mitsuba needs at least 2x3",
            file=os.fspath(path),
        )
    return project_latlong(image, order)


def _latlong_angles(height: int, width: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    if int(height) != height or int(width) != width or height < 3 or width < 2:
        raise ValueError(f"lat-long map must be at least 2x3 texels (W x H), got {width}x{height}")
    theta = math.pi * np.arange(height) / (height - 1)
    phi = 2.0 * math.pi * (np.arange(width) + 0.5) / width
    return theta, phi


# --------------------------------------------------------------------------------------------
# Cube maps (D3D face order and orientation)
# --------------------------------------------------------------------------------------------


def cubemap_directions(size: int) -> NDArray[np.float64]:
    """Unit directions ``(6, S, S, 3)`` of the texel centres of a D3D cube map, ``[face, y, x]``.

    Faces in D3D order +X, -X, +Y, -Y, +Z, -Z (:data:`CUBE_FACES`). With texel centres
    ``u = (2x + 1)/S - 1`` (x: column, left to right) and ``v = (2y + 1)/S - 1`` (y: row, top
    to bottom), the unnormalised direction per face is (``DirectXSHD3D11.cpp``,
    ``SHProjectCubeMap``; the D3D cube-addressing table)::

        +X: ( 1, -v, -u)    -X: (-1, -v,  u)
        +Y: ( u,  1,  v)    -Y: ( u, -1, -v)
        +Z: ( u, -v,  1)    -Z: (-u, -v, -1)
    """
    u, v = _cube_uv(size)
    one = np.ones_like(u)
    faces = [
        (one, -v, -u),
        (-one, -v, u),
        (u, one, v),
        (u, -one, -v),
        (u, -v, one),
        (-u, -v, -one),
    ]
    out = np.stack([np.stack(face, axis=-1) for face in faces])
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def cubemap_weights(size: int) -> NDArray[np.float64]:
    """Per-texel weights ``(6, S, S)``: ``4 / (1 + u^2 + v^2)^(3/2)`` rescaled to sum to ``4 pi``.

    The D3DX rule (``SHProjectCubeMap``): the differential solid angle at the texel centre,
    normalised so that the weights integrate a constant exactly.
    """
    u, v = _cube_uv(size)
    face = 4.0 / (1.0 + u * u + v * v) ** 1.5
    weights = np.broadcast_to(face, (6, size, size)).copy()
    return weights * (4.0 * math.pi / weights.sum())


def project_cubemap(faces: ArrayLike, order: int) -> NDArray[np.float64]:
    """SH projection ``(C, order**2)`` of a cube map ``(6, S, S, C)`` or ``(6, S, S)`` (C = 1).

    Face order and texel orientation as in :func:`cubemap_directions`, weights of
    :func:`cubemap_weights` (D3DX ``SHProjectCubeMap``).
    """
    order = check_order(order)
    pixels = np.asarray(faces, dtype=np.float64)
    if pixels.ndim == 3:
        pixels = pixels[..., None]
    if pixels.ndim != 4 or pixels.shape[0] != 6 or pixels.shape[1] != pixels.shape[2]:
        raise ValueError(f"cube map must be (6, S, S, C) or (6, S, S), got {pixels.shape}")
    if not np.all(np.isfinite(pixels)):
        raise ValueError("cube map has non-finite values")
    size, n_channels = pixels.shape[1], pixels.shape[3]
    directions = cubemap_directions(size).reshape(-1, 3)
    weights = cubemap_weights(size).reshape(-1)
    return _weighted_projection(pixels.reshape(-1, n_channels), weights, directions, order)


def _weighted_projection(
    values: NDArray[np.float64],
    weights: NDArray[np.float64],
    directions: NDArray[np.float64],
    order: int,
) -> NDArray[np.float64]:
    """``sum_k values[k] weights[k] Y(directions[k])``: ``(N, C), (N,), (N, 3) -> (C, n*n)``,
    in chunks so that the basis block stays near :data:`_CHUNK_ELEMENTS` numbers."""
    out = np.zeros((values.shape[1], order * order))
    step = max(1, _CHUNK_ELEMENTS // (order * order))
    for start in range(0, len(directions), step):
        part = slice(start, start + step)
        out += (values[part] * weights[part, None]).T @ eval_basis(directions[part], order)
    return out


def _cube_uv(size: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Texel-centre coordinates ``u[y, x]``, ``v[y, x]`` in (-1, 1), each ``(S, S)``."""
    if int(size) != size or size < 1:
        raise ValueError(f"cube face size must be a positive integer, got {size!r}")
    t = (2.0 * np.arange(size) + 1.0) / size - 1.0
    v, u = np.meshgrid(t, t, indexing="ij")
    return u, v


# --------------------------------------------------------------------------------------------
# Windowing against ringing
# --------------------------------------------------------------------------------------------


def hann_window(order: int) -> NDArray[np.float64]:
    """Hann per-band weights ``(order,)``: ``w_l = (1 + cos(pi l / order)) / 2``.

    ``w_0 = 1``, strictly decreasing, reaching 0 at ``l = order`` (the first band not kept),
    as in Sloan's "Stupid SH Tricks" with the window width set to the number of bands.
    """
    order = check_order(order)
    return 0.5 * (1.0 + np.cos(math.pi * np.arange(order) / order))


def sinc_window(order: int, cutoff: float) -> NDArray[np.float64]:
    """Filament's per-band window ``(order,)``: ``w_0 = 1``, ``w_l = sinc(l / cutoff)^4`` for
    ``l < cutoff`` and 0 beyond, with ``sinc(x) = sin(pi x) / (pi x)``.

    (Filament ``CubemapSH::sincWindow``: a sinc window scaled to ``cutoff`` bands, raised to
    the 4th power, i.e. applied four times.) ``cutoff = inf`` gives all ones.
    """
    order = check_order(order)
    if not cutoff > 0:
        raise ValueError(f"cutoff must be > 0, got {cutoff!r}")
    ls = np.arange(order, dtype=np.float64)
    if math.isinf(cutoff):
        return np.ones(order)
    x = math.pi * ls / cutoff
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(ls == 0, 1.0, (np.sin(x) / np.where(ls == 0, 1.0, x)) ** 4)
    return np.where(ls >= cutoff, 0.0, w)


def apply_window(coeffs: ArrayLike, weights: ArrayLike) -> NDArray[np.float64]:
    """Scale every coefficient of band ``l`` by ``weights[l]``: ``(C, n*n)`` (or ``(n*n,)``),
    ``weights (n,)`` -> same shape as ``coeffs``."""
    c = np.asarray(coeffs, dtype=np.float64)
    order = order_of(c)
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (order,):
        raise ValueError(f"window must have shape ({order},) for SH order {order}, got {w.shape}")
    return c * w[degrees(order)]


def min_reconstruction(coeffs: ArrayLike, n_theta: int | None = None) -> NDArray[np.float64]:
    """Per-channel minimum ``(C,)`` of the reconstruction of ``coeffs (C, n*n)`` over the sphere.

    Dense product grid (:func:`sample_sphere_quadrature`, ``n_theta`` default ``2 n + 16``)
    followed by a local pattern search from the lowest grid samples, so the value is the
    true minimum to about 1e-12 relative, not just the grid's.
    """
    c = _as_signal(coeffs)
    return _MinFinder(order_of(c), n_theta).minimum(c)


def dering(coeffs: ArrayLike, n_theta: int | None = None) -> tuple[NDArray[np.float64], float]:
    """Window ``coeffs (C, n*n)`` with the weakest sinc window that makes them non-negative.

    Returns ``(windowed (C, n*n), cutoff)``. If the reconstruction is already >= 0 everywhere
    (:func:`min_reconstruction`) the input is returned unchanged with ``cutoff = inf``.
    Otherwise the largest :func:`sinc_window` cutoff for which every channel's minimum is
    >= 0 is found by bisection (to :data:`DERING_CUTOFF_TOLERANCE` relative) and that one
    window is applied to all channels (so colours do not shift band by band; this is the
    per-channel minimum of Filament's per-channel cutoffs). Raises ValueError when a
    channel's mean (DC) is negative, since no window can fix that.
    """
    c = _as_signal(coeffs)
    order = order_of(c)
    finder = _MinFinder(order, n_theta)

    def non_negative(cutoff: float) -> bool:
        return bool(np.all(finder.minimum(apply_window(c, sinc_window(order, cutoff))) >= 0.0))

    if np.all(finder.minimum(c) >= 0.0):
        return c.copy(), math.inf
    if np.any(c[:, 0] < 0.0):
        raise ValueError(f"cannot dering: channel(s) {np.flatnonzero(c[:, 0] < 0)} have DC < 0")
    lo = 1.0  # keeps band 0 only: non-negative since DC >= 0
    hi = 2.0 * order
    while non_negative(hi):  # raw is negative, so some large cutoff must fail
        lo, hi = hi, 2.0 * hi
        if hi > 1e6:
            return apply_window(c, sinc_window(order, lo)), lo
    while hi - lo > DERING_CUTOFF_TOLERANCE * lo:
        mid = 0.5 * (lo + hi)
        if non_negative(mid):
            lo = mid
        else:
            hi = mid
    return apply_window(c, sinc_window(order, lo)), lo


class _MinFinder:
    """Minimum over the sphere of SH signals of one order: grid, then local pattern search.

    The grid basis ``(N, n*n)`` is computed once, so repeated calls (bisection) are cheap.
    """

    def __init__(self, order: int, n_theta: int | None):
        self.order = order
        n_theta = 2 * order + 16 if n_theta is None else n_theta
        self.directions, _ = sample_sphere_quadrature(n_theta)
        self.basis = eval_basis(self.directions, order)
        self.step = math.pi / n_theta
        offsets = np.array([(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)], dtype=np.float64)
        self.offsets = offsets  # (9, 2); index 4 is the centre (0, 0)

    def minimum(self, coeffs: NDArray[np.float64]) -> NDArray[np.float64]:
        values = self.basis @ coeffs.T  # (N, C)
        out = np.empty(coeffs.shape[0])
        for k in range(coeffs.shape[0]):
            starts = np.argsort(values[:, k])[:_POLISH_STARTS]
            out[k] = min(float(values[starts[0], k]), self._polish(coeffs[k], starts))
        return out

    def _polish(self, coeffs: NDArray[np.float64], starts: NDArray[np.int64]) -> float:
        """Compass search on the sphere from ``starts``; returns the lowest value found."""
        p = self.directions[starts].copy()  # (K, 3)
        step = np.full(len(p), self.step)
        best = eval_basis(p, self.order) @ coeffs
        while np.any(step > _POLISH_MIN_STEP):
            t1, t2 = _tangent_frame(p)
            cand = p[:, None, :] + step[:, None, None] * (
                self.offsets[None, :, :1] * t1[:, None, :]
                + self.offsets[None, :, 1:] * t2[:, None, :]
            )
            cand /= np.linalg.norm(cand, axis=-1, keepdims=True)
            vals = eval_basis(cand, self.order) @ coeffs  # (K, 9)
            pick = np.argmin(vals, axis=1)
            rows = np.arange(len(p))
            moved = vals[rows, pick] < best  # strictly better, so flat regions shrink the step
            p = np.where(moved[:, None], cand[rows, pick], p)
            best = np.where(moved, vals[rows, pick], best)
            step = np.where(moved, step, 0.5 * step)
        return float(best.min())


def _tangent_frame(p: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Two unit tangents ``(K, 3)`` orthogonal to unit vectors ``p (K, 3)`` and each other."""
    helper = np.where(np.abs(p[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t1 = np.cross(p, helper)
    t1 /= np.linalg.norm(t1, axis=-1, keepdims=True)
    return t1, np.cross(p, t1)


def _as_signal(coeffs: ArrayLike) -> NDArray[np.float64]:
    """``coeffs`` as a ``(C, n*n)`` float64 array (a 1-D vector is one channel)."""
    c = np.asarray(coeffs, dtype=np.float64)
    if c.ndim == 1:
        c = c[None, :]
    if c.ndim != 2:
        raise ValueError(f"SH signal must be (C, order**2), got shape {c.shape}")
    order_of(c)
    return c
