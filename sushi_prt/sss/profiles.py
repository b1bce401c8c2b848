"""Photon beam diffusion (PBD): a thick-object diffuse profile more accurate than the dipole.

Habel, Christensen & Jarosz's photon beam diffusion (2013) for a homogeneous semi-infinite medium
with a smooth dielectric boundary, per colour channel, beside the classical dipole of
:mod:`sushi_prt.sss.dipole`. Not wired into the bake yet (issue 13 §1).

Model (normal incidence, the refracted beam runs straight down; all per unit ENTERED power).
The medium is the reduced one: σs′, σa, isotropic phase, σt′ = σs′ + σa, α′ = σs′/σt′.

* Multiple scattering. The first scattering along the beam has density σs′ e^{−σt′ t} per unit
  entered power at depth t. Of that scattered power a share α′ scatters again, close by (within
  ~1/σt′); the twice-and-more scattered light is modelled by diffusion, so the diffusion source
  at depth t is Q(t) = α′ σs′ e^{−σt′ t} (the once-scattered light is the single-scattering
  term below, which would otherwise be counted twice). For each depth the exitance of a unit
  point source is d'Eon's "better dipole" (photon-diffusion) exitance, the fluence and flux at
  the boundary combined with the boundary's coefficients::

      E_pt(r, t) = C_φ φ(r, t) + C_E (−D ∂φ/∂z)
      φ = [e^{−σtr d_r}/d_r − e^{−σtr d_v}/d_v] / (4π D)
      −D ∂φ/∂z = [t (1 + σtr d_r) e^{−σtr d_r}/d_r³ + z_v (1 + σtr d_v) e^{−σtr d_v}/d_v³] / (4π)

  with d_r = √(r² + t²), image at height z_v = t + 2 z_b above (d_v = √(r² + z_v²)), the
  extrapolated boundary z_b = 2 A D, A = (1 + 3 FM2)/(1 − 2 FM1), C_φ = ¼(1 − 2 FM1),
  C_E = ½(1 − 3 FM2), D = (2σa + σt′)/(3σt′²) (Grosjean), σtr = √(σa/D). FM_i = ∫₀¹ F_r(μ) μ^i dμ
  are the Fresnel moments of the boundary seen from inside (relative index 1/η), by adaptive
  quadrature of the exact dielectric reflectance (:func:`sushi_prt.base.materials.
  fresnel_transmittance`) split at the critical angle. C_φ φ + C_E J is the flux that crosses
  the boundary outwards (the diffusion radiance φ/4π + 3μJ/4π times F_t, integrated over the
  hemisphere), so E_pt is already the transmitted exitance. Habel's correction κ(r, t) =
  1 − e^{−2σt′ (d_r + t)} damps the sources near the boundary, where diffusion overestimates::

      R_ms(r) = ∫₀^∞ α′ σs′ e^{−σt′ t} κ(r, t) E_pt(r, t) dt

* Single scattering (exact for the model: straight-line attenuation, isotropic phase 1/4π,
  exit through the boundary at the inside cosine μ = t/d with F_t(1/η, μ), zero past the
  critical angle, i.e. for t < r √(η² − 1))::

      R_ss(r) = ∫ σs′ e^{−σt′ t} e^{−σt′ d} F_t(μ) μ / (4π d²) dt,   d = √(r² + t²)

R(r) = R_ms + R_ss (mm⁻²) is the exitance through the boundary at distance r per unit power
entered at the origin. The totals ρ = ∫ R 2πr dr: for the κ-free part the r-integral is closed
form per depth (∫ e^{−σd}/d 2πr dr = 2π e^{−σt}/σ, ∫ t(1+σd)e^{−σd}/d³ 2πr dr = 2π e^{−σt}); the
κ part is integrated numerically in u = d_r − t (weight e^{−2σt′u}); ρ_ss = (α′/2)
∫₀¹ F_t(1/η, μ) μ/(1 + μ) dμ. Depth and r integrals use scipy's adaptive quadrature
(``epsrel`` 1e-9, estimated error checked < 1e-7 relative).

Normalisation. R is per unit ENTERED power (the source term σs′ e^{−σt′ t} is the first-scattering
density of a beam of unit power already inside). Its exitance leaves with Habel's / d'Eon's
directional distribution F_t(η, ω_o)/(π c), c = 1 − F_dr,ext = 2 ∫₀¹ F_t(η, μ) μ dμ (so that it
integrates to 1 over the outgoing hemisphere, cosine weighted). A flat semi-infinite slab
under a uniform sky L along its normal therefore gives (:func:`pbd_slab_radiance`)::

      L_o = F_t(η, 1)/(π c) · ρ · π L c = F_t(η, 1) ρ L

(the entered irradiance π L c and the exit normalisation 1/c cancel). Energy check: without
absorption all entered light leaves an exact semi-infinite medium, ρ = 1 and L_o = F_t(η, 1) L,
the exact answer; the dipole's convention (F_t(η,1)(1 − F_dr,ext) R_d,total L,
:func:`sushi_prt.validate.volpath.dipole_slab_radiance`) has no 1/c and loses F_dr,ext there. In
the bake's convention (exit transfer = Σ K E_entered, L_o = F_t(η, ω_o) T) the kernel for PBD is
R(r)/c (:func:`bake_scale`).

How the normalisation is known (not chosen by comparison with ``volpath``): the beam's
first-scattering density σs′ e^{−σt′ t} integrates to α′ with no Fresnel factor, i.e. it is the
density of a beam of unit power already refracted in; Habel's / d'Eon's BSSRDF applies
F_t(η, ω_i) at entry and the 1/(π c) exit distribution separately. The energy argument above
(no absorption ⇒ L_o = F_t(η, 1) L) fixes the slab formula independently of any measurement.

Accuracy (measured, ``tests/test_profiles.py``; deterministic). Against Chandrasekhar's exact
total reflectance 1 − H(1)√(1 − ω) of an index-matched isotropic half-space under a normal
beam, this PBD is +10 % to +15 % high over ω in [0.5, 0.999] (the dipole: −24 % at 0.5 to
−0.05 % at 0.999). Without absorption its total exceeds 1: ρ = 1.093 at η = 1 and 1.035 at
η = 1.3 (spectralon), where exact transport gives 1. The overshoot is the model's: the
diffusion source α′ σs′ e^{−σt′ t} already carries (nearly) all the scattered power when α′ → 1,
κ removes only ~0.06 of it (η = 1), and the separately added single scattering (0.153 there)
is then partly counted twice. The formulas are those of the paper (and of pbrt-v3's
``BeamDiffusionMS/SS``, which this follows term by term); no correction is tuned here.

Public names: :func:`rd`, :func:`total_reflectance`, :func:`fresnel_moments`,
:func:`bake_scale`, :func:`pbd_slab_radiance`, :func:`chandrasekhar_h`,
:func:`isotropic_albedo_reflectance`.

References: R. Habel, P. H. Christensen, W. Jarosz, "Photon Beam Diffusion: A Hybrid Monte Carlo
Method for Subsurface Scattering", EGSR 2013; E. d'Eon, "A Better Dipole", tech. note 2012;
E. d'Eon, G. Irving, "A Quantized-Diffusion Model for Rendering Translucent Materials",
SIGGRAPH 2011 (C_φ, C_E, A); S. Chandrasekhar, "Radiative Transfer" (1950), ch. V (H-function).
"""

