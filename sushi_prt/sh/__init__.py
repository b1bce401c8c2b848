"""Spherical harmonics for sushi-prt (D3DX / DirectXSH convention, index ``l*l + l + m``).

- :mod:`~sushi_prt.sh.basis`: evaluation (numpy and Dr.Jit kernels, orders 1..30), rotation,
  clamped-cosine zonal harmonics;
- :mod:`~sushi_prt.sh.projection`: projection of functions, lat-long and cube maps, windowing;
- :mod:`~sushi_prt.sh.lights`: lights in SH with the D3DX normalisation, light groups;
- :mod:`~sushi_prt.sh.transfer`: the transfer normalisation (what a transfer vector means, the
  analytic unoccluded transfer, exit radiance L·T and the boundary's Fresnel terms), used by the
  integrator, the bake, the run time and the references alike.

This is the maths layer: it takes arrays and gives arrays, and depends only on
:mod:`sushi_prt.base` (errors, images, the boundary's Fresnel transmittance).

Shapes and conventions are stated in each module.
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
    profile_convolution_weights,
    rotation_matrix,
    sh_index,
    zonal_clamped_cosine,
    zonal_rotate,
)
from .lights import (
    cap_zonal,
    cone_light,
    directional_light,
    environment_light,
    hemisphere_light,
    sphere_light,
    sum_lights,
)
from .projection import (
    apply_window,
    cubemap_directions,
    cubemap_weights,
    dering,
    hann_window,
    latlong_directions,
    latlong_solid_angles,
    min_reconstruction,
    order_of,
    project_cubemap,
    project_envmap_file,
    project_function,
    project_latlong,
    reconstruct,
    sample_sphere_quadrature,
    sinc_window,
)

__all__ = [
    "SH_MAX_ORDER",
    "apply_window",
    "cap_zonal",
    "check_order",
    "clamped_cosine_projection",
    "cone_light",
    "convolution_weights",
    "cubemap_directions",
    "cubemap_weights",
    "degrees",
    "dering",
    "directional_light",
    "environment_light",
    "eval_basis",
    "eval_basis_drjit",
    "eval_basis_generic",
    "hann_window",
    "hemisphere_light",
    "latlong_directions",
    "latlong_solid_angles",
    "min_reconstruction",
    "n_coeffs",
    "order_of",
    "profile_convolution_weights",
    "project_cubemap",
    "project_envmap_file",
    "project_function",
    "project_latlong",
    "reconstruct",
    "rotation_matrix",
    "sample_sphere_quadrature",
    "sh_index",
    "sinc_window",
    "sphere_light",
    "sum_lights",
    "zonal_clamped_cosine",
    "zonal_rotate",
]
