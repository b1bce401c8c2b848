"""Translucent media: the measured dipole materials and the smooth boundary's Fresnel terms.

A medium is described by its reduced scattering and absorption coefficients per colour channel
(per millimetre, as published) and the relative index of refraction of its boundary
(:class:`DipoleMaterial`, with the dipole's derived quantities). :data:`MATERIALS` is Jensen et
al.'s measured table (SIGGRAPH 2001, Figure 5); :func:`material` looks one up by name with a
suggestion for misspellings. :func:`fresnel_transmittance` is the exact dielectric transmittance
of the boundary, used for light entering (the bake's direct pass) and leaving (shading).

This is the base layer: the header grammar validates ``SSSMaterial(name)`` against the table,
the dipole (:mod:`sushi_prt.sss.dipole`) and the path-traced reference use the same media.

Public names: :class:`DipoleMaterial`, :data:`MATERIALS`, :func:`material`,
:func:`fresnel_transmittance`.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass

import numpy as np

__all__ = ["MATERIALS", "DipoleMaterial", "fresnel_transmittance", "material"]


@dataclass(frozen=True, eq=False)
class DipoleMaterial:
    """Reduced scattering and absorption coefficients of a translucent material.

    ===================  ==========  ==============================================
    Field                Shape       Meaning
    ===================  ==========  ==============================================
    ``sigma_s_prime``    (3,)        reduced scattering coefficient σs' (mm⁻¹), > 0
    ``sigma_a``          (3,)        absorption coefficient σa (mm⁻¹), >= 0
    ``eta``              scalar      relative index of refraction (medium / outside), > 0
    ===================  ==========  ==============================================

    Arrays are stored as read-only float64. Derived quantities (per channel, shape (3,)) follow
    Jensen et al. 2001; equality is identity (``eq=False``), as arrays do not compare to a bool.
    """

    sigma_s_prime: np.ndarray
    sigma_a: np.ndarray
    eta: float

    def __post_init__(self) -> None:
        for name in ("sigma_s_prime", "sigma_a"):
            value = np.array(getattr(self, name), dtype=np.float64)
            if value.shape != (3,):
                raise ValueError(f"DipoleMaterial.{name}: expected shape (3,), got {value.shape}")
            if not np.all(np.isfinite(value)):
                raise ValueError(f"DipoleMaterial.{name}: non-finite value {value}")
            value.flags.writeable = False
            object.__setattr__(self, name, value)
        if np.any(self.sigma_s_prime <= 0):
            raise ValueError(f"DipoleMaterial.sigma_s_prime: must be > 0, got {self.sigma_s_prime}")
        if np.any(self.sigma_a < 0):
            raise ValueError(f"DipoleMaterial.sigma_a: must be >= 0, got {self.sigma_a}")
        eta = float(self.eta)
        if not (np.isfinite(eta) and eta > 0):
            raise ValueError(f"DipoleMaterial.eta: must be finite and > 0, got {self.eta}")
        object.__setattr__(self, "eta", eta)

    @property
    def sigma_t_prime(self) -> np.ndarray:
        """Reduced extinction coefficient σt' = σa + σs' (mm⁻¹), (3,)."""
        return self.sigma_a + self.sigma_s_prime

    @property
    def alpha_prime(self) -> np.ndarray:
        """Reduced albedo α' = σs' / σt', (3,)."""
        return self.sigma_s_prime / self.sigma_t_prime

    @property
    def sigma_tr(self) -> np.ndarray:
        """Effective transport coefficient σtr = √(3 σa σt') (mm⁻¹), (3,); 1/σtr is the
        diffusion length."""
        return np.sqrt(3.0 * self.sigma_a * self.sigma_t_prime)

    @property
    def f_dr(self) -> float:
        """Diffuse Fresnel reflectance F_dr(η) (Egan and Hilgeman's polynomial fit)."""
        eta = self.eta
        return -1.440 / eta**2 + 0.710 / eta + 0.668 + 0.0636 * eta

    @property
    def A(self) -> float:  # noqa: N802 -- the paper's name
        """Boundary mismatch term A = (1 + F_dr) / (1 − F_dr)."""
        return (1.0 + self.f_dr) / (1.0 - self.f_dr)

    @property
    def z_r(self) -> np.ndarray:
        """Depth of the real point source below the surface, 1/σt' (mm), (3,)."""
        return 1.0 / self.sigma_t_prime

    @property
    def z_v(self) -> np.ndarray:
        """Height of the virtual (negative) source above the surface, z_r (1 + 4A/3) (mm), (3,)."""
        return self.z_r * (1.0 + 4.0 * self.A / 3.0)

    def diffuse_reflectance(self) -> np.ndarray:
        """Total diffuse reflectance R_d,total = ∫ R_d(r) 2πr dr per channel, (3,), closed form
        (α'/2)(1 + e^{−(4/3) A √(3(1−α'))}) e^{−√(3(1−α'))}."""
        alpha = self.alpha_prime
        s = np.sqrt(3.0 * (1.0 - alpha))
        return 0.5 * alpha * (1.0 + np.exp(-4.0 / 3.0 * self.A * s)) * np.exp(-s)


