"""SH matrices of orthogonal maps: rotations and reflections (mirrors, the inversion).

A reflection ``S`` (orthogonal, ``det S = -1``) is the inversion ``-I`` times the proper rotation
``-S``. Under the inversion every real SH function of degree ``l`` has parity ``(-1)^l``:
``Y_lm(-d) = (-1)^l Y_lm(d)``. So the SH matrix of ``S`` is the rotation matrix of ``-S`` with
band ``l`` multiplied by ``(-1)^l``::

    M(S) = P M(-S),   P = diag((-1)^l),   index l*l + l + m

(``P`` commutes with every block-diagonal rotation matrix). A mirror through a coordinate plane
is diagonal: in our real Condon–Shortley basis (:mod:`sushi_prt.sh.basis`, Y_{l,m>0} ~ cos(mφ),
Y_{l,m<0} ~ sin(|m|φ), φ about z) the mirror z -> -z multiplies Y_lm by ``(-1)^(l+m)``, the
mirror y -> -y (φ -> -φ) multiplies it by ``-1`` for m < 0 and ``+1`` otherwise, and the mirror
x -> -x (φ -> π - φ) by ``(-1)^m`` for m >= 0 and ``-(-1)^m`` for m < 0. :func:`mirror_parity`
gives these diagonals; the tests check them and :func:`orthogonal_matrix` against direct
evaluation of the basis at mirrored directions.

Contract (the one of :func:`~sushi_prt.sh.basis.rotation_matrix`): for every unit ``d``,
``eval_basis(Q @ d) == M(Q) @ eval_basis(d)``, so ``M(Q) c`` are the coefficients of
``f o Q^-1`` when ``c`` are those of ``f``; ``M(Q)`` is orthogonal and ``M(Q^-1) = M(Q).T``.

Public names: :func:`orthogonal_matrix`, :func:`parity`, :func:`mirror_parity`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .basis import ROTATION_TOLERANCE, check_order, degrees, n_coeffs, rotation_matrix

__all__ = ["mirror_parity", "orthogonal_matrix", "parity"]


def orthogonal_matrix(matrix: ArrayLike, order: int) -> NDArray[np.float64]:
    """SH matrix ``(order**2, order**2)`` of an orthogonal 3x3 ``matrix`` (rotation or
    reflection), with the contract of the module docstring.

    ``det = +1``: :func:`~sushi_prt.sh.basis.rotation_matrix`; ``det = -1``:
    ``diag((-1)^l) @ rotation_matrix(-matrix)``. Raises ValueError unless ``matrix`` is 3x3,
    finite and orthogonal within :data:`~sushi_prt.sh.basis.ROTATION_TOLERANCE`."""
    order = check_order(order)
    q = np.asarray(matrix, dtype=np.float64)
    if q.shape != (3, 3) or not np.all(np.isfinite(q)):
        raise ValueError(f"matrix must be a finite 3x3 matrix, got shape {q.shape}")
    orth_err = float(np.max(np.abs(q @ q.T - np.eye(3))))
    if orth_err > ROTATION_TOLERANCE:
        raise ValueError(
            f"not orthogonal: max|Q Q^T - I| = {orth_err:.3g} (tolerance {ROTATION_TOLERANCE:g})"
        )
    if np.linalg.det(q) > 0:
        return rotation_matrix(q, order)
    return parity(order)[:, None] * rotation_matrix(-q, order)


def parity(order: int) -> NDArray[np.float64]:
    """Diagonal ``(order**2,)`` of the inversion d -> -d: ``(-1)^l`` per coefficient."""
    return np.where(degrees(check_order(order)) % 2 == 0, 1.0, -1.0)


def mirror_parity(axis: int, order: int) -> NDArray[np.float64]:
    """Diagonal ``(order**2,)`` of the mirror that negates coordinate ``axis`` (0 = x, 1 = y,
    2 = z): the factors of the module docstring, e.g. ``(-1)^(l+m)`` for z -> -z."""
    order = check_order(order)
    if axis not in (0, 1, 2):
        raise ValueError(f"axis must be 0, 1 or 2, got {axis!r}")
    l = degrees(order)  # noqa: E741
    m = np.arange(n_coeffs(order)) - l * l - l
    if axis == 2:
        sign = (-1.0) ** (l + m)
    elif axis == 1:
        sign = np.where(m < 0, -1.0, 1.0)
    else:
        sign = np.where(m < 0, -1.0, 1.0) * (-1.0) ** np.abs(m)
    return sign.astype(np.float64)
