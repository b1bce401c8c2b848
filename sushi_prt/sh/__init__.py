"""Spherical harmonics for sushi-prt (D3DX / DirectXSH convention, index ``l*l + l + m``).

Re-exports the public names of :mod:`sushi_prt.sh.basis`; see there for shapes and conventions.
"""

from .basis import (
    SH_MAX_ORDER,
    check_order,
    clamped_cosine_projection,
    convolution_weights,
    degrees,
    eval_basis,
    eval_basis_drjit,
    eval_basis_generic,
    n_coeffs,
    rotation_matrix,
    sh_index,
    zonal_clamped_cosine,
    zonal_rotate,
)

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