def _m(sigma_s_prime, sigma_a, eta) -> DipoleMaterial:
    return DipoleMaterial(np.array(sigma_s_prime), np.array(sigma_a), eta)


#: Jensen et al. 2001, Figure 5: measured σs', σa (mm⁻¹, R G B) and η. Keys are lower-case.
MATERIALS: dict[str, DipoleMaterial] = {
    "apple": _m([2.29, 2.39, 1.97], [0.0030, 0.0034, 0.046], 1.3),
    "chicken1": _m([0.15, 0.21, 0.38], [0.015, 0.077, 0.19], 1.3),
    "chicken2": _m([0.19, 0.25, 0.32], [0.018, 0.088, 0.20], 1.3),
    "cream": _m([7.38, 5.47, 3.15], [0.0002, 0.0028, 0.0163], 1.3),
    "ketchup": _m([0.18, 0.07, 0.03], [0.061, 0.97, 1.45], 1.3),
    "marble": _m([2.19, 2.62, 3.00], [0.0021, 0.0041, 0.0071], 1.5),
    "potato": _m([0.68, 0.70, 0.55], [0.0024, 0.0090, 0.12], 1.3),
    "skimmilk": _m([0.70, 1.22, 1.90], [0.0014, 0.0025, 0.0142], 1.3),
    "skin1": _m([0.74, 0.88, 1.01], [0.032, 0.17, 0.48], 1.3),
    "skin2": _m([1.09, 1.59, 1.79], [0.013, 0.070, 0.145], 1.3),
    "spectralon": _m([11.6, 20.4, 14.9], [0.0, 0.0, 0.0], 1.3),
    "wholemilk": _m([2.55, 3.21, 3.77], [0.0011, 0.0024, 0.014], 1.3),
}


def material(name: str) -> DipoleMaterial:
    """The measured material ``name`` from :data:`MATERIALS` (case-insensitive).

    Raises ``KeyError`` naming the known materials and the nearest match.
    """
    key = str(name).strip().lower()
    if key in MATERIALS:
        return MATERIALS[key]
    names = sorted(MATERIALS)
    close = difflib.get_close_matches(key, names, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    raise KeyError(f"unknown dipole material {name!r}{hint} Known: {', '.join(names)}")


def fresnel_transmittance(cos_theta, eta: float) -> np.ndarray:
    """Unpolarised Fresnel transmittance 1 − F_r(θ) at a smooth boundary into a medium of relative
    index ``eta`` (medium / outside).

    The exact dielectric Fresnel equations (average of s and p reflectance), not Schlick's
    approximation: the dipole's F_dr fit is an integral of the same exact reflectance, so using it
    for both the incoming term F_t(η, ω_i) and the outgoing F_t(η, ω_o) keeps them consistent. By
    reciprocity the value is the same seen from either side for the matching pair of angles; here
    ``cos_theta`` is the cosine on the side of the outside medium. Values <= 0 (light from below
    the surface) give 0; values are clipped to 1 above; NaN stays NaN. ``eta < 1`` gives total
    internal reflection (0) past the critical angle. Shape of ``cos_theta`` is kept.
    """
    eta = float(eta)
    if not (np.isfinite(eta) and eta > 0):
        raise ValueError(f"fresnel_transmittance: eta must be finite and > 0, got {eta}")
    cos_i = np.asarray(cos_theta, dtype=np.float64)
    nan = np.isnan(cos_i)
    c = np.clip(np.nan_to_num(cos_i, nan=1.0), 0.0, 1.0)
    sin_t2 = (1.0 - c * c) / (eta * eta)
    tir = sin_t2 >= 1.0
    cos_t = np.sqrt(np.maximum(1.0 - sin_t2, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        r_s = (c - eta * cos_t) / (c + eta * cos_t)
        r_p = (eta * c - cos_t) / (eta * c + cos_t)
        reflect = 0.5 * (r_s * r_s + r_p * r_p)
    reflect = np.where(tir | (c <= 0.0), 1.0, reflect)
    out = 1.0 - reflect
    return np.where(nan, np.nan, out)

