"""The runtime scene as glTF 2.0: ``scene.glb`` with the PRT data in the ``SUSHI_prt`` extension.

:func:`write_scene_glb` (called by :func:`sushi_prt.runtime.export.export`, after the texel
targets and per-vertex files are written) packs every receiving object of a bake into one binary
glTF: one node per object (its ``world_from_object`` as the node matrix) with one triangle mesh
— the runtime mesh where export resamples onto one, else the simulation mesh, or the texel
layout's mesh for objects with texel targets — and, in the ``SUSHI_prt`` extension
(``docs/extensions/SUSHI_prt/README.md`` is the specification, with its JSON schemas):

- one *transfer set* per (object, PRT material index): the transfer as a float32 accessor of
  ``N · C · n²`` scalars, row-major ``(N, C·n²)`` with column ``c·n² + (l² + l + m)`` (channel
  major), ``N`` the primitive's vertices or the set's texels (then with their ``(x, y)``, face and
  barycentric coordinates, and the URIs of the EXR texel targets export wrote); the albedo and
  whether shading applies it (:mod:`sushi_prt.runtime.albedo`); the SSS exit factor; for a
  CPCA-compressed set (:mod:`sushi_prt.runtime.cpca`) its cluster means and bases (float16
  bit patterns at the runtime's precision) instead of the rows, with its weights and cluster
  ids at their stored precision — per vertex as application-specific vertex attributes of the
  primitive, ``_PRT_WEIGHTS0 .. _PRT_WEIGHTS{v-1}`` (VEC4, normalized BYTE for snorm8) and
  ``_PRT_CLUSTER`` (SCALAR unsigned byte/short, padded to a 4-byte stride), per texel as
  accessors in texel order; BC3 copies of texel targets (:mod:`sushi_prt.runtime.bc3`; of a
  CPCA set, its weight targets) by URI and as blocks in the buffer;
- the light groups: their lights' parameters (the scene file's tables) and their summed SH
  signals ``(3, n²)`` per order (:func:`sushi_prt.runtime.lighting.light_group_signals`);
- instances (:mod:`sushi_prt.runtime.instancing`): nodes sharing their source's mesh and sets,
  with the rotation that carries the lighting into the source's frame;
- blend keys (:mod:`sushi_prt.runtime.blend`): a blended node's keys as transfer-set indices and
  its track (times, blend positions, loop). Bind-frame keys are also plain glTF: the primitive
  is key 0's pose and has K − 1 morph targets, the POSITION and NORMAL deltas of keys 1 .. K − 1
  from it, so morph weight j − 1 is the key coefficient c_j (c_0 = 1 − Σ weights); the mesh's
  default ``weights`` are the pose at 0 s, and the track is a glTF animation of the node's
  ``weights`` (:func:`_morph_keyframes`). Material keys keep the track in the extension only.

Blockers are culled. :func:`load_scene` reads the file back into a :class:`RuntimeScene`
whose :meth:`RuntimeNode.exit_radiance` shades each node exactly as
:func:`sushi_prt.runtime.relight.relight` does per vertex and per texel (view-independent: an
SSS set's cosine-weighted exit factor), taking relight's ``blend`` and ``time``
(:meth:`RuntimeScene.relight` for every node); :meth:`RuntimeNode.posed_vertices` gives the
blended positions of bind-frame keys, as :func:`sushi_prt.runtime.blend.blended_mesh`.

Public names: :data:`EXTENSION`, :data:`EXTENSION_VERSION`, :func:`write_scene_glb`,
:func:`load_scene`, :class:`RuntimeScene`, :class:`RuntimeNode`, :class:`RuntimeSet`,
:class:`RuntimeLightGroup`, :class:`RuntimeBlend`.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..baking.preprocess import BakeResult
from ..baking.store import SCHEMA_VERSION, TransferSet
from ..base.animation import morph_positions
from ..base.atomic import atomic_write
from ..base.errors import InputError
from ..base.imageio import read_exr
from ..base.mesh import vertex_normals
from ..config.scene import Camera, Scene, Track
from ..sh.orthogonal import orthogonal_matrix
from ..sh.transfer import ALBEDO_AT_RUNTIME, ALBEDO_IN_TRANSFER, exit_factor
from ..surface import textures
from . import bc3, cpca
from .blend import Blend, blend_coefficients, blended_mesh, coefficients_of, key_coefficients
from .lighting import light_group_signals

__all__ = [
    "EXTENSION",
    "EXTENSION_VERSION",
    "RuntimeBlend",
    "RuntimeLightGroup",
    "RuntimeNode",
    "RuntimeScene",
    "RuntimeSet",
    "load_scene",
    "write_scene_glb",
]

log = logging.getLogger(__name__)

EXTENSION = "SUSHI_prt"
EXTENSION_VERSION = 1

# glTF enums
_FLOAT, _UBYTE, _USHORT, _UINT = 5126, 5121, 5123, 5125
_BYTE, _SHORT = 5120, 5122
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_TRIANGLES = 4
_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
_DTYPES = {
    _FLOAT: np.float32,
    _BYTE: np.int8,
    _UBYTE: np.uint8,
    _SHORT: np.int16,
    _USHORT: np.uint16,
    _UINT: np.uint32,
}
_WEIGHT_PRECISION = {8: "snorm8", 16: "snorm16", 32: "float32"}  # CPCA weights as stored
_TABLE_PRECISION = {16: "float16", 32: "float32"}  # CPCA cluster tables as stored

CONVENTION = {
    "basis": "real orthonormal SH, Condon-Shortley phase (D3DX / DirectXSH)",
    "index": "l*l + l + m",
    "transfer": "t_i = (rho/pi) integral Y_i(s) V(s) max(n.s, 0) ds; exit radiance sum_i L_i t_i",
    "lighting": "linear RGB radiance SH, (3, n*n) row-major",
    "layout": "row-major (N, C*n*n) float32, column c*n*n + i (channel-major)",
}


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------


def write_scene_glb(
    scene: Scene, result: BakeResult, out: str | os.PathLike, manifest: dict
) -> Path:
    """Write ``<out>/scene.glb`` (atomically) from a bake and the export manifest ``manifest``
    that :func:`~sushi_prt.runtime.export.export` returned for folder ``out`` (the per-vertex
    transfer and albedo files it lists are read back from there). Returns the path."""
    import pygltflib as gl

    out = Path(out)
    entries = {
        (e["object"], e["prt_index"]): e for e in manifest["vertex"] + manifest["texel_targets"]
    }
    writer = _Writer()
    groups, group_of = _light_groups(scene, result)
    nodes, sets = [], []
    animations: list = []  # blend tracks of bind-frame keys, played on the nodes' morph weights
    for obj in scene.objects.values():
        own = sorted(
            (ts for (name, _), ts in result.sets.items() if name == obj.name),
            key=lambda ts: ts.prt_index,
        )
        if not own:
            continue  # a pure blocker: culled
        layout = next((ts.layout for ts in own if ts.layout is not None), None)
        poses = _key_poses(obj, layout)  # bind-frame blend keys: the drawn mesh at each key
        drawn = obj if poses is None else dataclasses.replace(obj, mesh=poses[0])
        mesh, vmap = _runtime_mesh(drawn, layout)
        primitive = writer.mesh_primitive(mesh)
        if poses is not None:  # keys 1 .. K - 1 relative to key 0
            primitive.targets = _morph_targets(writer, poses, layout)
        node_sets = []
        for ts in own:
            entry = entries[(ts.object, ts.prt_index)]
            sets.append(
                _set_json(writer, ts, entry, out, vmap, group_of.get(ts.prt_index), primitive)
            )
            node_sets.append(len(sets) - 1)
        node = gl.Node(
            name=obj.name,
            mesh=len(writer.meshes),
            extensions={EXTENSION: {"transferSets": node_sets}},
        )
        if not np.array_equal(obj.world_from_object, np.eye(4)):
            node.matrix = [float(v) for v in np.asarray(obj.world_from_object).T.ravel()]
        if vmap is not None:
            node.extensions[EXTENSION]["vertexMap"] = writer.accessor(vmap.astype(np.uint32))
            node.extensions[EXTENSION]["sourceVertexCount"] = len(obj.mesh.vertices)
        writer.meshes.append(gl.Mesh(name=obj.name, primitives=[primitive]))
        if obj.blend:
            set_of = {ts.prt_index: k for ts, k in zip(own, node_sets, strict=True)}
            _add_blend(writer, scene, obj, node, len(nodes), set_of, poses is not None, animations)
        nodes.append(node)
    node_of = {node.name: k for k, node in enumerate(nodes)}
    for entry in manifest.get("instances", []):  # drawn copies sharing a source's bake
        source = node_of.get(entry["instance_of"])
        if source is None:
            continue  # the source is a pure blocker: culled with it
        ext = {
            "instanceOf": source,
            "lightingRotation": [float(v) for v in np.asarray(entry["rotation"]).ravel()],
        }
        world = np.asarray(entry["world_from_object"], dtype=np.float64)
        matrix = [float(v) for v in world.T.ravel()]
        mesh = nodes[source].mesh
        node = gl.Node(name=entry["name"], mesh=mesh, matrix=matrix, extensions={EXTENSION: ext})
        blended = nodes[source].extensions[EXTENSION].get("blend")
        if blended is not None:  # the source's keys, the instance's own track
            own_sets = nodes[source].extensions[EXTENSION]["transferSets"]
            set_of = {sets[k]["prtIndex"]: k for k in own_sets}
            morph = bool(blended.get("morphTargets"))
            obj = scene.lookup(entry["name"])
            _add_blend(writer, scene, obj, node, len(nodes), set_of, morph, animations)
        nodes.append(node)
    light_groups = []
    for group, orders in groups:
        signals = [
            {"shOrder": order, "signal": writer.accessor(light_group_signals(group, order))}
            for order in sorted(orders)
        ]
        light_groups.append(
            {
                "name": group.name,
                "prtIndices": list(group.prt_indices),
                "window": group.window,
                "lights": [_json_value(dict(light)) for light in group.lights],
                "signals": signals,
            }
        )
    root = {
        "version": EXTENSION_VERSION,
        "convention": CONVENTION,
        "transferSets": sets,
        "lightGroups": light_groups,
        "bake": {
            "schemaVersion": SCHEMA_VERSION,
            "seed": result.meta.get("seed"),
            "versions": result.meta.get("versions", {}),
        },
    }
    if scene.camera is not None:  # the scene file's camera (Mitsuba's: fov is horizontal)
        camera = scene.camera
        root["camera"] = {
            "origin": [float(v) for v in camera.origin],
            "target": [float(v) for v in camera.target],
            "up": [float(v) for v in camera.up],
            "fov": float(camera.fov),
            "resolution": [int(v) for v in camera.resolution],
        }
    gltf = gl.GLTF2(
        asset=gl.Asset(version="2.0", generator="sushi-prt"),
        scene=0,
        scenes=[gl.Scene(name=scene.name, nodes=list(range(len(nodes))))],
        nodes=nodes,
        meshes=writer.meshes,
        animations=animations,
        accessors=writer.accessors,
        bufferViews=writer.views,
        buffers=[gl.Buffer(byteLength=len(writer.blob))],
        extensionsUsed=[EXTENSION],
        extensions={EXTENSION: _json_value(root)},
    )
    gltf.set_binary_blob(bytes(writer.blob))
    data = b"".join(gltf.save_to_bytes())
    path = out / "scene.glb"
    atomic_write(path, lambda tmp: Path(tmp).write_bytes(data))
    log.info(
        "wrote %s (%d nodes, %d transfer sets, %d bytes)", path, len(nodes), len(sets), len(data)
    )
    return path


class _Writer:
    """Accumulates the binary buffer, its bufferViews, accessors and meshes."""

    def __init__(self):
        self.blob = bytearray()
        self.views: list = []
        self.accessors: list = []
        self.meshes: list = []

    def accessor(
        self,
        array,
        kind: str = "SCALAR",
        target=None,
        bounds: bool = False,
        normalized: bool = False,
    ) -> int:
        """Append ``array`` (rows of ``kind``) as a bufferView + accessor; returns its index.
        Vertex attributes (``target`` ARRAY_BUFFER) whose element is not a multiple of 4 bytes
        are padded to a 4-byte ``byteStride``, as glTF requires."""
        import pygltflib as gl

        array = np.ascontiguousarray(array)
        if array.dtype == np.float64:
            array = array.astype(np.float32)
        component = {v: k for k, v in _DTYPES.items()}[array.dtype.type]
        rows = array.reshape(-1, _COMPONENTS[kind])
        if component == _FLOAT and not np.all(np.isfinite(rows)):
            raise InputError("non-finite values cannot go into scene.glb")
        data, stride = rows.tobytes(), None
        element = rows.itemsize * rows.shape[1]
        if target == _ARRAY_BUFFER and element % 4:
            stride = element + (-element % 4)
            padded = np.zeros((len(rows), stride), dtype=np.uint8)
            padded[:, :element] = rows.view(np.uint8).reshape(len(rows), element)
            data = padded.tobytes()
        self.blob += b"\0" * (-len(self.blob) % 4)
        self.views.append(
            gl.BufferView(
                buffer=0,
                byteOffset=len(self.blob),
                byteLength=len(data),
                byteStride=stride,
                target=target,
            )
        )
        self.blob += data
        acc = gl.Accessor(
            bufferView=len(self.views) - 1,
            componentType=component,
            count=len(rows),
            type=kind,
            normalized=True if normalized else None,
        )
        if bounds:
            acc.min = [float(v) for v in rows.min(axis=0)]
            acc.max = [float(v) for v in rows.max(axis=0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def view(self, data: bytes) -> int:
        """Append raw bytes (e.g. BC3 blocks) as a bufferView with no accessor; its index."""
        import pygltflib as gl

        self.blob += b"\0" * (-len(self.blob) % 4)
        self.views.append(
            gl.BufferView(buffer=0, byteOffset=len(self.blob), byteLength=len(data))
        )
        self.blob += data
        return len(self.views) - 1

    def mesh_primitive(self, mesh: dict):
        """One indexed TRIANGLES primitive from ``mesh`` (:func:`_runtime_mesh`)."""
        import pygltflib as gl

        attributes = gl.Attributes(
            POSITION=self.accessor(mesh["positions"], "VEC3", _ARRAY_BUFFER, bounds=True),
            NORMAL=self.accessor(mesh["normals"], "VEC3", _ARRAY_BUFFER),
        )
        if mesh["uvs"] is not None:  # glTF's v points down: (u, 1 - v)
            uvs = np.column_stack([mesh["uvs"][:, 0], 1.0 - mesh["uvs"][:, 1]])
            attributes.TEXCOORD_0 = self.accessor(uvs, "VEC2", _ARRAY_BUFFER)
        indices = self.accessor(mesh["faces"].astype(np.uint32), "SCALAR", _ELEMENT_ARRAY_BUFFER)
        return gl.Primitive(attributes=attributes, indices=indices, mode=_TRIANGLES)


def _light_groups(scene: Scene, result: BakeResult) -> tuple[list, dict[int, int]]:
    """The scene's light groups with the SH orders of the sets each lights, and the group (its
    position in that list) lighting each PRT index — the first that names it, as relight."""
    groups = [(group, set()) for group in scene.light_groups]
    group_of: dict[int, int] = {}
    for k, (group, _) in enumerate(groups):
        for index in group.prt_indices:
            group_of.setdefault(index, k)
    for (_, index), ts in result.sets.items():
        if index in group_of:
            groups[group_of[index]][1].add(_order(ts))
    return groups, group_of


def _order(ts: TransferSet) -> int:
    return int(round(np.sqrt(ts.transfer.shape[-1])))


def _runtime_mesh(obj, layout) -> tuple[dict, np.ndarray | None]:
    """The mesh written for ``obj`` and, when its vertices are not the mesh's (a texel layout
    split at seams), the mesh vertex of each written vertex."""
    vmap = None
    if layout is not None:
        if obj.runtime_mesh is not None:
            log.warning(
                "%s: texel targets are on the simulation mesh; scene.glb uses it, not the "
                "runtime mesh",
                obj.name,
            )
        mesh = obj.mesh
        vmap = np.asarray(layout["layout_vmap"], dtype=np.int64)
        faces = np.asarray(layout["layout_faces"], dtype=np.int64)
        uvs = np.asarray(layout["layout_uvs"], dtype=np.float64)
        if len(vmap) == len(mesh.vertices) and np.array_equal(vmap, np.arange(len(vmap))):
            vmap_out = None
        else:
            vmap_out = vmap
        normals = _normals(mesh)[vmap]
        return (
            {"positions": mesh.vertices[vmap], "normals": normals, "uvs": uvs, "faces": faces},
            vmap_out,
        )
    mesh = obj.runtime_mesh if obj.runtime_mesh is not None else obj.mesh
    return (
        {
            "positions": mesh.vertices,
            "normals": _normals(mesh),
            "uvs": mesh.uvs,
            "faces": mesh.faces,
        },
        vmap,
    )


def _normals(mesh) -> np.ndarray:
    """Unit normals (glTF requires unit length): the file's or angle-weighted ones; a vertex
    no face references gets +z."""
    normals = (
        mesh.normals if mesh.normals is not None else vertex_normals(mesh.vertices, mesh.faces)
    )
    normals = np.asarray(normals, dtype=np.float64)
    length = np.linalg.norm(normals, axis=1)
    bad = ~(length > 1e-12)
    normals = normals / np.where(bad, 1.0, length)[:, None]
    normals[bad] = (0.0, 0.0, 1.0)
    return normals


def _set_json(
    writer, ts: TransferSet, entry: dict, out: Path, vmap, group: int | None, primitive=None
) -> dict:
    """The extension's transfer-set object of ``ts`` (its arrays appended to ``writer``);
    ``entry`` is its export-manifest entry, ``group`` the index of its light group,
    ``primitive`` the node's primitive (a per-vertex CPCA set adds its vertex attributes)."""
    settings = ts.meta["settings"]
    order = _order(ts)
    channels = ts.transfer.shape[1]
    rows = ts.transfer.reshape(len(ts.transfer), channels * order * order)
    result: dict = {
        "prtIndex": ts.prt_index,
        "shOrder": order,
        "channels": channels,
        "target": "vertex" if ts.layout is None else "texel",
    }
    if group is not None:
        result["lightGroup"] = group
    if "cpca" in entry:  # compressed: the cluster tables, weights and ids instead of rows
        vertex = primitive if ts.layout is None else None
        result["cpca"] = _cpca_json(writer, entry["cpca"], out, vmap, vertex, ts.prt_index)
    elif ts.layout is None:
        # the per-vertex transfer export wrote (resampled onto the runtime mesh where there is one)
        data = np.load(out / entry["file"])
        data = data.reshape(len(data), -1)
        if vmap is not None:
            data = data[vmap]
        result["transfer"] = writer.accessor(data.astype(np.float32))
    else:
        result["transfer"] = writer.accessor(rows.astype(np.float32))
    if ts.layout is not None:
        xy = np.asarray(ts.layout["texel_xy"], dtype=np.int64)
        result["texels"] = {
            "resolution": [int(v) for v in ts.layout["texel_resolution"]],
            "xy": writer.accessor(xy.astype(np.uint16), "VEC2"),
            "face": writer.accessor(np.asarray(ts.layout["texel_face"]).astype(np.uint32)),
            "barycentric": writer.accessor(
                np.asarray(ts.layout["texel_barycentric"], dtype=np.float32), "VEC3"
            ),
            "targets": [str(f) for f in entry["files"]],
            "dilation": int(settings.get("dilation", 0)),
        }
        compressed = (entry.get("bc3") or {}).get("targets") or []
        if compressed:  # BC3 (DXT5) copies of some targets (:mod:`sushi_prt.runtime.bc3`)
            result["texels"]["bc3"] = [
                {
                    "target": list(settings["tex_targets"]).index(c["name"]),
                    "blocks": writer.view(bc3.read_dds(out / c["file"])[0]),
                    "width": int(c["width"]),
                    "height": int(c["height"]),
                    "uri": c["file"],
                    "scale": [float(v) for v in c["scale"]],
                    "bias": [float(v) for v in c["bias"]],
                }
                for c in compressed
            ]
    result["albedo"] = _albedo_json(writer, entry["albedo"], out, vmap)
    subsurface = settings.get("subsurface")
    if subsurface:
        result["subsurface"] = {
            "eta": float(subsurface["eta"]),
            "diffuseTransmittance": float(exit_factor(subsurface)),
        }
    for key, name in (("header", "header"), ("inputHash", "input_hash")):
        if ts.meta.get(name):
            result[key] = str(ts.meta[name])
    return result


