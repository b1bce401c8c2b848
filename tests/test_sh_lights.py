"""Tests of sushi_prt.sh.lights: D3DX normalisations, closed forms, scene-table parsing."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tolerances import SH_LIGHTS as TOL

from sushi_prt.base.errors import SceneError
from sushi_prt.base.imageio import write_exr
from sushi_prt.config.lights import Light, light_from_dict
from sushi_prt.sh import basis
from sushi_prt.sh.lights import (
    cap_zonal,
    cone_light,
    directional_light,
    environment_light,
    hemisphere_light,
    sphere_light,
    sum_lights,
)
from sushi_prt.sh.projection import project_function

AXIS = np.array([0.36, -0.48, 0.8])  # unit: 0.1296 + 0.2304 + 0.64 = 1


def _close(actual, expected, tol, what):
    actual, expected = np.asarray(actual), np.asarray(expected)
    err = float(np.max(np.abs(actual - expected)))
    assert err <= tol, (
        f"{what}: max |actual - expected| = {err:.3e} > {tol:.1e}\n"
        f"actual={actual}\nexpected={expected}"
    )


def _exit_radiance(coeffs, normal):
    """Exit radiance ``(3,)`` of an unoccluded diffuse albedo-1 point: sum L A_l Y(n) / pi."""
    order = math.isqrt(coeffs.shape[1])
    weights = basis.convolution_weights(order)[basis.degrees(order)]
    return (coeffs * weights) @ basis.eval_basis(np.asarray(normal, float), order) / math.pi


@pytest.mark.parametrize("order", range(1, 11))
def test_directional_light_exit_radiance_is_colour(order):
    colour = np.array([1.0, 0.5, 2.0])
    light = directional_light(AXIS * 3.0, colour, order)  # direction need not be unit
    assert light.shape == (3, order * order)
    _close(_exit_radiance(light, AXIS), colour, TOL["exact"], f"order {order}")


def test_directional_light_matches_d3dx_cos_weight():
    # DirectXSH CosWtInt: 0.75 (order 2), 1.0625 (3, 4), 0.96875 (5, 6).
    for order, cos_weight in [(2, 0.75), (3, 1.0625), (4, 1.0625), (5, 0.96875), (6, 0.96875)]:
        want = math.pi / cos_weight * basis.eval_basis(AXIS, order)
        _close(directional_light(AXIS, 1.0, order)[0], want, TOL["exact"], f"order {order}")


def test_tiny_cone_tends_to_pi_colour_y():
    order = 6
    got = cone_light(AXIS, 1e-4, [1.0, 2.0, 3.0], order)
    want = math.pi * np.outer([1.0, 2.0, 3.0], basis.eval_basis(AXIS, order))
    _close(got, want, TOL["tiny_cone"] * 3, "cone a -> 0")
    # ... which is the directional light times DirectXSH's CosWtInt (not equal to it).
    direct = directional_light(AXIS, [1.0, 2.0, 3.0], order)
    _close(got, direct * 0.96875, TOL["tiny_cone"] * 3, "cone a -> 0 vs directional")


def test_cone_of_half_angle_pi_is_uniform():
    got = cone_light(AXIS, math.pi, [1.0, 0.5, 0.25], 5)
    want = np.zeros((3, 25))
    want[:, 0] = 2 * math.sqrt(math.pi) * np.array([1.0, 0.5, 0.25])
    _close(got, want, TOL["exact"], "cone of pi")


@pytest.mark.parametrize("half_angle", [0.1, 0.7, math.pi / 2])
def test_cone_light_matches_quadrature_of_cap(half_angle):
    order = 8
    radiance = 1.0 / math.sin(half_angle) ** 2
    cap = lambda d: radiance * (d @ AXIS >= math.cos(half_angle))  # noqa: E731
    want = project_function(cap, order, n_theta=400)
    got = cone_light(AXIS, half_angle, 1.0, order)
    _close(got[:1], want, TOL["quadrature_step"] * radiance, f"cone {half_angle}")


def test_cap_zonal_closed_form():
    a = 0.9
    c = math.cos(a)
    want = [math.sqrt(math.pi) * (1 - c), math.sqrt(3 * math.pi) * math.sin(a) ** 2 / 2]
    want.append(-math.sqrt(5 * math.pi) * c * (c * c - 1) / 2)  # DirectXSH ComputeCapInt
    _close(cap_zonal(a, 3), want, TOL["exact"], "ComputeCapInt")


def test_sphere_light_is_cone_times_sin_squared():
    position = AXIS * 5.0
    radius = 2.0
    half_angle = math.asin(radius / 5.0)
    got = sphere_light(position, radius, [1.0, 1.0, 0.5], 6)
    want = cone_light(AXIS, half_angle, [1.0, 1.0, 0.5], 6) * (radius / 5.0) ** 2
    _close(got, want, TOL["exact"], "sphere vs cone")
    with pytest.raises(ValueError, match="inside"):
        sphere_light(AXIS, 2.0, 1.0, 3)


def test_hemisphere_exact_projection_and_pole_radiance():
    order = 7
    top, bottom = np.array([1.0, 0.8, 0.6]), np.array([0.1, 0.2, 0.3])
    got = hemisphere_light(AXIS, top, bottom, order)
    step = lambda d: np.where((d @ AXIS > 0)[:, None], top, bottom)  # noqa: E731
    _close(got, project_function(step, order, n_theta=400), TOL["quadrature_step"], "step")
    _close(_exit_radiance(hemisphere_light(AXIS, 1.0, 0.0, order), AXIS), 1.0, TOL["exact"], "pole")
    _close(
        hemisphere_light(AXIS, 1.0, 0.0, order),
        cone_light(AXIS, math.pi / 2, 1.0, order),
        TOL["exact"],
        "= cone(pi/2)",
    )


def test_hemisphere_d3dx_compatible():
    order = 4
    exact = hemisphere_light(AXIS, 1.0, 0.0, order)
    d3dx = hemisphere_light(AXIS, 1.0, 0.0, order, d3dx_compatible=True)
    _close(d3dx[:, 0], 1.5 * exact[:, 0], TOL["exact"], "band 0 is 1.5x")
    _close(d3dx[:, 1:4], exact[:, 1:4], TOL["exact"], "band 1 exact")
    _close(d3dx[:, 4:], 0.0, TOL["exact"], "bands >= 2 empty")
    _close(_exit_radiance(d3dx, AXIS), 1.25, TOL["exact"], "pole gets 1.25")


def test_environment_light_constant_and_file(tmp_path):
    image = np.full((9, 16, 1), 0.5, dtype=np.float32)
    got = environment_light(image, 3, intensity=2.0)
    assert got.shape == (3, 9)
    _close(got[:, 0], math.sqrt(4 * math.pi), TOL["exact"], "grey sky DC")
    write_exr(tmp_path / "sky.exr", np.repeat(image, 3, axis=-1))
    light = light_from_dict(
        {"type": "environment", "file": "sky.exr", "intensity": 2.0}, 3, tmp_path
    )
    _close(light.coeffs, got, TOL["file"], "from file")


def test_sum_lights_linearity():
    a = directional_light(AXIS, [1, 0, 0], 4)
    b = cone_light([0, 1, 0], 0.3, [0, 1, 0], 4)
    _close(sum_lights([a, b]), a + b, TOL["exact"], "sum")
    _close(sum_lights([a, a, a]), 3 * a, TOL["exact"], "3a")
    _close(
        directional_light(AXIS, [2, 4, 6], 4),
        2 * directional_light(AXIS, [1, 2, 3], 4),
        TOL["exact"],
        "scale",
    )
    assert sum_lights([], order=2).shape == (3, 4)
    with pytest.raises(ValueError):
        sum_lights([a, directional_light(AXIS, 1, 3)])


def test_light_from_dict_builds_each_type():
    order = 3
    tables = [
        {"type": "directional", "direction": [0, 0, 1], "colour": [1, 1, 1], "intensity": 2.0},
        {"type": "sphere", "position": [0, 0, 4], "radius": 1.0, "colour": [1, 1, 1]},
        {"type": "cone", "direction": [0, 1, 0], "half_angle_deg": 10, "colour": 0.5},
        {"type": "hemisphere", "direction": [0, 1, 0], "top": [1, 1, 1], "bottom": [0, 0, 0]},
    ]
    lights = [light_from_dict(t, order) for t in tables]
    assert all(isinstance(x, Light) and x.coeffs.shape == (3, 9) for x in lights)
    _close(lights[0].coeffs, directional_light([0, 0, 1], 2.0, order), TOL["exact"], "intensity")
    _close(
        lights[2].coeffs,
        cone_light([0, 1, 0], math.radians(10), 0.5, order),
        TOL["exact"],
        "degrees",
    )
    _close(sum_lights(lights), sum(x.coeffs for x in lights), TOL["exact"], "Light objects")


@pytest.mark.parametrize(
    ("table", "field", "suggestion"),
    [
        (
            {"type": "dirctional", "direction": [0, 0, 1], "colour": [1, 1, 1]},
            "type",
            "directional",
        ),
        ({"type": "directional", "direction": [0, 0, 1], "color": [1, 1, 1]}, "color", "colour"),
        ({"type": "directional", "direction": [0, 0, 1]}, "colour", None),
        (
            {"type": "cone", "direction": [0, 0, 1], "half_angle": 5, "colour": 1},
            "half_angle",
            "half_angle_deg",
        ),
        ({"type": "sphere", "position": [0, 0, 1], "radius": 2.0, "colour": 1}, "position", None),
        ({"type": "directional", "direction": [0, 0, 0], "colour": 1}, "direction", None),
        ({"type": "directional", "direction": [0, 0, 1], "colour": [1, -1, 1]}, "colour", None),
        ({"type": "environment", "file": "nothere.exr"}, "file", None),
    ],
)
def test_light_from_dict_errors(table, field, suggestion, tmp_path):
    with pytest.raises(SceneError) as err:
        light_from_dict(table, 3, tmp_path)
    assert err.value.field == field, f"field {err.value.field!r} != {field!r}: {err.value}"
    assert err.value.suggestion == suggestion, (
        f"suggestion {err.value.suggestion!r} != {suggestion!r}"
    )
    if suggestion:
        assert f"did you mean {suggestion!r}" in str(err.value)
