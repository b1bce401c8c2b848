"""The transfer simulation against closed forms and an independent brute-force estimate.

Closed forms: the unoccluded clamped-cosine transfer (quadrature of the definition), a point that
sees the sky only through a circular opening (zonal integrals of scipy's Legendre polynomials),
a point enclosed by a blocker (zero). Brute force: uniform random sphere directions with 64x the
rays, float64 accumulation, through Mitsuba's ray_test only.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import annulus, grid_plane, icosphere
from scipy import integrate, special
from tolerances import TRANSFER as TOL

import sushi_prt
from sushi_prt import sh
from sushi_prt.sh.transfer import unoccluded_transfer

UP_TO_Z = {"rotate_deg": [90, 0, 0]}  # maps the +y plane of grid_plane onto +z


def quadrature_unoccluded(normal: np.ndarray, order: int) -> np.ndarray:
    """(1/π) ∫ Y_i(s) max(n·s, 0) ds by Gauss–Legendre (cos θ) × uniform φ, float64."""
    x, w = np.polynomial.legendre.leggauss(200)
    phi = (np.arange(400) + 0.5) * 2 * np.pi / 400
    ct, ph = np.meshgrid(x, phi, indexing="ij")
    st = np.sqrt(1 - ct**2)
    dirs = np.stack([st * np.cos(ph), st * np.sin(ph), ct], -1).reshape(-1, 3)
    weights = (w[:, None] * np.full(400, 2 * np.pi / 400)).ravel()
    integrand = np.maximum(dirs @ normal, 0.0) * weights
    return sh.eval_basis(dirs, order).T @ integrand / np.pi


def test_unoccluded_plane_is_the_clamped_cosine_exactly():
    scene = sushi_prt.Scene()
    v, f = grid_plane(2.0, 6)
    scene.add_object(
        "plane",
        mesh=(v, f),
        shader="PrtReceiver0 SHOrder(6) Rays(64)",
        transform={"rotate_deg": [30, 0, 20]},
    )
    result = sushi_prt.bake(scene)
    t = result.transfer("plane", 0)
    assert t.shape == (len(v), 1, 36) and t.dtype == np.float32
    normal = scene.objects["plane"].world_from_object[:3, :3] @ [0.0, 1.0, 0.0]
    expected = quadrature_unoccluded(normal, 6)
    err = np.abs(t[:, 0, :] - expected).max()
    assert err <= TOL["quadrature_200x400"], (
        f"plane transfer vs quadrature: max error {err:.2e} > {TOL['quadrature_200x400']:.1e}"
    )
    # and to float32 rounding against the closed form Â_l Y_lm(n) / π
    closed = sh.convolution_weights(6)[sh.degrees(6)] * sh.eval_basis(normal, 6) / np.pi
    assert np.abs(t[:, 0, :] - closed).max() < TOL["analytic"]
    # L ≡ 1 (L_00 = √(4π)) gives exit radiance 1
    assert abs(float(t[0, 0, 0]) * np.sqrt(4 * np.pi) - 1.0) < TOL["analytic"]
    assert result.stats("plane", 0)["rays_traced"] == 0


def test_convex_object_alone_traces_no_rays(monkeypatch):
    import sushi_prt.baking.passes

    def no_rays(unit):
        raise AssertionError(f"{unit.receiver}: a convex receiver alone must trace no rays")

    monkeypatch.setattr(sushi_prt.baking.passes, "run_unit", no_rays)
    scene = sushi_prt.Scene()
    v, f = icosphere(3)
    scene.add_object("ball", mesh=(v, f), shader="PrtReceiver0 SHOrder(4)")
    result = sushi_prt.bake(scene)
    stats = result.stats("ball", 0)
    assert stats["rays_traced"] == 0 and stats["analytic_points"] == len(v)
    from sushi_prt.base.mesh import vertex_normals

    normals = vertex_normals(v, f)
    assert np.abs(normals - v / np.linalg.norm(v, axis=1, keepdims=True)).max() < 0.01
    expected = unoccluded_transfer(normals, 4)
    assert np.abs(result.transfer("ball", 0)[:, 0] - expected).max() < TOL["analytic"]


def enclosed_scene() -> sushi_prt.Scene:
    """A small patch inside a closed shell: every ray is occluded."""
    scene = sushi_prt.Scene()
    v, f = grid_plane(0.2, 2)
    scene.add_object("patch", mesh=(v, f), shader="PrtReceiver0 SHOrder(4) Rays(1024)")
    bv, bf = icosphere(3, radius=3.0)
    scene.add_object("shell", mesh=(bv, bf), shader="PrtBlocker0")
    return scene


def test_point_enclosed_by_a_blocker_has_zero_transfer():
    scene = enclosed_scene()
    v = scene.objects["patch"].mesh.vertices
    result = sushi_prt.bake(scene)
    t = result.transfer("patch", 0)[:, 0, :]
    dc, worst = np.abs(t[:, 0]).max(), np.abs(t).max()
    assert dc <= TOL["enclosed_dc"], f"DC {dc:.2e} > {TOL['enclosed_dc']:.1e}"
    assert worst <= TOL["enclosed"], f"max |t| {worst:.2e} > {TOL['enclosed']:.1e}"
    stats = result.stats("patch", 0)
    assert stats["rays_traced"] == len(v) * 1024
    with pytest.raises(KeyError):
        result.transfer("shell", 0)  # blockers never reach the output


def cone_transfer(half_angle: float, order: int) -> np.ndarray:
    """Transfer of a point with normal +z that sees only the cone of ``half_angle`` about +z."""
    out = np.zeros(order * order)
    for l in range(order):
        integral, _ = integrate.quad(
            lambda t, l=l: special.eval_legendre(l, t) * t, np.cos(half_angle), 1.0
        )
        out[l * l + l] = 2.0 * np.sqrt((2 * l + 1) / (4 * np.pi)) * integral
    return out


OPENING_HALF_ANGLE = np.radians(40.0)


def opening_scene() -> sushi_prt.Scene:
    """A patch whose centre vertex (index 4) sees the sky through a circular opening of
    :data:`OPENING_HALF_ANGLE` about its normal +z."""
    height = 1.0
    scene = sushi_prt.Scene()
    v, f = grid_plane(0.02, 2)  # its centre vertex (index 4) sits on the axis
    scene.add_object(
        "patch", mesh=(v, f), shader="PrtReceiver0 SHOrder(6) Rays(4096)", transform=UP_TO_Z
    )
    av, af = annulus(height * np.tan(OPENING_HALF_ANGLE), 200.0 * height, height, segments=512)
    av = av[:, [0, 2, 1]]  # ring in the plane z = height
    scene.add_object("ceiling", mesh=(av, af), shader="PrtBlocker0")
    return scene


def test_point_under_an_opening_matches_the_closed_form():
    t = sushi_prt.bake(opening_scene()).transfer("patch", 0)[4, 0, :]
    expected = cone_transfer(OPENING_HALF_ANGLE, 6)
    err = np.abs(t - expected)
    assert err.max() <= TOL["cone"], (
        f"max error {err.max():.2e} > {TOL['cone']:.1e} at coefficient {err.argmax()}: "
        f"ours {t[err.argmax()]:.5f} vs closed form {expected[err.argmax()]:.5f}"
    )


def brute_force_transfer(mi, shapes, points, normals, order, rays, seed=1):
    """Uniform sphere directions, V(s) from Mitsuba's ray_test, float64: (P, n²) and sigma."""
    from sushi_prt.base.mitsuba_scene import mitsuba_scene

    scene = mitsuba_scene(shapes)
    rng = np.random.default_rng(seed)
    extent = float(np.ptp(np.concatenate([s.vertices for s in shapes]), axis=0).max())
    means, sigmas = [], []
    for x, n in zip(points, normals, strict=True):
        d = rng.normal(size=(rays, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        cos = d @ n
        origin = np.broadcast_to(x + n * 1e-4 * extent, d.shape)
        ray = mi.Ray3f(
            mi.Point3f(np.ascontiguousarray(origin.T, np.float32)),
            mi.Vector3f(np.ascontiguousarray(d.T, np.float32)),
        )
        visible = ~np.asarray(scene.ray_test(ray), dtype=bool)
        samples = sh.eval_basis(d, order) * (4.0 * np.maximum(cos, 0.0) * visible)[:, None]
        means.append(samples.mean(axis=0))
        sigmas.append(samples.std(axis=0) / np.sqrt(rays))
    return np.array(means), np.array(sigmas)


def torus_on_floor_scene() -> sushi_prt.Scene:
    """A standing torus (self-occluding) just above a floor, both receivers at 1024 rays."""
    import trimesh

    scene = sushi_prt.Scene()
    torus = trimesh.creation.torus(0.8, 0.3, major_sections=48, minor_sections=24)
    scene.add_object(
        "torus",
        mesh=(torus.vertices, torus.faces),
        shader="PrtReceiver0 SHOrder(4) Rays(1024)",
        transform={"rotate_deg": [90, 0, 0]},
    )
    v, f = grid_plane(4.0, 8, y=-0.31)
    scene.add_object("floor", mesh=(v, f), shader="PrtReceiver0 SHOrder(3) Rays(1024)")
    return scene


def test_occluded_scene_matches_brute_force(mi):
    scene = torus_on_floor_scene()
    result = sushi_prt.bake(scene)
    from sushi_prt.baking.plan import plan_simulation

    plan = plan_simulation(scene, 0)
    rng = np.random.default_rng(3)
    for receiver in plan.receivers:
        name = receiver.obj.name
        order = receiver.obj.shader.receiver(0).sh_order
        samples = receiver.sets["vertex"].samples
        pick = rng.choice(len(samples), size=24, replace=False)
        ref, sigma = brute_force_transfer(
            mi, plan.shapes, samples.positions[pick], samples.normals[pick], order, rays=65536
        )
        ours = result.transfer(name, 0)[pick, 0, :]
        bound = TOL["brute_sigma"] * np.hypot(sigma, TOL["brute_ours_spread"])
        worst = np.unravel_index(np.argmax(np.abs(ours - ref) - bound), ours.shape)
        assert np.all(np.abs(ours - ref) <= bound), (
            f"{name}: vertex {pick[worst[0]]} coefficient {worst[1]}: ours {ours[worst]:.5f} "
            f"vs brute force {ref[worst]:.5f} ± {sigma[worst]:.5f} (bound {bound[worst]:.5f})"
        )
        assert result.stats(name, 0)["rays_traced"] > 0


def test_same_seed_gives_identical_bytes_and_chunking_does_not_matter(tmp_path):
    import trimesh

    def scene():
        s = sushi_prt.Scene()
        torus = trimesh.creation.torus(0.8, 0.3, major_sections=32, minor_sections=16)
        s.add_object(
            "torus",
            mesh=(torus.vertices, torus.faces),
            shader="PrtReceiver0 SHOrder(3) Rays(100) Spectral(1) DiffuseCoef(0.5, 0.6, 0.7)",
        )
        return s

    sushi_prt.bake(scene(), out=tmp_path / "a", seed=7)
    sushi_prt.bake(scene(), out=tmp_path / "b", seed=7, chunk_points=37)
    sushi_prt.bake(scene(), out=tmp_path / "c", seed=8)
    name = "transfer/torus.prt0.npz"
    a, b, c = ((tmp_path / k / name).read_bytes() for k in "abc")
    assert a == b, "same seed must give identical bytes whatever the chunking"
    assert a != c, "a different seed must change the rays"


def test_ray_origins_do_not_self_shadow(mi):
    """Flat and finely tessellated convex surfaces, at tiny and huge scales: no ray hits."""
    from sushi_prt.baking.runner import make_integrator
    from sushi_prt.base.mesh import vertex_normals
    from sushi_prt.base.mitsuba_scene import Shape, mitsuba_scene

    integrator = make_integrator(sh_order=2, rays=256, seed=0)
    for scale in (1e-4, 1.0, 1e4):
        for name, (v, f) in {"plane": grid_plane(2.0, 200), "sphere": icosphere(6)}.items():
            v = v * scale
            scene = mitsuba_scene((Shape(name, v, f),))
            normals = vertex_normals(v, f)
            occluded = integrator.occluded_projection(
                scene, v, normals, np.arange(len(v), dtype=np.uint32)
            )
            hits = int(np.count_nonzero(np.abs(occluded).sum(axis=1)))
            assert hits <= TOL["self_shadow_hits"], (
                f"{name} at scale {scale:g}: {hits} of {len(v)} points self-shadowed"
            )


def torus_scene(header: str):
    import trimesh

    scene = sushi_prt.Scene()
    torus = trimesh.creation.torus(0.8, 0.3, major_sections=24, minor_sections=12)
    scene.add_object("torus", mesh=(torus.vertices, torus.faces), shader=header)
    return scene


def test_kernel_compiles_once_whatever_the_chunk_rays_or_seed(mi):
    import drjit as dr

    sushi_prt.bake(torus_scene("PrtReceiver0 SHOrder(3) Rays(64)"))  # warm the kernel cache
    # values never used before, so that a kernel with one of them baked in as a literal could
    # not be found in the on-disk cache of an earlier run
    rng = np.random.default_rng()
    cases = [
        (int(rng.integers(20, 4000)), int(rng.integers(1, 2**31)), int(rng.integers(30, 300)))
        for _ in range(3)
    ]
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()  # clear
        for rays, seed, chunk in cases:
            header = f"PrtReceiver0 SHOrder(3) Rays({rays})"
            sushi_prt.bake(torus_scene(header), seed=seed, chunk_points=chunk)
        launches = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    compiled = [k for k in launches if not k["cache_hit"]]
    assert launches and not compiled, (
        f"{len(compiled)} of {len(launches)} launches recompiled for (rays, seed, chunk) {cases}"
    )


def test_orders_beyond_dr_sh_eval_agree_with_lower_orders():
    """Order 12 uses the Cartesian recurrence in the kernel, order 10 uses dr.sh_eval: the same
    rays must give the same leading 100 coefficients."""
    t10 = sushi_prt.bake(torus_scene("PrtReceiver0 SHOrder(10) Rays(128)")).transfer("torus", 0)
    t12 = sushi_prt.bake(torus_scene("PrtReceiver0 SHOrder(12) Rays(128)")).transfer("torus", 0)
    err = np.abs(t12[..., :100] - t10).max()
    assert err <= TOL["orders_beyond"], (
        f"order 12 vs order 10 leading coefficients: max difference {err:.2e} "
        f"> {TOL['orders_beyond']:.1e}"
    )


def torus_occluded_projection(rays: int, sampling: str, seed: int = 0) -> np.ndarray:
    """The integrator's occluded projection ``(P, 9) float64`` at the vertices of the lone
    torus of :func:`torus_scene`, ``rays`` per point, with the ``sampling`` estimator."""
    from sushi_prt.baking.plan import plan_simulation
    from sushi_prt.baking.runner import make_integrator
    from sushi_prt.base.mitsuba_scene import mitsuba_scene

    plan = plan_simulation(torus_scene("PrtReceiver0 SHOrder(3) Rays(64)"), 0)
    unit = plan.receivers[0].sets["vertex"].units[0]
    scene = mitsuba_scene(plan.shapes)
    args = (scene, unit.positions, unit.normals, unit.point_ids, unit.offsets, unit.stream)
    integrator = make_integrator(3, rays, seed, sampling)
    return integrator.occluded_projection(*args).astype(np.float64)


def test_uniform_baseline_is_unbiased_and_noisier(mi):
    """The benchmarks' plain Monte Carlo baseline converges to the same transfer; at equal rays
    the lattice + control variate estimator has a much smaller error."""
    occluded = torus_occluded_projection
    truth = occluded(1 << 16, "lattice")
    far = np.abs(occluded(1 << 16, "uniform") - truth).max()
    assert far <= TOL["uniform_far"], (
        f"uniform baseline at 65536 rays differs by {far:.2e} > {TOL['uniform_far']:.1e}"
    )
    ours = np.sqrt(np.mean((occluded(1024, "lattice") - truth) ** 2))
    base = np.sqrt(np.mean((occluded(1024, "uniform") - truth) ** 2))
    assert base >= TOL["baseline_ratio"] * ours, (
        f"RMS error at 1024 rays: lattice {ours:.2e}, uniform {base:.2e} (ratio {base / ours:.1f} "
        f"< {TOL['baseline_ratio']:g})"
    )
