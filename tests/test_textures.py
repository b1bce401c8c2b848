"""Textures: UV sampling, colour vs raw PNG decoding, normal maps and the gutter-safe reduction."""

from __future__ import annotations

import numpy as np
import pytest
from tolerances import TEXTURES as TOL

from sushi_prt.base.errors import InputError
from sushi_prt.base.imageio import write_exr, write_png
from sushi_prt.surface.textures import (
    Texture,
    albedo_from_texture,
    decode_normals,
    downsample_normals,
    load_texture,
    normals_at_texels,
    normals_at_uvs,
    resolve_texture,
    sample_bilinear,
    sample_nearest,
)


def close(actual, expected, tol, what):
    actual, expected = np.asarray(actual, float), np.asarray(expected, float)
    err = np.max(np.abs(actual - expected)) if actual.size else 0.0
    assert err <= tol, (
        f"{what}: got {actual.ravel()[:8]}, expected {expected.ravel()[:8]}, "
        f"max err {err:.3g} > {tol}"
    )


def texel_uv(x, y, width, height):
    """UV of the centre of texel (x, y), y down."""
    return np.stack([(np.asarray(x) + 0.5) / width, 1.0 - (np.asarray(y) + 0.5) / height], -1)


def write_png_codes(path, codes):
    """Write ``codes (H, W, 3) uint8`` to a PNG byte for byte (no colour conversion)."""
    from sushi_prt.base.backend import configure_llvm

    configure_llvm()
    import mitsuba

    bitmap = mitsuba.Bitmap(
        np.ascontiguousarray(codes), pixel_format=mitsuba.Bitmap.PixelFormat.RGB
    )
    bitmap.write(str(path))


def ramp_texture(width=5, height=3, channels=2):
    rng = np.random.default_rng(1)
    image = rng.uniform(-1, 2, size=(height, width, channels)).astype(np.float32)
    return Texture(image, "tRamp")


# --------------------------------------------------------------------------------------------
# Sampling
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("size", [(4, 2), (5, 3), (7, 11)])
def test_bilinear_at_texel_centres_returns_texels_exactly(size):
    width, height = size
    tex = ramp_texture(width, height)
    y, x = np.mgrid[0:height, 0:width]
    uvs = texel_uv(x.ravel(), y.ravel(), width, height)
    for wrap in ("clamp", "repeat"):
        close(sample_bilinear(tex, uvs, wrap), tex.image.reshape(-1, 2), TOL["exact"], wrap)
        close(sample_nearest(tex, uvs, wrap), tex.image.reshape(-1, 2), TOL["exact"], wrap)


def test_bilinear_halfway_is_the_mean_and_v_points_up():
    tex = ramp_texture(5, 3)
    img = tex.image.astype(np.float64)
    # Halfway between texels (1, 0) and (2, 0) of the top row: u = 2 / 5, v at row 0's centre.
    got = sample_bilinear(tex, [[2 / 5, 1 - 0.5 / 3]])[0]
    close(got, (img[0, 1] + img[0, 2]) / 2, TOL["float32"], "horizontal halfway")
    # Halfway between rows 1 and 2 (y down) of column 3: v = 1 - 2 / 3.
    got = sample_bilinear(tex, [[3.5 / 5, 1 - 2 / 3]])[0]
    close(got, (img[1, 3] + img[2, 3]) / 2, TOL["float32"], "vertical halfway")
    # Centre of four texels.
    got = sample_bilinear(tex, [[1 / 5, 1 - 1 / 3]])[0]
    close(got, img[0:2, 0:2].mean(axis=(0, 1)), TOL["float32"], "four-texel centre")


def test_clamp_and_repeat_at_the_border():
    tex = ramp_texture(4, 2)
    img = tex.image.astype(np.float64)
    row0_v = 1 - 0.5 / 2
    uvs = [[0.0, row0_v], [1.0, row0_v]]  # left and right edges of the top row
    clamp = sample_bilinear(tex, uvs, "clamp")
    close(clamp[0], img[0, 0], TOL["exact"], "clamp at u = 0")
    close(clamp[1], img[0, 3], TOL["exact"], "clamp at u = 1")
    repeat = sample_bilinear(tex, uvs, "repeat")
    close(repeat, [(img[0, 3] + img[0, 0]) / 2] * 2, TOL["float32"], "repeat at u = 0 and 1")
    # Repeat tiles: u + 1 samples like u; clamp does not.
    uv = np.array([[0.3, 0.6]])
    close(
        sample_bilinear(tex, uv + 1, "repeat"),
        sample_bilinear(tex, uv, "repeat"),
        TOL["float64"],
        "tiling",
    )
    close(
        sample_nearest(tex, [[-0.2, 1.7]], "clamp"), img[0, 0][None], TOL["exact"], "nearest clamp"
    )


