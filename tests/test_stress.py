"""Numerical stress tests: SH at the limits of float32, degenerate geometry, extreme scales,
large ray counts and chunking.

The default run stays fast (well under a minute); ``@pytest.mark.slow`` versions push the same
checks further (``pytest -m slow tests/test_stress.py``). Every bake here checks every output
array with ``np.isfinite``; every degenerate case either takes a documented repair
(:mod:`sushi_prt.base.mesh`, :mod:`sushi_prt.surface.samples`) or raises an
:class:`InputError` naming the problem. Tolerances are in ``tests/tolerances.py`` (``STRESS``,
with their origins); failure messages print both numbers.

Two defects this suite found are fixed and guarded here: float32 per-lane accumulation drifted
by 1.6e-4 of the DC coefficient at 2^20 rays per point (now Kahan-compensated), and bounces
gathered nothing from a mirrored (det < 0) shape (``world_shape`` now reverses its winding).
"""

from __future__ import annotations

import logging

import numpy as np
import pytest
import trimesh
from conftest import grid_plane, icosphere
from scipy.spatial import transform as spatial_transform
from tolerances import STRESS as TOL

import sushi_prt
from sushi_prt.base.errors import InputError
from sushi_prt.base.mesh import MeshData, degenerate_faces, vertex_normals
from sushi_prt.sh import SH_MAX_ORDER, eval_basis, eval_basis_drjit, rotation_matrix

