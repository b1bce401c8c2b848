"""Animated meshes and posing: the mesh a ``BindFrame(n)`` material is simulated with.

An animated object's mesh comes with a :class:`MeshAnimation`, one of:

- ``"frames"``: a list of per-frame meshes of one topology (a scene file's
  ``mesh = ["frame0.ply", "frame1.ply"]``); frame n is the n-th mesh, as loaded (its own
  normals, colours and UVs);
- ``"morph"``: a glTF/GLB mesh with morph targets; frame n is keyframe n of the first
  animation's ``weights`` sampler, posed in closed form, ``p = base + Σ_i w_i Δ_i``
  (:func:`morph_positions`); the posed mesh has no stored normals, so they are recomputed from
  the posed positions (angle-weighted, :func:`sushi_prt.base.mesh.vertex_normals`);
- ``"skin"``: a glTF/GLB with a skin; frame n is the n-th time of the first animation's
  keyframes (the sorted union of its samplers' inputs), posed by linear blend skinning,
  ``p = Σ_k w_k J_{j_k} [p_bind, 1]`` with ``J_j = world_from_joint_j(t_n) · inverse_bind_j``
  (:func:`skin_positions`; ``JOINTS_0``, ``WEIGHTS_0``, node TRS sampled with ``LINEAR``
  (slerp for rotations) or ``STEP``); normals are recomputed. Not supported yet (posing
  raises :class:`~sushi_prt.base.errors.NotSupportedYetError` with the reason): a skinned mesh
  that also has morph targets, ``CUBICSPLINE`` channels between their keyframes.

A frame may also be named, ``BindFrame("name")``: in a mesh list, a frame's file stem
(``BindFrame("bent")`` for ``bent.ply``); in a glTF mesh with morph targets, a target's name
(``mesh.extras.targetNames``, as Blender and three.js write them), which poses the base with
that target alone at weight 1. A skin has no named frames.

glTF input (:func:`load_gltf`): the first primitive of the first mesh (triangles; ``POSITION``,
``indices``, optional ``NORMAL``, ``TEXCOORD_0`` with v flipped to "v up", ``COLOR_0``, and the
``POSITION`` deltas of its targets); the rest mesh is the base with the mesh's default
``weights`` applied (glTF's rest pose). Node transforms are ignored: the object's
``transform`` in the scene file places it.

Public names: :class:`MeshAnimation`, :func:`frame_list`, :func:`load_gltf`,
:func:`morph_positions`, :func:`skin_positions`.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError, NotSupportedYetError
from .mesh import MeshData

__all__ = ["MeshAnimation", "frame_list", "load_gltf", "morph_positions", "skin_positions"]

# glTF accessor component types -> numpy dtypes, and element sizes.
_COMPONENT = {
    5120: np.int8,
    5121: np.uint8,
    5122: np.int16,
    5123: np.uint16,
    5125: np.uint32,
    5126: np.float32,
}
_NUM = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
_TRIANGLES = 4


@dataclass(frozen=True, eq=False)
class MeshAnimation:
    """The frames an object's mesh can be posed at (module docstring).

    ``frames``: the per-frame meshes (``"frames"``); ``base`` ``(V, 3)``, ``deltas`` ``(T, V, 3)``
    and ``weights`` ``(K, T)`` (keyframe k's morph weights, ``"morph"``); ``rest`` the mesh the
    object is drawn with (topology, UVs and colours of every frame).
    """

    kind: str  # "frames" | "morph" | "skin"
    source: str  # the file (or files) the animation comes from
    rest: MeshData
    frame_count: int
    frames: tuple[MeshData, ...] = ()
    base: np.ndarray | None = None  # (V, 3) float64, the positions the deltas apply to
    deltas: np.ndarray | None = None  # (T, V, 3) float64
    weights: np.ndarray | None = None  # (K, T) float64
    joints: np.ndarray | None = None  # (V, 4) int64, skin: joint indices per vertex
    joint_weights: np.ndarray | None = None  # (V, 4) float64, skin: their weights
    joint_matrices: np.ndarray | None = None  # (K, J, 4, 4) float64, skin: J_j at keyframe k
    unsupported: str | None = None  # why this animation cannot be posed yet
    names: tuple[str, ...] = ()  # what BindFrame("name") may name (module docstring)

    def frame_mesh(self, frame: int | str) -> MeshData:
        """The mesh at a frame number (:meth:`pose`) or a frame name: a mesh list's file stem
        (that frame), or a glTF morph target's name (``mesh.extras.targetNames``: the base
        with that target alone at weight 1). An unknown name is an :class:`InputError`
        listing the names there are."""
        if not isinstance(frame, str):
            return self.pose(frame)
        if frame not in self.names:
            there = ", ".join(repr(n) for n in self.names) or "none (give a frame number)"
            raise InputError(
                f"no frame named {frame!r}; the names are: {there}",
                file=self.source,
                field="BindFrame",
            )
        k = self.names.index(frame)
        if self.kind == "frames":
            return self.pose(k)
        weights = np.zeros(len(self.deltas))
        weights[k] = 1.0
        return MeshData.from_arrays(
            morph_positions(self.base, self.deltas, weights),
            self.rest.faces,
            colors=self.rest.colors,
            uvs=self.rest.uvs,
            source=f"{self.source}#{frame}",
        )

    def pose(self, frame: int) -> MeshData:
        """The mesh at ``frame`` (0 <= frame < :attr:`frame_count`, checked by the caller)."""
        if self.unsupported is not None:
            raise NotSupportedYetError(f"{self.source}: {self.unsupported}")
        if not 0 <= frame < self.frame_count:
            raise IndexError(f"frame {frame} out of range [0, {self.frame_count})")
        if self.kind == "frames":
            return self.frames[frame]
        rest = self.rest
        if self.kind == "skin":
            positions = skin_positions(
                rest.vertices, self.joints, self.joint_weights, self.joint_matrices[frame]
            )
        else:
            positions = morph_positions(self.base, self.deltas, self.weights[frame])
        return MeshData.from_arrays(
            positions,
            rest.faces,
            colors=rest.colors,
            uvs=rest.uvs,
            source=f"{self.source}#frame{frame}",
        )


def morph_positions(base: np.ndarray, deltas: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Morphed positions ``base + Σ_i weights[i] * deltas[i]``: ``base (V, 3)``,
    ``deltas (T, V, 3)``, ``weights (T,)`` → ``(V, 3)`` float64."""
    base = np.asarray(base, dtype=np.float64)
    deltas = np.asarray(deltas, dtype=np.float64).reshape(-1, *base.shape)
    weights = np.asarray(weights, dtype=np.float64).reshape(len(deltas))
    return base + np.einsum("t,tvc->vc", weights, deltas)