from __future__ import annotations

import functools
import warnings

import numpy as np
from scipy import integrate

from ..base.materials import DipoleMaterial, fresnel_transmittance
from ..sh.transfer import diffuse_transmittance

__all__ = [
    "bake_scale",
    "chandrasekhar_h",
    "fresnel_moments",
    "isotropic_albedo_reflectance",
    "pbd_slab_radiance",
    "rd",
    "total_reflectance",
]

_EPSREL = 1e-9
_LIMIT = 400


def rd(material: DipoleMaterial, r, mm_per_unit: float = 1.0) -> np.ndarray:
    """PBD profile R(r) = R_ms + R_ss per channel (mm⁻², per unit entered power).

    ``r``: distances of any shape S (scene units times ``mm_per_unit``, mm by default), finite
    and >= 0, else ``ValueError``. Returns S + (3,) float64. R(0) is +inf (the profile is
    integrably singular at the entry point, ~1/r)."""
    r = _distances(r, mm_per_unit, "rd")
    out = np.empty(r.shape + (3,))
    flat = out.reshape(-1, 3)
    for c in range(3):
        p = _Params(material, c)
        for i, value in enumerate(r.reshape(-1)):
            flat[i, c] = np.inf if value == 0.0 else p.ms(value) + p.ss(value)
    return out


def total_reflectance(material: DipoleMaterial, parts: bool = False):
    """ρ = ∫ R 2πr dr per channel, (3,): the share of entered power that leaves the boundary.

    With ``parts=True`` returns ``(ρ_ms, ρ_ss)``, each (3,)."""
    ms = np.array([_Params(material, c).total_ms() for c in range(3)])
    ss = np.array([_Params(material, c).total_ss() for c in range(3)])
    return (ms, ss) if parts else ms + ss


def fresnel_moments(eta: float) -> tuple[float, float]:
    """(FM1, FM2) = ∫₀¹ F_r μ dμ, ∫₀¹ F_r μ² dμ of the boundary seen from inside a medium of
    relative index ``eta``, exact dielectric reflectance, adaptive quadrature split at the
    critical angle."""
    return _fresnel_moments(float(eta))