Y00 = 0.5 / np.sqrt(np.pi)  # DC transfer of an unoccluded white point
HEADER = "PrtReceiver0 SHOrder(3) Rays(64)"


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _special_directions() -> np.ndarray:
    """Poles, equator, and near-zero, denormal and negative-zero components, float64 (N, 3)."""
    phis = np.linspace(0.0, 2.0 * np.pi, 16, endpoint=False)
    equator = np.stack([np.cos(phis), np.sin(phis), np.zeros_like(phis)], axis=-1)
    tiny = []
    for eps in (1e-45, -1e-45, 1e-38, -1e-38, 1e-30, -0.0, 0.0):
        tiny += [[eps, 0.0, 1.0], [0.0, eps, -1.0], [eps, eps, 1.0], [1.0, eps, -0.0]]
        tiny += [[eps, 1.0, eps], [-0.0, -0.0, -1.0], [np.sqrt(0.5), -np.sqrt(0.5), eps]]
    poles = [[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [-0.0, 0.0, 1.0], [0.0, -0.0, -1.0]]
    out = np.concatenate([np.array(poles), equator, np.array(tiny)])
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def _transfer_arrays(result: sushi_prt.BakeResult) -> dict[str, np.ndarray]:
    """Every numeric output array of a bake, by a readable name."""
    arrays = {}
    for (name, index), ts in result.sets.items():
        arrays[f"{name}.prt{index}.transfer"] = ts.transfer
        for key, value in (ts.layout or {}).items():
            if np.issubdtype(np.asarray(value).dtype, np.number):
                arrays[f"{name}.prt{index}.{key}"] = np.asarray(value)
    return arrays


def _bake_finite(scene: sushi_prt.Scene, **kwargs) -> sushi_prt.BakeResult:
    result = sushi_prt.bake(scene, **kwargs)
    assert result.sets, "the bake produced no transfer set"
    for name, array in _transfer_arrays(result).items():
        bad = int((~np.isfinite(array)).sum())
        assert bad == 0, f"{name}: {bad} non-finite values of {array.size}"
    return result


def _plane_with_ball(vertices, faces, header=HEADER, ball_header="PrtBlocker0", **kw):
    """A receiver mesh with a small ball blocker above the origin."""
    scene = sushi_prt.Scene()
    mesh = vertices if isinstance(vertices, MeshData) else MeshData.from_arrays(vertices, faces)
    scene.add_object("receiver", mesh=mesh, shader=header, **kw)
    bv, bf = icosphere(1, 0.3, (0.0, 0.5, 0.0))
    scene.add_object("ball", mesh=(bv, bf), shader=ball_header)
    return scene


def _torus_over_floor(scale: float, rays: int = 256, via_transform: bool = False, header=None):
    """An occluded scene (torus receiver over a floor receiver), scaled as a whole."""
    v, f = grid_plane(2.0, 6)
    torus = trimesh.creation.torus(0.5, 0.2, major_sections=24, minor_sections=12)
    tv = np.asarray(torus.vertices)[:, [0, 2, 1]] + [0.0, 0.35, 0.0]  # ring in the xz plane
    tf = np.asarray(torus.faces)[:, [0, 2, 1]]  # the y/z swap mirrors: restore the winding
    header = header or f"PrtReceiver0 SHOrder(3) Rays({rays})"
    scene = sushi_prt.Scene()
    if via_transform:
        m = np.diag([scale, scale, scale, 1.0])
        scene.add_object("floor", mesh=(v, f), shader=header, transform=m)
        scene.add_object("torus", mesh=(tv, tf), shader=header, transform=m)
    else:
        scene.add_object("floor", mesh=(v * scale, f), shader=header)
        scene.add_object("torus", mesh=(tv * scale, tf), shader=header)
    return scene


# --------------------------------------------------------------------------------------------
# 1. SH evaluation and rotation at order 30, float32 against float64
# --------------------------------------------------------------------------------------------


def test_special_directions_are_what_they_claim():
    d = _special_directions()
    d32 = d.astype(np.float32)
    assert np.any((d32 != 0) & (np.abs(d32) < np.finfo(np.float32).tiny)), "no float32 denormal"
    assert np.any(np.signbit(d32) & (d32 == 0)), "no negative zero"
    assert np.any(np.all(d32 == [0, 0, 1], axis=1)) and np.any(np.all(d32 == [0, 0, -1], axis=1))


def test_numpy_float32_order30_at_special_directions():
    d32 = _special_directions().astype(np.float32)
    y32 = eval_basis(d32, SH_MAX_ORDER)
    y64 = eval_basis(d32.astype(np.float64), SH_MAX_ORDER)  # same inputs, float64 arithmetic
    assert y32.dtype == np.float32
    assert np.all(np.isfinite(y32)), f"{int((~np.isfinite(y32)).sum())} non-finite float32 values"
    err = float(np.abs(y32 - y64).max())
    assert err <= TOL["sh_float32_order30"], (
        f"numpy float32 vs float64 at order 30: max abs {err:.3g} > {TOL['sh_float32_order30']:g}"
    )


def _drjit_basis_error(d64: np.ndarray, order: int) -> tuple[float, int]:
    """Max abs of the kernel's basis (``eval_basis_drjit``, float32) against numpy float64 on
    the same float32 inputs, and the count of non-finite kernel values."""
    from sushi_prt.base.backend import mitsuba

    mi = mitsuba()
    d = mi.Vector3f(*[mi.Float(d64[:, k].astype(np.float32)) for k in range(3)])
    got = np.stack([np.asarray(y, dtype=np.float64) for y in eval_basis_drjit(d, order)], axis=1)
    inputs = np.asarray(d, dtype=np.float64)
    inputs = inputs.T if inputs.shape[0] == 3 and inputs.shape[1] != 3 else inputs
    expected = eval_basis(inputs, order)
    finite = np.isfinite(got)
    return float(np.abs(np.where(finite, got, 0.0) - expected).max()), int((~finite).sum())


def test_drjit_kernel_basis_order30_float32_at_special_directions():
    d = _special_directions()
    for order in (10, 11, SH_MAX_ORDER):  # dr.sh_eval, and the generic recurrence beyond it
        err, bad = _drjit_basis_error(d, order)
        assert bad == 0, f"order {order}: {bad} non-finite values from eval_basis_drjit"
        assert err <= TOL["sh_float32_order30"], (
            f"order {order}: max |eval_basis_drjit (float32) - numpy float64| = {err:.3g} "
            f"> {TOL['sh_float32_order30']:g}"
        )


@pytest.mark.slow
def test_drjit_kernel_basis_order30_many_random_directions():
    rng = np.random.default_rng(7)
    d = np.concatenate([_unit(rng.normal(size=(50_000, 3))), _special_directions()])
    err, bad = _drjit_basis_error(d, SH_MAX_ORDER)
    assert bad == 0 and err <= TOL["sh_float32_order30"], (
        f"{bad} non-finite; max abs {err:.3g} > {TOL['sh_float32_order30']:g}"
    )


def _rotations() -> list[np.ndarray]:
    """Rotations that take directions to and from the poles, and generic ones."""
    out = [
        spatial_transform.Rotation.from_euler("zyz", e).as_matrix()
        for e in ([0.0, np.pi, 0.0], [0.0, np.pi / 2, 0.0], [1.3, 1e-7, -0.4], [0.7, 2.1, -2.9])
    ]
    out.append(np.diag([1.0, -1.0, -1.0]))  # z -> -z exactly
    return out


@pytest.mark.parametrize("coefficient_dtype", [np.float32, np.float64])
def test_float64_rotation_on_float32_coefficients(coefficient_dtype):
    """``rotation_matrix`` is float64; applying it (as float64, or cast to float32) to float32
    coefficients must stay within float32 rounding of the all-float64 result, and the rotated
    function must match at poles, equator and denormal directions."""
    rng = np.random.default_rng(3)
    c64 = rng.normal(size=SH_MAX_ORDER**2)
    c64 /= np.linalg.norm(c64)
    c32 = c64.astype(np.float32)
    d = _special_directions()
    worst = 0.0
    for r in _rotations():
        m = rotation_matrix(r, SH_MAX_ORDER)
        assert m.dtype == np.float64 and np.all(np.isfinite(m))
        exact = m @ c32.astype(np.float64)
        got = m.astype(coefficient_dtype) @ c32
        assert got.dtype == coefficient_dtype and np.all(np.isfinite(got))
        worst = max(worst, float(np.abs(got - exact).max()))
        # the contract Y(R d) . (M c) = Y(d) . c with float32 coefficients, float64 basis
        lhs = eval_basis(d @ r.T, SH_MAX_ORDER) @ got.astype(np.float64)
        rhs = eval_basis(d, SH_MAX_ORDER) @ c32.astype(np.float64)
        contract = float(np.abs(lhs - rhs).max())
        bound = TOL["sh_rotate_contract"]  # ‖Y‖₂ ‖δ‖₂ with δ the float32 rounding of M c
        assert contract <= bound, (
            f"rotation contract with {np.dtype(coefficient_dtype)} M: {contract:.3g} > {bound:g}"
        )
    assert worst <= TOL["sh_rotate_float32"], (
        f"M ({np.dtype(coefficient_dtype)}) @ float32 c vs float64: max abs {worst:.3g} "
        f"> {TOL['sh_rotate_float32']:g}"
    )


# --------------------------------------------------------------------------------------------
# 2. Degenerate geometry: repair or a clear error, never NaN/Inf
# --------------------------------------------------------------------------------------------


def _plane():
    return grid_plane(2.0, 4)


def _zero_area():
    v, f = _plane()
    n = len(v)
    extra = np.array([[0.1, 0.0, 0.1], [0.2, 0.0, 0.2], [0.3, 0.0, 0.3]])  # collinear
    faces = np.vstack([f, [[0, 0, 1], [n, n + 1, n + 2], [5, 6, 5]]])  # repeated indices too
    return np.vstack([v, extra]), faces


def _needle():
    v, f = _plane()
    n = len(v)
    extra = np.array([[0.1, 0.0, 0.1], [0.9, 0.0, 0.1], [0.5, 0.0, 0.1 + 1e-9]])  # 8e8 : 1
    return np.vstack([v, extra]), np.vstack([f, [[n, n + 2, n + 1]]])


def _duplicated():
    v, f = _plane()
    faces = f.copy()
    faces[::2] += len(v)  # every other face uses a coincident copy of its vertices
    return np.vstack([v, v]), faces


def _unreferenced():
    v, f = _plane()
    return np.vstack([v, [[5.0, 5.0, 5.0], [0.0, 0.0, 0.0], [0.0, 0.4, 0.0]]]), f


def _non_manifold():
    v, f = _plane()
    n = len(v)
    a, b = f[0][0], f[0][1]
    extra = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    return np.vstack([v, extra]), np.vstack([f, [[a, b, n], [b, a, n + 1]]])  # 4 faces, 1 edge


@pytest.mark.parametrize(
    "build",
    [_zero_area, _needle, _duplicated, _unreferenced, _non_manifold],
    ids=["zero_area", "needle", "duplicated_vertices", "unreferenced_vertices", "non_manifold"],
)
def test_degenerate_receivers_bake_finite(build):
    v, f = build()
    result = _bake_finite(_plane_with_ball(v, f))
    t = result.transfer("receiver", 0)
    assert t.shape == (len(v), 1, 9)
    normals = vertex_normals(v, f)
    unused = np.linalg.norm(normals, axis=1) == 0
    assert np.all(t[unused] == 0), "vertices without a proper triangle must get zero transfer"
    assert np.all(t[~unused, 0, 0] <= Y00 + TOL["graze_dc"]), "DC above the unoccluded value"


def test_collinear_triangle_cannot_tilt_a_vertex_normal():
    """Repair in mesh.vertex_normals: a triangle that is collinear up to rounding has a noise
    cross product; it must not give its middle vertex a normal (or flip a shared one)."""
    r = spatial_transform.Rotation.from_euler("xyz", [0.3, 0.7, 1.1]).as_matrix()
    base = np.array([[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1.0]])
    noisy = 0
    for k in range(50):
        a, b = 0.1 + 0.8 * ((k * 0.618) % 1), 0.1 + 0.8 * ((k * 0.414) % 1)
        extra = np.array([[0.3 * a, 0, 0.3 * b], [0.7 * a, 0, 0.7 * b], [a, 0, b]])
        v = np.vstack([base, extra]) @ r.T + [0.37, -1.3, 2.9]
        f = np.array([[0, 2, 1], [0, 3, 2], [4, 6, 5], [0, 5, 1]])  # face 2: collinear
        noisy += bool(np.linalg.norm(np.cross(v[6] - v[4], v[5] - v[4])) > 0)
        assert degenerate_faces(v, f).tolist() == [False, False, True, False]
        n = vertex_normals(v, f)
        assert np.all(n[[4, 6]] == 0), f"case {k}: collinear triangle gave normals {n[[4, 6]]}"
        up = r @ [0.0, 1.0, 0.0]
        assert n[5] @ up > 0.999, f"case {k}: shared vertex normal tilted: {n[5] @ up:.6f}"
    assert noisy > 0, "no case had a rounding-noise cross product: the test tests nothing"


@pytest.mark.parametrize("bad", [0.0, np.nan, np.inf, 1e-300])
def test_zero_and_non_finite_file_normals_are_repaired(bad, caplog):
    v, f = _plane()
    normals = np.tile([0.0, 1.0, 0.0], (len(v), 1))
    normals[[0, 6, 12]] = bad
    mesh = MeshData.from_arrays(v, f, normals=normals)
    with caplog.at_level(logging.WARNING):
        result = _bake_finite(_plane_with_ball(mesh, None))
    assert any("3 vertex normals are zero or not finite" in r.message for r in caplog.records)
    plain = _bake_finite(_plane_with_ball(v, f)).transfer("receiver", 0)
    np.testing.assert_array_equal(result.transfer("receiver", 0), plain)  # face normal = +y


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_positions_raise(bad):
    v, f = _plane()
    v = v.copy()
    v[7, 1] = bad
    with pytest.raises(InputError, match="vertex 7 has a non-finite position"):
        _plane_with_ball(v, f)


@pytest.mark.parametrize("role", ["receiver", "blocker"])
def test_all_faces_degenerate(role):
    """A receiver with no proper triangle is an InputError naming it; such a blocker casts no
    shadow and the bake goes on (also with bounces, where blockers get transfer too)."""
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 0, 0.0]])
    f = np.array([[0, 1, 2], [0, 3, 1], [1, 1, 2]])
    if role == "receiver":
        for faces in (f, np.zeros((0, 3), np.int64)):
            scene = _plane_with_ball(v, faces)
            with pytest.raises(InputError, match="receiver 'receiver' has no triangle of non-zero"):
                sushi_prt.bake(scene)
        return
    for bounces in (1, 2):
        pv, pf = _plane()
        scene = sushi_prt.Scene()
        scene.add_object(
            "plane", mesh=(pv, pf), shader=f"PrtReceiver0 SHOrder(2) Bounces({bounces})"
        )
        scene.add_object("flat", mesh=(v + [0, 0.5, 0], f), shader="PrtBlocker0")
        t = _bake_finite(scene).transfer("plane", 0)
        np.testing.assert_allclose(t[:, 0, 0], Y00, rtol=0, atol=TOL["graze_dc"])  # unshadowed


