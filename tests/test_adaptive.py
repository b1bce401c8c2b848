"""Adaptive sampling (``AdaptiveRays(1)``): the Owen-scrambled Sobol pilot, its variance estimate,
the ray-count rule, the unbiased estimate, determinism, and the header option end to end.

Statistical checks state their confidence: a z-test at |z| < 4 fails by chance with probability
6e-5 (normal errors); ratio bounds are more than 4 standard deviations of the ratio wide.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import grid_plane, icosphere

import sushi_prt
from sushi_prt.baking.plan import plan_simulation
from sushi_prt.baking.resolve import simulation_key
from sushi_prt.base.errors import HeaderError, InputError, NotSupportedYetError
from sushi_prt.config.header import parse_shader_text
from sushi_prt.sh.basis import eval_basis
from sushi_prt.sh.transfer import unoccluded_transfer

Z_MAX = 4.0  # two-sided z-test bound: false alarm 6e-5 under normality
# float32 rounding of one estimate (sums of <= 2^10 terms |Y| < 1 in float32, Kahan-compensated,
# divided once): far below 1e-6, the floor of the z-tests' standard errors (a net can make an
# estimate exact: the Y_00 part of a half-space's occluded transfer, at 16 stratified points).
FLOAT_TOL = 1e-6


def assert_unbiased(err: np.ndarray) -> None:
    """Mean error per coefficient of ``err (P, K)`` (independent rows) within Z_MAX standard
    errors of 0 (plus the float32 floor)."""
    mean, se = err.mean(0), err.std(0, ddof=1) / np.sqrt(len(err))
    bad = np.abs(mean) > Z_MAX * se + FLOAT_TOL
    assert not bad.any(), f"mean errors {mean[bad]} vs standard errors {se[bad]}"


@pytest.fixture(scope="module")
def plugin(mi):
    from mitsuba_plugins import owen_sobol, prt_transfer

    return prt_transfer, owen_sobol


def integrator(mi, order=3, rays=1024, seed=0, budget=256):
    return mi.load_dict(
        {
            "type": "prt_transfer",
            "sh_order": order,
            "rays": rays,
            "seed": seed,
            "launch_budget_mb": budget,
        }
    )


# ---- the sequence ------------------------------------------------------------------------------
@pytest.mark.parametrize("m", [4, 7, 10])
def test_owen_sobol_blocks_are_0_m_2_nets(mi, plugin, m):
    """Every aligned block of 2^m points of a replicate (the first, and the one after it) has
    exactly one point in each elementary interval of area 2^-m (all m + 1 shapes), whatever the
    seeds: the scramble is nested, so it keeps the (0, 2)-sequence's stratification exactly."""
    import drjit as dr

    _, owen_sobol = plugin
    n = 1 << m
    for seed in (0, 1, 0xDEADBEEF):
        s0, s1 = owen_sobol.scramble_seeds(
            dr.full(mi.UInt32, 7, 2 * n), mi.UInt32(seed), mi.UInt32(3)
        )
        x, y = owen_sobol.owen_sobol_2d_u32(dr.arange(mi.UInt32, 2 * n), s0, s1)
        x, y = np.asarray(x, dtype=np.uint64), np.asarray(y, dtype=np.uint64)
        for block in (slice(0, n), slice(n, 2 * n)):
            for j in range(m + 1):
                cells = (x[block] >> (32 - j)) * (1 << (m - j)) + (y[block] >> (32 - (m - j)))
                counts = np.bincount(cells.astype(np.int64), minlength=n)
                assert counts.min() == counts.max() == 1, (m, seed, j, counts.max())


