"""The ``sh_emitter`` plugin: radiance, direction convention, path tracing, sampling, ringing.

References: numpy ``eval_basis`` (radiance), Mitsuba's own ``envmap`` fed the reconstruction
image of ``latlong_directions`` (direction and ``to_world`` convention), the closed forms of a
constant sky and of the clamped-cosine convolution ``Σ c_lm Â_l Y_lm(n) / π`` (what PRT
computes for an unoccluded point) against Mitsuba's C++ ``path`` integrator, and a Gauss–Legendre
quadrature and a histogram for the sampling density.
"""

from __future__ import annotations

import logging
import math

import drjit as dr
import numpy as np
import pytest
from tolerances import SH_EMITTER as TOL
from tolerances import sh_sum_float32_bound

from sushi_prt import sh

SPP = 1 << 16  # path-traced rays per estimate


@pytest.fixture(scope="module")
def plugin(mi):
    from mitsuba_plugins import sh_emitter

    return sh_emitter


def positive_sky(order: int = 3, seed: int = 1) -> np.ndarray:
    """A random RGB sky (3, order**2) whose reconstruction is clearly positive."""
    rng = np.random.default_rng(seed)
    c = rng.normal(scale=0.15, size=(3, order * order))
    c[:, 0] = np.array([3.0, 2.5, 2.0])
    assert np.all(sh.min_reconstruction(c) > 0.1)
    return c


def random_directions(n: int, seed: int = 0) -> np.ndarray:
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def eval_emitter(mi, emitter, directions: np.ndarray) -> np.ndarray:
    """Radiance (N, 3) arriving from world ``directions``, the way a missed ray sees it."""
    si = dr.zeros(mi.SurfaceInteraction3f, len(directions))
    si.wi = mi.Vector3f(-directions.T.astype(np.float32))
    return np.asarray(emitter.eval(si)).T.astype(np.float64)


def rotation(mi, axis, degrees) -> object:
    """A rotation about ``axis`` (normalised here: Mitsuba's ``rotate`` does not)."""
    axis = np.asarray(axis, dtype=np.float64)
    return mi.ScalarTransform4f().rotate(axis=(axis / np.linalg.norm(axis)).tolist(), angle=degrees)


def render_plane(mi, plugin, coeffs, normal, negative="clamp", seed=0):
    """Path-traced radiance (mean (3,), standard error (3,)) leaving a white diffuse plane with
    ``normal`` through its centre, lit by ``coeffs`` only (max_depth 2: direct light)."""
    normal = np.asarray(normal, dtype=np.float64)
    scene = mi.load_dict(
        {
            "type": "scene",
            "integrator": {"type": "path", "max_depth": 2},
            "sky": plugin.sh_emitter_dict(coeffs, negative=negative),
            "plane": {
                "type": "rectangle",
                "to_world": mi.ScalarTransform4f().look_at(
                    origin=[0, 0, 0], target=normal.tolist(), up=_up(normal).tolist()
                ),
                "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 1.0}},
            },
        }
    )
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(seed, SPP)
    origin = (0.01 * _up(normal) + normal).astype(np.float32)  # above the plane, off-centre
    ray = mi.Ray3f(mi.Point3f(*origin.tolist()), mi.Vector3f(*(-normal).tolist()))
    ray = dr.gather(mi.Ray3f, ray, dr.zeros(mi.UInt32, SPP))
    value, valid, _ = scene.integrator().sample(scene, sampler, ray)
    assert bool(dr.all(valid))
    samples = np.asarray(value).T.astype(np.float64)  # (SPP, 3)
    return samples.mean(axis=0), samples.std(axis=0) / math.sqrt(SPP)


def _up(normal: np.ndarray) -> list:
    return np.array([1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])


# ---- (1) radiance and direction convention --------------------------------------------------
@pytest.mark.parametrize("order", [1, 3, 8, 12])
def test_eval_matches_numpy(mi, plugin, order):
    coeffs = np.random.default_rng(order).normal(size=(3, order * order))
    emitter = mi.load_dict(plugin.sh_emitter_dict(coeffs, negative="allow"))
    d = random_directions(4096)
    got = eval_emitter(mi, emitter, d)
    want = sh.eval_basis(d, order) @ coeffs.T
    err, bound = np.abs(got - want).max(), sh_sum_float32_bound(coeffs, order)
    assert err <= bound, f"order {order}: max error {err:.3g} > float32 bound {bound:.3g}"


