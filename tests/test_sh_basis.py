"""Tests of :mod:`sushi_prt.sh.basis`: indexing, evaluation (numpy and Dr.Jit), rotation, zonal.

References are independent: ``scipy.special.sph_harm_y`` for the basis, Gauss–Legendre
quadrature for orthonormality and projections, ``scipy.integrate.quad`` for the Funk–Hecke
weights, least-squares re-projection for rotations. Tolerances: ``SH_BASIS`` in
``tests/tolerances.py``, with their origins.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, special
from scipy.spatial import transform as spatial_transform
from tolerances import SH_BASIS as TOL

from sushi_prt.sh import (
    SH_MAX_ORDER,
    check_order,
    clamped_cosine_projection,
    convolution_weights,
    degrees,
    eval_basis,
    eval_basis_drjit,
    eval_basis_generic,
    n_coeffs,
    rotation_matrix,
    sh_index,
    zonal_clamped_cosine,
    zonal_rotate,
)

# --------------------------------------------------------------------------------------------
# Helpers and fixtures
# --------------------------------------------------------------------------------------------


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _test_directions(n_random: int = 300, seed: int = 0) -> np.ndarray:
    """Random directions plus poles, equator points and near-zero components, float64 (N, 3)."""
    rng = np.random.default_rng(seed)
    random = _unit(rng.normal(size=(n_random, 3)))
    phis = np.linspace(0.0, 2.0 * np.pi, 12, endpoint=False)
    equator = np.stack([np.cos(phis), np.sin(phis), np.zeros_like(phis)], axis=-1)
    special_dirs = np.array(
        [
            [0.0, 0.0, 1.0],
            [0.0, 0.0, -1.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [-1.0, 0.0, 0.0],
            [0.0, -1.0, 0.0],
            [1e-40, 0.0, 1.0],
            [0.0, -1e-40, -1.0],
            [1e-20, 1e-20, 1.0],
            [1e-7, -3e-8, -1.0],
            [1.0, 1e-40, 0.0],
        ]
    )
    return np.concatenate([random, equator, _unit(special_dirs)], axis=0)


def _real_sh_scipy(directions: np.ndarray, order: int) -> np.ndarray:
    """Real SH with the Condon–Shortley phase from scipy's complex ``Y_l^m`` (N, order**2)."""
    theta = np.arctan2(np.hypot(directions[:, 0], directions[:, 1]), directions[:, 2])
    phi = np.arctan2(directions[:, 1], directions[:, 0])
    out = np.empty((directions.shape[0], n_coeffs(order)))
    for l in range(order):  # noqa: E741
        for m in range(-l, l + 1):
            y = special.sph_harm_y(l, abs(m), theta, phi)
            if m == 0:
                out[:, sh_index(l, m)] = y.real
            elif m > 0:
                out[:, sh_index(l, m)] = math.sqrt(2.0) * y.real
            else:
                out[:, sh_index(l, m)] = math.sqrt(2.0) * y.imag
    return out


