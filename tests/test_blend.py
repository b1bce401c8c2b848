"""Blend sets: the scene file's ``blend`` keys and ``[[track]]`` tables
(sushi_prt.config.scene), their coefficients and the drawn pose (sushi_prt.runtime.blend),
relight and the CLI's ``--blend``."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import cli, grid_plane
from tolerances import BLEND as TOL

import sushi_prt
from sushi_prt.base.errors import InputError, SceneError
from sushi_prt.runtime.blend import (
    blend_coefficients,
    blended_mesh,
    key_coefficients,
    material_weight,
    parse_blend,
)
from sushi_prt.runtime.relight import relight
from sushi_prt.sh.transfer import exit_radiance

OPTIONS = "SHOrder(2) Rays(16)"
# four receiver materials: two "scales" (keys) x outdoor/indoor, as the default statue has
# (Spectral(1): ρ inside the transfer, so a key's radiance is its sets' L·T)
SHADER = "\n".join(
    f"PrtReceiver{i} {OPTIONS} Spectral(1) DiffuseCoef({0.2 + 0.2 * i})" for i in range(4)
)
KEYS = [[0, 2], [1, 3]]


def save_ply(path, vertices, faces):
    import trimesh

    trimesh.Trimesh(vertices, faces, process=False).export(path)


def lights(direction, colour):
    return [{"type": "directional", "direction": direction, "colour": colour}]


def blended_scene(track: bool = False) -> sushi_prt.Scene:
    scene = sushi_prt.Scene()
    scene.add_object("plane", mesh=grid_plane(n=3), shader=SHADER, blend=KEYS)
    scene.add_light_group("outdoor", [0, 1], lights([0.3, 1.0, 0.2], [1.0, 0.9, 0.8]))
    scene.add_light_group("indoor", [2, 3], lights([-0.4, 1.0, 0.1], [0.2, 0.3, 0.9]))
    if track:
        scene.add_track("plane", [0.0, 2.0, 4.0], [0.0, 1.0, 0.0], loop=True)
    return scene


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    scene = blended_scene()
    return scene, sushi_prt.bake(scene, out=tmp_path_factory.mktemp("blend"), seed=0)


def key_radiance(scene, result, key) -> np.ndarray:
    """The sum of one key's sets, each lit by its group, computed by hand."""
    from sushi_prt.runtime.lighting import index_lighting

    total = np.zeros((len(scene.objects["plane"].mesh.vertices), 3))
    for index in key:
        total = total + exit_radiance(
            result.sets[("plane", index)].transfer, index_lighting(scene, index, 2)
        )
    return total


# ---- coefficients ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "keys, position, expected",
    [
        (2, 0.0, [1, 0]),
        (2, 1.0, [0, 1]),
        (2, 0.25, [0.75, 0.25]),
        (3, 1.0, [0, 1, 0]),
        (3, 1.5, [0, 0.5, 0.5]),
        (3, 2.0, [0, 0, 1]),
    ],
)
def test_key_coefficients_are_the_two_neighbouring_keys(keys, position, expected):
    assert key_coefficients(keys, position).tolist() == expected


def test_a_blend_position_outside_the_keys_is_an_error():
    with pytest.raises(InputError, match=r"outside \[0, 1\]"):
        key_coefficients(2, 1.5)


@pytest.mark.parametrize(
    "text, parsed",
    [("statue:0:1@0.3", ("statue", (0, 1, 0.3))), ("a b:2:0@1", ("a b", (2, 0, 1.0)))],
)
def test_parse_blend(text, parsed):
    assert parse_blend(text) == parsed


@pytest.mark.parametrize("text", ["statue@0.3", "statue:0:1", "statue:0:1@1.5", "s:0:1@x"])
def test_parse_blend_errors_say_the_form(text):
    with pytest.raises(InputError) as err:
        parse_blend(text)
    assert err.value.field == "--blend", err.value


def test_track_positions_interpolate_hold_and_loop():
    scene = blended_scene(track=True)
    track = scene.tracks["plane"]
    assert [track.position(t) for t in (0.0, 1.0, 2.0, 3.0, 4.0)] == [0.0, 0.5, 1.0, 0.5, 0.0]
    assert track.position(5.0) == track.position(1.0) == 0.5  # period 4 s
    held = sushi_prt.Scene()
    held.add_object("plane", mesh=grid_plane(n=3), shader=SHADER, blend=KEYS)
    held = held.add_track("plane", [1.0, 2.0], [0.2, 0.8])
    assert (held.position(0.0), held.position(9.0)) == (0.2, 0.8)