def test_eval_matches_envmap_convention(mi, plugin):
    """An ``envmap`` of the reconstruction on ``latlong_directions`` shows the same radiance in
    the same world direction, with and without ``to_world``."""
    coeffs = positive_sky()
    image = (sh.eval_basis(sh.latlong_directions(256, 512), 3) @ coeffs.T).astype(np.float32)
    d = random_directions(4096, seed=3)
    for to_world in (None, rotation(mi, [1, 2, 3], 70.0)):
        envmap = {"type": "envmap", "bitmap": mi.Bitmap(image)}
        if to_world is not None:
            envmap["to_world"] = to_world
        ours = eval_emitter(mi, mi.load_dict(plugin.sh_emitter_dict(coeffs, to_world=to_world)), d)
        theirs = eval_emitter(mi, mi.load_dict(envmap), d)
        err = np.abs(ours - theirs).max() / np.abs(theirs).max()
        assert err < TOL["envmap"], f"to_world={to_world}: sh_emitter vs envmap {err:.3g}"


def test_to_world_rotates_the_sky(mi, plugin):
    """With ``to_world = R`` the radiance from ``ω`` is the reconstruction at ``R⁻¹ ω``."""
    coeffs = positive_sky(4)
    to_world = rotation(mi, [0, 1, 1], 40.0)
    r = np.array(to_world.matrix, dtype=np.float64)[:3, :3]
    emitter = mi.load_dict(plugin.sh_emitter_dict(coeffs, to_world=to_world))
    d = random_directions(1024, seed=5)
    want = sh.eval_basis(d @ r, 4) @ coeffs.T  # rows of d @ r are R^T d = R^-1 d
    err, bound = np.abs(eval_emitter(mi, emitter, d) - want).max(), sh_sum_float32_bound(coeffs, 4)
    assert err <= bound, f"rotated sky: max error {err:.3g} > float32 bound {bound:.3g}"


# ---- (2) constant sky ---------------------------------------------------------------------
def test_constant_sky(mi, plugin):
    k = np.array([0.5, 1.0, 2.0])
    coeffs = np.zeros((3, 9))
    coeffs[:, 0] = math.sqrt(4.0 * math.pi) * k
    emitter = mi.load_dict(plugin.sh_emitter_dict(coeffs))
    got = eval_emitter(mi, emitter, random_directions(1000))
    assert np.abs(got - k).max() < TOL["constant"], f"radiance {got[:2]} vs {k}"

    mean, sigma = render_plane(mi, plugin, coeffs, [0.0, 0.0, 1.0])
    bound = TOL["mc_sigma"] * sigma + TOL["mc_floor"] * k
    assert np.all(np.abs(mean - k) < bound), f"plane radiance {mean} vs {k} (bound {bound})"


# ---- (3) band-limited sky seen by the path tracer -----------------------------------------
@pytest.mark.parametrize("normal", [[0.0, 0.0, 1.0], [0.6, -0.48, 0.64], [-1.0, 0.0, 0.0]])
def test_path_tracer_sees_band_limited_sky(mi, plugin, normal):
    """Exit radiance of an unoccluded white diffuse point: Σ_lm c_lm Â_l Y_lm(n) / π."""
    order = 3
    coeffs = positive_sky(order)
    n = np.asarray(normal)
    a_hat = sh.convolution_weights(order)[sh.degrees(order)]
    want = coeffs @ (a_hat * sh.eval_basis(n, order)) / math.pi
    mean, sigma = render_plane(mi, plugin, coeffs, n, seed=7)
    bound = TOL["mc_sigma"] * sigma + TOL["mc_floor"] * np.abs(want)
    assert np.all(np.abs(mean - want) < bound), (
        f"n={normal}: path {mean} ± {sigma} vs PRT closed form {want}"
    )


# ---- (4) sampling -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def peaked_emitter(mi, plugin):
    """A sky with a strong lobe (deringed order-6 directional light plus a floor), rotated."""
    coeffs, _ = sh.dering(sh.directional_light([0.3, 0.5, 0.8], [1.0, 0.8, 0.6], 6))
    coeffs[:, 0] += 0.05
    return mi.load_dict(plugin.sh_emitter_dict(coeffs, to_world=rotation(mi, [1, 0, 0], 30.0)))


