"""BC3 (DXT5) of texel targets: scale and bias, the blocks against an independent decoder, DDS
files, the scene file's ``bc3`` policy and the second pass's DDS targets."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
import trimesh
from conftest import grid_plane, icosphere
from tolerances import BC3 as TOL

import sushi_prt
from sushi_prt.base.errors import InputError, SceneError
from sushi_prt.base.mesh import MeshData
from sushi_prt.runtime import bc3
from sushi_prt.runtime.export import export, texel_samples_of
from sushi_prt.surface import texel

pytest.importorskip("etcpak")
pytest.importorskip("texture2ddecoder")


def _blocks_of(image: np.ndarray) -> np.ndarray:
    """``(H/4, W/4, 16, C)``: the texels of each 4x4 block."""
    h, w, c = image.shape
    return image.reshape(h // 4, 4, w // 4, 4, c).transpose(0, 2, 1, 3, 4).reshape(-1, 16, c)


# ---- the blocks ------------------------------------------------------------------------------


def test_a_constant_block_round_trips_exactly():
    # a constant float channel has scale 0: value = bias, whatever the blocks hold
    image = np.empty((4, 4, 4), np.float32)
    image[...] = [0.3, -2.0, 1e-3, 7.5]
    tex = bc3.compress_image(image)
    np.testing.assert_array_equal(tex.scale, 0.0)
    np.testing.assert_array_equal(tex.decode(), image)
    # 8-bit codes: any alpha (8-bit endpoints), colours on the 5:6:5 grid (bit replication)
    for r5, g6, b5, alpha in [(0, 0, 0, 0), (31, 63, 31, 255), (25, 2, 11, 33), (7, 40, 19, 200)]:
        rgb = [(r5 << 3) | (r5 >> 2), (g6 << 2) | (g6 >> 4), (b5 << 3) | (b5 >> 2)]
        codes = np.tile(np.array([*rgb, alpha], np.uint8), (4, 4, 1))
        blocks = bc3.encode_blocks(codes)
        assert len(blocks) == 16
        np.testing.assert_array_equal(bc3.decode_bc3(blocks, 4, 4), codes)
        np.testing.assert_array_equal(bc3.decode_blocks(blocks, 4, 4), codes)


@pytest.mark.parametrize("slope", [1, 3, 8, 16])
def test_a_smooth_gradient_stays_within_the_bc3_bound(slope):
    # a ramp along x whose channels rise together (colinear in RGB, as BC1 colours must be)
    height, width = 16, 64
    x = np.tile(np.arange(width), (height, 1))
    codes = np.stack(
        [20 + slope * x, 128 + slope * x // 2, 100 + slope * x // 3, 10 + slope * x], axis=-1
    )
    codes = np.clip(codes, 0, 255).astype(np.uint8)
    decoded = bc3.decode_bc3(bc3.encode_blocks(codes), width, height)
    err = _blocks_of(np.abs(decoded.astype(int) - codes)).max(axis=1)  # (blocks, 4)
    block = _blocks_of(codes.astype(int))
    spread = block.max(axis=1) - block.min(axis=1)
    bound = np.empty_like(err, dtype=float)
    bound[:, :3] = spread[:, :3] / TOL["colour_levels"] + TOL["colour_step"] + TOL["rounding"]
    bound[:, 3] = spread[:, 3] / TOL["alpha_levels"] + TOL["rounding"]
    excess = err - bound
    assert excess.max() <= 0, f"slope {slope}: error {err.max(axis=0)}, bound {bound.max(axis=0)}"


def test_a_channel_that_falls_where_another_rises_is_stored_flipped():
    height, width = 16, 64
    x = np.tile(np.arange(width) / (width - 1), (height, 1))
    image = np.stack([x, -0.5 * x, x**2, 2 * x], axis=-1)  # G falls, R and B rise
    plain = bc3.compress_image(image, orient=False)
    oriented = bc3.compress_image(image)
    assert oriented.scale[1] < 0 < oriented.scale[0]  # G flipped: bias is its maximum
    assert oriented.bias[1] == pytest.approx(0.0, abs=1e-7)
    rms_plain = bc3.texture_error(plain.decode(), image, np.ones(x.shape, bool))["rms"]
    rms = bc3.texture_error(oriented.decode(), image, np.ones(x.shape, bool))["rms"]
    assert rms < 0.8 * rms_plain, (rms, rms_plain)  # measured 0.63
    # the decode rule is unchanged: the codes read back with the stored scale and bias
    codes = bc3.decode_bc3(oriented.blocks, width, height)
    np.testing.assert_array_equal(
        bc3.dequantize(codes, oriented.scale, oriented.bias), oriented.decode()
    )


def test_texture2ddecoder_agrees_with_our_reading_of_the_blocks():
    rng = np.random.default_rng(3)
    for height, width in [(4, 4), (37, 29), (64, 64)]:
        codes = rng.integers(0, 256, (height, width, 4), dtype=np.uint8)
        codes[: height // 2, :, 3] = 255 * (np.arange(width) % 2)  # alpha blocks with 0 and 255
        blocks = bc3.encode_blocks(codes)
        theirs = bc3.decode_bc3(blocks, width, height).astype(int)
        ours = bc3.decode_blocks(blocks, width, height).astype(int)
        assert theirs.shape == ours.shape == (height, width, 4)
        assert np.abs(theirs - ours).max() <= TOL["decoders"]
        # (the channel order, BGRA reordered to RGBA, is checked on distinct constant colours)


def test_sizes_that_are_not_multiples_of_4_are_padded_by_edge_replication():
    image = np.zeros((5, 7, 4), np.float32)
    image[...] = np.linspace(-1, 1, 7)[None, :, None]
    tex = bc3.compress_image(image)
    assert len(tex.blocks) == 2 * 2 * 16 and tex.decode().shape == (5, 7, 4)
    # the same blocks as the 8x8 image whose last row and column are repeated
    codes, _, _ = bc3.quantize(image)
    padded = np.pad(codes, ((0, 3), (0, 1), (0, 0)), mode="edge")
    assert tex.blocks == bc3.encode_blocks(padded)
    assert np.array_equal(
        bc3.decode_bc3(tex.blocks, 7, 5), bc3.decode_bc3(tex.blocks, 8, 8)[:5, :7]
    )


# ---- scale and bias --------------------------------------------------------------------------


def test_scale_and_bias_recover_signed_data():
    rng = np.random.default_rng(0)
    image = rng.uniform(-1.0, 1.0, (8, 12, 4)) * [3.0, 1e-3, 0.5, 20.0] + [0.0, -5e-3, 1.0, -30.0]
    codes, scale, bias = bc3.quantize(image)
    np.testing.assert_allclose(bias, image.reshape(-1, 4).min(axis=0), rtol=1e-6)
    np.testing.assert_allclose(scale, np.ptp(image.reshape(-1, 4), axis=0), rtol=1e-6)
    back = bc3.dequantize(codes, scale, bias)
    assert (np.abs(back - image) <= TOL["quantize"] * scale + 1e-6 * np.abs(image)).all()
    assert np.array_equal(
        np.sign(back[np.abs(image) > scale / 100]), np.sign(image[np.abs(image) > scale / 100])
    )


def test_the_range_is_taken_over_the_valid_texels_only():
    image = np.full((8, 8, 4), 100.0)  # outside the valid region: never sampled
    valid = np.zeros((8, 8), bool)
    valid[2:6, 1:7] = True
    image[valid] = np.linspace(0.5, 1.5, valid.sum())[:, None]
    codes, scale, bias = bc3.quantize(image, valid)
    np.testing.assert_allclose(bias, 0.5, rtol=1e-6)
    np.testing.assert_allclose(scale, 1.0, rtol=1e-6)


def test_non_finite_and_badly_shaped_images_are_refused():
    with pytest.raises(InputError):
        bc3.compress_image(np.full((4, 4, 4), np.nan))
    with pytest.raises(InputError):
        bc3.compress_image(np.zeros((4, 4, 3)))


# ---- DDS -------------------------------------------------------------------------------------


@pytest.mark.parametrize("size", [(4, 4), (7, 5), (1, 1), (130, 64)])
def test_dds_header_fields_read_back(tmp_path, size):
    width, height = size
    image = np.random.default_rng(1).uniform(-1, 1, (height, width, 4))
    tex = bc3.compress_image(image)
    path = tmp_path / "t.dds"
    bc3.write_bc3(path, tex)
    data = path.read_bytes()
    linear = max(1, (width + 3) // 4) * max(1, (height + 3) // 4) * 16
    assert data[:4] == b"DDS "
    size_, flags, h, w, linear_size, depth, mips = struct.unpack_from("<7I", data, 4)
    assert (size_, h, w, linear_size, mips) == (124, height, width, linear, 0)
    assert flags == 0x1 | 0x2 | 0x4 | 0x1000 | 0x80000  # CAPS|HEIGHT|WIDTH|PIXELFORMAT|LINEARSIZE
    pf_size, pf_flags = struct.unpack_from("<2I", data, 76)
    assert (pf_size, pf_flags, data[84:88]) == (32, 0x4, b"DXT5")
    assert struct.unpack_from("<I", data, 108)[0] == 0x1000  # DDSCAPS_TEXTURE
    assert len(data) == 128 + linear
    back = bc3.read_bc3(path)
    assert (back.blocks, back.width, back.height) == (tex.blocks, width, height)
    np.testing.assert_array_equal(back.scale, tex.scale)
    np.testing.assert_array_equal(back.bias, tex.bias)
    meta = json.loads((tmp_path / "t.dds.json").read_text())
    assert meta["format"] == "BC3" and len(meta["scale"]) == len(meta["bias"]) == 4


def test_a_file_that_is_not_dxt5_is_refused(tmp_path):
    path = tmp_path / "x.dds"
    bc3.write_dds(path, bytes(16), 4, 4)
    data = bytearray(path.read_bytes())
    data[84:88] = b"DXT1"
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match="DXT5"):
        bc3.read_dds(path)


# ---- the policy ------------------------------------------------------------------------------


def uv_plane(n=4, size=2.0):
    v, f = grid_plane(size, n)
    uvs = np.stack([(v[:, 0] / size) + 0.5, 0.5 - v[:, 2] / size], axis=1)
    return MeshData.from_arrays(v, f, uvs=uvs)


TARGETS = ("t0", "t1", "t2", "t3", "t4")
HEADER = 'PrtReceiver0 SHOrder(3) Spectral(1) TexTargets("t0", "t1", "t2", "t3", "t4")'


@pytest.mark.parametrize(
    ("policy", "chosen"),
    [
        ("none", ()),
        ("all", TARGETS),
        ("alternate", ("t0", "t2", "t4")),
        (["t3", "t1"], ("t1", "t3")),
    ],
)
def test_the_policy_chooses_targets(policy, chosen):
    scene = sushi_prt.Scene()
    obj = scene.add_object("plane", mesh=uv_plane(), shader=HEADER, bc3=policy)
    assert bc3.bc3_targets(obj.bc3, TARGETS) == chosen
    assert sushi_prt.Scene().add_object("p", mesh=uv_plane(), shader=HEADER).bc3 == "none"


@pytest.mark.parametrize("bad", ["some", "All", 3, ["t0", 1], [""], ["t0", "t0"], True])
def test_a_bad_policy_is_a_scene_error(bad):
    with pytest.raises(SceneError) as err:
        sushi_prt.Scene().add_object("plane", mesh=uv_plane(), shader=HEADER, bc3=bad)
    assert err.value.field == "bc3" and "'plane'" in str(err.value)


def test_an_unknown_target_is_located_in_the_scene_file(tmp_path):
    mesh = uv_plane()
    trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).export(tmp_path / "plane.ply")
    (tmp_path / "plane.fx").write_text(f"/*PRT\n{HEADER}\n*/\n")
    text = (
        '[[object]]\nname = "plane"\nmesh = "plane.ply"\nshader = "plane.fx"\nbc3 = ["t1", "tt3"]\n'
    )
    (tmp_path / "scene.toml").write_text(text)
    with pytest.raises(SceneError) as err:
        sushi_prt.Scene.load(tmp_path / "scene.toml")
    exc = err.value
    assert exc.file == str(tmp_path / "scene.toml") and exc.line == 5 and exc.field == "bc3"
    assert "'plane'" in str(exc) and "'tt3'" in str(exc) and exc.suggestion == "t3"
    (tmp_path / "scene.toml").write_text(text.replace('["t1", "tt3"]', '"alternat"'))
    with pytest.raises(SceneError) as err:
        sushi_prt.Scene.load(tmp_path / "scene.toml")
    assert err.value.line == 5 and err.value.suggestion == "alternate"


# ---- the second pass -------------------------------------------------------------------------


def test_export_writes_the_dds_of_the_chosen_targets_only(tmp_path):
    scene = sushi_prt.Scene()
    header = 'PrtReceiver0 SHOrder(2) Rays(64) Spectral(1) TexTargets("t0", "t1", "t2") Dilation(1)'
    scene.add_object("plane", mesh=uv_plane(), shader=header, texel_resolution=18, bc3="alternate")
    ball_v, ball_f = icosphere(1, radius=0.4, centre=(0.0, 0.6, 0.0))
    scene.add_object("ball", mesh=(ball_v, ball_f), shader="PrtBlocker0")
    result = sushi_prt.bake(scene, out=tmp_path / "bake")
    manifest = export(scene, result, tmp_path / "export")
    textures = tmp_path / "export" / "textures"
    assert sorted(p.name for p in textures.glob("*.dds")) == ["t0.dds", "t2.dds"]
    assert sorted(p.name for p in textures.glob("*.exr")) == ["t0.exr", "t1.exr", "t2.exr"]
    (entry,) = manifest["texel_targets"]
    assert entry["bc3"]["policy"] == "alternate"
    assert [t["name"] for t in entry["bc3"]["targets"]] == ["t0", "t2"]
    ts = result.sets[("plane", 0)]
    samples = texel_samples_of(ts)
    images = texel.pack_channels(ts.transfer, samples)
    for target in entry["bc3"]["targets"]:
        assert target["file"] == f"textures/{target['name']}.dds" and target["format"] == "BC3"
        tex = bc3.read_bc3(tmp_path / "export" / target["file"])
        assert (tex.width, tex.height) == (18, 18)
        assert tex.scale.tolist() == pytest.approx(target["scale"])
        decoded = tex.decode()
        k = int(target["name"][1:])
        error = bc3.texture_error(decoded, images[k], samples.coverage)
        assert error["rms"] == pytest.approx(target["error"]["rms"])
        assert error["max_abs"] == pytest.approx(target["error"]["max_abs"])
        assert 0 < error["max_abs"] < np.abs(target["scale"]).max()  # lossy, and bounded
    on_disk = json.loads((tmp_path / "export" / "export.json").read_text())
    assert (
        on_disk["texel_targets"][0]["bc3"]["targets"][0]["bias"]
        == entry["bc3"]["targets"][0]["bias"]
    )


def test_relight_lights_the_chosen_targets_as_the_exported_dds_decode(tmp_path):
    # the run time reads the DDS export writes: relight must light exactly those texels
    from sushi_prt.runtime.relight import relight
    from sushi_prt.sh.transfer import exit_radiance

    scene = sushi_prt.Scene()
    header = 'PrtReceiver0 SHOrder(2) Rays(64) Spectral(1) TexTargets("t0", "t1", "t2") Dilation(1)'
    scene.add_object("plane", mesh=uv_plane(), shader=header, texel_resolution=18, bc3="alternate")
    ball_v, ball_f = icosphere(1, radius=0.4, centre=(0.0, 0.6, 0.0))
    scene.add_object("ball", mesh=(ball_v, ball_f), shader="PrtBlocker0")
    sun = {"type": "directional", "direction": [0.3, 1, 0.2], "colour": [1.0, 0.8, 0.6]}
    scene.add_light_group("sun", [0], [sun])
    result = sushi_prt.bake(scene, out=tmp_path / "bake")
    export(scene, result, tmp_path / "export")
    ts = result.sets[("plane", 0)]
    samples = texel_samples_of(ts)
    x, y = samples.xy[:, 0], samples.xy[:, 1]
    flat = ts.transfer.reshape(len(samples), -1).copy()
    for k in (0, 2):  # the alternate policy's targets, read back from the DDS files
        decoded = bc3.read_bc3(tmp_path / "export" / "textures" / f"t{k}.dds").decode()
        width = min(4, flat.shape[1] - 4 * k)
        flat[:, 4 * k : 4 * k + width] = decoded[y, x, :width]
    from_dds = exit_radiance(flat.reshape(ts.transfer.shape), index_signal(scene))
    image = relight(scene, result)["plane"].image
    shown = image[y, x]
    float32 = TOL["relight_from_dds"] * np.abs(from_dds).max()
    assert np.abs(shown - from_dds).max() <= float32, np.abs(shown - from_dds).max()
    raw = exit_radiance(ts.transfer, index_signal(scene))
    assert np.abs(raw - from_dds).max() > 10 * float32, "BC3 is lossy: relight shows the loss"


def cpca_scene(policy="alternate"):
    """A CPCA texel plane (3 weight targets, 12 weights, 2 clusters) shadowed by a ball."""
    scene = sushi_prt.Scene()
    header = (
        'PrtReceiver0 SHOrder(2) Rays(64) Spectral(1) TexTargets("w0", "w1", "w2") Dilation(1) '
        "PCAWeightVectors(3) PCAClusters(2)"
    )
    scene.add_object("plane", mesh=uv_plane(), shader=header, texel_resolution=18, bc3=policy)
    ball_v, ball_f = icosphere(1, radius=0.4, centre=(0.0, 0.6, 0.0))
    scene.add_object("ball", mesh=(ball_v, ball_f), shader="PrtBlocker0")
    sun = {"type": "directional", "direction": [0.3, 1, 0.2], "colour": [1.0, 0.8, 0.6]}
    scene.add_light_group("sun", [0], [sun])
    return scene


def test_a_cpca_set_writes_and_lights_its_chosen_weight_targets_as_bc3(tmp_path):
    # the talk's PRT textures are the PCA weight textures: BC3 of every other one
    from sushi_prt.runtime import cpca
    from sushi_prt.runtime.relight import relight

    scene = cpca_scene()
    result = sushi_prt.bake(scene, out=tmp_path / "bake")
    manifest = export(scene, result, tmp_path / "export")
    textures = tmp_path / "export" / "textures"
    assert sorted(p.name for p in textures.glob("*.dds")) == ["w0.dds", "w2.dds"]
    (entry,) = manifest["texel_targets"]
    assert entry["bc3"]["policy"] == "alternate"
    assert [t["name"] for t in entry["bc3"]["targets"]] == ["w0", "w2"]
    ts = result.sets[("plane", 0)]
    samples = texel_samples_of(ts)
    x, y = samples.xy[:, 0], samples.xy[:, 1]
    material = scene.objects["plane"].shader.material(0)
    packed = cpca.compress_set(ts.transfer, material, seed=ts.meta.get("seed", 0))
    weights = packed.weights.copy()  # (T, 12): target j holds weights 4j .. 4j + 3
    for target in entry["bc3"]["targets"]:  # read back from the DDS files
        k = int(target["name"][1:])
        decoded = bc3.read_bc3(tmp_path / "export" / target["file"]).decode()[y, x]
        error = bc3.texture_error(decoded, weights[:, 4 * k : 4 * k + 4], np.ones(len(x), bool))
        print(f"CPCA weight target {target['name']}: BC3 error {error}")
        assert error["max_abs"] == pytest.approx(target["error"]["max_abs"])
        assert 0 < error["max_abs"] < np.abs(target["scale"]).max()  # lossy, and bounded
        weights[:, 4 * k : 4 * k + 4] = decoded
    signal = index_signal(scene)
    from_dds = bc3.with_weights(packed, weights).relight(signal)
    stored = bc3.stored_weights(packed, samples, ("w0", "w1", "w2"), ("w0", "w2"), 1)
    assert stored.weight_bits == 32 and np.array_equal(stored.codes, stored.weights)
    np.testing.assert_array_equal(stored.cluster, packed.cluster)
    shown = relight(scene, result)["plane"].image[y, x]
    float32 = TOL["relight_from_dds"] * np.abs(from_dds).max()
    assert np.abs(shown - from_dds).max() <= float32, np.abs(shown - from_dds).max()
    lossless = packed.relight(signal)
    loss = np.abs(lossless - from_dds).max()
    peak = np.abs(lossless).max()
    print(f"CPCA relit: BC3 weights change the radiance by {loss:.3g} (peak {peak:.3g})")
    assert loss > 10 * float32, "BC3 is lossy: relight shows the loss"


def test_stored_channels_of_no_chosen_target_are_the_values():
    samples = texel.TexelSamples(
        resolution=(4, 4),
        xy=np.array([[0, 0], [1, 2]]),
        face=np.zeros(2, np.int64),
        barycentric=np.full((2, 3), 1 / 3),
        inside=np.ones(2, bool),
        coverage=np.zeros((4, 4), bool),
    )
    values = np.arange(10, dtype=np.float32).reshape(2, 5)
    assert bc3.stored_channels(values, samples, ("a", "b"), (), 0) is values
    with pytest.raises(InputError):
        bc3.stored_channels(values, samples, ("a",), ("a",), 0)


def index_signal(scene):
    from sushi_prt.runtime.lighting import index_lighting

    return index_lighting(scene, 0, 2)
