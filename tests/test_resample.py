"""Resampling sim-mesh vertex data onto a runtime mesh: exact closest points, exact linear
interpolation, a round trip that sees lost detail, the front of a two-sided sheet, and speed."""

from __future__ import annotations

import time

import numpy as np
import pytest
from conftest import grid_plane, icosphere
from tolerances import RESAMPLE as TOL

from sushi_prt.base.errors import InputError
from sushi_prt.surface.resample import ResampleReport, closest_points, resample_vertex_data


def torus(major_sections=48, minor_sections=24):
    import trimesh

    mesh = trimesh.creation.torus(1.0, 0.3, major_sections, minor_sections)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def brute_force(vertices, faces, queries):
    """Distance and point on every triangle, independently of Ericson's test: the projection onto
    the plane when it falls inside, else the nearest of the three edges. Returns (Q,), (Q, 3)."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))  # (F, 3)
    n = np.cross(b - a, c - a)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    best_d, best_p = [], []
    for q in queries:
        proj = q - np.einsum("fi,fi->f", q - a, n)[:, None] * n  # (F, 3)
        inside = np.ones(len(a), dtype=bool)
        for p0, p1 in ((a, b), (b, c), (c, a)):
            inside &= np.einsum("fi,fi->f", np.cross(p1 - p0, proj - p0), n) >= 0
        cand_p = [np.where(inside[:, None], proj, np.inf)]
        for p0, p1 in ((a, b), (b, c), (c, a)):
            e = p1 - p0
            t = np.clip(np.einsum("fi,fi->f", q - p0, e) / np.einsum("fi,fi->f", e, e), 0, 1)
            cand_p.append(p0 + t[:, None] * e)
        cand_p = np.stack(cand_p)  # (4, F, 3)
        d = np.linalg.norm(cand_p - q, axis=2)
        i = np.unravel_index(np.argmin(d), d.shape)
        best_d.append(d[i])
        best_p.append(cand_p[i])
    return np.array(best_d), np.array(best_p)


def near_surface_queries(vertices, faces, count, rng, spread):
    """Points on random triangles pushed off the surface by up to ``spread``, plus a few far."""
    f = faces[rng.integers(len(faces), size=count)]
    w = rng.dirichlet(np.ones(3), size=count)
    on = np.einsum("qk,qki->qi", w, vertices[f])
    near = on + rng.normal(scale=spread, size=on.shape)
    far = rng.normal(scale=3.0, size=(count // 10, 3))
    return np.concatenate([near, far])


def torus_on_floor():
    """A fine torus above two big floor triangles: triangle sizes spanning 100x."""
    v, f = torus()
    floor = np.array([[-3.0, -0.5, -3.0], [3.0, -0.5, -3.0], [3.0, -0.5, 3.0], [-3.0, -0.5, 3.0]])
    quad = np.array([[0, 2, 1], [0, 3, 2]]) + len(v)
    return np.concatenate([v, floor]), np.concatenate([f, quad])


@pytest.mark.parametrize("shape", ["icosphere", "torus", "torus_on_floor"])
def test_closest_points_match_brute_force(shape):
    rng = np.random.default_rng(1)
    v, f = {"icosphere": lambda: icosphere(2), "torus": torus, "torus_on_floor": torus_on_floor}[
        shape
    ]()
    q = near_surface_queries(v, f, 300, rng, spread=0.05)
    hit = closest_points(v, f, q)
    ref_d, ref_p = brute_force(v, f, q)
    err_d = np.abs(hit.distance - ref_d).max()
    err_p = np.linalg.norm(hit.point - ref_p, axis=1).max()
    assert err_d < TOL["closest"], f"distance error {err_d:.3e} vs tolerance {TOL['closest']}"
    assert err_p < TOL["closest"], f"point error {err_p:.3e} vs tolerance {TOL['closest']}"
    # the reported face and barycentric weights describe the reported point
    recon = np.einsum("qk,qki->qi", hit.barycentric, v[f[hit.face]])
    assert np.abs(recon - hit.point).max() < TOL["closest"]
    assert np.all(hit.barycentric >= 0) and np.allclose(hit.barycentric.sum(axis=1), 1.0)
    assert hit.face.dtype == np.int64 and hit.face.shape == (len(q),)
    # with normals the answer stays within the normal window of the nearest distance
    steered = closest_points(v, f, q, normals=rng.normal(size=q.shape))
    window = (1 + 1e-3) * ref_d + 1e-9 * np.linalg.norm(np.ptp(v, axis=0)) + TOL["closest"]
    assert np.all(steered.distance <= window)


def test_points_on_vertices_edges_and_faces():
    v, f = torus()
    edges = 0.5 * (v[f[:, 0]] + v[f[:, 1]])
    centroids = v[f].mean(axis=1)
    for name, q in (("vertices", v), ("edges", edges), ("faces", centroids)):
        hit = closest_points(v, f, q)
        d_max = hit.distance.max()
        p_err = np.abs(hit.point - q).max()
        assert d_max < TOL["on_surface"], f"{name}: distance {d_max:.3e}"
        assert p_err < TOL["on_surface"], f"{name}: point error {p_err:.3e}"
    hit = closest_points(v, f, centroids)
    np.testing.assert_array_equal(hit.face, np.arange(len(f)))
    np.testing.assert_allclose(hit.barycentric, 1 / 3, atol=1e-12)


def random_plane_mesh(count, rng, size=2.0):
    """A Delaunay triangulation of random points plus the corners of the square y = 0."""
    from scipy.spatial import Delaunay

    h = size / 2
    xz = np.concatenate([[[-h, -h], [h, -h], [h, h], [-h, h]], rng.uniform(-h, h, (count, 2))])
    faces = Delaunay(xz).simplices
    return np.stack([xz[:, 0], np.zeros(len(xz)), xz[:, 1]], axis=1), faces


def test_linear_function_is_resampled_exactly():
    rng = np.random.default_rng(2)
    rotation, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    sim_v, sim_f = grid_plane(2.0, 40)
    run_v, run_f = random_plane_mesh(30, rng)
    sim_v, run_v = sim_v @ rotation.T + 0.5, run_v @ rotation.T + 0.5
    A, b = rng.normal(size=(2, 4, 3)), rng.normal(size=(2, 4))
    sim_values = np.einsum("ijk,vk->vij", A, sim_v) + b  # (V, 2, 4)
    expected = np.einsum("ijk,vk->vij", A, run_v) + b
    values, report = resample_vertex_data(sim_v, sim_f, sim_values, run_v, runtime_faces=run_f)
    assert values.shape == (len(run_v), 2, 4)
    err = np.abs(values - expected).max()
    assert err < TOL["linear"], f"linear resample error {err:.3e} vs {TOL['linear']}"
    # same surface: the round trip is exact too, and every runtime vertex lies on the sim mesh
    assert report.round_trip_rms < TOL["linear"], f"round trip {report.round_trip_rms:.3e}"
    assert report.distance_max < TOL["linear"]


def sphere_function(points, frequency):
    x, y, z = points.T
    return np.stack([z, np.sin(frequency * x) * np.cos(frequency * y)], axis=1)


def test_round_trip_sees_lost_detail():
    sim_v, sim_f = icosphere(4)  # 5120 faces
    run_v, run_f = icosphere(3)  # 1280 faces; its vertices are also vertices of the fine one
    run_n = run_v / np.linalg.norm(run_v, axis=1, keepdims=True)
    rms = {}
    for name, frequency in (("smooth", None), ("detail", 12.0)):
        values = sphere_function(sim_v, frequency or 0.0)[:, 0 if frequency is None else 1]
        _, report = resample_vertex_data(sim_v, sim_f, values, run_v, run_n, run_f)
        rms[name] = report.round_trip_rms
    print(f"round_trip_rms: smooth {rms['smooth']:.3e}, detail {rms['detail']:.3e}")
    assert rms["smooth"] < TOL["smooth_round_trip"], f"smooth {rms['smooth']:.3e}"
    assert rms["detail"] > 10 * rms["smooth"], f"detail {rms['detail']:.3e} vs {rms['smooth']:.3e}"
    assert rms["detail"] > 0.1, f"detail {rms['detail']:.3e}"
    # nested icospheres: the coarse vertices lie on the fine mesh, normals nearly agree
    assert report.distance_max < TOL["on_surface"] and report.normal_deviation_max_deg < 1.0
    assert report.relative_distance_max == pytest.approx(report.distance_max / np.sqrt(12))


def two_sided_sheet():
    """Front layer (+y, value +1) and back layer (-y, value -1) on the same positions, with
    their own vertices; back faces listed first."""
    v, f = grid_plane(2.0, 6)
    vertices = np.concatenate([v, v])
    faces = np.concatenate([f[:, ::-1] + len(v), f])
    values = np.concatenate([np.ones(len(v)), -np.ones(len(v))])
    return vertices, faces, values


def test_normal_rule_picks_the_front_of_a_two_sided_sheet():
    rng = np.random.default_rng(3)
    vertices, faces, values = two_sided_sheet()
    q = np.stack([rng.uniform(-1, 1, 50), np.zeros(50), rng.uniform(-1, 1, 50)], axis=1)
    q[:10, 1] = 1e-4  # just above the sheet: both layers within the normal window
    up = np.tile([0.0, 1.0, 0.0], (len(q), 1))
    front, report = resample_vertex_data(vertices, faces, values, q, up)
    back, _ = resample_vertex_data(vertices, faces, values, q, -up)
    np.testing.assert_allclose(front, 1.0, atol=TOL["on_surface"])
    np.testing.assert_allclose(back, -1.0, atol=TOL["on_surface"])
    assert report.normal_deviation_max_deg < 1e-6
    # without normals the layers tie up to rounding: either value may come back
    plain, report = resample_vertex_data(vertices, faces, values, q)
    np.testing.assert_allclose(np.abs(plain), 1.0, atol=TOL["on_surface"])
    assert report.normal_deviation_max_deg is None and report.round_trip_rms is None


def test_report_to_dict_and_summary():
    import json

    v, f = icosphere(2)
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    _, report = resample_vertex_data(v, f, v[:, 0], v, n, f)
    data = json.loads(json.dumps(report.to_dict()))
    assert set(data) == set(ResampleReport.__dataclass_fields__)
    assert data["round_trip_rms"] < 1e-12 and data["distance_max"] < 1e-12
    line = report.summary()
    assert "\n" not in line and "round-trip" in line and "normal deviation" in line


@pytest.mark.parametrize(
    "field", ["sim_vertices", "sim_values", "runtime_vertices", "runtime_normals"]
)
def test_non_finite_input_is_named(field):
    v, f = icosphere(1)
    args = {
        "sim_vertices": v.copy(),
        "sim_faces": f,
        "sim_values": v[:, 0].copy(),
        "runtime_vertices": v.copy(),
        "runtime_normals": v.copy(),
    }
    args[field][3] = np.nan
    with pytest.raises(ValueError, match=field):
        resample_vertex_data(**args)


def test_bad_shapes_and_indices_are_refused():
    v, f = icosphere(1)
    with pytest.raises(InputError, match="faces"):
        closest_points(v, f + len(v), v)
    with pytest.raises(InputError, match="queries"):
        closest_points(v, f, v[:, :2])
    with pytest.raises(InputError, match="normals"):
        closest_points(v, f, v, normals=v[:5])
    with pytest.raises(InputError, match="sim_values"):
        resample_vertex_data(v, f, np.ones(len(v) - 1), v)
    with pytest.raises(InputError, match="queries"):
        closest_points(v, f, np.array([[np.inf, 0, 0]]))


def test_degenerate_triangles_are_handled():
    rng = np.random.default_rng(4)
    v, f = icosphere(1)
    # a zero-area sliver (collinear corners) and a point triangle, far from the sphere
    extra = np.array([[3.0, 0, 0], [4.0, 0, 0], [5.0, 0, 0], [0, 3.0, 0]])
    vertices = np.concatenate([v, extra])
    k = len(v)
    faces = np.concatenate([f, [[k, k + 1, k + 2], [k + 3, k + 3, k + 3]]])
    q = np.concatenate([rng.normal(size=(50, 3)), [[4.5, 0.2, 0.0], [0.0, 3.1, 0.0]]])
    hit = closest_points(vertices, faces, q)
    assert np.all(np.isfinite(hit.point)) and np.all(np.isfinite(hit.barycentric))
    np.testing.assert_allclose(hit.point[-2:], [[4.5, 0, 0], [0, 3.0, 0]], atol=1e-12)
    np.testing.assert_allclose(hit.distance[-2:], [0.2, 0.1], atol=1e-12)


def test_empty_queries():
    v, f = icosphere(1)
    hit = closest_points(v, f, np.zeros((0, 3)))
    assert hit.face.shape == (0,) and hit.barycentric.shape == (0, 3)


def test_large_mesh_is_fast():
    sim_v, sim_f = torus(250, 100)  # 50 000 triangles
    run_v, run_f = torus(125, 80)  # 10 000 vertices
    assert len(sim_f) == 50_000 and len(run_v) == 10_000
    from sushi_prt.base.mesh import vertex_normals

    run_n = vertex_normals(run_v, run_f)
    values = np.random.default_rng(5).normal(size=(len(sim_v), 9))
    start = time.perf_counter()
    out, report = resample_vertex_data(sim_v, sim_f, values, run_v, run_n, run_f)
    seconds = time.perf_counter() - start
    print(f"50k triangles, 10k queries with round trip: {seconds:.2f} s; {report.summary()}")
    assert out.shape == (10_000, 9)
    assert seconds < TOL["seconds"], f"{seconds:.2f} s vs {TOL['seconds']} s"
