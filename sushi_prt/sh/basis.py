"""Real spherical-harmonic basis: indexing, evaluation, rotation and clamped-cosine zonal lobes.

Convention (D3DX / DirectXSH, identical to Dr.Jit's ``dr.sh_eval``): real orthonormal SH with
the Condon–Shortley phase, so ``Y_1,-1 = -0.4886 y``, ``Y_1,0 = +0.4886 z``,
``Y_1,1 = -0.4886 x``; ``m > 0`` varies as ``cos(m phi)``, ``m < 0`` as ``sin(|m| phi)``.
Coefficient ``(l, m)`` sits at index ``l*l + l + m`` (computed only in :func:`sh_index`).
"SH order n" means ``n*n`` coefficients, degrees ``l = 0 .. n-1``; orders 1..:data:`SH_MAX_ORDER`
are supported.

Public names and shapes:

- :data:`SH_MAX_ORDER` (30); :func:`sh_index` ``(l, m) -> int``; :func:`n_coeffs`
  ``order -> order**2``; :func:`check_order` (``ValueError`` unless an int in 1..30);
  :func:`degrees` ``order -> (order**2,) int64``, the degree ``l`` of each coefficient.
- :func:`eval_basis` ``directions (..., 3) -> (..., order**2)`` in the input's float dtype
  (float32 stays float32, float64 stays float64, anything else becomes float64).
- :func:`eval_basis_generic` ``(x, y, z, order) -> list`` of ``order**2`` arrays, written with
  ``+ - *`` and Python-float constants only, so it runs on numpy arrays and on Dr.Jit arrays
  inside traced kernels and symbolic loops. :func:`eval_basis_drjit` ``(d, order) -> list``
  for a Dr.Jit 3-vector: ``dr.sh_eval`` up to order 10, :func:`eval_basis_generic` beyond.
- :func:`rotation_matrix` ``(R (3, 3), order) -> (order**2, order**2) float64``, block diagonal
  by band, orthogonal, with ``eval_basis(R @ d) @ (M @ c) == eval_basis(d) @ c``.
- :func:`convolution_weights` ``order -> (order,)`` Funk–Hecke weights ``A_l`` of
  ``max(t, 0)``; :func:`zonal_clamped_cosine` ``order -> (order,)`` zonal coefficients
  ``z_l = A_l sqrt((2l+1)/(4 pi))``; :func:`clamped_cosine_projection`
  ``normals (..., 3) -> (..., order**2)``; :func:`zonal_rotate`
  ``(zonal (order,), direction (3,)) -> (order**2,)``.

Evaluation uses a Cartesian recurrence of normalised "sin-divided" associated Legendre terms
``N_lm`` (polynomials in ``z``; no factorials, no trigonometry), which stays accurate in float32
up to degree 29 (about 1e-5 absolute against float64):

    N_00 = 1/sqrt(4 pi),  N_mm = -sqrt((2m+1)/(2m)) N_{m-1,m-1},  N_{m+1,m} = sqrt(2m+3) z N_mm,
    N_lm = a_lm z N_{l-1,m} - b_lm N_{l-2,m},
    a_lm = sqrt((4l^2-1)/(l^2-m^2)),  b_lm = sqrt(((l-1)^2-m^2)(2l+1)/((2l-3)(l^2-m^2))),
    c_m = x c_{m-1} - y s_{m-1},  s_m = x s_{m-1} + y c_{m-1}  (c_0 = 1, s_0 = 0),
    Y_l0 = N_l0,  Y_lm = sqrt(2) N_lm c_m,  Y_l,-m = sqrt(2) N_lm s_m.

For a non-unit input of length r the result is ``r**l Y_lm(d / r)``; callers pass unit vectors.

References: Microsoft DirectXMath ``DirectXSH.cpp``; P.-P. Sloan, "Stupid Spherical Harmonics
(SH) Tricks" (2008); J. Ivanic and K. Ruedenberg, J. Phys. Chem. 100 (1996) 6342 and errata
J. Phys. Chem. A 102 (1998) 9099; google/spherical-harmonics (``sh/spherical_harmonics.cc``);
R. Ramamoorthi and P. Hanrahan, "An Efficient Representation for Irradiance Environment Maps"
(2001) for the clamped-cosine weights.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache
from numbers import Integral
from typing import Any, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "SH_MAX_ORDER",
    "check_order",
    "clamped_cosine_projection",
    "convolution_weights",
    "degrees",
    "eval_basis",
    "eval_basis_drjit",
    "eval_basis_generic",
    "n_coeffs",
    "rotation_matrix",
    "sh_index",
    "zonal_clamped_cosine",
    "zonal_rotate",
]

SH_MAX_ORDER = 30
"""Highest supported SH order (degrees 0..29, 900 coefficients)."""

DRJIT_SH_EVAL_MAX_ORDER = 10
"""``dr.sh_eval`` is correct up to degree 9 (order 10); beyond, the generic recurrence is used."""

ROTATION_TOLERANCE = 1e-6
"""How far ``R R^T`` may be from the identity, and ``det R`` from 1, in :func:`rotation_matrix`."""

_T = TypeVar("_T")


# --------------------------------------------------------------------------------------------
# Indexing
# --------------------------------------------------------------------------------------------


def sh_index(l: int, m: int) -> int:  # noqa: E741  (l is the standard name of the degree)
    """Flat index ``l*l + l + m`` of coefficient ``(l, m)``, ``l >= 0``, ``|m| <= l``."""
    if l < 0 or abs(m) > l:
        raise ValueError(f"no SH coefficient (l={l}, m={m}): need l >= 0 and |m| <= l")
    return l * l + l + m


def check_order(order: Any) -> int:
    """Return ``order`` as an int if it is an integer in 1..SH_MAX_ORDER, else raise ValueError."""
    if isinstance(order, bool) or not isinstance(order, Integral):
        raise ValueError(f"SH order must be an integer in 1..{SH_MAX_ORDER}, got {order!r}")
    if not 1 <= order <= SH_MAX_ORDER:
        raise ValueError(f"SH order must be in 1..{SH_MAX_ORDER}, got {order!r}")
    return int(order)


def n_coeffs(order: int) -> int:
    """Number of coefficients of SH order ``order``: ``order**2``."""
    order = check_order(order)
    return order * order


def degrees(order: int) -> NDArray[np.int64]:
    """Degree ``l`` of each coefficient of SH order ``order``, shape ``(order**2,)``."""
    order = check_order(order)
    out = np.empty(n_coeffs(order), dtype=np.int64)
    for l in range(order):  # noqa: E741
        out[sh_index(l, -l) : sh_index(l, l) + 1] = l
    return out


# --------------------------------------------------------------------------------------------
# Evaluation
# --------------------------------------------------------------------------------------------


def eval_basis_generic(x: _T, y: _T, z: _T, order: int) -> list[_T]:
    """SH basis at ``(x, y, z)`` as a list of ``order**2`` arrays, index ``l*l + l + m``.

    Uses only ``+``, ``-``, ``*`` and Python-float constants, so ``x, y, z`` may be numpy
    arrays (the result keeps their dtype) or Dr.Jit arrays (e.g. ``mi.Float``), also inside
    traced kernels and symbolic loops. ``x, y, z`` should be the components of unit vectors.
    """
    order = check_order(order)
    diag, a_coef, b_coef = _legendre_constants(order)
    out: list[Any] = [None] * n_coeffs(order)
    cos_m: Any = None  # c_m = Re((x + i y)^m); None stands for c_0 = 1
    sin_m: Any = None  # s_m = Im((x + i y)^m); None stands for s_0 = 0
    for m in range(order):
        # --- azimuthal factors c_m, s_m -------------------------------------------------
        if m == 1:
            cos_m, sin_m = x, y
        elif m > 1:
            cos_m, sin_m = x * cos_m - y * sin_m, x * sin_m + y * cos_m
        # --- Legendre terms of column m (sqrt(2) folded into the constant for m > 0) ----
        prev2: Any = None  # Q_{l-2,m}
        prev1: Any = diag[m]  # Q_{m,m}, a Python float
        for l in range(m, order):  # noqa: E741
            if l == m + 1:
                prev2, prev1 = prev1, (a_coef[m][l] * prev1) * z
            elif l > m + 1:
                prev2, prev1 = prev1, a_coef[m][l] * z * prev1 - b_coef[m][l] * prev2
            if m == 0:
                # Q_00 is a constant: make it an array of the input's kind and shape.
                out[sh_index(l, 0)] = prev1 if l > 0 else z * 0.0 + prev1
            else:
                out[sh_index(l, m)] = prev1 * cos_m
                out[sh_index(l, -m)] = prev1 * sin_m
    return out


def eval_basis(directions: ArrayLike, order: int) -> NDArray[np.floating]:
    """SH basis at unit ``directions`` ``(..., 3)`` -> ``(..., order**2)``, index ``l*l+l+m``.

    Computes in the input's float dtype (float32 or float64; other dtypes become float64), so a
    float32 call measures float32 error. A single direction ``(3,)`` gives ``(order**2,)``.
    """
    order = check_order(order)
    d = np.asarray(directions)
    if d.dtype not in (np.float32, np.float64):
        d = d.astype(np.float64)
    if d.ndim == 0 or d.shape[-1] != 3:
        raise ValueError(f"directions must have shape (..., 3), got {d.shape}")
    columns = eval_basis_generic(d[..., 0], d[..., 1], d[..., 2], order)
    return np.stack(columns, axis=-1)


def eval_basis_drjit(d: Any, order: int) -> list[Any]:
    """SH basis of a Dr.Jit 3-vector ``d`` (has ``.x .y .z``) as a list of ``order**2`` arrays.

    ``dr.sh_eval`` up to order 10 (it is correct to degree 9 only), the generic recurrence
    beyond; both agree to float32 rounding. Every entry has the width of ``d`` (``Y_00``
    included). Safe inside traced kernels and symbolic loops.
    """
    order = check_order(order)
    if order <= DRJIT_SH_EVAL_MAX_ORDER:
        import drjit as dr  # lazily: this module imports without Dr.Jit

        out = list(dr.sh_eval(d, order - 1))
        out[0] = d.z * 0.0 + out[0]  # sh_eval returns Y_00 as a width-1 literal: broadcast
        return out
    return eval_basis_generic(d.x, d.y, d.z, order)


@lru_cache(maxsize=SH_MAX_ORDER)
def _legendre_constants(
    order: int,
) -> tuple[tuple[float, ...], tuple[tuple[float, ...], ...], tuple[tuple[float, ...], ...]]:
    """Python-float constants of the recurrence: ``Q_mm`` and ``a_lm``, ``b_lm`` per column m.

    ``Q_lm = N_lm`` for ``m = 0`` and ``sqrt(2) N_lm`` for ``m > 0``; ``a[m][m+1]`` holds
    ``sqrt(2m+3)``, the factor of ``Q_{m+1,m} = sqrt(2m+3) z Q_mm``.
    """
    diag = []
    n_mm = 1.0 / math.sqrt(4.0 * math.pi)
    for m in range(order):
        if m > 0:
            n_mm *= -math.sqrt((2.0 * m + 1.0) / (2.0 * m))
        diag.append(float(n_mm if m == 0 else math.sqrt(2.0) * n_mm))
    a_coef, b_coef = [], []
    for m in range(order):
        a_row = [0.0] * order
        b_row = [0.0] * order
        if m + 1 < order:
            a_row[m + 1] = math.sqrt(2.0 * m + 3.0)
        for l in range(m + 2, order):  # noqa: E741
            den = float(l * l - m * m)
            a_row[l] = math.sqrt((4.0 * l * l - 1.0) / den)
            b_row[l] = math.sqrt(((l - 1) ** 2 - m * m) * (2.0 * l + 1.0) / ((2.0 * l - 3.0) * den))
        a_coef.append(tuple(a_row))
        b_coef.append(tuple(b_row))
    return tuple(diag), tuple(a_coef), tuple(b_coef)


# --------------------------------------------------------------------------------------------
# Rotation
# --------------------------------------------------------------------------------------------


def rotation_matrix(rotation: ArrayLike, order: int) -> NDArray[np.float64]:
    """SH rotation matrix ``M (order**2, order**2)`` of a 3x3 rotation ``R``, block diagonal.

    Contract: for every unit ``d`` and coefficient vector ``c``,
    ``eval_basis(R @ d) @ (M @ c) == eval_basis(d) @ c``, i.e. ``M c`` are the coefficients
    of ``f o R^-1`` when ``c`` are those of ``f`` (the function is carried along by ``R``).
    Equivalently ``eval_basis(R @ d) == M @ eval_basis(d)``; ``M`` is orthogonal, so
    ``M.T`` rotates by ``R^-1``, and ``M(R1 @ R2) == M(R1) @ M(R2)``.

    Method: Ivanic–Ruedenberg recurrence (1996, with the 1998 errata, arranged as in
    google/spherical-harmonics), which builds band ``l`` from band ``l-1`` and band 1 in the
    real-SH convention *without* the Condon–Shortley phase. Band 1 there is ``(y, z, x)``, so
    its block is ``R`` with rows and columns permuted to ``(y, z, x)``. The result is
    converted to our Condon–Shortley convention by ``S M S`` with ``S = diag((-1)^|m|)``.
    (The recurrence commutes with this conjugation, so feeding it the Condon–Shortley band 1
    directly, as google/spherical-harmonics does, gives the same matrices to the last bit.)

    Raises ValueError unless ``R`` is 3x3, finite, orthogonal and has ``det R = +1`` within
    :data:`ROTATION_TOLERANCE`.
    """
    order = check_order(order)
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise ValueError(f"rotation must be a finite 3x3 matrix, got shape {r.shape}")
    orth_err = float(np.max(np.abs(r @ r.T - np.eye(3))))
    det = float(np.linalg.det(r))
    if orth_err > ROTATION_TOLERANCE or abs(det - 1.0) > ROTATION_TOLERANCE:
        raise ValueError(
            f"not a rotation: max|R R^T - I| = {orth_err:.3g}, det R = {det:.9g} "
            f"(tolerance {ROTATION_TOLERANCE:g})"
        )

    size = n_coeffs(order)
    out = np.zeros((size, size), dtype=np.float64)
    out[0, 0] = 1.0
    if order == 1:
        return out
    perm = [1, 2, 0]  # band-1 functions are (y, z, x)
    band1 = r[np.ix_(perm, perm)]  # no-CS band 1: Y1(R d) = band1 @ Y1(d)
    bands = [out[:1, :1].copy(), band1]
    for l in range(2, order):  # noqa: E741
        bands.append(_ivanic_ruedenberg_band(l, band1, bands[l - 1]))
    signs = np.empty(size, dtype=np.float64)
    for l in range(order):  # noqa: E741
        lo, hi = sh_index(l, -l), sh_index(l, l) + 1
        out[lo:hi, lo:hi] = bands[l]
        signs[lo:hi] = [(-1.0) ** abs(m) for m in range(-l, l + 1)]
    return out * signs[:, None] * signs[None, :]


def _ivanic_ruedenberg_band(
    l: int,  # noqa: E741
    band1: NDArray[np.float64],
    prev: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Band ``l`` rotation block ``(2l+1, 2l+1)`` from band 1 and band ``l-1`` (no CS phase).

    Rows are ``m``, columns ``n``, both ``-l..l``. With the helper
    ``P_i(a, b) = R1[i, 0] R^{l-1}[a, b]`` for ``|b| < l`` (and the two edge cases for
    ``b = +-l``), the block is ``u U + v V + w W`` with ``U = P_0(m, n)`` and ``V``, ``W``
    combinations of ``P_{+1}``, ``P_{-1}`` at rows ``+-m +-1`` (see :func:`_band_constants`).
    """
    c = 1  # centre of band 1
    p = l - 1  # centre of band l-1
    # P_i(a, b) for a in -(l+1)..l+1 (rows outside band l-1 are zero), b in -l..l.
    helper = np.zeros((3, 2 * l + 3, 2 * l + 1), dtype=np.float64)
    for k, i in enumerate((-1, 0, 1)):
        rows = slice(2, 2 * l + 1)  # a = -(l-1)..l-1
        helper[k, rows, 1:-1] = band1[c + i, c + 0] * prev
        helper[k, rows, -1] = (
            band1[c + i, c + 1] * prev[:, p + p] - band1[c + i, c - 1] * prev[:, 0]
        )
        helper[k, rows, 0] = band1[c + i, c + 1] * prev[:, 0] + band1[c + i, c - 1] * prev[:, p + p]
    p_minus, p_zero, p_plus = helper[0], helper[1], helper[2]
    k = _band_constants(l)
    big_u = p_zero[k.u_row]
    big_v = (
        k.v_plus_w[:, None] * p_plus[k.v_plus_row] + k.v_minus_w[:, None] * p_minus[k.v_minus_row]
    )
    big_w = (
        k.w_plus_w[:, None] * p_plus[k.w_plus_row] + k.w_minus_w[:, None] * p_minus[k.w_minus_row]
    )
    return k.u * big_u + k.v * big_v + k.w * big_w


