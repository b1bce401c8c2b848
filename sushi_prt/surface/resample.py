"""Resampling baked per-vertex data from a simulation mesh onto a runtime mesh.

The two-pass preprocessor runs the transfer simulation on high-resolution geometry and applies the
results to low-resolution geometry. This module is the bridge: each runtime vertex takes the
barycentric interpolation of the simulation mesh's per-vertex values at its closest point on the
simulation surface, and a :class:`ResampleReport` says how far apart the two meshes are and how
much of the signal the runtime mesh cannot hold.

Closest points are exact (up to rounding): Ericson's point–triangle region test, vectorised over
(query, triangle) pairs, on candidates from k-d trees over triangle centroids. A triangle whose
centroid lies farther than ``d + r`` from a query, where ``r`` is the triangle's bounding radius
about its centroid (its largest centroid–vertex distance), cannot come closer than ``d``. Faces
are grouped by that radius in powers of two, one tree per group, so one large triangle does not
widen the search for all the small ones. Each tree is asked for its k nearest centroids; a query
whose k-th centroid is not provably beyond reach is then asked again with a radius query.

Arrays: ``vertices (V, 3)``, ``faces (F, 3) int64`` (counter-clockwise = front), ``queries (Q, 3)``;
barycentric weights ``(Q, 3)`` follow the face's vertex order.

Public names: :class:`ClosestPoints`, :func:`closest_points`, :class:`ResampleReport`,
:func:`resample_vertex_data`.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..base.errors import InputError
from ..base.mesh import face_normals, vertex_normals

__all__ = [
    "ClosestPoints",
    "ResampleReport",
    "closest_points",
    "resample_vertex_data",
]

log = logging.getLogger(__name__)

# Normal rule: faces whose distance is within this factor of the best (plus _NORMAL_ABS_SLACK times
# the mesh's bounding-box diagonal) compete on normal agreement instead of distance.
_NORMAL_REL_SLACK = 1e-3
_NORMAL_ABS_SLACK = 1e-9
_KNN = 8  # centroids asked of each tree in the first pass
_RADIUS_GROUPS = 12  # faces below 2**-_RADIUS_GROUPS of the largest radius share the last group
_CHUNK = 16384  # queries per batch, bounds the (query, face) pair arrays
_SLIVER = 1e-3  # |cross(ab, ac)| below this times the longest edge squared: also try the edges


@dataclass(frozen=True, eq=False)
class ClosestPoints:
    """The closest point on a triangle mesh to each query."""

    face: np.ndarray  # (Q,) int64, index into faces
    barycentric: np.ndarray  # (Q, 3) float64, weights of faces[face, 0..2], sum to 1
    point: np.ndarray  # (Q, 3) float64, the closest point
    distance: np.ndarray  # (Q,) float64, |query - point|


@dataclass(frozen=True)
class ResampleReport:
    """How well a runtime mesh matches the simulation mesh its values came from.

    Distances are from each runtime vertex to its closest point on the simulation mesh, absolute
    and divided by the simulation mesh's bounding-box diagonal. Normal deviations are the angles
    between the runtime normals and the simulation mesh's interpolated vertex normals at those
    points (None without runtime normals). ``round_trip_rms`` is
    ``rms(back - sim_values) / rms(sim_values)``, where ``back`` resamples the runtime values onto
    the simulation vertices again: the share of the signal the runtime mesh loses (None without
    runtime faces).
    """

    runtime_vertex_count: int
    sim_vertex_count: int
    bbox_diagonal: float
    distance_max: float
    distance_mean: float
    relative_distance_max: float
    relative_distance_mean: float
    normal_deviation_max_deg: float | None = None
    normal_deviation_mean_deg: float | None = None
    round_trip_rms: float | None = None

    def to_dict(self) -> dict:
        """Plain ``dict`` of Python scalars, for JSON."""
        return asdict(self)

    def summary(self) -> str:
        """One line for logs."""
        text = (
            f"{self.sim_vertex_count} sim -> {self.runtime_vertex_count} runtime vertices: "
            f"distance max {self.distance_max:.3g} ({self.relative_distance_max:.2e} of bbox), "
            f"mean {self.distance_mean:.3g} ({self.relative_distance_mean:.2e})"
        )
        if self.normal_deviation_max_deg is not None:
            text += (
                f", normal deviation max {self.normal_deviation_max_deg:.2f} deg, "
                f"mean {self.normal_deviation_mean_deg:.2f} deg"
            )
        if self.round_trip_rms is not None:
            text += f", round-trip rms {self.round_trip_rms:.3e}"
        return text


def closest_points(
    vertices: np.ndarray,
    faces: np.ndarray,
    queries: np.ndarray,
    normals: np.ndarray | None = None,
) -> ClosestPoints:
    """Exact closest point on the mesh ``(vertices (V, 3), faces (F, 3))`` to each query ``(Q, 3)``.

    Without ``normals`` the nearest face wins; faces at the same computed distance (a point on a
    shared edge) go to the lowest face index, so coincident layers are told apart by rounding.

    With query ``normals (Q, 3)`` (any length; zero means "no preference"), every face within
    ``(1 + 1e-3) * best + 1e-9 * bbox_diagonal`` of the query competes, and the one whose face
    normal agrees best with the query normal wins (then the nearer, then the lower index). That
    keeps a runtime vertex on the front of a thin two-sided sheet (a leaf, or cloth modelled as
    two coincident layers with their own vertices) from taking the back layer's values. Layers
    farther apart than the window are told apart by distance alone.

    The search is exact whatever the query's distance, but its cost grows with the distance over
    the triangle size (a radius query gathers the faces of a cap that wide): meant for queries on
    or near the surface.

    Raises :class:`~sushi_prt.base.errors.InputError` (a ``ValueError``) naming the bad array.
    """
    v = _points("vertices", vertices)
    f = _faces("faces", faces, len(v))
    q = _points("queries", queries, allow_empty=True)
    n = None if normals is None else _points("normals", normals, rows=len(q), allow_empty=True)
    return _FaceIndex(v, f).query(q, n)


def resample_vertex_data(
    sim_vertices: np.ndarray,
    sim_faces: np.ndarray,
    sim_values: np.ndarray,
    runtime_vertices: np.ndarray,
    runtime_normals: np.ndarray | None = None,
    runtime_faces: np.ndarray | None = None,
) -> tuple[np.ndarray, ResampleReport]:
    """Interpolate per-vertex simulation values at each runtime vertex's closest sim point.

    ``sim_values (V, ...)`` (any trailing shape, e.g. ``(V, 3, sh_order**2)`` transfer vectors)
    become ``(Q, ...)`` float64 values for ``runtime_vertices (Q, 3)``. ``runtime_normals (Q, 3)``
    turn on the normal rule of :func:`closest_points` and the normal-deviation statistics.
    ``runtime_faces`` enable the round trip of the report; the way back (each sim vertex onto
    the runtime mesh) uses the normal rule with the sim mesh's vertex normals when runtime
    normals are given.
    """
    sv = _points("sim_vertices", sim_vertices)
    sf = _faces("sim_faces", sim_faces, len(sv))
    values = _values("sim_values", sim_values, len(sv))
    rv = _points("runtime_vertices", runtime_vertices, allow_empty=True)
    rn = None
    if runtime_normals is not None:
        rn = _points("runtime_normals", runtime_normals, rows=len(rv), allow_empty=True)
    rf = None if runtime_faces is None else _faces("runtime_faces", runtime_faces, len(rv))

    hit = _FaceIndex(sv, sf).query(rv, rn)
    flat = values.reshape(len(sv), -1)  # (V, M)
    resampled = _interpolate(flat, sf, hit)  # (Q, M)

    diagonal = _diagonal(sv)
    stats = {
        "distance_max": _max(hit.distance),
        "distance_mean": _mean(hit.distance),
    }
    stats["relative_distance_max"] = stats["distance_max"] / diagonal
    stats["relative_distance_mean"] = stats["distance_mean"] / diagonal

    if rn is not None:
        sim_normals = _unit(_interpolate(vertex_normals(sv, sf), sf, hit))
        cos = np.einsum("ij,ij->i", sim_normals, _unit(rn))
        angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        stats["normal_deviation_max_deg"] = _max(angle)
        stats["normal_deviation_mean_deg"] = _mean(angle)

    if rf is not None:
        back_normals = None if rn is None else vertex_normals(sv, sf)
        back_hit = _FaceIndex(rv, rf).query(sv, back_normals)
        back = _interpolate(resampled, rf, back_hit)  # (V, M)
        scale = float(np.sqrt(np.mean(flat**2))) if flat.size else 0.0
        error = float(np.sqrt(np.mean((back - flat) ** 2))) if flat.size else 0.0
        stats["round_trip_rms"] = error / scale if scale > 0 else 0.0

    report = ResampleReport(
        runtime_vertex_count=len(rv), sim_vertex_count=len(sv), bbox_diagonal=diagonal, **stats
    )
    log.info("resample: %s", report.summary())
    return resampled.reshape((len(rv),) + values.shape[1:]), report


class _FaceIndex:
    """Centroid k-d trees over a mesh's faces, grouped by bounding radius."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self.vertices, self.faces = vertices, faces
        corners = vertices[faces]  # (F, 3 corners, 3)
        self.centroids = corners.mean(axis=1)  # (F, 3)
        self.radii = np.linalg.norm(corners - self.centroids[:, None], axis=2).max(axis=1)  # (F,)
        normal = face_normals(vertices, faces)
        length = np.linalg.norm(normal, axis=1)
        self.unit_normals = _unit(normal)  # (F, 3), zero for degenerate faces
        longest = np.max(np.sum((corners - np.roll(corners, 1, axis=1)) ** 2, axis=2), axis=1)
        self.sliver = length <= _SLIVER * longest  # (F,) bool
        self.diagonal = _diagonal(vertices)

        largest = float(self.radii.max())
        if largest > 0:
            ratio = np.maximum(self.radii, largest * 2.0**-_RADIUS_GROUPS) / largest
            group = np.minimum(np.floor(-np.log2(ratio)), _RADIUS_GROUPS).astype(np.int64)
        else:
            group = np.zeros(len(faces), dtype=np.int64)
        self.groups = []  # (face ids, tree, largest radius in the group)
        for g in np.unique(group):
            ids = np.flatnonzero(group == g)
            self.groups.append((ids, cKDTree(self.centroids[ids]), float(self.radii[ids].max())))

    def query(self, queries: np.ndarray, normals: np.ndarray | None) -> ClosestPoints:
        face = np.empty(len(queries), dtype=np.int64)
        for start in range(0, len(queries), _CHUNK):
            stop = start + _CHUNK
            n = None if normals is None else _unit(normals[start:stop])
            face[start:stop] = self._choose(queries[start:stop], n)
        a, b, c = (self.vertices[self.faces[face, k]] for k in range(3))
        bary, point = self._closest(queries, face, a, b, c)
        distance = np.linalg.norm(queries - point, axis=1)
        return ClosestPoints(face=face, barycentric=bary, point=point, distance=distance)

    def _window(self, best: np.ndarray, with_normals: bool) -> np.ndarray:
        """Distance up to which faces stay candidates: the best itself, or the normal window."""
        if not with_normals:
            return best
        return (1.0 + _NORMAL_REL_SLACK) * best + _NORMAL_ABS_SLACK * self.diagonal

    def _choose(self, queries: np.ndarray, normals: np.ndarray | None) -> np.ndarray:
        """Face index ``(q,)`` for each query of one batch."""
        count = len(queries)
        pair_query, pair_face, pair_distance = [], [], []  # every (query, face) pair measured
        best = np.full(count, np.inf)

        def measure(rows: np.ndarray, ids: np.ndarray) -> None:
            a, b, c = (self.vertices[self.faces[ids, k]] for k in range(3))
            _, point = self._closest(queries[rows], ids, a, b, c)
            distance = np.linalg.norm(queries[rows] - point, axis=1)
            np.minimum.at(best, rows, distance)
            pair_query.append(rows)
            pair_face.append(ids)
            pair_distance.append(distance)

        # Pass 1: k nearest centroids in every radius group.
        reach = []  # per group: distance beyond which no unmeasured face of the group can lie
        for ids, tree, radius in self.groups:
            k = min(_KNN, len(ids))
            centroid_distance, nearest = tree.query(queries, k=k)
            centroid_distance = centroid_distance.reshape(count, k)
            nearest = nearest.reshape(count, k)
            measure(np.repeat(np.arange(count), k), ids[nearest.ravel()])
            if k == len(ids):
                reach.append(np.full(count, np.inf))
            else:
                reach.append(centroid_distance[:, -1] - radius)

        # Pass 2: a radius query wherever the k-th centroid does not yet prove the answer.
        for (ids, tree, radius), bound in zip(self.groups, reach, strict=True):
            window = self._window(best, normals is not None)
            open_rows = np.flatnonzero(bound <= window)
            if len(open_rows) == 0:
                continue
            found = tree.query_ball_point(queries[open_rows], window[open_rows] + radius)
            sizes = np.fromiter((len(x) for x in found), dtype=np.int64, count=len(found))
            if sizes.sum() == 0:
                continue
            rows = np.repeat(open_rows, sizes)
            local = np.fromiter(
                (i for x in found for i in x), dtype=np.int64, count=int(sizes.sum())
            )
            cand = ids[local]
            gap = np.linalg.norm(queries[rows] - self.centroids[cand], axis=1)
            keep = gap <= window[rows] + self.radii[cand]
            measure(rows[keep], cand[keep])

        rows = np.concatenate(pair_query)
        ids = np.concatenate(pair_face)
        distance = np.concatenate(pair_distance)
        if normals is None:
            order = np.lexsort((ids, distance, rows))
        else:
            inside = distance <= self._window(best, True)[rows]
            rows, ids, distance = rows[inside], ids[inside], distance[inside]
            agreement = np.einsum("ij,ij->i", self.unit_normals[ids], normals[rows])
            order = np.lexsort((ids, distance, -agreement, rows))
        rows, ids = rows[order], ids[order]
        first = np.ones(len(rows), dtype=bool)
        first[1:] = rows[1:] != rows[:-1]
        choice = np.empty(count, dtype=np.int64)
        choice[rows[first]] = ids[first]
        return choice

    def _closest(self, p, ids, a, b, c):
        """Closest points of triangles ``ids``; slivers also try their three edges."""
        bary, point = _closest_on_triangles(p, a, b, c)
        thin = np.flatnonzero(self.sliver[ids])
        if len(thin):
            edge_bary, edge_point = _closest_on_edges(p[thin], a[thin], b[thin], c[thin])
            tri_d = np.linalg.norm(p[thin] - point[thin], axis=1)
            edge_d = np.linalg.norm(p[thin] - edge_point, axis=1)
            use = ~(tri_d <= edge_d)  # also where the triangle test gave NaN
            bary[thin[use]] = edge_bary[use]
            point[thin[use]] = edge_point[use]
        return bary, point


