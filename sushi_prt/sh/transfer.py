"""The transfer normalisation: the one place that defines what a transfer vector means.

For a surface point with unit normal n, visibility V and diffuse reflectance ρ,

    t_i = (ρ/π) ∫ Y_i(s) V(s) max(n·s, 0) ds        (index i = l² + l + m)

so the exit radiance under distant lighting L(s) = Σ_i L_i Y_i(s) is Σ_i L_i t_i, and an
unoccluded point with ρ = 1 under L ≡ 1 gives exactly 1 (D3DX: "the simulator divides the
transfer coefficients by π").

Where ρ goes (D3DX leaves it to ``MultiplyAlbedo``; :func:`albedo_at_runtime` is the rule):
Spectral(1) and SSS(1) receivers store ρ inside the transfer, per channel, as above. A mono
(Spectral(0)) opaque receiver stores the transfer *without its own ρ* — computed without it, not
divided by it afterwards, so a black albedo is fine — and shading multiplies its RGB albedo in at
run time, R = ρ_rgb (L·T) (:mod:`sushi_prt.runtime.albedo` says where ρ comes from). Its direct
part is then exact in colour; the light it gathers in a bounce still carries the luminance of the
ρ of the points it comes from, so only the bounced light's chroma is approximate. A stored set
records which of the two it holds in ``settings["albedo"]`` (:func:`set_albedo_at_runtime`).

Shadowed transfer is the analytic unoccluded transfer minus the estimated occluded part (a
control variate, estimated by :mod:`mitsuba_plugins.prt_transfer`):

    t_i = ρ [ u_i(n) − o_i ],   u_i(n) = Â_l Y_i(n) / π,   o_i = (1/π) ∫ Y_i (1 − V) max(n·s, 0) ds

Shapes: visibility transfer ``(P, n²)``; transfer with albedo ``(P, C, n²)`` with C = 3 for
Spectral(1) and C = 1 otherwise (ρ reduced to luminance with D3DX's weights: what a mono point
sends on in a bounce, and what the stored transfer of a mono SSS receiver holds).

Interreflection (``Bounces(n)``, the direct pass is bounce 1): pass k gathers the previous pass
at the points its cosine-weighted rays hit, t⁽ᵏ⁾(x) = (ρ/π) ∫ t⁽ᵏ⁻¹⁾(h(x, s)) max(n·s, 0) ds, per
channel; the transfer is the sum of the passes. (For a receiver whose ρ is applied at run time
its stored transfer sums what *arrives* in each pass, t⁽ᵏ⁾/ρ without the division: the gathered
t⁽ᵏ⁻¹⁾ still holds the ρ of the points it was gathered from.)

Subsurface scattering (``SSS(1)``, :mod:`sushi_prt.sss.subsurface`). Light enters through a smooth
boundary of relative index η, so the direct pass of a translucent receiver computes the
irradiance transfer with the Fresnel transmittance F_t(η, n·s) in the integrand and no ρ,

    t_E,i = (1/π) ∫ Y_i(s) V(s) F_t(η, n·s) max(n·s, 0) ds

(the same control variate, with the analytic part weighted by F_t: :func:`unoccluded_transfer`
with ``eta``), and the dipole scatters it over the surface, T = Σ K t_E
(:func:`sushi_prt.sss.dipole.scatter_sum`). The exit radiance is F_t(η, n·ω_o) (L·T): the outgoing
Fresnel factor depends on the view, so the transfer leaves it out and shading applies
:func:`exit_fresnel` where it knows ω_o (per-pixel images and the report); view-independent
outputs (relit vertex colours, and the light an SSS surface sends to others in a bounce) use
its cosine-weighted mean over the hemisphere, :func:`diffuse_transmittance`. ``DiffuseCoef``
tints the exit of an SSS receiver (white by default). With bounces (D3DX): direct → A,
SS(A → B); bounce: gather B → A, SS(A → B); only the SS outputs B are summed.

Public names: :data:`LUMINANCE_WEIGHTS`, :func:`unoccluded_transfer`,
:func:`shadowed_transfer`, :func:`albedo_at_runtime`, :func:`set_albedo_at_runtime`,
:func:`albedo_channels`, :func:`apply_albedo`, :func:`to_channels`,
:func:`exit_radiance`, :func:`exit_factor`, :func:`exit_fresnel`,
:func:`boundary_view_terms`, :func:`mirror_direction`, :func:`diffuse_transmittance`.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping

import numpy as np

from .. import sh

__all__ = [
    "ALBEDO_AT_RUNTIME",
    "ALBEDO_IN_TRANSFER",
    "LUMINANCE_WEIGHTS",
    "albedo_at_runtime",
    "albedo_channels",
    "apply_albedo",
    "boundary_view_terms",
    "mirror_direction",
    "diffuse_transmittance",
    "exit_factor",
    "exit_fresnel",
    "exit_radiance",
    "set_albedo_at_runtime",
    "shadowed_transfer",
    "to_channels",
    "unoccluded_transfer",
]

LUMINANCE_WEIGHTS = np.array([0.2125, 0.7154, 0.0721])  # D3DX's RGB -> luminance

# values of a stored set's ``settings["albedo"]["applied"]``
ALBEDO_AT_RUNTIME = "runtime"  # the transfer leaves the receiver's own ρ out; shading applies it
ALBEDO_IN_TRANSFER = "transfer"  # ρ is multiplied into the transfer (per channel, or luminance)


def albedo_at_runtime(spectral: bool, translucent: bool) -> bool:
    """The rule (module docstring): does a receiver's stored transfer leave its own ρ out, for
    shading to multiply its RGB albedo in at run time? True for mono (``spectral`` False),
    opaque (``translucent`` False: no SSS) receivers."""
    return not spectral and not translucent


def set_albedo_at_runtime(settings: Mapping) -> bool:
    """Whether shading a stored set multiplies its RGB albedo in, from the set's
    ``meta["settings"]``; sets saved before the ``albedo`` entry existed hold ρ inside."""
    applied = (settings.get("albedo") or {}).get("applied", ALBEDO_IN_TRANSFER)
    if applied not in (ALBEDO_AT_RUNTIME, ALBEDO_IN_TRANSFER):
        raise ValueError(
            f"settings['albedo']['applied'] must be 'runtime' or 'transfer', got {applied!r}"
        )
    return applied == ALBEDO_AT_RUNTIME


def unoccluded_transfer(normals: np.ndarray, order: int, eta: float | None = None) -> np.ndarray:
    """Exact transfer of unoccluded points with ρ = 1: ``(P, order**2) float64``; with ``eta``
    the irradiance transfer through a smooth boundary of that relative index (F_t-weighted).

    Zero-length normals (vertices no face references) give zero transfer.
    """
    normals = np.asarray(normals, dtype=np.float64)
    valid = np.linalg.norm(normals, axis=1) > 0.5
    out = np.zeros((len(normals), order * order))
    if valid.any():
        if eta is None:
            out[valid] = sh.clamped_cosine_projection(normals[valid], order) / np.pi
        else:
            weights = _fresnel_weights(float(eta), order)[sh.degrees(order)]
            out[valid] = sh.eval_basis(normals[valid], order) * weights / np.pi
    return out


def shadowed_transfer(
    normals: np.ndarray, occluded: np.ndarray | None, order: int, eta: float | None = None
) -> np.ndarray:
    """Visibility transfer (ρ = 1) ``(P, n²) float64``: unoccluded minus the occluded estimate
    (with ``eta``: the Fresnel-weighted irradiance transfer, module docstring).

    ``occluded (P, n²)`` or None for points with no possible occluder.
    """
    transfer = unoccluded_transfer(normals, order, eta)
    if occluded is not None:
        transfer -= np.asarray(occluded, dtype=np.float64)
    return transfer


def albedo_channels(albedo: np.ndarray, channels: int) -> np.ndarray:
    """``albedo (P, 3)`` linear RGB as ``(P, channels)``: itself, or its luminance for 1."""
    albedo = np.asarray(albedo, dtype=np.float64)
    return albedo if channels == 3 else (albedo @ LUMINANCE_WEIGHTS)[:, None]


def to_channels(transfer: np.ndarray, channels: int) -> np.ndarray:
    """``transfer (P, C, n²)`` with ``channels`` channels: unchanged, or RGB reduced to
    luminance (D3DX weights) for a mono receiver simulated with spectral ones."""
    if transfer.shape[1] == channels:
        return transfer
    if channels == 1 and transfer.shape[1] == 3:
        return np.einsum("c,pcn->pn", LUMINANCE_WEIGHTS, transfer)[:, None, :]
    raise ValueError(f"cannot turn {transfer.shape[1]} channels into {channels}")


def apply_albedo(visibility: np.ndarray, albedo: np.ndarray) -> np.ndarray:
    """Multiply ρ in: ``visibility (P, n²)``, ``albedo (P, C)`` -> ``(P, C, n²)``."""
    return np.asarray(albedo)[:, :, None] * visibility[:, None, :]


def exit_radiance(transfer: np.ndarray, lighting: np.ndarray) -> np.ndarray:
    """Σ_i L_i t_i: ``transfer (P, C, n²)`` with ``lighting (3, m²)``, m >= n -> ``(P, 3)``.

    Lighting of a higher order is truncated to the transfer's order (orthonormal basis).
    Mono transfer (C = 1) is applied to each colour channel.
    """
    n2 = transfer.shape[-1]
    if lighting.shape[-1] < n2:
        raise ValueError(f"lighting has {lighting.shape[-1]} SH coefficients, transfer needs {n2}")
    return (
        np.einsum("pcn,kn->pk", transfer, lighting[:, :n2])
        if transfer.shape[1] == 1
        else (np.einsum("pcn,cn->pc", transfer, lighting[:, :n2]))
    )


def exit_fresnel(cos_out, eta: float) -> np.ndarray:
    """F_t(η, cos θ_o): the outgoing Fresnel transmittance of an SSS receiver seen at cosine
    ``cos_out`` to its normal (any shape; <= 0 gives 0)."""
    from ..base.materials import fresnel_transmittance

    return fresnel_transmittance(cos_out, eta)


def exit_factor(subsurface: dict | None, cos_out=None):
    """What shading multiplies L·T by: 1 for an opaque receiver; for an SSS receiver (its
    transfer set's ``settings["subsurface"]``, with ``eta``) :func:`exit_fresnel` at the view
    cosines ``cos_out`` when known, else :func:`diffuse_transmittance`."""
    if not subsurface:
        return 1.0
    eta = float(subsurface["eta"])
    if cos_out is None:
        return diffuse_transmittance(eta)
    return exit_fresnel(cos_out, eta)


def boundary_view_terms(
    lighting: np.ndarray, normals: np.ndarray, view: np.ndarray, eta: float
) -> tuple[np.ndarray, np.ndarray]:
    """What an SSS receiver's smooth boundary does to the light seen along ``view (N, 3)`` (unit,
    towards the surface) at unit shading ``normals (N, 3)``: the outgoing Fresnel factor
    F_t(η, n·ω_o) ``(N,)`` that multiplies L·T, and the mirror reflection of the SH sky
    ``lighting (3, n²)``, F_r(η, n·ω_o) L(reflect(ω_o)) ``(N, 3)`` (the dipole does not model it;
    a volumetric reference contains it). Unshadowed: the sky as if nothing were in the mirror
    ray's way. The occluded version, which traces the mirror rays and takes what they meet (a
    receiver's baked radiance, 0 for a blocker), is
    :func:`sushi_prt.validate.baked.boundary_mirror`; this is its sky part."""
    cos_out, mirrored = mirror_direction(normals, view)
    fresnel = exit_fresnel(cos_out, eta)
    return fresnel, (1.0 - fresnel)[:, None] * sh.reconstruct(lighting, mirrored)


def mirror_direction(normals: np.ndarray, view: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For unit ``view (N, 3)`` (towards the surface) at unit ``normals (N, 3)``: the cosine
    with the outgoing direction, clipped to [0, 1], ``(N,)``, and the mirrored direction
    ``(N, 3)`` (what the boundary reflects into the view)."""
    cos_out = np.clip(-np.sum(normals * view, axis=1), 0.0, 1.0)
    return cos_out, view + 2.0 * cos_out[:, None] * normals


def diffuse_transmittance(eta: float) -> float:
    """2 ∫_0^1 F_t(η, μ) μ dμ: the cosine-weighted mean of :func:`exit_fresnel` over the
    hemisphere (1 − the boundary's external diffuse reflectance). An unoccluded SSS point under
    L ≡ 1 has L·t_E equal to this."""
    return float(_fresnel_weights(float(eta), 1)[0] / np.pi)


@functools.lru_cache(maxsize=64)
def _fresnel_weights(eta: float, order: int) -> np.ndarray:
    from ..base.materials import fresnel_transmittance

    # below η = 1 light from outside is totally reflected past the critical angle: a kink there
    kink = [np.sqrt(1.0 - eta * eta)] if 0.0 < eta < 1.0 else []
    weights = sh.profile_convolution_weights(
        lambda t: fresnel_transmittance(t, eta), order, breaks=kink
    )
    weights.flags.writeable = False
    return weights
