"""Mesh input: file order kept, normals and colours read, bad input refused or repaired."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from conftest import grid_plane, icosphere
from tolerances import MESH as TOL

import sushi_prt
from sushi_prt.baking.plan import plan_simulation
from sushi_prt.baking.runner import run_unit
from sushi_prt.baking.units import SimulationUnit, UnitResult
from sushi_prt.base.errors import InputError
from sushi_prt.base.mesh import MeshData, is_self_occlusion_free, load_mesh, vertex_normals


def write_ply(path, vertices, faces, normals=None, colors=None):
    header = [
        "ply",
        "format ascii 1.0",
        f"element vertex {len(vertices)}",
        "property float x",
        "property float y",
        "property float z",
    ]
    if normals is not None:
        header += ["property float nx", "property float ny", "property float nz"]
    if colors is not None:
        header += ["property uchar red", "property uchar green", "property uchar blue"]
    header += [f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    rows = []
    for k, v in enumerate(vertices):
        row = list(v) + (list(normals[k]) if normals is not None else [])
        row += list(colors[k]) if colors is not None else []
        rows.append(" ".join(str(x) for x in row))
    rows += [" ".join(str(x) for x in [len(f), *f]) for f in faces]
    path.write_text("\n".join(header + rows) + "\n")


def test_ply_keeps_order_normals_and_colours(tmp_path):
    rng = np.random.default_rng(0)
    v = rng.normal(size=(6, 3))
    n = rng.normal(size=(6, 3))
    c = rng.integers(0, 256, size=(6, 3))
    f = np.array([[5, 0, 3], [1, 2, 4], [3, 4, 5]])
    write_ply(tmp_path / "m.ply", v, f, normals=n, colors=c)
    mesh = load_mesh(tmp_path / "m.ply")
    np.testing.assert_allclose(mesh.vertices, v, rtol=TOL["ply_float32"])
    np.testing.assert_array_equal(mesh.faces, f)
    np.testing.assert_allclose(mesh.normals, n, rtol=TOL["ply_float32"])
    import colour

    np.testing.assert_allclose(
        mesh.colors, colour.cctf_decoding(c / 255, function="sRGB"), rtol=TOL["ply_float32"]
    )


def test_ply_quads_are_split(tmp_path):
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1]], float)
    write_ply(tmp_path / "q.ply", v, [[0, 3, 2, 1]])
    mesh = load_mesh(tmp_path / "q.ply")
    assert mesh.faces.shape == (2, 3) and len(mesh.vertices) == 4


def test_obj_keeps_order_and_reports_a_vertex_count_change(tmp_path, caplog):
    (tmp_path / "plain.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 9 9 9\nf 3 2 1\n")
    mesh = load_mesh(tmp_path / "plain.obj")
    np.testing.assert_array_equal(mesh.vertices[3], [9, 9, 9])
    np.testing.assert_array_equal(mesh.faces, [[2, 1, 0]])
    text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 9 9 9\nvn 0 0 1\nf 3//1 2//1 1//1\n"
    (tmp_path / "normals.obj").write_text(text)
    with caplog.at_level(logging.WARNING):
        mesh = load_mesh(tmp_path / "normals.obj")
    assert len(mesh.vertices) == 3
    assert any("4 vertices in the file, 3 after loading" in r.message for r in caplog.records)


def test_bad_meshes_are_refused_with_the_file_named(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_mesh(tmp_path / "missing.ply")
    (tmp_path / "bad.ply").write_text("ply\nformat ascii 1.0\nelement vertex 1\nend_header\n1 2\n")
    with pytest.raises(InputError) as err:
        load_mesh(tmp_path / "bad.ply")
    assert err.value.file.endswith("bad.ply")
    with pytest.raises(InputError, match="non-finite"):
        MeshData.from_arrays([[0, 0, 0], [np.nan, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    with pytest.raises(InputError, match="face indices"):
        MeshData.from_arrays([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 3]])
    (tmp_path / "m.stl").write_text("solid")
    with pytest.raises(InputError, match="unsupported mesh format"):
        load_mesh(tmp_path / "m.stl")


def test_zero_and_nan_normals_are_repaired_from_the_faces(caplog):
    v, f = grid_plane(1.0, 2)
    normals = np.tile([0.0, 1.0, 0.0], (len(v), 1))
    normals[0] = 0.0
    normals[1] = np.nan
    scene = sushi_prt.Scene()
    scene.add_object(
        "plane", mesh=MeshData.from_arrays(v, f, normals=normals), shader="PrtReceiver0 SHOrder(2)"
    )
    with caplog.at_level(logging.WARNING):
        t = sushi_prt.bake(scene).transfer("plane", 0)
    assert np.all(np.isfinite(t))
    np.testing.assert_allclose(t[0], t[4], atol=TOL["repaired_normal"])  # = the face normal's
    assert any("2 vertex normals" in r.message for r in caplog.records)


def test_convexity_test():
    v, f = icosphere(2)
    assert is_self_occlusion_free(v, f)
    assert not is_self_occlusion_free(v, f[:, ::-1])  # inward-facing sphere sees itself
    assert is_self_occlusion_free(*grid_plane())
    import trimesh

    torus = trimesh.creation.torus(1.0, 0.3)
    assert not is_self_occlusion_free(np.asarray(torus.vertices), np.asarray(torus.faces))
    n = vertex_normals(v, f)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, rtol=1e-12)


def test_simulation_units_serialise_and_give_the_same_result(tmp_path):
    import trimesh

    scene = sushi_prt.Scene()
    torus = trimesh.creation.torus(0.8, 0.3, major_sections=16, minor_sections=8)
    scene.add_object("torus", mesh=(torus.vertices, torus.faces), shader="PrtReceiver0 Rays(64)")
    (unit,) = plan_simulation(scene, 0).receivers[0].sets["vertex"].units
    np.savez(tmp_path / "unit.npz", **unit.to_arrays())
    with np.load(tmp_path / "unit.npz") as data:
        again = SimulationUnit.from_arrays(dict(data))
    a, b = run_unit(unit), run_unit(again)
    np.savez(tmp_path / "result.npz", **b.to_arrays())
    with np.load(tmp_path / "result.npz") as data:
        b = UnitResult.from_arrays(dict(data))
    np.testing.assert_array_equal(a.values, b.values)
    assert a.rays_traced == b.rays_traced == len(torus.vertices) * 64
