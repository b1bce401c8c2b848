"""Mono transfer with a coloured albedo (issue 9, bug 2): a Spectral(0) opaque receiver stores its
transfer without its own ρ and shading multiplies the RGB albedo in at run time (D3DX with
MultiplyAlbedo off), so a coloured surface keeps its colour under coloured light.

Checked against Mitsuba's path tracer (floor + ball, coloured DiffuseCoef, Spectral(0), a
two-colour sky and a warm sphere light, given to both sides as the same SH signal), against
closed forms (an unoccluded plane under a unit sun reflects exactly its albedo: D3DX
normalisation), and for the contract of the stored sets and the runtime data.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import grid_plane, icosphere

import sushi_prt
from sushi_prt.baking.plan import plan_simulation
from sushi_prt.base.imageio import read_exr, write_exr
from sushi_prt.base.mesh import MeshData
from sushi_prt.runtime.export import export
from sushi_prt.runtime.relight import index_lighting, relight
from sushi_prt.sh.transfer import exit_radiance
from sushi_prt.validate.reference import path_traced_radiance, traceable_sky

TOL = {
    # k: reference and bake standard errors allowed per point and channel. 8 points x 3
    # channels = 24 comparisons; at 4.5 sigma a Gaussian false alarm is ~24 x 6.8e-6 = 2e-4.
    "k_sigma": 4.5,
    # closed forms: float32 storage of the transfer and SH rounding (~100x float32 epsilon)
    "closed_form": 1e-5,
}
SPP = 8192  # path-traced samples per query point (stderr ~1.5e-3 on radiance ~0.3)
FLOOR_RHO = (0.7, 0.6, 0.5)
BALL_RHO = (0.3, 0.5, 0.8)


def floor_and_ball(
    bounces: int, floor_rho=FLOOR_RHO, spectral: int = 0, floor: dict | None = None
) -> sushi_prt.Scene:
    """A floor and a ball above it, both coloured mono receivers, under a two-colour sky and a
    warm sphere light (the shape of the case issue 9 reported). ``floor`` replaces the floor's
    ``mesh`` and ``DiffuseCoef`` (``coef``, any other options with it) and adds ``add_object``
    arguments."""
    scene = sushi_prt.Scene("floor_ball")
    header = f"SHOrder(3) Rays(1024) Bounces({bounces}) Spectral({spectral})"
    rho = ", ".join(str(c) for c in floor_rho)
    floor = dict(floor or {})
    coef = floor.pop("coef", f"DiffuseCoef({rho})")
    mesh = floor.pop("mesh", grid_plane(4.0, 24))
    scene.add_object("floor", mesh=mesh, shader=f"PrtReceiver0 {header} {coef}", **floor)
    scene.add_object(
        "ball",
        mesh=icosphere(3, 0.5, (0.0, 0.6, 0.0)),
        shader=f"PrtReceiver0 {header} DiffuseCoef{BALL_RHO}",
    )
    sky = {
        "type": "hemisphere",
        "direction": [0, 1, 0],
        "top": [0.25, 0.4, 0.8],
        "bottom": [0.5, 0.35, 0.2],
    }
    lamp = {
        "type": "sphere",
        "position": [2.0, 3.0, 1.0],
        "radius": 1.0,
        "colour": [1.0, 0.7, 0.4],
        "intensity": 3.0,
    }
    scene.add_light_group("sky", [0], [sky, lamp])
    return scene


def floor_points(scene, count: int = 8, seed: int = 0):
    """Interior floor vertices around the ball (shadowed and lit), the path tracer's queries."""
    floor = plan_simulation(scene, 0).members[0].sets["vertex"].samples
    x = floor.positions
    ring = np.abs(x[:, [0, 2]]).max(axis=1)
    ok = (ring > 0.3) & (ring < 1.8)
    pick = np.random.default_rng(seed).choice(np.flatnonzero(ok), size=count, replace=False)
    return pick, x[pick], floor.normals[pick]


def relit_floor(scene, pick, seed=0) -> np.ndarray:
    return relight(scene, sushi_prt.bake(scene, seed=seed))["floor"].vertex[pick]


def reference(scene, points, normals, bounces):
    sky, _, cutoff = traceable_sky(index_lighting(scene, 0, 3))
    assert cutoff == np.inf, "the test's lighting must be non-negative as it is (no dering)"
    return path_traced_radiance(
        scene, 0, points, normals, environment=sky, max_depth=bounces + 1, spp=SPP
    )