def _sphere_quadrature(n_theta: int, n_phi: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Legendre in z times uniform phi: points (n_theta*n_phi, 3), weights summing to 4 pi."""
    z, w = np.polynomial.legendre.leggauss(n_theta)
    phi = (np.arange(n_phi) + 0.5) * (2.0 * np.pi / n_phi)
    zz, pp = np.meshgrid(z, phi, indexing="ij")
    rho = np.sqrt(1.0 - zz**2)
    points = np.stack([rho * np.cos(pp), rho * np.sin(pp), zz], axis=-1).reshape(-1, 3)
    weights = np.repeat(w[:, None] * (2.0 * np.pi / n_phi), n_phi, axis=1).ravel()
    return points, weights


def _euler_grid() -> list[np.ndarray]:
    """z-y-z Euler rotations including the identity, gimbal-lock (beta = 0, pi) and generic ones."""
    rotations = []
    for alpha in (0.0, 1.1, -2.5):
        for beta in (0.0, 0.8, np.pi / 2, np.pi):
            for gamma in (0.3, 2.9):
                euler = spatial_transform.Rotation.from_euler("zyz", [alpha, beta, gamma])
                rotations.append(euler.as_matrix())
    return rotations


@pytest.fixture(scope="module")
def directions() -> np.ndarray:
    return _test_directions()


@pytest.fixture(scope="module")
def scipy_reference(directions: np.ndarray) -> np.ndarray:
    return _real_sh_scipy(directions, SH_MAX_ORDER)


@pytest.fixture(scope="module")
def drjit_llvm():
    """``(dr, Float, UInt32, Array3f)`` of Dr.Jit's llvm AD backend (which must exist)."""
    from sushi_prt.base.backend import configure_llvm

    configure_llvm()
    import drjit as dr

    assert dr.has_backend(dr.JitBackend.LLVM), "Dr.Jit's llvm backend must be available"
    from drjit.llvm.ad import Array3f, Float, UInt32

    return dr, Float, UInt32, Array3f


# --------------------------------------------------------------------------------------------
# Indexing and argument checks
# --------------------------------------------------------------------------------------------


def test_sh_index_is_consecutive_by_band() -> None:
    flat = [sh_index(l, m) for l in range(SH_MAX_ORDER) for m in range(-l, l + 1)]  # noqa: E741
    assert flat == list(range(n_coeffs(SH_MAX_ORDER))), "l*l + l + m must enumerate 0..899"
    assert (sh_index(1, -1), sh_index(1, 0), sh_index(1, 1), sh_index(2, -2)) == (1, 2, 3, 4)


@pytest.mark.parametrize(("l", "m"), [(-1, 0), (1, 2), (2, -3)])
def test_sh_index_rejects_impossible_pairs(l: int, m: int) -> None:  # noqa: E741
    with pytest.raises(ValueError, match=f"l={l}, m={m}"):
        sh_index(l, m)


@pytest.mark.parametrize("order", [1, 2, 9, 30])
def test_degrees_and_counts(order: int) -> None:
    ls = degrees(order)
    assert ls.shape == (order**2,) and n_coeffs(order) == order**2
    expected = np.array([math.isqrt(i) for i in range(order**2)])
    np.testing.assert_array_equal(ls, expected)


@pytest.mark.parametrize("bad", [0, 31, -2, 2.0, True, "3", None])
def test_check_order_rejects(bad: object) -> None:
    with pytest.raises(ValueError, match=repr(bad).replace(".", r"\.")):
        check_order(bad)
    with pytest.raises(ValueError):
        eval_basis(np.array([0.0, 0.0, 1.0]), bad)  # type: ignore[arg-type]


def test_check_order_accepts_numpy_integers() -> None:
    assert check_order(np.int64(7)) == 7 and type(check_order(np.int32(3))) is int


# --------------------------------------------------------------------------------------------
# Evaluation in numpy
# --------------------------------------------------------------------------------------------


def test_eval_basis_matches_scipy_every_order(
    directions: np.ndarray, scipy_reference: np.ndarray
) -> None:
    for order in range(1, SH_MAX_ORDER + 1):
        got = eval_basis(directions, order)
        assert got.shape == (directions.shape[0], order**2) and got.dtype == np.float64
        err = float(np.max(np.abs(got - scipy_reference[:, : order**2])))
        assert err <= TOL["scipy_float64"], (
            f"order {order}: max |eval_basis - scipy| = {err:.3g} > {TOL['scipy_float64']:g}"
        )


def test_band1_sign_pattern_is_d3dx() -> None:
    c1 = math.sqrt(3.0 / (4.0 * math.pi))  # 0.4886
    d = _unit(np.array([0.3, -0.5, 0.8]))
    y = eval_basis(d, 2)
    expected = np.array([0.5 / math.sqrt(math.pi), -c1 * d[1], c1 * d[2], -c1 * d[0]])
    np.testing.assert_allclose(y, expected, rtol=TOL["closed_form"], atol=0.0)


def test_eval_basis_shapes_and_dtypes() -> None:
    d = _test_directions(n_random=8)[:18]
    batch = eval_basis(d.reshape(2, -1, 3), 4)
    assert batch.shape == (2, d.shape[0] // 2, 16)
    np.testing.assert_array_equal(batch.reshape(-1, 16), eval_basis(d, 4))
    single = eval_basis(d[0], 5)
    assert single.shape == (25,)
    np.testing.assert_array_equal(single, eval_basis(d[:1], 5)[0])
    assert eval_basis(d.astype(np.float32), 3).dtype == np.float32
    assert eval_basis(np.array([0, 0, 1]), 3).dtype == np.float64
    for bad_shape in [(3, 2), (4,), ()]:
        with pytest.raises(ValueError, match="shape"):
            eval_basis(np.zeros(bad_shape), 3)


def test_eval_basis_non_finite_input_stays_local() -> None:
    d = np.array([[0.0, 0.0, 1.0], [np.nan, np.nan, np.nan], [np.nan, 0.0, 0.0]])
    y = eval_basis(d, 4)
    assert np.all(np.isfinite(y[0])), "a finite direction must give finite values"
    assert np.all(np.isnan(y[1])), "a NaN direction must give NaN everywhere, not a number"
    x_dependent = [sh_index(l, m) for l in range(1, 4) for m in range(1, l + 1)]  # noqa: E741
    assert np.all(np.isnan(y[2, x_dependent])), "a NaN x must reach every term that uses x"


def test_float32_error_at_order_30(directions: np.ndarray) -> None:
    d32 = directions.astype(np.float32)
    y32 = eval_basis(d32, SH_MAX_ORDER)
    assert y32.dtype == np.float32
    assert np.all(np.isfinite(y32)), "float32 basis must be finite at poles and tiny components"
    y64 = eval_basis(d32.astype(np.float64), SH_MAX_ORDER)  # same inputs, float64 arithmetic
    err_by_band = np.array(
        [
            np.max(np.abs(y32 - y64)[:, sh_index(l, -l) : sh_index(l, l) + 1])
            for l in range(SH_MAX_ORDER)  # noqa: E741
        ]
    )
    worst = float(err_by_band.max())
    assert worst <= TOL["float32_order30"], (
        f"float32 vs float64 max abs error {worst:.3g} (band 29: {err_by_band[-1]:.3g}) "
        f"> {TOL['float32_order30']:g}"
    )


# --------------------------------------------------------------------------------------------
# Evaluation in Dr.Jit
# --------------------------------------------------------------------------------------------


def _to_numpy(values: list) -> np.ndarray:
    return np.stack([np.asarray(v, dtype=np.float64) for v in values], axis=-1)


@pytest.mark.parametrize("order", [1, 3, 10, 11, 20])
def test_drjit_matches_numpy(drjit_llvm, order: int) -> None:
    dr, Float, _, Array3f = drjit_llvm
    d = _test_directions(n_random=100)
    v = Array3f(d[:, 0], d[:, 1], d[:, 2])
    expected = eval_basis(np.asarray(v, dtype=np.float64).T, order)  # the float32 inputs
    for name, got in [
        ("eval_basis_drjit", eval_basis_drjit(v, order)),
        ("eval_basis_generic", eval_basis_generic(v.x, v.y, v.z, order)),
    ]:
        assert len(got) == order**2
        assert all(type(y) is Float and dr.width(y) == d.shape[0] for y in got), (
            f"{name}: every entry must be a Float of width {d.shape[0]}"
        )
        err = float(np.max(np.abs(_to_numpy(got) - expected)))
        assert err <= TOL["drjit_float32"], (
            f"{name} order {order}: max |drjit - numpy| = {err:.3g} > {TOL['drjit_float32']:g}"
        )


def test_generic_matches_drjit_sh_eval(drjit_llvm) -> None:
    dr, _, _, Array3f = drjit_llvm
    d = _test_directions(n_random=100)
    v = Array3f(d[:, 0], d[:, 1], d[:, 2])
    for order in range(1, 11):
        reference = [y + dr.zeros(type(v.x), d.shape[0]) for y in dr.sh_eval(v, order - 1)]
        err = float(
            np.max(
                np.abs(_to_numpy(eval_basis_generic(v.x, v.y, v.z, order)) - _to_numpy(reference))
            )
        )
        assert err <= TOL["drjit_vs_sh_eval"], (
            f"order {order}: max |generic - dr.sh_eval| = {err:.3g} > {TOL['drjit_vs_sh_eval']:g}"
        )


@pytest.mark.parametrize("mode", ["symbolic", "evaluated"])
@pytest.mark.parametrize("order", [3, 11])
def test_drjit_inside_loop(drjit_llvm, mode: str, order: int) -> None:
    dr, Float, UInt32, Array3f = drjit_llvm
    d = _test_directions(n_random=50)
    n, steps, shift = d.shape[0], 3, 0.25
    base = Array3f(d[:, 0], d[:, 1], d[:, 2])

    def cond(i, acc):
        return i < steps

    def body(i, acc):
        direction = dr.normalize(Array3f(base.x + Float(i) * shift, base.y, base.z))
        basis = eval_basis_drjit(direction, order)
        return i + 1, [acc[k] + basis[k] for k in range(len(acc))]

    state = (dr.zeros(UInt32, n), [dr.zeros(Float, n) for _ in range(order**2)])
    _, acc = dr.while_loop(state=state, cond=cond, body=body, mode=mode)
    dr.eval(acc)
    d32 = np.asarray(base, dtype=np.float64).T
    expected = sum(eval_basis(_unit(d32 + [k * shift, 0.0, 0.0]), order) for k in range(steps))
    err = float(np.max(np.abs(_to_numpy(acc) - expected)))
    assert err <= steps * TOL["drjit_float32"], (
        f"{mode} loop, order {order}: max error {err:.3g} > {steps * TOL['drjit_float32']:g}"
    )


# --------------------------------------------------------------------------------------------
# Orthonormality
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("order", [8, 30])
def test_orthonormal_by_exact_quadrature(order: int) -> None:
    # Y_i Y_j has degree <= 2(order-1): Gauss-Legendre with `order` nodes in z and
    # 2*order uniform nodes in phi integrate it exactly.
    points, weights = _sphere_quadrature(order, 2 * order)
    y = eval_basis(points, order)
    gram = (y * weights[:, None]).T @ y
    err = float(np.max(np.abs(gram - np.eye(order**2))))
    assert err <= TOL["orthonormal"], (
        f"order {order}: max |Gram - I| = {err:.3g} > {TOL['orthonormal']:g}"
    )


# --------------------------------------------------------------------------------------------
# Rotation
# --------------------------------------------------------------------------------------------


def test_rotation_contract_every_order() -> None:
    rng = np.random.default_rng(5)
    d = _test_directions(n_random=40, seed=1)
    for order in range(1, SH_MAX_ORDER + 1):
        c = _unit(rng.normal(size=order**2))
        f_at_d = eval_basis(d, order) @ c
        for rotation in _euler_grid():
            m = rotation_matrix(rotation, order)
            assert m.shape == (order**2, order**2) and m.dtype == np.float64
            g_at_rd = eval_basis(d @ rotation.T, order) @ (m @ c)
            err = float(np.max(np.abs(g_at_rd - f_at_d)))
            assert err <= TOL["rotation_contract"], (
                f"order {order}: max |Y(R d).(M c) - Y(d).c| = {err:.3g} "
                f"> {TOL['rotation_contract']:g} for R =\n{rotation}"
            )


def test_rotation_band1_closed_form() -> None:
    # Y_1 = k (-y, z, -x) = k T d, so Y_1(R d) = (T R T^-1) Y_1(d).
    rotation = spatial_transform.Rotation.from_euler("xyz", [0.4, -1.2, 2.0]).as_matrix()
    t = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])
    m = rotation_matrix(rotation, 2)
    np.testing.assert_allclose(m[1:, 1:], t @ rotation @ t.T, rtol=0.0, atol=TOL["closed_form"])
    assert m[0, 0] == 1.0 and not np.any(m[0, 1:]) and not np.any(m[1:, 0])