def test_sampling_batch_shapes_and_bad_input():
    tex = ramp_texture(4, 4, channels=3)
    assert sample_bilinear(tex, np.zeros((0, 2))).shape == (0, 3)
    assert sample_nearest(tex, np.zeros((6, 2))).shape == (6, 3)
    with pytest.raises(InputError, match="uvs"):
        sample_bilinear(tex, [[np.nan, 0.5]])
    with pytest.raises(InputError, match=r"\(N, 2\)"):
        sample_bilinear(tex, np.zeros((3, 3)))
    with pytest.raises(InputError, match="wrap"):
        sample_bilinear(tex, [[0.5, 0.5]], wrap="mirror")


# --------------------------------------------------------------------------------------------
# Loading: colour PNGs are sRGB-decoded, normal and data PNGs are not
# --------------------------------------------------------------------------------------------


def test_png_colour_texture_is_decoded_to_linear(tmp_path):
    import colour

    codes = np.arange(0, 256, 17, dtype=np.uint8).reshape(2, 8, 1).repeat(3, axis=-1)
    codes[..., 1] = 255 - codes[..., 1]
    path = tmp_path / "albedo.png"
    write_png_codes(path, codes)
    tex = load_texture(path, kind="color")
    expected = colour.cctf_decoding(codes / 255.0, "sRGB")
    close(tex.image, expected, TOL["float32"], "sRGB-decoded PNG")
    assert tex.name == "albedo" and tex.file == str(path)
    # Mid-grey code 128 is ~0.216 in linear light, not 0.5.
    close(
        albedo_from_texture(tex, texel_uv([0], [0], 8, 2)),
        expected[0, 0][None],
        TOL["float32"],
        "albedo",
    )


def test_png_normal_map_is_not_srgb_decoded(tmp_path):
    import colour

    up = np.array([0.0, 0.0, 1.0])
    write = np.array([[[128, 128, 128], [128, 128, 255]]], dtype=np.uint8)
    path = tmp_path / "tBump.png"
    write_png_codes(path, write)
    tex = load_texture(path, kind="normal")
    close(tex.image, write / 255.0, TOL["float32"], "raw PNG codes")
    values = tex.image.reshape(-1, 3)
    decoded_grey = 2 * values[0] - 1
    close(decoded_grey, [1 / 255] * 3, TOL["float32"], "mid-grey 128 after 2x - 1")
    linear_light = 2 * colour.cctf_decoding(128 / 255, "sRGB") - 1  # what a wrong decode gives
    assert abs(decoded_grey[0] - linear_light) > 0.5, (decoded_grey[0], linear_light)
    normals, valid = decode_normals(values, "unsigned")
    assert valid.all()
    close(normals[0], np.ones(3) / np.sqrt(3), TOL["float32"], "grey normal direction")
    near_z = np.array([128, 128, 255]) / 255 * 2 - 1
    close(normals[1], near_z / np.linalg.norm(near_z), TOL["float32"], "near +z")
    assert normals[1] @ up > 0.9999
    # data maps are raw too
    close(load_texture(path, kind="data").image, write / 255.0, TOL["float32"], "data PNG")


def test_exr_texture_is_linear_and_nonfinite_is_refused(tmp_path):
    image = np.array([[[0.25, -0.5, 4.0]]], dtype=np.float32)
    write_exr(tmp_path / "t.exr", image)
    for kind in ("color", "normal", "data"):
        close(load_texture(tmp_path / "t.exr", kind=kind).image, image, TOL["exact"], kind)
    bad = image.copy()
    bad[0, 0, 1] = np.nan
    write_exr(tmp_path / "nan.exr", bad, allow_nonfinite=True)
    with pytest.raises(InputError, match="nan.exr") as err:
        load_texture(tmp_path / "nan.exr")
    assert err.value.file.endswith("nan.exr")
    # A texture holding NaN (however it was made) is refused by the samplers that feed the bake.
    tex = Texture(bad, "tBase", file="textures/marble.exr")
    with pytest.raises(InputError, match="marble.exr"):
        albedo_from_texture(tex, [[0.5, 0.5]])
    with pytest.raises(InputError, match="marble.exr"):
        normals_at_uvs(tex, [[0.5, 0.5]], "signed")


