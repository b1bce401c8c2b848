"""Photon beam diffusion (sushi_prt.sss.profiles) against closed forms and exact transport.

The exact reference is Chandrasekhar's: the total diffuse reflectance of a semi-infinite,
index-matched, isotropically scattering medium under a normal beam is 1 − H(1) √(1 − ω), with
the H-function from its integral equation (checked against the tabulated H(1) = 2.9078 for
ω = 1 and the closed-form zeroth moment). PBD and the classical dipole are approximations:
their errors there are deterministic (quadrature to ~1e-8) and asserted as measured, with margin.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import simpson

from sushi_prt.base.materials import MATERIALS, DipoleMaterial
from sushi_prt.sh.transfer import diffuse_transmittance
from sushi_prt.sss import profiles

ALBEDOS = (0.5, 0.7, 0.9, 0.95, 0.99, 0.999)


def _medium(albedos) -> DipoleMaterial:
    """σt′ = 1 per mm, isotropic: σs′ = ω, σa = 1 − ω per channel; index-matched boundary."""
    albedos = np.asarray(albedos, dtype=np.float64)
    return DipoleMaterial(albedos, 1.0 - albedos, 1.0)


def test_h_function_tabulated_and_moment():
    # Chandrasekhar, Radiative Transfer, Table V: H(1) = 2.9078 for conservative scattering
    assert abs(profiles.chandrasekhar_h(1.0, 1.0) - 2.9078) < 1e-4
    # zeroth moment: ∫ H dμ = 2 (1 − √(1 − ω)) / ω (closed form)
    x, w = np.polynomial.legendre.leggauss(200)
    x, w = 0.5 * (x + 1.0), 0.5 * w
    for albedo in (0.3, 0.8, 0.99, 1.0):
        moment = float(np.sum(w * profiles.chandrasekhar_h(x, albedo)))
        exact = 2.0 * (1.0 - np.sqrt(1.0 - albedo)) / albedo
        assert abs(moment - exact) < 1e-6, (albedo, moment, exact)


def test_fresnel_moments_reciprocity():
    # 1 − 2 FM1(η) = (1 − F_dr,ext(η)) / η²: inside moments by our quadrature of the exact
    # reflectance vs the outside's cosine-weighted transmittance by the SH-weight quadrature
    for eta in (1.0, 1.3, 1.5):
        fm1, fm2 = profiles.fresnel_moments(eta)
        expected = diffuse_transmittance(eta) / eta**2
        assert abs((1.0 - 2.0 * fm1) - expected) < 1e-6, (eta, 1.0 - 2.0 * fm1, expected)
        assert 0.0 <= fm2 <= fm1
    assert profiles.fresnel_moments(1.0)[0] < 1e-12


def test_single_scattering_closed_form():
    # index-matched: ρ_ss = (ω/2)(1 − ln 2) exactly
    m = _medium(ALBEDOS[:3])
    _, ss = profiles.total_reflectance(m, parts=True)
    exact = 0.5 * np.array(ALBEDOS[:3]) * (1.0 - np.log(2.0))
    np.testing.assert_allclose(ss, exact, rtol=1e-9)


def test_total_against_chandrasekhar():
    pbd, dipole, exact = [], [], []
    for chunk in (ALBEDOS[:3], ALBEDOS[3:]):
        m = _medium(chunk)
        pbd.extend(profiles.total_reflectance(m))
        dipole.extend(m.diffuse_reflectance())
        exact.extend(profiles.isotropic_albedo_reflectance(a) for a in chunk)
    pbd_rel = np.array(pbd) / np.array(exact) - 1.0
    dipole_rel = np.array(dipole) / np.array(exact) - 1.0
    table = "\n".join(
        f"omega {a}: exact {e:.5f} pbd {p:+.4f} dipole {d:+.4f}"
        for a, e, p, d in zip(ALBEDOS, exact, pbd_rel, dipole_rel, strict=True)
    )
    # measured (deterministic, quadrature ~1e-8): PBD +10 % to +15 % high over ω in
    # [0.5, 0.999] (+10.2 % at 0.999, max +14.7 % at 0.9 of these); the dipole −24 % at
    # ω = 0.5 to −0.05 % at 0.999
    assert np.all(pbd_rel > 0.08) and np.all(pbd_rel < 0.16), table
    assert dipole_rel[0] < -0.2 and abs(dipole_rel[-1]) < 0.01, table
    # PBD is the better of the two at low albedo only
    assert abs(pbd_rel[0]) < abs(dipole_rel[0]) and abs(pbd_rel[-1]) > abs(dipole_rel[-1]), table


def test_profile_integrates_to_total():
    m = MATERIALS["skin1"]
    grosjean = (2 * m.sigma_a + m.sigma_t_prime) / (3 * m.sigma_t_prime**2)
    top = 40.0 / float(np.sqrt(m.sigma_a / grosjean).min())
    r = np.geomspace(1e-4, top, 81)  # tail beyond: < e^-40 of the profile's scale
    values = profiles.rd(m, r)
    integral = simpson(values * 2.0 * np.pi * r[:, None] ** 2, x=np.log(r), axis=0)
    total = profiles.total_reflectance(m)
    np.testing.assert_allclose(integral, total, rtol=1e-3)


def test_no_absorption_overshoot_is_the_models():
    # documented defect of the published model (module docstring): without absorption the
    # multiple-scattering part alone is 1 − (what κ removes), and single scattering is added
    m = _medium([1.0, 1.0, 1.0])
    ms, ss = profiles.total_reflectance(m, parts=True)
    assert np.all(ms < 1.0) and np.all(ms > 0.9), ms
    np.testing.assert_allclose(ss, 0.5 * (1.0 - np.log(2.0)), rtol=1e-9)


def test_parts_bounded_by_sources():
    m = MATERIALS["skin1"]
    ms, ss = profiles.total_reflectance(m, parts=True)
    alpha = m.alpha_prime
    assert np.all(ms > 0) and np.all(ms <= alpha**2)  # the diffusion source has power α′²
    assert np.all(ss > 0) and np.all(ss <= 0.5 * alpha * (1.0 - np.log(2.0)))


def test_shapes_and_bad_input():
    m = MATERIALS["marble"]
    assert profiles.rd(m, 1.0).shape == (3,)
    assert profiles.rd(m, np.ones((2, 3))).shape == (2, 3, 3)
    assert np.all(np.isinf(profiles.rd(m, 0.0)))
    values = profiles.rd(m, [0.5, 2.0])
    assert np.all(np.isfinite(values)) and np.all(values[0] > values[1])
    with pytest.raises(ValueError, match="finite"):
        profiles.rd(m, [1.0, np.nan])
    with pytest.raises(ValueError, match=">= 0"):
        profiles.rd(m, -1.0)
    with pytest.raises(ValueError, match="albedo"):
        profiles.chandrasekhar_h(1.0, 0.0)


def test_slab_radiance_convention():
    # F_t(η, 1) ρ L: the entered irradiance π L c and the exit normalisation 1 / c cancel
    m = MATERIALS["skin1"]
    normal = 1.0 - ((m.eta - 1.0) / (m.eta + 1.0)) ** 2  # F_t at normal incidence, closed form
    expected = normal * profiles.total_reflectance(m) * 2.0
    np.testing.assert_allclose(profiles.pbd_slab_radiance(m, 2.0), expected, rtol=1e-12)
    assert abs(profiles.bake_scale(m) * diffuse_transmittance(m.eta) - 1.0) < 1e-12