def test_rotation_orthogonal_block_diagonal_and_nested() -> None:
    rotation = spatial_transform.Rotation.random(random_state=11).as_matrix()
    m = rotation_matrix(rotation, SH_MAX_ORDER)
    err = float(np.max(np.abs(m @ m.T - np.eye(SH_MAX_ORDER**2))))
    assert err <= TOL["rotation_orthogonal"], (
        f"order 30: max |M M^T - I| = {err:.3g} > {TOL['rotation_orthogonal']:g}"
    )
    ls = degrees(SH_MAX_ORDER)
    assert not np.any(m[ls[:, None] != ls[None, :]]), "M must be block diagonal by band"
    for order in (1, 2, 7, 16):
        np.testing.assert_array_equal(rotation_matrix(rotation, order), m[: order**2, : order**2])
    np.testing.assert_array_equal(rotation_matrix(np.eye(3), 6), np.eye(36))


def test_rotation_composition() -> None:
    for seed in range(3):
        r1, r2 = spatial_transform.Rotation.random(2, random_state=seed).as_matrix()
        lhs = rotation_matrix(r1 @ r2, SH_MAX_ORDER)
        rhs = rotation_matrix(r1, SH_MAX_ORDER) @ rotation_matrix(r2, SH_MAX_ORDER)
        err = float(np.max(np.abs(lhs - rhs)))
        assert err <= TOL["rotation_compose"], (
            f"seed {seed}: max |M(R1 R2) - M(R1) M(R2)| = {err:.3g} > {TOL['rotation_compose']:g}"
        )
        inverse = rotation_matrix(r1.T, SH_MAX_ORDER)
        err = float(np.max(np.abs(inverse - rotation_matrix(r1, SH_MAX_ORDER).T)))
        assert err <= TOL["rotation_compose"], f"M(R^T) vs M(R)^T: {err:.3g}"


