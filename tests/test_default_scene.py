"""The bundled default scene, ``scenes/default/hall.toml``: its structure, checked without a bake.

The scene is the talk's demo: indoor/outdoor receivers with the talk's blocker shaders, the
statue's full- and small-scale subsurface materials blended at run time, a morph-target glTF
posed at two bind frames, and the hall's shell baked as its left half and drawn mirrored (the
symmetric pieces). Each test names what the scene file promises and prints both sides when it
does not hold.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np
import pytest

import sushi_prt
from sushi_prt.base.materials import MATERIALS
from sushi_prt.config.header import MAX_PRT_MATERIALS
from sushi_prt.runtime.instancing import check_autonomous, instance_transform

SCENE = Path(__file__).resolve().parents[1] / "scenes" / "default" / "hall.toml"
INDOOR_BLOCKERS = {"pedestal", "statue"}  # the talk's indoor blockers: both blocker indices
SHELL = {"wall_left": "wall_right", "back_wall_left": "back_wall_right", "roof_left": "roof_right"}
INDOOR_ONLY = {"banners"}  # hung in the dark back of the hall: only the torches light them
SMALL_SCALE = 0.12  # the small-scale statue model: 12 % of the size
SCALE_RTOL = 1e-12  # closed form: decimal literals times 0.12, float64 rounding only
MIN_POSE_DISPLACEMENT = 0.5  # metres: the wind blows the banners' hems this far at least
MIRROR = np.diag([-1.0, 1.0, 1.0])  # the shell's symmetry, x -> -x


@pytest.fixture(scope="module")
def scene() -> sushi_prt.Scene:
    return sushi_prt.Scene.load(SCENE)


def groups_of(scene) -> dict[int, list[str]]:
    """PRT index -> the names of the light groups that light it."""
    lit: dict[int, list[str]] = {}
    for group in scene.light_groups:
        for index in group.prt_indices:
            lit.setdefault(index, []).append(group.name)
    return lit


def material_groups(scene, obj) -> dict[int, str]:
    """The object's receiver indices -> the light group that lights each."""
    lit = groups_of(scene)
    return {m.index: lit[m.index][0] for m in obj.shader.receivers}


def names(objects) -> set[str]:
    return {o.name for o in objects}


def test_prt_indices_fit_the_header_range_and_each_is_lit_by_one_group(scene):
    indices = scene.prt_indices()
    assert set(indices) <= set(range(MAX_PRT_MATERIALS)), indices
    lit = groups_of(scene)
    assert sorted(lit) == list(indices), (sorted(lit), indices)
    twice = {i: g for i, g in lit.items() if len(g) != 1}
    assert not twice, f"indices lit by more than one group: {twice}"
    groups = sorted(g.name for g in scene.light_groups)
    assert groups == ["indoor", "outdoor"], groups
    for index in indices:
        receivers, _ = scene.members(index)
        assert receivers, f"PRT index {index} has no receiver"


def test_the_index_plan_comment_matches_the_scene(scene):
    plan = {}
    for line in SCENE.read_text().splitlines():
        row = re.match(r"^#\s+(\d+)\s+(outdoor|indoor)\s+(\S.*?)\s{2,}", line + "  ")
        if row:
            plan[int(row[1])] = row[2]
    lit = {i: g[0] for i, g in groups_of(scene).items()}
    assert plan == lit, (plan, lit)


def test_every_receiver_has_an_outdoor_and_an_indoor_material(scene):
    for obj in scene.objects.values():
        if not obj.shader.receivers:
            continue
        groups = sorted(set(material_groups(scene, obj).values()))
        expected = ["indoor"] if obj.name in INDOOR_ONLY else ["indoor", "outdoor"]
        assert groups == expected, (obj.name, groups, expected)


def test_indoor_materials_are_blocked_only_by_the_pedestal_and_the_statue(scene):
    lit = groups_of(scene)
    for index in scene.prt_indices():
        if lit[index] != ["indoor"]:
            continue
        receivers, blockers = scene.members(index)
        assert names(blockers) <= INDOOR_BLOCKERS, (index, names(blockers), INDOOR_BLOCKERS)
        if not names(receivers) & (set(SHELL) | {"column_left_front", "column_right_back"}):
            # every indoor simulation but the autonomous ones (shell halves, columns) holds
            # both indoor blockers, as blockers or as fellow receivers
            members = names(receivers + blockers)
            assert members >= INDOOR_BLOCKERS, (index, members, INDOOR_BLOCKERS)


def test_floor_pair_has_the_talks_blocker_groups(scene):
    floor = scene.objects["floor"]
    by_group = {g: i for i, g in material_groups(scene, floor).items()}
    outdoor, indoor = by_group["outdoor"], by_group["indoor"]
    _, blockers = scene.members(indoor)
    assert names(blockers) == INDOOR_BLOCKERS, (names(blockers), INDOOR_BLOCKERS)
    _, blockers = scene.members(outdoor)
    walls_and_roof = set(SHELL) | {f"{name}_shadow" for name in SHELL.values()}
    columns = {
        "column_left_front",
        "column_right_front_shadow",
        "column_left_back_shadow",
        "column_right_back",
    }
    expected = walls_and_roof | columns | INDOOR_BLOCKERS
    assert names(blockers) == expected, (sorted(names(blockers) ^ expected), expected)
    # the indoor blockers' shaders carry both of the floor's blocker indices; the walls' and
    # the roof's the outdoor one only
    for obj in scene.objects.values():
        blocks = {m.index for m in obj.shader.blockers} & {outdoor, indoor}
        if obj.name in INDOOR_BLOCKERS:
            assert blocks == {outdoor, indoor}, (obj.name, blocks)
        elif obj.name in walls_and_roof:
            assert blocks == {outdoor}, (obj.name, blocks)


