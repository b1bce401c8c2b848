"""Fitting dipole coefficients: the Dr.Jit kernel against numpy, the parameterisation, the
gradient against finite differences, and recovery of known coefficients from synthetic images."""

from __future__ import annotations

import time

import numpy as np
import pytest
from tolerances import FIT as TOL

from sushi_prt.base.backend import array_namespace
from sushi_prt.base.materials import MATERIALS, DipoleMaterial
from sushi_prt.fitting import model as fit
from sushi_prt.sss import dipole

dr = pytest.importorskip("drjit")
Float64 = array_namespace().Float64  # the variant's Dr.Jit types, as sushi_prt.fitting uses

DR_TEST_MATERIALS = ["skin1", "marble", "ketchup", "cream", "spectralon"]
FITTABLE = sorted(name for name in MATERIALS if np.all(MATERIALS[name].sigma_a > 0))


def sphere_samples(n: int, radius: float):
    """Fibonacci points on a sphere: positions (n, 3) mm, unit normals (n, 3), equal areas (n,)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    s = np.sqrt(1.0 - z * z)
    normals = np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)
    return radius * normals, normals, np.full(n, 4.0 * np.pi * radius**2 / n)


def lit_sphere(n: int, radius: float, cutoff: float):
    """A sphere under a directional light (a shadow terminator), pairs within ``cutoff``:
    (pair arrays, irradiance (n, 3)). Exit points are the samples."""
    positions, normals, areas = sphere_samples(n, radius)
    light = np.array([1.0, 0.5, 0.3]) / np.linalg.norm([1.0, 0.5, 0.3])
    irradiance = np.maximum(normals @ light, 0.0)[:, None] * np.array([1.0, 0.9, 0.8])
    return fit.build_pairs(positions, areas, positions, cutoff), irradiance, positions, areas


def sphere_problem(material: DipoleMaterial, n: int, radius: float, cutoff: float):
    """The per-exit problem whose target is the numpy render of ``material``."""
    pairs, irradiance, _, _ = lit_sphere(n, radius, cutoff)
    blank = fit.FitProblem.per_exit(*pairs, irradiance, np.ones((n, 3)))
    target = fit.render(blank, material)[0]
    return fit.FitProblem.per_exit(*pairs, irradiance, target)


def mixed_start(material: DipoleMaterial) -> DipoleMaterial:
    """A clearly different start: coefficients ×2 and ×0.5, mixed over channels."""
    return DipoleMaterial(
        material.sigma_s_prime * np.array([2.0, 0.5, 2.0]),
        material.sigma_a * np.array([0.5, 2.0, 2.0]),
        material.eta,
    )


def relative(a, b) -> np.ndarray:
    return np.abs(np.asarray(a) - np.asarray(b)) / np.abs(np.asarray(b))


# --- the kernel ------------------------------------------------------------------------------


def kernel_dr(material: DipoleMaterial, r: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """:func:`fit.area_kernel_dr` for all channels, (len(r), 3)."""
    return np.stack(
        [
            fit.area_kernel_dr(
                Float64(material.sigma_s_prime[c]),
                Float64(material.sigma_a[c]),
                material.eta,
                Float64(r),
                Float64(rho),
            ).numpy()
            for c in range(3)
        ],
        axis=1,
    )


def kernel_distances(rho: float) -> np.ndarray:
    """r from 0 to many ρ: the branch point, a dense linear range and a log range."""
    special = [0.0, rho, rho * (1 - 1e-9), rho * (1 + 1e-9), 2 * rho]
    return np.concatenate([special, np.linspace(0, 40 * rho, 400), np.geomspace(1e-4, 100, 200)])


@pytest.mark.parametrize("name", DR_TEST_MATERIALS)
def test_kernel_matches_numpy(name):
    m = MATERIALS[name]
    worst_rel, worst_terms = 0.0, 0.0
    for rho in [1e-3, 0.01, 0.05, 0.3, 2.0, 20.0]:
        r = kernel_distances(rho)
        areas = np.full_like(r, np.pi * rho * rho)
        ref = dipole.area_kernel(m, r, areas)
        got = kernel_dr(m, r, np.sqrt(areas / np.pi))
        assert np.all(np.isfinite(got))
        # The size of the terms that cancel: the same formula with the tails added.
        far = (r > rho)[:, None]
        inner = np.where(r > rho, r - rho, 0.0)
        outer = r + rho
        tails = dipole.tail_reflectance(m, inner) + dipole.tail_reflectance(m, outer)
        with np.errstate(divide="ignore", invalid="ignore"):
            terms = np.where(
                far, rho * tails / (4 * r[:, None]), rho**2 * tails / (outer**2)[:, None]
            )
        live = terms > 1e-300  # far tails underflow to 0 in both
        terms_error = np.max(np.abs(got - ref)[live] / terms[live])
        assert terms_error <= TOL["kernel_terms"], (name, rho, terms_error)
        worst_terms = max(worst_terms, terms_error)
        if rho >= 0.3:
            live = ref > 1e-300
            rel = np.max(relative(got[live], ref[live]))
            assert rel <= TOL["kernel"], f"{name} ρ={rho}: Dr.Jit vs numpy {rel:.3g}"
            worst_rel = max(worst_rel, rel)
    print(
        f"{name}: kernel relative {worst_rel:.2g}, relative to cancelling terms {worst_terms:.2g}"
    )


def test_kernel_no_area_and_gradients_finite():
    """r = ρ = 0 weighs nothing; zero-area samples and coincident points have finite
    gradients (the unused branch of dr.select divides by a safe denominator)."""
    m = MATERIALS["skin1"]
    r = np.array([0.0, 0.0, 0.3, 0.2, 0.5, 5.0])
    rho = np.array([0.0, 0.2, 0.0, 0.2, 0.1, 0.1])
    sigma_s_prime, sigma_a = Float64(m.sigma_s_prime[0]), Float64(m.sigma_a[0])
    dr.enable_grad(sigma_s_prime, sigma_a)
    k = fit.area_kernel_dr(sigma_s_prime, sigma_a, m.eta, Float64(r), Float64(rho))
    assert k.numpy()[0] == 0.0 and k.numpy()[2] == 0.0
    dr.backward(dr.sum(k))
    grads = np.array([dr.grad(sigma_s_prime)[0], dr.grad(sigma_a)[0]])
    assert np.all(np.isfinite(grads)), grads


@pytest.mark.parametrize("name", ["skin1", "marble"])
def test_kernel_derivative_matches_finite_differences(name):
    """d/dσs' and d/dσa of Σ_r K(r, ρ) by Dr.Jit's AD vs central differences of numpy's."""
    m = MATERIALS[name]
    rho = 0.4
    r = kernel_distances(rho)
    areas = np.full_like(r, np.pi * rho * rho)
    for c in range(3):
        sigma_s_prime, sigma_a = Float64(m.sigma_s_prime[c]), Float64(m.sigma_a[c])
        dr.enable_grad(sigma_s_prime, sigma_a)
        k = fit.area_kernel_dr(
            sigma_s_prime, sigma_a, m.eta, Float64(r), Float64(np.sqrt(areas / np.pi))
        )
        dr.backward(dr.sum(k))
        for which, got in (("s", dr.grad(sigma_s_prime)[0]), ("a", dr.grad(sigma_a)[0])):
            h = 1e-6 * (m.sigma_s_prime[c] if which == "s" else m.sigma_a[c])

            def total(delta, c=c, which=which):
                ss, sa = m.sigma_s_prime.copy(), m.sigma_a.copy()
                (ss if which == "s" else sa)[c] += delta
                return dipole.area_kernel(DipoleMaterial(ss, sa, m.eta), r, areas)[:, c].sum()

            fd = (total(h) - total(-h)) / (2 * h)
            err = abs(got - fd) / abs(fd)
            assert err <= TOL["kernel_grad"], f"{name} ch {c} dσ{which}: AD {got} FD {fd}"