def _scale_change(a: sushi_prt.BakeResult, b: sushi_prt.BakeResult) -> tuple[float, float]:
    diffs = [np.abs(a.transfer(n) - b.transfer(n)) for n in ("floor", "torus")]
    return max(float(d.max()) for d in diffs), max(float(d.mean()) for d in diffs)


def _check_scales(scales, **kw):
    reference = _bake_finite(_torus_over_floor(1.0, **kw))
    dc = reference.transfer("torus")[:, 0, 0]
    assert dc.min() < 0.5 * Y00, "the test scene must be occluded"
    for scale in scales:
        worst, mean = _scale_change(_bake_finite(_torus_over_floor(scale, **kw)), reference)
        assert worst <= TOL["scale_max_abs"] and mean <= TOL["scale_mean_abs"], (
            f"scale {scale:g} vs 1: max abs {worst:.3g} (tol {TOL['scale_max_abs']:g}), "
            f"mean abs {mean:.3g} (tol {TOL['scale_mean_abs']:g})"
        )


def test_transfer_is_scale_invariant():
    _check_scales([1e-4, 1e4])


@pytest.mark.slow
def test_transfer_is_scale_invariant_extended():
    _check_scales([1e-4, 1e-3, 1e-2, 1e2, 1e3, 1e4], rays=1024)
    _check_scales([1e-4, 1e4], via_transform=True)