@pytest.mark.parametrize("order", [2, 5, 12])
def test_rotation_matches_reprojection(order: int) -> None:
    rng = np.random.default_rng(order)
    rotation = spatial_transform.Rotation.random(random_state=order).as_matrix()
    c = rng.normal(size=order**2)
    samples = _unit(rng.normal(size=(4 * order**2, 3)))
    rotated_values = eval_basis(samples @ rotation, order) @ c  # f(R^-1 s), R^-1 = R^T
    fitted, *_ = np.linalg.lstsq(eval_basis(samples, order), rotated_values, rcond=None)
    err = float(np.max(np.abs(fitted - rotation_matrix(rotation, order) @ c)))
    assert err <= TOL["rotation_reprojection"], (
        f"order {order}: max |fit(f o R^-1) - M c| = {err:.3g} > {TOL['rotation_reprojection']:g}"
    )


@pytest.mark.parametrize(
    "bad",
    [
        np.diag([1.0, 1.0, -1.0]),  # reflection
        1.01 * np.eye(3),  # scaled
        np.eye(3) + TOL["not_a_rotation_bad"] * np.ones((3, 3)),  # not orthogonal
        np.full((3, 3), np.nan),
        np.eye(2),
        np.eye(3)[:, :2],
    ],
)
def test_rotation_rejects_non_rotations(bad: np.ndarray) -> None:
    with pytest.raises(ValueError, match="rotation"):
        rotation_matrix(bad, 4)


