"""BindFrame posing: per-frame mesh lists and glTF morph targets (sushi_prt.base.animation),
posed in the resolution step (sushi_prt.baking.resolve.posed_object) before any ray."""

from __future__ import annotations

import numpy as np
import pygltflib
import pytest
from conftest import grid_plane
from tolerances import ANIMATION as TOL

import sushi_prt
from sushi_prt.baking.resolve import resolve_simulation
from sushi_prt.base.animation import load_gltf, morph_positions, skin_positions
from sushi_prt.base.errors import InputError, NotSupportedYetError

OPTIONS = "SHOrder(2) Rays(16)"
WEIGHTS = np.array([[0.0, 0.0], [1.0, 0.5]])  # keyframe 0: the flat plane; 1: a tilted bowl


def bowl_targets(vertices: np.ndarray) -> np.ndarray:
    """Two morph targets of the plane y = 0: a bowl (y += x² + z²) and a tilt (y += x / 2)."""
    x, z = vertices[:, 0], vertices[:, 2]
    bowl = np.stack([0 * x, x**2 + z**2, 0 * x], axis=1)
    tilt = np.stack([0 * x, x / 2, 0 * x], axis=1)
    return np.stack([bowl, tilt])


class GlbBuffers:
    """Accessors, buffer views and the binary chunk of a GLB being written."""

    def __init__(self):
        self.blobs, self.views, self.accessors = [], [], []

    def add(self, array, component, kind, target=None) -> int:
        data = np.ascontiguousarray(array).tobytes()
        offset = sum(len(b) for b in self.blobs)
        self.blobs.append(data + b"\0" * (-len(data) % 4))
        self.views.append(
            pygltflib.BufferView(buffer=0, byteOffset=offset, byteLength=len(data), target=target)
        )
        flat = np.asarray(array).reshape(len(array), -1)
        self.accessors.append(
            pygltflib.Accessor(
                bufferView=len(self.views) - 1,
                componentType=component,
                count=len(array),
                type=kind,
                min=flat.min(0).tolist() if kind == "VEC3" else None,
                max=flat.max(0).tolist() if kind == "VEC3" else None,
            )
        )
        return len(self.accessors) - 1

    def save(self, path, **gltf):
        gltf = pygltflib.GLTF2(
            scene=0,
            accessors=self.accessors,
            bufferViews=self.views,
            buffers=[pygltflib.Buffer(byteLength=sum(len(b) for b in self.blobs))],
            **gltf,
        )
        gltf.set_binary_blob(b"".join(self.blobs))
        gltf.save(str(path))
        return path


def write_morph_glb(path, vertices, faces, targets, weights, skin=False, target_names=None):
    """A GLB: one mesh with morph ``targets (T, V, 3)`` and an animation whose ``weights``
    sampler has the keyframes ``weights (K, T)`` (times 0, 1, ...); with ``skin``, a skin."""
    buffers = GlbBuffers()
    add = buffers.add

    position = add(vertices.astype(np.float32), pygltflib.FLOAT, "VEC3", pygltflib.ARRAY_BUFFER)
    indices = add(
        faces.astype(np.uint32).ravel(),
        pygltflib.UNSIGNED_INT,
        "SCALAR",
        pygltflib.ELEMENT_ARRAY_BUFFER,
    )
    target_ids = [add(t.astype(np.float32), pygltflib.FLOAT, "VEC3") for t in targets]
    times = add(np.arange(len(weights), dtype=np.float32), pygltflib.FLOAT, "SCALAR")
    values = add(weights.astype(np.float32).ravel(), pygltflib.FLOAT, "SCALAR")
    primitive = pygltflib.Primitive(
        attributes=pygltflib.Attributes(POSITION=position),
        indices=indices,
        targets=[{"POSITION": i} for i in target_ids],
    )
    return buffers.save(
        path,
        scenes=[pygltflib.Scene(nodes=[0])],
        nodes=[pygltflib.Node(mesh=0, skin=0 if skin else None)],
        meshes=[
            pygltflib.Mesh(
                primitives=[primitive],
                weights=[0.0] * len(targets),
                extras={"targetNames": target_names} if target_names else {},
            )
        ],
        animations=[
            pygltflib.Animation(
                samplers=[pygltflib.AnimationSampler(input=times, output=values)],
                channels=[
                    pygltflib.AnimationChannel(
                        sampler=0, target=pygltflib.AnimationChannelTarget(node=0, path="weights")
                    )
                ],
            )
        ],
        skins=[pygltflib.Skin(joints=[0])] if skin else [],
    )


