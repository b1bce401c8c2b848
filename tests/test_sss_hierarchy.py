"""The hierarchical dipole scatter sum (sushi_prt.sss.hierarchy) against the exact all-pairs sum.

The reference is computed here, independently of both sums' traversal: every (exit point,
sample) pair weighted with :func:`sushi_prt.sss.dipole.area_kernel`, the kernel the bake uses.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import sphere_samples
from tolerances import SSS_HIERARCHY as TOL

from sushi_prt.base import materials
from sushi_prt.sss import dipole, hierarchy

SH_COEFFS = 9  # SHOrder(3)


def all_pairs(points, areas, irradiance, material, receivers=None) -> np.ndarray:
    """Σ_i area_kernel(|x_o − x_i|, A_i) E_i over every pair, ``(M, 3, K)``, in row blocks."""
    targets = points if receivers is None else receivers
    out = np.empty((len(targets), 3, irradiance.shape[2]))
    for start in range(0, len(targets), 256):
        rows = targets[start : start + 256]
        r = np.linalg.norm(rows[:, None, :] - points[None, :, :], axis=2)  # (m, N)
        kernel = dipole.area_kernel(material, r, areas[None, :])  # (m, N, 3)
        out[start : start + 256] = np.einsum("mnc,nck->mck", kernel, irradiance)
    return out


def relative_rms(got, want) -> float:
    """Relative RMS error over samples, channels and coefficients: ||got − want|| / ||want||."""
    return float(np.linalg.norm(got - want) / np.linalg.norm(want))


@pytest.fixture(scope="module")
def skin_sphere():
    """skin1 on a 50 mm sphere, 3,000 samples (spacing 3.2 mm), irradiance uniform in [0, 1]
    with 9 coefficients per channel, and its exact all-pairs sum."""
    m = materials.material("skin1")
    points, areas = sphere_samples(3000, 50.0)
    irradiance = np.random.default_rng(0).uniform(size=(len(points), 3, SH_COEFFS))
    return m, points, areas, irradiance, all_pairs(points, areas, irradiance, m)


def test_default_epsilon_meets_the_error_goal(skin_sphere):
    m, points, areas, irradiance, exact = skin_sphere
    got = hierarchy.hierarchical_scatter_sum(points, areas, irradiance, m)
    err = relative_rms(got, exact)
    print(
        f"skin1, 50 mm sphere, 3000 samples, ε {hierarchy.DEFAULT_EPSILON}: "
        f"relative RMS {err:.3e} (goal {TOL['relative_rms']:.1e})"
    )
    assert got.shape == exact.shape and got.dtype == np.float64
    assert err <= TOL["relative_rms"], err


def test_error_falls_as_epsilon_falls(skin_sphere):
    m, points, areas, irradiance, exact = skin_sphere
    errors = []
    for eps in (1.1, 0.8, 0.5, 0.3):
        got = hierarchy.hierarchical_scatter_sum(points, areas, irradiance, m, eps)
        errors.append(relative_rms(got, exact))
    print("ε 1.1, 0.8, 0.5, 0.3: relative RMS " + ", ".join(f"{e:.2e}" for e in errors))
    assert all(b < a for a, b in zip(errors[:-1], errors[1:], strict=True)), errors


def test_zero_epsilon_is_the_exact_sum(skin_sphere):
    m, points, areas, irradiance, exact = skin_sphere
    got = hierarchy.hierarchical_scatter_sum(points, areas, irradiance, m, 0.0, negligible=0.0)
    err = relative_rms(got, exact)
    print(f"ε = 0, nothing skipped: relative RMS {err:.3e}")
    assert err <= TOL["exact_float32"], err
    # The dipole module's own exact sum agrees as well (the same kernel, other blocking).
    mine = dipole.scatter_sum(points, areas, irradiance, m, exact=True)
    assert relative_rms(got, mine) <= TOL["exact_float32"]


def test_slab_energy_equals_the_exact_sum():
    """A uniform E = 1 on a 100 mm × 100 mm slab (1 mm spacing, > 25 diffusion lengths of
    skin1 red): the total re-emerging light of the hierarchy equals the exact sum's."""
    m = materials.material("skin1")
    g = np.arange(-50.0, 50.0, 2.0) + 1.0
    x, y = np.meshgrid(g, g, indexing="ij")
    points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    areas = np.full(len(points), 4.0)
    irradiance = np.ones((len(points), 3, 1))
    exact = all_pairs(points, areas, irradiance, m)
    got = hierarchy.hierarchical_scatter_sum(points, areas, irradiance, m)
    want_total = (exact[:, :, 0] * areas[:, None]).sum(axis=0)
    got_total = (got[:, :, 0] * areas[:, None]).sum(axis=0)
    rel = np.abs(got_total / want_total - 1.0)
    centre = np.argmin(np.linalg.norm(points, axis=1))
    print(
        f"slab energy per channel: hierarchy {got_total} vs exact {want_total} (rel {rel}); "
        f"centre {got[centre, :, 0]} vs R_d,total {m.diffuse_reflectance()}"
    )
    assert np.all(rel <= TOL["relative_rms"]), rel


