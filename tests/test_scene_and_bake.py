"""Scenes, the bake's grouping of receivers and blockers, its refusals, results store and CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import cli, grid_plane, icosphere
from tolerances import SCENE_AND_BAKE as TOL

import sushi_prt
from sushi_prt.base.errors import InputError, SceneError

REPO = Path(__file__).resolve().parents[1]
DEFAULT_SCENE = REPO / "scenes" / "default" / "hall.toml"


def write_scene(
    tmp_path: Path, text: str, shader: str = "PrtReceiver0 SHOrder(2) Rays(16)"
) -> Path:
    v, f = grid_plane(1.0, 2)
    import trimesh

    trimesh.Trimesh(v, f, process=False).export(tmp_path / "plane.ply")
    (tmp_path / "plane.fx").write_text(f"/*PRT\n{shader}\n*/\nfloat3 cBase = {{0.5, 0.5, 0.5}};\n")
    path = tmp_path / "scene.toml"
    path.write_text(text)
    return path


OBJECT = '[[object]]\nname = "plane"\nmesh = "plane.ply"\nshader = "plane.fx"\n'


def test_default_scene_loads_with_its_blocker_choices():
    # the full structure is checked in test_default_scene.py; here the talk's floor pair
    scene = sushi_prt.Scene.load(DEFAULT_SCENE)
    receivers, blockers = scene.members(0)  # outdoor: the walls and roof block too
    assert [o.name for o in receivers] == ["floor"], [o.name for o in receivers]
    names = {o.name for o in blockers}
    assert names >= {"column_left_front", "pedestal", "statue", "roof_left", "wall_left"}, names
    receivers, blockers = scene.members(1)  # indoor: only the pedestal and the statue
    assert [o.name for o in receivers] == ["floor"], [o.name for o in receivers]
    names = {o.name for o in blockers}
    assert names == {"pedestal", "statue"}, names
    for index in (10, 11, 12, 13):  # columns are exported with no blocker
        receivers, blockers = scene.members(index)
        got = ([o.name for o in receivers], [o.name for o in blockers])
        assert got[1] == [] and [n[:6] for n in got[0]] == ["column"], (index, got)
    assert scene.objects["column_right_back"].variables["cStone"] == (0.7, 0.72, 0.8)


def test_scene_file_errors_name_file_line_and_field(tmp_path):
    path = write_scene(tmp_path, OBJECT + "transfrom = { translate = [0, 0, 0] }\n")
    with pytest.raises(SceneError) as err:
        sushi_prt.Scene.load(path)
    assert err.value.line == 5 and err.value.field == "transfrom"
    assert err.value.suggestion == "transform" and str(path) in str(err.value)

    path = write_scene(tmp_path, OBJECT.replace("plane.ply", "missing.ply"))
    with pytest.raises(SceneError) as err:
        sushi_prt.Scene.load(path)
    assert err.value.line == 3 and err.value.field == "mesh"

    path = write_scene(tmp_path, OBJECT + "variables = { cBsae = [1, 1, 1] }\n")
    with pytest.raises(SceneError) as err:
        sushi_prt.Scene.load(path)
    assert err.value.suggestion == "cBase" and err.value.line == 5

    path = write_scene(
        tmp_path,
        OBJECT + '[[light_group]]\nprt_indices = [0]\n[[light_group.light]]\ntype = "directionl"\n',
    )
    with pytest.raises(SceneError) as err:
        sushi_prt.Scene.load(path)
    assert err.value.suggestion == "directional" and err.value.line == 8

    path = write_scene(tmp_path, OBJECT + "name = 3 = 4\n")
    with pytest.raises(SceneError) as err:
        sushi_prt.Scene.load(path)
    assert err.value.line == 5


def test_a_named_bind_frame_on_a_mesh_without_frames_fails_the_bake_loudly():
    scene = sushi_prt.Scene()
    scene.add_object("plane", mesh=grid_plane(), shader='PrtReceiver0 BindFrame("walk")')
    with pytest.raises(InputError) as err:
        sushi_prt.bake(scene)
    assert err.value.field == "BindFrame" and "no animation" in err.value.message, err.value


def test_sss_only_options_without_sss_warn(caplog):
    scene = sushi_prt.Scene()
    scene.add_object("plane", mesh=grid_plane(), shader="PrtReceiver0 Refraction(1.5)")
    sushi_prt.bake(scene)
    assert any("Refraction" in r.message and "no effect" in r.message for r in caplog.records)


def test_albedo_sources_scale_the_transfer():
    v, f = grid_plane(1.0, 2)
    colors = np.linspace(0.1, 0.9, len(v) * 3).reshape(-1, 3)
    scene = sushi_prt.Scene()
    mesh = sushi_prt.base.mesh.MeshData.from_arrays(v, f, colors=colors)
    scene.add_object("white", mesh=(v, f), shader="PrtReceiver0 SHOrder(2)")
    scene.add_object(
        "mono", mesh=(v, f), shader="PrtReceiver1 SHOrder(2) DiffuseCoef(0.2, 0.4, 0.6)"
    )
    scene.add_object(
        "rgb", mesh=(v, f), shader="PrtReceiver2 SHOrder(2) Spectral(1) DiffuseCoef(0.2, 0.4, 0.6)"
    )
    scene.add_object(
        "vc", mesh=mesh, shader="PrtReceiver3 SHOrder(2) Spectral(1) DiffuseCoef(VertexColor)"
    )
    scene.add_object(
        "var",
        mesh=(v, f),
        shader="/*PRT\nPrtReceiver4 SHOrder(2) DiffuseCoef(c)\n*/\nfloat3 c = {0.5, 0.5, 0.5};",
        variables={"c": [0.25, 0.25, 0.25]},
    )
    result = sushi_prt.bake(scene)
    white = result.transfer("white", 0)
    assert white.shape == (len(v), 1, 4)
    # a mono opaque set leaves its own ρ out: shading multiplies the RGB albedo in at run time
    np.testing.assert_allclose(result.transfer("mono", 1), white, rtol=TOL["albedo_scaling"])
    albedo = result.sets[("mono", 1)].meta["settings"]["albedo"]
    assert albedo["applied"] == "runtime" and albedo["kind"] == "constant", albedo
    np.testing.assert_allclose(albedo["rgb"], [0.2, 0.4, 0.6])
    rgb = result.transfer("rgb", 2)
    assert rgb.shape == (len(v), 3, 4)
    rtol = TOL["albedo_scaling"]
    np.testing.assert_allclose(rgb, white * np.array([0.2, 0.4, 0.6])[None, :, None], rtol=rtol)
    np.testing.assert_allclose(result.transfer("vc", 3), white * colors[:, :, None], rtol=rtol)
    assert result.sets[("rgb", 2)].meta["settings"]["albedo"]["applied"] == "transfer"
    np.testing.assert_allclose(result.transfer("var", 4), white, rtol=TOL["albedo_scaling"])
    np.testing.assert_allclose(
        result.sets[("var", 4)].meta["settings"]["albedo"]["rgb"], [0.25] * 3  # the override
    )


def test_receivers_shadow_each_other_and_blockers_only_cast_shadows():
    v, f = grid_plane(4.0, 8)
    bv, bf = icosphere(2, radius=0.5, centre=(0.0, 0.8, 0.0))
    with_ball = sushi_prt.Scene()
    with_ball.add_object(
        "floor", mesh=(v, f), shader="PrtReceiver0 PrtReceiver1 SHOrder(2) Rays(256)"
    )
    with_ball.add_object(
        "ball", mesh=(bv, bf), shader="PrtBlocker0 PrtReceiver1 SHOrder(2) Rays(256)"
    )
    result = sushi_prt.bake(with_ball)
    below = np.argmin(np.linalg.norm(v - [0, 0, 0], axis=1))
    t0 = result.transfer("floor", 0)[below, 0, 0]
    t1 = result.transfer("floor", 1)[below, 0, 0]
    unoccluded = 0.5 / np.sqrt(np.pi)
    assert t0 < 0.8 * unoccluded and t1 < 0.8 * unoccluded, (t0, t1, unoccluded)
    assert ("ball", 0) not in result.sets and ("ball", 1) in result.sets
    # the ball as a receiver of material 1 is shadowed by the floor below it (its lower half
    # faces the floor): its bottom vertex sees less than the unoccluded hemisphere
    bottom = np.argmin(bv[:, 1])
    assert result.transfer("ball", 1)[bottom, 0, 0] < 0.5 * unoccluded


def test_saved_results_round_trip_with_metadata(tmp_path):
    scene = sushi_prt.Scene()
    scene.add_object("plane", mesh=grid_plane(), shader="PrtReceiver0 SHOrder(3) Rays(32)")
    result = sushi_prt.bake(scene, out=tmp_path / "bake", seed=5)
    manifest = json.loads((tmp_path / "bake" / "manifest.json").read_text())
    assert manifest["schema_version"] == 1 and manifest["seed"] == 5
    loaded = sushi_prt.BakeResult.load(tmp_path / "bake")
    np.testing.assert_array_equal(loaded.transfer("plane", 0), result.transfer("plane", 0))
    meta = loaded.sets[("plane", 0)].meta
    assert meta["versions"]["mitsuba"] == "3.9.1" and meta["versions"]["drjit"] == "1.5.0"
    assert meta["header"] == "PrtReceiver0 SHOrder(3) Rays(32)" and len(meta["input_hash"]) == 64
    assert not list((tmp_path / "bake").rglob("*.tmp")), "no temporary files left behind"


def test_relight_writes_meshes_and_preview(tmp_path):
    import trimesh

    from sushi_prt.runtime.relight import relight, write_outputs

    scene = sushi_prt.Scene()
    v, f = grid_plane(2.0, 4)
    scene.add_object("plane", mesh=(v, f), shader="PrtReceiver0 PrtReceiver1 SHOrder(3) Rays(32)")
    sun = {"type": "directional", "direction": [0, 1, 0], "colour": [0.3, 0.2, 0.1]}
    scene.add_light_group("outdoor", [0], [sun])
    scene.add_light_group("indoor", [1], [dict(sun, colour=[0.1, 0.2, 0.3])])
    scene.camera = sushi_prt.config.scene.Camera(
        origin=(0, 3, 3), target=(0, 0, 0), resolution=(64, 48)
    )
    radiance = relight(scene, sushi_prt.bake(scene))
    # an unoccluded white plane under a directional light along its normal reflects its colour
    # (D3DX normalisation), and the indoor and outdoor groups add up
    np.testing.assert_allclose(
        radiance["plane"].vertex, np.broadcast_to([0.4, 0.4, 0.4], (len(v), 3)), atol=TOL["relight"]
    )
    written = write_outputs(scene, radiance, tmp_path)
    mesh = trimesh.load(tmp_path / "plane.ply", process=False)
    assert len(mesh.vertices) == len(v)
    assert (tmp_path / "preview.png").stat().st_size > 0 and len(written) == 2


def test_cli_demo_style_bake_and_relight(tmp_path):
    scene = write_scene(
        tmp_path,
        OBJECT + "[[light_group]]\nprt_indices = [0]\n"
        '[[light_group.light]]\ntype = "directional"\ndirection = [0, 1, 0]\n'
        "colour = [1, 1, 1]\n[camera]\nresolution = [32, 24]\n",
    )
    done = cli("bake", scene, "--out", tmp_path / "b", "--no-progress")
    assert done.returncode == 0, done.stderr
    done = cli("relight", scene, tmp_path / "b")
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "b" / "relit" / "preview.png").exists()
    bad = write_scene(tmp_path, OBJECT, shader="PrtReceiver0 SHOrdr(3)")
    done = cli("bake", bad, "--out", tmp_path / "c")
    assert done.returncode == 2 and "SHOrder" in done.stderr and "plane.fx:2" in done.stderr
    unposable = write_scene(tmp_path, OBJECT, shader='PrtReceiver0 BindFrame("walk")')
    done = cli("bake", unposable, "--out", tmp_path / "d")
    assert done.returncode == 2 and "BindFrame" in done.stderr, done.stderr
    assert not (tmp_path / "d").exists(), "a refused bake writes nothing"


def test_light_group_windows_remove_negative_radiance():
    from sushi_prt.runtime.relight import relight

    v, f = icosphere(3)
    sun = {"type": "directional", "direction": [0.3, 1, 0.2], "colour": [1, 1, 1]}
    minimum = {}
    for window in ("none", "hann", "dering"):
        scene = sushi_prt.Scene()
        scene.add_object("ball", mesh=(v, f), shader="PrtReceiver0 SHOrder(8)")
        scene.add_light_group("sun", [0], [sun], window=window)
        minimum[window] = relight(scene, sushi_prt.bake(scene))["ball"].vertex.min()
    assert minimum["none"] < -1e-3, minimum  # ringing of a sharp light at order 8
    assert minimum["dering"] >= -1e-6, minimum
    assert minimum["none"] < minimum["hann"], minimum
    with pytest.raises(SceneError) as err:
        sushi_prt.Scene().add_light_group("sun", [0], [sun], window="han")
    assert err.value.suggestion == "hann"


def test_vertex_colour_albedo_without_colours_fails_before_any_ray(monkeypatch):
    import sushi_prt.baking.passes

    monkeypatch.setattr(
        sushi_prt.baking.passes, "run_unit", lambda unit: pytest.fail("traced before checks")
    )
    scene = sushi_prt.Scene()
    v, f = grid_plane()
    scene.add_object("plane", mesh=(v, f), shader="PrtReceiver0 DiffuseCoef(VertexColor)")
    bv, bf = icosphere(1, 0.2, (0, 0.5, 0))
    scene.add_object("ball", mesh=(bv, bf), shader="PrtBlocker0")
    with pytest.raises(InputError) as err:
        sushi_prt.bake(scene)
    assert err.value.field == "DiffuseCoef" and "no vertex colours" in str(err.value)
