"""Blend keys and tracks in ``scene.glb`` (the ``SUSHI_prt`` node's ``blend``; for bind-frame
keys glTF morph targets and a ``weights`` animation): the Khronos glTF-Validator finds no error
and no warning, the loaded scene relights as ``relight(scene, result, blend=..., time=...)``
does within the float32 bound of tests/test_gltf.py, and its posed vertices are
``blended_mesh``'s. Two small scenes: a "statue" with material keys (four receivers, two keys ×
two light groups, and one set in no key) and a "cloth" with three bind-frame keys (a mesh list
of three frames), each with an instance that has its own track; and a statue of texel targets.
"""

from __future__ import annotations

import json
import logging

import numpy as np
import pygltflib
import pytest
import trimesh
from conftest import grid_plane
from test_gltf import SCHEMA_DIR, bound, schema_validators, validate
from tolerances import GLTF_BLEND as TOL

import sushi_prt
from sushi_prt.base.errors import InputError
from sushi_prt.base.mesh import MeshData
from sushi_prt.runtime.blend import blend_coefficients, blended_mesh
from sushi_prt.runtime.export import export
from sushi_prt.runtime.gltf import EXTENSION, load_scene
from sushi_prt.runtime.relight import relight

OPTIONS = "SHOrder(2) Rays(16)"
SUN = [{"type": "directional", "direction": [0.3, 1.0, 0.2], "colour": [1.0, 0.9, 0.8]}]
LAMP = [{"type": "directional", "direction": [-0.4, 1.0, 0.1], "colour": [0.2, 0.3, 0.9]}]
# track times and positions are float32 numbers: the stored track is the scene's (tolerances.py)
STATUE_TRACK = ([0.0, 2.0, 4.0], [0.0, 1.0, 0.0])
CLOTH_TRACK = ([0.0, 1.0, 3.0], [0.5, 0.0, 2.0])  # crosses key 1 at t = 2 s
COPY_TRACK = ([0.5, 1.5], [1.0, 0.5])


def statue_scene() -> sushi_prt.Scene:
    """Material keys: receivers 0-3 (ρ in the transfer) in keys [0, 2] and [1, 3], outdoor
    (0, 1) and indoor (2, 3) light; receiver 4 (ρ at run time) in no key."""
    shader = "\n".join(
        [f"PrtReceiver{i} {OPTIONS} Spectral(1) DiffuseCoef({0.2 + 0.2 * i})" for i in range(4)]
        + [f"PrtReceiver4 {OPTIONS} DiffuseCoef(0.5, 0.4, 0.3)"]
    )
    scene = sushi_prt.Scene()
    scene.add_object("statue", mesh=grid_plane(n=3), shader=shader, blend=[[0, 2], [1, 3]])
    rotated = {"translate": [3.0, 0.0, 0.0], "rotate_deg": [0, 90, 0]}
    scene.add_object("statue_copy", instance_of="statue", transform=rotated)
    scene.add_light_group("outdoor", [0, 1, 4], SUN)
    scene.add_light_group("indoor", [2, 3], LAMP)
    scene.add_track("statue", *STATUE_TRACK, loop=True)
    scene.add_track("statue_copy", *COPY_TRACK)
    return scene


def cloth_scene(folder) -> sushi_prt.Scene:
    """Bind-frame keys: three frames of a plane lifted and tilted, keys [[1], [0], [2]] (key 0
    is frame 1: the primitive is key 0's pose, not the rest mesh); receiver 3 in no key."""
    vertices, faces = grid_plane(n=3)
    frames = []
    for k, lift in enumerate((0.0, 0.5, 1.0)):
        posed = vertices + np.outer(lift * (1.0 + vertices[:, 0]), [0.0, 1.0, 0.0])
        frames.append(folder / f"frame{k}.ply")
        trimesh.Trimesh(posed, faces, process=False).export(frames[-1])
    shader = "\n".join(
        [f"PrtReceiver{i} {OPTIONS} BindFrame({i})" for i in range(3)]
        + [f"PrtReceiver3 {OPTIONS} DiffuseCoef(0.3, 0.6, 0.4) BindFrame(0)"]
    )
    scene = sushi_prt.Scene()
    scene.add_object("cloth", mesh=frames, shader=shader, blend=[[1], [0], [2]])
    scene.add_object("cloth_copy", instance_of="cloth", transform={"translate": [3.0, 0, 0]})
    scene.add_light_group("sun", [0, 1, 2, 3], SUN)
    scene.add_track("cloth", *CLOTH_TRACK, loop=True)
    scene.add_track("cloth_copy", *COPY_TRACK)
    return scene