def test_coefficients_come_from_the_explicit_blend_then_the_track_then_key_0():
    scene = blended_scene(track=True)
    obj = scene.objects["plane"]
    assert blend_coefficients(scene, obj, {"plane": (1, 0, 0.25)}, time=2.0).tolist() == [
        0.25,
        0.75,
    ]
    assert blend_coefficients(scene, obj, None, time=1.0).tolist() == [0.5, 0.5]
    assert blend_coefficients(scene, obj).tolist() == [1.0, 0.0]  # the track at t = 0
    assert blend_coefficients(blended_scene(), obj).tolist() == [1.0, 0.0]
    assert [material_weight(obj, i, np.array([0.7, 0.3])) for i in range(4)] == [
        0.7,
        0.3,
        0.7,
        0.3,
    ]


# ---- relight --------------------------------------------------------------------------------


def test_blend_weight_0_and_1_give_exactly_the_two_keys(baked):
    scene, result = baked
    for weight, key in ((0.0, KEYS[0]), (1.0, KEYS[1])):
        relit = relight(scene, result, blend={"plane": (0, 1, weight)})
        expected = key_radiance(scene, result, key)
        assert relit["plane"].vertex.tobytes() == expected.tobytes(), (
            weight,
            np.abs(relit["plane"].vertex - expected).max(),
        )


def test_a_blend_is_the_lerp_of_the_keys(baked):
    scene, result = baked
    a, b = (key_radiance(scene, result, key) for key in KEYS)
    relit = relight(scene, result, blend={"plane": (0, 1, 0.3)})["plane"].vertex
    err = np.abs(relit - (0.7 * a + 0.3 * b)).max()
    assert err <= TOL["lerp_float64"] * np.abs(a).max(), err
    assert not np.allclose(a, b), "the keys differ (different albedo and lighting)"


def test_a_track_drives_the_blend_at_a_time(baked):
    scene, result = baked
    tracked = blended_scene(track=True)
    at_1s = relight(tracked, result, time=1.0)["plane"].vertex
    half = relight(scene, result, blend={"plane": (0, 1, 0.5)})["plane"].vertex
    assert at_1s.tobytes() == half.tobytes()


def test_without_blend_keys_every_set_is_summed(baked):
    scene, result = baked
    plain = sushi_prt.Scene()
    plain.add_object("plane", mesh=grid_plane(n=3), shader=SHADER)
    for group in scene.light_groups:
        plain.add_light_group(group.name, group.prt_indices, group.lights)
    total = sum(key_radiance(scene, result, key) for key in KEYS)
    err = np.abs(relight(plain, result)["plane"].vertex - total).max()
    assert err <= TOL["lerp_float64"] * np.abs(total).max(), err


def test_a_blend_naming_an_unknown_object_or_key_is_an_error(baked):
    scene, result = baked
    with pytest.raises(InputError, match="'statue'"):
        relight(scene, result, blend={"statue": (0, 1, 0.5)})
    with pytest.raises(InputError, match="keys 0..1"):
        relight(scene, result, blend={"plane": (0, 2, 0.5)})


def test_the_cli_takes_blend_weights(baked, tmp_path):
    scene_file = tmp_path / "s.toml"
    (tmp_path / "s.fx").write_text(f"/*PRT\n{SHADER}\n*/\n")
    vertices, faces = grid_plane(n=3)
    save_ply(tmp_path / "plane.ply", vertices, faces)
    scene_file.write_text(
        '[[object]]\nname = "plane"\nmesh = "plane.ply"\nshader = "s.fx"\n'
        "blend = [[0, 2], [1, 3]]\n"
        '[[light_group]]\nprt_indices = [0, 1, 2, 3]\n[[light_group.light]]\ntype = "directional"\n'
        "direction = [0, 1, 0]\ncolour = [1, 1, 1]\n[camera]\nresolution = [16, 12]\n"
    )
    bake = cli("bake", scene_file, "--out", tmp_path / "b", "--no-progress")
    assert bake.returncode == 0, bake.stderr
    radiance = {}
    for weight in ("0", "1"):
        out = tmp_path / f"relit{weight}"
        done = cli(
            "relight", scene_file, tmp_path / "b", "--out", out, "--blend", f"plane:0:1@{weight}"
        )
        assert done.returncode == 0, done.stderr
        radiance[weight] = (out / "plane.ply").read_bytes()
    assert radiance["0"] != radiance["1"], "the two keys are lit differently"
    bad = cli("relight", scene_file, tmp_path / "b", "--blend", "plane@0.5")
    assert bad.returncode == 2 and "OBJECT:KEY_A:KEY_B@WEIGHT" in bad.stderr, bad.stderr