def test_shapes_units_receivers_and_checks():
    m = materials.material("skin1")
    points, areas = sphere_samples(800, 10.0)
    irradiance = np.random.default_rng(2).normal(size=(800, 3, 4))
    out = hierarchy.hierarchical_scatter_sum(points, areas, irradiance, m)
    assert out.shape == (800, 3, 4)
    scaled = hierarchy.hierarchical_scatter_sum(
        points / 10.0, areas / 100.0, irradiance, m, mm_per_unit=10.0
    )
    # the same sums up to the float32 rounding of distances that differ in their last float64 bit
    np.testing.assert_allclose(scaled, out, rtol=1e-6, atol=1e-9 * np.abs(out).max())
    some = hierarchy.hierarchical_scatter_sum(points, areas, irradiance, m, receivers=points[:7])
    np.testing.assert_allclose(some, out[:7], rtol=1e-12, atol=1e-15)
    # Other exit points than the samples, against the all-pairs sum (irradiance of one sign, as
    # the stated bound assumes: white noise of both signs is the documented worst case).
    elsewhere = 1.01 * points[::50]
    positive = np.abs(irradiance)
    got = hierarchy.hierarchical_scatter_sum(points, areas, positive, m, receivers=elsewhere)
    err = relative_rms(got, all_pairs(points, areas, positive, m, elsewhere))
    assert err <= TOL["relative_rms"], err
    empty = hierarchy.hierarchical_scatter_sum(points[:0], areas[:0], irradiance[:0], m)
    assert empty.shape == (0, 3, 4)
    bad = [
        dict(irradiance=irradiance[:, :1]),
        dict(areas=areas[:-1]),
        dict(areas=-areas),
        dict(positions=np.where(points == points[0, 0], np.nan, points)),
        dict(irradiance=np.where(irradiance == irradiance[5, 1, 2], np.inf, irradiance)),
        dict(epsilon=-0.1),
        dict(epsilon=np.inf),
        dict(negligible=1.0),
        dict(leaf_size=0),
    ]
    base = dict(positions=points, areas=areas, irradiance=irradiance, material=m)
    for change in bad:
        with pytest.raises(ValueError):
            hierarchy.hierarchical_scatter_sum(**{**base, **change})


def test_one_sample_and_no_receivers():
    m = materials.material("skin1")
    point, area = np.zeros((1, 3)), np.array([2.0])
    irradiance = np.arange(6.0).reshape(1, 3, 2)
    got = hierarchy.hierarchical_scatter_sum(point, area, irradiance, m)
    want = dipole.area_kernel(m, 0.0, 2.0)[:, None] * irradiance[0]  # D(ρ) E at its own point
    np.testing.assert_allclose(got[0], want, rtol=TOL["exact_float32"])
    nowhere = np.zeros((0, 3))
    none = hierarchy.hierarchical_scatter_sum(point, area, irradiance, m, receivers=nowhere)
    assert none.shape == (0, 3, 2)


def test_the_node_expansion_is_third_order():
    """A cluster of 40 samples used whole (ε large) seen from 6.3 mm: halving its size divides
    the error of the second-order expansion by >= 8, while the monopole R_d(|x_o − x̄|) A
    (Jensen & Buhler's node value) only falls like size²: the f'' and f'/r terms are right."""
    m = materials.material("skin1")
    rng = np.random.default_rng(3)
    base = rng.uniform(-1.0, 1.0, size=(40, 3)) * [1.0, 1.0, 0.0]
    areas = np.full(40, 0.01)
    ones = np.ones((40, 3, 1))
    target = np.array([[6.0, 2.0, 0.0]])
    errors, monopole = [], []
    for size in (1.0, 0.5):
        points = base * size
        got = hierarchy.hierarchical_scatter_sum(
            points, areas, ones, m, 50.0, receivers=target, negligible=0.0
        )[0, :, 0]
        exact = all_pairs(points, areas, ones, m, target)[0, :, 0]
        mono = dipole.rd(m, np.linalg.norm(target[0] - points.mean(axis=0))) * areas.sum()
        errors.append(np.abs(got / exact - 1.0))
        monopole.append(np.abs(mono / exact - 1.0))
    ratio = errors[0] / errors[1]
    print(f"expansion error {errors} (ratio {ratio}), monopole {monopole}")
    assert np.all(ratio >= TOL["third_order_ratio"]), ratio
    assert np.all(errors[1] < 0.1 * monopole[1]), (errors[1], monopole[1])


def test_deterministic_across_threads_and_blocks(skin_sphere, monkeypatch):
    """Each exit point is summed by one lane in a fixed order: the same bytes with one Dr.Jit
    thread or several, and with other blocks of exit points per launch."""
    drjit = pytest.importorskip("drjit")
    m, points, areas, irradiance, _ = skin_sphere
    want = hierarchy.hierarchical_scatter_sum(points, areas, irradiance, m)
    threads = drjit.thread_count()
    try:
        drjit.set_thread_count(1)
        one = hierarchy.hierarchical_scatter_sum(points, areas, irradiance, m)
    finally:
        drjit.set_thread_count(threads)
    np.testing.assert_array_equal(one, want)
    monkeypatch.setattr(hierarchy, "_BLOCK_TARGETS", 700)
    calls = []
    blocks = hierarchy.hierarchical_scatter_sum(
        points, areas, irradiance, m, progress=lambda done, total: calls.append((done, total))
    )
    np.testing.assert_array_equal(blocks, want)
    assert calls == [(700, 3000), (1400, 3000), (2100, 3000), (2800, 3000), (3000, 3000)], calls


def test_many_coefficients_take_several_launches(skin_sphere):
    """K = 36 (SHOrder(6)) is summed in launches of at most 16 coefficients per channel: each
    coefficient as if alone."""
    m, points, areas, _, _ = skin_sphere
    values = np.random.default_rng(5).normal(size=(len(points), 3, 36))
    got = hierarchy.hierarchical_scatter_sum(points, areas, values, m)
    for j in (0, 17, 35):
        alone = hierarchy.hierarchical_scatter_sum(points, areas, values[:, :, j : j + 1], m)
        np.testing.assert_allclose(got[:, :, j], alone[:, :, 0], rtol=1e-13, atol=1e-15)