def test_load_texture_errors_name_the_file(tmp_path):
    with pytest.raises(InputError, match="missing.png"):
        load_texture(tmp_path / "missing.png", kind="normal")
    (tmp_path / "t.jpg").write_bytes(b"")
    with pytest.raises(InputError, match="t.jpg"):
        load_texture(tmp_path / "t.jpg")
    with pytest.raises(InputError, match="kind"):
        load_texture(tmp_path / "t.jpg", kind="srgb")
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match="junk.png"):
        load_texture(tmp_path / "junk.png", kind="data")


# --------------------------------------------------------------------------------------------
# Albedo
# --------------------------------------------------------------------------------------------


def test_albedo_grey_alpha_and_negative():
    grey = Texture(np.array([[[0.5, 0.1]]], np.float32), "g")  # grey + alpha
    close(albedo_from_texture(grey, [[0.5, 0.5]]), [[0.5] * 3], TOL["exact"], "grey")
    rgba = Texture(np.array([[[0.2, -0.3, 0.7, 0.0]]], np.float32), "c")
    close(albedo_from_texture(rgba, [[0.5, 0.5]]), [[0.2, 0.0, 0.7]], TOL["float32"], "rgba")


# --------------------------------------------------------------------------------------------
# Normal maps
# --------------------------------------------------------------------------------------------


def test_decode_normals_encodings_and_zero_length():
    values = np.array([[1.0, 0.5, 0.5], [0.5, 0.5, 0.5], [0.5, 0.5, 1.0]])
    normals, valid = decode_normals(values, "unsigned")
    close(normals, [[1, 0, 0], [0, 0, 0], [0, 0, 1]], TOL["float64"], "unsigned")
    assert valid.tolist() == [True, False, True]
    normals, valid = decode_normals([[0, 3, 4], [0, 0, 0]], "signed")
    close(normals, [[0, 0.6, 0.8], [0, 0, 0]], TOL["float64"], "signed")
    assert valid.tolist() == [True, False]
    with pytest.raises(InputError, match="encoding"):
        decode_normals(values, "srgb")
    with pytest.raises(InputError, match="NaN"):
        decode_normals([[np.inf, 0, 0]], "signed")


def chart_normal_map():
    """A 4x4 PRT map's 8x8 normal map: chart texels hold one normal, gutter texels another."""
    chart = np.array([0.0, 0.6, 0.8])
    gutter = np.array([-1.0, 0.0, 0.0])  # wildly different
    coverage = np.zeros((8, 8), bool)
    coverage[0:5, 0:3] = True  # a chart that covers whole and partial blocks
    coverage[6, 6] = True  # one covered texel in block (3, 3)
    normal_map = np.where(coverage[..., None], chart, gutter)
    return normal_map, coverage, chart


def test_downsample_ignores_gutter_texels():
    normal_map, coverage, chart = chart_normal_map()
    normals, valid = downsample_normals(normal_map, coverage, (4, 4))
    assert normals.shape == (4, 4, 3) and valid.shape == (4, 4)
    expected_valid = np.zeros((4, 4), bool)
    expected_valid[0:3, 0:2] = True  # blocks touched by rows 0-4, columns 0-2
    expected_valid[3, 3] = True
    assert (valid == expected_valid).all(), f"valid\n{valid}\nexpected\n{expected_valid}"
    # Partly covered blocks (PRT row 2: 2 or 1 of 4 texels covered) give the chart normal.
    close(normals[valid], np.broadcast_to(chart, (valid.sum(), 3)), TOL["float64"], "chart normal")
    close(normals[~valid], 0.0, TOL["exact"], "invalid blocks are zero")
    # A naive average would have mixed in the gutter.
    naive = normal_map.reshape(4, 2, 4, 2, 3).mean(axis=(1, 3))[0, 1]
    assert np.linalg.norm(naive / np.linalg.norm(naive) - chart) > 0.1


def test_downsample_averages_covered_normals_and_renormalises():
    a, b = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    normal_map = np.array([[a, b], [b, -a]])  # one 2x2 block
    coverage = np.array([[True, True], [True, False]])
    normals, valid = downsample_normals(normal_map, coverage, (1, 1))
    expected = (a + 2 * b) / np.linalg.norm(a + 2 * b)
    close(normals[0, 0], expected, TOL["float64"], "covered average")
    assert valid[0, 0]
    close(np.linalg.norm(normals[0, 0]) - 1, 0.0, TOL["unit"], "unit length")
    # Covered normals that cancel leave no direction.
    cancel, ok = downsample_normals(np.array([[a, -a]]), np.array([[True, True]]), (1, 1))
    assert not ok[0, 0] and (cancel == 0).all()
    # Non-square integer factors (2 x 1) are integer multiples too.
    normals, valid = downsample_normals(np.array([[a, b]]), np.ones((1, 2), bool), (1, 1))
    close(normals[0, 0], (a + b) / np.sqrt(2), TOL["float64"], "2x1 block")