@pytest.mark.parametrize("gap", [1e-6, -1e-6, 1e-3])
def test_nearly_coplanar_planes_stay_in_range(gap):
    """A blocker plane 1e-6 above (or below) a receiver plane. Measured: at |gap| = 1e-6 the
    blocker lies inside the ray-origin lift (1e-4 x edge = 5e-5) and is not seen (DC = the
    unoccluded value, a documented limit of the lift); at 1e-3 the receiver is fully covered."""
    v, f = _plane()
    scene = sushi_prt.Scene()
    scene.add_object("receiver", mesh=(v, f), shader=HEADER)
    scene.add_object("blocker", mesh=(v * 1.5 + [0.0, gap, 0.0], f), shader="PrtBlocker0")
    dc = _bake_finite(scene).transfer("receiver")[:, 0, 0]
    assert dc.min() >= -TOL["graze_dc"] and dc.max() <= Y00 + TOL["graze_dc"], (dc.min(), dc.max())
    if gap == 1e-3:
        assert dc.max() <= TOL["graze_dc"], f"covered receiver: DC {dc.max():.3g}"


@pytest.mark.parametrize("tilt", [1e-3, 1e-7, 0.0])
def test_normals_almost_tangent_to_the_surface(tilt):
    """File normals almost in the plane of the receiver itself: half the hemisphere lies below
    the plane and is blocked by the receiver (and the floor under it)."""
    v, f = _plane()
    normals = np.tile(_unit(np.array([1.0, tilt, 0.0])), (len(v), 1))
    scene = _plane_with_ball(MeshData.from_arrays(v, f, normals=normals), None)
    floor_v, floor_f = grid_plane(4.0, 2, y=-1e-3)
    scene.add_object("floor", mesh=(floor_v, floor_f), shader="PrtBlocker0")
    dc = _bake_finite(scene).transfer("receiver")[:, 0, 0]
    assert dc.min() >= -TOL["graze_dc"] and dc.max() <= Y00 + TOL["graze_dc"], (dc.min(), dc.max())