def _closest_on_triangles(p, a, b, c):
    """Ericson's ClosestPtPointTriangle (Real-Time Collision Detection, 5.1.5), vectorised.

    ``p, a, b, c (P, 3)``; returns barycentric weights ``(P, 3)`` of (a, b, c) and points
    ``(P, 3)``. Exact for non-degenerate triangles; zero-area ones give NaN in the face region.
    """
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2

    with np.errstate(divide="ignore", invalid="ignore"):
        # Face region first; the regions below override it in reverse order of Ericson's tests,
        # so the first test that holds in his early-return order wins.
        denom = va + vb + vc
        v, w = vb / denom, vc / denom
        bary = np.stack([1.0 - v - w, v, w], axis=1)

        edge_bc = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        bary[edge_bc] = np.stack([np.zeros_like(t), 1.0 - t, t], axis=1)[edge_bc]

        edge_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        t = d2 / (d2 - d6)
        bary[edge_ac] = np.stack([1.0 - t, np.zeros_like(t), t], axis=1)[edge_ac]

        bary[(d6 >= 0) & (d5 <= d6)] = (0.0, 0.0, 1.0)

        edge_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        t = d1 / (d1 - d3)
        bary[edge_ab] = np.stack([1.0 - t, t, np.zeros_like(t)], axis=1)[edge_ab]

        bary[(d3 >= 0) & (d4 <= d3)] = (0.0, 1.0, 0.0)
        bary[(d1 <= 0) & (d2 <= 0)] = (1.0, 0.0, 0.0)

    point = a + bary[:, 1:2] * ab + bary[:, 2:3] * ac
    return bary, point


