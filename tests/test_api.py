"""The public Python API: the names ``sushi_prt`` exports, and ``Scene.from_dict`` against
``Scene.load`` of the same content (same objects, same transfer after a tiny bake)."""

from __future__ import annotations

import numpy as np
import pytest
import tomllib
import trimesh
from conftest import grid_plane, icosphere

import sushi_prt
from sushi_prt.base.errors import SceneError

SCENE = """
[scene]
name = "api"
mm_per_unit = 10.0

[[object]]
name = "floor"
mesh = "meshes/floor.ply"
shader = "shaders/floor.fx"
variables = { cFloor = [0.5, 0.6, 0.7] }

[[object]]
name = "ball"
mesh = "meshes/ball.ply"
shader = "shaders/ball.fx"
transform = { translate = [0.0, 0.7, 0.0], rotate_deg = [0, 30, 0], scale = 0.5 }

[[light_group]]
name = "sun"
prt_indices = [0]
[[light_group.light]]
type = "directional"
direction = [0.3, 1.0, 0.2]
colour = [1.0, 0.9, 0.8]

[camera]
origin = [0.0, 2.0, 5.0]
target = [0.0, 0.3, 0.0]
fov = 30.0
resolution = [32, 24]
"""


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    """A scene file with its meshes and shaders in subfolders (relative paths)."""
    root = tmp_path_factory.mktemp("api_scene")
    (root / "meshes").mkdir()
    (root / "shaders").mkdir()
    vertices, faces = grid_plane(3.0, 6)
    trimesh.Trimesh(vertices, faces, process=False).export(root / "meshes" / "floor.ply")
    vertices, faces = icosphere(1)
    trimesh.Trimesh(vertices, faces, process=False).export(root / "meshes" / "ball.ply")
    (root / "shaders" / "floor.fx").write_text(
        "/*PRT\nPrtReceiver0 SHOrder(2) Rays(32) Spectral(1) DiffuseCoef(cFloor)\n*/\n"
        "float3 cFloor = {0.8, 0.8, 0.8};\n"
    )
    (root / "shaders" / "ball.fx").write_text("/*PRT\nPrtBlocker0\n*/\n")
    (root / "scene.toml").write_text(SCENE)
    return root


def test_public_api_names():
    from sushi_prt.fitting.scene import fit
    from sushi_prt.validate.report import make_report

    for name in ("bake", "export", "relight", "report", "fit", "Scene", "Camera"):
        assert name in sushi_prt.__all__ and callable(getattr(sushi_prt, name)), name
    assert sushi_prt.fit is fit
    assert sushi_prt.report is make_report
    assert callable(sushi_prt.Scene.from_dict)


def test_scene_from_dict_equals_scene_load(scene_dir, tmp_path):
    loaded = sushi_prt.Scene.load(scene_dir / "scene.toml")
    data = tomllib.loads((scene_dir / "scene.toml").read_text())
    built = sushi_prt.Scene.from_dict(data, base_dir=scene_dir)

    assert (built.name, built.mm_per_unit) == (loaded.name, loaded.mm_per_unit)
    assert list(built.objects) == list(loaded.objects) == ["floor", "ball"]
    for name, a in loaded.objects.items():
        b = built.objects[name]
        assert np.array_equal(a.mesh.vertices, b.mesh.vertices), name
        assert np.array_equal(a.mesh.faces, b.mesh.faces), name
        assert np.array_equal(a.world_from_object, b.world_from_object), (
            f"{name}: {a.world_from_object} vs {b.world_from_object}"
        )
        assert [m.header_text() for m in a.shader] == [m.header_text() for m in b.shader]
        assert a.variables == b.variables, f"{name}: {a.variables} vs {b.variables}"
    assert built.light_groups == loaded.light_groups
    assert built.camera == loaded.camera
    assert built.file is None and loaded.file == str(scene_dir / "scene.toml")

    baked_loaded = sushi_prt.bake(loaded, out=tmp_path / "loaded", seed=3)
    baked_built = sushi_prt.bake(built, out=tmp_path / "built", seed=3)
    assert sorted(baked_built.sets) == sorted(baked_loaded.sets) == [("floor", 0)]
    a = baked_loaded.transfer("floor", 0)
    b = baked_built.transfer("floor", 0)
    assert a.shape == (49, 3, 4)
    assert np.array_equal(a, b), f"max |difference| {np.max(np.abs(a - b))}"


def test_scene_from_dict_resolves_paths_against_base_dir(scene_dir, tmp_path, monkeypatch):
    data = tomllib.loads((scene_dir / "scene.toml").read_text())
    monkeypatch.chdir(tmp_path)  # relative paths must not be read from the working directory
    scene = sushi_prt.Scene.from_dict(data, base_dir=scene_dir)
    assert scene.objects["floor"].shader.file == str(scene_dir / "shaders" / "floor.fx")


def test_scene_from_dict_errors_name_the_field(scene_dir):
    data = tomllib.loads((scene_dir / "scene.toml").read_text())
    data["object"][1]["mesh"] = "meshes/missing.ply"
    with pytest.raises(SceneError) as caught:
        sushi_prt.Scene.from_dict(data, base_dir=scene_dir)
    assert caught.value.field == "mesh" and "missing.ply" in str(caught.value), caught.value

    data = tomllib.loads((scene_dir / "scene.toml").read_text())
    data["camera"]["fvo"] = 30.0
    with pytest.raises(SceneError) as caught:
        sushi_prt.Scene.from_dict(data, base_dir=scene_dir)
    assert caught.value.field == "fvo" and caught.value.suggestion == "fov", caught.value

    with pytest.raises(SceneError, match="dict of tables"):
        sushi_prt.Scene.from_dict([("object", [])])
