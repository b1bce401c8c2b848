"""Transfer simulation: plan the work of a scene as independent units and run them.

Stage two and three of the pipeline (surface samples -> transfer simulation). For each PRT
material index the receivers and blockers of that index form one *simulation*: every shape in it
can occlude every receiver point (receivers shadow each other and themselves; blockers only cast
shadows). A receiver's points are its vertices in world space.

Work a scene doesn't need is skipped before any ray is traced: a point none of whose possible
occluders reaches above its tangent plane (and whose own mesh cannot shadow itself, e.g. a convex
receiver) gets the exact analytic transfer.

A :class:`SimulationUnit` (one simulation, one chunk of one receiver's points) has serialisable
inputs and outputs (:meth:`SimulationUnit.to_arrays` / :meth:`from_arrays`), so units can be farmed
out; :func:`run_unit` computes one locally on Dr.Jit's llvm backend via the ``prt_transfer``
Mitsuba integrator.

Public names: :class:`Shape`, :class:`SimulationUnit`, :class:`UnitResult`,
:class:`ReceiverPlan`, :class:`SimulationPlan`, :func:`plan_simulation`, :func:`run_unit`.
"""

from __future__ import annotations

import hashlib
import logging
import zlib
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .config.scene import Scene, SceneObject
from .mesh import (
    can_occlude,
    is_self_occlusion_free,
    mean_edge_length,
    transform_normals,
    transform_points,
    vertex_normals,
)

__all__ = [
    "ReceiverPlan",
    "Shape",
    "SimulationPlan",
    "SimulationUnit",
    "UnitResult",
    "plan_simulation",
    "run_unit",
]

log = logging.getLogger(__name__)

DEFAULT_CHUNK_POINTS = 32768
# Ray origins are lifted along the normal by this fraction of the mean length of the vertex's
# edges (plus a float-precision term in the integrator): far below the mesh's features, so the
# sky seen through an opening does not grow, yet above the facets of a curved surface.
ORIGIN_EDGE_FRACTION = 1e-4


@dataclass(frozen=True, eq=False)
class Shape:
    """A world-space triangle mesh taking part in a simulation."""

    name: str
    vertices: np.ndarray  # (V, 3) float64, world space
    faces: np.ndarray  # (F, 3) int64

    @cached_property
    def digest(self) -> str:
        """SHA-256 of the name and world-space geometry (computed once)."""
        h = hashlib.sha256(self.name.encode())
        h.update(np.ascontiguousarray(self.vertices).tobytes())
        h.update(np.ascontiguousarray(self.faces).tobytes())
        return h.hexdigest()

    def bbox(self) -> np.ndarray:
        """``(2, 3)`` min and max corners."""
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])