def _closest_on_edges(p, a, b, c):
    """Closest points on the three edges of each triangle: barycentric ``(P, 3)``, points."""
    best_bary = np.empty((len(p), 3))
    best_point = np.empty((len(p), 3))
    best_d = np.full(len(p), np.inf)
    for i, j, start, end in ((0, 1, a, b), (1, 2, b, c), (2, 0, c, a)):
        edge = end - start
        length2 = _dot(edge, edge)
        t = np.divide(_dot(p - start, edge), length2, out=np.zeros_like(length2), where=length2 > 0)
        t = np.clip(t, 0.0, 1.0)
        point = start + t[:, None] * edge
        d = np.linalg.norm(p - point, axis=1)
        better = d < best_d
        bary = np.zeros((len(p), 3))
        bary[:, i], bary[:, j] = 1.0 - t, t
        best_bary[better], best_point[better], best_d[better] = (
            bary[better],
            point[better],
            d[better],
        )
    return best_bary, best_point


def _interpolate(values: np.ndarray, faces: np.ndarray, hit: ClosestPoints) -> np.ndarray:
    """Barycentric interpolation of per-vertex ``values (V, M)`` at ``hit``: ``(Q, M)``."""
    corners = faces[hit.face]  # (Q, 3)
    return np.einsum("qk,qkm->qm", hit.barycentric, values[corners])


