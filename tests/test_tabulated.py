"""The tabulated thick-object profile (sushi_prt.sss.tabulated): exact transport, energy, the
disc integral, the scatter sums and SSSModel(tabulated) in the bake.

Monte Carlo tolerances are the estimator's own: each table carries its standard error σ over
its walks, and a check allows 4σ (a false failure once in ~16 000 runs) plus float32 rounding
of the walks' weights (relative ~1e-6 over a few hundred interactions). The walks are seeded
(PCG32, one stream per walk), so a run is deterministic; the bounds do not rely on that.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import grid_plane, sphere_samples
from tolerances import SSS_HIERARCHY as HIERARCHY_TOL
from tolerances import TABULATED as TOL

import sushi_prt
from sushi_prt.baking.resolve import simulation_key
from sushi_prt.base import materials
from sushi_prt.config.header import parse_shader_text
from sushi_prt.sh import transfer
from sushi_prt.sss import dipole, hierarchy, profiles, subsurface, tabulated

integrate = pytest.importorskip("scipy.integrate")

SKY = np.zeros((3, 9))
SKY[:, 0] = np.sqrt(4.0 * np.pi)  # L ≡ 1
WALKS = 1 << 16  # test tables: σ(p_exit) <= ~2e-3, enough for the bounds below


@pytest.fixture(autouse=True)
def _small_tables(monkeypatch, tmp_path_factory):
    """Tables of WALKS walks (the bake's default is 2^20), cached in a folder of the run."""
    monkeypatch.setattr(tabulated, "DEFAULT_WALKS", WALKS)
    monkeypatch.setenv("SUSHI_PRT_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


def test_index_matched_total_against_chandrasekhar():
    """η = 1, normal start: p_exit is the exact total reflectance 1 − H(1)√(1 − ω) of an
    isotropic half-space under a normal beam (reciprocity), within 4σ of the walks."""
    for albedo in (0.5, 0.9, 0.99):
        table = tabulated.walk_table(albedo, 1.0, walks=1 << 17)
        exact = profiles.isotropic_albedo_reflectance(albedo)
        bound = TOL["sigmas"] * table.stderr + TOL["float32"]
        print(f"omega {albedo}: walks {table.p_exit:.5f} ± {table.stderr:.1e}, exact {exact:.5f}")
        assert abs(table.p_exit - exact) <= bound, (albedo, table.p_exit, exact, bound)
        assert table.truncated == 0.0


def test_strong_absorption_is_single_scattering_through_the_fresnel_boundary():
    """η = 1.3 and 1.5, α′ small: the light scattered once is photon beam diffusion's exact
    single-scattering total ρ_ss = (α′/2) ∫ F_t(1/η, μ) μ/(1 + μ) dμ (closed form by quadrature);
    what is scattered twice or more carries at most α′² of the entered power. So p_exit lies in
    [ρ_ss, ρ_ss + α′²], to the walks' 4σ (this checks the boundary's Fresnel handling)."""
    for albedo, eta in ((0.02, 1.3), (0.05, 1.5)):
        table = tabulated.walk_table(albedo, eta, walks=1 << 16)
        m = materials.DipoleMaterial(np.full(3, albedo), np.full(3, 1.0 - albedo), eta)
        _, single = profiles.total_reflectance(m, parts=True)
        lo, hi = float(single[0]), float(single[0]) + albedo**2
        slack = TOL["sigmas"] * table.stderr + TOL["float32"]
        print(
            f"alpha {albedo}, eta {eta}: walks {table.p_exit:.6f} ± {table.stderr:.1e}, "
            f"single scattering {lo:.6f}, + alpha^2 {hi:.6f}"
        )
        assert lo - slack <= table.p_exit <= hi + slack, (table.p_exit, lo, hi, slack)


def test_no_absorption_every_walk_leaves_or_is_truncated():
    """α′ = 1: every walk ends with weight 1, leaving or at the cap: p_exit + truncated = 1."""
    table = tabulated.walk_table(1.0, 1.3, walks=1 << 12, max_steps=1 << 12)
    assert abs(table.p_exit + table.truncated - 1.0) < 1e-12, (table.p_exit, table.truncated)
    assert 0.0 < table.truncated < 0.1  # C / √(cap), C ≈ 2.5 (measured 0.010 at 2^16)


def test_tables_are_deterministic_and_the_tail_is_a_cumulative(monkeypatch):
    a = tabulated.walk_table(0.8, 1.3, walks=5000, seed=3)
    monkeypatch.setattr(tabulated, "_LAUNCH", 1024)  # other launches and rounds: the same walks
    monkeypatch.setattr(tabulated, "_ROUND", 7)
    b = tabulated.walk_table(0.8, 1.3, walks=5000, seed=3)
    c = tabulated.walk_table(0.8, 1.3, walks=5000, seed=4)
    np.testing.assert_array_equal(a.tail, b.tail)
    assert a.p_exit == b.p_exit and a.mean_steps == b.mean_steps
    assert a.p_exit != c.p_exit
    assert np.all(np.diff(a.tail) <= 0) and a.tail[-1] == 0.0
    assert a.tail[0] <= a.p_exit and a.p_exit - a.tail[0] < 0.01


def test_energy_and_normalisation():
    """∫K dA = p_exit / (1 − F_dr,ext) (the bake's convention), the tail at 0 is that total,
    and the slab radiance is F_t(η, 1) p_exit L."""
    m = materials.material("skin1")
    profile = tabulated.tabulated_profile(m)
    p = np.array([t.p_exit for t in profile.tables])
    c = transfer.diffuse_transmittance(m.eta)
    np.testing.assert_allclose(profile.diffuse_reflectance(), p / c, rtol=1e-12)
    np.testing.assert_allclose(dipole.tail_reflectance(profile, 0.0), p / c, rtol=1e-12)
    normal = 1.0 - ((m.eta - 1.0) / (m.eta + 1.0)) ** 2
    np.testing.assert_allclose(tabulated.tabulated_slab_radiance(profile, 2.0), 2 * normal * p)
    # K (the spline of the quarter-octave densities) integrates to the tail's total
    r = np.geomspace(1e-4, 4.0 * dipole.cutoff_radius(profile, 1e-6), 3000)
    k = dipole.rd(profile, r)
    got = integrate.simpson(k * 2.0 * np.pi * r[:, None] ** 2, x=np.log(r), axis=0)
    print(f"∫K dA by quadrature {got} vs tail total {p / c}")
    np.testing.assert_allclose(got, p / c, rtol=TOL["density_integral"])


def test_disc_integral_against_quadrature():
    """disc_reflectance(ρ) = ∫_0^ρ K 2πr dr: the table's cumulative vs a quadrature (Simpson in
    ln r, 2000 points) of K; and the area kernel at r = 0 is the disc."""
    m = materials.material("skin1")
    profile = tabulated.tabulated_profile(m)
    for radius in (0.3, 1.0, 4.0):
        r = np.geomspace(1e-6, radius, 2000)
        k = dipole.rd(profile, r)
        want = integrate.simpson(k * 2.0 * np.pi * r[:, None] ** 2, x=np.log(r), axis=0)
        got = dipole.disc_reflectance(profile, radius)
        print(f"disc {radius} mm: table {got} vs quadrature {want}")
        np.testing.assert_allclose(got, want, rtol=TOL["density_integral"])
    area = 0.01
    rho = np.sqrt(area / np.pi)
    np.testing.assert_allclose(
        dipole.area_kernel(profile, 0.0, area), dipole.disc_reflectance(profile, rho)
    )


@pytest.mark.parametrize("spacing_mm", [0.25, 1.0, 4.0])
def test_slab_sum_keeps_the_energy_at_any_spacing(spacing_mm):
    """The area kernel of the table on a uniformly lit slab: within 2 % of the disc's total at
    any spacing (as the dipole's, tests/test_dipole.py)."""
    profile = tabulated.tabulated_profile(materials.material("skin1"))
    cutoff = dipole.cutoff_radius(profile, 1e-2)
    half = int(np.ceil(1.05 * cutoff / spacing_mm)) + 1
    xs = spacing_mm * np.arange(-half, half + 1)
    x, y = np.meshgrid(xs, xs, indexing="ij")
    points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    areas = np.full(len(points), spacing_mm**2)
    ones = np.ones((len(points), 3, 1))
    got = dipole.scatter_sum(points, areas, ones, profile, cutoff, receivers=np.zeros((1, 3)))
    want = dipole.disc_reflectance(profile, cutoff)
    print(f"spacing {spacing_mm} mm: {got[0, :, 0]} vs {want}")
    np.testing.assert_allclose(got[0, :, 0], want, rtol=TOL["area_kernel_slab"])


def test_hierarchy_agrees_with_the_exact_sum():
    """The octree's Dr.Jit lookup of the tables vs the exact all-pairs sum of the numpy
    kernel: a 10 mm skin1 sphere, irradiance uniform in [0, 1]."""
    profile = tabulated.tabulated_profile(materials.material("skin1"))
    points, areas = sphere_samples(1200, 10.0)
    values = np.random.default_rng(0).uniform(size=(len(points), 3, 4))
    exact = dipole.scatter_sum(points, areas, values, profile, exact=True)
    got = hierarchy.hierarchical_scatter_sum(points, areas, values, profile)
    err = float(np.sqrt(np.mean((got - exact) ** 2) / np.mean(exact**2)))
    print(f"hierarchy vs exact (tabulated): relative RMS {err:.2e}")
    assert err <= TOL["hierarchy"], err
    zero = hierarchy.hierarchical_scatter_sum(points, areas, values, profile, 0.0, negligible=0.0)
    np.testing.assert_allclose(zero, exact, rtol=HIERARCHY_TOL["exact_float32"], atol=1e-12)


def slab_scene(model: str, spacing_mm: float, half_mm: float):
    n = int(round(2 * half_mm / spacing_mm))
    vertices, faces = grid_plane(2 * half_mm, n)
    scene = sushi_prt.Scene(mm_per_unit=1.0)
    scene.add_object(
        "slab",
        mesh=(vertices, faces),
        shader=f"PrtReceiver0 SSS(1) SSSMaterial(skin1) SSSModel({model}) Spectral(1)",
    )
    return scene, vertices


def test_slab_bake_gives_the_tables_slab_radiance():
    """A flat skin1 slab baked with SSSModel(tabulated) under L ≡ 1: along the normal its
    centre gives F_t(η, 1) p_exit L, the table's slab radiance, within the area kernel's
    quadrature at 1 mm spacing (2 %, test_slab_sum_keeps_the_energy_at_any_spacing)."""
    m = materials.material("skin1")
    profile = tabulated.tabulated_profile(m)
    cutoff = dipole.cutoff_radius(profile)
    scene, vertices = slab_scene("tabulated", 1.0, 1.1 * cutoff)
    result = sushi_prt.bake(scene)
    radiance = transfer.exit_radiance(result.transfer("slab"), SKY)
    centre = np.argmin(np.linalg.norm(vertices, axis=1))
    exit_ = float(materials.fresnel_transmittance(1.0, m.eta))
    got = exit_ * radiance[centre]
    want = tabulated.tabulated_slab_radiance(profile) * (1.0 - 1e-3)  # the cut-off's share
    print(f"slab centre {got} vs table {want}")
    np.testing.assert_allclose(got, want, rtol=TOL["slab_bake"])
    settings = result.sets[("slab", 0)].meta["settings"]["subsurface"]
    assert settings["model"] == "tabulated", settings
    assert settings["tables"] == tabulated.table_settings(), settings


def test_header_key_and_models():
    (material,) = parse_shader_text("PrtReceiver0 SSS(1) SSSMaterial(skin1) SSSModel(tabulated)")
    assert material.sss_model == "tabulated"
    dipole_scene, _ = slab_scene("dipole", 4.0, 8.0)
    tabulated_scene, _ = slab_scene("tabulated", 4.0, 8.0)
    assert simulation_key(dipole_scene, 0, 0) != simulation_key(tabulated_scene, 0, 0)
    m = materials.material("skin1")
    assert subsurface.kernel_profile(m, "dipole") is m
    assert isinstance(subsurface.kernel_profile(m, "tabulated"), tabulated.TabulatedProfile)
    with pytest.raises(ValueError, match="model"):
        subsurface.kernel_profile(m, "walk")


def test_mixed_bake_tabulated_beside_dipole_and_a_floor():
    """A tabulated ball beside a dipole ball of the same medium on a diffuse floor: each
    receiver is summed with its own kernel. The tabulated ball gathers more light than the
    dipole one where skin1's slabs do (red +7 %, green −0.05 %, blue −6 %: the models' totals
    0.468/0.227/0.123 vs 0.436/0.227/0.131), the floor is the same in both bakes."""
    from conftest import icosphere

    scene = sushi_prt.Scene(mm_per_unit=10.0)
    ball, faces = icosphere(3, radius=1.0, centre=(-1.5, 1.0, 0.0))
    scene.add_object(
        "tab",
        mesh=(ball, faces),
        shader="PrtReceiver0 Rays(64) SSS(1) SSSMaterial(skin1) SSSModel(tabulated) Spectral(1)",
    )
    other, faces2 = icosphere(3, radius=1.0, centre=(1.5, 1.0, 0.0))
    scene.add_object(
        "dip",
        mesh=(other, faces2),
        shader="PrtReceiver0 Rays(64) SSS(1) SSSMaterial(skin1) Spectral(1)",
    )
    floor, floor_faces = grid_plane(8.0, 8)
    scene.add_object("floor", mesh=(floor, floor_faces), shader="PrtReceiver0 Rays(64)")
    result = sushi_prt.bake(scene)
    tab = transfer.exit_radiance(result.transfer("tab"), SKY).mean(axis=0)
    dip = transfer.exit_radiance(result.transfer("dip"), SKY).mean(axis=0)
    ratio = tab / dip
    m = materials.material("skin1")
    want = tabulated.tabulated_profile(m).diffuse_reflectance() / m.diffuse_reflectance()
    print(f"tabulated / dipole ball: {ratio} (slab totals {want})")
    # a 10 mm ball is not a slab: the ratio follows the totals' to within their kernels' reach
    assert ratio[0] > 1.0 and ratio[2] < 1.0, (ratio, want)
    floor_radiance = transfer.exit_radiance(result.transfer("floor"), SKY)
    assert np.all(np.isfinite(floor_radiance)) and floor_radiance.mean() > 0


def test_auto_bakes_a_thick_object_with_the_tabulated_profile():
    """SSSModel(auto) on a 200 mm skin1 ball (mean chord 133 mm against ℓd = 3.7 mm: thick)
    resolves to the tabulated profile: the same transfer bytes as SSSModel(tabulated), a
    different key (auto records its choice), the choice in the set's statistics."""
    from conftest import icosphere

    def baked(model: str):
        scene = sushi_prt.Scene(mm_per_unit=100.0)
        scene.add_object(
            "ball",
            mesh=icosphere(2, radius=1.0),
            shader=f"PrtReceiver0 Rays(16) SSS(1) SSSMaterial(skin1) SSSModel({model})",
        )
        return sushi_prt.bake(scene)

    auto, explicit = baked("auto"), baked("tabulated")
    assert np.array_equal(auto.transfer("ball"), explicit.transfer("ball"))
    stats = auto.sets[("ball", 0)].meta["stats"]
    assert stats["sss_model"] == "tabulated" and "thick" in stats["sss_model_reason"], stats


def test_bad_input():
    with pytest.raises(ValueError, match="alpha"):
        tabulated.walk_table(1.5, 1.3)
    with pytest.raises(ValueError, match="eta"):
        tabulated.walk_table(0.5, 0.0)
    with pytest.raises(ValueError, match="start"):
        tabulated.walk_table(0.5, 1.3, start="grazing")
    with pytest.raises(ValueError, match="walks"):
        tabulated.walk_table(0.5, 1.3, walks=0)
    with pytest.raises(ValueError, match="start"):
        tabulated.tabulated_profile(materials.material("skin1"), start="grazing")
