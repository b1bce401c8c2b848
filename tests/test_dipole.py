"""Dipole subsurface scattering: closed forms, the published table, and the scatter sum."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import sphere_samples
from tolerances import DIPOLE as TOL

from sushi_prt.base import materials
from sushi_prt.base.materials import MATERIALS
from sushi_prt.sss import dipole

integrate = pytest.importorskip("scipy.integrate")


# Jensen et al. 2001, Figure 5, published total diffuse reflectance (R, G, B).
PUBLISHED_RD = {
    "apple": (0.85, 0.84, 0.53),
    "chicken1": (0.31, 0.15, 0.10),
    "chicken2": (0.32, 0.16, 0.10),
    "cream": (0.98, 0.90, 0.73),
    "ketchup": (0.16, 0.01, 0.00),
    "marble": (0.83, 0.79, 0.75),
    "potato": (0.77, 0.62, 0.21),
    "skimmilk": (0.81, 0.81, 0.69),
    "skin1": (0.44, 0.22, 0.13),
    "skin2": (0.63, 0.44, 0.34),
    "spectralon": (1.0, 1.0, 1.0),
    "wholemilk": (0.91, 0.88, 0.76),
}
KNOWN_OFF = {("chicken1", 2)}  # REFERENCE.md: the table does not reproduce Chicken1 blue


def relative_error(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def test_table_has_every_material():
    assert set(MATERIALS) == set(PUBLISHED_RD)


@pytest.mark.parametrize("name", sorted(PUBLISHED_RD))
def test_closed_form_matches_published_rd(name):
    got = materials.material(name).diffuse_reflectance()
    want = np.array(PUBLISHED_RD[name])
    for c in range(3):
        if (name, c) in KNOWN_OFF:
            continue
        assert abs(got[c] - want[c]) <= TOL["table_rd"], (name, c, got[c], want[c])


def test_chicken1_blue_is_the_known_exception():
    got = materials.material("chicken1").diffuse_reflectance()[2]
    assert abs(got - 0.10) > TOL["table_rd"], got


@pytest.mark.parametrize("name", sorted(MATERIALS))
def test_profile_integrates_to_total(name):
    m = MATERIALS[name]
    total = m.diffuse_reflectance()
    for c in range(3):
        # Split at a few diffusion lengths so quad sees the peak and the tail separately.
        knee = 10.0 * float(m.z_v[c])
        f = lambda r, c=c: dipole.rd(m, np.array([r]))[0, c] * 2.0 * np.pi * r  # noqa: E731
        head = integrate.quad(f, 0.0, knee, epsabs=0, epsrel=1e-12, limit=200)[0]
        tail = integrate.quad(f, knee, np.inf, epsabs=0, epsrel=1e-12, limit=200)[0]
        got = head + tail
        assert abs(got - total[c]) <= TOL["integral"] * total[c], (name, c, got, total[c])


@pytest.mark.parametrize("name", ["marble", "skin1", "spectralon"])
def test_tail_closed_form(name):
    m = MATERIALS[name]
    r0 = dipole.cutoff_radius(m)
    want = [
        integrate.quad(
            lambda r, c=c: dipole.rd(m, np.array([r]))[0, c] * 2 * np.pi * r,
            r0,
            np.inf,
            epsabs=0,
            epsrel=1e-12,
            limit=200,
        )[0]
        for c in range(3)
    ]
    got = dipole.tail_reflectance(m, r0)
    np.testing.assert_allclose(got, want, rtol=0, atol=TOL["tail"] * m.diffuse_reflectance().max())
    np.testing.assert_allclose(dipole.tail_reflectance(m, 0.0), m.diffuse_reflectance(), rtol=1e-14)


def test_rd_shapes_units_and_domain():
    m = materials.material("skin1")
    r = np.linspace(0.0, 5.0, 7)
    assert dipole.rd(m, r).shape == (7, 3)
    assert dipole.rd(m, r.reshape(7, 1)).shape == (7, 1, 3)
    # 1 scene unit = 10 mm: R_d at 0.5 units is R_d at 5 mm.
    np.testing.assert_allclose(dipole.rd(m, [0.5], mm_per_unit=10.0), dipole.rd(m, [5.0]))
    assert np.all(np.diff(dipole.rd(m, r), axis=0) < 0)  # monotone decreasing
    assert np.all(np.isnan(dipole.rd(m, [np.nan])))
    with pytest.raises(ValueError):
        dipole.rd(m, [-1.0])


def test_cutoff_radius_definitions():
    m = materials.material("marble")
    r_value = dipole.cutoff_radius(m, 1e-4, criterion="value")
    ratio = dipole.rd(m, [r_value])[0] / dipole.rd(m, [0.0])[0]
    np.testing.assert_allclose(ratio.max(), 1e-4, rtol=1e-8)
    assert np.all(ratio <= 1e-4 * (1 + 1e-8))
    r_energy = dipole.cutoff_radius(m)  # default: energy, 1e-3
    share = dipole.tail_reflectance(m, r_energy) / m.diffuse_reflectance()
    np.testing.assert_allclose(share.max(), 1e-3, rtol=1e-8)
    print(f"marble: value cutoff {r_value:.3f} mm, energy(1e-3) cutoff {r_energy:.3f} mm")
    with pytest.raises(ValueError):
        dipole.cutoff_radius(m, criterion="area")
    with pytest.raises(ValueError):
        dipole.cutoff_radius(m, tolerance=0.0)


@pytest.mark.parametrize(
    ("name", "tolerance", "criterion"), [("skin1", 1e-4, "value"), ("marble", 1e-3, "energy")]
)
def test_slab_reproduces_total_reflectance(name, tolerance, criterion):
    m = materials.material(name)
    cutoff = dipole.cutoff_radius(m, tolerance, criterion)
    spacing = 0.25 * float(m.z_r.min())  # ≪ 1/σtr and resolves the peak at r ≲ z_r
    half = int(np.ceil(1.05 * cutoff / spacing))
    xs = spacing * np.arange(-half, half + 1)
    x, y = np.meshgrid(xs, xs, indexing="ij")
    points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    areas = np.full(len(points), spacing * spacing)
    irradiance = np.ones((len(points), 3, 1))
    got = dipole.scatter_sum(points, areas, irradiance, m, cutoff, receivers=np.zeros((1, 3)))
    want = m.diffuse_reflectance()
    lost = dipole.tail_reflectance(m, cutoff) / want
    print(f"{name}: slab {got[0, :, 0]} vs R_d,total {want} (tail beyond cut-off {lost})")
    np.testing.assert_allclose(got[0, :, 0], want, rtol=TOL["slab"])


def test_cutoff_sum_equals_exact_when_cutoff_covers_the_object():
    m = materials.material("marble")  # cut-off 14.6 mm > the sphere's 6 mm diameter
    points, areas = sphere_samples(3000, 3.0)
    rng = np.random.default_rng(0)
    irradiance = rng.normal(size=(len(points), 3, 4))
    cut = dipole.scatter_sum(points, areas, irradiance, m)
    exact = dipole.scatter_sum(points, areas, irradiance, m, exact=True)
    err = relative_error(cut, exact)
    print(f"3 mm sphere, marble: cut-off vs exact relative error {err:.3e}")
    assert err <= TOL["same_sum"], err


def test_cutoff_sum_vs_exact_on_a_sphere():
    """Each cut-off leaves out the light from beyond it: a share ``tail_reflectance(r) /
    R_d,total`` of what a uniformly lit receiver gets back. With irradiance uniform in [0, 1]
    (the lost neighbourhood at most twice as bright as the mean the kept one sees), the sum's
    relative error is at most twice the largest channel's share (measured: 0.87–1.03 × the
    share)."""
    m = materials.material("skin1")
    points, areas = sphere_samples(4000, 30.0)  # diameter 60 mm > the cut-offs below
    rng = np.random.default_rng(1)
    irradiance = rng.uniform(size=(len(points), 3, 4))
    exact = dipole.scatter_sum(points, areas, irradiance, m, exact=True)
    cutoffs = {
        "default (energy 1e-3)": dipole.cutoff_radius(m),
        "energy 1e-4": dipole.cutoff_radius(m, 1e-4, criterion="energy"),
        "value 1e-4": dipole.cutoff_radius(m, 1e-4, criterion="value"),
    }
    for label, radius in cutoffs.items():
        got = dipole.scatter_sum(points, areas, irradiance, m, radius)
        err = relative_error(got, exact)
        share = float((dipole.tail_reflectance(m, radius) / m.diffuse_reflectance()).max())
        bound = TOL["cutoff_share_factor"] * share
        print(f"30 mm sphere, skin1, {label} cut-off {radius:.2f} mm: relative error {err:.3e}, "
              f"share left out {share:.3e}")
        assert err <= bound, f"{label}: relative error {err:.3e} > {bound:.3e} (share {share:.3e})"
        # positive terms: truncation only removes energy
        assert np.all(got <= exact * (1 + 1e-12)), f"{label}: the cut-off sum exceeds the exact"


def test_scatter_sum_shapes_units_and_checks():
    m = materials.material("skin1")
    points, areas = sphere_samples(500, 5.0)
    irradiance = np.random.default_rng(2).uniform(size=(500, 3, 9))
    out = dipole.scatter_sum(points, areas, irradiance, m)
    assert out.shape == (500, 3, 9) and out.dtype == np.float64
    # The same sphere in centimetres.
    scaled = dipole.scatter_sum(points / 10.0, areas / 100.0, irradiance, m, mm_per_unit=10.0)
    np.testing.assert_allclose(scaled, out, rtol=1e-12)
    # SH coefficients are scattered independently and linearly.
    np.testing.assert_allclose(
        dipole.scatter_sum(points, areas, irradiance[:, :, 3:4], m), out[:, :, 3:4], rtol=1e-12
    )
    some = dipole.scatter_sum(points, areas, irradiance, m, receivers=points[:7])
    np.testing.assert_allclose(some, out[:7], rtol=1e-12)
    with pytest.raises(ValueError):
        dipole.scatter_sum(points, areas, irradiance[:, :1], m)
    with pytest.raises(ValueError):
        dipole.scatter_sum(points, areas[:-1], irradiance, m)
    with pytest.raises(ValueError):
        dipole.scatter_sum(np.where(points == points[0, 0], np.nan, points), areas, irradiance, m)
    with pytest.raises(ValueError):
        dipole.scatter_sum(points, areas, irradiance, m, cutoff=-1.0)


def test_material_lookup():
    assert materials.material("Marble") is MATERIALS["marble"]
    with pytest.raises(KeyError, match="marble") as info:
        materials.material("marbel")
    assert "did you mean 'marble'" in str(info.value)
    assert "wholemilk" in str(info.value)  # lists the names


def test_material_validation_and_derived():
    m = materials.material("marble")
    np.testing.assert_allclose(m.sigma_t_prime, m.sigma_a + m.sigma_s_prime)
    np.testing.assert_allclose(m.z_v, m.z_r * (1 + 4 * m.A / 3))
    assert not m.sigma_a.flags.writeable
    with pytest.raises(ValueError, match="sigma_a"):
        materials.DipoleMaterial([1, 1, 1], [-1, 0, 0], 1.3)
    with pytest.raises(ValueError, match="sigma_s_prime"):
        materials.DipoleMaterial([1, 1], [0, 0, 0], 1.3)
    with pytest.raises(ValueError, match="eta"):
        materials.DipoleMaterial([1, 1, 1], [0, 0, 0], 0.0)


def test_fresnel_transmittance():
    eta = 1.3
    normal = ((eta - 1) / (eta + 1)) ** 2
    got = materials.fresnel_transmittance(np.array([1.0, 0.0, -0.5, np.nan]), eta)
    np.testing.assert_allclose(got[:3], [1 - normal, 0.0, 0.0], atol=TOL["fresnel"])
    assert np.isnan(got[3])
    # eta = 1: no boundary.
    np.testing.assert_allclose(materials.fresnel_transmittance(np.linspace(0.01, 1, 5), 1.0), 1.0)
    # F_dr is the hemispherical average 2∫F_r cos dcos of light meeting the boundary from inside.
    c = np.linspace(0.0, 1.0, 200001)
    for eta_ in (1.3, 1.5):
        inside = 1 - materials.fresnel_transmittance(c, 1.0 / eta_)
        f_avg = 2 * integrate.trapezoid(inside * c, c)
        f_dr = materials.DipoleMaterial([1, 1, 1], [0, 0, 0], eta_).f_dr
        print(f"eta {eta_}: exact Fresnel diffuse reflectance {f_avg:.5f} vs F_dr fit {f_dr:.5f}")
        assert abs(f_avg - f_dr) <= TOL["f_dr_fit"], (f_avg, f_dr)
    # Total internal reflection for eta < 1 past the critical angle.
    assert materials.fresnel_transmittance(0.1, 1 / 1.5) == 0.0


def test_disc_reflectance_limits():
    m = materials.material("skin1")
    np.testing.assert_allclose(dipole.disc_reflectance(m, 0.0), 0.0, atol=1e-15)
    np.testing.assert_allclose(dipole.disc_reflectance(m, 1e4), m.diffuse_reflectance(), rtol=1e-12)
    # Small discs: ∫ R_d 2πr dr ≈ R_d(0) π ρ².
    rho = 1e-3 * float(m.z_r.min())
    np.testing.assert_allclose(
        dipole.disc_reflectance(m, rho), dipole.rd(m, [0.0])[0] * np.pi * rho**2, rtol=1e-4
    )


@pytest.mark.parametrize("spacing_per_length", [0.05, 0.2, 0.5, 1.0, 3.0, 30.0])
def test_slab_any_sampling_density(spacing_per_length):
    """The area kernel keeps a uniformly lit slab within 2 % of R_d,total at any spacing, from
    far below the diffusion length (the quadrature) to far above it (the local limit); the
    point rule R_d(r) A overshoots without bound as samples get coarse."""
    m = materials.material("marble")
    spacing = spacing_per_length / float(m.sigma_tr.min())
    cutoff = dipole.cutoff_radius(m, 1e-2)
    half = int(np.ceil(1.05 * cutoff / spacing)) + 1
    xs = spacing * np.arange(-half, half + 1)
    x, y = np.meshgrid(xs, xs, indexing="ij")
    points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    areas = np.full(len(points), spacing * spacing)
    centre = np.zeros((1, 3))
    ones = np.ones((len(points), 3, 1))
    got = dipole.scatter_sum(points, areas, ones, m, cutoff, receivers=centre)[0, :, 0]
    near = np.linalg.norm(points, axis=1) < cutoff
    point_rule = (dipole.rd(m, np.linalg.norm(points[near], axis=1)) * areas[near, None]).sum(0)
    want = dipole.disc_reflectance(m, cutoff)  # the slab's light within the cut-off
    print(f"spacing {spacing:.3g} mm: kernel {got}, point rule {point_rule}, want {want}")
    np.testing.assert_allclose(got, want, rtol=TOL["area_kernel_slab"])
    if spacing_per_length >= 1.0:
        assert np.all(point_rule > 2.0 * want), point_rule


def test_area_kernel_limits():
    m = materials.material("skin1")
    area = 0.01
    rho = np.sqrt(area / np.pi)
    far = np.array([50 * rho, 200 * rho])
    np.testing.assert_allclose(
        dipole.area_kernel(m, far, area), dipole.rd(m, far) * area, rtol=2e-3
    )
    np.testing.assert_allclose(dipole.area_kernel(m, 0.0, area), dipole.disc_reflectance(m, rho))
    below, above = dipole.area_kernel(m, [rho * (1 - 1e-9), rho * (1 + 1e-9)], area)
    np.testing.assert_allclose(below, above, rtol=1e-6)  # continuous at r = ρ
    np.testing.assert_allclose(dipole.area_kernel(m, [0.0, 1.0], 0.0), 0.0)
    # Units: 1 scene unit = 10 mm.
    np.testing.assert_allclose(
        dipole.area_kernel(m, 0.05, 1e-4, mm_per_unit=10.0), dipole.area_kernel(m, 0.5, 0.01)
    )
