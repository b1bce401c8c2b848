"""What makes the report's references affordable (issue 13 §3): the noise rule that stops a
render once its own noise is small enough, the finite ``volpath`` depth whose cut-off light
the furnace of :func:`~sushi_prt.validate.volpath.truncation_deficit` bounds (checked against
an unbounded render), and progress lines during a long stage."""

from __future__ import annotations

import numpy as np
import pytest
from test_progress import _fit_scene
from test_report import small_scene
from test_volpath import box_mesh

import sushi_prt
from sushi_prt import sh
from sushi_prt.base import materials
from sushi_prt.config.scene import Camera
from sushi_prt.validate.reference import SHSky
from sushi_prt.validate.report import NoiseRule, ReferenceSettings, make_report
from sushi_prt.validate.volpath import environment_max, truncation_deficit, volpath_image


def test_the_noise_rule_closed_forms():
    mask = np.ones((4, 5), bool)
    mean = np.ones((4, 5, 3))
    sigma = 0.1 * np.ones((4, 5, 3))  # the mean of two such renders has noise 0.1 / √2
    floor = 0.1 / np.sqrt(2)
    rule = NoiseRule(mask, None, floor * 1.001, 0.0, min_spp=8)
    assert not rule(mean, sigma, 4, [0, 1, 2])  # below min_spp: never stops
    assert rule(mean, sigma, 8, [0, 1, 2])
    assert abs(rule.noise[0] - floor) < 1e-12 and rule.spp == {0: 8, 1: 8, 2: 8}
    assert not NoiseRule(mask, None, floor * 0.999, 0.0, min_spp=1)(mean, sigma, 8, [0, 1, 2])
    # a test image off by b: error² = b² = excess² + 2 n², so the target is fraction · excess
    b = 0.5
    excess = np.sqrt(b**2 - 2 * floor**2)
    test = mean + b
    assert NoiseRule(mask, test, 0.0, 1.001 * floor / excess, 1)(mean, sigma, 8, [1])
    rule = NoiseRule(mask, test, 0.0, 0.999 * floor / excess, 1)
    assert not rule(mean, sigma, 8, [1])
    assert rule.record() == {"spp": [None, 8, None], "noise": [None, rule.noise[1], None]}
    # only the mask's pixels count
    mask[0, 0] = False
    sigma[0, 0] = 100.0
    assert NoiseRule(mask, None, floor * 1.001, 0.0, 1)(mean, sigma, 8, [0])


def test_bad_reference_settings_raise():
    for field, value in [
        ("noise_floor", -0.1),
        ("noise_fraction", float("nan")),
        ("min_spp", 0),
        ("sss_max_depth", 1),
        ("bound_spp", 0),
        ("traced_pixels", "some"),
    ]:
        with pytest.raises(ValueError, match=field):
            ReferenceSettings(**{field: value})


def test_a_large_camera_is_rendered_within_max_pixels():
    from sushi_prt.validate.report import _within

    camera = Camera(resolution=(640, 400))
    assert _within(camera, 64_000).resolution == (320, 200)  # k = 2: 64 000 pixels
    assert _within(camera, 63_999).resolution == (213, 133)  # k = 3
    assert _within(camera, None) is camera and _within(camera, 256_000) is camera
    with pytest.raises(ValueError, match="max_pixels"):
        _within(camera, 0)


def test_the_cli_refuses_bad_reference_settings_before_any_work(capsys):
    from sushi_prt import cli

    for option in (["--noise-floor", "-1"], ["--sss-max-depth", "1"], ["--max-pixels", "-2"]):
        with pytest.raises(SystemExit) as stopped:
            cli.main(["report", "no-such-scene.toml", "--out", "unused", *option])
        assert stopped.value.code == 2, option
        assert option[0].lstrip("-").replace("-", "_") in capsys.readouterr().err.replace(
            "-", "_"
        ), option


def test_the_report_stops_each_reference_at_its_noise_floor(tmp_path):
    scene, camera = small_scene()
    floor, cap = 0.03, 4096
    rule = ReferenceSettings(noise_floor=floor, noise_fraction=0.0, min_spp=4)
    summary = make_report(scene, tmp_path, camera=camera, spp=cap, rays=64, reference=rule)
    entry = summary["indices"]["0"]
    for render in entry["reference_sampling"]["renders"]:
        assert all(4 <= n < cap for n in render["spp"]), render
        assert all(n <= floor for n in render["noise"]), render
    # the noise measured from the two renders' difference agrees with the rule's own estimate:
    # both estimate the same RMS over ~600 pixels × 3 channels (a few % apart); 1.25 is the
    # margin for that and for the skew of the per-pixel standard errors at ~10 spp
    measured = entry["metrics"]["reference_noise_relative_rmse"]
    assert measured <= 1.25 * floor, (measured, floor)
    assert "stopped by the noise rule" in (tmp_path / "report.html").read_text()