def test_pdf_integrates_to_one(mi, peaked_emitter):
    d, w = sh.sample_sphere_quadrature(400, 800)
    ds = dr.zeros(mi.DirectionSample3f, len(d))
    ds.d = mi.Vector3f(d.T.astype(np.float32))
    pdf = np.asarray(peaked_emitter.pdf_direction(dr.zeros(mi.Interaction3f), ds))
    total = float(np.sum(pdf * w))
    assert abs(total - 1.0) < TOL["pdf_integral"], f"∫ pdf = {total}"
    assert pdf.max() > 5.0 * pdf.min() > 0.0, f"table not importance-shaped: {pdf.min()} .."


def test_sampling_density_and_weight(mi, peaked_emitter):
    n = 1 << 20
    rng = np.random.default_rng(11)
    it = dr.zeros(mi.Interaction3f, n)
    sample = mi.Point2f(rng.random((2, n)).astype(np.float32))
    ds, weight = peaked_emitter.sample_direction(it, sample)
    d = np.asarray(ds.d).T.astype(np.float64)
    pdf = np.asarray(ds.pdf).astype(np.float64)
    # pdf reported with the sample is pdf_direction of the sampled direction
    again = np.asarray(peaked_emitter.pdf_direction(it, ds))
    assert np.array_equal(pdf, again), f"max |ds.pdf - pdf_direction| {np.abs(pdf - again).max()}"
    # weight = L / pdf with L from eval_direction
    value = np.asarray(peaked_emitter.eval_direction(it, ds)).T
    err = (
        np.abs(np.asarray(weight).T - value / pdf[:, None]).max()
        / np.abs(value / pdf[:, None]).max()
    )
    assert err < TOL["weight"], f"weight vs L/pdf {err:.3g}"
    # histogram over an equal-area world grid vs the pdf's mass per bin (midpoint rule)
    rows, cols = 12, 24
    counts = np.bincount(_bin(d, rows, cols), minlength=rows * cols)
    fine = 16  # midpoint points per bin and axis
    z = 1.0 - 2.0 * (np.arange(rows * fine) + 0.5) / (rows * fine)
    phi = 2.0 * math.pi * (np.arange(cols * fine) + 0.5) / (cols * fine)
    zz, pp = np.meshgrid(z, phi, indexing="ij")
    rr = np.sqrt(1.0 - zz**2)
    q = np.stack([rr * np.cos(pp), rr * np.sin(pp), zz], -1).reshape(-1, 3)
    dq = dr.zeros(mi.DirectionSample3f, len(q))
    dq.d = mi.Vector3f(q.T.astype(np.float32))
    mass = np.asarray(peaked_emitter.pdf_direction(it, dq)) * (4.0 * math.pi / len(q))
    expected = np.bincount(_bin(q, rows, cols), weights=mass, minlength=rows * cols)
    sigma = np.sqrt(n * expected * (1.0 - expected))
    z_score = np.abs(counts - n * expected) / sigma
    worst = int(np.argmax(z_score))
    assert z_score.max() < TOL["histogram_sigma"], (
        f"bin {worst}: {counts[worst]} samples, expected {n * expected[worst]:.1f}"
    )


def _bin(d: np.ndarray, rows: int, cols: int) -> np.ndarray:
    row = np.clip(((1.0 - d[:, 2]) * 0.5 * rows).astype(int), 0, rows - 1)
    phi = np.mod(np.arctan2(d[:, 1], d[:, 0]), 2.0 * math.pi)
    col = np.clip((phi / (2.0 * math.pi) * cols).astype(int), 0, cols - 1)
    return row * cols + col