def test_owen_sobol_replicates_are_uniform_and_decorrelated(mi, plugin):
    """Point 0 of many replicates (one per seed) is uniform on the square: its mean is 1/2 and
    the two coordinates and two replicates are uncorrelated (z-tests, 4096 replicates)."""
    import drjit as dr

    _, owen_sobol = plugin
    count = 4096
    ids = dr.arange(mi.UInt32, count)
    zero = dr.zeros(mi.UInt32, count)
    draws = []
    for replicate in (0, 1):
        s0, s1 = owen_sobol.scramble_seeds(ids, mi.UInt32(12345), mi.UInt32(replicate))
        u, v = owen_sobol.owen_sobol_2d(zero, s0, s1)
        draws += [np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64)]
    for d in draws:
        z = (d.mean() - 0.5) / np.sqrt(1 / 12 / count)
        assert abs(z) < Z_MAX, f"mean {d.mean():.4f} vs 0.5 (z = {z:.2f})"
        assert d.min() >= 0 and d.max() < 1
    for a, b in ((0, 1), (0, 2), (1, 3)):
        r = np.corrcoef(draws[a], draws[b])[0, 1]
        assert abs(r) * np.sqrt(count) < Z_MAX, f"correlation {r:.4f} of draws {a}, {b}"


# ---- the estimator -----------------------------------------------------------------------------
def half_space_reference(order: int) -> np.ndarray:
    """(order²,) the occluded transfer (1/π)∫_{z>0, x>0} Y(s) cos θ ds of a point at the origin
    with normal +z next to the wall x = 0+, by Gauss–Legendre quadrature in (cos θ, φ) over the
    quarter sphere (the integrand is a polynomial there: exact to float64)."""
    t, wt = np.polynomial.legendre.leggauss(64)
    cos_theta = 0.5 * (t + 1.0)
    phi = 0.5 * np.pi * t  # (−π/2, π/2): x > 0
    c, p = np.meshgrid(cos_theta, phi, indexing="ij")
    w = np.outer(0.5 * wt, 0.5 * np.pi * wt)
    s = np.sqrt(1.0 - c * c)
    d = np.stack([s * np.cos(p), s * np.sin(p), c], axis=-1).reshape(-1, 3)
    return (eval_basis(d, order) * (w.ravel() * c.ravel())[:, None]).sum(0) / np.pi


@pytest.fixture(scope="module")
def wall(mi):
    """A point at the origin (normal +z) beside a wall that occludes the half-space x > 0."""
    return mi.load_dict(
        {
            "type": "scene",
            "wall": {
                "type": "rectangle",
                "to_world": mi.ScalarTransform4f()
                .translate([1e-3, 0.0, 0.0])
                .rotate([0, 1, 0], 90)
                .scale(1e4),
            },
        }
    )


def points_at_origin(count: int):
    positions = np.zeros((count, 3))
    normals = np.tile([0.0, 0.0, 1.0], (count, 1))
    return positions, normals, np.arange(count), np.zeros(count)


def test_replicates_unbiased_and_variance_consistent(mi, plugin, wall):
    """Replicate means of 512 points (independent scrambles) against the half-space closed form:
    no bias (z-test per coefficient of the mean error), and the replicate variance estimate
    agrees with the observed squared error of the replicates' average (ratio of means within
    [0.6, 1.6]: the ratio's standard deviation here is about 0.07)."""
    prt, _ = plugin
    order, count = 3, 512
    it = integrator(mi, order)
    ref = half_space_reference(order)
    means = it.replicate_means(wall, *points_at_origin(count), np.full(count, 16), 99)
    assert means.shape == (count, prt.REPLICATES, order * order)
    err = means.mean(axis=1) - ref  # (count, n²)
    assert_unbiased(err)
    observed = np.mean(err**2)
    estimated = np.mean(prt.replicate_variance(means))
    assert 0.6 < observed / estimated < 1.6, f"observed {observed:.3e} vs estimated {estimated:.3e}"


