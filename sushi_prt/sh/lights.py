"""Analytic and image-based lights as SH lighting signals (D3DX / DirectXSH normalisation).

Every light function returns an RGB SH signal ``(3, order**2)`` float64 (index ``l*l+l+m``),
the radiance arriving from each direction, in the basis of :mod:`sushi_prt.sh.basis`. Exit
radiance of an unoccluded diffuse point with albedo 1 and normal ``n`` is then
``sum_lm L_lm A_l Y_lm(n) / pi`` (``A_l`` = :func:`~sushi_prt.sh.basis.convolution_weights`).

Normalisations (read from DirectXMath ``SHMath/DirectXSH.cpp``):

- :func:`directional_light`: ``pi Y(d) colour / sum_{l<order} z_l Y_l0(pole)``; the sum runs
  over all bands present, so the exit radiance at a point with normal ``d`` is exactly
  ``colour`` at every order (DirectXSH's ``CosWtInt`` is the same sum, for orders 2..6).
- :func:`cone_light`: the exact projection of a cap of half-angle ``a`` with radiance
  ``colour / sin^2(min(a, pi/2))`` (``XMSHEvalConeLight``). With that radiance the *exact*
  exit radiance under the cone's axis is ``colour`` for ``a <= pi/2``; the order-n
  truncation is not renormalised. As ``a -> 0`` the signal tends to ``pi Y(d) colour``, the
  directional light times ``sum z_l Y_l0(pole)`` (1.0625 at order 3); DirectXSH jumps to its
  directional light below 1e-4 rad, this module does not (the limit stays continuous).
- :func:`sphere_light`: a cap of half-angle ``asin(r / |p|)`` with radiance ``colour``, no
  normalisation (``XMSHEvalSphericalLight``): ``sin^2(a)`` times the cone light of that angle.
- :func:`hemisphere_light`: exact (default) the two-colour step, ``top`` where ``s.d > 0``,
  ``bottom`` elsewhere, projected to all bands (exit radiance at the pole with top = 1,
  bottom = 0 is exactly 1 from order 2 on). ``d3dx_compatible=True`` gives
  ``XMSHEvalHemisphereLight``: bands 0 and 1 only, both the exact projection of the
  linear-in-``s.d`` blend ``avg + (top - avg) s.d`` times 1.5 — equivalently band 1 of the
  step exactly and band 0 at 1.5x (pole exit radiance 1.25, not 1).
- :func:`environment_light`: projection of a lat-long map (Mitsuba ``envmap`` convention,
  :func:`~sushi_prt.sh.projection.project_latlong`) times ``intensity``.

Cap integrals ``int_cap Y_l0 = 2 pi N_l int_{cos a}^1 P_l(t) dt`` are computed by
Gauss–Legendre quadrature on ``[cos a, 1]`` with ``1 - cos a = 2 sin^2(a/2)``, which stays
accurate for tiny angles (the closed form ``(P_{l-1} - P_{l+1}) / (2l+1)`` cancels).

Scene files describe lights as tables, built by :func:`light_from_dict` into a :class:`Light`;
:func:`sum_lights` adds the signals of a light group into one.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import eval_legendre

from .basis import check_order, convolution_weights, eval_basis, n_coeffs, zonal_rotate
from .projection import project_envmap_file, project_latlong

__all__ = [
    "cap_zonal",
    "cone_light",
    "directional_light",
    "environment_light",
    "hemisphere_light",
    "sphere_light",
    "sum_lights",
]

_CAP_NODES = 32  # Gauss–Legendre nodes of the cap integral: exact for P_l up to l = 63


# --------------------------------------------------------------------------------------------
# Light functions
# --------------------------------------------------------------------------------------------


def directional_light(direction: ArrayLike, colour: ArrayLike, order: int) -> NDArray[np.float64]:
    """Directional light ``(3, order**2)`` from unit-ised ``direction`` (towards the light).

    ``pi Y(d) colour / sum_{l<order} z_l Y_l0(pole)``: a diffuse albedo-1 point with normal
    ``d`` then has exit radiance exactly ``colour`` (``XMSHEvalDirectionalLight``).
    """
    order = check_order(order)
    d = _unit(direction, "direction")
    rgb = _rgb(colour, "colour")
    ls = np.arange(order)
    cos_weight = float(np.sum(convolution_weights(order) * (2 * ls + 1) / (4.0 * math.pi)))
    return rgb[:, None] * (math.pi / cos_weight) * eval_basis(d, order)[None, :]


def cone_light(
    direction: ArrayLike, half_angle: float, colour: ArrayLike, order: int
) -> NDArray[np.float64]:
    """Uniform cone light ``(3, order**2)``: ``half_angle`` (radians, (0, pi]) about ``direction``.

    Radiance ``colour / sin^2(min(half_angle, pi/2))`` inside the cap (``XMSHEvalConeLight``),
    so the exact exit radiance of a diffuse albedo-1 point facing the cone is ``colour``.
    """
    order = check_order(order)
    if not 0.0 < half_angle <= math.pi:
        raise ValueError(f"cone half_angle must be in (0, pi] radians, got {half_angle!r}")
    d = _unit(direction, "direction")
    rgb = _rgb(colour, "colour")
    norm = 1.0 / math.sin(min(half_angle, 0.5 * math.pi)) ** 2
    return rgb[:, None] * (norm * zonal_rotate(cap_zonal(half_angle, order), d))[None, :]


def sphere_light(
    position: ArrayLike, radius: float, colour: ArrayLike, order: int
) -> NDArray[np.float64]:
    """Spherical light ``(3, order**2)`` of ``radius`` centred at ``position`` (relative to the
    receiver), seen as a cap of half-angle ``asin(radius / |position|)`` with radiance
    ``colour`` (``XMSHEvalSphericalLight``, no normalisation). ValueError when the receiver
    is inside or on the sphere.
    """
    order = check_order(order)
    p = np.asarray(position, dtype=np.float64)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"position must be 3 finite numbers, got {position!r}")
    if not (math.isfinite(radius) and radius > 0.0):
        raise ValueError(f"sphere radius must be > 0, got {radius!r}")
    dist = float(np.linalg.norm(p))
    if dist <= radius:
        raise ValueError(
            f"the receiver is inside the sphere light (distance {dist:g} <= radius {radius:g})"
        )
    half_angle = math.asin(radius / dist)
    rgb = _rgb(colour, "colour")
    return rgb[:, None] * zonal_rotate(cap_zonal(half_angle, order), p / dist)[None, :]


def hemisphere_light(
    direction: ArrayLike,
    top_colour: ArrayLike,
    bottom_colour: ArrayLike,
    order: int,
    *,
    d3dx_compatible: bool = False,
) -> NDArray[np.float64]:
    """Two-colour sky ``(3, order**2)``: ``top_colour`` towards ``direction``, ``bottom_colour``
    away from it.

    Default: exact projection of the step (top where ``s.d > 0``) to all bands.
    ``d3dx_compatible=True``: ``XMSHEvalHemisphereLight``'s values, bands 0-1 only, band 0
    1.5x the exact one, higher bands 0 (see the module docstring).
    """
    order = check_order(order)
    d = _unit(direction, "direction")
    top = _rgb(top_colour, "top_colour")
    bottom = _rgb(bottom_colour, "bottom_colour")
    if d3dx_compatible:
        avg = 0.5 * (top + bottom)
        out = np.zeros((3, n_coeffs(order)))
        y = eval_basis(d, min(order, 2))
        out[:, 0] = 1.5 * 4.0 * math.pi * avg * y[0]  # (avg 2 sqrt(pi)) 1.5 (2 sqrt(pi)) Y_00
        if order > 1:
            out[:, 1:4] = (1.5 * 4.0 * math.pi / 3.0 * (top - avg))[:, None] * y[None, 1:4]
        return out
    uniform = np.zeros(order)
    uniform[0] = 2.0 * math.sqrt(math.pi)  # zonal coefficients of the constant 1
    cap = cap_zonal(0.5 * math.pi, order)
    return (
        bottom[:, None] * zonal_rotate(uniform, d)[None, :]
        + (top - bottom)[:, None] * zonal_rotate(cap, d)[None, :]
    )


def environment_light(
    path_or_image: str | os.PathLike | ArrayLike, order: int, intensity: float = 1.0
) -> NDArray[np.float64]:
    """Lat-long environment map (EXR path or ``(H, W, C)`` array, Mitsuba ``envmap``
    convention) projected to ``(3, order**2)`` and scaled by ``intensity``.

    One channel is used for R, G and B; an alpha channel is dropped.
    """
    order = check_order(order)
    if not (math.isfinite(intensity) and intensity >= 0.0):
        raise ValueError(f"intensity must be finite and >= 0, got {intensity!r}")
    if isinstance(path_or_image, str | os.PathLike):
        coeffs = project_envmap_file(path_or_image, order)
    else:
        image = np.asarray(path_or_image, dtype=np.float64)
        if image.ndim == 3 and image.shape[-1] == 4:
            image = image[..., :3]
        coeffs = project_latlong(image, order)
    if coeffs.shape[0] == 1:
        coeffs = np.repeat(coeffs, 3, axis=0)
    if coeffs.shape[0] != 3:
        raise ValueError(f"environment map must have 1, 3 or 4 channels, got {coeffs.shape[0]}")
    return coeffs * intensity


def sum_lights(lights: Iterable[ArrayLike], order: int | None = None) -> NDArray[np.float64]:
    """Sum of SH lighting signals ``(3, n*n)`` (or objects with a ``coeffs`` signal,
    such as :class:`sushi_prt.config.lights.Light`): a light group's one
    signal. ``order`` is needed only to sum an empty group (giving zeros)."""
    signals = [
        np.asarray(getattr(x, "coeffs", x), dtype=np.float64) for x in lights
    ]
    if not signals:
        if order is None:
            raise ValueError("sum_lights of no lights needs order= to know the shape")
        return np.zeros((3, n_coeffs(order)))
    shape = signals[0].shape
    for k, s in enumerate(signals):
        if s.shape != shape or s.ndim != 2 or s.shape[0] != 3:
            raise ValueError(f"light {k} has shape {s.shape}; all must be (3, order**2) = {shape}")
    if order is not None and shape[1] != n_coeffs(order):
        raise ValueError(f"lights have {shape[1]} coefficients, not order {order}'s {order**2}")
    return np.sum(signals, axis=0)


def cap_zonal(half_angle: float, order: int) -> NDArray[np.float64]:
    """Zonal coefficients ``(order,)`` of the indicator of the cap ``theta <= half_angle`` about +z:
    ``int_cap Y_l0 = 2 pi sqrt((2l+1)/(4 pi)) int_{cos a}^1 P_l(t) dt`` (DirectXSH's
    ``ComputeCapInt``, all orders)."""
    order = check_order(order)
    if not 0.0 <= half_angle <= math.pi:
        raise ValueError(f"cap half_angle must be in [0, pi], got {half_angle!r}")
    one_minus_c = 2.0 * math.sin(0.5 * half_angle) ** 2  # 1 - cos(a), no cancellation
    nodes, weights = np.polynomial.legendre.leggauss(_CAP_NODES)
    t = 1.0 - 0.5 * one_minus_c * (1.0 - nodes)  # maps [-1, 1] onto [cos a, 1]
    ls = np.arange(order)
    integrals = 0.5 * one_minus_c * (eval_legendre(ls[:, None], t[None, :]) @ weights)
    return 2.0 * math.pi * np.sqrt((2 * ls + 1) / (4.0 * math.pi)) * integrals


# --------------------------------------------------------------------------------------------
# Scene-file lights
# --------------------------------------------------------------------------------------------


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


def _unit(vector: ArrayLike, what: str) -> NDArray[np.float64]:
    v = np.asarray(vector, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{what} must be 3 finite numbers, got {vector!r}")
    norm = float(np.linalg.norm(v))
    if norm == 0.0:
        raise ValueError(f"{what} must not be the zero vector")
    return v / norm


def _rgb(colour: ArrayLike, what: str) -> NDArray[np.float64]:
    c = np.asarray(colour, dtype=np.float64)
    if c.ndim == 0:
        c = np.repeat(c, 3)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise ValueError(f"{what} must be 3 finite numbers (or one, for grey), got {colour!r}")
    return c