def test_statue_blends_full_and_small_scale_subsurface(scene):
    statue = scene.objects["statue"]
    groups = material_groups(scene, statue)
    materials = {m.index: m for m in statue.shader.receivers}
    options = {i: (m.sh_order, m.spectral, m.sss) for i, m in materials.items()}
    assert len(options) == 4 and set(options.values()) == {(6, True, True)}, options
    assert len(statue.blend) == 2, statue.blend
    marble = MATERIALS["marble"]
    for key, scale in zip(statue.blend, (1.0, SMALL_SCALE), strict=True):
        assert sorted(groups[i] for i in key) == ["indoor", "outdoor"], (key, groups)
        for index in key:
            m = materials[index]
            got = (m.scattering_coef, m.absorption_coef, m.refraction)
            want = (
                scale * np.asarray(marble.sigma_s_prime),
                scale * np.asarray(marble.sigma_a),
                marble.eta,
            )
            for g, w in zip(got, want, strict=True):
                np.testing.assert_allclose(g, w, rtol=SCALE_RTOL, err_msg=f"PRT {index}")
    track = scene.tracks["statue"]
    assert track.loop and min(track.weights) == 0.0 and max(track.weights) == 1.0, track
    assert "statue_small" not in scene.objects


def test_morph_object_bind_frames_pose_different_meshes(scene):
    banners = scene.objects["banners"]
    animation = banners.animation
    kind = None if animation is None else animation.kind
    assert kind == "morph", kind
    frames = {m.index: m.bind_frame for m in banners.shader.receivers}
    assert sorted(frames.values()) == [0, 1], frames
    assert [[frames[i] for i in key] for key in banners.blend] == [[0], [1]], banners.blend
    rest, blown = animation.pose(0), animation.pose(1)
    np.testing.assert_array_equal(rest.vertices, banners.mesh.vertices)  # frame 0 is drawn
    np.testing.assert_array_equal(rest.faces, blown.faces)
    moved = np.linalg.norm(blown.vertices - rest.vertices, axis=1).max()
    assert moved > MIN_POSE_DISPLACEMENT, (moved, MIN_POSE_DISPLACEMENT)
    assert "banners" in scene.tracks


def test_shell_right_half_is_an_exact_mirrored_instance(scene, caplog):
    for source, instance_name in SHELL.items():
        instance = scene.instances[instance_name]
        assert instance.instance_of == source, (instance_name, instance.instance_of)
        q, scale = instance_transform(scene, instance)
        assert np.linalg.det(q) < 0, (instance_name, q)
        np.testing.assert_allclose(q, MIRROR, atol=1e-12, err_msg=instance_name)
        assert scale == pytest.approx(1.0), scale
        stand_in = scene.objects[f"{instance_name}_shadow"]
        assert not stand_in.shader.receivers, [m.index for m in stand_in.shader.receivers]
        np.testing.assert_array_equal(stand_in.world_from_object, instance.world_from_object)
    with caplog.at_level(logging.WARNING, logger="sushi_prt.runtime.instancing"):
        for instance in scene.instances.values():
            check_autonomous(scene, instance)
    warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert warnings == [], warnings


def test_the_shells_outdoor_simulation_is_the_left_half_and_its_mirror(scene):
    roof = scene.objects["roof_left"]
    outdoor = [i for i, g in material_groups(scene, roof).items() if g == "outdoor"]
    assert len(outdoor) == 1, outdoor
    receivers, blockers = scene.members(outdoor[0])
    assert names(receivers) == set(SHELL), names(receivers)
    assert names(blockers) == {f"{name}_shadow" for name in SHELL.values()}, names(blockers)


def test_camera_sees_the_statue_pedestal_columns_and_floor(scene):
    camera = scene.camera
    origin, target = np.asarray(camera.origin), np.asarray(camera.target)
    forward = (target - origin) / np.linalg.norm(target - origin)
    right = np.cross(forward, camera.up)
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    half_x = np.tan(np.radians(camera.fov) / 2)
    half_y = half_x * camera.resolution[1] / camera.resolution[0]
    for name in ["statue", "pedestal", "floor", *(n for n in scene.objects if "column" in n)]:
        obj = scene.lookup(name)
        if not obj.shader.receivers:
            continue
        centre = obj.world_from_object @ np.append(obj.mesh.vertices.mean(0), 1.0)
        d = centre[:3] - origin
        x, y = d @ right / (d @ forward), d @ up / (d @ forward)
        assert d @ forward > 0 and abs(x) < half_x and abs(y) < half_y, (name, x, y)
    for name in ("column_right_front", "column_left_back"):
        obj = scene.instances[name]
        d = obj.world_from_object[:3, 3] + [0, 2, 0] - origin
        x, y = d @ right / (d @ forward), d @ up / (d @ forward)
        assert abs(x) < half_x and abs(y) < half_y, (name, x, y)
