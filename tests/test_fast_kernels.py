"""The fast paths of issue 12 §4 against independent references.

- The bounce kernel (packet gathers of the previous pass, of face vertex ids and of face normals;
  blocked float32 + Kahan sums) against a float64 numpy gather of the very same hits, taken from
  Mitsuba's own ``ray_intersect_preliminary`` on ``packet_rays``; the same in factored form
  (float32 ρ and t per vertex, the reference their float64 products), and the factored pass
  that bounce 2 of a bake gathers against the direct pass and the albedo themselves.
- The flat-patch bound of :func:`sushi_prt.base.mesh.is_self_occlusion_free` against the
  brute-force test over every vertex and every face.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import grid_plane, icosphere
from tolerances import GATHER_FACTORED_FLOAT32, GATHER_FLOAT32, GRAZING_COS

import sushi_prt
from sushi_prt.baking.passes import direct_transfer, run_here, simulate
from sushi_prt.baking.plan import plan_simulation
from sushi_prt.baking.runner import bounce_surface, make_integrator
from sushi_prt.baking.units import SimulationUnit
from sushi_prt.base.mesh import is_self_occlusion_free
from sushi_prt.base.mitsuba_scene import mitsuba_scene
from sushi_prt.sh.transfer import albedo_channels


def floor_and_ball(order: int, spectral: bool, rays: int, bounces: int = 2) -> sushi_prt.Scene:
    scene = sushi_prt.Scene()
    header = f"PrtReceiver0 SHOrder({order}) Rays({rays}) Spectral({int(spectral)}) "
    header += f"Bounces({bounces})"
    scene.add_object("floor", mesh=grid_plane(3.0, 10), shader=header + " DiffuseCoef(0.8)")
    scene.add_object(
        "ball", mesh=icosphere(2, 0.5, (0.3, 0.6, -0.2)), shader=header + " DiffuseCoef(0.3)"
    )
    return scene


def gather_case(order: int, spectral: bool, rays: int, eta: float = 0.0, factored=False):
    """(kernel, float64 reference, bound) of one bounce gather at every point, ``(P, width)``;
    ``factored``: the previous pass given as float32 ρ (V, 3) and t (V, n²), the reference
    gathering their float64 products ρ_vc t_vj."""
    from sushi_prt.base.backend import mitsuba

    mi = mitsuba()
    import drjit as dr

    plan = plan_simulation(floor_and_ball(order, spectral, rays), 0)
    units = [u for m in plan.members for u in m.sets["vertex"].units]
    mscene = mitsuba_scene(plan.shapes)
    vertices = np.concatenate([s.vertices for s in plan.shapes])
    starts = np.cumsum([0] + [len(s.vertices) for s in plan.shapes])
    faces = [s.faces + v0 for s, v0 in zip(plan.shapes, starts, strict=False)]
    width = (3 if spectral else 1) * order**2
    rng = np.random.default_rng(3)
    albedo, bound_u = None, GATHER_FLOAT32
    if factored:
        previous = rng.uniform(-0.2, 0.5, (len(vertices), order**2)).astype(np.float32)
        albedo = rng.uniform(0.0, 1.0, (len(vertices), 3)).astype(np.float32)
        # the pass it stands for, column c·n² + j, exact in float64
        full = albedo.astype(np.float64)[:, :, None] * previous.astype(np.float64)[:, None, :]
        full = full.reshape(len(vertices), width)
        bound_u = GATHER_FACTORED_FLOAT32
    else:
        previous = rng.uniform(-0.2, 0.5, (len(vertices), width)).astype(np.float32)
        full = previous.astype(np.float64)
    integrator = make_integrator(order, rays, 0, eta=eta)
    shape_of = [int(s.id().removeprefix("shape")) for s in mscene.shapes()]
    kernel, reference, bound = [], [], []
    for unit in units:
        unit = unit.with_pass(2, previous, albedo)
        args = (unit.positions, unit.normals, unit.point_ids, unit.offsets)
        surface = bounce_surface(mscene, unit)
        assert surface.width == width
        kernel.append(integrator.gather_bounce(mscene, *args, unit.stream, surface))
        total = np.zeros((len(unit.positions), width))
        spread = np.zeros(len(unit.positions))
        for ray, active in integrator.packet_rays(*args, stream=unit.stream):
            pi = mscene.ray_intersect_preliminary(ray, active=active)
            entry = mi.Float(1.0) + 0.0 * ray.d.x
            if eta > 0:  # Fresnel transmittance into the gatherer, as in the kernel
                normal = np.repeat(unit.normals, 16, axis=0).astype(np.float32)
                entry = 1.0 - mi.fresnel(dr.dot(ray.d, mi.Vector3f(*normal.T)), eta)[0]
            dr.eval(pi.t, pi.prim_uv, pi.prim_index, pi.shape_index, entry)
            hit = np.asarray(active) & np.isfinite(np.asarray(pi.t))
            lane = np.flatnonzero(hit)
            shape = np.asarray(shape_of)[np.asarray(pi.shape_index)[lane]]
            tri = np.stack(
                [faces[s][p] for s, p in zip(shape, np.asarray(pi.prim_index)[lane], strict=True)]
            ).reshape(-1, 3)
            p0, p1, p2 = (vertices[tri[:, k]] for k in range(3))
            d = np.asarray(ray.d, dtype=np.float64).T[lane]
            normal = np.cross(p1 - p0, p2 - p0)
            cos = np.einsum("ij,ij->i", normal, d) / np.linalg.norm(normal, axis=1)
            # the weights in float32 as the kernel rounds them, then exact in float64
            uv = np.asarray(pi.prim_uv, dtype=np.float32).T[lane]
            b = np.stack([np.float32(1.0) - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)
            b = (b * np.asarray(entry, np.float32)[lane, None]).astype(np.float64)
            terms = np.abs(b[:, :, None] * full[tri])  # (H, 3, width)
            value = np.einsum("hc,hcw->hw", b, full[tri])
            point = lane // 16
            front = cos < 0
            np.add.at(total, point[front], value[front])
            np.add.at(spread, point, bound_u * terms.sum(axis=1).max(axis=1))
            grazing = np.abs(cos) < GRAZING_COS
            np.add.at(spread, point[grazing], np.abs(value[grazing]).max(axis=1))
        reference.append(total / rays)
        bound.append(spread / rays + 1e-30)
    return np.concatenate(kernel), np.concatenate(reference), np.concatenate(bound)


@pytest.mark.parametrize(
    ("order", "spectral", "rays", "eta", "factored"),
    [
        (1, False, 256, 0.0, False),
        (3, False, 300, 0.0, False),
        (2, True, 512, 0.0, False),
        (3, True, 64, 1.4, False),
        (1, True, 256, 0.0, True),
        (2, True, 300, 0.0, True),
        (3, True, 64, 1.4, True),
    ],
)
def test_bounce_gather_is_a_float64_gather_of_the_same_hits(order, spectral, rays, eta, factored):
    """Widths 1 (no packet), 9 (a padded packet), 12 and 27; ray counts that are not a multiple
    of 16 or of a block; Fresnel-weighted entry; factored (ρ and t per vertex) with n² = 1, 4
    and 9 (a padded packet)."""
    kernel, reference, bound = gather_case(order, spectral, rays, eta, factored)
    assert np.abs(reference).max() > 0.05, "the points must gather something"
    err = np.abs(kernel - reference)
    worst = np.unravel_index(np.argmax(err - bound[:, None]), err.shape)
    assert np.all(err <= bound[:, None]), (
        f"point {worst[0]} column {worst[1]}: kernel {kernel[worst]:.9g} vs float64 "
        f"{reference[worst]:.9g} (bound {bound[worst[0]]:.3g})"
    )


@pytest.mark.parametrize("factored", [False, True])
def test_bounce_gather_is_deterministic_and_independent_of_chunking(factored):
    plan = plan_simulation(floor_and_ball(3, True, 512), 0)
    (unit,) = plan.members[0].sets["vertex"].units
    mscene = mitsuba_scene(plan.shapes)
    vertices = sum(len(s.vertices) for s in plan.shapes)
    rng = np.random.default_rng(5)
    previous = rng.uniform(0, 0.4, (vertices, 9 if factored else 27)).astype(np.float32)
    albedo = rng.uniform(0, 1, (vertices, 3)).astype(np.float32) if factored else None
    unit = unit.with_pass(2, previous, albedo)
    surface = bounce_surface(mscene, unit)
    points = (unit.positions, unit.normals, unit.point_ids, unit.offsets)

    def gather(rows):
        args = [a[rows] for a in points]
        return make_integrator(3, 512, 0).gather_bounce(mscene, *args, unit.stream, surface)

    whole = gather(slice(None))
    cut = 37
    halves = np.concatenate([gather(slice(None, cut)), gather(slice(cut, None))])
    np.testing.assert_array_equal(halves, whole)
    np.testing.assert_array_equal(gather(slice(None)), whole)


@pytest.mark.parametrize("spectral", [True, False])
def test_bounce_two_gathers_the_direct_pass_factored(spectral):
    """Spectral(1) without SSS: bounce 2's units carry the direct pass as float32 t (ΣV, n²),
    the mono visibility transfer of every vertex, and ρ (ΣV, 3), one pair of arrays for all
    units (a farm ships each once); bounce 3 gathers the full pass; mono: never factored."""
    order = 2
    plan = plan_simulation(floor_and_ball(order, spectral, 64, bounces=3), 0)
    seen = []

    def executor(units):
        seen.append(list(units))
        return run_here(units)

    simulate(plan, executor)
    assert [u.bounce for u in seen[1]] == [2] * len(seen[1])
    starts = np.cumsum([0] + [len(m.sets["vertex"].samples) for m in plan.members])
    previous, albedo = seen[1][0].previous, seen[1][0].previous_albedo
    if not spectral:
        assert albedo is None and previous.shape == (starts[-1], order**2)
        assert all(u.previous_albedo is None for u in seen[2])
        return
    assert all(u.previous is previous and u.previous_albedo is albedo for u in seen[1])
    assert previous.shape == (starts[-1], order**2) and previous.dtype == np.float32
    assert albedo.shape == (starts[-1], 3) and albedo.dtype == np.float32
    for m, a, b in zip(plan.members, starts[:-1], starts[1:], strict=True):
        vertex = m.sets["vertex"]
        t = direct_transfer(m, vertex, order)
        np.testing.assert_array_equal(previous[a:b], t.astype(np.float32))
        rho = albedo_channels(vertex.samples.albedo, 3).astype(np.float32)
        np.testing.assert_array_equal(albedo[a:b], rho)
    assert np.ptp(albedo, axis=0).max() > 0.1, "the members' albedos must differ"
    third = seen[2][0]
    assert third.previous_albedo is None and third.previous.shape == (starts[-1], 3 * order**2)
    again = SimulationUnit.from_arrays(seen[1][0].to_arrays())
    np.testing.assert_array_equal(again.previous_albedo, albedo)
    np.testing.assert_array_equal(again.previous, previous)


# ---- the flat-patch bound of the self-occlusion test ----------------------------------------


def brute_force_free(vertices, faces) -> bool:
    """Every vertex on or behind every proper face's plane (float64, all pairs)."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    n = np.cross(b - a, c - a)
    length = np.linalg.norm(n, axis=1)
    keep = length > 1e-12 * np.maximum(np.linalg.norm(b - a, axis=1), 1e-300) ** 2
    n, a = n[keep] / length[keep, None], a[keep]
    heights = vertices @ n.T - np.einsum("ij,ij->i", n, a)
    return heights.max() <= 1e-6 * float(np.ptp(vertices, axis=0).max())


