"""SSS(1) in the bake: the slab, the local limit, scale, Fresnel, bounces, texels and errors."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from conftest import grid_plane, icosphere
from tolerances import SSS_HIERARCHY as HIERARCHY_TOL
from tolerances import SUBSURFACE as TOL

import sushi_prt
from sushi_prt import sh
from sushi_prt.baking import passes
from sushi_prt.baking.passes import simulate
from sushi_prt.baking.plan import plan_simulation
from sushi_prt.base import materials
from sushi_prt.base.errors import InputError, SceneError
from sushi_prt.base.mesh import MeshData
from sushi_prt.sh import transfer
from sushi_prt.sss import dipole, subsurface
from sushi_prt.surface.samples import vertex_samples

integrate = pytest.importorskip("scipy.integrate")

SKY = np.zeros((3, 9))
SKY[:, 0] = np.sqrt(4.0 * np.pi)  # L ≡ 1: coefficient Y00 = 1/√(4π)


def test_diffuse_transmittance_against_quadrature():
    for eta in (1.0, 1.5):
        integrand = lambda mu, e=eta: materials.fresnel_transmittance(mu, e) * mu  # noqa: E731
        want = 2.0 * integrate.quad(integrand, 0.0, 1.0)[0]
        got = transfer.diffuse_transmittance(eta)
        assert abs(got - want) <= TOL["diffuse_transmittance"], (eta, got, want)


def test_fresnel_weighted_unoccluded_transfer_matches_a_projection():
    normal = np.array([[0.3, 0.8, -0.52]])
    normal /= np.linalg.norm(normal)
    eta = 1.4

    def integrand(d):
        cos = d @ normal[0]
        return materials.fresnel_transmittance(cos, eta) * np.maximum(cos, 0.0) / np.pi

    want = sh.project_function(integrand, 4, n_theta=400)[0]
    got = transfer.unoccluded_transfer(normal, 4, eta)[0]
    print(f"quadrature {want[:4]} vs zonal weights {got[:4]}")
    np.testing.assert_allclose(got, want, rtol=0, atol=TOL["fresnel_projection"])


def slab_scene(material: str, spacing_mm: float, half_mm: float, mm_per_unit: float = 1.0):
    n = int(round(2 * half_mm / spacing_mm))
    vertices, faces = grid_plane(2 * half_mm / mm_per_unit, n)
    scene = sushi_prt.Scene(mm_per_unit=mm_per_unit)
    scene.add_object(
        "slab",
        mesh=(vertices, faces),
        shader=f"PrtReceiver0 SSS(1) SSSMaterial({material}) Spectral(1)",
    )
    return scene, vertices


def test_slab_bake_gives_total_diffuse_reflectance():
    """A flat slab under L ≡ 1: far from its edges L·T = R_d,total (2 ∫ F_t μ dμ): the dipole's
    total reflectance of the Fresnel-weighted irradiance. The slab is in metres (mm_per_unit
    1000) with vertices 1 mm apart, a quarter of marble's shortest diffusion length: the area
    kernel's quadrature error there is 1–2 % (tests/test_dipole.py sweeps the spacing and shows
    1 % for dense samples)."""
    mm_per_unit = 1000.0
    m = materials.material("marble")
    cutoff = dipole.cutoff_radius(m)
    scene, vertices = slab_scene("marble", 1.0, 1.1 * cutoff, mm_per_unit)
    result = sushi_prt.bake(scene)
    radiance = transfer.exit_radiance(result.transfer("slab"), SKY)
    centre = np.argmin(np.linalg.norm(vertices, axis=1))
    want = m.diffuse_reflectance() * transfer.diffuse_transmittance(m.eta)
    print(f"slab centre {radiance[centre]} vs R_d,total·T_F {want}")
    np.testing.assert_allclose(radiance[centre], want, rtol=TOL["slab"])
    assert result.stats("slab")["rays_traced"] == 0  # a flat receiver alone: analytic points
    settings = result.sets[("slab", 0)].meta["settings"]["subsurface"]
    assert settings["eta"] == m.eta and settings["mm_per_unit"] == mm_per_unit


def sphere_scene(mm_per_unit: float, shader: str, bounces: int = 1):
    vertices, faces = icosphere(4)
    scene = sushi_prt.Scene(mm_per_unit=mm_per_unit)
    scene.add_object(
        "ball", mesh=(vertices, faces), shader=f"PrtReceiver0 Rays(64) Bounces({bounces}) {shader}"
    )
    return scene, vertices


def sun_lighting(direction=(0.0, 1.0, 0.0), order: int = 3) -> np.ndarray:
    return sh.directional_light(np.array(direction, dtype=np.float64), (1.0, 1.0, 1.0), order)


def test_large_sphere_tends_to_a_diffuse_sphere_of_the_total_albedo():
    """Far larger than the diffusion length, subsurface light re-emerges where it entered: the
    transfer is R_d,total times the Fresnel-weighted diffuse transfer (the local limit)."""
    m = materials.material("ketchup")  # short diffusion length: 0.4–4.8 mm
    scene, vertices = sphere_scene(1e5, "SSS(1) SSSMaterial(ketchup) Spectral(1)")  # R = 100 m
    result = sushi_prt.bake(scene)
    got = result.transfer("ball")
    normals = vertices / np.linalg.norm(vertices, axis=1)[:, None]
    local = transfer.unoccluded_transfer(normals, 3, m.eta)
    want = m.diffuse_reflectance()[None, :, None] * local[:, None, :]
    rel = np.abs(got[:, :, 0] - want[:, :, 0]) / want[:, :, 0]
    print(f"local limit: max relative difference of the DC term per channel {rel.max(axis=0)}")
    assert rel.max() <= TOL["local_limit"], rel.max(axis=0)


def test_the_same_coefficients_at_two_scales_differ_visibly():
    """The talk's statue animation: a small model of the same material is more translucent.
    Under a sun from +y, light bleeds into the unlit half (and the terminator blurs) much more
    at 10 mm than at 1 m."""
    light = sun_lighting()
    shader = "SSS(1) SSSMaterial(marble) Spectral(1)"
    images = {}
    for mm in (10.0, 1000.0):  # unit sphere: radius 10 mm and 1 m
        scene, vertices = sphere_scene(mm, shader)
        images[mm] = transfer.exit_radiance(sushi_prt.bake(scene).transfer("ball"), light)
    dark = vertices[:, 1] < -0.3
    small, large = images[10.0][dark].mean(axis=0), images[1000.0][dark].mean(axis=0)
    print(f"unlit side: 10 mm sphere {small}, 1 m sphere {large}")
    assert np.all(small > 5.0 * large + 1e-4), (small, large)
    lit = vertices[:, 1] > 0.9
    change = np.abs(images[10.0][lit] - images[1000.0][lit]).mean() / images[1000.0][lit].mean()
    assert change >= TOL["scale_visible"], change


def bowl_scene() -> sushi_prt.Scene:
    """An open skim-milk bowl (20 mm radius) whose inside is its front, Bounces(2)."""
    vertices, faces = icosphere(3)
    bowl = vertices[:, 1] < 0.4  # an open bowl: keep faces whose vertices are all below
    keep = bowl[faces].all(axis=1)
    index = np.cumsum(bowl) - 1
    scene = sushi_prt.Scene(mm_per_unit=20.0)
    scene.add_object(  # faces reversed: the inside of the bowl is its front
        "bowl",
        mesh=(vertices[bowl], index[faces[keep]][:, ::-1]),
        shader="PrtReceiver0 Rays(256) Bounces(2) SSS(1) SSSMaterial(skimmilk) Spectral(1)",
    )
    return scene


def test_bounces_with_subsurface_follow_the_d3dx_scheme():
    """Bounce passes of an SSS receiver gather the previous SS output and scatter it again;
    a closed convex ball gathers nothing from itself, a bowl does (measured bounce / direct DC
    0.38-0.44 over channels, seed std 1e-4, seeds 0-7: far inside the (0.01, 1) asked)."""
    scene = bowl_scene()
    plan = plan_simulation(scene, 0)
    passes, _ = simulate(plan)
    direct, bounce = passes["bowl"]
    print(f"DC: direct {direct[:, :, 0].mean(axis=0)}, bounce {bounce[:, :, 0].mean(axis=0)}")
    assert np.all(bounce[:, :, 0].mean(axis=0) > 0.01 * direct[:, :, 0].mean(axis=0))
    assert np.all(bounce[:, :, 0].mean(axis=0) < direct[:, :, 0].mean(axis=0))
    medium, skimmilk = plan.members[0].subsurface, materials.material("skimmilk")
    np.testing.assert_array_equal(medium.sigma_s_prime, skimmilk.sigma_s_prime)
    np.testing.assert_array_equal(medium.sigma_a, skimmilk.sigma_a)


def test_texel_targets_with_subsurface(tmp_path):
    vertices, faces = grid_plane(40.0, 8)
    uvs = (vertices[:, [0, 2]] + 20.0) / 40.0
    mesh = MeshData(vertices, faces, uvs=uvs)
    scene = sushi_prt.Scene(mm_per_unit=1.0)
    targets = ", ".join(f'"t{k}"' for k in range(7))
    obj = scene.add_object(
        "tile",
        mesh=mesh,
        shader=f"PrtReceiver0 SSS(1) SSSMaterial(marble) Spectral(1) TexTargets({targets})",
        texel_resolution=32,
    )
    plan = plan_simulation(scene, 0)
    samples = plan.members[0].sets["texel"].samples
    areas = subsurface.sample_areas(obj, samples)
    print(f"texel areas {areas.sum()} vs surface 1600")
    assert abs(areas.sum() - 1600.0) / 1600.0 <= TOL["texel_areas"]  # edge texels overlap
    result = sushi_prt.bake(scene)
    got = transfer.exit_radiance(result.transfer("tile"), SKY)
    assert np.all(np.isfinite(got)) and got.min() > 0


def test_vertex_areas_sum_to_the_surface_area():
    vertices, faces = icosphere(3)
    scene = sushi_prt.Scene()
    obj = scene.add_object("b", mesh=(vertices, faces), shader="PrtReceiver0 SSS(1)")
    samples = vertex_samples(obj, obj.shader.receiver(0))
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    got = subsurface.sample_areas(obj, samples).sum()
    assert abs(got - area.sum()) <= TOL["areas"] * area.sum(), (got, area.sum())


def test_coefficients_resolution_and_precedence():
    vertices, faces = icosphere(1)
    scene = sushi_prt.Scene()
    header = "PrtReceiver0 SSS(1) SSSMaterial(marble) AbsorptionCoef(0.1, 0.2, 0.3)"
    obj = scene.add_object("a", mesh=(vertices, faces), shader=header)
    m = subsurface.dipole_material(obj, obj.shader.receiver(0))
    marble = materials.material("marble")
    np.testing.assert_array_equal(m.sigma_s_prime, marble.sigma_s_prime)
    np.testing.assert_array_equal(m.sigma_a, [0.1, 0.2, 0.3])
    assert m.eta == marble.eta  # the named material's η unless Refraction is given
    obj = scene.add_object(
        "b", mesh=(vertices, faces), shader=header + " Refraction(1.2)", sss_material="skin1"
    )
    assert subsurface.dipole_material(obj, obj.shader.receiver(0)) is materials.material("skin1")
    obj = scene.add_object(
        "c",
        mesh=(vertices, faces),
        shader="PrtReceiver0 SSS(1) ScatteringCoef(1, 2, 3) AbsorbtionCoef(0.5) Refraction(1.2)",
    )
    m = subsurface.dipole_material(obj, obj.shader.receiver(0))
    assert m.eta == 1.2 and m.sigma_a.tolist() == [0.5, 0.5, 0.5]


def test_missing_or_bad_coefficients_are_located_errors():
    vertices, faces = icosphere(1)
    scene = sushi_prt.Scene()
    scene.add_object("a", mesh=(vertices, faces), shader="PrtReceiver0 SSS(1) ScatteringCoef(1)")
    with pytest.raises(InputError) as info:
        sushi_prt.bake(scene)
    assert info.value.field == "AbsorptionCoef" and info.value.line == 1, info.value
    scene = sushi_prt.Scene()
    scene.add_object(
        "a",
        mesh=(vertices, faces),
        shader="PrtReceiver0 SSS(1) ScatteringCoef(1, 0, 1) AbsorptionCoef(0.1)",
    )
    with pytest.raises(InputError, match="must be > 0") as info:
        sushi_prt.bake(scene)
    assert info.value.field == "ScatteringCoef"
    with pytest.raises(SceneError) as info:
        sushi_prt.Scene().add_object(
            "a", mesh=(vertices, faces), shader="PrtReceiver0 SSS(1)", sss_material="marbel"
        )
    assert info.value.suggestion == "marble"
    with pytest.raises(SceneError, match="mm_per_unit"):
        sushi_prt.Scene(mm_per_unit=0.0)


def test_scene_file_length_scale_and_material(tmp_path):
    vertices, faces = icosphere(1)
    import trimesh

    trimesh.Trimesh(vertices, faces, process=False).export(tmp_path / "ball.ply")
    (tmp_path / "ball.fx").write_text("/*PRT\nPrtReceiver0 SSS(1)\n*/\n")
    (tmp_path / "s.toml").write_text(
        '[scene]\nname = "t"\nmm_per_unit = 25.4\n\n[[object]]\nname = "ball"\n'
        'mesh = "ball.ply"\nshader = "ball.fx"\nsss_material = "Potato"\n'
    )
    scene = sushi_prt.Scene.load(tmp_path / "s.toml")
    assert scene.mm_per_unit == 25.4 and scene.objects["ball"].sss_material == "potato"
    (tmp_path / "bad.toml").write_text(
        '[scene]\nmm_per_unit = -1\n\n[[object]]\nname = "ball"\nmesh = "ball.ply"\n'
        'shader = "ball.fx"\n'
    )
    with pytest.raises(SceneError) as info:
        sushi_prt.Scene.load(tmp_path / "bad.toml")
    assert info.value.line == 2 and info.value.field == "mm_per_unit", info.value


def test_length_scale_changes_the_simulation_key():
    from sushi_prt.baking.preprocess import simulation_key

    a, _ = sphere_scene(1.0, "SSS(1) SSSMaterial(marble)")
    b, _ = sphere_scene(2.0, "SSS(1) SSSMaterial(marble)")
    c, _ = sphere_scene(2.0, "")
    d, _ = sphere_scene(1.0, "")
    assert simulation_key(a, 0, 0) != simulation_key(b, 0, 0)
    assert simulation_key(c, 0, 0) == simulation_key(d, 0, 0)  # opaque: the scale plays no part


def test_scatter_methods_agree_and_keep_the_slab_energy():
    """The SS pass through :func:`subsurface.scatter` on a skin1 slab (40 mm, 1 mm spacing) under
    a smooth irradiance: the default hierarchical sum is within the hierarchy's stated bound of
    the exact all-pairs sum, sample by sample and in the slab's total re-emerging light; the
    progress callback ends at (N, N); a bad method or non-finite irradiance raises."""
    scene, vertices = slab_scene("skin1", 1.0, 20.0)
    member = plan_simulation(scene, 0).members[0]
    samples = member.sets["vertex"].samples
    m = member.subsurface
    x = vertices[:, 0] / 20.0
    irradiance = np.stack([np.ones(len(x)), x, x * x, np.cos(3.0 * x)], axis=1)  # (N, 4)
    calls = []
    got = subsurface.scatter(
        member.obj, samples, irradiance, m, 1.0, progress=lambda d, t: calls.append((d, t))
    )
    exact = subsurface.scatter(member.obj, samples, irradiance, m, 1.0, method="exact")
    err = float(np.linalg.norm(got - exact) / np.linalg.norm(exact))
    areas = subsurface.sample_areas(member.obj, samples)
    energy = np.einsum("n,nc->c", areas, got[:, :, 0])
    want = np.einsum("n,nc->c", areas, exact[:, :, 0])
    print(f"hierarchy vs exact: relative RMS {err:.2e}; slab energy {energy} vs {want}")
    assert err <= HIERARCHY_TOL["relative_rms"], err
    assert np.all(np.abs(energy / want - 1.0) <= HIERARCHY_TOL["relative_rms"]), (energy, want)
    assert calls[-1] == (len(samples.positions), len(samples.positions)), calls[-1]
    with pytest.raises(ValueError, match="method"):
        subsurface.scatter(member.obj, samples, irradiance, m, 1.0, method="fast")
    with pytest.raises(ValueError, match="non-finite"):
        subsurface.scatter(member.obj, samples, irradiance * np.nan, m, 1.0)


def test_bake_with_the_hierarchy_agrees_with_the_exact_sum(monkeypatch):
    """An SSS(1) ball (2,562 vertices, 10 mm, skin1) baked with the default SS pass and again
    with the exact all-pairs sum: the same rays, so the transfers differ by the hierarchy's
    error alone, within its stated bound (float32 storage adds 6e-8). The bake's progress
    counts the SS pass and ends at its total."""
    scene, _ = sphere_scene(10.0, "SSS(1) SSSMaterial(skin1) Spectral(1)")
    calls = []
    fast = sushi_prt.bake(scene, progress=lambda d, t: calls.append((d, t))).transfer("ball")
    exact_scatter = functools.partial(subsurface.scatter, method="exact")
    monkeypatch.setattr(passes.sss, "scatter", exact_scatter)
    exact = sushi_prt.bake(scene).transfer("ball")
    err = float(np.linalg.norm(fast - exact) / np.linalg.norm(exact))
    print(f"bake: hierarchy vs exact relative RMS {err:.2e}; progress {calls[-1]}")
    assert err <= HIERARCHY_TOL["relative_rms"], err
    done = [d for d, _ in calls]
    assert done == sorted(done) and calls[-1][0] == calls[-1][1], calls[-3:]