def skin_positions(
    positions: np.ndarray, joints: np.ndarray, weights: np.ndarray, matrices: np.ndarray
) -> np.ndarray:
    """Linear blend skinning: ``Σ_k weights[:, k] · (matrices[joints[:, k]] @ [p, 1])``;
    ``positions (V, 3)``, ``joints (V, 4)`` int, ``weights (V, 4)``, ``matrices (J, 4, 4)``
    (joint matrices, column vectors) → ``(V, 3)`` float64."""
    p = np.asarray(positions, dtype=np.float64)
    m = np.asarray(matrices, dtype=np.float64)[np.asarray(joints)]  # (V, 4, 4, 4)
    moved = np.einsum("vkij,vj->vki", m[..., :3, :3], p) + m[..., :3, 3]  # (V, 4, 3)
    return np.einsum("vk,vkc->vc", np.asarray(weights, dtype=np.float64), moved)


def frame_list(meshes: list[MeshData], source: str) -> MeshAnimation:
    """Per-frame meshes of one topology (same vertex count and faces) as an animation; the rest
    mesh is frame 0. A frame of another topology is an :class:`InputError` naming its file."""
    if not meshes:
        raise InputError("a mesh list needs at least one mesh", file=source)
    first = meshes[0]
    for k, mesh in enumerate(meshes[1:], 1):
        if mesh.vertices.shape != first.vertices.shape or not np.array_equal(
            mesh.faces, first.faces
        ):
            raise InputError(
                f"frame {k} has {len(mesh.vertices)} vertices and {len(mesh.faces)} faces, "
                f"frame 0 ({first.source}) {len(first.vertices)} and {len(first.faces)}: "
                "the frames of a mesh list must share one topology",
                file=mesh.source,
            )
    stems = tuple(Path(m.source).stem for m in meshes)
    names = stems if len(set(stems)) == len(stems) else ()  # ambiguous stems name nothing
    return MeshAnimation("frames", source, first, len(meshes), frames=tuple(meshes), names=names)