SKIN_TIMES = {"rotation": [0.0, 1.0], "translation": [0.0, 0.5, 1.0]}
SKIN_ANGLE = np.radians(60.0)  # the child joint's rotation about z at t = 1 (0 at t = 0)
SKIN_LIFT = 0.1  # the root joint's y translation at t = 0.5 (0 at t = 0 and t = 1)


def skin_weights(vertices: np.ndarray) -> np.ndarray:
    """The child joint's weight: 1 for x > 0, 1/2 on x = 0, 0 for x < 0."""
    return np.where(vertices[:, 0] > 0, 1.0, np.where(vertices[:, 0] == 0, 0.5, 0.0))


def write_skinned_glb(path, vertices, faces):
    """A GLB skinned to a root joint (translation keyframes at t = 0, 0.5, 1) and a child joint
    at the same origin (rotation keyframes at t = 0, 1); no inverse bind matrices (identity)."""
    buffers = GlbBuffers()
    add = buffers.add
    w = skin_weights(vertices)
    position = add(vertices.astype(np.float32), pygltflib.FLOAT, "VEC3")
    indices = add(faces.astype(np.uint32).ravel(), pygltflib.UNSIGNED_INT, "SCALAR")
    joints = add(
        np.tile(np.array([0, 1, 0, 0], np.uint8), (len(w), 1)), pygltflib.UNSIGNED_BYTE, "VEC4"
    )
    weights = add(np.stack([1 - w, w, 0 * w, 0 * w], 1).astype(np.float32), pygltflib.FLOAT, "VEC4")
    half = SKIN_ANGLE / 2
    rotation = np.array([[0, 0, 0, 1], [0, 0, np.sin(half), np.cos(half)]], np.float32)
    lift = np.array([[0, 0, 0], [0, SKIN_LIFT, 0], [0, 0, 0]], np.float32)
    inputs = {
        k: add(np.array(t, np.float32), pygltflib.FLOAT, "SCALAR") for k, t in SKIN_TIMES.items()
    }
    primitive = pygltflib.Primitive(
        attributes=pygltflib.Attributes(POSITION=position, JOINTS_0=joints, WEIGHTS_0=weights),
        indices=indices,
    )
    samplers = [
        pygltflib.AnimationSampler(
            input=inputs["rotation"], output=add(rotation, pygltflib.FLOAT, "VEC4")
        ),
        pygltflib.AnimationSampler(
            input=inputs["translation"], output=add(lift, pygltflib.FLOAT, "VEC3")
        ),
    ]
    channels = [
        pygltflib.AnimationChannel(
            sampler=0, target=pygltflib.AnimationChannelTarget(node=2, path="rotation")
        ),
        pygltflib.AnimationChannel(
            sampler=1, target=pygltflib.AnimationChannelTarget(node=1, path="translation")
        ),
    ]
    return buffers.save(
        path,
        scenes=[pygltflib.Scene(nodes=[0, 1])],
        nodes=[pygltflib.Node(mesh=0, skin=0), pygltflib.Node(children=[2]), pygltflib.Node()],
        meshes=[pygltflib.Mesh(primitives=[primitive])],
        skins=[pygltflib.Skin(joints=[1, 2])],
        animations=[pygltflib.Animation(samplers=samplers, channels=channels)],
    )


def hand_skinned(vertices: np.ndarray, angle: float, lift: float) -> np.ndarray:
    """The plane posed by hand: the child joint's vertices rotated by ``angle`` about z, every
    vertex lifted by ``lift``, the seam (weights 1/2) at the average of the two."""
    c, s = np.cos(angle), np.sin(angle)
    rotated = vertices @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T
    w = skin_weights(vertices)[:, None]
    return (1 - w) * vertices + w * rotated + [0, lift, 0]


def write_ply(path, vertices, faces):
    """An ASCII PLY with float64 positions (written with repr: read back to the same bits)."""
    header = ["ply", "format ascii 1.0", f"element vertex {len(vertices)}"]
    header += [f"property double {c}" for c in "xyz"]
    header += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
    rows = [" ".join(repr(float(x)) for x in v) for v in vertices]
    rows += [" ".join(str(int(x)) for x in [3, *f]) for f in faces]
    path.write_text("\n".join([*header, "end_header", *rows]) + "\n")
    return path