def bake_scale(material: DipoleMaterial) -> float:
    """1 / c = 1 / (1 − F_dr,ext): the factor on R for the bake's convention (module docstring)."""
    return 1.0 / diffuse_transmittance(material.eta)


def pbd_slab_radiance(material: DipoleMaterial, radiance: float = 1.0) -> np.ndarray:
    """PBD's radiance leaving a flat semi-infinite slab along its normal under a uniform sky of
    ``radiance``: F_t(η, 1) ρ L per channel, ``(3,)`` (module docstring: Normalisation).
    Subsurface light only, as :func:`sushi_prt.validate.volpath.dipole_slab_radiance`."""
    exit_ = float(fresnel_transmittance(1.0, material.eta))
    return exit_ * total_reflectance(material) * float(radiance)


def chandrasekhar_h(mu, albedo: float, nodes: int = 64, tol: float = 1e-12) -> np.ndarray:
    """Chandrasekhar's H-function for isotropic scattering of single-scattering ``albedo``
    (0 < ω <= 1), by iterating H(μ) = 1 / (1 − (ω/2) μ ∫₀¹ H(μ′)/(μ+μ′) dμ′) on ``nodes``
    Gauss–Legendre points (in Chandrasekhar's equivalent form), then the same equation at
    ``mu`` (any shape, in [0, 1])."""
    albedo = float(albedo)
    if not (0.0 < albedo <= 1.0):
        raise ValueError(f"chandrasekhar_h: albedo must be in (0, 1], got {albedo}")
    x, w = np.polynomial.legendre.leggauss(nodes)
    x, w = 0.5 * (x + 1.0), 0.5 * w
    root = np.sqrt(1.0 - albedo)
    h = np.ones(nodes)
    for _ in range(20000):
        # Chandrasekhar's equivalent form 1/H = √(1 − ω) + (ω/2) ∫ μ′ H(μ′)/(μ + μ′) dμ′
        # converges fast; averaged with the last iterate, as it alternates at ω = 1
        new = 1.0 / (root + 0.5 * albedo * np.sum(w * x * h / (x[:, None] + x), axis=1))
        done = np.max(np.abs(new - h)) < tol
        h = 0.5 * (h + new)
        if done:
            break
    else:  # pragma: no cover - the iteration converges for 0 < ω <= 1
        raise RuntimeError("chandrasekhar_h: iteration did not converge")
    mu = np.asarray(mu, dtype=np.float64)
    return 1.0 / (root + 0.5 * albedo * np.sum(w * x * h / (mu[..., None] + x), axis=-1))


def isotropic_albedo_reflectance(albedo: float) -> float:
    """Exact total diffuse reflectance of a semi-infinite isotropic medium under a normal beam,
    index-matched boundary: 1 − H(1) √(1 − ω) (Chandrasekhar)."""
    return float(1.0 - chandrasekhar_h(1.0, albedo) * np.sqrt(1.0 - float(albedo)))


# ---- private helpers ----------------------------------------------------------------------


def _distances(r, mm_per_unit, name: str) -> np.ndarray:
    r = np.asarray(r, dtype=np.float64) * float(mm_per_unit)
    if not np.all(np.isfinite(r)):
        raise ValueError(f"{name}: distances r must be finite")
    if np.any(r < 0):
        raise ValueError(f"{name}: distances r must be >= 0")
    return r


@functools.lru_cache(maxsize=64)
def _fresnel_moments(eta: float) -> tuple[float, float]:
    if not (np.isfinite(eta) and eta > 0):
        raise ValueError(f"fresnel_moments: eta must be finite and > 0, got {eta}")
    inside = 1.0 / eta  # seen from inside, the outside is relative index 1/η
    edges = [0.0, 1.0]
    if inside < 1.0:
        edges = [0.0, float(np.sqrt(1.0 - inside * inside)), 1.0]
    out = []
    for power in (1, 2):
        total = 0.0

        def reflect(m: float, power: int = power) -> float:
            return (1.0 - float(fresnel_transmittance(m, inside))) * m**power

        for a, b in zip(edges[:-1], edges[1:], strict=True):
            value, _ = integrate.quad(
                reflect,
                a,
                b,
                epsabs=1e-13,
                epsrel=1e-12,
                limit=_LIMIT,
            )
            total += value
        out.append(total)
    return out[0], out[1]


