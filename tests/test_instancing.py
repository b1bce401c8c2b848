"""Instancing (``instance_of``): the SH matrices of rotations and reflections, an instance's
lighting carried into its source's frame, relit instances against direct bakes of the
transformed copies, export and outputs, and the bad-input errors."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
from conftest import grid_plane
from tolerances import INSTANCING as TOL

import sushi_prt
from sushi_prt.base.errors import SceneError
from sushi_prt.base.mesh import MeshData
from sushi_prt.config.scene import transform_matrix
from sushi_prt.runtime.instancing import check_autonomous, instance_lighting, instance_transform
from sushi_prt.runtime.relight import light_group_signals, write_outputs
from sushi_prt.sh.basis import eval_basis, rotation_matrix
from sushi_prt.sh.orthogonal import mirror_parity, orthogonal_matrix, parity
from sushi_prt.sh.transfer import exit_radiance

ORDERS = range(1, 12)  # every degree l <= 10

LIGHTS = [  # a sun off every axis and a coloured hemisphere: no symmetry to hide an error
    {
        "type": "directional",
        "direction": [0.6, 0.5, -0.3],
        "colour": [1.0, 0.9, 0.7],
        "intensity": 2.0,
    },
    {
        "type": "hemisphere",
        "direction": [0.2, 1.0, 0.4],
        "top": [0.3, 0.5, 0.9],
        "bottom": [0.4, 0.2, 0.1],
    },
]
SHADER = "PrtReceiver0 SHOrder(4) Rays(256) Spectral(1) DiffuseCoef(0.8, 0.7, 0.6)"
SOURCE = transform_matrix({"translate": [0.5, 0.0, 0.0], "rotate_deg": [10, 0, 0]})
ROTATED = transform_matrix({"translate": [3, 1, -2], "rotate_deg": [35, 50, -20]}) @ SOURCE
# a rotoreflection (mirror z, then a rotation about three axes): not an involution, so a wrong
# rotation direction shows (a plane mirror is its own inverse)
MIRRORED = (
    transform_matrix({"translate": [-3, 0, 2], "rotate_deg": [-25, 40, 15]})
    @ np.diag([1.0, 1.0, -1.0, 1.0])
    @ SOURCE
)


def directions(count=400, seed=0):
    d = np.random.default_rng(seed).normal(size=(count, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def random_rotation(seed):
    from scipy.spatial.transform import Rotation

    return Rotation.random(random_state=seed).as_matrix()


def self_shadowing_mesh():
    """A torus with a bulge and one stretched half: it shadows itself (the inner ring) and has
    no mirror or rotation symmetry. 640 vertices."""
    import trimesh

    torus = trimesh.creation.torus(
        major_radius=1.0, minor_radius=0.45, major_sections=40, minor_sections=16
    )
    v = np.array(torus.vertices)
    v[:, 2] += 0.5 * np.exp(-((v[:, 0] - 0.8) ** 2 + v[:, 1] ** 2))
    v[:, 0] *= 1.0 + 0.25 * (v[:, 1] > 0)
    return v, np.asarray(torus.faces)


def torus_scene(transform=SOURCE, instances=()):
    scene = sushi_prt.Scene()
    scene.add_object("torus", mesh=self_shadowing_mesh(), shader=SHADER, transform=transform)
    for name, matrix in instances:
        scene.add_object(name, instance_of="torus", transform=matrix)
    scene.add_light_group("sky", [0], LIGHTS)
    return scene


# ---- SH maths -------------------------------------------------------------------------------


@pytest.mark.parametrize("order", ORDERS)
def test_mirror_parities_match_the_basis_at_mirrored_directions(order):
    """Y_lm(x, y, -z) = (-1)^(l+m) Y_lm; y -> -y: -1 for m < 0; x -> -x: (-1)^m, m < 0 negated;
    the inversion: (-1)^l."""
    d = directions()
    for axis in range(3):
        mirror = np.eye(3)
        mirror[axis, axis] = -1.0
        expected = eval_basis(d @ mirror.T, order)
        got = eval_basis(d, order) * mirror_parity(axis, order)
        assert np.abs(got - expected).max() < TOL["reflection"], axis
        np.testing.assert_array_equal(
            orthogonal_matrix(mirror, order), np.diag(mirror_parity(axis, order))
        )
    assert (
        np.abs(eval_basis(-d, order) - eval_basis(d, order) * parity(order)).max()
        < TOL["reflection"]
    )
    l = np.floor(np.sqrt(np.arange(order**2)))  # noqa: E741
    m = np.arange(order**2) - l * l - l
    np.testing.assert_array_equal(mirror_parity(2, order), (-1.0) ** (l + m))


@pytest.mark.parametrize("order", ORDERS)
def test_reflection_matrix_matches_the_basis_at_reflected_directions(order):
    """M(S) = diag((-1)^l) M(-S) for det S = -1, with rotation_matrix's contract:
    eval_basis(S d) == M(S) eval_basis(d); orthogonal, and M(S^-1) = M(S)^T."""
    d = directions()
    for seed in range(3):
        reflection = random_rotation(seed) @ np.diag([1.0, -1.0, 1.0])
        matrix = orthogonal_matrix(reflection, order)
        expected = eval_basis(d @ reflection.T, order)
        assert np.abs(eval_basis(d, order) @ matrix.T - expected).max() < TOL["reflection"]
        assert np.abs(matrix @ matrix.T - np.eye(order**2)).max() < TOL["reflection"]
        inverse = orthogonal_matrix(reflection.T, order)
        assert np.abs(inverse - matrix.T).max() < TOL["reflection"]
        rotation = random_rotation(seed + 10)  # rotations go through rotation_matrix unchanged
        np.testing.assert_array_equal(
            orthogonal_matrix(rotation, order), rotation_matrix(rotation, order)
        )


def test_orthogonal_matrix_refuses_what_is_not_orthogonal():
    with pytest.raises(ValueError, match="not orthogonal"):
        orthogonal_matrix(np.diag([1.0, 1.0, 2.0]), 3)
    with pytest.raises(ValueError, match="3x3"):
        orthogonal_matrix(np.eye(4), 3)


@pytest.mark.parametrize("world", [ROTATED, MIRRORED], ids=["rotated", "mirrored"])
def test_instance_lighting_is_the_world_lighting_seen_from_the_source(world):
    """L' = M(Q^-1) L, Q the linear part of M_i M_s^-1: L'(d) = L(Q d) at every direction, and
    for a rotation L' = L @ rotation_matrix(Q) (rows: channels)."""
    scene = torus_scene(instances=[("copy", world)])
    instance = scene.instances["copy"]
    q, scale = instance_transform(scene, instance)
    expected_q = (world @ np.linalg.inv(SOURCE))[:3, :3]
    assert scale == pytest.approx(1.0) and np.abs(q - expected_q).max() < TOL["rotation"]
    signal = light_group_signals(scene.light_groups[0], 6)
    rotated = instance_lighting(scene, instance, signal)
    d = directions()
    at_q_d = eval_basis(d @ q.T, 6) @ signal.T
    assert np.abs(eval_basis(d, 6) @ rotated.T - at_q_d).max() < TOL["rotation"]
    if np.linalg.det(q) > 0:
        assert np.abs(rotated - signal @ rotation_matrix(q, 6)).max() < TOL["rotation"]


