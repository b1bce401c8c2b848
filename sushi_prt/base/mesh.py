"""Triangle meshes: loading, vertex normals, transforms and the occlusion tests used to skip work.

A :class:`MeshData` holds one mesh in its own (object) space, vertices in the file's order:
``vertices (V, 3) float64``, ``faces (F, 3) int64``, optional ``normals (V, 3)``, optional
``colors (V, 3)`` linear RGB, optional ``uvs (V, 2)`` (u right, v up). See :func:`load_mesh` for
how PLY and OBJ files keep their vertex order.

8-bit vertex colours are taken as sRGB-encoded and decoded to linear with colour-science; float
colours are taken as linear.

Degenerate input (repairs, exercised by ``tests/test_stress.py``): non-finite positions are an
:class:`~sushi_prt.base.errors.InputError` naming the vertex. A triangle is *degenerate* when
``|2 * area| <= 1e-12 * (longest edge)**2`` (:func:`degenerate_faces`: repeated indices,
coincident or collinear corners, including collinear up to float rounding); degenerate triangles
stay in the mesh (they cast no shadow) but give no normal to their vertices and are left out of
the convexity test, so rounding noise in their cross product cannot tilt or flip a vertex
normal. A vertex no proper triangle touches (unreferenced, or only on degenerate triangles) has
a zero normal, and zero transfer (:func:`sushi_prt.sh.transfer.unoccluded_transfer`).

Public names: :class:`MeshData`, :func:`load_mesh`, :func:`vertex_normals`,
:func:`degenerate_faces`, :func:`transform_points`, :func:`transform_normals`,
:func:`is_self_occlusion_free`, :func:`can_occlude`, :func:`signed_volume`,
:func:`closed_mesh_problem` (what a medium's boundary must be: closed, facing outward).
"""

from __future__ import annotations

import hashlib
import logging
import os
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from .errors import InputError

__all__ = [
    "MeshData",
    "can_occlude",
    "closed_mesh_problem",
    "degenerate_faces",
    "is_self_occlusion_free",
    "load_mesh",
    "mean_edge_length",
    "signed_volume",
    "transform_normals",
    "transform_points",
    "vertex_normals",
]

# Face-plane convexity test cost bound (faces x hull vertices); above it the mesh is treated as
# possibly self-occluding, which only costs rays, never accuracy.
log = logging.getLogger(__name__)

_CONVEXITY_WORK_LIMIT = 2e8
# Margin (a fraction of the mesh extent) by which the flat-patch bound must beat the convexity
# tolerance: far above float64 rounding of the heights (~1e-15), far below the tolerance (1e-6).
_BOUND_SLOP = 1e-9
# A triangle with |2 area| <= this fraction of its longest edge squared is degenerate (the
# criterion sushi_prt.surface.texel uses in texture space): a sliver of aspect ratio 1e-12.
_DEGENERATE_RATIO = 1e-12