def test_rotation_accepts_rounding_noise() -> None:
    noisy = np.eye(3) + TOL["not_a_rotation_ok"] * np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 0]])
    m = rotation_matrix(noisy, 3)
    assert np.all(np.isfinite(m))


# --------------------------------------------------------------------------------------------
# Zonal harmonics and the clamped cosine
# --------------------------------------------------------------------------------------------


def test_clamped_cosine_closed_forms() -> None:
    pi = math.pi
    weights = convolution_weights(5)
    np.testing.assert_allclose(
        weights, [pi, 2 * pi / 3, pi / 4, 0.0, -pi / 24], rtol=TOL["closed_form"], atol=0.0
    )
    zonal = zonal_clamped_cosine(5)
    expected = [
        math.sqrt(pi) / 2,
        math.sqrt(pi / 3),
        math.sqrt(5 * pi) / 8,
        0.0,
        -math.sqrt(pi) / 16,
    ]
    np.testing.assert_allclose(zonal, expected, rtol=TOL["closed_form"], atol=0.0)
    all_weights = convolution_weights(SH_MAX_ORDER)
    assert all_weights.shape == (SH_MAX_ORDER,) and zonal_clamped_cosine(1).shape == (1,)
    assert not np.any(all_weights[3::2]), "odd l >= 3 must be exactly zero"