class _Params:
    """One channel's constants."""

    def __init__(self, material: DipoleMaterial, c: int) -> None:
        self.ss_ = float(material.sigma_s_prime[c])
        self.sa = float(material.sigma_a[c])
        self.st = self.ss_ + self.sa
        self.alpha = self.ss_ / self.st
        self.eta = material.eta
        fm1, fm2 = _fresnel_moments(material.eta)
        self.c_phi = 0.25 * (1.0 - 2.0 * fm1)
        self.c_e = 0.5 * (1.0 - 3.0 * fm2)
        self.D = (2.0 * self.sa + self.st) / (3.0 * self.st**2)
        self.str_ = np.sqrt(self.sa / self.D)
        self.zb = 2.0 * (1.0 + 3.0 * fm2) / (1.0 - 2.0 * fm1) * self.D
        self.root = np.sqrt(max(self.eta * self.eta - 1.0, 0.0))

    def point(self, r: float, t) -> np.ndarray:
        """E_pt(r, t), unit point source at depth t (array)."""
        zv = t + 2.0 * self.zb
        dr = np.sqrt(r * r + t * t)
        dv = np.sqrt(r * r + zv * zv)
        er, ev = np.exp(-self.str_ * dr), np.exp(-self.str_ * dv)
        phi = (er / dr - ev / dv) / (4.0 * np.pi * self.D)
        flux = (
            t * (1.0 + self.str_ * dr) * er / dr**3 + zv * (1.0 + self.str_ * dv) * ev / dv**3
        ) / (4.0 * np.pi)
        return self.c_phi * phi + self.c_e * flux

    def ms(self, r: float) -> float:
        def f(t):
            kappa = -np.expm1(-2.0 * self.st * (np.sqrt(r * r + t * t) + t))
            return self.alpha * self.ss_ * np.exp(-self.st * t) * kappa * self.point(r, t)

        return _quad_split(f, 0.0, [r, 1.0 / self.st])

    def ss(self, r: float) -> float:
        inside = 1.0 / self.eta

        def f(t):
            d = np.sqrt(r * r + t * t)
            mu = t / d
            transmit = float(fresnel_transmittance(mu, inside))
            return self.ss_ * np.exp(-self.st * (t + d)) * transmit * mu / (4.0 * np.pi * d * d)

        return _quad_split(f, r * self.root, [r, 1.0 / self.st])

    def total_point(self, t: float) -> float:
        """∫ E_pt(r, t) 2πr dr, closed form (module docstring)."""
        e0 = np.exp(-self.str_ * t)
        e1 = np.exp(-self.str_ * (t + 2.0 * self.zb))
        if self.str_ > 0.0:
            phi = (e0 - e1) / (2.0 * self.D * self.str_)
        else:
            phi = self.zb / self.D
        return self.c_phi * phi + 0.5 * self.c_e * (e0 + e1)

    def kappa_part(self, t: float) -> float:
        """∫ e^{−2σt′(d_r + t)} E_pt(r, t) 2πr dr, in u = d_r − t (r dr = d_r dd_r)."""
        rate = 2.0 * self.st

        def f(u):
            d = t + u
            r = np.sqrt(max(d * d - t * t, 0.0))
            return np.exp(-rate * (d + t)) * self.point(r, t) * 2.0 * np.pi * d

        return _quad_split(f, 0.0, [1.0 / rate])

    def total_ms(self) -> float:
        def f(t):
            return (
                self.alpha
                * self.ss_
                * np.exp(-self.st * t)
                * (self.total_point(t) - self.kappa_part(t))
            )

        return _quad_split(f, 0.0, [1.0 / self.st])

    def total_ss(self) -> float:
        inside = 1.0 / self.eta
        edges = [0.0, 1.0]
        if inside < 1.0:
            edges = [float(np.sqrt(1.0 - inside * inside)), 1.0]
        value, _ = integrate.quad(
            lambda m: float(fresnel_transmittance(m, inside)) * m / (1.0 + m),
            *edges,
            epsabs=1e-13,
            epsrel=1e-12,
            limit=_LIMIT,
        )
        return 0.5 * self.alpha * value


def _quad_split(f, a: float, scales) -> float:
    """∫_a^∞ f, split at a + each positive scale (and 10× it) so the adaptive rule sees the
    features; raises if the estimated error exceeds 1e-7 of the value."""
    cuts = sorted({a + s * k for s in scales if s > 0 for k in (1.0, 10.0)})
    points = [a, *cuts]
    total, error = 0.0, 0.0
    with warnings.catch_warnings():
        # quad warns of round-off near the requested 1e-9; its error estimate is checked below
        warnings.simplefilter("ignore", integrate.IntegrationWarning)
        for lo, hi in zip(points, [*points[1:], np.inf], strict=True):
            v, e = integrate.quad(f, lo, hi, epsabs=0.0, epsrel=_EPSREL, limit=_LIMIT)
            total, error = total + v, error + e
    if not np.isfinite(total) or error > 1e-7 * abs(total) + 1e-300:
        raise ArithmeticError(f"profiles: quadrature did not converge ({total} ± {error})")
    return total