@dataclass(frozen=True, eq=False)
class MeshData:
    """One triangle mesh in object space; arrays are read-only."""

    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int64, counter-clockwise = front
    normals: np.ndarray | None = None  # (V, 3) float64, from the file
    colors: np.ndarray | None = None  # (V, 3) float64, linear RGB
    uvs: np.ndarray | None = None  # (V, 2) float64, texture coordinates (u right, v up)
    source: str = "<array>"

    def __post_init__(self):
        for name in ("vertices", "faces", "normals", "colors", "uvs"):
            value = getattr(self, name)
            if value is not None:
                value.setflags(write=False)

    @classmethod
    def from_arrays(cls, vertices, faces, normals=None, colors=None, uvs=None, source="<array>"):
        """Validate and wrap arrays: shapes, finiteness, face indices in range."""
        v = np.array(vertices, dtype=np.float64)
        f = np.array(faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
            raise InputError(f"vertices must have shape (V, 3), got {v.shape}", file=source)
        if f.ndim != 2 or f.shape[1] != 3:
            raise InputError(f"faces must be triangles of shape (F, 3), got {f.shape}", file=source)
        if not np.all(np.isfinite(v)):
            bad = int(np.flatnonzero(~np.isfinite(v).all(axis=1))[0])
            raise InputError(f"vertex {bad} has a non-finite position {v[bad]}", file=source)
        if len(f) and (f.min() < 0 or f.max() >= len(v)):
            raise InputError(
                f"face indices must lie in [0, {len(v)}), got [{f.min()}, {f.max()}]", file=source
            )
        n = None if normals is None else np.array(normals, dtype=np.float64).reshape(len(v), 3)
        c = None if colors is None else np.array(colors, dtype=np.float64).reshape(len(v), 3)
        t = None if uvs is None else np.array(uvs, dtype=np.float64).reshape(len(v), 2)
        if t is not None and not np.all(np.isfinite(t)):
            raise InputError("texture coordinates must be finite", file=source)
        return cls(v, f, n, c, t, source)

    @cached_property
    def digest(self) -> str:
        """SHA-256 of the geometry and attributes (computed once)."""
        h = hashlib.sha256()
        for arr in (self.vertices, self.faces, self.normals, self.colors, self.uvs):
            h.update(b"-" if arr is None else np.ascontiguousarray(arr).tobytes())
        return h.hexdigest()


def load_mesh(path: str | os.PathLike) -> MeshData:
    """Read a PLY or OBJ file.

    PLY keeps the file's vertex order exactly, with its normals (``nx ny nz``) and colours;
    quads are split into two triangles. OBJ goes through trimesh's loader with its order kept,
    which drops unreferenced vertices and splits vertices at texture seams (a warning says when
    the count changes); OBJ normals are recomputed. Use PLY to supply your own normals.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("mesh file not found", file=str(path))
    suffix = path.suffix.lower()
    try:
        if suffix == ".ply":
            return _load_ply(path)
        if suffix == ".obj":
            return _load_obj(path)
    except InputError:
        raise
    except Exception as exc:  # the parsers raise many types on malformed files
        raise InputError(f"cannot read mesh: {exc}", file=str(path)) from exc
    raise InputError(f"unsupported mesh format {suffix!r}", file=str(path), expected=".ply or .obj")


def _load_ply(path: Path) -> MeshData:
    from trimesh.exchange.ply import load_ply
    from trimesh.geometry import triangulate_quads

    with open(path, "rb") as stream:
        data = load_ply(stream)
    faces = data.get("faces")
    if faces is None or len(faces) == 0:
        raise InputError("the PLY file has no faces", file=str(path))
    faces = np.asarray(triangulate_quads(faces) if np.asarray(faces).ndim == 2 else faces)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise InputError("only triangle and quad faces are supported", file=str(path))
    colors = data.get("vertex_colors")
    return MeshData.from_arrays(
        data["vertices"],
        faces,
        normals=data.get("vertex_normals"),
        colors=None if colors is None else _linear_vertex_colors(np.asarray(colors)),
        uvs=getattr(data.get("visual"), "uv", None),
        source=str(path),
    )


def _load_obj(path: Path) -> MeshData:
    import trimesh

    loaded = trimesh.load(path, process=False, force="mesh", maintain_order=True)
    in_file = sum(1 for line in path.open(errors="replace") if line.startswith("v "))
    if in_file != len(loaded.vertices):
        log.warning(
            "%s: %d vertices in the file, %d after loading (unreferenced vertices dropped or "
            "vertices split at seams); results follow the loaded order",
            path,
            in_file,
            len(loaded.vertices),
        )
    colors = uvs = None
    visual = getattr(loaded, "visual", None)
    kind = getattr(visual, "kind", None)
    if kind == "vertex":
        colors = _linear_vertex_colors(np.asarray(visual.vertex_colors))
    elif kind == "texture" and getattr(visual, "uv", None) is not None:
        uvs = np.asarray(visual.uv)
    return MeshData.from_arrays(
        loaded.vertices, loaded.faces, colors=colors, uvs=uvs, source=str(path)
    )


def _linear_vertex_colors(rgba: np.ndarray) -> np.ndarray:
    import colour

    rgb = rgba[:, :3]
    if np.issubdtype(rgb.dtype, np.integer):
        return np.asarray(colour.cctf_decoding(rgb / 255.0, function="sRGB"), dtype=np.float64)
    return rgb.astype(np.float64)


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted (unnormalised) face normals ``(F, 3)``: cross product of two edges."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return np.cross(b - a, c - a)


def degenerate_faces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``(F,) bool``: triangles with ``|2 * area| <= 1e-12 * (longest edge)**2`` (module
    docstring), whose cross product is zero or rounding noise with no direction."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    twice_area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    longest = np.max(
        [np.einsum("ij,ij->i", e, e) for e in (b - a, c - b, a - c)], axis=0, initial=0.0
    )
    return twice_area <= _DEGENERATE_RATIO * longest


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Angle-weighted vertex normals ``(V, 3)``, unit length; zero for vertices no proper
    (non-degenerate, :func:`degenerate_faces`) triangle touches.

    Angle weighting keeps each normal inside the cone of its faces' normals, so a convex mesh
    never shadows itself along directions above its vertex normals.
    """
    fn = face_normals(vertices, faces)
    length = np.linalg.norm(fn, axis=1, keepdims=True)
    proper = (length[:, 0] > 0) & ~degenerate_faces(vertices, faces)
    fn = np.divide(fn, length, out=np.zeros_like(fn), where=proper[:, None])
    normals = np.zeros_like(vertices)
    for k in range(3):
        e1 = vertices[faces[:, (k + 1) % 3]] - vertices[faces[:, k]]
        e2 = vertices[faces[:, (k + 2) % 3]] - vertices[faces[:, k]]
        cos = np.einsum("ij,ij->i", e1, e2) / np.maximum(
            np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1), 1e-300
        )
        angle = np.arccos(np.clip(cos, -1.0, 1.0))
        np.add.at(normals, faces[:, k], fn * angle[:, None])
    return _normalised(normals)


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Σ v0 · (v1 × v2) / 6 about the vertices' mean: the enclosed volume of a closed mesh,
    positive when its triangles face outward."""
    v = np.asarray(vertices, dtype=np.float64)
    v = (v - v.mean(axis=0))[np.asarray(faces)]
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)


def closed_mesh_problem(vertices: np.ndarray, faces: np.ndarray) -> str | None:
    """Why the mesh cannot bound a medium, or None: every edge must be shared by exactly two
    triangles that traverse it in opposite directions (closed, consistently wound), and the
    signed volume (:func:`signed_volume`) must be > 0 (triangles facing outward)."""
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) == 0:
        return "it has no triangles"
    directed = np.concatenate([faces[:, [k, (k + 1) % 3]] for k in range(3)])
    count = int(faces.max()) + 1
    code = directed[:, 0] * count + directed[:, 1]
    reverse = directed[:, 1] * count + directed[:, 0]
    unique, uses = np.unique(code, return_counts=True)
    if np.any(uses > 1):
        a, b = divmod(int(unique[np.argmax(uses > 1)]), count)
        return (
            f"edge ({a}, {b}) is traversed in the same direction by {int(uses.max())} "
            "triangles (inconsistent winding, or more than two triangles on an edge)"
        )
    missing = ~np.isin(reverse, unique)
    if np.any(missing):
        a, b = directed[np.argmax(missing)]
        return (
            f"it is not closed: {int(missing.sum())} edges have a triangle on one side only "
            f"(first: vertices {int(a)}, {int(b)})"
        )
    volume = signed_volume(vertices, faces)
    if not volume > 0:
        return f"it is inside out (its signed volume is {volume:.4g}; triangles must face outward)"
    return None


def mean_edge_length(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Mean length of the edges at each vertex ``(V,)`` (each face edge counted per face; 0 for
    unreferenced vertices): the local feature size of the mesh."""
    total = np.zeros(len(vertices))
    count = np.zeros(len(vertices))
    for k in range(3):
        a, b = faces[:, k], faces[:, (k + 1) % 3]
        length = np.linalg.norm(vertices[b] - vertices[a], axis=1)
        for end in (a, b):
            np.add.at(total, end, length)
            np.add.at(count, end, 1.0)
    return np.divide(total, count, out=np.zeros_like(total), where=count > 0)


