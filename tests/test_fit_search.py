"""The derivative-free fit (:mod:`sushi_prt.fitting.search`) with the dipole as its forward
model, on dipole targets of known coefficients: recovery from a start 2× off and from a far
start (marble for skin1), the brightness-matched start, the side-by-side comparison output, and
the ``--model`` option's bad input."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
from test_fit import mixed_start, relative, sphere_problem
from tolerances import FIT_SEARCH as TOL

from sushi_prt.base.materials import MATERIALS, DipoleMaterial
from sushi_prt.fitting import model, search

pytest.importorskip("drjit")

SKIN1 = MATERIALS["skin1"]


@pytest.fixture(scope="module")
def skin1_problem():
    """skin1 on a 10 mm sphere under a directional light (a terminator), its dipole image as the
    target: ℓd = 3.7, 1.4, 0.7 mm against a 10 mm radius, so the blur is visible."""
    return sphere_problem(SKIN1, 1200, 5.0, 6.0)


def far_start(eta: float) -> DipoleMaterial:
    """Marble's coefficients: 1 − α' 25×, 30× and 20× below skin1's."""
    marble = MATERIALS["marble"]
    return DipoleMaterial(marble.sigma_s_prime, marble.sigma_a, eta)


@pytest.mark.parametrize("which", ["2x", "far"])
def test_search_recovers_the_dipole_truth(skin1_problem, which):
    start = mixed_start(SKIN1) if which == "2x" else far_start(SKIN1.eta)
    calls = []
    result = search.fit_search(
        skin1_problem,
        search.dipole_channels(skin1_problem, SKIN1.eta),
        start,
        progress=lambda done, total: calls.append((done, total)),
    )
    got = result.material
    print(
        f"{which}: {result.evaluations} evaluations in {result.seconds:.2f} s, loss "
        f"{result.start_loss:.3g} -> {result.loss:.3g}\n"
        f"  σs' {got.sigma_s_prime} vs {SKIN1.sigma_s_prime}\n"
        f"  σa  {got.sigma_a} vs {SKIN1.sigma_a}"
    )
    for field in ("sigma_s_prime", "sigma_a"):
        err = relative(getattr(got, field), getattr(SKIN1, field))
        assert np.all(err <= TOL["recovery"]), (
            f"{which} {field}: fitted {getattr(got, field)} true {getattr(SKIN1, field)} "
            f"(relative {err})"
        )
    assert result.loss < 1e-6 * result.start_loss
    assert np.all(result.evaluations <= search.MAX_EVALUATIONS)
    np.testing.assert_array_equal(
        result.image, model.render_dr(skin1_problem, got)
    )  # the image is the fitted material's
    assert calls[-1][0] == calls[-1][1] and all(d <= t for d, t in calls)
    assert result.start_image.shape == skin1_problem.target.shape


@pytest.mark.parametrize("name", ["skin1", "marble"])
def test_brightness_falls_with_absorption_and_the_match_is_exact(name):
    """At fixed σt' the summed image falls as u = log(1 − α') rises (the premise of the
    brightness start), and at the truth's σt' the match returns the truth's (u, v)."""
    truth = MATERIALS[name]
    radius = {"skin1": 5.0, "marble": 10.0}[name]
    problem = sphere_problem(truth, 600, radius, 2.0 * radius)
    channels = search.dipole_channels(problem, truth.eta)
    u, v = model.to_params(truth)
    for c in range(3):
        sigma_t = truth.sigma_t_prime[c]
        sums = [
            channels(c, -np.expm1(uc) * sigma_t, np.exp(uc) * sigma_t)[problem.mask].sum()
            for uc in np.linspace(u[c] - 3.0, min(u[c] + 1.0, -0.1), 5)
        ]
        assert np.all(np.diff(sums) < 0), f"{name} channel {c}: {sums}"
        found = search.brightness_start(problem, channels, c, sigma_t, truth.eta)
        print(f"{name} channel {c}: (u, v) {u[c]:.6f} {v[c]:.6f}, matched {found}")
        assert abs(found[0] - u[c]) <= TOL["brightness_u"], (found, u[c])
        assert abs(found[1] - v[c]) <= TOL["brightness_u"], (found, v[c])