def assert_within(prt, ref, bake_sigma, model, what):
    """|PRT - reference| <= k sqrt(stderr² + bake_sigma²) + model, per point and channel."""
    bound = TOL["k_sigma"] * np.sqrt(ref.stderr**2 + bake_sigma**2) + model
    err = np.abs(prt - ref.mean)
    worst = np.unravel_index(np.argmax(err - bound), err.shape)
    assert np.all(err <= bound), (
        f"{what}: point {worst[0]} channel {worst[1]}: relit {prt[worst]:.4f} vs path tracer "
        f"{ref.mean[worst]:.4f} ± {ref.stderr[worst]:.4f} (bound {bound[worst]:.4f})"
    )


def bake_sigma(scene, pick, relit):
    """The bake's own Monte Carlo error per channel, from a second bake with another seed (the
    lattice shift is re-randomised): RMS over the points of the difference / √2."""
    other = relit_floor(scene, pick, seed=1)
    return np.sqrt(np.mean((relit - other) ** 2, axis=0) / 2.0)


def test_mono_coloured_albedo_matches_the_path_tracer_direct():
    """Bounces(1): the run-time albedo makes mono transfer exact in colour, up to noise."""
    scene = floor_and_ball(1)
    pick, points, normals = floor_points(scene)
    relit = relit_floor(scene, pick)
    ref = reference(scene, points, normals, 1)
    assert_within(relit, ref, bake_sigma(scene, pick, relit), 0.0, "Bounces(1), Spectral(0)")
    # the floor's colour survives: its red/blue ratio is the albedo's times the light's
    assert np.all(relit[:, 0] / relit[:, 2] > 0.6), relit


def test_mono_coloured_albedo_matches_the_path_tracer_with_a_bounce():
    """Bounces(2): the bounced light's chroma is approximate (it carries the luminance of the
    ρ it bounced off). Model error, per channel c: |Σ (ρ_c(h) − ρ_lum(h)) E_c(h)| ≤
    max_h |ρ_c(h)/ρ_lum(h) − 1| × (the relit bounce part), for non-negative lighting E, with h
    over the surfaces light bounces off (floor and ball)."""
    scene = floor_and_ball(2)
    pick, points, normals = floor_points(scene, seed=1)
    result = sushi_prt.bake(scene)
    relit = relight(scene, result)["floor"].vertex[pick]
    direct = relit_floor(floor_and_ball(1), pick)  # the same seed: the same direct pass
    bounced = np.maximum(relit - direct, 0.0)
    assert np.all(bounced.sum(axis=1) > 0), "the ball must bounce light onto the floor"
    rho = np.array([FLOOR_RHO, BALL_RHO])
    ratio = np.abs(rho / (rho @ [0.2125, 0.7154, 0.0721])[:, None] - 1.0).max(axis=0)
    ref = reference(scene, points, normals, 2)
    sigma = bake_sigma(scene, pick, relit)
    assert_within(relit, ref, sigma, ratio * bounced, "Bounces(2), Spectral(0)")


def test_black_albedo_gives_zero_radiance_and_no_nan():
    scene = floor_and_ball(2, floor_rho=(0.0, 0.0, 0.0))
    result = sushi_prt.bake(scene)
    transfer = result.transfer("floor", 0)
    assert np.all(np.isfinite(transfer)) and np.abs(transfer).max() > 0.1, (
        "the transfer is computed without ρ, not divided by it: finite and not zero"
    )
    lit = relight(scene, result)
    assert np.all(lit["floor"].vertex == 0.0), lit["floor"].vertex.max()
    assert np.all(np.isfinite(lit["ball"].vertex)) and lit["ball"].vertex.max() > 0.05


def test_spectral_sets_keep_rho_inside_and_agree_with_mono_for_grey_light():
    """Spectral(1) keeps ρ inside (per channel); at Bounces(1) the run-time albedo of the
    mono set reproduces it exactly under any lighting."""
    mono, rgb = floor_and_ball(1), floor_and_ball(1, spectral=1)
    lighting = index_lighting(mono, 0, 3)
    a, b = sushi_prt.bake(mono), sushi_prt.bake(rgb)
    settings = a.sets[("floor", 0)].meta["settings"]["albedo"]
    assert settings == {
        "applied": "runtime",
        "kind": "constant",
        "rgb": list(FLOOR_RHO),
        "texture": None,
        "file": None,
        "uv": None,
    }
    assert b.sets[("floor", 0)].meta["settings"]["albedo"]["applied"] == "transfer"
    np.testing.assert_allclose(
        b.transfer("floor", 0),
        a.transfer("floor", 0) * np.array(FLOOR_RHO)[None, :, None],
        rtol=1e-6,
        atol=1e-7,
    )
    relit = relight(mono, a)["floor"].vertex
    expected = exit_radiance(b.transfer("floor", 0), lighting)
    np.testing.assert_allclose(relit, expected, rtol=1e-5, atol=1e-7)