@pytest.fixture
def plane():
    return grid_plane(n=4)


@pytest.fixture
def glb(tmp_path, plane):
    vertices, faces = plane
    return write_morph_glb(tmp_path / "bowl.glb", vertices, faces, bowl_targets(vertices), WEIGHTS)


def bake_transfer(tmp_path, name, mesh, shader, index=0):
    scene = sushi_prt.Scene()
    scene.add_object("plane", mesh=mesh, shader=shader)
    return sushi_prt.bake(scene, out=tmp_path / name, seed=0).transfer("plane", index=index)


# --- Posing --------------------------------------------------------------------------------------


def test_morph_positions_closed_form():
    rng = np.random.default_rng(0)
    base, deltas, w = rng.normal(size=(7, 3)), rng.normal(size=(3, 7, 3)), rng.normal(size=3)
    expected = base + w[0] * deltas[0] + w[1] * deltas[1] + w[2] * deltas[2]
    got = morph_positions(base, deltas, w)
    assert got.shape == (7, 3) and got.dtype == np.float64
    assert np.max(np.abs(got - expected)) <= TOL["morph_closed_form"]
    assert np.array_equal(morph_positions(base, np.zeros((0, 7, 3)), []), base)


def test_gltf_morph_keyframe_equals_the_hand_posed_mesh(glb, plane):
    vertices, faces = plane
    rest, animation = load_gltf(glb)
    assert animation.kind == "morph" and animation.frame_count == len(WEIGHTS)
    assert np.array_equal(rest.faces, faces)
    f32 = vertices.astype(np.float32).astype(np.float64)
    targets = bowl_targets(vertices).astype(np.float32).astype(np.float64)
    x, z = f32[:, 0], f32[:, 2]
    for frame, (w_bowl, w_tilt) in enumerate(WEIGHTS):
        posed = animation.pose(frame)
        by_hand = f32 + w_bowl * targets[0] + w_tilt * targets[1]
        assert np.max(np.abs(posed.vertices - by_hand)) <= TOL["morph_closed_form"], frame
        assert posed.normals is None  # recomputed from the posed positions
    bowl = animation.pose(1).vertices
    y = bowl[:, 1]
    assert np.max(np.abs(y - (x**2 + z**2 + 0.5 * x / 2))) <= TOL["morph_float32_target"]
    assert np.array_equal(animation.pose(0).vertices, rest.vertices)


# --- Bakes at a bind frame equal bakes of the posed mesh -----------------------------------------


def test_bind_frame_of_a_mesh_list_equals_a_bake_of_that_frame(tmp_path, plane):
    vertices, faces = plane
    bowl = vertices + bowl_targets(vertices)[0]
    f0 = write_ply(tmp_path / "frame0.ply", vertices, faces)
    f1 = write_ply(tmp_path / "frame1.ply", bowl, faces)
    posed = bake_transfer(tmp_path, "list", [f0, f1], f"PrtReceiver0 {OPTIONS} BindFrame(1)")
    direct = bake_transfer(tmp_path, "direct", f1, f"PrtReceiver0 {OPTIONS}")
    flat = bake_transfer(tmp_path, "flat", [f0, f1], f"PrtReceiver0 {OPTIONS} BindFrame(0)")
    assert posed.tobytes() == direct.tobytes()
    assert not np.array_equal(posed, flat), "the bowl shadows itself, the flat plane does not"


def test_bind_frame_of_a_morph_gltf_equals_a_bake_of_the_posed_ply(tmp_path, glb):
    _, animation = load_gltf(glb)
    posed_mesh = animation.pose(1)
    ply = write_ply(tmp_path / "posed.ply", posed_mesh.vertices, posed_mesh.faces)
    posed = bake_transfer(tmp_path, "glb", glb, f"PrtReceiver0 {OPTIONS} BindFrame(1)")
    direct = bake_transfer(tmp_path, "ply", ply, f"PrtReceiver0 {OPTIONS}")
    assert posed.tobytes() == direct.tobytes()


def test_a_named_frame_of_a_mesh_list_is_its_file_stem(tmp_path, plane):
    vertices, faces = plane
    f0 = write_ply(tmp_path / "rest.ply", vertices, faces)
    f1 = write_ply(tmp_path / "bowl.ply", vertices + bowl_targets(vertices)[0], faces)
    named = bake_transfer(tmp_path, "named", [f0, f1], f'PrtReceiver0 {OPTIONS} BindFrame("bowl")')
    numbered = bake_transfer(tmp_path, "numbered", [f0, f1], f"PrtReceiver0 {OPTIONS} BindFrame(1)")
    assert named.tobytes() == numbered.tobytes()