def test_uniform_scale_and_translation_leave_the_rotation():
    scaled = transform_matrix({"translate": [1, 2, 3], "rotate_deg": [0, 90, 0], "scale": 2.5})
    scene = torus_scene(transform=np.eye(4), instances=[("big", scaled)])
    q, scale = instance_transform(scene, scene.instances["big"])
    assert scale == pytest.approx(2.5)
    assert np.abs(q - transform_matrix({"rotate_deg": [0, 90, 0]})[:3, :3]).max() < 1e-12


# ---- bake and relight -----------------------------------------------------------------------


def test_an_instance_is_not_simulated_and_stores_no_transfer(tmp_path):
    alone = sushi_prt.bake(torus_scene(), seed=0)
    scene = torus_scene(instances=[("rotated", ROTATED), ("mirrored", MIRRORED)])
    result = sushi_prt.bake(scene, out=tmp_path / "bake", seed=0)
    assert set(result.sets) == {("torus", 0)}
    assert result.stats("torus")["rays_traced"] == alone.stats("torus")["rays_traced"] > 0
    np.testing.assert_array_equal(result.transfer("torus"), alone.transfer("torus"))
    assert scene.members(0) == ([scene.objects["torus"]], [])  # not a receiver nor a blocker
    assert sorted(p.name for p in (tmp_path / "bake" / "transfer").iterdir()) == ["torus.prt0.npz"]