def _points(name, array, rows=None, allow_empty=False) -> np.ndarray:
    out = np.asarray(array, dtype=np.float64)
    if out.ndim != 2 or out.shape[1] != 3:
        raise InputError(f"must have shape (N, 3), got {out.shape}", field=name)
    if rows is not None and len(out) != rows:
        raise InputError(f"must have {rows} rows, got {len(out)}", field=name)
    if not allow_empty and len(out) == 0:
        raise InputError("must not be empty", field=name)
    _check_finite(name, out)
    return out


def _faces(name, array, vertex_count) -> np.ndarray:
    raw = np.asarray(array)
    if raw.ndim != 2 or raw.shape[1] != 3 or len(raw) == 0:
        raise InputError(f"must be triangles of shape (F, 3), F > 0, got {raw.shape}", field=name)
    if not np.issubdtype(raw.dtype, np.integer):
        raise InputError(f"must hold integer vertex indices, got {raw.dtype}", field=name)
    out = raw.astype(np.int64)
    if out.min() < 0 or out.max() >= vertex_count:
        raise InputError(
            f"indices must lie in [0, {vertex_count}), got [{out.min()}, {out.max()}]", field=name
        )
    return out


def _values(name, array, rows) -> np.ndarray:
    out = np.asarray(array, dtype=np.float64)
    if out.ndim == 0 or len(out) != rows:
        raise InputError(f"must have one row per vertex ({rows}), got {out.shape}", field=name)
    _check_finite(name, out)
    return out


def _check_finite(name, array) -> None:
    finite = np.isfinite(array).all(axis=tuple(range(1, array.ndim)))  # (N,)
    if not finite.all():
        bad = int(np.flatnonzero(~finite)[0])
        raise InputError(
            f"has non-finite entries ({int((~finite).sum())} rows, first row {bad})", field=name
        )


def _dot(x, y):
    return np.einsum("ij,ij->i", x, y)


def _unit(v):
    length = np.linalg.norm(v, axis=1, keepdims=True)
    return np.divide(v, length, out=np.zeros_like(v), where=length > 1e-300)


def _diagonal(vertices) -> float:
    return float(np.linalg.norm(np.ptp(vertices, axis=0))) or 1.0


def _max(x) -> float:
    return float(x.max()) if len(x) else 0.0


def _mean(x) -> float:
    return float(x.mean()) if len(x) else 0.0