@pytest.fixture(scope="module")
def statue(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("statue")
    scene = statue_scene()
    result = sushi_prt.bake(scene, seed=0)
    manifest = export(scene, result, tmp / "export")
    return scene, result, manifest, tmp / "export" / "scene.glb"


@pytest.fixture(scope="module")
def cloth(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cloth")
    scene = cloth_scene(tmp)
    result = sushi_prt.bake(scene, seed=0)
    manifest = export(scene, result, tmp / "export")
    return scene, result, manifest, tmp / "export" / "scene.glb"


@pytest.fixture(params=["statue", "cloth"])
def blended(request):
    return request.getfixturevalue(request.param)


def assert_clean(report: dict) -> None:
    """No error and no warning (infos — the unknown extension, accessors only it uses — stay)."""
    issues = report["issues"]
    bad = [m for m in issues["messages"] if m["severity"] <= 1]
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, json.dumps(bad[:10], indent=1)


def assert_relights_alike(scene, result, runtime, blend=None, time=None) -> None:
    """Every node of the loaded scene against relight, per vertex, within the float32 signal
    bound of each set times its key coefficient; the coefficients themselves are equal."""
    relit = relight(scene, result, blend=blend, time=time)
    ours = runtime.relight(blend=blend, time=time)
    assert sorted(ours) == sorted(relit)
    for name, node in runtime.nodes.items():
        c = node.blend.coefficients(name, blend, time)
        assert c.tolist() == blend_coefficients(scene, scene.lookup(name), blend, time).tolist()
        allowed = sum(
            bound(ts.transfer, node.lighting(ts), node.blend.weight(ts.prt_index, c))
            for ts in node.sets
        )
        err = np.abs(ours[name]["vertex"] - relit[name].vertex)
        assert np.all(err <= allowed), (name, blend, time, err.max(), allowed.min())


def test_blended_scenes_export_clean_glbs_that_follow_the_schemas(blended):
    *_, glb = blended
    assert_clean(validate(glb))
    validators = schema_validators()
    gltf = pygltflib.GLTF2.load_binary(str(glb))
    validators["glTF.SUSHI_prt.schema.json"].validate(gltf.extensions[EXTENSION])
    for node in gltf.nodes:
        validators["node.SUSHI_prt.schema.json"].validate(node.extensions[EXTENSION])
        assert "blend" in node.extensions[EXTENSION], node.name
    broken = {"keys": [[0]]}  # a blend needs two keys
    assert not validators["blend.schema.json"].is_valid(broken)


def test_the_readme_blend_example_follows_the_schemas():
    text = (SCHEMA_DIR.parent / "README.md").read_text()
    blocks = [b.split("```", 1)[0] for b in text.split("```json\n")[1:]]
    (example,) = [json.loads(b) for b in blocks if '"blend"' in b]
    validators = schema_validators()
    for node in example["nodes"]:
        validators["node.SUSHI_prt.schema.json"].validate(node["extensions"][EXTENSION])


def test_keys_and_tracks_are_written_as_in_the_scene(statue):
    scene, _, manifest, glb = statue
    runtime = load_scene(glb)
    for name in ("statue", "statue_copy"):
        blend = runtime.nodes[name].blend
        assert blend.keys == ((0, 2), (1, 3)) and blend.deltas is None
        track = scene.tracks[name]
        assert (blend.track.times, blend.track.weights) == (track.times, track.weights)
        assert blend.track.loop == track.loop and blend.animation is None
    gltf = pygltflib.GLTF2.load_binary(str(glb))
    assert not gltf.animations, "material keys: the track is in the extension only"
    assert not gltf.meshes[0].primitives[0].targets
    by_name = {b["object"]: b for b in manifest["blends"]}
    assert by_name["statue"]["keys"] == [[0, 2], [1, 3]]
    assert by_name["statue"]["bind_frames"] is None
    assert by_name["statue_copy"]["track"] == {
        "times": COPY_TRACK[0],
        "weights": COPY_TRACK[1],
        "loop": False,
    }
    keys = {e["prt_index"]: e.get("blend_key") for e in manifest["vertex"]}
    assert keys == {0: 0, 1: 1, 2: 0, 3: 1, 4: None}


@pytest.mark.parametrize("weight", [0.0, 1.0, 0.3])
def test_the_loaded_scene_relights_like_relight_at_a_blend(blended, weight):
    scene, result, _, glb = blended
    name = next(iter(scene.objects))
    assert_relights_alike(scene, result, load_scene(glb), blend={name: (0, 1, weight)})


@pytest.mark.parametrize("time", [None, 0.3, 1.75, 2.0, 2.5, 3.7, 9.0])
def test_the_loaded_scene_relights_like_relight_at_a_track_time(blended, time):
    scene, result, _, glb = blended
    assert_relights_alike(scene, result, load_scene(glb), time=time)


def test_key_weights_0_and_1_are_the_keys_alone(statue):
    scene, result, _, glb = statue
    node = load_scene(glb).nodes["statue"]
    for weight, (kept, dropped) in ((0.0, ((0, 2), (1, 3))), (1.0, ((1, 3), (0, 2)))):
        c = node.blend.coefficients("statue", {"statue": (0, 1, weight)})
        assert [node.blend.weight(i, c) for i in (*kept, *dropped, 4)] == [1, 1, 0, 0, 1]


def test_bind_frame_keys_are_morph_targets_posed_like_blended_mesh(cloth):
    scene, _, manifest, glb = cloth
    runtime = load_scene(glb)
    obj = scene.objects["cloth"]
    gltf = pygltflib.GLTF2.load_binary(str(glb))
    (holder,) = [n for n in gltf.nodes if n.name == "cloth"]
    mesh = gltf.meshes[holder.mesh]
    assert len(mesh.primitives[0].targets) == 2 and mesh.extras["targetNames"] == ["key1", "key2"]
    assert mesh.weights == blend_coefficients(scene, obj)[1:].tolist() == [0.5, 0.0]
    key0 = obj.animation.pose(1).vertices  # key 0 is frame 1
    node = runtime.nodes["cloth"]
    assert np.abs(node.vertices - key0).max() <= TOL["pose_float32"] * np.abs(key0).max()
    assert node.blend.deltas.shape == (2, len(key0), 3)
    cases = [({"cloth": (0, 1, w)}, None) for w in (0.0, 1.0, 0.3)]
    cases += [({"cloth": (2, 0, 0.25)}, None)] + [(None, t) for t in (None, 0.3, 1.75, 2.5, 3.7)]
    for name in ("cloth", "cloth_copy"):
        node, obj = runtime.nodes[name], scene.lookup(name)
        for blend, time in cases:
            c = blend_coefficients(scene, obj, blend, time)
            theirs = blended_mesh(obj, c).vertices
            ours = node.posed_vertices(blend, time)
            scale = np.abs(node.vertices) + np.einsum("k,kvc->vc", c[1:], np.abs(node.blend.deltas))
            err = np.abs(ours - theirs)
            assert np.all(err <= TOL["pose_float32"] * scale), (name, blend, time, err.max())
    by_name = {b["object"]: b for b in manifest["blends"]}
    assert by_name["cloth"]["bind_frames"] == [1, 0, 2]
    assert by_name["cloth_copy"]["instance_of"] == "cloth"


def test_the_weights_animation_plays_the_track(cloth):
    scene, *_, glb = cloth
    gltf = pygltflib.GLTF2.load_binary(str(glb))
    runtime = load_scene(glb)
    blob = gltf.binary_blob()

    def read(index):
        acc = gltf.accessors[index]
        start = gltf.bufferViews[acc.bufferView].byteOffset + (acc.byteOffset or 0)
        return np.frombuffer(blob, np.float32, acc.count, start).astype(np.float64)

    names = [n.name for n in gltf.nodes]
    for name, count in (("cloth", 4), ("cloth_copy", 2)):  # cloth: + the crossing at 2 s
        animation = gltf.animations[runtime.nodes[name].blend.animation]
        (channel,) = animation.channels
        assert (names[channel.target.node], channel.target.path) == (name, "weights")
        sampler = animation.samplers[channel.sampler]
        assert sampler.interpolation == "LINEAR"
        times = read(sampler.input)
        weights = read(sampler.output).reshape(len(times), 2)
        assert len(times) == count, times
        track = scene.tracks[name]
        slope = np.abs(np.diff(track.weights) / np.diff(track.times)).max()
        allowed = TOL["animation_float32"] * (1.0 + max(track.times) * slope)
        # a looping track is at its first position again at times[-1]; the clip ends there
        for t in np.linspace(track.times[0], track.times[-1], 40, endpoint=not track.loop):
            sampled = [np.interp(t, times, weights[:, j]) for j in range(2)]
            expected = blend_coefficients(scene, scene.lookup(name), None, t)[1:]
            assert np.abs(sampled - expected).max() <= allowed, (name, t, sampled, expected)


def test_a_track_before_0_s_stays_in_the_extension(tmp_path, caplog):
    scene = sushi_prt.Scene()
    vertices, faces = grid_plane(n=2)
    frames = [(vertices, faces), (vertices + [0.0, 0.5, 0.0], faces)]
    meshes = [MeshData.from_arrays(v, f, source=f"f{k}.ply") for k, (v, f) in enumerate(frames)]
    shader = f"PrtReceiver0 {OPTIONS} BindFrame(0)\nPrtReceiver1 {OPTIONS} BindFrame(1)"
    scene.add_object("flag", mesh=meshes, shader=shader, blend=[[0], [1]])
    scene.add_light_group("sun", [0, 1], SUN)
    scene.add_track("flag", [-1.0, 1.0], [0.0, 1.0])
    result = sushi_prt.bake(scene, seed=0)
    with caplog.at_level(logging.WARNING, logger="sushi_prt.runtime.gltf"):
        export(scene, result, tmp_path / "export")
    assert "starts at -1 s" in caplog.text
    glb = tmp_path / "export" / "scene.glb"
    assert_clean(validate(glb))
    gltf = pygltflib.GLTF2.load_binary(str(glb))
    assert not gltf.animations and len(gltf.meshes[0].primitives[0].targets) == 1
    node = load_scene(glb).nodes["flag"]
    assert node.blend.track.times == (-1.0, 1.0) and node.blend.animation is None
    assert node.blend.coefficients("flag", time=0.0).tolist() == [0.5, 0.5]


def test_a_blend_naming_an_unknown_node_or_key_is_an_error(statue):
    *_, glb = statue
    runtime = load_scene(glb)
    with pytest.raises(InputError, match="'cloth'"):
        runtime.relight(blend={"cloth": (0, 1, 0.5)})
    with pytest.raises(InputError, match="keys 0..1"):
        runtime.relight(blend={"statue": (0, 2, 0.5)})


def test_texel_target_keys_relight_like_relight_per_texel(tmp_path):
    from test_gltf import uv_plane

    header = f"{OPTIONS} Spectral(1) Dilation(1)"
    shader = "\n".join(
        f'PrtReceiver{i} {header} DiffuseCoef({0.2 + 0.2 * i}) TexTargets("m{i}a", "m{i}b", '
        f'"m{i}c")'
        for i in range(4)
    )
    scene = sushi_prt.Scene()
    scene.add_object(
        "statue", mesh=uv_plane(4), shader=shader, blend=[[0, 2], [1, 3]], texel_resolution=8
    )
    scene.add_light_group("outdoor", [0, 1], SUN)
    scene.add_light_group("indoor", [2, 3], LAMP)
    scene.add_track("statue", *STATUE_TRACK)
    result = sushi_prt.bake(scene, seed=0)
    export(scene, result, tmp_path / "export")
    glb = tmp_path / "export" / "scene.glb"
    assert_clean(validate(glb))
    node = load_scene(glb).nodes["statue"]
    xy = node.sets[0].texels["xy"]
    for blend, time in (({"statue": (0, 1, 0.3)}, None), (None, 2.5)):
        theirs = relight(scene, result, blend=blend, time=time)["statue"].image[xy[:, 1], xy[:, 0]]
        ours = node.exit_radiance(blend, time)["texel"]
        c = node.blend.coefficients("statue", blend, time)
        allowed = sum(
            bound(ts.transfer, node.lighting(ts), node.blend.weight(ts.prt_index, c))
            for ts in node.sets
        )
        err = np.abs(ours - theirs)
        assert np.all(err <= allowed), (blend, time, err.max())