def test_a_translated_instance_relights_as_its_source():
    scene = torus_scene(instances=[("moved", transform_matrix({"translate": [5, 0, 0]}) @ SOURCE)])
    relit = sushi_prt.relight(scene, sushi_prt.bake(scene, seed=0))
    assert np.abs(relit["moved"].vertex - relit["torus"].vertex).max() < TOL["same"]


@pytest.mark.parametrize("world", [ROTATED, MIRRORED], ids=["rotated", "mirrored"])
def test_relit_instance_matches_a_direct_bake_of_the_transformed_copy(world):
    """The instance (the source baked with seed 0, lighting carried into its frame) against
    the copy baked in place with seed 1: within k x the seed-to-seed spread of the copy's
    relit radiance, RMS and max; the wrong direction (Q for Q^-1) is far outside."""
    scene = torus_scene(instances=[("copy", world)])
    result = sushi_prt.bake(scene, seed=0)
    instance = sushi_prt.relight(scene, result)["copy"].vertex
    copy_scene = torus_scene(transform=world)
    direct = sushi_prt.relight(copy_scene, sushi_prt.bake(copy_scene, seed=1))["torus"].vertex
    rms_bound = TOL["k_rms"] * TOL["spread_rms"]
    max_bound = TOL["k_max"] * TOL["spread_max"]
    rms = float(np.sqrt(np.mean((instance - direct) ** 2)))
    worst = float(np.abs(instance - direct).max())
    assert rms < rms_bound, f"RMS {rms:.3g} vs bound {rms_bound:.3g}"
    assert worst < max_bound, f"max {worst:.3g} vs bound {max_bound:.3g}"
    q, _ = instance_transform(scene, scene.instances["copy"])
    signal = light_group_signals(scene.light_groups[0], 4)
    wrong = exit_radiance(result.transfer("torus"), signal @ orthogonal_matrix(q, 4).T)
    wrong_rms = float(np.sqrt(np.mean((wrong - direct) ** 2)))
    assert wrong_rms > 5 * rms_bound, f"wrong direction RMS {wrong_rms:.3g}"


def uv_plane(n=4, size=2.0):
    v, f = grid_plane(size, n)
    uvs = np.stack([(v[:, 0] / size) + 0.5, 0.5 - v[:, 2] / size], axis=1)
    return MeshData.from_arrays(v, f, uvs=uvs)


def texel_scene(transform=None, instances=()):
    scene = sushi_prt.Scene()
    header = (
        'PrtReceiver0 SHOrder(3) Spectral(1) TexTargets("t0", "t1", "t2", "t3", "t4", "t5", "t6")'
    )
    scene.add_object(
        "plane", mesh=uv_plane(), shader=header, transform=transform, texel_resolution=8
    )
    for name, matrix in instances:
        scene.add_object(name, instance_of="plane", transform=matrix)
    scene.add_light_group("sky", [0], LIGHTS)
    return scene


@pytest.mark.parametrize("world", [ROTATED, MIRRORED], ids=["rotated", "mirrored"])
def test_texel_instances_relight_like_the_transformed_copy(world, tmp_path):
    """A flat texel-target plane (analytic transfer, no noise): the instance's radiance image
    and vertex radiance equal those of the transformed copy baked in place; the outputs hold
    the instance's PLY and radiance image, the preview draws it, export records it."""
    scene = texel_scene(SOURCE, [("copy", world)])
    result = sushi_prt.bake(scene, seed=0)
    relit = sushi_prt.relight(scene, result)
    copy_scene = texel_scene(world)
    direct = sushi_prt.relight(copy_scene, sushi_prt.bake(copy_scene, seed=0))["plane"]
    assert relit["copy"].image.shape == direct.image.shape
    assert np.abs(relit["copy"].image - direct.image).max() < TOL["analytic_copy"]
    assert np.abs(relit["copy"].vertex - direct.vertex).max() < TOL["analytic_copy"]
    assert np.abs(relit["copy"].vertex - relit["plane"].vertex).max() > 0.05  # it did rotate

    written = write_outputs(scene, relit, tmp_path / "relit")
    names = sorted(p.name for p in written)
    assert names == sorted(
        ["plane.ply", "plane.radiance.exr", "copy.ply", "copy.radiance.exr", "preview.png"]
    )
    manifest = sushi_prt.export(scene, result, tmp_path / "export")
    (entry,) = manifest["instances"]
    assert entry["name"] == "copy" and entry["instance_of"] == "plane"
    np.testing.assert_allclose(entry["world_from_object"], world)
    q, _ = instance_transform(scene, scene.instances["copy"])
    np.testing.assert_allclose(entry["rotation"], q)
    assert entry["reflection"] == bool(np.linalg.det(world[:3, :3]) < 0)
    assert json.loads((tmp_path / "export" / "export.json").read_text())["instances"] == [entry]
    assert all(t["object"] == "plane" for t in manifest["texel_targets"])