# --- problem and forward models --------------------------------------------------------------


def test_pairs_and_render_match_scatter_sum():
    """build_pairs + render (identity pixels) is dipole.scatter_sum with the same cut-off."""
    m = MATERIALS["skin1"]
    pairs, irradiance, positions, areas = lit_sphere(600, 5.0, 4.0)
    problem = fit.FitProblem.per_exit(*pairs, irradiance, np.ones((600, 3)))
    got = fit.render(problem, m)[0]
    ref = dipole.scatter_sum(positions, areas, irradiance[:, :, None], m, cutoff=4.0)[:, :, 0]
    err = np.max(np.abs(got - ref)) / np.max(ref)
    assert err <= TOL["scatter_sum"], f"render vs scatter_sum {err:.3g}"
    assert np.all(pairs[0][np.flatnonzero(pairs[2] == 0)] == pairs[1][pairs[2] == 0])
    assert np.count_nonzero(pairs[2] == 0) == 600  # every exit sees its own sample at r = 0


def pixel_problem(material: DipoleMaterial, rng) -> fit.FitProblem:
    """A small problem with a general pixel map: several weighted exits per pixel."""
    pairs, irradiance, _, _ = lit_sphere(400, 4.0, 3.0)
    height, width = 5, 7
    entries = 3 * height * width
    return fit.FitProblem(
        *pairs,
        irradiance,
        pixel_index=rng.integers(0, height * width, entries),
        pixel_exit=rng.integers(0, 400, entries),
        pixel_weight=rng.uniform(0.2, 1.0, entries),
        exit_factor=rng.uniform(0.5, 1.0, height * width),
        target=np.ones((height, width, 3)),
        mask=np.ones((height, width), dtype=bool),
    )