def test_search_refuses_bad_arguments(skin1_problem):
    channels = search.dipole_channels(skin1_problem, SKIN1.eta)
    with pytest.raises(ValueError, match="max_evaluations"):
        search.fit_search(skin1_problem, channels, SKIN1, max_evaluations=3)
    with pytest.raises(ValueError, match="sigma_a must be > 0"):
        search.fit_search(skin1_problem, channels, MATERIALS["spectralon"])
    with pytest.raises(ValueError, match="finite with shape"):
        search.fit_search(skin1_problem, lambda c, s, a: np.full((1, 3), np.nan), SKIN1)
    with pytest.raises(ValueError, match="FitProblem"):
        search.fit_search(None, channels, SKIN1)
    with pytest.raises(ValueError, match="weighting must be one of"):
        search.fit_search(skin1_problem, channels, SKIN1, weighting="squared")


def test_smoothed_weights_follow_the_smooth_target():
    """The box filter keeps a linear target where the window lies inside the object, and the
    mask-normalised filter keeps a constant one up to the object's edge (not darkened): the
    weights are 1 / (t √(3n)) there."""
    height, width = 12, 16
    mask = np.zeros((height, width), dtype=bool)
    mask[2:10, 3:13] = True
    blank = model.FitProblem.per_exit([0], [0], [0.0], [0.1], np.ones((1, 3)), np.ones((1, 3)))

    def weights(target):
        problem = dataclasses.replace(
            blank,
            pixel_index=np.array([0]),
            pixel_exit=np.array([0]),
            pixel_weight=np.array([1.0]),
            exit_factor=np.ones(height * width),
            target=target,
            mask=mask,
        )
        return search._smoothed_weights(problem)

    n = 3 * int(mask.sum())
    constant = np.ones((height, width, 3)) * np.array([0.5, 1.0, 2.0])
    np.testing.assert_allclose(weights(constant), 1.0 / (constant[mask] * np.sqrt(n)), rtol=1e-12)
    ramp = np.linspace(1.0, 2.0, width)[None, :, None] * np.ones((height, 1, 3))
    inner = np.zeros_like(mask)
    half = search.SMOOTHING // 2
    inner[2 + half : 10 - half, 3 + half : 13 - half] = True
    got = np.zeros((height, width, 3))
    got[mask] = weights(ramp)
    np.testing.assert_allclose(got[inner], 1.0 / (ramp[inner] * np.sqrt(n)), rtol=1e-12)


def test_comparison_output(skin1_problem, tmp_path):
    """run_comparison: both models' coefficients, errors against the truth and image errors
    (the report's relative RMSE, checked here in numpy, and with the target's noise removed
    in quadrature), the images, and an atomic fit.json equal to the returned summary."""
    from sushi_prt.fitting.scene import run_comparison

    channels = search.dipole_channels(skin1_problem, SKIN1.eta)
    exact = search.fit_search(skin1_problem, channels, mixed_start(SKIN1))
    off = DipoleMaterial(1.1 * SKIN1.sigma_s_prime, SKIN1.sigma_a, SKIN1.eta)
    rough = search.fit_search(skin1_problem, channels, off, max_evaluations=10)
    mask = skin1_problem.mask
    mirror = np.where(mask[..., None], 0.01, 0.0)
    target = skin1_problem.target + mirror
    noise = np.full(target.shape, 0.001)
    summary = run_comparison(
        {"first": (exact, mirror), "second": (rough, mirror)},
        target,
        mask,
        noise,
        mixed_start(SKIN1),
        tmp_path,
        "PrtReceiver0 SHOrder(3) SSS(1) SSSMaterial(skin1)",
        truth=SKIN1,
    )
    assert json.loads((tmp_path / "fit.json").read_text()) == summary
    assert summary["model"] == "first" and list(summary["models"]) == ["first", "second"]
    assert summary["fitted"] == summary["models"]["first"]["fitted"]
    for tag, result in (("first", exact), ("second", rough)):
        entry = summary["models"][tag]
        a, b = (result.image + mirror)[mask], target[mask]
        expected = np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b**2))
        assert entry["image_relative_rmse"] == pytest.approx(expected, rel=1e-12)
        n = 0.001 / np.sqrt(np.mean(b**2))
        assert entry["image_relative_rmse_noise_removed"] == pytest.approx(
            np.sqrt(max(expected**2 - n**2, 0.0)), rel=1e-12, abs=1e-15
        )
        np.testing.assert_allclose(
            entry["relative_error"]["sigma_a"], result.material.sigma_a / SKIN1.sigma_a - 1
        )
        assert entry["header"].startswith("PrtReceiver0 SHOrder(3) SSS(1) ScatteringCoef(")
        assert f"SSSModel({tag})" in entry["header"]
    assert (
        summary["models"]["second"]["image_relative_rmse"]
        > 10 * (summary["models"]["first"]["image_relative_rmse"])
    )
    for name in ("target", "start", "fitted", "fitted_first", "fitted_second"):
        assert (tmp_path / f"{name}.exr").is_file() and (tmp_path / f"{name}.png").is_file()