def test_preview_shows_the_instances(tmp_path):
    from sushi_prt.config.scene import Camera
    from sushi_prt.runtime.relight import render_preview

    camera = Camera(
        origin=(0, 8, 0.01), target=(0, 0, 0), up=(0, 0, -1), fov=60, resolution=(48, 48)
    )
    left = transform_matrix({"translate": [-1.5, 0, 0]})
    right_mirrored = transform_matrix({"translate": [1.5, 0, 0]}) @ np.diag([-1.0, 1, 1, 1])
    scene = texel_scene(left, [("mirrored", right_mirrored)])
    relit = sushi_prt.relight(scene, sushi_prt.bake(scene, seed=0))
    image = render_preview(scene, relit, tmp_path / "preview.png", camera=camera, spp=1)
    left_half, right_half = image[:, :20].mean(), image[:, 28:].mean()
    assert left_half > 0.05 and right_half > 0.05, (left_half, right_half)  # both drawn, front


def test_a_source_with_other_members_warns(caplog):
    scene = torus_scene(instances=[("copy", ROTATED)])
    scene.add_object("ground", mesh=grid_plane(6.0, 2, -1.0), shader="PrtBlocker0")
    result = sushi_prt.bake(scene, seed=0)
    with caplog.at_level(logging.WARNING):
        sushi_prt.relight(scene, result)
    assert "ground" in caplog.text and "'copy'" in caplog.text


# ---- bad input ------------------------------------------------------------------------------


def write_scene(tmp_path, objects: str) -> str:
    import trimesh

    v, f = self_shadowing_mesh()
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "torus.ply")
    (tmp_path / "torus.fx").write_text(f"/*PRT\n{SHADER}\n*/\n")
    (tmp_path / "sss.fx").write_text("/*PRT\nPrtReceiver1 SSS(1) SSSMaterial(marble)\n*/\n")
    (tmp_path / "blocker.fx").write_text("/*PRT\nPrtBlocker0\n*/\n")
    path = tmp_path / "scene.toml"
    path.write_text(
        '[[object]]\nname = "torus"\nmesh = "torus.ply"\nshader = "torus.fx"\n\n' + objects
    )
    return str(path)


def raises_at(tmp_path, objects: str, line: int, *words: str) -> SceneError:
    path = write_scene(tmp_path, objects)
    with pytest.raises(SceneError) as err:
        sushi_prt.Scene.load(path)
    text = str(err.value)
    assert err.value.file == path and err.value.line == line, text
    for word in words:
        assert word in text, text
    return err.value


def test_unknown_source_is_an_error_with_a_suggestion(tmp_path):
    err = raises_at(
        tmp_path, '[[object]]\nname = "copy"\ninstance_of = "tours"\n', 8, "'copy'", "'tours'"
    )
    assert err.field == "instance_of" and err.suggestion == "torus"


def test_chains_and_cycles_are_errors(tmp_path):
    chain = (
        '[[object]]\nname = "a"\ninstance_of = "torus"\n\n'
        '[[object]]\nname = "b"\ninstance_of = "a"\n'
    )
    raises_at(tmp_path, chain, 12, "'b'", "itself an instance", "b -> a -> torus")
    cycle = (
        '[[object]]\nname = "a"\ninstance_of = "b"\n\n[[object]]\nname = "b"\ninstance_of = "a"\n'
    )
    raises_at(tmp_path, cycle, 8, "'a'", "cycle", "a -> b -> a")
    scene = torus_scene(instances=[("a", ROTATED)])
    with pytest.raises(SceneError, match="itself an instance"):
        scene.add_object("b", instance_of="a")


def test_non_uniform_scale_and_shear_are_errors_at_load(tmp_path):
    scaled = '[[object]]\nname = "copy"\ninstance_of = "torus"\ntransform = { scale = [1, 2, 1] }\n'
    err = raises_at(tmp_path, scaled, 9, "'copy'", "non-uniform scale")
    assert err.field == "transform"
    shear = np.eye(4)
    shear[0, 1] = 0.3
    with pytest.raises(SceneError, match="shear") as err:
        torus_scene(instances=[("sheared", shear @ SOURCE)])
    assert "'sheared'" in str(err.value)
    # relative to the source: a non-uniformly scaled source and a rotated copy of it are fine
    stretched = np.diag([1.0, 2.0, 1.0, 1.0])
    scene = torus_scene(
        stretched, [("ok", transform_matrix({"rotate_deg": [0, 40, 0]}) @ stretched)]
    )
    assert "ok" in scene.instances