@pytest.mark.parametrize("name", ["skin1", "marble", "ketchup"])
def test_render_dr_matches_render(name):
    problem = pixel_problem(MATERIALS[name], np.random.default_rng(3))
    ref = fit.render(problem, MATERIALS[name])
    got = fit.render_dr(problem, MATERIALS[name])
    assert got.shape == ref.shape == (5, 7, 3)
    err = np.max(np.abs(got - ref)) / np.max(ref)
    assert err <= TOL["render"], f"render_dr vs render {err:.3g}"


# --- parameterisation ------------------------------------------------------------------------


@pytest.mark.parametrize("name", FITTABLE)
def test_params_round_trip(name):
    m = MATERIALS[name]
    u, v = fit.to_params(m)
    assert u.shape == v.shape == (3,) and np.all(u < 0)
    back = fit.from_params(u, v, m.eta)
    for field in ("sigma_s_prime", "sigma_a"):
        err = np.max(relative(getattr(back, field), getattr(m, field)))
        assert err <= TOL["round_trip"], (
            f"{name}.{field}: {getattr(back, field)} vs {getattr(m, field)}"
        )
    np.testing.assert_allclose(1.0 / back.sigma_tr, np.exp(v), rtol=TOL["round_trip"])
    np.testing.assert_allclose(1.0 - back.alpha_prime, np.exp(u), rtol=1e-10)
    for c in range(3):
        ss, sa = fit.from_params_dr(Float64(u[c]), Float64(v[c]))
        assert relative(ss.numpy()[0], m.sigma_s_prime[c]) <= TOL["params_dr"] * 10
        assert relative(sa.numpy()[0], m.sigma_a[c]) <= TOL["params_dr"] * 10


def test_params_refuse_no_absorption():
    with pytest.raises(ValueError, match="sigma_a must be > 0"):
        fit.to_params(MATERIALS["spectralon"])
    with pytest.raises(ValueError, match="u = log"):
        fit.from_params([0.0, -1.0, -1.0], [0.0, 0.0, 0.0], 1.3)
    with pytest.raises(ValueError, match="shape"):
        fit.from_params([-1.0, -1.0], [0.0, 0.0], 1.3)
    with pytest.raises(ValueError, match="finite"):
        fit.from_params([-1.0, np.nan, -1.0], [0.0, 0.0, 0.0], 1.3)


def test_total_reflectance_depends_on_u_only():
    """The rationale of the parameterisation: at fixed u, v changes the blur, not R_d,total."""
    u, v = fit.to_params(MATERIALS["skin1"])
    totals = [fit.from_params(u, v + dv, 1.3).diffuse_reflectance() for dv in (-1.0, 0.0, 2.0)]
    np.testing.assert_allclose(totals[0], totals[1], rtol=1e-12)
    np.testing.assert_allclose(totals[2], totals[1], rtol=1e-12)


# --- loss and gradient -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_problem():
    return sphere_problem(MATERIALS["skin1"], 700, 5.0, 4.0)