def _mirror_pair(mesh, centre=(0.0, 0.0, 0.0)):
    """``(object vertices, faces, world_from_object)`` with det < 0 whose world geometry is
    exactly ``mesh`` (positions, vertex order and normals), but with reversed world winding."""
    v, f = mesh
    m = np.diag([-1.0, 1.0, 1.0, 1.0])
    t = np.eye(4)
    t[:3, 3] = centre
    return (np.asarray(v) - centre) * [-1.0, 1.0, 1.0], np.asarray(f)[:, ::-1], t @ m


def _mirror_scene(mirror_receiver: bool, mirror_blocker: bool, bounces: int = 1):
    v, f = grid_plane(2.0, 6)
    bv, bf = icosphere(2, 0.4, (0.1, 0.5, 0.0))
    header = f"PrtReceiver0 SHOrder(3) Rays(256) Bounces({bounces})"
    scene = sushi_prt.Scene()
    if mirror_receiver:
        ov, of, m = _mirror_pair((v, f))
        scene.add_object("floor", mesh=(ov, of), shader=header, transform=m)
    else:
        scene.add_object("floor", mesh=(v, f), shader=header)
    if mirror_blocker:
        ov, of, m = _mirror_pair((bv, bf), centre=(0.1, 0.5, 0.0))
        scene.add_object("ball", mesh=(ov, of), shader="PrtBlocker0", transform=m)
    else:
        scene.add_object("ball", mesh=(bv, bf), shader="PrtBlocker0")
    return scene