def test_downsample_equal_size_is_identity_and_bad_ratios_raise():
    rng = np.random.default_rng(2)
    n = rng.normal(size=(3, 5, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n[1, 2] = 0.0
    normals, valid = downsample_normals(n, None, (5, 3))
    close(normals, n, TOL["float64"], "1:1 identity")
    assert valid.sum() == 14 and not valid[1, 2]
    with pytest.raises(InputError, match=r"1:1.*integer multiple") as err:
        downsample_normals(np.zeros((9, 15, 3)), np.ones((9, 15), bool), (10, 6))
    assert "20x12" in str(err.value)
    with pytest.raises(InputError, match="integer multiple"):
        downsample_normals(np.zeros((2, 2, 3)), None, (4, 4))  # smaller than the PRT map
    with pytest.raises(InputError, match="coverage_hi"):
        downsample_normals(np.zeros((8, 8, 3)), None, (4, 4))
    with pytest.raises(InputError, match="coverage_hi"):
        downsample_normals(np.zeros((8, 8, 3)), np.ones((4, 4), bool), (4, 4))


def test_normals_at_texels_and_uvs_from_a_png(tmp_path):
    normal_map, coverage, chart = chart_normal_map()
    codes = np.round((normal_map + 1) / 2 * 255).astype(np.uint8)
    path = tmp_path / "tBump.png"
    write_png_codes(path, codes)
    tex = load_texture(path, kind="normal")
    xy = np.array([[0, 0], [1, 2], [3, 3], [2, 0]])  # (x, y): valid, valid, valid, gutter
    normals, valid = normals_at_texels(tex, coverage, (4, 4), xy)  # encoding from the suffix
    assert valid.tolist() == [True, True, True, False]
    quantised = (np.round((chart + 1) / 2 * 255) / 255) * 2 - 1
    quantised /= np.linalg.norm(quantised)
    close(normals[:3], np.broadcast_to(quantised, (3, 3)), TOL["float32"], "texel normals")
    with pytest.raises(InputError, match="tBump.png"):
        normals_at_texels(tex, coverage, (3, 3), xy)
    with pytest.raises(InputError, match="outside"):
        normals_at_texels(tex, coverage, (4, 4), np.array([[4, 0]]))
    # Per vertex: bilinear then renormalised, at a chart texel's centre.
    n_uv, ok = normals_at_uvs(tex, texel_uv([1], [1], 8, 8))
    assert ok.all()
    close(n_uv[0], quantised, TOL["float32"], "vertex normal")
    close(np.linalg.norm(n_uv, axis=1) - 1, 0.0, TOL["unit"], "unit length")


# --------------------------------------------------------------------------------------------
# Finding textures by shader name
# --------------------------------------------------------------------------------------------


def test_resolve_texture_order_and_errors(tmp_path):
    (tmp_path / "textures").mkdir()
    write_png(tmp_path / "textures" / "marble.png", np.full((1, 1, 3), 0.5))
    write_png(tmp_path / "tBase.png", np.full((1, 1, 3), 0.5))
    # The scene's table wins.
    found = resolve_texture("tBase", tmp_path, {"tBase": "textures/marble.png"})
    assert found == tmp_path / "textures" / "marble.png"
    # Unmapped: <name>.exr before <name>.png.
    assert resolve_texture("tBase", tmp_path, None) == tmp_path / "tBase.png"
    write_exr(tmp_path / "tBase.exr", np.full((1, 1, 3), 0.5))
    assert resolve_texture("tBase", tmp_path, {"tOther": "x.png"}) == tmp_path / "tBase.exr"
    # A mapped file that is missing is an error, not a fallback.
    with pytest.raises(InputError, match="nope.png") as err:
        resolve_texture("tBase", tmp_path, {"tBase": "nope.png"}, source="scene.toml")
    assert err.value.field == "tBase" and err.value.file == "scene.toml"
    # Nothing found: every tried path in the message, and a close name suggested.
    with pytest.raises(InputError) as err:
        resolve_texture("tBump", tmp_path, {"tBumpy": "textures/marble.png"})
    text = str(err.value)
    assert err.value.field == "tBump"
    assert str(tmp_path / "tBump.exr") in text and str(tmp_path / "tBump.png") in text, text
    assert "tBumpy" in text, text