def load_gltf(path: str | Path) -> tuple[MeshData, MeshAnimation | None]:
    """The first mesh of a glTF/GLB file at its rest pose, and its animation (``None`` when it
    has neither morph targets with an animated ``weights`` channel nor a skin)."""
    import pygltflib

    path = Path(path)
    try:
        gltf = pygltflib.GLTF2().load(str(path))
    except Exception as exc:  # pygltflib raises many types on malformed files
        raise InputError(f"cannot read glTF: {exc}", file=str(path)) from exc
    if gltf is None or not gltf.meshes:
        raise InputError("the glTF file has no mesh", file=str(path))
    primitive = gltf.meshes[0].primitives[0]
    if primitive.mode not in (None, _TRIANGLES):
        raise InputError(f"primitive mode {primitive.mode} is not triangles", file=str(path))
    attrs = primitive.attributes
    if attrs.POSITION is None:
        raise InputError("the first primitive has no POSITION", file=str(path))
    base = _accessor(gltf, path, attrs.POSITION).astype(np.float64)
    if primitive.indices is None:
        faces = np.arange(len(base)).reshape(-1, 3)
    else:
        faces = _accessor(gltf, path, primitive.indices).astype(np.int64).reshape(-1, 3)
    uvs = None
    if attrs.TEXCOORD_0 is not None:
        uvs = _accessor(gltf, path, attrs.TEXCOORD_0).astype(np.float64) * [1.0, -1.0] + [0, 1]
    colors = None
    if attrs.COLOR_0 is not None:
        colors = _accessor(gltf, path, attrs.COLOR_0).astype(np.float64)[:, :3]
    targets = primitive.targets or []
    deltas = (
        np.stack([_accessor(gltf, path, _target_position(t, path)) for t in targets]).astype(
            np.float64
        )
        if targets
        else np.zeros((0, *base.shape))
    )
    default = np.asarray(gltf.meshes[0].weights or np.zeros(len(deltas)), dtype=np.float64)
    normals = None
    if attrs.NORMAL is not None and not np.any(default):
        normals = _accessor(gltf, path, attrs.NORMAL).astype(np.float64)
    rest = MeshData.from_arrays(
        morph_positions(base, deltas, default) if len(deltas) else base,
        faces,
        normals=normals,
        colors=colors,
        uvs=uvs,
        source=str(path),
    )
    if gltf.skins:
        return rest, _skin_animation(gltf, path, rest, len(deltas))
    weights = _weight_keyframes(gltf, path, len(deltas))
    if weights is None:
        return rest, None
    extras = gltf.meshes[0].extras or {}
    names = extras.get("targetNames", []) if isinstance(extras, dict) else []
    if not (len(names) == len(deltas) and all(isinstance(n, str) for n in names)):
        names = []
    animation = MeshAnimation(
        "morph",
        str(path),
        rest,
        len(weights),
        base=base,
        deltas=deltas,
        weights=weights,
        names=tuple(names),
    )
    return rest, animation


def _target_position(target, path: Path) -> int:
    index = target.get("POSITION") if isinstance(target, dict) else target.POSITION
    if index is None:
        raise InputError("a morph target has no POSITION", file=str(path))
    return index