class _BandConstants:
    """Index and weight arrays of one band of the Ivanic–Ruedenberg recurrence (read-only)."""

    def __init__(self, l: int):  # noqa: E741
        ms = np.arange(-l, l + 1)
        ns = np.arange(-l, l + 1)
        mm, nn = np.meshgrid(ms, ns, indexing="ij")
        delta0 = (mm == 0).astype(np.float64)
        denom = np.where(np.abs(nn) == l, 2.0 * l * (2.0 * l - 1.0), (l + nn) * (l - nn))
        am = np.abs(mm)
        self.u = np.sqrt((l + mm) * (l - mm) / denom)
        self.v = (
            0.5 * np.sqrt((1.0 + delta0) * (l + am - 1.0) * (l + am) / denom) * (1.0 - 2.0 * delta0)
        )
        self.w = -0.5 * np.sqrt(np.maximum(l - am - 1.0, 0.0) * (l - am) / denom) * (1.0 - delta0)

        def row(a: NDArray[np.int64]) -> NDArray[np.int64]:
            return a + (l + 1)  # helper rows start at a = -(l+1)

        d1 = (ms == 1).astype(np.float64)
        dm1 = (ms == -1).astype(np.float64)
        pos, neg = ms > 0, ms < 0
        self.u_row = row(ms)
        # V: m = 0: P+(1) + P-(-1); m > 0: P+(m-1) sqrt(1+d_m1) - P-(-m+1) (1-d_m1);
        #    m < 0: P+(m+1) (1-d_m,-1) + P-(-m-1) sqrt(1+d_m,-1)   (errata as in google/sh).
        self.v_plus_row = row(np.where(ms == 0, 1, np.where(pos, ms - 1, ms + 1)))
        self.v_minus_row = row(np.where(ms == 0, -1, np.where(pos, -ms + 1, -ms - 1)))
        self.v_plus_w = np.where(ms == 0, 1.0, np.where(pos, np.sqrt(1.0 + d1), 1.0 - dm1))
        self.v_minus_w = np.where(ms == 0, 1.0, np.where(pos, -(1.0 - d1), np.sqrt(1.0 + dm1)))
        # W: m = 0: 0; m > 0: P+(m+1) + P-(-m-1); m < 0: P+(m-1) - P-(-m+1).
        self.w_plus_row = row(np.where(pos, ms + 1, np.where(neg, ms - 1, 0)))
        self.w_minus_row = row(np.where(pos, -ms - 1, np.where(neg, -ms + 1, 0)))
        self.w_plus_w = np.where(ms == 0, 0.0, 1.0)
        self.w_minus_w = np.where(pos, 1.0, np.where(neg, -1.0, 0.0))
        for value in vars(self).values():
            value.flags.writeable = False


