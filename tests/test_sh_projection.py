"""Tests of sushi_prt.sh.projection and sushi_prt.base.imageio: quadrature, lat-long (against
Mitsuba's envmap), cube maps, windowing and deringing, EXR/PNG round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tolerances import SH_PROJECTION as TOL

from sushi_prt.base import backend
from sushi_prt.base.errors import InputError
from sushi_prt.base.imageio import read_exr, read_png_linear, write_exr, write_png
from sushi_prt.sh import basis
from sushi_prt.sh.lights import directional_light
from sushi_prt.sh.projection import (
    apply_window,
    cubemap_directions,
    cubemap_weights,
    dering,
    hann_window,
    latlong_directions,
    latlong_solid_angles,
    min_reconstruction,
    project_cubemap,
    project_envmap_file,
    project_function,
    project_latlong,
    reconstruct,
    sample_sphere_quadrature,
    sinc_window,
)


def _close(actual, expected, tol, what):
    actual, expected = np.asarray(actual), np.asarray(expected)
    err = float(np.max(np.abs(actual - expected))) if actual.size else 0.0
    assert err <= tol, (
        f"{what}: max |actual - expected| = {err:.3e} > {tol:.1e}\n"
        f"actual={actual}\nexpected={expected}"
    )


def _random_signal(order, channels=3, seed=0):
    return np.random.default_rng(seed).normal(size=(channels, order * order))


# --- quadrature and projection -------------------------------------------------------------


@pytest.mark.parametrize("order", [1, 3, 8, 15])
def test_project_function_recovers_band_limited_coefficients(order):
    coeffs = _random_signal(order, seed=order)
    got = project_function(lambda d: reconstruct(coeffs, d), order)
    _close(got, coeffs, TOL["exact"] * max(1.0, np.abs(coeffs).max()), f"order {order}")


def test_project_function_scalar_output_is_one_channel():
    got = project_function(lambda d: np.ones(len(d)), 3)
    assert got.shape == (1, 9)
    _close(got[0, 0], math.sqrt(4 * math.pi), TOL["exact"], "DC of 1")


def test_quadrature_weights_and_directions():
    d, w = sample_sphere_quadrature(10)
    assert d.shape == (200, 3) and w.shape == (200,)
    _close(w.sum(), 4 * math.pi, TOL["exact"], "sum of weights")
    _close(np.linalg.norm(d, axis=1), 1.0, TOL["exact"], "unit directions")


def test_project_function_of_clamped_cosine_matches_closed_form():
    order = 6
    n = np.array([0.2, -0.5, 0.84])
    n /= np.linalg.norm(n)
    got = project_function(lambda d: np.maximum(d @ n, 0.0), order, n_theta=400)
    want = basis.clamped_cosine_projection(n, order)[None]
    _close(got, want, TOL["clamped_cosine"], "clamped cosine")


# --- lat-long -------------------------------------------------------------------------------


def test_latlong_constant_image_gives_dc_only():
    image = np.full((65, 128, 3), 0.7)
    _close(latlong_solid_angles(65, 128).sum(), 4 * math.pi, TOL["exact"], "solid angles")
    got = project_latlong(image, 4)
    _close(got[:, 0], math.sqrt(4 * math.pi) * 0.7, TOL["exact"], "constant lat-long DC")
    _close(got[:, 1:], 0.0, TOL["latlong_constant"] * 0.7, "constant lat-long, bands >= 1")


def test_latlong_directions_mitsuba_convention_axes():
    d = latlong_directions(5, 4)
    _close(d[0, 0], [0, 1, 0], TOL["exact"], "first row is +Y")
    _close(d[-1, 0], [0, -1, 0], TOL["exact"], "last row is -Y")
    # Row 2 of 5 is the horizon; phi = 2 pi (j + 1/2) / 4, d = (sin phi, 0, -cos phi).
    s = math.sqrt(0.5)
    _close(d[2], [[s, 0, -s], [s, 0, s], [-s, 0, s], [-s, 0, -s]], TOL["exact"], "horizon row")


@pytest.fixture(scope="module")
def mi():
    return backend.mitsuba()


def _mitsuba_envmap_radiance(mi, image, directions):
    """Radiance Mitsuba's envmap (identity to_world) shows looking towards ``directions``."""
    import drjit as dr

    emitter = mi.load_dict({"type": "envmap", "bitmap": mi.Bitmap(image.astype(np.float32))})
    si = dr.zeros(mi.SurfaceInteraction3f, len(directions))
    si.wi = mi.Vector3f(*(-directions.astype(np.float32)).T)  # the ray travels along -d
    return np.array(emitter.eval(si)).reshape(3, -1).T