def test_mirrored_transforms_direct_pass():
    """Negative determinant: normals follow the inverse transpose, so a mirrored copy of the
    same world geometry gives the same direct transfer, receiver or blocker mirrored (the same
    rays; on this machine the same bits), within the estimator's noise (``TOL``)."""
    plain = _bake_finite(_mirror_scene(False, False)).transfer("floor")
    for receiver, blocker in [(True, False), (False, True), (True, True)]:
        got = _bake_finite(_mirror_scene(receiver, blocker)).transfer("floor")
        err = float(np.abs(got - plain).max())
        assert err <= TOL["mirror_direct"], (
            f"mirrored receiver={receiver} blocker={blocker}: max abs {err:.3g} "
            f"> {TOL['mirror_direct']:.3g}"
        )


def test_mirrored_blocker_reflects_in_bounces():
    """A mirrored blocker reflects like the plain one: the bounce parts differ only where
    rounding flips a grazing ray near the ball, within the bounce estimate's seed-to-seed noise
    (``TOL``); a blocker that reflected nothing would lose the whole bounce part."""
    direct = _bake_finite(_mirror_scene(False, False, 1)).transfer("floor")
    plain = _bake_finite(_mirror_scene(False, False, 2)).transfer("floor") - direct
    mirrored = _bake_finite(_mirror_scene(False, True, 2)).transfer("floor") - direct
    assert plain[:, 0, 0].max() > 2 * TOL["mirror_bounce"], (
        f"the bounce part (DC max {plain[:, 0, 0].max():.3g}) must stand well above the "
        f"tolerance {TOL['mirror_bounce']:.3g}, or the test tests nothing"
    )
    err = float(np.abs(mirrored - plain).max())
    assert err <= TOL["mirror_bounce"], (
        f"bounce part, mirrored vs plain blocker: max abs {err:.3g} > {TOL['mirror_bounce']:.3g}; "
        f"plain DC max "
        f"{plain[:, 0, 0].max():.3g}, mirrored DC max {mirrored[:, 0, 0].max():.3g}"
    )


def _uv_plane_with_degenerate_uvs(all_degenerate: bool):
    v, f = grid_plane(2.0, 4)
    uvs = np.stack([v[:, 0] / 2.0 + 0.5, 0.5 - v[:, 2] / 2.0], axis=1)
    if all_degenerate:
        return MeshData.from_arrays(v, f, uvs=np.full_like(uvs, 0.5))
    n = len(v)
    extra = np.array([[0.1, 0.0, 0.1], [0.3, 0.0, 0.1], [0.2, 0.0, 0.3]])  # a real triangle
    extra_uv = np.array([[0.25, 0.25], [0.25, 0.25], [0.25, 0.25]])  # ... with one UV point
    uvs = uvs.copy()
    uvs[6] = uvs[7]  # two plane triangles collapse to a UV segment
    return MeshData.from_arrays(
        np.vstack([v, extra]), np.vstack([f, [[n, n + 2, n + 1]]]), uvs=np.vstack([uvs, extra_uv])
    )