def test_a_named_frame_of_a_gltf_is_its_morph_target_alone(tmp_path, plane):
    vertices, faces = plane
    targets = bowl_targets(vertices)
    glb = write_morph_glb(
        tmp_path / "named.glb", vertices, faces, targets, WEIGHTS, target_names=["bowl", "tilt"]
    )
    _, animation = load_gltf(glb)
    assert animation.names == ("bowl", "tilt")
    tilted = animation.frame_mesh("tilt").vertices
    # the base with the tilt alone at weight 1, against the closed form (float32 deltas)
    expected = vertices + targets[1]
    assert np.max(np.abs(tilted - expected)) <= TOL["morph_float32_target"], tilted - expected
    ply = write_ply(tmp_path / "tilt.ply", tilted, faces)
    named = bake_transfer(tmp_path, "named", glb, f'PrtReceiver0 {OPTIONS} BindFrame("tilt")')
    direct = bake_transfer(tmp_path, "direct", ply, f"PrtReceiver0 {OPTIONS}")
    assert named.tobytes() == direct.tobytes()


def test_an_unknown_frame_name_is_a_located_error_listing_the_names(tmp_path, plane):
    vertices, faces = plane
    write_ply(tmp_path / "rest.ply", vertices, faces)
    write_ply(tmp_path / "bowl.ply", vertices + 1, faces)
    scene = write_scene(tmp_path, '["rest.ply", "bowl.ply"]', 'PrtReceiver0 BindFrame("bowel")')
    with pytest.raises(InputError) as err:
        sushi_prt.bake(scene, out=tmp_path / "out")
    assert err.value.field == "BindFrame" and err.value.line == 2, err.value
    assert "'bowel'" in err.value.message and "'rest', 'bowl'" in err.value.message, err.value
    assert not (tmp_path / "out").exists(), "a refused bake writes nothing"


def test_two_materials_each_posed_at_its_own_bind_frame(tmp_path, glb):
    _, animation = load_gltf(glb)
    shader = f"PrtReceiver0 {OPTIONS} BindFrame(0)\nPrtReceiver1 {OPTIONS} BindFrame(1)"
    scene = sushi_prt.Scene()
    scene.add_object("plane", mesh=glb, shader=shader)
    both = sushi_prt.bake(scene, out=tmp_path / "both", seed=0)
    keys = {i: resolve_simulation(scene, i).key for i in (0, 1)}
    assert keys[0] != keys[1]
    for index in (0, 1):
        mesh = animation.pose(index)
        ply = write_ply(tmp_path / f"frame{index}.ply", mesh.vertices, mesh.faces)
        direct = bake_transfer(
            tmp_path, f"direct{index}", ply, f"PrtReceiver{index} {OPTIONS}", index=index
        )
        assert both.transfer("plane", index=index).tobytes() == direct.tobytes(), index


def test_the_key_follows_the_posed_geometry_and_blockers_are_posed(tmp_path, glb, plane):
    vertices, faces = plane
    scene = sushi_prt.Scene()
    scene.add_object("floor", mesh=(vertices, faces), shader=f"PrtReceiver0 {OPTIONS}")
    scene.add_object(
        "bowl", mesh=glb, shader="PrtBlocker0 BindFrame(1)", transform={"translate": [0, 1, 0]}
    )
    (floor, bowl) = resolve_simulation(scene, 0).members
    _, animation = load_gltf(glb)
    assert np.array_equal(bowl.obj.mesh.vertices, animation.pose(1).vertices)
    assert bowl.content()["mesh"] == animation.pose(1).digest != animation.pose(0).digest
    assert np.array_equal(scene.objects["bowl"].mesh.vertices, animation.rest.vertices)


# --- Errors ---------------------------------------------------------------------------------------


def write_scene(tmp_path, mesh_toml, header):
    (tmp_path / "s.fx").write_text(f"/*PRT\n{header}\n*/\n")
    path = tmp_path / "s.toml"
    path.write_text(f'[[object]]\nname = "statue"\nmesh = {mesh_toml}\nshader = "s.fx"\n')
    return sushi_prt.Scene.load(path)