def _normalised(v: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(v, axis=1, keepdims=True)
    return np.divide(v, length, out=np.zeros_like(v), where=length > 1e-300)


def transform_points(world_from_object: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 affine transform to points ``(N, 3)``."""
    return points @ world_from_object[:3, :3].T + world_from_object[:3, 3]


def transform_normals(world_from_object: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Transform normals ``(N, 3)`` by the inverse transpose, renormalised (zero stays zero)."""
    normal_from = np.linalg.inv(world_from_object[:3, :3]).T
    return _normalised(normals @ normal_from.T)


def is_self_occlusion_free(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """True when no ray leaving the front of the mesh can hit the mesh again.

    Holds exactly when every vertex lies on or behind the plane of every front face (a convex
    solid with outward faces, or a planar patch). Checked against the convex hull's vertices;
    a mesh too large for the bound is reported as possibly self-occluding (rays are traced).
    Degenerate triangles are left out (they have no plane); a mesh with no other triangle
    cannot occlude and is free.
    """
    if len(faces) == 0:
        return True
    fn = face_normals(vertices, faces)
    length = np.linalg.norm(fn, axis=1)
    keep = (length > 0) & ~degenerate_faces(vertices, faces)
    if not keep.any():
        return True
    fn, origin = fn[keep] / length[keep, None], vertices[faces[keep, 0]]
    extent = float(np.ptp(vertices, axis=0).max()) or 1.0
    tolerance = 1e-6 * extent
    offsets = np.einsum("ij,ij->i", fn, origin)
    bound = _flat_height_bound(vertices, fn, offsets, tolerance)
    if bound is not None and bound.max() <= tolerance - _BOUND_SLOP * extent:
        return True  # a flat patch: its few 2-D hull vertices bound every height
    candidates = _hull_vertices(vertices)
    if len(fn) * len(candidates) > _CONVEXITY_WORK_LIMIT:
        return False
    probe = np.linspace(0, len(fn) - 1, min(len(fn), 64)).astype(np.int64)  # most fail fast
    if (candidates @ fn[probe].T - offsets[probe]).max() > tolerance:
        return False
    step = max(1, int(4e6 // max(len(candidates), 1)))
    for start in range(0, len(fn), step):
        heights = candidates @ fn[start : start + step].T - offsets[start : start + step]
        if heights.max() > tolerance:
            return False
    return True


def _flat_height_bound(vertices, unit_normals, offsets, tolerance) -> np.ndarray | None:
    """Upper bounds ``(F,)`` of max_x (n_f·x − offset_f) over all ``vertices`` when they are
    flat (within ``tolerance`` of their best-fit plane), else None.

    With c the centroid, m the plane's unit normal and δ = max |m·(x − c)|, each x is
    x' + s m with x' in the plane and |s| <= δ, so n·x <= n·x' + δ |n·m|; n·x' is linear on the
    plane, so its maximum is at a vertex of the 2-D convex hull of the x' (a handful of points
    instead of all V). The caller accepts a bound only with a margin above float64 rounding.
    """
    from scipy.spatial import ConvexHull, QhullError

    centred = vertices - vertices.mean(axis=0)
    frame = np.linalg.svd(centred, full_matrices=False)[2]  # rows: in-plane e1, e2, normal m
    height = centred @ frame[2]
    thickness = float(np.abs(height).max())
    if thickness > tolerance:
        return None
    in_plane = centred @ frame[:2].T  # (V, 2)
    try:
        corners = ConvexHull(in_plane).vertices
    except QhullError:  # collinear or fewer than 3 distinct points: no 2-D hull
        return None
    projected = vertices[corners] - np.outer(height[corners], frame[2])  # (H, 3) on the plane
    tilt = np.abs(unit_normals @ frame[2]) * thickness
    return (projected @ unit_normals.T).max(axis=0) + tilt - offsets


def _hull_vertices(vertices: np.ndarray) -> np.ndarray:
    """Vertices of the convex hull (all vertices when the hull is degenerate, e.g. planar)."""
    from scipy.spatial import ConvexHull, QhullError

    unique = np.unique(vertices, axis=0)
    if len(unique) < 4:
        return unique
    try:
        return unique[ConvexHull(unique).vertices]
    except QhullError:
        return unique


def can_occlude(points: np.ndarray, normals: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Whether any of ``boxes`` reaches above each point's tangent plane.

    ``points, normals (P, 3)``; ``boxes (K, 2, 3)`` axis-aligned (min, max) corners.
    Returns ``(P,) bool``: False means no part of any box lies in the open upper half-space of
    the point, so nothing in those boxes can block a ray leaving the point's hemisphere.
    """
    if len(boxes) == 0:
        return np.zeros(len(points), dtype=bool)
    corners = np.stack(
        [
            np.stack(
                [boxes[:, (i >> 0) & 1, 0], boxes[:, (i >> 1) & 1, 1], boxes[:, (i >> 2) & 1, 2]],
                -1,
            )
            for i in range(8)
        ],
        axis=1,
    ).reshape(-1, 3)  # (K*8, 3)
    reach = np.full(len(points), -np.inf)
    step = max(1, int(4e6 // len(corners)))
    extent = float(np.ptp(corners, axis=0).max()) or 1.0
    for s in range(0, len(points), step):
        p, n = points[s : s + step], normals[s : s + step]
        heights = corners @ n.T - np.einsum("ij,ij->i", n, p)  # (K*8, chunk)
        reach[s : s + step] = heights.max(axis=0)
    return reach > 1e-7 * extent