# ---- bind-frame keys move the drawn mesh ------------------------------------------------------


def test_bind_frame_keys_blend_the_drawn_positions(tmp_path):
    vertices, faces = grid_plane(n=3)
    lifted = vertices + [0.0, 0.5, 0.0]
    f0, f1 = tmp_path / "rest.ply", tmp_path / "up.ply"
    save_ply(f0, vertices, faces)
    save_ply(f1, lifted, faces)
    scene = sushi_prt.Scene()
    shader = f"PrtReceiver0 {OPTIONS} BindFrame(0)\nPrtReceiver1 {OPTIONS} BindFrame(1)"
    scene.add_object("plane", mesh=[f0, f1], shader=shader, blend=[[0], [1]])
    obj = scene.objects["plane"]
    drawn = blended_mesh(obj, np.array([0.75, 0.25]))
    poses = [obj.animation.pose(k).vertices for k in (0, 1)]  # as stored (float32 PLY)
    assert np.abs(poses[1] - lifted).max() <= TOL["ply_float32"], "the frames are the files"
    err = np.abs(drawn.vertices - (0.75 * poses[0] + 0.25 * poses[1])).max()
    assert err <= TOL["lerp_float64"], err
    assert blended_mesh(obj, np.array([1.0, 0.0])).vertices.tobytes() == (
        obj.animation.pose(0).vertices.tobytes()
    )


# ---- scene-file errors -----------------------------------------------------------------------


def scene_text(blend: str, track: str = "") -> str:
    return f'[[object]]\nname = "plane"\nmesh = "plane.ply"\nshader = "s.fx"\n{blend}\n{track}'


@pytest.mark.parametrize(
    "blend, track, line, field, message",
    [
        ("blend = [[0, 1]]", "", 5, "blend", "two or more keys"),
        ("blend = [[0], [7]]", "", 5, "blend", "PRT index 7"),
        ("blend = [[0, 1], [1, 2]]", "", 5, "blend", "in two blend keys"),
        (
            "blend = [[0], [1]]",
            '[[track]]\nobject = "plan"\ntimes = [0]\nweights = [0]',
            7,
            "object",
            "'plan'",
        ),
        (
            "blend = [[0], [1]]",
            '[[track]]\nobject = "plane"\ntimes = [0, 1]\nweights = [0, 2]',
            9,
            "weights",
            "outside [0, 1]",
        ),
        (
            "blend = [[0], [1]]",
            '[[track]]\nobject = "plane"\ntimes = [1, 0]\nweights = [0, 1]',
            8,
            "times",
            "increase",
        ),
        (
            "",
            '[[track]]\nobject = "plane"\ntimes = [0]\nweights = [0]',
            7,
            "object",
            "no blend keys",
        ),
        (
            "blend = [[0], [1]]",
            '[[track]]\nobject = "plane"\ntime = [0]\nweights = [0]',
            8,
            "time",
            "unknown key",
        ),
    ],
)
def test_bad_blends_and_tracks_are_located_scene_errors(
    tmp_path, blend, track, line, field, message
):
    (tmp_path / "s.fx").write_text(f"/*PRT\n{SHADER}\n*/\n")
    vertices, faces = grid_plane(n=2)
    save_ply(tmp_path / "plane.ply", vertices, faces)
    path = tmp_path / "s.toml"
    path.write_text(scene_text(blend, track))
    with pytest.raises(SceneError) as err:
        sushi_prt.Scene.load(path)
    assert message in err.value.message, err.value
    assert (err.value.file, err.value.line, err.value.field) == (str(path), line, field), err.value


def test_an_instance_shares_its_sources_blend_keys_and_may_have_its_own_track():
    scene = blended_scene()
    scene.add_object("copy", instance_of="plane", transform={"rotate_deg": [0, 90, 0]})
    assert scene.instances["copy"].blend == ((0, 2), (1, 3))
    scene.add_track("copy", [0.0], [1.0])
    assert blend_coefficients(scene, scene.instances["copy"]).tolist() == [0.0, 1.0]
    with pytest.raises(SceneError, match="shares its blend"):
        scene.add_object("bad", instance_of="plane", blend=KEYS)