def test_gradient_matches_finite_differences(small_problem):
    """Reverse-mode gradient vs central differences of the numpy loss, each of the six."""
    start = mixed_start(MATERIALS["skin1"])
    u, v = fit.to_params(start)
    value, grad_u, grad_v = fit.loss_and_gradient(small_problem, u, v, start.eta)

    def numpy_loss(theta):
        material = fit.from_params(theta[0], theta[1], start.eta)
        return fit.loss(small_problem, fit.render(small_problem, material))

    theta = np.stack([u, v])
    assert value == pytest.approx(numpy_loss(theta), rel=1e-12)
    h = 1e-5
    for row, grad in enumerate((grad_u, grad_v)):
        for c in range(3):
            step = np.zeros_like(theta)
            step[row, c] = h
            fd = (numpy_loss(theta + step) - numpy_loss(theta - step)) / (2 * h)
            err = abs(grad[c] - fd) / abs(fd)
            print(f"d/d{'uv'[row]}[{c}]: AD {grad[c]:.12g} FD {fd:.12g} rel {err:.2g}")
            assert err <= TOL["gradient"], f"d/d{'uv'[row]}[{c}]: AD {grad[c]} vs FD {fd}"


def test_forward_jacobian_matches_gradient(small_problem):
    """The Levenberg–Marquardt Jacobian (forward mode) gives the reverse-mode gradient."""
    start = mixed_start(MATERIALS["skin1"])
    u, v = fit.to_params(start)
    value, grad_u, grad_v = fit.loss_and_gradient(small_problem, u, v, start.eta)
    res, jac_u, jac_v = fit.residuals_and_jacobian(small_problem, u, v, start.eta)
    assert float(np.sum(res * res)) == pytest.approx(value, rel=TOL["jacobian"])
    for name, got, ref in (
        ("u", 2 * np.sum(jac_u * res, 0), grad_u),
        ("v", 2 * np.sum(jac_v * res, 0), grad_v),
    ):
        err = np.max(relative(got, ref))
        assert err <= TOL["jacobian"], f"{name}: 2 Jᵀr {got} vs gradient {ref}"


def test_fit_is_deterministic(small_problem):
    start = mixed_start(MATERIALS["skin1"])
    a = fit.fit(small_problem, start, iterations=5, refine_iterations=3)
    b = fit.fit(small_problem, start, iterations=5, refine_iterations=3)
    assert a.loss_history == b.loss_history
    assert np.array_equal(a.param_history, b.param_history)
    assert np.array_equal(a.material.sigma_a, b.material.sigma_a)


# --- recovery --------------------------------------------------------------------------------

RECOVERY_CASES = {  # material: (samples, sphere radius mm, cut-off mm)
    "skin1": (2500, 10.0, 8.0),  # ℓd = 3.7, 1.4, 0.7 mm
    "marble": (2500, 20.0, 14.0),  # ℓd = 8.5, 5.6, 4.0 mm
}


@pytest.mark.parametrize("name", sorted(RECOVERY_CASES))
def test_fit_recovers_coefficients(name):
    truth = MATERIALS[name]
    problem = sphere_problem(truth, *RECOVERY_CASES[name])
    start = mixed_start(truth)
    began = time.perf_counter()
    result = fit.fit(problem, start, iterations=30, learning_rate=0.05, refine_iterations=30)
    seconds = time.perf_counter() - began
    got = result.material
    print(
        f"{name}: {problem.n_pairs} pairs, {result.adam_iterations} Adam + "
        f"{result.refine_iterations} LM steps in {seconds:.2f} s, loss "
        f"{result.loss_history[0]:.3g} -> {result.loss:.3g}\n"
        f"  σs' fitted {got.sigma_s_prime} true {truth.sigma_s_prime}\n"
        f"  σa  fitted {got.sigma_a} true {truth.sigma_a}\n"
        f"  relative errors σs' {relative(got.sigma_s_prime, truth.sigma_s_prime)}, "
        f"σa {relative(got.sigma_a, truth.sigma_a)}"
    )
    for field in ("sigma_s_prime", "sigma_a"):
        err = relative(getattr(got, field), getattr(truth, field))
        assert np.all(err <= TOL["recovery"]), (
            f"{name}.{field}: fitted {getattr(got, field)} true {getattr(truth, field)} "
            f"(relative error {err})"
        )
    assert len(result.loss_history) == len(result.param_history) == result.iterations + 1
    assert result.param_history.shape[1:] == (2, 3)
    assert result.loss < 1e-3 * result.loss_history[0]
    assert result.start_image.shape == result.final_image.shape == problem.target.shape
    image_error = np.max(np.abs(result.final_image - problem.target)) / np.max(problem.target)
    assert image_error <= TOL["fit_image"], image_error
    np.testing.assert_allclose(result.coefficient_history()[0, 1], start.sigma_a, rtol=1e-12)