def test_unknown_model_is_refused_before_any_work(tmp_path, monkeypatch):
    """``fit(model=...)`` and ``sushi-prt fit --model``: a clear error naming the option,
    before the scene is even read."""
    import sushi_prt
    from sushi_prt.fitting import scene as fit_scene

    monkeypatch.setattr(fit_scene, "sss_receiver", lambda *a: pytest.fail("work started"))
    with pytest.raises(ValueError, match=r"model must be one of \('dipole', 'walk'\)"):
        sushi_prt.fit(None, "ball", tmp_path / "o", model="dipol")
    with pytest.raises(sushi_prt.base.errors.InputError, match="walks per pixel"):
        sushi_prt.fit(None, "ball", tmp_path / "o", model="walk", walks=0)
    done = subprocess.run(
        [sys.executable, "-m", "sushi_prt.cli", "fit", str(tmp_path / "missing.toml")]
        + ["--object", "ball", "--out", str(tmp_path / "out"), "--model", "dipol"],
        capture_output=True,
        text=True,
    )
    print(done.stderr)
    assert done.returncode == 2
    assert "argument --model: invalid choice: 'dipol'" in done.stderr
    assert all(f"'{name}'" in done.stderr for name in fit_scene.FIT_MODELS)
    assert not (tmp_path / "out").exists()


def test_two_independent_estimates_remove_the_models_noise_bias(skin1_problem):
    """A model with its own multiplicative noise (fixed per seed, as common random numbers fix
    a walk's): against it a squared loss is minimised by an image dimmer by 1/(1 + var) (here
    var = 0.5: a third too dark), while the loss of two independent estimates is unbiased."""
    exact = search.dipole_channels(skin1_problem, SKIN1.eta)

    def noisy(seed: int):
        factor = 1.0 + np.sqrt(0.5) * (np.random.default_rng(seed).exponential(size=(1, 1200)) - 1)

        def channel(c, sigma_s_prime, sigma_a):
            return exact(c, sigma_s_prime, sigma_a) * factor

        return channel

    start = mixed_start(SKIN1)
    wanted = skin1_problem.target[skin1_problem.mask].sum(axis=0)
    ratios = {}
    for label, second in (("one", None), ("two", noisy(2))):
        found = search.fit_search(
            skin1_problem, noisy(1), start, second=second, weighting="absolute", x_tolerance=1e-3
        )
        exact_image = model.render_dr(skin1_problem, found.material)
        ratios[label] = exact_image[skin1_problem.mask].sum(axis=0) / wanted
        print(f"{label} estimate(s): exact model's brightness / target {ratios[label]}")
    # one: 1/(1 + 0.5) = 0.67 expected; two: 1 within the noise of 1200 exits (var 0.5:
    # ~2 % per channel), 10 % is 5 standard errors
    assert np.all(ratios["one"] < 0.85), ratios
    assert np.all(np.abs(ratios["two"] - 1) < 0.10), ratios