def test_adaptive_projection_unbiased_half_space(mi, plugin, wall):
    """The adaptive estimate of 256 points against the closed form: no bias (z-test on the
    mean error per coefficient) and an RMS error no larger than that of the fixed 64-ray
    lattice (the fewest rays a point gets at the cap 256: the same lattice where every point
    gets the floor, as here)."""
    order, count = 3, 256
    it = integrator(mi, order, rays=256)
    est = it.adaptive_projection(wall, *points_at_origin(count))
    err = est.occluded - half_space_reference(order)
    assert_unbiased(err)
    fixed = integrator(mi, order, rays=64).occluded_projection(wall, *points_at_origin(count))
    rms, rms64 = np.sqrt(np.mean(err**2)), np.sqrt(np.mean((fixed - half_space_reference(3)) ** 2))
    assert rms <= rms64 * (1 + 1e-6), f"adaptive RMS {rms:.2e} vs 64 fixed rays {rms64:.2e}"
    assert est.rays_traced == int(est.rays.sum()) + 64 * count
    assert it.rays_traced == est.rays_traced


def test_fully_occluded_point_gets_the_unoccluded_transfer(mi, plugin):
    """Inside a closed sphere every ray is occluded: o = the analytic unoccluded transfer
    (clamped-cosine SH), to the lattice's quadrature error of Y alone at the >= 128 rays each
    point gets: at most twice the fixed 128-ray lattice's largest error, computed here (that
    error falls about as 1/N; the factor covers its spread over points)."""
    order, count = 4, 64
    scene = mi.load_dict({"type": "scene", "s": {"type": "sphere", "radius": 10.0}})
    rng = np.random.default_rng(3)
    normals = rng.normal(size=(count, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    args = (rng.normal(size=(count, 3)), normals, np.arange(count))
    est = integrator(mi, order, rays=512).adaptive_projection(scene, *args)
    exact = unoccluded_transfer(normals, order)
    fixed = integrator(mi, order, rays=128).occluded_projection(scene, *args)
    err, err128 = np.abs(est.occluded - exact).max(), np.abs(fixed - exact).max()
    assert est.rays.min() >= 128
    assert err <= 2 * err128, f"max error {err:.2e} vs the 128-ray lattice's {err128:.2e}"


def test_rays_follow_the_rule(plugin):
    prt, _ = plugin
    cap = 1024
    v = np.array([0.0, 1e-12, 1e-6, 1e-4, 1.0 / (4 * np.pi * 64) / 4, 1.0, 1e6])
    rays = prt.adaptive_rays(v, cap)
    assert rays[0] == rays[1] == cap // 4 and rays[-1] == rays[-2] == cap
    assert np.all(np.diff(rays) >= 0) and np.all(rays % 16 == 0)
    assert rays[4] in (cap // 2, cap // 2 + 16), "half the bound's deviation: half the cap"
    with pytest.raises(ValueError, match="rays >= 256"):
        prt.check_adaptive_rays(128)
    with pytest.raises(ValueError, match=r"not finite .* points \[1\]"):
        prt.adaptive_rays(np.array([0.0, np.nan]), cap)


def test_deterministic_and_independent_of_chunking(mi, plugin):
    """Same bits for the same seed, whatever the launch chunking and the order of the points;
    another seed gives other bits."""
    scene = mi.load_dict(
        {
            "type": "scene",
            "floor": {"type": "rectangle"},
            "ball": {"type": "sphere", "center": [0, 0, 0.8], "radius": 0.4},
        }
    )
    g = np.linspace(-0.9, 0.9, 12)
    xy = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    positions = np.c_[xy, np.zeros(len(xy))]
    normals = np.tile([0.0, 0.0, 1.0], (len(xy), 1))
    ids = np.arange(len(xy)) * 7 + 3
    whole = integrator(mi, 3, 512).adaptive_projection(scene, positions, normals, ids)
    small = integrator(mi, 3, 512, budget=1)  # 64 points per launch: three launches
    chunked = small.adaptive_projection(scene, positions, normals, ids)
    order = np.random.default_rng(0).permutation(len(xy))
    shuffled = integrator(mi, 3, 512).adaptive_projection(
        scene, positions[order], normals[order], ids[order]
    )
    np.testing.assert_array_equal(whole.occluded, chunked.occluded)
    np.testing.assert_array_equal(whole.rays, chunked.rays)
    np.testing.assert_array_equal(whole.occluded[order], shuffled.occluded)
    none = integrator(mi, 3, 512).adaptive_projection(scene, positions[:0], normals[:0], ids[:0])
    assert none.occluded.shape == (0, 9) and none.rays_traced == 0
    other = integrator(mi, 3, 512, seed=1).adaptive_projection(scene, positions, normals, ids)
    assert not np.array_equal(whole.occluded, other.occluded)
    assert whole.rays.min() < whole.rays.max(), "the counts adapt to the points"


# ---- the header option, end to end -------------------------------------------------------------
def test_header_option_parses():
    m = parse_shader_text("PrtReceiver0 Rays(512) AdaptiveRays(1)").receiver(0)
    assert m.adaptive_rays is True and "AdaptiveRays" in m.explicit
    assert parse_shader_text("PrtReceiver0").receiver(0).adaptive_rays is False
    assert "AdaptiveRays(1)" in m.header_text()
    with pytest.raises(HeaderError, match="out of range"):
        parse_shader_text("PrtReceiver0 AdaptiveRays(2)")
    with pytest.raises(HeaderError) as info:
        parse_shader_text("PrtBlocker0 AdaptiveRays(1)")
    assert info.value.field == "AdaptiveRays"


def ball_scene(header: str) -> sushi_prt.Scene:
    s = sushi_prt.Scene()
    s.add_object("floor", mesh=grid_plane(2.0, 8), shader=f"PrtReceiver0 SHOrder(3) {header}")
    s.add_object("ball", mesh=icosphere(2, 0.4, (0, 0.6, 0)), shader="PrtBlocker0")
    return s


def test_header_option_rejected_where_it_cannot_apply():
    with pytest.raises(InputError) as info:
        plan_simulation(ball_scene("Rays(128) AdaptiveRays(1)"), 0)
    assert info.value.field == "AdaptiveRays" and "Rays >= 256" in str(info.value)
    with pytest.raises(NotSupportedYetError, match="AdaptiveRays"):
        plan_simulation(ball_scene("Rays(256) Bounces(2) AdaptiveRays(1)"), 0)


def test_bake_with_adaptive_rays():
    """A bake with AdaptiveRays(1): other simulation key than without (no reuse between
    them), units flagged, between 64 + 64 and 64 + 256 rays per point, and a transfer whose
    RMS error against a fixed 4096-ray bake is below that of a fixed 64-ray bake (64: the
    fewest rays a point's estimate gets at the cap 256)."""
    adaptive = ball_scene("Rays(256) AdaptiveRays(1)")
    fixed = ball_scene("Rays(64)")
    assert simulation_key(adaptive, 0, 0) != simulation_key(fixed, 0, 0)
    (unit,) = plan_simulation(adaptive, 0).members[0].sets["vertex"].units
    assert unit.adaptive
    reference = sushi_prt.bake(ball_scene("Rays(4096)")).transfer("floor", 0)
    got = sushi_prt.bake(adaptive)
    want = sushi_prt.bake(fixed)
    err = np.sqrt(np.mean((got.transfer("floor", 0) - reference) ** 2))
    err_fixed = np.sqrt(np.mean((want.transfer("floor", 0) - reference) ** 2))
    assert np.all(np.isfinite(got.transfer("floor", 0)))
    assert err < err_fixed, f"adaptive RMS {err:.2e} vs fixed 64 rays {err_fixed:.2e}"
    rays = got.sets[("floor", 0)].meta["stats"]["rays_traced"]
    points = len(unit.point_ids)
    assert (64 + 64) * points <= rays <= (64 + 256) * points, (rays, points)