def test_latlong_convention_agrees_with_mitsuba_envmap(mi):
    height, width = 7, 8
    image = np.random.default_rng(3).uniform(0.1, 1.0, (height, width, 3)).astype(np.float32)
    image[0], image[-1] = image[0, 0], image[-1, 0]  # a pole is one direction: one colour
    d = latlong_directions(height, width).reshape(-1, 3)
    got = _mitsuba_envmap_radiance(mi, image, d).reshape(height, width, 3)
    _close(got, image, TOL["mitsuba_texel"], "Mitsuba envmap at latlong_directions")
    # The cell-centre rule theta = pi (i + 1/2) / H would disagree by the texel contrast.
    theta = math.pi * (np.arange(height) + 0.5) / height
    assert not np.allclose(theta, np.arccos(latlong_directions(height, width)[:, 0, 1]))


def test_project_latlong_matches_mitsuba_envmap_quadrature(mi):
    order = 4
    coeffs = _random_signal(order, seed=7) * 0.2
    coeffs[:, 0] += 3.0  # keep it positive
    height, width = 64, 128
    image = reconstruct(coeffs, latlong_directions(height, width).reshape(-1, 3))
    image = image.reshape(height, width, 3)
    got = project_latlong(image, order)
    _close(got, coeffs, TOL["latlong_smooth"], "lat-long of a band-limited sky")
    via_mitsuba = project_function(
        lambda d: _mitsuba_envmap_radiance(mi, image, d), order, n_theta=96
    )
    _close(got, via_mitsuba, TOL["mitsuba_projection"], "project_latlong vs Mitsuba envmap")


def test_project_envmap_file_reads_exr(tmp_path):
    image = np.full((5, 8, 3), 2.0, dtype=np.float32)
    path = tmp_path / "sky.exr"
    write_exr(path, image)
    got = project_envmap_file(path, 2)
    _close(got[:, 0], math.sqrt(4 * math.pi) * 2.0, 1e-6, "DC from file")
    with pytest.raises(InputError, match="missing.exr"):
        project_envmap_file(tmp_path / "missing.exr", 2)


# --- cube maps ------------------------------------------------------------------------------


def test_cubemap_weights_and_constant_map():
    _close(cubemap_weights(16).sum(), 4 * math.pi, TOL["exact"], "cube weights")
    got = project_cubemap(np.full((6, 16, 16, 3), 0.25), 3)
    want = np.zeros((3, 9))
    want[:, 0] = math.sqrt(4 * math.pi) * 0.25
    _close(got, want, TOL["exact"], "constant cube map")


def test_cubemap_of_low_order_function_projects_back():
    order = 3
    coeffs = _random_signal(order, seed=11)
    faces = reconstruct(coeffs, cubemap_directions(64).reshape(-1, 3)).reshape(6, 64, 64, 3)
    _close(project_cubemap(faces, order), coeffs, TOL["cubemap_smooth"], "cube map S=64")


def test_cubemap_face_orientation():
    d = cubemap_directions(4)
    axes = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]])
    # Face centres (mean of the 4 central texels) point along their axes.
    centre = d[:, 1:3, 1:3].mean(axis=(1, 2))
    centre /= np.linalg.norm(centre, axis=1, keepdims=True)
    _close(centre, axes, TOL["exact"], "face centres")
    # D3D orientation: top row of the side faces points up (+Y); +Y's top row towards -Z.
    for face in (0, 1, 4, 5):
        assert np.all(d[face, 0, :, 1] > 0) and np.all(d[face, -1, :, 1] < 0)
    assert np.all(d[2, 0, :, 2] < 0) and np.all(d[3, 0, :, 2] > 0)
    # Left column: +X face looks towards +Z at its left edge, +Z towards -X, -Z towards +X.
    assert np.all(d[0, :, 0, 2] > 0) and np.all(d[4, :, 0, 0] < 0) and np.all(d[5, :, 0, 0] > 0)
    # Every texel's direction lies on its own face's axis as the largest component.
    major = np.argmax(np.abs(d), axis=-1)
    assert np.all(major == np.array([0, 0, 1, 1, 2, 2])[:, None, None])


# --- windowing ------------------------------------------------------------------------------


def test_hann_window():
    w = hann_window(8)
    assert w[0] == 1.0 and np.all(np.diff(w) < 0) and w[-1] > 0
    _close(hann_window(1), [1.0], TOL["exact"], "order 1")