# ---- (5) negative policy ------------------------------------------------------------------
def test_negative_policy(mi, plugin, caplog):
    ringing = sh.directional_light([0.0, 0.0, 1.0], [1.0, 1.0, 1.0], 8)
    with caplog.at_level(logging.WARNING, logger=plugin.__name__):
        clamped = mi.load_dict(plugin.sh_emitter_dict(ringing, negative="clamp"))
    assert clamped.negative_fraction > 0.0 and clamped.min_radiance < 0.0
    assert "negative_fraction" in caplog.text and "min_radiance" in caplog.text
    d = random_directions(4096)
    assert eval_emitter(mi, clamped, d).min() >= 0.0

    signed = mi.load_dict(plugin.sh_emitter_dict(ringing, negative="allow"))
    assert eval_emitter(mi, signed, d).min() < 0.0

    with pytest.raises(RuntimeError, match="ValueError: .*dering"):
        mi.load_dict(plugin.sh_emitter_dict(ringing, negative="error"))

    windowed, _ = sh.dering(ringing)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger=plugin.__name__):
        fixed = mi.load_dict(plugin.sh_emitter_dict(windowed, negative="error"))
    assert fixed.negative_fraction < TOL["dering_fraction"], fixed.negative_fraction
    assert fixed.min_radiance > -1e-6 * fixed.max_radiance, fixed.min_radiance
    assert not caplog.text


# ---- parameters (the loader re-raises the plugin's ValueError as RuntimeError) ----------------
@pytest.mark.parametrize(
    ("change", "name"),
    [
        ({"negative": "wrap"}, "negative"),
        ({"coefficients": "1 2 3 4 5"}, "coefficients"),
        ({"coefficients": "1 x"}, "coefficients"),
        ({"scale": -1.0}, "scale"),
        ({"radius": 0.0}, "radius"),
    ],
)
def test_bad_parameters(mi, plugin, change, name):
    entry = plugin.sh_emitter_dict(positive_sky()) | change
    with pytest.raises(RuntimeError, match=f"ValueError: .*{name}"):
        mi.load_dict(entry)


def test_rejects_scaling_to_world(mi, plugin):
    with pytest.raises(RuntimeError, match="ValueError: .*to_world"):
        mi.load_dict(plugin.sh_emitter_dict(positive_sky(), to_world=np.diag([2.0, 2, 2, 1])))


def test_grey_coefficients_and_scale(mi, plugin):
    grey = positive_sky()[0]
    emitter = mi.load_dict(plugin.sh_emitter_dict(grey, scale=2.0))
    d = random_directions(256)
    want = 2.0 * (sh.eval_basis(d, 3) @ grey)
    got = eval_emitter(mi, emitter, d)
    err, bound = np.abs(got - want[:, None]).max(), sh_sum_float32_bound(2.0 * grey, 3)
    assert err <= bound, f"grey sky × 2: max error {err:.3g} > float32 bound {bound:.3g}"


def test_sample_ray_power_and_set_scene(mi, plugin):
    """``sample_ray`` weights average to the power through the bounding disk, π r² ∫ L dω, and
    ``set_scene`` fits the bounding sphere to a loaded scene."""
    coeffs = positive_sky()
    emitter = mi.load_dict(plugin.sh_emitter_dict(coeffs, radius=3.0))
    n = 1 << 20
    rng = np.random.default_rng(2)
    ray, weight = emitter.sample_ray(
        mi.Float(0.0),
        mi.Float(rng.random(n).astype(np.float32)),
        mi.Point2f(rng.random((2, n)).astype(np.float32)),
        mi.Point2f(rng.random((2, n)).astype(np.float32)),
    )
    w = np.asarray(weight).T.astype(np.float64) / (math.pi * 9.0)
    want = coeffs[:, 0] * math.sqrt(4.0 * math.pi)  # ∫ L dω = c_00 √(4π)
    bound = TOL["mc_sigma"] * w.std(axis=0) / math.sqrt(n) + TOL["mc_floor"] * want
    assert np.all(np.abs(w.mean(axis=0) - want) < bound), f"{w.mean(axis=0)} vs {want}"
    origin = np.asarray(ray.o).T
    assert np.allclose(np.linalg.norm(origin, axis=1).max(), 3.0 * math.sqrt(2.0), rtol=1e-3)

    scene = mi.load_dict(
        {
            "type": "scene",
            "sky": plugin.sh_emitter_dict(coeffs),
            "ball": {"type": "sphere", "center": [1.0, 0.0, 0.0], "radius": 0.5},
        }
    )
    sky = scene.emitters()[0]
    sky.set_scene(scene)
    assert abs(sky.bsphere.radius - 0.5 * math.sqrt(3.0)) < 1e-3, sky.bsphere