@lru_cache(maxsize=SH_MAX_ORDER)
def _band_constants(l: int) -> _BandConstants:  # noqa: E741
    return _BandConstants(l)


# --------------------------------------------------------------------------------------------
# Zonal harmonics and the clamped cosine
# --------------------------------------------------------------------------------------------


def convolution_weights(order: int) -> NDArray[np.float64]:
    """Funk–Hecke weights ``A_l = 2 pi int_0^1 t P_l(t) dt`` of ``max(t, 0)``, shape ``(order,)``.

    ``A_0 = pi``, ``A_1 = 2 pi / 3``, odd ``l >= 3``: 0, even ``l``:
    ``2 pi (-1)^(l/2+1) / ((l+2)(l-1)) * l! / (2^l ((l/2)!)^2)``; the central-binomial factor
    ``C(l, l/2) / 2^l`` is built by the ratio recurrence ``r_{l+2} = r_l (l+1)/(l+2)``.
    """
    order = check_order(order)
    out = np.zeros(order, dtype=np.float64)
    ratio = 1.0  # C(l, l/2) / 2^l for even l
    for l in range(0, order, 2):  # noqa: E741
        if l > 0:
            ratio *= (l - 1.0) / l
        sign = 1.0 if (l // 2) % 2 == 1 else -1.0  # (-1)^(l/2 + 1)
        out[l] = 2.0 * math.pi * sign / ((l + 2.0) * (l - 1.0)) * ratio
    if order > 1:
        out[1] = 2.0 * math.pi / 3.0
    return out


def profile_convolution_weights(
    profile, order: int, nodes: int = 512, breaks: Sequence[float] = ()
) -> NDArray[np.float64]:
    """Funk–Hecke weights ``A_l = 2 pi int_0^1 f(t) t P_l(t) dt`` of ``max(t, 0) f(t)``, shape
    ``(order,)``: the clamped cosine weighted by a profile ``f(t) (vectorised in t = cos)`` such
    as a Fresnel transmittance. Gauss–Legendre quadrature with ``nodes`` points on each piece of
    [0, 1] cut at ``breaks`` (where ``f`` has a kink, e.g. a critical angle; exact for polynomial
    pieces up to degree ``2 nodes - order - 2``); ``f = 1`` gives :func:`convolution_weights`.
    """
    from scipy.special import eval_legendre

    order = check_order(order)
    x, w = np.polynomial.legendre.leggauss(int(nodes))
    edges = np.unique(np.clip([0.0, *breaks, 1.0], 0.0, 1.0))
    pieces = list(zip(edges[:-1], edges[1:], strict=True))
    t = np.concatenate([a + 0.5 * (b - a) * (x + 1.0) for a, b in pieces])
    w = np.concatenate([0.5 * (b - a) * w for a, b in pieces])
    weight = w * t * np.asarray(profile(t), dtype=np.float64)
    return np.array([2.0 * math.pi * np.sum(weight * eval_legendre(l, t)) for l in range(order)])


def zonal_clamped_cosine(order: int) -> NDArray[np.float64]:
    """Zonal coefficients ``z_l = A_l sqrt((2l+1)/(4 pi))`` of ``max(z, 0)``, shape ``(order,)``.

    ``z_0 = sqrt(pi)/2``, ``z_1 = sqrt(pi/3)``, ``z_2 = sqrt(5 pi)/8``, ``z_4 = -sqrt(pi)/16``.
    """
    ls = np.arange(check_order(order), dtype=np.float64)
    return convolution_weights(order) * np.sqrt((2.0 * ls + 1.0) / (4.0 * math.pi))


def zonal_rotate(zonal: ArrayLike, direction: ArrayLike) -> NDArray[np.float64]:
    """Coefficients ``(order**2,)`` of the zonal function ``zonal (order,)`` about ``direction``.

    ``sqrt(4 pi/(2l+1)) z_l Y_lm(direction)``: the function with coefficients ``z_l`` on
    ``Y_l0`` about +z, rotated so that its axis is the unit vector ``direction (3,)``.
    """
    z = np.asarray(zonal, dtype=np.float64)
    if z.ndim != 1:
        raise ValueError(f"zonal must have shape (order,), got {z.shape}")
    order = check_order(z.shape[0])
    d = np.asarray(direction, dtype=np.float64)
    if d.shape != (3,):
        raise ValueError(f"direction must have shape (3,), got {d.shape}")
    ls = np.arange(order, dtype=np.float64)
    per_band = np.sqrt(4.0 * math.pi / (2.0 * ls + 1.0)) * z
    return per_band[degrees(order)] * eval_basis(d, order)


def clamped_cosine_projection(normals: ArrayLike, order: int) -> NDArray[np.floating]:
    """SH projection of ``s -> max(n . s, 0)`` per normal: ``(..., 3) -> (..., order**2)``.

    Equals ``A_l Y_lm(n)``; the unoccluded diffuse transfer of a point is this divided by pi.
    Keeps the float dtype of ``normals`` like :func:`eval_basis`.
    """
    basis = eval_basis(normals, order)
    weights = convolution_weights(order)[degrees(order)].astype(basis.dtype)
    return basis * weights