def test_sinc_window():
    w = sinc_window(6, 4.0)
    x = math.pi * 2 / 4.0
    _close(
        w,
        [1.0, (math.sin(x / 2) / (x / 2)) ** 4, (math.sin(x) / x) ** 4, w[3], 0, 0],
        TOL["exact"],
        "sinc^4",
    )
    _close(sinc_window(5, math.inf), np.ones(5), TOL["exact"], "infinite cutoff")
    coeffs = _random_signal(3)
    _close(apply_window(coeffs, np.ones(3)), coeffs, TOL["exact"], "identity window")


def test_dering_sharp_directional_light():
    raw = directional_light([0.3, 0.4, 0.866], [1.0, 0.5, 0.2], 10)
    assert np.all(min_reconstruction(raw) < -0.1)
    windowed, cutoff = dering(raw)
    assert 1.0 < cutoff < math.inf
    d, _ = sample_sphere_quadrature(173)  # independent of dering's own grid
    low = reconstruct(windowed, d).min(axis=0)
    assert np.all(low >= TOL["dering_min"]), f"min reconstruction {low} < {TOL['dering_min']}"
    assert np.all(min_reconstruction(windowed) >= TOL["dering_min"])
    # A slightly weaker window (larger cutoff) is negative again: the cutoff is the largest.
    weaker = apply_window(raw, sinc_window(10, cutoff * 1.01))
    assert np.any(min_reconstruction(weaker) < 0)


def test_dering_leaves_non_negative_input_unchanged():
    coeffs = np.zeros((3, 9))
    coeffs[:, 0] = 1.0
    out, cutoff = dering(coeffs)
    assert cutoff == math.inf and np.array_equal(out, coeffs)


# --- image I/O ------------------------------------------------------------------------------


@pytest.mark.parametrize("channels", [1, 3, 4])
def test_exr_round_trip_bit_exact(tmp_path, channels):
    image = np.random.default_rng(channels).normal(size=(5, 7, channels)).astype(np.float32)
    path = tmp_path / "a.exr"
    write_exr(path, image)
    back = read_exr(path)
    assert back.dtype == np.float32 and back.shape == image.shape
    assert np.array_equal(back, image)
    assert [p.name for p in tmp_path.iterdir()] == ["a.exr"]  # no temporary left behind


def test_exr_2d_and_named_channels(tmp_path):
    image = np.arange(12, dtype=np.float32).reshape(3, 4)
    write_exr(tmp_path / "y.exr", image)
    assert read_exr(tmp_path / "y.exr").shape == (3, 4, 1)
    two = np.stack([image, -image], axis=-1)
    write_exr(tmp_path / "uv.exr", two, channel_names=["U", "V"])
    assert np.array_equal(read_exr(tmp_path / "uv.exr", channels=["V", "U"]), two[..., ::-1])
    with pytest.raises(InputError, match="channel_names"):
        write_exr(tmp_path / "bad.exr", two)


def test_writers_reject_non_finite(tmp_path):
    image = np.ones((2, 2, 3))
    image[1, 0, 2] = np.nan
    with pytest.raises(InputError, match="non-finite") as err:
        write_exr(tmp_path / "nan.exr", image)
    assert err.value.file.endswith("nan.exr")
    with pytest.raises(InputError, match="non-finite"):
        write_exr(tmp_path / "big.exr", np.full((2, 2), 1e39))  # overflows float32
    with pytest.raises(InputError, match="non-finite"):
        write_png(tmp_path / "nan.png", image)
    write_exr(tmp_path / "nan.exr", image, allow_nonfinite=True)
    with pytest.raises(InputError, match="non-finite"):
        read_exr(tmp_path / "nan.exr")
    assert np.isnan(read_exr(tmp_path / "nan.exr", allow_nonfinite=True)[1, 0, 2])
    assert not (tmp_path / "nan.png").exists()


def test_read_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.exr"
    bad.write_text("not an exr")
    with pytest.raises(InputError, match="bad.exr"):
        read_exr(bad)
    with pytest.raises(InputError, match="nothere.png"):
        read_png_linear(tmp_path / "nothere.png")


def test_png_round_trip_linear(tmp_path):
    import colour

    rng = np.random.default_rng(5)
    image = rng.uniform(0, 1, (4, 6, 3))
    path = tmp_path / "img.png"
    write_png(path, image)
    back = read_png_linear(path)
    assert back.shape == (4, 6, 3) and back.dtype == np.float32
    _close(
        colour.cctf_encoding(back.astype(np.float64), "sRGB"),
        colour.cctf_encoding(image, "sRGB"),
        TOL["png_linear"],
        "PNG in sRGB-encoded units",
    )
    write_png(tmp_path / "rgba.png", np.concatenate([image, np.full((4, 6, 1), 0.5)], axis=-1))
    alpha = read_png_linear(tmp_path / "rgba.png")[..., 3]
    _close(alpha, 128 / 255, 1e-6, "alpha stays linear")
