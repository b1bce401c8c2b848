"""Random-walk subsurface transfer (:mod:`sushi_prt.sss.walk`) and the ``SSSModel(walk)`` bake.

Independent checks: the furnace (a closed non-absorbing medium under L ≡ 1 sends out exactly 1
on every walk), a closed form (a purely absorbing slab: Beer–Lambert along the chord and the
exact Fresnel series of its internal reflections, exit directions by Snell's law), Mitsuba's
``volpath`` at the same points and view directions (per-pixel: the walk started along the
refracted view ray), determinism across chunkings, the input errors, and the bake (header,
auto choice, a mixed scene with bounces).
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from conftest import grid_plane, icosphere
from tolerances import WALK as TOL

import sushi_prt
from sushi_prt import sh
from sushi_prt.base import materials
from sushi_prt.base.errors import InputError
from sushi_prt.base.mitsuba_scene import Shape
from sushi_prt.config.scene import world_shape
from sushi_prt.sss.walk import walk_transfer
from sushi_prt.validate.reference import SHSky
from sushi_prt.validate.volpath import volpath_radiance

SKIN = materials.material("skin1")
SQRT_4PI = np.sqrt(4.0 * np.pi)  # L ≡ 1 in SH: (√(4π), 0, 0, ...)


def ball(radius: float = 6.0, subdivisions: int = 3, name: str = "ball") -> Shape:
    vertices, faces = icosphere(subdivisions, radius)
    return Shape(name, vertices, faces)


def box_shape(size, name: str = "box") -> Shape:
    box = trimesh.creation.box(size)
    return Shape(name, np.asarray(box.vertices), np.asarray(box.faces))


def ball_samples(shape: Shape, count: int = 128):
    normals = shape.vertices / np.linalg.norm(shape.vertices, axis=1, keepdims=True)
    return shape.vertices[:count], normals[:count]


# ---- the kernel -----------------------------------------------------------------------------


@pytest.mark.parametrize("start", ["cosine", "given"])
def test_a_closed_non_absorbing_medium_passes_the_furnace_test(start):
    shape = ball()
    points, normals = ball_samples(shape)
    result = walk_transfer(
        [shape],
        0,
        points,
        normals,
        sigma_s=np.array([0.74, 0.88, 4.0]),
        sigma_a=np.zeros(3),
        eta=1.3,
        sh_order=2,
        walks=48,
        directions=-normals if start == "given" else None,
    )
    radiance = result.transfer[:, :, 0] * SQRT_4PI
    err = np.abs(radiance - 1.0)
    worst = np.unravel_index(np.argmax(err), err.shape)
    assert err.max() <= TOL["furnace"], (
        f"furnace: point {worst[0]} channel {worst[1]}: {radiance[worst]!r}, expected 1 "
        f"({result.statistics})"
    )
    assert result.statistics.exits == result.statistics.walks
    assert result.statistics.truncated_weight == 0.0


def _inside_reflectance(cos_inside: float, eta: float) -> float:
    """Fresnel reflectance for light inside a medium of index η meeting its boundary."""
    return 1.0 - float(materials.fresnel_transmittance(cos_inside, 1.0 / eta))


def test_a_purely_absorbing_slab_matches_beer_lambert_and_fresnel():
    # 200 x 2 x 200 slab, a walk started downwards at cos 0.8 from the top face's centre: it
    # crosses chords of length H / cos, each surviving with e^{-σa ℓ}, and leaves after k
    # internal reflections with probability F^k (1 − F), downwards for even k, upwards for odd
    # k, in the refracted direction (Snell); the walls are 66 chords away (F^66 ~ 0)
    height, eta, cos_i = 2.0, 1.3, 0.8
    sigma_a = np.array([0.3, 0.6, 1.0])
    shape = box_shape((200.0, height, 200.0), "slab")
    sin_i = np.sqrt(1.0 - cos_i**2)
    start = np.array([[sin_i, -cos_i, 0.0]])
    point, normal = np.array([[0.0, height / 2, 0.0]]), np.array([[0.0, 1.0, 0.0]])
    walks = 8192
    result = walk_transfer(
        [shape],
        0,
        point,
        normal,
        sigma_s=np.zeros(3),
        sigma_a=sigma_a,
        eta=eta,
        sh_order=2,
        walks=walks,
        directions=start,
    )
    reflect = _inside_reflectance(cos_i, eta)
    sin_o = eta * sin_i
    cos_o = np.sqrt(1.0 - sin_o**2)
    exits = [np.array([[sin_o, -cos_o, 0.0]]), np.array([[sin_o, cos_o, 0.0]])]
    basis = [sh.eval_basis(w, 2)[0] for w in exits]  # (4,) each
    chord = height / cos_i
    mean = np.zeros((3, 4))
    second = np.zeros((3, 4))
    for k in range(200):
        p = np.exp(-sigma_a * chord * (k + 1)) * reflect**k * (1.0 - reflect)  # (3,)
        mean += p[:, None] * basis[k % 2]
        second += p[:, None] * basis[k % 2] ** 2
    stderr = np.sqrt(np.maximum(second - mean**2, 0.0) / walks)
    err = np.abs(result.transfer[0] - mean)
    bound = TOL["sigma"] * stderr + TOL["float32"]
    assert np.all(err <= bound), (
        f"Beer-Lambert slab: walk {result.transfer[0]}\nclosed form {mean}\nstderr {stderr}"
    )


def test_the_same_seed_gives_the_same_bytes_whatever_the_chunking():
    shape = ball()
    points, normals = ball_samples(shape, 200)
    args = dict(material=SKIN, mm_per_unit=1.0, sh_order=3, walks=32, seed=5)
    whole = walk_transfer([shape], 0, points, normals, **args)
    chunked = walk_transfer([shape], 0, points, normals, launch_budget_mb=1, **args)
    assert whole.transfer.tobytes() == chunked.transfer.tobytes()
    again = walk_transfer([shape], 0, points, normals, **args)
    assert again.transfer.tobytes() == whole.transfer.tobytes()
    reseeded = walk_transfer([shape], 0, points, normals, **{**args, "seed": 6})
    assert reseeded.transfer.tobytes() != whole.transfer.tobytes()
    # a point's walks depend on its id, not on its place in the call
    tail = walk_transfer(
        [shape], 0, points[150:], normals[150:], point_ids=np.arange(150, 200), **args
    )
    assert tail.transfer.tobytes() == whole.transfer[150:].tobytes()


def test_per_pixel_walks_match_volpath_at_the_same_points_and_views():
    # a thin skin1 box (10 x 4 x 10 mm) under an SH sky with a vertical gradient, seen along
    # the normal at a top point, a point near the top's corner and a side point: volpath's
    # radiance = F_t(η, 1) L·T (walks started along the refracted view ray, −n) + the mirror
    # reflection (1 − F_t(η, 1)) L(n), which the transfer leaves out
    header = "PrtReceiver0 SHOrder(2) Rays(64) Spectral(1) SSS(1) SSSMaterial(skin1)"
    mesh = trimesh.creation.box((10.0, 4.0, 10.0))
    scene = sushi_prt.Scene(mm_per_unit=1.0)
    scene.add_object("box", mesh=(np.asarray(mesh.vertices), np.asarray(mesh.faces)), shader=header)
    points = np.array([[0.3, 2.0, 0.7], [4.2, 2.0, -3.9], [5.0, 0.5, 1.0]])
    normals = np.array([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    coeffs = np.zeros((3, 4))
    coeffs[:, 0], coeffs[:, 2] = 1.0, 0.5
    ref = volpath_radiance(
        scene, 0, points, normals, subsurface={"box": SKIN}, environment=SHSky(coeffs), spp=4096
    )
    shape = world_shape(scene.objects["box"])
    replicates = np.array(
        [
            walk_transfer(
                [shape],
                0,
                points,
                normals,
                material=SKIN,
                sh_order=2,
                walks=512,
                seed=seed,
                directions=-normals,
            ).transfer
            for seed in range(TOL["replicates"])
        ]
    )
    arriving = np.einsum("spcj,cj->spc", replicates, coeffs)
    exit_ = float(materials.fresnel_transmittance(1.0, SKIN.eta))
    walk = exit_ * arriving.mean(axis=0) + (1.0 - exit_) * sh.reconstruct(coeffs, normals)
    walk_err = exit_ * arriving.std(axis=0, ddof=1) / np.sqrt(len(replicates))
    noise = np.hypot(walk_err, ref.stderr)
    err = np.abs(walk - ref.mean)
    assert np.all(err <= TOL["sigma"] * noise), (
        f"walk {walk}\nvolpath {ref.mean}\nnoise {noise}\nz {(walk - ref.mean) / noise}"
    )


def test_a_bounce_gathers_exactly_where_the_direct_pass_is_shadowed():
    # a non-absorbing ball over a floor: with the same walks (seed, stream), an exit ray either
    # escapes (direct pass: Y·V) or hits the floor's front face; a previous pass equal to the
    # SH of L ≡ 1 everywhere (constant 1/√(4π) at every vertex) makes the bounce's L·T the
    # fraction of exits that hit, so direct + bounce = 1 on every walk
    sphere = ball(radius=6.0)
    shape = Shape("ball", sphere.vertices + [0.0, 6.5, 0.0], sphere.faces)
    floor_v, floor_f = grid_plane(80.0, 4, 0.0)
    floor = Shape("floor", floor_v, floor_f)
    points, normals = ball_samples(sphere, 96)
    points = points + [0.0, 6.5, 0.0]
    n2 = 4
    vertices = len(shape.vertices) + len(floor.vertices)
    previous = np.zeros((vertices, n2), np.float32)
    previous[:, 0] = 1.0 / SQRT_4PI
    args = dict(sigma_s=np.array([1.0, 2.0, 3.0]), sigma_a=np.zeros(3), eta=1.4, sh_order=2)
    args.update(walks=32, seed=3, stream=11)
    direct = walk_transfer([shape, floor], 0, points, normals, **args)
    bounce = walk_transfer([shape, floor], 0, points, normals, previous=previous, **args)
    total = (direct.transfer[:, :, 0] + bounce.transfer[:, :, 0]) * SQRT_4PI
    shadowed = direct.transfer[:, :, 0] * SQRT_4PI < 1.0 - 1e-3
    assert shadowed.mean() > 0.3, "the floor should shadow the lower half's exits"
    err = np.abs(total - 1.0)
    assert err.max() <= TOL["gather"], (
        f"direct + bounce = {total.ravel()[np.argmax(err)]!r}, expected 1"
    )


# ---- bad input ------------------------------------------------------------------------------


def test_a_walk_medium_must_be_closed_outward_and_have_extinction():
    shape = ball()
    points, normals = ball_samples(shape, 4)
    args = dict(sigma_s=np.ones(3), sigma_a=np.zeros(3), eta=1.3)
    opened = Shape("opened", shape.vertices, shape.faces[1:])
    with pytest.raises(InputError, match="'opened'.*not closed"):
        walk_transfer([opened], 0, points, normals, **args)
    inside_out = Shape("flipped", shape.vertices, shape.faces[:, ::-1])
    with pytest.raises(InputError, match="'flipped'.*inside out"):
        walk_transfer([inside_out], 0, points, normals, **args)
    with pytest.raises(InputError, match=r"'ball'.*σt = σs' \+ σa = 0 in channel\(s\) \[1\]"):
        walk_transfer(
            [shape],
            0,
            points,
            normals,
            sigma_s=np.array([1.0, 0.0, 1.0]),
            sigma_a=np.zeros(3),
            eta=1.3,
        )
    with pytest.raises(ValueError, match="into the medium"):
        walk_transfer([shape], 0, points, normals, directions=normals, **args)


# ---- the bake -------------------------------------------------------------------------------

WALK_HEADER = "PrtReceiver0 SHOrder(3) Rays(32) Spectral(1) SSS(1) SSSModel(walk)"
WHITE = "ScatteringCoef(1.0, 2.0, 3.0) AbsorptionCoef(0, 0, 0) Refraction(1.3)"


def test_a_walk_bake_of_a_non_absorbing_ball_passes_the_furnace_test():
    scene = sushi_prt.Scene(mm_per_unit=1.0)
    scene.add_object("ball", mesh=icosphere(2, 6.0), shader=f"{WALK_HEADER} {WHITE}")
    result = sushi_prt.bake(scene)
    ts = result.sets[("ball", 0)]
    radiance = ts.transfer[:, :, 0] * SQRT_4PI  # (V, 3), ρ = 1
    assert radiance.shape == (len(scene.objects["ball"].mesh.vertices), 3)
    assert np.abs(radiance - 1.0).max() <= TOL["furnace_stored"], radiance
    stats = ts.meta["stats"]
    assert stats["sss_model"] == "walk" and stats["analytic_points"] == 0, stats


def test_the_model_is_part_of_the_bake_key_and_auto_chooses_per_object(caplog):
    from sushi_prt.baking.resolve import resolve_simulation

    def scene_of(model: str, radius_mm: float) -> sushi_prt.Scene:
        scene = sushi_prt.Scene(mm_per_unit=1.0)
        header = f"PrtReceiver0 SHOrder(3) Rays(32) SSS(1) SSSMaterial(skin1) SSSModel({model})"
        scene.add_object("ball", mesh=icosphere(2, radius_mm), shader=header)
        return scene

    keys = {m: resolve_simulation(scene_of(m, 6.0), 0).key for m in ("dipole", "walk", "auto")}
    assert len(set(keys.values())) == 3, keys
    with caplog.at_level("INFO", logger="sushi_prt.baking.resolve"):
        small = resolve_simulation(scene_of("auto", 6.0), 0).members[0]
        large = resolve_simulation(scene_of("auto", 100.0), 0).members[0]
    # skin1's slowest channel (red): ℓd = 1/√(3 σa σt') = 3.67 mm; the 12 mm ball's mean chord
    # 4V/A = 4r/3 = 8 mm is thin, a 200 mm ball's 133 mm thick
    assert small.sss_model == "walk" and "thin" in small.model_reason, small.model_reason
    assert large.sss_model == "tabulated" and "thick" in large.model_reason, large.model_reason
    assert "object 'ball': SSSModel(auto)" in caplog.text
    # a mesh that cannot hold a medium gets the thick-object profile (it needs no volume)
    from sushi_prt.sss.walk import THICK_MODEL, choose_model

    vertices, faces = icosphere(2, 6.0)
    choice = choose_model(Shape("cup", vertices, faces[3:]), SKIN, 1.0)
    assert choice.model == THICK_MODEL and "not closed" in choice.reason, choice


def test_walk_receivers_with_bad_meshes_or_media_fail_before_any_walk(monkeypatch):
    from sushi_prt.baking import runner

    def no_simulation(unit):
        raise AssertionError("a unit ran before the input was checked")

    monkeypatch.setattr(runner, "run_unit", no_simulation)
    vertices, faces = icosphere(2, 6.0)
    for name, mesh, message in [
        ("open", (vertices, faces[2:]), "not closed"),
        ("flipped", (vertices, faces[:, ::-1]), "inside out"),
    ]:
        scene = sushi_prt.Scene(mm_per_unit=1.0)
        scene.add_object(name, mesh=mesh, shader=f"{WALK_HEADER} {WHITE}")
        with pytest.raises(InputError, match=f"'{name}'.*{message}") as info:
            sushi_prt.bake(scene)
        assert info.value.field == "SSSModel" and info.value.line == 1, info.value
    scene = sushi_prt.Scene(mm_per_unit=1.0)
    no_medium = "ScatteringCoef(0, 0, 0) AbsorptionCoef(0, 0, 0)"
    scene.add_object("empty", mesh=(vertices, faces), shader=f"{WALK_HEADER} {no_medium}")
    with pytest.raises(InputError, match="'empty'.*σt") as info:
        sushi_prt.bake(scene)
    assert info.value.field == "ScatteringCoef"


def test_a_mixed_scene_with_bounces_bakes_walk_dipole_and_diffuse_receivers_together():
    # a walk ball and a dipole ball on a diffuse floor, Bounces(2): every set finite; the
    # floor's light (bounce 2) brightens the walk ball's underside; the walk ball shadows
    # the floor under it
    common = "SHOrder(3) Rays(32) Bounces({b}) Spectral(1)"

    def scene_of(bounces: int) -> sushi_prt.Scene:
        scene = sushi_prt.Scene(mm_per_unit=1.0)
        head = f"PrtReceiver0 {common.format(b=bounces)}"
        scene.add_object(
            "walk",
            mesh=icosphere(2, 6.0, (0, 6.5, 0)),
            shader=f"{head} SSS(1) SSSMaterial(skin1) SSSModel(walk)",
        )
        scene.add_object(
            "dipole",
            mesh=icosphere(2, 6.0, (14, 6.5, 0)),
            shader=f"{head} SSS(1) SSSMaterial(skin1)",
        )
        scene.add_object("floor", mesh=grid_plane(60.0, 12, 0.0), shader=f"{head} DiffuseCoef(0.8)")
        return scene

    one, two = sushi_prt.bake(scene_of(1)), sushi_prt.bake(scene_of(2))
    for name in ("walk", "dipole", "floor"):
        assert np.all(np.isfinite(two.sets[(name, 0)].transfer)), name
    ball_v = scene_of(1).objects["walk"].mesh.vertices
    lower = ball_v[:, 1] < 3.0
    gained = (two.sets[("walk", 0)].transfer - one.sets[("walk", 0)].transfer)[:, :, 0]
    assert np.all(gained[lower].mean(axis=0) > 0.02 / SQRT_4PI), gained[lower].mean(axis=0)
    floor_v = scene_of(1).objects["floor"].mesh.vertices
    under = np.linalg.norm(floor_v[:, [0, 2]], axis=1) < 2.0
    far = np.linalg.norm(floor_v[:, [0, 2]] - [-25.0, -25.0], axis=1) < 8.0
    floor_t = one.sets[("floor", 0)].transfer[:, :, 0]
    assert floor_t[under].mean() < 0.5 * floor_t[far].mean()


def test_a_walk_unit_travels_whole_and_runs_as_the_bake_runs_it():
    # what a farm or a journal round-trips: the walk fields and the statistics survive, and the
    # unit's values are walk_transfer's with the unit's own seed, stream and ids
    from sushi_prt.baking.runner import run_unit
    from sushi_prt.baking.units import SimulationUnit, UnitResult

    shape = ball()
    points, normals = ball_samples(shape, 40)
    unit = SimulationUnit(
        prt_index=0,
        receiver="ball",
        shapes=(shape,),
        positions=points,
        normals=normals,
        offsets=np.zeros(len(points)),
        point_ids=np.arange(40) + 7,
        sh_order=2,
        rays=16,
        seed=9,
        eta=1.3,
        walk_medium=0,
        walk_sigma_s=np.array([0.74, 0.88, 1.01]),
        walk_sigma_a=np.array([0.032, 0.17, 0.48]),
    )
    again = SimulationUnit.from_arrays(unit.to_arrays())
    assert again.walk_medium == 0 and np.array_equal(again.walk_sigma_a, unit.walk_sigma_a)
    result = run_unit(again)
    direct = walk_transfer(
        [shape],
        0,
        points,
        normals,
        sigma_s=unit.walk_sigma_s,
        sigma_a=unit.walk_sigma_a,
        eta=1.3,
        sh_order=2,
        walks=16,
        seed=9,
        point_ids=unit.point_ids,
        stream=unit.stream,
    )
    assert np.array_equal(result.values, direct.transfer.reshape(40, -1).astype(np.float32))
    back = UnitResult.from_arrays(result.to_arrays())
    assert back.walk_statistics[0] == 40 * 3 * 16 and back.rays_traced == result.rays_traced


@pytest.mark.slow
@pytest.mark.parametrize("light", ["sun", "sky"])
def test_the_12_mm_skin1_ball_is_within_5_percent_of_volpath(light):
    # issue 13 §2's goal (benchmarks/sss_walk.py measures it with more settings): the baked walk
    # image of the ball (10 242 vertices, 256 walks) against volpath (2 x 256 spp), relative RMSE
    # over the ball's pixels with the reference's own noise removed in quadrature
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import sss_walk

    scene = sss_walk.ball_scene("walk", 256, light, 5, (64, 48), ground=False)
    sky, (ref_a, ref_b), hits, mask, _ = sss_walk.reference(scene, 256)
    image = sss_walk.baked_image(scene, sushi_prt.bake(scene), sky, hits)
    errors = sss_walk.ball_error(image, ref_a, ref_b, mask)
    assert errors["error"] <= TOL["ball_goal"], errors