def test_header_options():
    m = MATERIALS["skin1"]
    result = fit.FitResult(
        material=m,
        start=m,
        loss_history=[0.0],
        param_history=np.stack(fit.to_params(m))[None],
        start_image=np.zeros((1, 1, 3)),
        final_image=np.zeros((1, 1, 3)),
        iterations=0,
        adam_iterations=0,
        refine_iterations=0,
    )
    text = result.header_options()
    assert text == "ScatteringCoef(0.74, 0.88, 1.01) AbsorptionCoef(0.032, 0.17, 0.48)", text
    other = DipoleMaterial(np.array([1.234567, 2.0, 3.0]), np.array([1e-5, 0.5, 0.25]), 1.3)
    text = fit.FitResult(**{**result.__dict__, "material": other}).header_options()
    assert text == "ScatteringCoef(1.235, 2, 3) AbsorptionCoef(1e-05, 0.5, 0.25)", text


# --- bad input -------------------------------------------------------------------------------


def test_bad_problems_raise(small_problem):
    p = small_problem
    base = {
        "pair_exit": p.pair_exit,
        "pair_sample": p.pair_sample,
        "pair_r": p.pair_r,
        "sample_rho": p.sample_rho,
        "irradiance": p.irradiance,
        "pixel_index": p.pixel_index,
        "pixel_exit": p.pixel_exit,
        "pixel_weight": p.pixel_weight,
        "exit_factor": p.exit_factor,
        "target": p.target,
        "mask": p.mask,
    }
    nan_target = p.target.copy()
    nan_target[0, 5, 1] = np.nan
    unmasked = p.mask.copy()
    unmasked[0, 5] = False
    fit.FitProblem(**{**base, "target": nan_target, "mask": unmasked})  # NaN outside: fine
    cases = [
        ({"target": nan_target}, "non-finite"),
        ({"target": p.target[0]}, "target"),
        ({"mask": p.mask[0]}, "mask"),
        ({"mask": p.mask.astype(np.float64)}, "mask"),
        ({"mask": np.zeros_like(p.mask)}, "no pixel"),
        ({"irradiance": p.irradiance[:, :2]}, "irradiance"),
        ({"irradiance": p.irradiance[:-1]}, "irradiance"),
        ({"pair_r": p.pair_r[:-1]}, "pair_r"),
        ({"pair_r": -p.pair_r}, "pair_r"),
        ({"pair_sample": p.pair_sample + p.n_samples}, "pair_sample"),
        ({"pair_exit": p.pair_exit.astype(np.float64)}, "integers"),
        ({"pixel_index": p.pixel_index + p.target.shape[1]}, "pixel_index"),
        ({"pixel_weight": p.pixel_weight[:-1]}, "pixel_weight"),
        ({"exit_factor": p.exit_factor[:-1]}, "exit_factor"),
        ({"sample_rho": -p.sample_rho}, "sample_rho"),
        ({"floor": 0.0}, "floor"),
    ]
    for change, message in cases:
        with pytest.raises(ValueError, match=message):
            fit.FitProblem(**{**base, **change})
    with pytest.raises(ValueError, match="image must be"):
        fit.loss(p, p.target[:, :-1])
    with pytest.raises(ValueError, match="learning_rate"):
        fit.fit(p, MATERIALS["skin1"], learning_rate=-1.0)
    with pytest.raises(ValueError, match="sigma_a must be > 0"):
        fit.fit(p, MATERIALS["spectralon"])
    with pytest.raises(ValueError, match="cutoff_mm"):
        fit.build_pairs(np.zeros((2, 3)), np.ones(2), np.zeros((1, 3)), 0.0)
    with pytest.raises(ValueError, match="areas"):
        fit.build_pairs(np.zeros((2, 3)), np.ones(3), np.zeros((1, 3)), 1.0)
    with pytest.raises(ValueError, match="target must be"):
        fit.FitProblem.per_exit(
            p.pair_exit, p.pair_sample, p.pair_r, p.sample_rho, p.irradiance, p.target
        )