def flat_meshes():
    rng = np.random.default_rng(11)
    v, f = grid_plane(2.0, 30)
    rotation = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    tilted = v @ rotation.T + [3.0, -1.0, 2.0]
    jitter = rng.normal(size=v.shape[0]) * 1e-9  # far below the 1e-6 × extent tolerance
    noisy = tilted + np.outer(jitter, rotation[:, 1])
    bowl, dome, ripple = v.copy(), v.copy(), v.copy()
    bowl[:, 1] = 0.05 * v[:, 0] ** 2  # faces up, curving up: sees itself
    dome[:, 1] = -0.05 * v[:, 0] ** 2  # curving down: free
    ripple[:, 1] = 1e-4 * np.sin(9 * v[:, 0])  # thicker than the tolerance: the exact path
    return {
        "plane": (v, f),
        "plane facing down": (v, f[:, ::-1]),
        "tilted": (tilted, f),
        "tilted with 1e-9 jitter": (noisy, f),
        "bowl": (bowl, f),
        "dome": (dome, f),
        "ripple": (ripple, f),
    }


@pytest.mark.parametrize("name", list(flat_meshes()))
def test_self_occlusion_test_agrees_with_brute_force(name):
    vertices, faces = flat_meshes()[name]
    expected = brute_force_free(vertices, faces)
    assert is_self_occlusion_free(vertices, faces) == expected, f"{name}: expected {expected}"


def test_a_large_flat_patch_is_free_without_the_pairwise_work():
    """300² quads: 90 k vertices × 180 k faces is past the pairwise work limit (2e8), where the
    test used to give up (False); the 2-D hull bound proves it free."""
    vertices, faces = grid_plane(10.0, 300)
    assert len(vertices) * len(faces) > 2e8
    assert is_self_occlusion_free(vertices, faces)