def checker(size: int) -> np.ndarray:
    """A linear RGB checker of 2x2-texel cells, distinct colours, (size, size, 3) float32."""
    cells = (np.arange(size)[:, None] // 2 + np.arange(size)[None, :] // 2) % 2
    return np.where(cells[..., None] == 0, [0.9, 0.2, 0.1], [0.1, 0.3, 0.8]).astype(np.float32)


def uv_plane_scene(tmp_path, header, resolution=4, albedo_size=16):
    v, f = grid_plane(2.0, 4)
    uvs = np.stack([v[:, 0] / 2 + 0.5, 0.5 - v[:, 2] / 2], axis=1)
    write_exr(tmp_path / "tBase.exr", checker(albedo_size))
    scene = sushi_prt.Scene()
    scene.add_object(
        "plane",
        mesh=MeshData.from_arrays(v, f, uvs=uvs),
        shader=header,
        base_dir=tmp_path,
        texel_resolution=resolution,
    )
    sun = {"type": "directional", "direction": [0, 1, 0], "colour": [1.0, 1.0, 1.0]}
    scene.add_light_group("sun", [0], [sun])
    return scene, uvs


def test_texel_albedo_texture_is_applied_at_its_own_resolution(tmp_path):
    """Closed form: an unoccluded plane under a unit sun overhead has L·T = 1, so its radiance
    image is the albedo map itself, at the map's 16x16 although transfer is 4x4 texels."""
    header = 'PrtReceiver0 SHOrder(2) DiffuseCoef("tBase") TexTargets("tPRT0")'
    scene, uvs = uv_plane_scene(tmp_path, header)
    result = sushi_prt.bake(scene)
    assert result.sets[("plane", 0)].transfer.shape == (16, 1, 4)
    albedo = result.sets[("plane", 0)].meta["settings"]["albedo"]
    assert (albedo["kind"], albedo["file"], albedo["uv"]) == ("texture", "tBase.exr", "layout")
    lit = relight(scene, result)["plane"]
    assert lit.image.shape == (16, 16, 3), lit.image.shape
    error = np.abs(lit.image - checker(16)).max()
    assert error < TOL["closed_form"], f"image vs the albedo map: max error {error:.2e}"
    from sushi_prt.surface.textures import Texture, albedo_from_texture

    at_vertices = albedo_from_texture(Texture(checker(16), "tBase"), uvs)
    error = np.abs(lit.vertex - at_vertices).max()
    assert error < TOL["closed_form"], f"vertices vs the map at their UVs: max error {error:.2e}"


def test_spectral_texel_set_keeps_the_transfer_grid(tmp_path):
    header = 'PrtReceiver0 SHOrder(2) Spectral(1) DiffuseCoef("tBase") TexTargets("a", "b", "c")'
    scene, _ = uv_plane_scene(tmp_path, header)
    lit = relight(scene, sushi_prt.bake(scene))["plane"]
    assert lit.image.shape == (4, 4, 3)  # ρ inside, sampled at the 4x4 texel centres


@pytest.mark.parametrize("source", ["constant", "vertex_color", "texture", "spectral"])
def test_export_carries_the_albedo_and_reproduces_relight(tmp_path, source):
    v, f = grid_plane(2.0, 4)
    uvs = np.stack([v[:, 0] / 2 + 0.5, 0.5 - v[:, 2] / 2], axis=1)
    colors = np.linspace(0.1, 0.9, len(v) * 3).reshape(-1, 3)
    write_exr(tmp_path / "tBase.exr", checker(8))
    coef = {
        "constant": "DiffuseCoef(0.7, 0.6, 0.5)",
        "vertex_color": "DiffuseCoef(VertexColor)",
        "texture": 'DiffuseCoef("tBase")',
        "spectral": "Spectral(1) DiffuseCoef(0.7, 0.6, 0.5)",
    }[source]
    scene = sushi_prt.Scene()
    scene.add_object(
        "plane",
        mesh=MeshData.from_arrays(v, f, uvs=uvs, colors=colors),
        shader=f"PrtReceiver0 SHOrder(2) {coef}",
        base_dir=tmp_path,
    )
    sun = {"type": "directional", "direction": [0.3, 1, 0.2], "colour": [1.0, 0.8, 0.6]}
    scene.add_light_group("sun", [0], [sun])
    result = sushi_prt.bake(scene)
    out = tmp_path / "export"
    export(scene, result, out)
    manifest = json.loads((out / "export.json").read_text())
    (entry,) = manifest["vertex"]
    albedo = entry["albedo"]
    transfer = np.load(out / entry["file"])
    radiance = exit_radiance(transfer, index_lighting(scene, 0, 2))
    if source == "spectral":
        assert albedo == {"applied": "transfer"}
        rho = 1.0
    elif source == "constant":
        assert albedo == {"applied": "runtime", "kind": "constant", "rgb": [0.7, 0.6, 0.5]}
        rho = np.array(albedo["rgb"])
    elif source == "vertex_color":
        assert albedo["applied"] == "runtime" and albedo["kind"] == "vertex_color"
        rho = np.load(out / albedo["file"])
        np.testing.assert_allclose(rho, colors, rtol=1e-6)
    else:
        assert albedo["applied"] == "runtime" and albedo["kind"] == "texture"
        assert albedo["uv"] == "mesh" and albedo["resolution"] == [8, 8]
        image = read_exr(out / albedo["file"])
        np.testing.assert_array_equal(image[..., :3], checker(8))
        from sushi_prt.surface.textures import Texture, albedo_from_texture

        rho = albedo_from_texture(Texture(image[..., :3], "albedo"), uvs)
    np.testing.assert_allclose(
        radiance * rho, relight(scene, result)["plane"].vertex, rtol=1e-5, atol=1e-7
    )


def bordered_checker() -> np.ndarray:
    """An 8x8 checker of 2x2 cells inside a one-texel border of one colour, (10, 10, 3): its
    edges agree under wrapping, so the path tracer's bitmap (which wraps) and sushi-prt (which
    clamps at the edges) read the same albedo everywhere on the floor."""
    cells = np.pad((np.arange(8)[:, None] // 2 + np.arange(8)[None, :] // 2) % 2, 1)
    return np.where(cells[..., None] == 0, [0.9, 0.3, 0.1], [0.1, 0.4, 0.8]).astype(np.float32)


@pytest.mark.parametrize("source", ["constant", "vertex_color", "texture", "texel_texture"])
def test_report_of_a_mono_coloured_scene_is_within_the_reference_noise(tmp_path, source):
    """The report's per-pixel PRT and baked images (both shade ρ_rgb (L·T)) against the path
    tracer, relative RMSE over the receivers' pixels, for every run-time albedo source of the
    floor (the ball: a constant). Allowed beyond the reference's own noise (the relative RMSE
    of the mean of its two renders): per-pixel PRT 1 % (its own transfer error at 1024 rays;
    README: 0.1-0.4 % measured at 4096 spp), baked 2 % (plus interpolation over a 24x24 floor
    grid or 32x32 texels and a 642-vertex ball). With ρ's luminance in the transfer instead
    (the bug) they were 21 % (constant) and 38-51 % (the others), the noise 1.7-1.8 %."""
    from sushi_prt.config.scene import Camera
    from sushi_prt.validate.report import make_report

    floor = None
    if source != "constant":
        v, f = grid_plane(4.0, 24)
        uvs = np.stack([v[:, 0] / 4 + 0.5, 0.5 - v[:, 2] / 4], axis=1)
        colors = np.stack(
            [0.5 + 0.4 * np.sin(2 * v[:, 0]), 0.5 + 0.3 * np.cos(3 * v[:, 2]), 0.4 + 0 * v[:, 0]],
            axis=1,
        )
        write_exr(tmp_path / "tBase.exr", bordered_checker())
        coef = {
            "vertex_color": "DiffuseCoef(VertexColor)",
            "texture": 'DiffuseCoef("tBase")',
            "texel_texture": 'DiffuseCoef("tBase") TexTargets("t0", "t1", "t2")',
        }[source]
        floor = {
            "mesh": MeshData.from_arrays(v, f, uvs=uvs, colors=colors),
            "coef": coef,
            "base_dir": tmp_path,
            "texel_resolution": 32,
        }
    scene = floor_and_ball(1, floor=floor)
    camera = Camera(origin=(2.5, 2.0, 3.0), target=(0.0, 0.4, 0.0), fov=50.0, resolution=(40, 30))
    summary = make_report(scene, tmp_path / "report", camera=camera, spp=256)
    metrics = summary["indices"]["0"]["metrics"]
    noise = metrics["reference_noise_relative_rmse"]
    per_pixel, baked = metrics["per_pixel"]["relative_rmse"], metrics["baked"]["relative_rmse"]
    assert per_pixel < noise + 0.01, (source, per_pixel, noise)
    assert baked < noise + 0.02, (source, baked, noise)