def _cpca_json(writer, entry: dict, out: Path, vmap, primitive, prt_index: int) -> dict:
    """The ``cpca`` object of a compressed set from export's ``.npz``
    (:mod:`sushi_prt.runtime.cpca`), weights and ids at their stored precision. With a
    ``primitive`` (a per-vertex set) they become its vertex attributes (``vmap`` reorders the
    rows onto its vertices): ``_PRT_WEIGHTS{j}`` VEC4 (weights ``4j .. 4j + 3``, zero-padded)
    and ``_PRT_CLUSTER``, or ``_PRT{i}_WEIGHTS{j}`` / ``_PRT{i}_CLUSTER`` (``i`` the PRT index)
    for a second compressed set of the same primitive; a texel set's are accessors."""
    packed = cpca.load(out / entry["file"])
    codes, cluster = packed.codes, packed.cluster
    ids = cluster.astype(np.uint8 if packed.clusters <= 256 else np.uint16)
    quantised = packed.weight_bits != 32  # snorm codes: normalized BYTE / SHORT
    if packed.table_bits == 16:  # IEEE binary16 bit patterns (glTF has no half accessor)
        mean, basis = (t.astype(np.float16).view(np.uint16) for t in (packed.mean, packed.basis))
    else:
        mean, basis = packed.mean, packed.basis
    result = {
        "clusters": packed.clusters,
        "weightCount": packed.n_weights,
        "weightPrecision": _WEIGHT_PRECISION[packed.weight_bits],
        "tablePrecision": _TABLE_PRECISION[packed.table_bits],
        "mean": writer.accessor(mean),
        "basis": writer.accessor(basis),
    }
    if primitive is None:
        result["weights"] = writer.accessor(codes, normalized=quantised)
        result["cluster"] = writer.accessor(ids)
    else:
        if vmap is not None:
            codes, ids = codes[vmap], ids[vmap]
        attributes = primitive.attributes
        prefix = "_PRT" if getattr(attributes, "_PRT_CLUSTER", None) is None else f"_PRT{prt_index}"
        count = -(-packed.n_weights // 4)
        padded = np.zeros((len(codes), 4 * count), dtype=codes.dtype)
        padded[:, : packed.n_weights] = codes
        names = [f"{prefix}_WEIGHTS{j}" for j in range(count)]
        for j, name in enumerate(names):
            column = padded[:, 4 * j : 4 * j + 4]
            index = writer.accessor(column, "VEC4", _ARRAY_BUFFER, normalized=quantised)
            setattr(attributes, name, index)
        setattr(attributes, f"{prefix}_CLUSTER", writer.accessor(ids, "SCALAR", _ARRAY_BUFFER))
        result["attributes"] = {"weights": names, "cluster": f"{prefix}_CLUSTER"}
    result["highQuality"] = bool(packed.high_quality)
    if "cluster_map" in entry:
        result["clusterMap"] = entry["cluster_map"]
    return result


def _albedo_json(writer, entry: dict, out: Path, vmap) -> dict:
    """The set's ``albedo`` object from export's entry (files kept next to the glb by URI,
    per-vertex colours embedded)."""
    if entry["applied"] == ALBEDO_IN_TRANSFER:
        return {"applied": ALBEDO_IN_TRANSFER}
    albedo: dict = {"applied": ALBEDO_AT_RUNTIME, "kind": entry["kind"]}
    if entry["kind"] == "constant":
        albedo["rgb"] = [float(v) for v in entry["rgb"]]
    elif entry["kind"] == "texture":
        albedo.update(uri=entry["file"], resolution=list(entry["resolution"]), uv=entry["uv"])
    else:
        rho = np.load(out / entry["file"])
        if vmap is not None:
            rho = rho[vmap]
        albedo["vertexColors"] = writer.accessor(rho.astype(np.float32), "VEC3")
    return albedo


def _json_value(value):
    """``value`` with numpy scalars/arrays and tuples turned into JSON types."""
    if isinstance(value, dict):
        return {str(k): _json_value(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_value(v) for v in value]
    if isinstance(value, np.ndarray):
        return _json_value(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, os.PathLike):
        return str(value)
    return value


# --------------------------------------------------------------------------------------------
# Blend keys and tracks (docs/extensions/SUSHI_prt/README.md, "Blend keys and tracks")
# --------------------------------------------------------------------------------------------


def _key_poses(obj, layout) -> list | None:
    """The drawn mesh of each blend key of ``obj`` alone (coefficients e_k, as
    :func:`~sushi_prt.runtime.blend.blended_mesh` draws it) where its keys are bind frames;
    None for material keys (one geometry), and for poses of the simulation mesh that the
    resampled runtime mesh written instead cannot take (with a warning)."""
    if not obj.blend:
        return None
    count = len(obj.blend)
    poses = [blended_mesh(obj, np.eye(count)[k]) for k in range(count)]
    if poses[0] is obj.mesh:
        return None
    if layout is None and obj.runtime_mesh is not None:
        log.warning(
            "%s: the blend keys pose the simulation mesh; scene.glb draws the runtime mesh "
            "unposed (the keys still blend the lighting)",
            obj.name,
        )
        return None
    return poses


def _morph_targets(writer, poses: list, layout) -> list[dict]:
    """Morph targets j = 0 .. K − 2 of a bind-frame node's primitive: the POSITION and NORMAL
    deltas of key j + 1's pose from key 0's (the primitive's own POSITION and NORMAL), per
    primitive vertex (a texel layout's vertices follow its ``layout_vmap``)."""
    rows = slice(None) if layout is None else np.asarray(layout["layout_vmap"], dtype=np.int64)
    base, base_normals = poses[0].vertices, _normals(poses[0])
    targets = []
    for pose in poses[1:]:
        moved, turned = (pose.vertices - base)[rows], (_normals(pose) - base_normals)[rows]
        targets.append(
            {
                "POSITION": writer.accessor(moved, "VEC3", _ARRAY_BUFFER, bounds=True),
                "NORMAL": writer.accessor(turned, "VEC3", _ARRAY_BUFFER),
            }
        )
    return targets


def _blend_json(writer, scene: Scene, obj, set_of: dict[int, int], morph: bool) -> dict:
    """A node's ``blend`` object: its keys as root transfer-set indices (``set_of``: PRT index
    -> set index), whether the mesh's morph targets are the keys' poses, and its track (blend
    positions at times, float32 accessors)."""
    result: dict = {"keys": [[set_of[i] for i in key] for key in obj.blend]}
    if morph:
        result["morphTargets"] = True
    track = scene.tracks.get(obj.name)
    if track is not None:
        result["track"] = {
            "times": writer.accessor(np.asarray(track.times, dtype=np.float32), bounds=True),
            "weights": writer.accessor(np.asarray(track.weights, dtype=np.float32), bounds=True),
            "loop": bool(track.loop),
        }
    return result


def _add_blend(writer, scene: Scene, obj, node, index: int, set_of, morph: bool, animations):
    """Write the blend keys and track of ``obj`` (an object or instance) on its glTF ``node``
    (number ``index``): the extension's ``blend``; with ``morph`` (the mesh's targets are the
    keys' poses) also, for an object, the mesh's default ``weights`` and target names, and the
    track as a glTF animation of the node's morph weights (``track.animation``)."""
    blend = _blend_json(writer, scene, obj, set_of, morph)
    node.extensions[EXTENSION]["blend"] = blend
    if not morph:
        return
    if obj.instance_of is None:  # an instance draws its source's mesh (its default weights)
        mesh = writer.meshes[node.mesh]
        mesh.weights, names = _morph_defaults(scene, obj)
        mesh.extras = {"targetNames": names}
    animation = _weights_animation(writer, scene, obj, index)
    if animation is not None:
        blend["track"]["animation"] = len(animations)
        animations.append(animation)


def _morph_defaults(scene: Scene, obj) -> tuple[list[float], list[str]]:
    """The mesh's default ``weights`` (c_1 .. c_{K−1} of what relight draws with no blend and
    no time: the track at 0, else key 0) and its ``extras.targetNames`` (``key1`` ...)."""
    coefficients = blend_coefficients(scene, obj)
    return [float(c) for c in coefficients[1:]], [f"key{k}" for k in range(1, len(obj.blend))]


def _weights_animation(writer, scene: Scene, obj, node: int):
    """The glTF animation playing ``obj``'s track on node ``node``'s morph weights (None when
    it has no track, or one starting before 0 s, which glTF's sampler input cannot hold)."""
    import pygltflib as gl

    track = scene.tracks.get(obj.name)
    if track is None:
        return None
    if track.times[0] < 0.0:
        log.warning(
            "%s: the track starts at %g s; glTF animations start at 0 s, so scene.glb keeps "
            "it in SUSHI_prt only",
            obj.name,
            track.times[0],
        )
        return None
    times, weights = _morph_keyframes(track, len(obj.blend))
    sampler = gl.AnimationSampler(
        input=writer.accessor(times, bounds=True),
        output=writer.accessor(weights.astype(np.float32)),
        interpolation="LINEAR",
    )
    target = gl.AnimationChannelTarget(node=node, path="weights")
    return gl.Animation(
        name=f"{obj.name} blend",
        samplers=[sampler],
        channels=[gl.AnimationChannel(sampler=0, target=target)],
    )


def _morph_keyframes(track, keys: int) -> tuple[np.ndarray, np.ndarray]:
    """A track as morph-weight keyframes: times ``(M,)`` float32 — the track's, plus each time
    its blend position crosses a key between two of them, where the coefficients bend — and
    weights ``(M, K − 1)``, c_1 .. c_{K−1} of the position at each time (c_0 = 1 − Σ). LINEAR
    interpolation of these is the coefficients of the track's position at every time between
    (a crossing closer to a track time than float32 separates is left out)."""
    times = np.asarray(track.times, dtype=np.float64)
    positions = np.asarray(track.weights, dtype=np.float64)
    rows = [(times[0], True)]  # (time, a track time)
    for t0, t1, w0, w1 in zip(times[:-1], times[1:], positions[:-1], positions[1:], strict=True):
        crossings = np.arange(np.floor(min(w0, w1)) + 1.0, np.ceil(max(w0, w1)))
        for n in crossings if w1 > w0 else crossings[::-1]:
            rows.append((t0 + (n - w0) / (w1 - w0) * (t1 - t0), False))
        rows.append((t1, True))
    stamps = np.array([t for t, _ in rows], dtype=np.float32)
    kept = np.array(
        [t for k, (t, own) in enumerate(rows) if own or stamps[k - 1] < stamps[k] < stamps[k + 1]]
    )
    at = np.clip(np.interp(kept, times, positions), 0.0, keys - 1.0)
    coefficients = np.stack([key_coefficients(keys, p) for p in at])
    return kept.astype(np.float32), coefficients[:, 1:]


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class RuntimeLightGroup:
    """A light group read back: the scene's light tables and ``signals {order: (3, n²)}``."""

    name: str
    prt_indices: tuple[int, ...]
    window: str
    lights: tuple[dict, ...]
    signals: dict[int, np.ndarray]


@dataclass(frozen=True, eq=False)
class RuntimeSet:
    """One transfer set read back: ``transfer (N, C, n²) float32`` (N vertices of the node's
    primitive, or texels; for a CPCA set its reconstruction, the data in ``compressed``, whose
    weights of BC3 targets are their BC3 decode, :func:`sushi_prt.runtime.bc3.with_weights`),
    ``albedo`` the extension's object with its arrays resolved (``vertexColors (V, 3)``,
    ``image (H, W, 3)`` for a texture), ``texels`` (texel sets: ``resolution``, ``xy (T, 2)``,
    ``face (T,)``, ``barycentric (T, 3)``, ``targets``)."""

    node: str
    prt_index: int
    sh_order: int
    channels: int
    target: str
    transfer: np.ndarray
    albedo: dict
    light_group: RuntimeLightGroup | None
    subsurface: dict | None = None
    texels: dict | None = None
    mesh: RuntimeNode | None = field(default=None, repr=False)
    compressed: cpca.Compressed | None = field(default=None, repr=False)  # CPCA sets

    def exit_radiance(self, lighting: np.ndarray | None = None) -> np.ndarray:
        """View-independent exit radiance ``(N, 3) float64`` at the set's samples under
        ``lighting (3, m²)`` (default: its light group's signal): L·T, times the SSS set's
        cosine-weighted exit factor, times ρ where the albedo is applied at run time (a
        texture sampled at the vertices' UVs or the texel centres)."""
        if lighting is None:
            if self.light_group is None:
                raise InputError(f"{self.node} / PRT {self.prt_index}: no light group lights it")
            lighting = self.light_group.signals[self.sh_order]
        n2 = self.sh_order**2
        lighting = np.asarray(lighting, dtype=np.float64)[:, :n2]
        transfer = self.transfer.astype(np.float64)
        if self.compressed is not None:  # from the compressed data, as a runtime lights it
            radiance = self.compressed.relight(lighting).astype(np.float64)
        elif self.channels == 1:
            radiance = transfer[:, 0, :] @ lighting.T
        else:
            radiance = np.einsum("pcn,cn->pc", transfer, lighting)
        if self.subsurface:
            radiance = radiance * self.subsurface["diffuseTransmittance"]
        if self.albedo["applied"] == ALBEDO_AT_RUNTIME:
            radiance = radiance * self._rho()
        return radiance

    def _rho(self) -> np.ndarray:
        kind, count = self.albedo["kind"], len(self.transfer)
        if kind == "constant":
            return np.broadcast_to(np.asarray(self.albedo["rgb"], dtype=np.float64), (count, 3))
        if kind == "vertex_color":
            colors = np.asarray(self.albedo["vertexColors"], dtype=np.float64)
            if self.texels is None:
                return colors
            corners = self.mesh.faces[self.texels["face"]]
            return np.einsum("nk,nkc->nc", self.texels["barycentric"], colors[corners])
        tex = textures.Texture(image=self.albedo["image"], name="albedo")
        if self.texels is None:
            uvs = self.mesh.uvs
        else:
            (width, height), xy = self.texels["resolution"], self.texels["xy"]
            uvs = np.column_stack([(xy[:, 0] + 0.5) / width, 1.0 - (xy[:, 1] + 0.5) / height])
        return textures.albedo_from_texture(tex, uvs)


@dataclass(frozen=True, eq=False)
class RuntimeBlend:
    """A node's blend keys read back: ``keys`` (the PRT indices of each key's sets; sets in
    no key are always summed), its ``track`` (blend positions at float32 times, as stored) and,
    for bind-frame keys, ``deltas (K − 1, V, 3)``: the POSITION deltas of keys 1 .. K − 1 from
    key 0's pose (the primitive's POSITION), morph weight j − 1 = coefficient c_j."""

    keys: tuple[tuple[int, ...], ...]
    track: Track | None = None
    deltas: np.ndarray | None = None
    animation: int | None = None  # the glTF animation playing the track on the morph weights

    def coefficients(self, name: str, blend: Blend | None = None, time: float | None = None):
        """Key coefficients ``(K,)`` of node ``name``, as
        :func:`sushi_prt.runtime.blend.blend_coefficients`: ``blend[name] = (a, b, w)``
        (c_a = 1 − w, c_b = w), else the track at ``time`` (0 when None), else key 0."""
        explicit = (blend or {}).get(name)
        return coefficients_of(name, len(self.keys), explicit, self.track, time)

    def weight(self, prt_index: int, coefficients: np.ndarray) -> float:
        """The weight of the set of PRT ``prt_index``: its key's coefficient, 1 in no key."""
        for k, key in enumerate(self.keys):
            if prt_index in key:
                return float(coefficients[k])
        return 1.0


@dataclass(frozen=True, eq=False)
class RuntimeNode:
    """One node: ``world_from_object (4, 4)``, its primitive's ``vertices (V, 3)``, ``normals``,
    ``uvs (V, 2)`` (v up, as sushi-prt's meshes; None without TEXCOORD_0), ``faces (F, 3)``,
    ``vertex_map`` (the source mesh vertex of each vertex, or None) and its transfer sets. An
    instance (``instance_of``, the source node's name) shares the source's sets and is lit
    with ``M(Q)ᵀ L``, ``Q = lighting_rotation (3, 3)`` (:meth:`lighting`). A blended node has
    ``blend`` (:class:`RuntimeBlend`); with bind-frame keys ``vertices`` is key 0's pose
    (:meth:`posed_vertices` the drawn one)."""

    name: str
    world_from_object: np.ndarray
    vertices: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray | None
    faces: np.ndarray
    vertex_map: np.ndarray | None
    sets: list[RuntimeSet] = field(default_factory=list)
    instance_of: str | None = None
    lighting_rotation: np.ndarray | None = None
    blend: RuntimeBlend | None = None  # blend keys and track (:class:`RuntimeBlend`)

    def lighting(self, ts: RuntimeSet) -> np.ndarray:
        """The SH lighting ``(3, n²)`` to shade set ``ts`` of this node with: its light group's
        signal, carried into the source's frame for an instance (``L M(Q)`` row-wise)."""
        if ts.light_group is None:
            raise InputError(f"{ts.node} / PRT {ts.prt_index}: no light group lights it")
        signal = ts.light_group.signals[ts.sh_order]
        if self.lighting_rotation is None:
            return signal
        return signal @ orthogonal_matrix(self.lighting_rotation, ts.sh_order)

    def exit_radiance(
        self, blend: Blend | None = None, time: float | None = None
    ) -> dict[str, np.ndarray]:
        """View-independent exit radiance summed over the node's sets: ``{"vertex": (V, 3)}``
        for vertex-target sets and ``{"texel": (T, 3)}`` for texel-target sets (one layout).
        A blended node weights each set by its key's coefficient, ``blend`` and ``time`` as in
        :func:`sushi_prt.runtime.relight.relight` (:meth:`RuntimeBlend.coefficients`)."""
        out: dict[str, np.ndarray] = {}
        c = None if self.blend is None else self.blend.coefficients(self.name, blend, time)
        for ts in self.sets:
            radiance = ts.exit_radiance(self.lighting(ts))
            if c is not None:
                radiance = radiance * self.blend.weight(ts.prt_index, c)
            out[ts.target] = radiance if ts.target not in out else out[ts.target] + radiance
        return out

    def posed_vertices(self, blend: Blend | None = None, time: float | None = None):
        """The primitive's positions ``(V, 3)`` as drawn: for bind-frame keys the keys' poses
        blended, ``POSITION + Σ_j c_j Δ_j`` (j ≥ 1; :func:`sushi_prt.runtime.blend.blended_mesh`
        per primitive vertex), else :attr:`vertices`."""
        if self.blend is None or self.blend.deltas is None:
            return self.vertices
        c = self.blend.coefficients(self.name, blend, time)
        return morph_positions(self.vertices, self.blend.deltas, c[1:])


@dataclass(frozen=True, eq=False)
class RuntimeScene:
    """A ``scene.glb`` read back: ``nodes {name: RuntimeNode}``, ``light_groups`` and the
    extension's root object ``extension`` (convention, bake origin)."""

    nodes: dict[str, RuntimeNode]
    light_groups: list[RuntimeLightGroup]
    extension: dict

    @property
    def camera(self) -> Camera | None:
        """The scene's camera as written by export (None when the scene had none)."""
        c = self.extension.get("camera")
        if c is None:
            return None
        return Camera(
            tuple(c["origin"]), tuple(c["target"]), tuple(c["up"]), c["fov"], tuple(c["resolution"])
        )

    def set(self, name: str, prt_index: int) -> RuntimeSet:
        for ts in self.nodes[name].sets:
            if ts.prt_index == prt_index:
                return ts
        raise KeyError(f"no transfer set for node {name!r}, PRT index {prt_index}")

    def relight(
        self, blend: Blend | None = None, time: float | None = None
    ) -> dict[str, dict[str, np.ndarray]]:
        """Every node's :meth:`RuntimeNode.exit_radiance` under ``blend`` and ``time`` (the
        arguments of :func:`sushi_prt.runtime.relight.relight`); a blend naming a node that
        is missing or has no blend keys is an :class:`InputError`."""
        for name in blend or {}:
            if name not in self.nodes or self.nodes[name].blend is None:
                raise InputError(
                    f"--blend names {name!r}, which is not a node with blend keys",
                    field="--blend",
                )
        return {name: node.exit_radiance(blend, time) for name, node in self.nodes.items()}


def load_scene(path: str | os.PathLike) -> RuntimeScene:
    """Read a ``scene.glb`` written by :func:`write_scene_glb` (files it names by URI are read
    from its folder)."""
    import pygltflib as gl

    path = Path(path)
    gltf = gl.GLTF2.load_binary(str(path))
    blob = gltf.binary_blob()
    root = (gltf.extensions or {}).get(EXTENSION)
    if root is None:
        raise InputError(f"{path}: no {EXTENSION} extension", file=str(path))
    if root.get("version") != EXTENSION_VERSION:
        raise InputError(
            f"{path}: {EXTENSION} version {root.get('version')!r}, this reader knows "
            f"{EXTENSION_VERSION}",
            file=str(path),
        )

    def read(index: int) -> np.ndarray:
        """An accessor's rows (strided views copied; normalized signed integers decoded as
        glTF does, ``max(q / Q, −1)`` in float32)."""
        acc = gltf.accessors[index]
        view = gltf.bufferViews[acc.bufferView]
        dtype = np.dtype(_DTYPES[acc.componentType])
        width = _COMPONENTS[acc.type]
        start = (view.byteOffset or 0) + (acc.byteOffset or 0)
        stride = view.byteStride or dtype.itemsize * width
        data = np.ndarray(
            (acc.count, width),
            dtype=dtype,
            buffer=blob,
            offset=start,
            strides=(stride, dtype.itemsize),
        ).copy()
        if acc.normalized:
            if dtype.kind != "i":
                raise InputError(f"{path}: unsigned normalized accessors are not read here")
            data = cpca.decode_snorm(data)
        return data if width > 1 else data[:, 0]

    def table(index: int, precision: str) -> np.ndarray:
        """A CPCA cluster table as float32 (``float16``: binary16 bit patterns)."""
        data = read(index)
        return data.view(np.float16).astype(np.float32) if precision == "float16" else data

    groups = []
    for g in root.get("lightGroups", []):
        signals = {
            int(s["shOrder"]): read(s["signal"]).reshape(3, -1).astype(np.float64)
            for s in g["signals"]
        }
        groups.append(
            RuntimeLightGroup(
                g["name"],
                tuple(g["prtIndices"]),
                g.get("window", "none"),
                tuple(g["lights"]),
                signals,
            )
        )
    nodes: dict[str, RuntimeNode] = {}
    instances = []
    for node in gltf.nodes:
        ext = (node.extensions or {}).get(EXTENSION)
        if ext is None or node.mesh is None:
            continue
        if "instanceOf" in ext:
            instances.append((node, ext))
            continue
        (primitive,) = gltf.meshes[node.mesh].primitives
        attrs = primitive.attributes
        uvs = None
        if attrs.TEXCOORD_0 is not None:
            uv = read(attrs.TEXCOORD_0).astype(np.float64)
            uvs = np.column_stack([uv[:, 0], 1.0 - uv[:, 1]])
        matrix = _node_matrix(node)
        vmap = read(ext["vertexMap"]).astype(np.int64) if "vertexMap" in ext else None
        runtime = RuntimeNode(
            name=node.name,
            world_from_object=matrix,
            vertices=read(attrs.POSITION).astype(np.float64),
            normals=read(attrs.NORMAL).astype(np.float64),
            uvs=uvs,
            faces=read(primitive.indices).astype(np.int64).reshape(-1, 3),
            vertex_map=vmap,
            blend=_read_blend(node.name, ext.get("blend"), root, read, primitive),
        )
        for k in ext["transferSets"]:
            s = root["transferSets"][k]
            order, channels = int(s["shOrder"]), int(s["channels"])
            packed = None
            if "cpca" in s:
                c = s["cpca"]
                k, r, d = int(c["clusters"]), int(c["weightCount"]), channels * order * order
                tables = c.get("tablePrecision", "float32")
                if "attributes" in c:  # per vertex: the primitive's vertex attributes
                    names = c["attributes"]
                    columns = [read(getattr(attrs, n)) for n in names["weights"]]
                    weights = np.concatenate(columns, axis=1)[:, :r]
                    cluster = read(getattr(attrs, names["cluster"]))
                else:
                    weights = read(c["weights"]).reshape(-1, r)
                    cluster = read(c["cluster"])
                precision = c.get("weightPrecision", "float32")
                bits = {v: b for b, v in _WEIGHT_PRECISION.items()}[precision]
                packed = cpca.Compressed(
                    mean=table(c["mean"], tables).reshape(k, d),
                    basis=table(c["basis"], tables).reshape(k, r, d),
                    cluster=cluster,
                    weights=np.ascontiguousarray(weights, dtype=np.float32),
                    shape=(channels, order * order),
                    high_quality=bool(c.get("highQuality", False)),
                    weight_bits=bits,
                    table_bits={v: b for b, v in _TABLE_PRECISION.items()}[tables],
                    normalized=bits != 32,
                )
                transfer = packed.reconstruct()
            else:
                transfer = read(s["transfer"]).reshape(-1, channels, order * order)
            albedo = dict(s["albedo"])
            if "vertexColors" in albedo:
                albedo["vertexColors"] = read(albedo["vertexColors"]).astype(np.float64)
            if albedo.get("kind") == "texture":
                albedo["image"] = read_exr(path.parent / albedo["uri"])[..., :3]
            texels = None
            if "texels" in s:
                t = s["texels"]
                texels = {
                    "resolution": tuple(t["resolution"]),
                    "xy": read(t["xy"]).astype(np.int64),
                    "face": read(t["face"]).astype(np.int64),
                    "barycentric": read(t["barycentric"]).astype(np.float64),
                    "targets": list(t["targets"]),
                    "dilation": t.get("dilation", 0),
                }
                if t.get("bc3") and packed is not None:  # CPCA: the targets hold the weights
                    weights = _with_bc3_targets(packed.weights, t["bc3"], texels["xy"], gltf, blob)
                    packed = bc3.with_weights(packed, weights)
                    transfer = packed.reconstruct()
                elif t.get("bc3"):  # these targets' coefficients come from their BC3 texels
                    transfer = _with_bc3_targets(transfer, t["bc3"], texels["xy"], gltf, blob)
            group = groups[s["lightGroup"]] if "lightGroup" in s else None
            runtime.sets.append(
                RuntimeSet(
                    node=node.name,
                    prt_index=int(s["prtIndex"]),
                    sh_order=order,
                    channels=channels,
                    target=s["target"],
                    transfer=transfer,
                    albedo=albedo,
                    light_group=group,
                    subsurface=s.get("subsurface"),
                    texels=texels,
                    mesh=runtime,
                    compressed=packed,
                )
            )
        nodes[node.name] = runtime
    for node, ext in instances:
        source = nodes[gltf.nodes[ext["instanceOf"]].name]
        nodes[node.name] = RuntimeNode(
            name=node.name,
            world_from_object=_node_matrix(node),
            vertices=source.vertices,
            normals=source.normals,
            uvs=source.uvs,
            faces=source.faces,
            vertex_map=source.vertex_map,
            sets=source.sets,
            instance_of=source.name,
            lighting_rotation=np.asarray(ext["lightingRotation"], dtype=np.float64).reshape(3, 3),
            blend=_read_blend(node.name, ext.get("blend"), root, read, source=source.blend),
        )
    return RuntimeScene(nodes, groups, root)


def _read_blend(name: str, blend: dict | None, root: dict, read, primitive=None, source=None):
    """The :class:`RuntimeBlend` of node ``name`` from its ``blend`` object (None without
    one): keys as PRT indices, the track, and the POSITION deltas of the morph targets of
    ``primitive`` — or of an instance's ``source`` blend, whose mesh it draws."""
    if blend is None:
        return None
    sets = root["transferSets"]
    keys = tuple(tuple(int(sets[k]["prtIndex"]) for k in key) for key in blend["keys"])
    track, animation = None, None
    if "track" in blend:
        t = blend["track"]
        times, weights = (tuple(float(v) for v in read(t[k])) for k in ("times", "weights"))
        track = Track(name, times, weights, bool(t.get("loop", False)))
        animation = t.get("animation")
    deltas = None
    if blend.get("morphTargets"):
        if source is not None:
            deltas = source.deltas
        else:  # pygltflib reads targets as dicts
            deltas = np.stack([read(t["POSITION"]).astype(np.float64) for t in primitive.targets])
    return RuntimeBlend(keys, track, deltas, animation)


def _with_bc3_targets(transfer: np.ndarray, entries: list, xy: np.ndarray, gltf, blob):
    """``transfer (T, C, n²)`` (or a CPCA set's weights ``(T, r)``) with the channels of each
    BC3 target (4 per target, flat index c·n² + i, or weight index) replaced by its decoded
    texels at ``xy``, as a runtime samples them."""
    flat = transfer.reshape(len(transfer), -1).copy()
    for entry in entries:
        view = gltf.bufferViews[entry["blocks"]]
        start = view.byteOffset or 0
        tex = bc3.Bc3Texture(
            bytes(blob[start : start + view.byteLength]),
            int(entry["width"]),
            int(entry["height"]),
            np.asarray(entry["scale"], dtype=np.float32),
            np.asarray(entry["bias"], dtype=np.float32),
        )
        decoded = tex.decode()[xy[:, 1], xy[:, 0]]
        first = 4 * int(entry["target"])
        width = min(4, flat.shape[1] - first)
        flat[:, first : first + width] = decoded[:, :width]
    return flat.reshape(transfer.shape)


def _node_matrix(node) -> np.ndarray:
    """A node's ``world_from_object (4, 4)`` (glTF stores it column-major)."""
    return np.eye(4) if node.matrix is None else np.asarray(node.matrix).reshape(4, 4).T