def test_own_mesh_or_shader_on_an_instance_is_an_error(tmp_path):
    both = '[[object]]\nname = "copy"\ninstance_of = "torus"\nshader = "torus.fx"\n'
    raises_at(tmp_path, both, 9, "'copy'", "shares its shader")
    with pytest.raises(SceneError, match="shares its mesh"):
        torus_scene().add_object("copy", mesh=self_shadowing_mesh(), instance_of="torus")


def test_sources_without_transfer_and_rescaled_subsurface_are_errors(tmp_path):
    objects = (
        '[[object]]\nname = "wall"\nmesh = "torus.ply"\nshader = "blocker.fx"\n\n'
        '[[object]]\nname = "copy"\ninstance_of = "wall"\n'
    )
    raises_at(tmp_path, objects, 13, "'copy'", "no receiver material")
    objects = (
        '[[object]]\nname = "marble"\nmesh = "torus.ply"\nshader = "sss.fx"\n\n'
        '[[object]]\nname = "small"\ninstance_of = "marble"\ntransform = { scale = 0.5 }\n'
    )
    raises_at(tmp_path, objects, 14, "'small'", "subsurface")


def test_instances_are_errors_before_any_simulation(tmp_path, monkeypatch):
    """Load-time errors: nothing is baked for a file with a bad instance."""
    from sushi_prt.baking import preprocess

    calls = []
    monkeypatch.setattr(preprocess, "bake", lambda *a, **k: calls.append(a))
    path = write_scene(tmp_path, '[[object]]\nname = "x"\ninstance_of = "nope"\n')
    with pytest.raises(SceneError):
        sushi_prt.bake(sushi_prt.Scene.load(path))
    assert calls == []


# ---- symmetric pieces ----------------------------------------------------------------------


def half_ring():
    """The x <= 0 half of a ring that is symmetric about the plane x = 0 only (cut along a
    vertex ring): 400 vertices."""
    import trimesh

    torus = trimesh.creation.torus(
        major_radius=1.0, minor_radius=0.45, major_sections=48, minor_sections=16
    )
    v = np.array(torus.vertices)
    v[:, 1] *= 1.0 + 0.3 * (v[:, 2] > 0)
    v[np.abs(v[:, 0]) < 1e-9, 0] = 0.0
    faces = np.asarray(torus.faces)
    keep = faces[np.all(v[faces, 0] <= 0.0, axis=1)]
    used, inverse = np.unique(keep, return_inverse=True)
    return v[used], inverse.reshape(keep.shape)


HALF_SHADER = (
    "PrtReceiver0 SHOrder(4) Rays(256) Spectral(1) DiffuseCoef(0.8, 0.7, 0.6)\n"
    "PrtReceiver1 SHOrder(4) Rays(256) Spectral(1) DiffuseCoef(0.8, 0.7, 0.6)"
)
INDOOR = [
    {"type": "directional", "direction": [-0.3, 0.4, 0.8], "colour": [1.0, 0.6, 0.3]},
]
MIRROR_X = np.diag([-1.0, 1.0, 1.0, 1.0])


def symmetric_scene(instanced: bool, other_half_blocks: bool = True):
    """Outdoor lights: PRT material 0, the half with the other half as its blocker; indoor
    lights: material 1, the half alone. ``instanced``: the left half baked, the right half its
    mirrored instance; else the right half baked in place."""
    half = half_ring()
    scene = sushi_prt.Scene()
    baked, other = ("left", np.eye(4)), ("right", MIRROR_X)
    if not instanced:
        baked, other = other, baked
    scene.add_object(baked[0], mesh=half, shader=HALF_SHADER, transform=baked[1])
    if other_half_blocks:
        scene.add_object(f"{other[0]}_blocker", mesh=half, shader="PrtBlocker0", transform=other[1])
    if instanced:
        scene.add_object("right", instance_of="left", transform=MIRROR_X)
    scene.add_light_group("outdoor", [0], LIGHTS)
    scene.add_light_group("indoor", [1], INDOOR)
    return scene