def _weight_keyframes(gltf, path: Path, targets: int) -> np.ndarray | None:
    """``(K, T)`` weights at the keyframes of the first animation's ``weights`` channel on a
    node of mesh 0 (cubic-spline output: the values, not the tangents), or ``None``."""
    if not gltf.animations or targets == 0:
        return None
    animation = gltf.animations[0]
    for channel in animation.channels:
        node = channel.target.node
        if channel.target.path != "weights" or node is None or gltf.nodes[node].mesh != 0:
            continue
        sampler = animation.samplers[channel.sampler]
        times = _accessor(gltf, path, sampler.input).reshape(-1)
        values = _accessor(gltf, path, sampler.output).astype(np.float64).reshape(-1, targets)
        if sampler.interpolation == "CUBICSPLINE":
            values = values.reshape(len(times), 3, targets)[:, 1]
        if len(values) != len(times):
            raise InputError(
                f"weights sampler has {len(values)} values for {len(times)} keyframes",
                file=str(path),
            )
        return values
    return None


def _accessor(gltf, path: Path, index: int) -> np.ndarray:
    """An accessor's elements, ``(count, components)`` (or ``(count,)`` for scalars)."""
    acc = gltf.accessors[index]
    if acc.sparse is not None or acc.bufferView is None:
        raise InputError(f"accessor {index}: sparse accessors are not supported", file=str(path))
    view = gltf.bufferViews[acc.bufferView]
    data = _buffer(gltf, path, view.buffer)
    dtype = np.dtype(_COMPONENT[acc.componentType]).newbyteorder("<")
    n = _NUM[acc.type]
    start = (view.byteOffset or 0) + (acc.byteOffset or 0)
    stride = view.byteStride or dtype.itemsize * n
    rows = np.ndarray(
        (acc.count, n), dtype=dtype, buffer=data, offset=start, strides=(stride, dtype.itemsize)
    ).copy()
    if acc.normalized and dtype.kind in "iu":
        rows = rows.astype(np.float64) / np.iinfo(dtype).max
    return rows[:, 0] if n == 1 else rows


def _buffer(gltf, path: Path, index: int) -> bytes:
    buffer = gltf.buffers[index]
    if buffer.uri is None:
        return gltf.binary_blob()
    if buffer.uri.startswith("data:"):
        return base64.b64decode(buffer.uri.split(",", 1)[1])
    return (path.parent / buffer.uri).read_bytes()


