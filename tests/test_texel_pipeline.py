"""Per-texel targets end to end: samples, bake, EXR targets, albedo textures, normal maps,
unwrapping, and the second pass's resampling onto a runtime mesh."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import grid_plane, icosphere
from tolerances import TEXEL_PIPELINE as TOL

import sushi_prt
from sushi_prt.base.errors import InputError
from sushi_prt.base.imageio import write_exr, write_png
from sushi_prt.base.mesh import MeshData
from sushi_prt.runtime.export import export, texel_samples_of
from sushi_prt.sh.transfer import unoccluded_transfer
from sushi_prt.surface import texel


def uv_plane(n=4, size=2.0):
    """A +y plane whose UVs are its x, z coordinates mapped to [0, 1] (v = 1 - z')."""
    v, f = grid_plane(size, n)
    uvs = np.stack([(v[:, 0] / size) + 0.5, 0.5 - v[:, 2] / size], axis=1)
    return MeshData.from_arrays(v, f, uvs=uvs)


def test_unoccluded_texels_get_the_analytic_transfer_and_targets_round_trip(tmp_path):
    scene = sushi_prt.Scene()
    names = ", ".join(f'"t{k}"' for k in range(7))
    header = f"PrtReceiver0 SHOrder(3) Spectral(1) TexTargets({names}) Dilation(2)"
    scene.add_object("plane", mesh=uv_plane(), shader=header, texel_resolution=16)
    result = sushi_prt.bake(scene, out=tmp_path / "bake")
    ts = result.sets[("plane", 0)]
    samples = texel_samples_of(ts)
    assert len(samples) == 256 and ts.transfer.shape == (256, 3, 9)  # the square covers all texels
    expected = unoccluded_transfer(np.tile([0.0, 1.0, 0.0], (256, 1)), 3)
    assert np.abs(ts.transfer[:, 0, :] - expected).max() < TOL["analytic"]
    loaded = sushi_prt.BakeResult.load(tmp_path / "bake")
    manifest = export(scene, loaded, tmp_path / "export")
    (entry,) = manifest["texel_targets"]
    assert entry["files"] == [f"textures/t{k}.exr" for k in range(7)]  # ceil(3 * 9 / 4) = 7
    back = texel.read_targets(
        tmp_path / "export" / "textures", [f"t{k}" for k in range(7)], 3, 9, samples
    )
    np.testing.assert_array_equal(back, ts.transfer)


def test_wrong_target_count_fails_before_any_work():
    scene = sushi_prt.Scene()
    scene.add_object("plane", mesh=uv_plane(), shader='PrtReceiver0 SHOrder(4) TexTargets("a")')
    with pytest.raises(InputError) as err:
        sushi_prt.bake(scene)
    assert err.value.field == "TexTargets" and "needs 4" in str(err.value)


def shadowed_texel_scene() -> sushi_prt.Scene:
    """A 32² texel plane with a ball blocker above its centre, 256 rays."""
    scene = sushi_prt.Scene()
    scene.add_object(
        "plane",
        mesh=uv_plane(8),
        shader='PrtReceiver0 SHOrder(2) Rays(256) TexTargets("t")',
        texel_resolution=32,
    )
    bv, bf = icosphere(2, 0.3, (0.0, 0.4, 0.0))
    scene.add_object("ball", mesh=(bv, bf), shader="PrtBlocker0")
    return scene


def test_texels_see_the_shadow_of_a_blocker():
    """The texel under the ball is shadowed (measured centre / corner DC 0.456-0.476 at 256 rays,
    seed std 0.006, seeds 0-7; the test asks < 0.6)."""
    ts = sushi_prt.bake(shadowed_texel_scene()).sets[("plane", 0)]
    samples = texel_samples_of(ts)
    dc = texel.samples_to_image(ts.transfer[:, 0, :1], samples)[..., 0]
    centre, corner = dc[16, 16], dc[1, 1]
    assert centre < 0.6 * corner, (centre, corner)  # the texel under the ball is shadowed


def test_albedo_texture_per_vertex_and_per_texel(tmp_path):
    image = np.zeros((4, 4, 3), np.float32)
    image[:, :2] = [0.2, 0.4, 0.6]  # left half (u < 0.5)
    image[:, 2:] = [0.9, 0.5, 0.1]
    write_exr(tmp_path / "tBase.exr", image)
    for header, kw in [
        ('PrtReceiver0 SHOrder(2) Spectral(1) DiffuseCoef("tBase")', {}),
        (
            'PrtReceiver0 SHOrder(2) Spectral(1) DiffuseCoef("tBase") TexTargets("t0", "t1", "t2")',
            {"texel_resolution": 4},
        ),
    ]:
        scene = sushi_prt.Scene()
        scene.add_object("plane", mesh=uv_plane(8), shader=header, base_dir=tmp_path, **kw)
        ts = sushi_prt.bake(scene).sets[("plane", 0)]
        white = 0.5 / np.sqrt(np.pi)
        rho = ts.transfer[:, :, 0] / white  # unoccluded: t_00 = ρ / (2√π)
        if ts.layout is None:
            u = scene.objects["plane"].mesh.uvs[:, 0]
        else:
            u = texel.texel_centers(texel_samples_of(ts))[:, 0]
        left, right = u < 0.3, u > 0.7
        np.testing.assert_allclose(
            rho[left], np.broadcast_to([0.2, 0.4, 0.6], rho[left].shape), atol=TOL["texture"]
        )
        np.testing.assert_allclose(
            rho[right], np.broadcast_to([0.9, 0.5, 0.1], rho[right].shape), atol=TOL["texture"]
        )


def test_png_albedo_is_decoded_from_srgb(tmp_path):
    import colour

    write_png(tmp_path / "tBase.png", np.full((2, 2, 3), 0.5, np.float32))  # writes sRGB codes
    scene = sushi_prt.Scene()
    scene.add_object(
        "plane",
        mesh=uv_plane(),
        shader='PrtReceiver0 SHOrder(1) Spectral(1) DiffuseCoef("tBase")',  # ρ inside
        base_dir=tmp_path,
    )
    t = sushi_prt.bake(scene).transfer("plane", 0)[:, 0, 0]
    code = np.round(colour.cctf_encoding(0.5, function="sRGB") * 255) / 255
    expected = colour.cctf_decoding(code, function="sRGB") * 0.5 / np.sqrt(np.pi)
    np.testing.assert_allclose(t, expected, rtol=TOL["png_albedo"])


def test_world_space_normal_map_tilts_the_texel_normals(tmp_path):
    tilt = np.array([np.sin(0.6), np.cos(0.6), 0.0])
    image = np.broadcast_to(tilt, (8, 8, 3)).astype(np.float32)
    write_exr(tmp_path / "tBump.exr", image)  # EXR: signed encoding
    scene = sushi_prt.Scene()
    scene.add_object(
        "plane",
        mesh=uv_plane(),
        shader='PrtReceiver0 SHOrder(3) WSNormals("tBump") TexTargets("a", "b", "c")',
        base_dir=tmp_path,
        texel_resolution=8,
    )
    t = sushi_prt.bake(scene).transfer("plane", 0)
    expected = unoccluded_transfer(tilt[None], 3)[0]
    err = np.abs(t[:, 0, :] - expected).max()
    assert err <= TOL["normal_map"], f"tilted texels vs analytic: {err:.3g} > {TOL['normal_map']}"


def test_mesh_without_uvs_is_unwrapped_or_refused(caplog):
    v, f = icosphere(2)
    scene = sushi_prt.Scene()
    scene.add_object(
        "ball", mesh=(v, f), shader='PrtReceiver0 SHOrder(2) TexTargets("t")', texel_resolution=32
    )
    ts = sushi_prt.bake(scene).sets[("ball", 0)]
    assert ts.meta["uv_source"] == "xatlas" and any("xatlas" in r.message for r in caplog.records)
    refused = sushi_prt.Scene()
    refused.add_object(
        "ball", mesh=(v, f), shader='PrtReceiver0 SHOrder(2) TexTargets("t")', unwrap=False
    )
    with pytest.raises(InputError, match="unwrapping is off"):
        sushi_prt.bake(refused)


def test_simulation_mesh_results_are_resampled_onto_the_runtime_mesh(tmp_path):
    fine, coarse = icosphere(4), icosphere(2)
    scene = sushi_prt.Scene()
    scene.add_object("ball", mesh=fine, shader="PrtReceiver0 SHOrder(3)", runtime_mesh=coarse)
    result = sushi_prt.bake(scene)
    manifest = export(scene, result, tmp_path)
    (item,) = manifest["resampled"]
    assert 0 < item["report"]["round_trip_rms"] < TOL["round_trip_rms"], item["report"]
    data = np.load(tmp_path / manifest["vertex"][0]["file"])
    assert data.shape == (len(coarse[0]), 1, 9)
    normals = coarse[0] / np.linalg.norm(coarse[0], axis=1, keepdims=True)
    err = np.abs(data[:, 0, :] - unoccluded_transfer(normals, 3)).max()
    assert err < TOL["resampled_vs_analytic"], f"{err:.3g} > {TOL['resampled_vs_analytic']}"
    assert json.loads((tmp_path / "export.json").read_text())["resampled"]