def test_symmetric_piece_drawn_mirrored_matches_the_other_half(caplog):
    """The talk's symmetric pieces: the left half baked once (outdoor: with the right half as
    an outdoor blocker; indoor: alone), drawn mirrored as the right half, against the right
    half baked in place with the left as its blocker (seed 1): within k x its spread. Without
    the blocker half the outdoor shadow across the ring is lost, far outside."""
    scene = symmetric_scene(instanced=True)
    with caplog.at_level(logging.WARNING):
        instance = sushi_prt.relight(scene, sushi_prt.bake(scene, seed=0))["right"].vertex
    assert "carried along" not in caplog.text  # the transform maps the members onto themselves
    direct_scene = symmetric_scene(instanced=False)
    direct = sushi_prt.relight(direct_scene, sushi_prt.bake(direct_scene, seed=1))["right"].vertex
    rms_bound = TOL["k_rms"] * TOL["half_spread_rms"]
    max_bound = TOL["k_max"] * TOL["half_spread_max"]
    rms = float(np.sqrt(np.mean((instance - direct) ** 2)))
    worst = float(np.abs(instance - direct).max())
    assert rms < rms_bound, f"RMS {rms:.3g} vs bound {rms_bound:.3g}"
    assert worst < max_bound, f"max {worst:.3g} vs bound {max_bound:.3g}"
    alone = symmetric_scene(instanced=True, other_half_blocks=False)
    lost = sushi_prt.relight(alone, sushi_prt.bake(alone, seed=0))["right"].vertex
    lost_rms = float(np.sqrt(np.mean((lost - direct) ** 2)))
    # measured 3.0e-2: 4x the instance's RMS difference (7.3e-3), 3x the bound
    assert lost_rms > 2 * rms_bound, f"without the blocker half: RMS {lost_rms:.3g}"


# ---- the default scene ----------------------------------------------------------------------


def test_default_scene_bakes_one_column_for_three():
    from pathlib import Path

    scene = sushi_prt.Scene.load(Path(__file__).parents[1] / "scenes/default/hall.toml")
    instances = scene.instances
    assert {n: o.instance_of for n, o in instances.items()} == {
        "column_right_front": "column_left_front",
        "column_left_back": "column_left_front",
        "wall_right": "wall_left",  # the shell's mirrored right half (test_default_scene.py)
        "back_wall_right": "back_wall_left",
        "roof_right": "roof_left",
    }
    for index in (10, 11):  # outdoor and indoor: alone, autonomous
        assert [o.name for o in scene.members(index)[0]] == ["column_left_front"], index
        assert scene.members(index)[1] == [], index
    for index in (12, 13):  # the tinted one
        assert [o.name for o in scene.members(index)[0]] == ["column_right_back"], index
    columns = {n: o for n, o in instances.items() if o.instance_of == "column_left_front"}
    rotations = [instance_transform(scene, o)[0] for o in columns.values()]
    assert all(abs(q[1, 1] - 1.0) < 1e-12 for q in rotations)  # about the vertical ...
    assert all(np.abs(q - np.eye(3)).max() > 0.5 for q in rotations)  # ... and not trivially
    blockers = {o.name: o for o in scene.members(0)[1]}
    for name, instance in instances.items():  # each instance's shadow on the floor
        np.testing.assert_array_equal(
            blockers[f"{name}_shadow"].world_from_object, instance.world_from_object
        )


def test_a_mirror_symmetric_member_at_the_identity_maps_onto_itself(caplog):
    """A floor mirror-symmetric about x = 0 (points and triangles: its right half is its left
    half mirrored), at the identity, in the mirrored half's simulation: the mirror moves it onto
    its own surface, so no warning; the same floor moved off the mirror plane warns."""
    half_v, half_f = grid_plane(2.8, 4, -1.0)
    left = half_v - [1.6, 0.0, 0.0]  # x in [-3, -0.2]
    floor_v = np.concatenate([left, left * [-1.0, 1.0, 1.0]])
    floor_f = np.concatenate([half_f, half_f[:, ::-1] + len(left)])  # mirrored: winding reversed
    for offset, warns in ((0.0, False), (0.25, True)):
        scene = symmetric_scene(instanced=True)
        moved = floor_v + [offset, 0.0, 0.0]
        scene.add_object("floor", mesh=(moved, floor_f), shader="PrtBlocker0")
        caplog.clear()
        with caplog.at_level(logging.WARNING):
            check_autonomous(scene, scene.instances["right"])
        assert ("carried along" in caplog.text) == warns, (offset, caplog.text)