def _skin_animation(gltf, path: Path, rest: MeshData, targets: int) -> MeshAnimation:
    """The first skin of the node holding mesh 0, posed at the first animation's keyframes."""
    source = str(path)
    if targets:
        return MeshAnimation(
            "skin",
            source,
            rest,
            1,
            unsupported="posing a skinned glTF with morph targets is not supported yet",
        )
    attrs = gltf.meshes[0].primitives[0].attributes
    if attrs.JOINTS_0 is None or attrs.WEIGHTS_0 is None:
        raise InputError("a skinned mesh needs JOINTS_0 and WEIGHTS_0", file=source)
    holder = next((n for n in gltf.nodes if n.mesh == 0 and n.skin is not None), None)
    skin = gltf.skins[0 if holder is None else holder.skin]
    joints = _accessor(gltf, path, attrs.JOINTS_0).astype(np.int64)
    weights = _accessor(gltf, path, attrs.WEIGHTS_0).astype(np.float64)
    if skin.inverseBindMatrices is None:
        inverse_bind = np.broadcast_to(np.eye(4), (len(skin.joints), 4, 4))
    else:  # glTF matrices are column-major
        inverse_bind = _accessor(gltf, path, skin.inverseBindMatrices).reshape(-1, 4, 4)
        inverse_bind = inverse_bind.transpose(0, 2, 1).astype(np.float64)
    if joints.max(initial=0) >= len(skin.joints):
        raise InputError(f"JOINTS_0 names joint {joints.max()} of {len(skin.joints)}", file=source)
    if not gltf.animations:
        return MeshAnimation("skin", source, rest, 0)
    channels = _node_channels(gltf, path, gltf.animations[0])
    times = np.unique(np.concatenate([c[2] for c in channels])) if channels else np.zeros(0)
    parents = {child: i for i, node in enumerate(gltf.nodes) for child in node.children or []}
    matrices = np.empty((len(times), len(skin.joints), 4, 4))
    for k, t in enumerate(times):
        local = {}
        for i, node in enumerate(gltf.nodes):
            trs = [
                node.translation or [0, 0, 0],
                node.rotation or [0, 0, 0, 1],
                node.scale or [1, 1, 1],
            ]
            for node_index, path_name, times_c, values, interpolation in channels:
                if node_index == i:
                    slot = ("translation", "rotation", "scale").index(path_name)
                    sampled = _sample(times_c, values, interpolation, t, path_name == "rotation")
                    if sampled is None:
                        return MeshAnimation(
                            "skin",
                            source,
                            rest,
                            len(times),
                            unsupported=(
                                "CUBICSPLINE skin channels between their keyframes are not "
                                "supported yet"
                            ),
                        )
                    trs[slot] = sampled
            local[i] = np.asarray(node.matrix, float).reshape(4, 4).T if node.matrix else _trs(*trs)

        def world(i, local=local):
            m = local[i]
            while i in parents:
                i = parents[i]
                m = local[i] @ m
            return m

        for j, node_index in enumerate(skin.joints):
            matrices[k, j] = world(node_index) @ inverse_bind[j]
    return MeshAnimation(
        "skin",
        source,
        rest,
        len(times),
        joints=joints,
        joint_weights=weights,
        joint_matrices=matrices,
    )


def _node_channels(gltf, path: Path, animation) -> list:
    """``(node, path, times (K,), values (K, n), interpolation)`` of every TRS channel."""
    out = []
    for channel in animation.channels:
        if channel.target.path not in ("translation", "rotation", "scale"):
            continue
        sampler = animation.samplers[channel.sampler]
        times = _accessor(gltf, path, sampler.input).astype(np.float64).reshape(-1)
        n = 4 if channel.target.path == "rotation" else 3
        values = _accessor(gltf, path, sampler.output).astype(np.float64).reshape(-1, n)
        interpolation = sampler.interpolation or "LINEAR"
        if interpolation == "CUBICSPLINE":
            values = values.reshape(len(times), 3, n)[:, 1]
        out.append((channel.target.node, channel.target.path, times, values, interpolation))
    return out


def _sample(times, values, interpolation, t, rotation):
    """A channel's value at time ``t`` (clamped at the ends); ``None`` for a cubic spline
    between its keyframes."""
    k = int(np.searchsorted(times, t, side="right")) - 1
    if k < 0:
        return values[0]
    if k >= len(times) - 1 or times[k] == t or interpolation == "STEP":
        return values[min(k, len(times) - 1)]
    if interpolation == "CUBICSPLINE":
        return None
    s = (t - times[k]) / (times[k + 1] - times[k])
    a, b = values[k], values[k + 1]
    if not rotation:
        return (1 - s) * a + s * b
    dot = float(np.dot(a, b))
    if dot < 0:
        b, dot = -b, -dot
    if dot > 1 - 1e-12:
        q = (1 - s) * a + s * b
    else:
        theta = np.arccos(dot)
        q = (np.sin((1 - s) * theta) * a + np.sin(s * theta) * b) / np.sin(theta)
    return q / np.linalg.norm(q)


def _trs(translation, rotation, scale) -> np.ndarray:
    """The 4 x 4 matrix T · R · S of a glTF node (rotation a unit quaternion x, y, z, w)."""
    x, y, z, w = np.asarray(rotation, dtype=np.float64) / np.linalg.norm(rotation)
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    m = np.eye(4)
    m[:3, :3] = r * np.asarray(scale, dtype=np.float64)
    m[:3, 3] = translation
    return m
