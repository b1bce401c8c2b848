"""Run-time lighting controls of relight and the CLI (sushi_prt.runtime.lighting): the lighting
rotated about the vertical and light groups scaled or switched off."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import cli, grid_plane, icosphere
from tolerances import RELIGHT_CONTROLS as TOL

import sushi_prt
from sushi_prt.base.errors import InputError
from sushi_prt.config.scene import LightGroup
from sushi_prt.runtime.lighting import (
    controlled_signal,
    light_group_signals,
    rotate_about_vertical,
)
from sushi_prt.runtime.relight import relight


def directional(direction, colour=(1.0, 0.9, 0.8)):
    return {"type": "directional", "direction": list(direction), "colour": list(colour)}


def about_y(degrees):
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@pytest.mark.parametrize("degrees", [90.0, -35.0, 200.0])
@pytest.mark.parametrize("order", [3, 6])
def test_rotating_a_sun_equals_projecting_the_rotated_sun(degrees, order):
    d = np.array([0.5, 0.8, 0.3]) / np.linalg.norm([0.5, 0.8, 0.3])
    group = LightGroup("sun", (0,), (directional(d),))
    moved = LightGroup("sun", (0,), (directional(about_y(degrees) @ d),))
    ours = controlled_signal(group, order, rotate_deg=degrees)
    theirs = light_group_signals(moved, order)
    err = np.abs(ours - theirs).max()
    assert err <= TOL["rotation_float64"] * np.abs(theirs).max(), (err, degrees, order)


def test_a_positive_angle_turns_counter_clockwise_seen_from_above():
    # +x turned by 90 degrees counter-clockwise seen from +y looking down goes to -z
    assert np.allclose(about_y(90.0) @ [1.0, 0.0, 0.0], [0.0, 0.0, -1.0])
    signal = np.random.default_rng(1).normal(size=(3, 16))
    err = np.abs(rotate_about_vertical(signal, 360.0) - signal).max()
    assert err <= TOL["rotation_float64"] * np.abs(signal).max(), err


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    scene = sushi_prt.Scene()
    shader = "PrtReceiver0 SHOrder(3) Rays(64) Spectral(1)\nPrtReceiver1 SHOrder(3) Rays(64)"
    scene.add_object("plane", mesh=grid_plane(n=4), shader=shader)
    ball_v, ball_f = icosphere(1, radius=0.4, centre=(0.0, 0.6, 0.0))
    scene.add_object("ball", mesh=(ball_v, ball_f), shader="PrtBlocker0")
    scene.add_light_group("outdoor", [0], [directional([0.3, 1.0, 0.2])])
    scene.add_light_group("indoor", [1], [directional([-0.5, 1.0, 0.1], [0.2, 0.3, 0.9])])
    return scene, sushi_prt.bake(scene, out=tmp_path_factory.mktemp("controls"), seed=0)


def test_switching_a_group_off_removes_exactly_its_contribution(baked):
    scene, result = baked
    both = relight(scene, result)["plane"].vertex
    outdoor = relight(scene, result, group_scales={"indoor": 0.0})["plane"].vertex
    indoor = relight(scene, result, group_scales={"outdoor": 0.0})["plane"].vertex
    err = np.abs(outdoor + indoor - both).max()
    assert err <= TOL["sum_float64"] * np.abs(both).max(), err
    assert np.abs(indoor).max() > 0 and np.abs(outdoor - both).max() > 0


def test_a_scale_scales_its_group(baked):
    scene, result = baked
    indoor = relight(scene, result, group_scales={"outdoor": 0.0})["plane"].vertex
    doubled = relight(scene, result, group_scales={"outdoor": 0.0, "indoor": 2.0})["plane"].vertex
    err = np.abs(doubled - 2.0 * indoor).max()
    assert err <= TOL["sum_float64"] * np.abs(doubled).max(), err


def test_relight_rotates_every_group(baked):
    scene, result = baked
    turned = sushi_prt.Scene()
    turned.objects = scene.objects
    for group in scene.light_groups:
        (light,) = group.lights
        moved = directional(about_y(90.0) @ np.asarray(light["direction"]), light["colour"])
        turned.add_light_group(group.name, group.prt_indices, [moved])
    ours = relight(scene, result, rotate_deg=90.0)["plane"].vertex
    theirs = relight(turned, result)["plane"].vertex
    err = np.abs(ours - theirs).max()
    assert err <= TOL["rotation_float64"] * 10 * np.abs(theirs).max(), err


def test_rotating_one_group_leaves_the_others(baked):
    scene, result = baked
    ours = relight(scene, result, rotate_deg=90.0, rotate_groups=["outdoor"])["plane"].vertex
    turned = relight(scene, result, rotate_deg=90.0, group_scales={"indoor": 0.0})["plane"].vertex
    still = relight(scene, result, group_scales={"outdoor": 0.0})["plane"].vertex
    err = np.abs(ours - (turned + still)).max()
    assert err <= TOL["sum_float64"] * np.abs(ours).max(), err
    with pytest.raises(InputError) as bad:
        relight(scene, result, rotate_deg=90.0, rotate_groups=["attic"])
    assert bad.value.field == "--rotate-group", bad.value


@pytest.mark.parametrize("scales", [{"attic": 1.0}, {"indoor": -1.0}, {"indoor": float("nan")}])
def test_bad_group_scales_are_errors(baked, scales):
    scene, result = baked
    with pytest.raises(InputError) as err:
        relight(scene, result, group_scales=scales)
    assert err.value.field == "--group", err.value


@pytest.mark.parametrize(
    "args, code, text",
    [
        (["--group", "indoor=off", "--rotate", "45"], 0, "relit"),
        (["--group", "indoor"], 2, "NAME=SCALE"),
        (["--group", "cellar=1"], 2, "cellar"),
    ],
)
def test_the_cli_takes_rotation_and_group_scales(tmp_path, args, code, text):
    import trimesh

    vertices, faces = grid_plane(n=3)
    trimesh.Trimesh(vertices, faces, process=False).export(tmp_path / "plane.ply")
    (tmp_path / "p.fx").write_text("/*PRT\nPrtReceiver0 SHOrder(2) Rays(16)\n*/\n")
    scene = tmp_path / "s.toml"
    scene.write_text(
        '[[object]]\nname = "plane"\nmesh = "plane.ply"\nshader = "p.fx"\n'
        '[[light_group]]\nname = "indoor"\nprt_indices = [0]\n[[light_group.light]]\n'
        'type = "directional"\ndirection = [0, 1, 0]\ncolour = [1, 1, 1]\n'
        "[camera]\nresolution = [16, 12]\n"
    )
    done = cli("bake", scene, "--out", tmp_path / "b", "--no-progress")
    assert done.returncode == 0, done.stderr
    done = cli("relight", scene, tmp_path / "b", *args)
    assert done.returncode == code and text in (done.stdout + done.stderr), done.stderr