def test_the_truncation_bound_holds_against_an_unbounded_render():
    # a grey 20 mm translucent cube of albedo 0.99 (40 mean free paths across; grey: one pass)
    # under a sky of 1: at max_depth 24 a good part of its light is cut off
    scene = sushi_prt.Scene()
    header = "PrtReceiver0 SHOrder(3) Rays(64) Spectral(1)"
    scene.add_object("cube", mesh=box_mesh((20.0, 20.0, 20.0)), shader=header)
    grey = materials.DipoleMaterial(np.full(3, 2.0), np.full(3, 0.02), 1.5)
    medium = {"cube": grey}
    camera = Camera(origin=(30.0, 25.0, 40.0), target=(0.0, 0.0, 0.0), fov=30.0, resolution=(12, 9))
    common = {"subsurface": medium, "environment": 1.0, "spp": 128, "seed": 3}
    cut, cut_err = volpath_image(scene, 0, camera, max_depth=24, **common)
    full, full_err = volpath_image(scene, 0, camera, max_depth=-1, **common)
    deficit, deficit_err = truncation_deficit(
        scene, 0, camera, subsurface=medium, max_depth=24, spp=128, seed=5
    )
    inside = full.mean(axis=2) < 0.999  # pixels on the cube (the sky is exactly 1)
    assert inside.sum() > 20, inside.sum()
    count = inside.sum()
    missing = (full - cut)[inside].mean(axis=0)
    bound = environment_max(1.0) * deficit[inside].mean(axis=0)
    # standard errors of the pixel means, summed as if independent: the two volpath renders
    # share a seed and are positively correlated, so this overstates the difference's noise
    spread = [np.sqrt((e[inside] ** 2).sum(axis=0)) / count for e in (cut_err, full_err)]
    spread_d = np.sqrt((deficit_err[inside] ** 2).sum(axis=0)) / count
    noise = np.sqrt(spread[0] ** 2 + spread[1] ** 2 + spread_d**2)
    assert np.all(missing > 3 * noise), (missing, noise)  # the cut matters here
    assert np.all(missing <= bound + 4 * noise), (missing, bound, noise)


def test_environment_max_of_an_sh_sky_is_its_largest_radiance():
    rng = np.random.default_rng(1)
    coeffs = rng.normal(size=(3, 16)) * 0.2
    coeffs[:, 0] = 3.0
    directions = rng.normal(size=(20000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    values = sh.eval_basis(directions, 4) @ coeffs.T  # (N, 3)
    top = environment_max(SHSky(coeffs))
    assert np.all(top >= values.max(axis=0) - 1e-9), (top, values.max(axis=0))
    assert np.all(top <= values.max(axis=0) + 0.02 * np.abs(values).max()), top
    assert np.allclose(environment_max(np.full((2, 4, 3), [0.1, 0.2, 0.3])), [0.1, 0.2, 0.3])


def test_an_sss_report_states_its_depth_and_truncation_bound(tmp_path):
    scene = sushi_prt.Scene.load(_fit_scene(tmp_path))
    calls = []
    settings = ReferenceSettings(noise_floor=0.2, min_spp=4, sss_max_depth=64, bound_spp=2)
    summary = make_report(
        scene, tmp_path / "report", spp=8, reference=settings, progress=lambda *c: calls.append(c)
    )
    sampling = summary["indices"]["0"]["reference_sampling"]
    assert sampling["max_depth"] == 64
    bound = np.array(sampling["truncation"]["bound_relative"])
    assert bound.shape == (3,) and np.all(np.isfinite(bound)) and np.all(bound >= 0), bound
    assert "PRT 0 truncation bound (furnace)" in {c[0] for c in calls}
    assert summary["reference_settings"]["sss_max_depth"] == 64
    assert "furnace bound" in (tmp_path / "report" / "report.html").read_text()


def test_progress_lines_come_at_least_every_15_seconds(monkeypatch, capsys):
    from sushi_prt import cli

    clock = iter([0.0, 1.0, 16.5, 17.0, 40.0])
    monkeypatch.setattr(cli.time, "perf_counter", lambda: next(clock))
    update, _ = cli._stage_progress(True)
    update("PRT 2 reference (volpath) 1/2", 1, 100)  # 0 s: the stage starts
    update("PRT 2 reference (volpath) 1/2", 2, 100)  # 1 s: no quarter passed, not due
    update("PRT 2 reference (volpath) 1/2", 3, 100)  # 16.5 s: due
    update("PRT 2 reference (volpath) 1/2", 4, 100)  # 17 s: not due
    update("PRT 2 reference (volpath) 1/2", 100, 100)  # done
    lines = capsys.readouterr().err.splitlines()
    assert lines[0] == "sushi-prt: PRT 2 reference (volpath) 1/2: 1/100", lines
    assert lines[1].startswith("sushi-prt: PRT 2 reference (volpath) 1/2: 3/100, ETA "), lines
    assert lines[2].startswith("sushi-prt: PRT 2 reference (volpath) 1/2: 100/100 done in"), lines
    assert len(lines) == 3, lines
