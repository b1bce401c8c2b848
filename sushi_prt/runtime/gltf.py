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
  CPCA-compressed set (:mod:`sushi_prt.runtime.cpca`) its cluster means, bases, weights and ids
  instead of the rows; BC3 copies of texel targets (:mod:`sushi_prt.runtime.bc3`) by URI;
- the light groups: their lights' parameters (the scene file's tables) and their summed SH
  signals ``(3, n²)`` per order (:func:`sushi_prt.runtime.lighting.light_group_signals`);
- instances (:mod:`sushi_prt.runtime.instancing`): nodes sharing their source's mesh and sets,
  with the rotation that carries the lighting into the source's frame.

Blockers are culled. :func:`load_scene` reads the file back into a :class:`RuntimeScene`
whose :meth:`RuntimeNode.exit_radiance` shades each node exactly as
:func:`sushi_prt.runtime.relight.relight` does per vertex and per texel (view-independent: an
SSS set's cosine-weighted exit factor).

Public names: :data:`EXTENSION`, :data:`EXTENSION_VERSION`, :func:`write_scene_glb`,
:func:`load_scene`, :class:`RuntimeScene`, :class:`RuntimeNode`, :class:`RuntimeSet`,
:class:`RuntimeLightGroup`.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..baking.preprocess import BakeResult
from ..baking.store import SCHEMA_VERSION, TransferSet
from ..base.atomic import atomic_write
from ..base.errors import InputError
from ..base.imageio import read_exr
from ..base.mesh import vertex_normals
from ..config.scene import Scene
from ..sh.orthogonal import orthogonal_matrix
from ..sh.transfer import ALBEDO_AT_RUNTIME, ALBEDO_IN_TRANSFER, exit_factor
from ..surface import textures
from . import cpca
from .lighting import light_group_signals

__all__ = [
    "EXTENSION",
    "EXTENSION_VERSION",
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
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_TRIANGLES = 4
_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
_DTYPES = {_FLOAT: np.float32, _UBYTE: np.uint8, _USHORT: np.uint16, _UINT: np.uint32}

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
    for obj in scene.objects.values():
        own = sorted(
            (ts for (name, _), ts in result.sets.items() if name == obj.name),
            key=lambda ts: ts.prt_index,
        )
        if not own:
            continue  # a pure blocker: culled
        layout = next((ts.layout for ts in own if ts.layout is not None), None)
        mesh, vmap = _runtime_mesh(obj, layout)
        primitive = writer.mesh_primitive(mesh)
        node_sets = []
        for ts in own:
            entry = entries[(ts.object, ts.prt_index)]
            sets.append(_set_json(writer, ts, entry, out, vmap, group_of.get(ts.prt_index)))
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
        nodes.append(
            gl.Node(name=entry["name"], mesh=mesh, matrix=matrix, extensions={EXTENSION: ext})
        )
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
    gltf = gl.GLTF2(
        asset=gl.Asset(version="2.0", generator="sushi-prt"),
        scene=0,
        scenes=[gl.Scene(name=scene.name, nodes=list(range(len(nodes))))],
        nodes=nodes,
        meshes=writer.meshes,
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

    def accessor(self, array, kind: str = "SCALAR", target=None, bounds: bool = False) -> int:
        """Append ``array`` (rows of ``kind``) as a bufferView + accessor; returns its index."""
        import pygltflib as gl

        array = np.ascontiguousarray(array)
        if array.dtype == np.float64:
            array = array.astype(np.float32)
        component = {v: k for k, v in _DTYPES.items()}[array.dtype.type]
        rows = array.reshape(-1, _COMPONENTS[kind])
        if component == _FLOAT and not np.all(np.isfinite(rows)):
            raise InputError("non-finite values cannot go into scene.glb")
        self.blob += b"\0" * (-len(self.blob) % 4)
        self.views.append(
            gl.BufferView(
                buffer=0, byteOffset=len(self.blob), byteLength=rows.nbytes, target=target
            )
        )
        self.blob += rows.tobytes()
        acc = gl.Accessor(
            bufferView=len(self.views) - 1,
            componentType=component,
            count=len(rows),
            type=kind,
        )
        if bounds:
            acc.min = [float(v) for v in rows.min(axis=0)]
            acc.max = [float(v) for v in rows.max(axis=0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1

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


def _set_json(writer, ts: TransferSet, entry: dict, out: Path, vmap, group: int | None) -> dict:
    """The extension's transfer-set object of ``ts`` (its arrays appended to ``writer``);
    ``entry`` is its export-manifest entry, ``group`` the index of its light group."""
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
        result["cpca"] = _cpca_json(writer, entry["cpca"], out, vmap if ts.layout is None else None)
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


def _cpca_json(writer, entry: dict, out: Path, vmap) -> dict:
    """The ``cpca`` object of a compressed set from export's ``.npz``
    (:mod:`sushi_prt.runtime.cpca`); ``vmap`` reorders per-vertex rows onto the primitive."""
    packed = cpca.load(out / entry["file"])
    weights, cluster = packed.weights, packed.cluster
    if vmap is not None:
        weights, cluster = weights[vmap], cluster[vmap]
    ids = cluster.astype(np.uint8 if packed.clusters <= 256 else np.uint16)
    result = {
        "clusters": packed.clusters,
        "weightCount": packed.n_weights,
        "mean": writer.accessor(packed.mean),
        "basis": writer.accessor(packed.basis),
        "weights": writer.accessor(weights),
        "cluster": writer.accessor(ids),
        "highQuality": bool(packed.high_quality),
    }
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
    primitive, or texels; for a CPCA set its reconstruction, the data in ``compressed``),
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
class RuntimeNode:
    """One node: ``world_from_object (4, 4)``, its primitive's ``vertices (V, 3)``, ``normals``,
    ``uvs (V, 2)`` (v up, as sushi-prt's meshes; None without TEXCOORD_0), ``faces (F, 3)``,
    ``vertex_map`` (the source mesh vertex of each vertex, or None) and its transfer sets. An
    instance (``instance_of``, the source node's name) shares the source's sets and is lit
    with ``M(Q)ᵀ L``, ``Q = lighting_rotation (3, 3)`` (:meth:`lighting`)."""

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

    def lighting(self, ts: RuntimeSet) -> np.ndarray:
        """The SH lighting ``(3, n²)`` to shade set ``ts`` of this node with: its light group's
        signal, carried into the source's frame for an instance (``L M(Q)`` row-wise)."""
        if ts.light_group is None:
            raise InputError(f"{ts.node} / PRT {ts.prt_index}: no light group lights it")
        signal = ts.light_group.signals[ts.sh_order]
        if self.lighting_rotation is None:
            return signal
        return signal @ orthogonal_matrix(self.lighting_rotation, ts.sh_order)

    def exit_radiance(self) -> dict[str, np.ndarray]:
        """View-independent exit radiance summed over the node's sets: ``{"vertex": (V, 3)}``
        for vertex-target sets and ``{"texel": (T, 3)}`` for texel-target sets (one layout)."""
        out: dict[str, np.ndarray] = {}
        for ts in self.sets:
            radiance = ts.exit_radiance(self.lighting(ts))
            out[ts.target] = radiance if ts.target not in out else out[ts.target] + radiance
        return out


@dataclass(frozen=True, eq=False)
class RuntimeScene:
    """A ``scene.glb`` read back: ``nodes {name: RuntimeNode}``, ``light_groups`` and the
    extension's root object ``extension`` (convention, bake origin)."""

    nodes: dict[str, RuntimeNode]
    light_groups: list[RuntimeLightGroup]
    extension: dict

    def set(self, name: str, prt_index: int) -> RuntimeSet:
        for ts in self.nodes[name].sets:
            if ts.prt_index == prt_index:
                return ts
        raise KeyError(f"no transfer set for node {name!r}, PRT index {prt_index}")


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
        acc = gltf.accessors[index]
        view = gltf.bufferViews[acc.bufferView]
        dtype = _DTYPES[acc.componentType]
        width = _COMPONENTS[acc.type]
        start = (view.byteOffset or 0) + (acc.byteOffset or 0)
        data = np.frombuffer(blob, dtype=dtype, count=acc.count * width, offset=start)
        return data.reshape(acc.count, width) if width > 1 else data.copy()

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
        )
        for k in ext["transferSets"]:
            s = root["transferSets"][k]
            order, channels = int(s["shOrder"]), int(s["channels"])
            packed = None
            if "cpca" in s:
                c = s["cpca"]
                k, r, d = int(c["clusters"]), int(c["weightCount"]), channels * order * order
                packed = cpca.Compressed(
                    mean=read(c["mean"]).reshape(k, d),
                    basis=read(c["basis"]).reshape(k, r, d),
                    cluster=read(c["cluster"]),
                    weights=read(c["weights"]).reshape(-1, r),
                    shape=(channels, order * order),
                    high_quality=bool(c.get("highQuality", False)),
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
        )
    return RuntimeScene(nodes, groups, root)


def _node_matrix(node) -> np.ndarray:
    """A node's ``world_from_object (4, 4)`` (glTF stores it column-major)."""
    return np.eye(4) if node.matrix is None else np.asarray(node.matrix).reshape(4, 4).T