@pytest.mark.parametrize(
    "frame, mesh, message",
    [
        (2, '["f0.ply", "f1.ply"]', "beyond the 2 frames"),
        (2, '"bowl.glb"', "beyond the 2 frames"),
        (0, '"f0.ply"', "has no animation"),
    ],
)
def test_bad_bind_frames_are_located_errors_before_any_ray(
    tmp_path, glb, plane, frame, mesh, message
):
    vertices, faces = plane
    write_ply(tmp_path / "f0.ply", vertices, faces)
    write_ply(tmp_path / "f1.ply", vertices + 1, faces)
    scene = write_scene(tmp_path, mesh, f"PrtReceiver0 {OPTIONS} BindFrame({frame})")
    with pytest.raises(InputError) as err:
        sushi_prt.bake(scene, out=tmp_path / "out")
    assert message in err.value.message and "'statue'" in err.value.message
    assert err.value.file.endswith("s.fx") and err.value.line == 2
    assert err.value.field == "BindFrame"
    assert (".glb" if "glb" in mesh else "f0.ply") in err.value.message
    assert not (tmp_path / "out").exists(), "a refused bake writes nothing"


def test_mesh_list_frames_must_share_a_topology(tmp_path, plane):
    vertices, faces = plane
    write_ply(tmp_path / "f0.ply", vertices, faces)
    write_ply(tmp_path / "f1.ply", vertices, faces[:-1])
    with pytest.raises(InputError, match="one topology") as err:
        write_scene(tmp_path, '["f0.ply", "f1.ply"]', f"PrtReceiver0 {OPTIONS}")
    assert "f1.ply" in str(err.value)


def test_skinned_gltf_keyframes_equal_the_hand_posed_mesh(tmp_path, plane):
    vertices, faces = plane
    rest, animation = load_gltf(write_skinned_glb(tmp_path / "arm.glb", vertices, faces))
    assert animation.kind == "skin" and animation.frame_count == 3  # t = 0, 0.5, 1
    f32 = vertices.astype(np.float32).astype(np.float64)
    assert np.array_equal(rest.vertices, f32)
    expected = [(0.0, 0.0), (SKIN_ANGLE / 2, SKIN_LIFT), (SKIN_ANGLE, 0.0)]  # slerp at t = 1/2
    for frame, (angle, lift) in enumerate(expected):
        got = animation.pose(frame).vertices
        by_hand = hand_skinned(f32, angle, float(np.float32(lift)))
        assert np.max(np.abs(got - by_hand)) <= TOL["skin_float32_keys"], frame


def test_skin_positions_closed_form():
    rng = np.random.default_rng(1)
    p, m = rng.normal(size=(5, 3)), rng.normal(size=(3, 4, 4))
    joints, w = rng.integers(0, 3, size=(5, 4)), rng.random((5, 4))
    expected = [
        sum(w[v, k] * (m[joints[v, k]] @ [*p[v], 1.0])[:3] for k in range(4)) for v in range(5)
    ]
    got = skin_positions(p, joints, w, m)
    assert got.shape == (5, 3) and np.max(np.abs(got - expected)) <= TOL["morph_closed_form"]


def test_bind_frame_of_a_skinned_gltf_equals_a_bake_of_the_posed_ply(tmp_path, plane):
    vertices, faces = plane
    glb = write_skinned_glb(tmp_path / "arm.glb", vertices, faces)
    posed_mesh = load_gltf(glb)[1].pose(2)
    ply = write_ply(tmp_path / "posed.ply", posed_mesh.vertices, posed_mesh.faces)
    posed = bake_transfer(tmp_path, "glb", glb, f"PrtReceiver0 {OPTIONS} BindFrame(2)")
    direct = bake_transfer(tmp_path, "ply", ply, f"PrtReceiver0 {OPTIONS}")
    assert posed.tobytes() == direct.tobytes()


def test_a_skinned_gltf_with_morph_targets_is_not_supported_yet(tmp_path, plane):
    vertices, faces = plane
    write_morph_glb(
        tmp_path / "skin.glb", vertices, faces, bowl_targets(vertices), WEIGHTS, skin=True
    )
    scene = write_scene(tmp_path, '"skin.glb"', f"PrtReceiver0 {OPTIONS} BindFrame(1)")
    with pytest.raises(NotSupportedYetError, match="skin.glb") as err:
        sushi_prt.bake(scene)
    assert "'statue'" in str(err.value) and "s.fx:2" in str(err.value)
    assert "not supported yet" in str(err.value)