def test_texel_targets_with_degenerate_uv_triangles(caplog):
    mesh = _uv_plane_with_degenerate_uvs(False)
    header = 'PrtReceiver0 SHOrder(2) Rays(64) TexTargets("t")'
    with caplog.at_level(logging.WARNING):
        result = _bake_finite(_plane_with_ball(mesh, None, header=header, texel_resolution=16))
    assert any("have zero area in texture space" in r.message for r in caplog.records)
    assert result.transfer("receiver").shape[0] > 0
    with pytest.raises(InputError, match="no texel of its 16x16 layout is covered"):
        sushi_prt.bake(
            _plane_with_ball(
                _uv_plane_with_degenerate_uvs(True), None, header=header, texel_resolution=16
            )
        )


# --------------------------------------------------------------------------------------------
# 3. Large ray counts: float32 accumulation against a float64 sum of the same rays
# --------------------------------------------------------------------------------------------


def _drift_case(rays: int, order: int = 3, points=slice(3, 6), seed: int = 0):
    """Kernel estimate and a float64 reference over exactly the kernel's rays for a few points
    of an occluded scene: ``(kernel (P, n²), reference (P, n²))``.

    The rays come from the integrator's own ray generator (``ray_lanes``), evaluated for many
    loop iterations per launch with the iteration index as a variable (``packet_rays`` builds
    one kernel per iteration, too slow for 2^20 rays); :func:`test_batched_rays_are_packet_rays`
    checks that both give the same bits.
    """
    from sushi_prt.baking.plan import plan_simulation
    from sushi_prt.baking.runner import make_integrator
    from sushi_prt.base.backend import mitsuba
    from sushi_prt.base.mitsuba_scene import mitsuba_scene

    mi = mitsuba()
    import drjit as dr

    from mitsuba_plugins.prt_transfer import LANES_PER_POINT

    scene, unit = _drift_scene(rays, order)
    plan = plan_simulation(scene, 0)
    mscene = mitsuba_scene(plan.shapes)
    integrator = make_integrator(order, rays, seed)
    args = [np.asarray(a)[points] for a in (unit.positions, unit.normals, unit.point_ids)]
    offsets = unit.offsets[points]
    kernel = integrator.occluded_projection(mscene, *args, offsets, stream=unit.stream)

    count, lanes_per = len(args[0]), LANES_PER_POINT
    iterations = -(-rays // lanes_per)
    block = max(1, min(iterations, (1 << 20) // (count * lanes_per)))
    tiled = [np.concatenate([a] * block) for a in (*args, offsets)]
    lanes = integrator.ray_lanes(*tiled, stream=unit.stream)
    relative = dr.arange(mi.UInt32, block * count * lanes_per) // (count * lanes_per)
    point_of_lane = (np.arange(block * count * lanes_per) // lanes_per) % count
    total = np.zeros((count, order * order))
    for start in range(0, iterations, block):
        i = relative + dr.opaque(mi.UInt32, start)
        ray, active = lanes.ray(i)
        active &= i < iterations
        hit = mscene.ray_test(ray, active) & active
        dr.eval(ray.d, hit)
        hit = np.asarray(hit, dtype=bool)
        d = np.asarray(ray.d, dtype=np.float64)
        d = d.T if d.shape[0] == 3 else d
        np.add.at(total, point_of_lane[hit], eval_basis(d[hit], order))
    return kernel.astype(np.float64), total / rays


def _drift_scene(rays: int, order: int):
    from sushi_prt.baking.plan import plan_simulation

    v, f = grid_plane(2.0, 2)
    scene = sushi_prt.Scene()
    scene.add_object("floor", mesh=(v, f), shader=f"PrtReceiver0 SHOrder({order}) Rays({rays})")
    bv, bf = icosphere(2, 0.4, (0.2, 0.5, 0.1))
    scene.add_object("ball", mesh=(bv, bf), shader="PrtBlocker0")
    (unit,) = plan_simulation(scene, 0).receivers[0].sets["vertex"].units
    return scene, unit


def test_batched_rays_are_packet_rays():
    """The batched reference reproduces the kernel to float32 rounding at 4 096 rays, and at
    48 rays it agrees with ``packet_rays`` on every bit of every direction."""
    from sushi_prt.baking.runner import make_integrator
    from sushi_prt.base.backend import mitsuba

    mi = mitsuba()
    import drjit as dr

    _, unit = _drift_scene(48, 3)
    integrator = make_integrator(3, 48, 0)
    args = (unit.positions[3:6], unit.normals[3:6], unit.point_ids[3:6], unit.offsets[3:6])
    packets = integrator.packet_rays(*args, stream=unit.stream)
    tiled = [np.concatenate([a] * len(packets)) for a in args]
    lanes = integrator.ray_lanes(*tiled, stream=unit.stream)
    ray, _ = lanes.ray(dr.arange(mi.UInt32, len(packets) * 48) // 48)
    batched = np.asarray(ray.d).reshape(3, len(packets), -1)
    for k, (packet, _) in enumerate(packets):
        np.testing.assert_array_equal(batched[:, k], np.asarray(packet.d))
    kernel, reference = _drift_case(4096)
    err = float(np.abs(kernel - reference).max())
    assert err <= TOL["kernel_vs_float64"], (
        f"4 096 rays: kernel vs float64 sum {err:.3g} > {TOL['kernel_vs_float64']:.3g}"
    )


def _check_drift(rays: int) -> None:
    kernel, reference = _drift_case(rays)
    dc = np.abs(reference[:, 0])
    assert dc.min() > 1e-3, f"the points must be occluded: occluded DC {dc}"
    drift = np.abs(kernel - reference).max(axis=1) / dc
    assert drift.max() <= TOL["accumulation_drift"], (
        f"{rays} rays/point: max |kernel - float64| / DC = {drift.max():.3g} "
        f"(per point {np.array2string(drift, precision=3)}) > {TOL['accumulation_drift']:g}; "
        f"DC kernel {kernel[:, 0]}, float64 {reference[:, 0]}"
    )


def test_accumulation_does_not_drift_2_18_rays():
    _check_drift(1 << 18)  # measured: 1.2e-7-1.8e-7 of DC (seeds 0-3)


@pytest.mark.slow
def test_accumulation_does_not_drift_2_20_rays():
    _check_drift(1 << 20)


# --------------------------------------------------------------------------------------------
# 4. Determinism across chunk sizes
# --------------------------------------------------------------------------------------------


def _texel_scene():
    v, f = grid_plane(2.0, 4)
    uvs = np.stack([v[:, 0] / 2.0 + 0.5, 0.5 - v[:, 2] / 2.0], axis=1)
    scene = sushi_prt.Scene()
    scene.add_object(
        "plane",
        mesh=MeshData.from_arrays(v, f, uvs=uvs),
        shader='PrtReceiver0 SHOrder(2) Rays(64) Bounces(2) TexTargets("t")',
        texel_resolution=8,
    )
    bv, bf = icosphere(1, 0.3, (0.0, 0.4, 0.0))
    scene.add_object("ball", mesh=(bv, bf), shader="PrtReceiver0 SHOrder(2) Rays(64) Bounces(2)")
    return scene


def _check_chunking(build, chunks):
    reference = _transfer_arrays(_bake_finite(build()))
    for chunk in chunks:
        got = _transfer_arrays(_bake_finite(build(), chunk_points=chunk))
        assert got.keys() == reference.keys()
        for name, array in reference.items():
            differs = int((got[name] != array).sum())
            assert differs == 0, f"chunk_points={chunk}: {name} differs at {differs} values"


def test_chunk_size_does_not_change_results():
    _check_chunking(lambda: _torus_over_floor(1.0, rays=64), [1, 7, 100])
    _check_chunking(
        lambda: _torus_over_floor(1.0, header="PrtReceiver0 SHOrder(3) Rays(64) Bounces(2)"),
        [13, 64],
    )
    _check_chunking(_texel_scene, [5, 31])


@pytest.mark.slow
def test_chunk_size_does_not_change_results_extended():
    _check_chunking(
        lambda: _torus_over_floor(1.0, header="PrtReceiver0 SHOrder(4) Rays(256) Bounces(3)"),
        [1, 3, 17, 256],
    )
    _check_chunking(_texel_scene, [1, 2, 9, 64])