@dataclass(frozen=True, eq=False)
class SimulationUnit:
    """One simulation (PRT index) applied to one chunk of one receiver's points."""

    prt_index: int
    receiver: str
    shapes: tuple[Shape, ...]  # everything that can occlude in this simulation
    positions: np.ndarray  # (P, 3) world space
    normals: np.ndarray  # (P, 3) unit
    offsets: np.ndarray  # (P,) ray-origin lift along the normal
    point_ids: np.ndarray  # (P,) vertex indices in the receiver's mesh (seed the sequences)
    sh_order: int
    rays: int
    seed: int

    @property
    def stream(self) -> int:
        """Decorrelates the sequences of different (receiver, index) pairs."""
        return zlib.crc32(f"{self.receiver}/{self.prt_index}".encode())

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Flat dict of numpy arrays (for ``np.savez``) describing the unit completely."""
        arrays = {
            "meta": np.array(
                [self.prt_index, self.sh_order, self.rays, self.seed, len(self.shapes)],
                dtype=np.int64,
            ),
            "receiver": np.array(self.receiver),
            "positions": self.positions,
            "normals": self.normals,
            "offsets": self.offsets,
            "point_ids": self.point_ids,
        }
        for k, shape in enumerate(self.shapes):
            arrays[f"shape{k}_name"] = np.array(shape.name)
            arrays[f"shape{k}_vertices"] = shape.vertices
            arrays[f"shape{k}_faces"] = shape.faces
        return arrays

    @classmethod
    def from_arrays(cls, arrays) -> SimulationUnit:
        prt_index, sh_order, rays, seed, n_shapes = (int(v) for v in arrays["meta"])
        shapes = tuple(
            Shape(
                str(arrays[f"shape{k}_name"]),
                arrays[f"shape{k}_vertices"],
                arrays[f"shape{k}_faces"],
            )
            for k in range(n_shapes)
        )
        return cls(
            prt_index,
            str(arrays["receiver"]),
            shapes,
            arrays["positions"],
            arrays["normals"],
            arrays["offsets"],
            arrays["point_ids"],
            sh_order,
            rays,
            seed,
        )


@dataclass(frozen=True, eq=False)
class UnitResult:
    """Output of a unit: the occluded part of the transfer ``(P, n²) float32`` and statistics."""

    occluded: np.ndarray
    rays_traced: int

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {"occluded": self.occluded, "rays_traced": np.array(self.rays_traced, np.int64)}

    @classmethod
    def from_arrays(cls, arrays) -> UnitResult:
        return cls(np.asarray(arrays["occluded"]), int(arrays["rays_traced"]))


@dataclass(eq=False)
class ReceiverPlan:
    """The points of one receiver in one simulation and which of them need rays."""

    obj: SceneObject
    positions: np.ndarray  # (V, 3) world
    normals: np.ndarray  # (V, 3) world, unit (zero where undefined)
    traced: np.ndarray  # (V,) bool: points that need rays
    units: list[SimulationUnit] = field(default_factory=list)


@dataclass(eq=False)
class SimulationPlan:
    """All work of one PRT material index."""

    prt_index: int
    shapes: tuple[Shape, ...]
    receivers: list[ReceiverPlan]
    blockers: list[SceneObject]

    @property
    def digest(self) -> str:
        """SHA-256 over the digests of every shape in the simulation."""
        h = hashlib.sha256()
        for shape in self.shapes:
            h.update(shape.digest.encode())
        return h.hexdigest()


def world_shape(obj: SceneObject) -> Shape:
    return Shape(
        obj.name, transform_points(obj.world_from_object, obj.mesh.vertices), obj.mesh.faces
    )


def world_normals(obj: SceneObject) -> np.ndarray:
    """Unit world-space vertex normals: the file's where it has usable ones, else angle-weighted
    normals of the faces (a documented repair for zero or non-finite normals, with a warning)."""
    mesh = obj.mesh
    normals = vertex_normals(mesh.vertices, mesh.faces)
    if mesh.normals is not None:
        given = mesh.normals
        bad = ~np.isfinite(given).all(axis=1) | (np.linalg.norm(given, axis=1) < 1e-12)
        if bad.any():
            log.warning(
                "%s: %d vertex normals are zero or not finite; using face normals there",
                mesh.source,
                int(bad.sum()),
            )
        normals = np.where(bad[:, None], normals, np.nan_to_num(given))
    return transform_normals(obj.world_from_object, normals)


def plan_simulation(
    scene: Scene, prt_index: int, seed: int = 0, chunk_points: int = DEFAULT_CHUNK_POINTS
) -> SimulationPlan:
    """Group the members of ``prt_index``, find the points that need rays, cut them in units."""
    receivers, blockers = scene.members(prt_index)
    members = receivers + blockers
    shapes = tuple(world_shape(obj) for obj in members)
    boxes = np.stack([s.bbox() for s in shapes])
    plans = []
    for k, obj in enumerate(receivers):
        material = obj.shader.receiver(prt_index)
        shape = shapes[k]
        normals = world_normals(obj)
        others = np.delete(boxes, k, axis=0)
        if is_self_occlusion_free(shape.vertices, shape.faces):
            traced = can_occlude(shape.vertices, normals, others)
        else:
            traced = np.ones(len(shape.vertices), dtype=bool)
        traced &= np.linalg.norm(normals, axis=1) > 0.5  # undefined normals get zero transfer
        plan = ReceiverPlan(obj, shape.vertices, normals, traced)
        offsets = ORIGIN_EDGE_FRACTION * mean_edge_length(shape.vertices, shape.faces)
        ids = np.flatnonzero(traced)
        for start in range(0, len(ids), chunk_points):
            chunk = ids[start : start + chunk_points]
            plan.units.append(
                SimulationUnit(
                    prt_index=prt_index,
                    receiver=obj.name,
                    shapes=shapes,
                    positions=shape.vertices[chunk],
                    normals=normals[chunk],
                    offsets=offsets[chunk],
                    point_ids=chunk.astype(np.uint32),
                    sh_order=material.sh_order,
                    rays=material.rays,
                    seed=seed,
                )
            )
        plans.append(plan)
    return SimulationPlan(prt_index, shapes, plans, blockers)


# ---- running units locally -------------------------------------------------------------------

_SCENE_CACHE: dict[str, object] = {}


def _mitsuba_scene(shapes: tuple[Shape, ...]):
    """A Mitsuba scene of ``shapes`` (cached by content, so chunks of one simulation share it)."""
    from .backend import mitsuba

    mi = mitsuba()
    key = hashlib.sha256("".join(s.digest for s in shapes).encode()).hexdigest()
    if key not in _SCENE_CACHE:
        _SCENE_CACHE.clear()  # keep one scene alive: bounded memory
        desc = {"type": "scene"}
        for k, shape in enumerate(shapes):
            desc[f"shape{k}"] = mitsuba_mesh(mi, shape.name, shape.vertices, shape.faces)
        _SCENE_CACHE[key] = mi.load_dict(desc)
    return _SCENE_CACHE[key]


def mitsuba_mesh(mi, name: str, vertices: np.ndarray, faces: np.ndarray, normals=None):
    """A ``mi.Mesh`` from numpy arrays (copied into fresh Dr.Jit buffers)."""
    mesh = mi.Mesh(name, len(vertices), len(faces), has_vertex_normals=normals is not None)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(np.ascontiguousarray(vertices, np.float32).ravel())
    params["faces"] = mi.UInt32(np.ascontiguousarray(faces, np.uint32).ravel())
    if normals is not None:
        params["vertex_normals"] = mi.Float(np.ascontiguousarray(normals, np.float32).ravel())
    params.update()
    return mesh


def make_integrator(sh_order: int, rays: int, seed: int):
    from .backend import mitsuba

    mi = mitsuba()
    return mi.load_dict({"type": "prt_transfer", "sh_order": sh_order, "rays": rays, "seed": seed})


def run_unit(unit: SimulationUnit) -> UnitResult:
    """Trace one unit on this machine."""
    integrator = make_integrator(unit.sh_order, unit.rays, unit.seed)
    scene = _mitsuba_scene(unit.shapes)
    occluded = integrator.occluded_projection(
        scene, unit.positions, unit.normals, unit.point_ids, unit.offsets, stream=unit.stream
    )
    return UnitResult(occluded, integrator.rays_traced)