def test_convolution_weights_match_funk_hecke_integral() -> None:
    weights = convolution_weights(SH_MAX_ORDER)
    for l in range(SH_MAX_ORDER):  # noqa: E741
        integral, _ = integrate.quad(
            lambda t, ell=l: t * special.eval_legendre(ell, t), 0.0, 1.0, limit=200, epsabs=1e-14
        )
        expected = 2.0 * math.pi * integral
        assert abs(weights[l] - expected) <= TOL["funk_hecke_quad"], (
            f"l={l}: A_l = {weights[l]:.15g}, 2 pi int t P_l = {expected:.15g}"
        )


def test_cosine_series_reconstructs_the_lobe() -> None:
    # At s = n the lobe is 1 and at s = -n it is 0: sum_l A_l (2l+1)/(4 pi) P_l(+-1).
    ls = np.arange(SH_MAX_ORDER)
    terms = convolution_weights(SH_MAX_ORDER) * (2 * ls + 1) / (4 * math.pi)
    at_pole, at_antipode = float(terms.sum()), float((terms * (-1.0) ** ls).sum())
    assert abs(at_pole - 1.0) <= TOL["cosine_series_at_pole"], f"at n: {at_pole:.6g} vs 1"
    assert abs(at_antipode) <= TOL["cosine_series_at_pole"], f"at -n: {at_antipode:.6g} vs 0"


def test_clamped_cosine_projection_matches_quadrature() -> None:
    order = 6
    rng = np.random.default_rng(3)
    normals = np.concatenate([_unit(rng.normal(size=(5, 3))), [[0.0, 0.0, 1.0]]], axis=0)
    points, weights = _sphere_quadrature(200, 400)
    lobes = np.maximum(normals @ points.T, 0.0)
    numeric = (lobes * weights) @ eval_basis(points, order)
    analytic = clamped_cosine_projection(normals, order)
    assert analytic.shape == (normals.shape[0], order**2)
    err = float(np.max(np.abs(numeric - analytic)))
    assert err <= TOL["cosine_projection"], (
        f"max |quadrature - A_l Y_lm(n)| = {err:.3g} > {TOL['cosine_projection']:g}"
    )
    # Unoccluded irradiance of a constant unit sky is pi: coefficient 0 times sqrt(4 pi).
    np.testing.assert_allclose(analytic[:, 0] * math.sqrt(4 * math.pi), math.pi, rtol=1e-14)
    assert clamped_cosine_projection(normals[0], order).shape == (order**2,)
    assert clamped_cosine_projection(normals.astype(np.float32), order).dtype == np.float32


def test_zonal_rotate_agrees_with_projection_and_rotation() -> None:
    order = 9
    zonal = zonal_clamped_cosine(order)
    rng = np.random.default_rng(8)
    for direction in _unit(rng.normal(size=(4, 3))):
        rotated = zonal_rotate(zonal, direction)
        assert rotated.shape == (order**2,)
        np.testing.assert_allclose(
            rotated, clamped_cosine_projection(direction, order), rtol=0.0, atol=1e-14
        )
        # The same lobe by rotating the +z zonal coefficients with a rotation taking z to d.
        about_z = np.zeros(order**2)
        about_z[[sh_index(ell, 0) for ell in range(order)]] = zonal
        to_direction, _ = spatial_transform.Rotation.align_vectors([direction], [[0.0, 0.0, 1.0]])
        via_matrix = rotation_matrix(to_direction.as_matrix(), order) @ about_z
        err = float(np.max(np.abs(via_matrix - rotated)))
        assert err <= TOL["rotation_contract"], f"zonal_rotate vs rotation_matrix: {err:.3g}"
    with pytest.raises(ValueError, match="shape"):
        zonal_rotate(np.zeros((2, 2)), [0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="shape"):
        zonal_rotate(zonal, [0.0, 1.0])
