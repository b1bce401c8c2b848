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

SSS(1) receivers weight their rays by the boundary's Fresnel transmittance and follow every
pass with the dipole's SS pass (:mod:`sushi_prt.subsurface`); see :mod:`sushi_prt.transfer`.

Public names: :class:`Shape`, :class:`SimulationUnit`, :class:`UnitResult`,
:class:`SamplePlan`, :class:`MemberPlan`, :class:`SimulationPlan`, :func:`plan_simulation`,
:func:`simulate`, :func:`direct_transfer`, :func:`run_unit`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from . import subsurface as sss
from .config.header import PrtMaterial
from .config.scene import Scene, SceneObject
from .dipole import DipoleMaterial
from .errors import NotSupportedYetError
from .mesh import can_occlude, is_self_occlusion_free, transform_points
from .samples import SurfaceSamples, texel_samples, vertex_samples
from .transfer import (
    albedo_channels,
    diffuse_transmittance,
    shadowed_transfer,
    to_channels,
)

__all__ = [
    "MemberPlan",
    "SamplePlan",
    "Shape",
    "SimulationPlan",
    "SimulationUnit",
    "UnitResult",
    "direct_transfer",
    "plan_simulation",
    "run_unit",
    "simulate",
]

log = logging.getLogger(__name__)

DEFAULT_CHUNK_POINTS = 32768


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
    """One pass of one simulation (PRT index) over one chunk of one member's points.

    ``bounce`` 1 is the direct pass (the occluded part of the transfer, ``(P, n²)``); bounce
    k >= 2 gathers ``previous``, the pass k − 1 transfer of every vertex of every shape in
    shape order, ``(ΣV, channels·n²)``, giving ``(P, channels·n²)``.
    """

    prt_index: int
    receiver: str  # the member whose points these are (receivers and, with bounces, blockers)
    shapes: tuple[Shape, ...]  # everything that can occlude in this simulation
    positions: np.ndarray  # (P, 3) world space
    normals: np.ndarray  # (P, 3) unit
    offsets: np.ndarray  # (P,) ray-origin lift along the normal
    point_ids: np.ndarray  # (P,) vertex indices in the member's mesh (seed the sequences)
    sh_order: int
    rays: int
    seed: int
    bounce: int = 1
    previous: np.ndarray | None = None
    eta: float = 0.0  # > 0: rays are weighted by the Fresnel transmittance (SSS receivers)

    @property
    def stream(self) -> int:
        """Decorrelates the sequences of different (member, index, bounce) triples."""
        suffix = "" if self.bounce == 1 else f"/bounce{self.bounce}"
        return zlib.crc32(f"{self.receiver}/{self.prt_index}{suffix}".encode())

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Flat dict of numpy arrays (for ``np.savez``) describing the unit completely."""
        meta = [self.prt_index, self.sh_order, self.rays, self.seed, len(self.shapes), self.bounce]
        arrays = {
            "meta": np.array(meta, dtype=np.int64),
            "receiver": np.array(self.receiver),
            "positions": self.positions,
            "normals": self.normals,
            "offsets": self.offsets,
            "point_ids": self.point_ids,
            "eta": np.array(self.eta, dtype=np.float64),
        }
        if self.previous is not None:
            arrays["previous"] = self.previous
        for k, shape in enumerate(self.shapes):
            arrays[f"shape{k}_name"] = np.array(shape.name)
            arrays[f"shape{k}_vertices"] = shape.vertices
            arrays[f"shape{k}_faces"] = shape.faces
        return arrays

    @classmethod
    def from_arrays(cls, arrays) -> SimulationUnit:
        prt_index, sh_order, rays, seed, n_shapes, bounce = (int(v) for v in arrays["meta"])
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
            bounce,
            arrays["previous"] if "previous" in arrays else None,
            float(arrays["eta"]),
        )

    def with_pass(self, bounce: int, previous: np.ndarray) -> SimulationUnit:
        """The same points and rays for a bounce pass over ``previous``."""
        return dataclasses.replace(self, bounce=bounce, previous=previous)


@dataclass(frozen=True, eq=False)
class UnitResult:
    """Output of a unit, ``values (P, K) float32`` (see :class:`SimulationUnit`), and statistics."""

    values: np.ndarray
    rays_traced: int

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {"values": self.values, "rays_traced": np.array(self.rays_traced, np.int64)}

    @classmethod
    def from_arrays(cls, arrays) -> UnitResult:
        return cls(np.asarray(arrays["values"]), int(arrays["rays_traced"]))


@dataclass(eq=False)
class SamplePlan:
    """One set of surface samples of a member and which of them need rays."""

    samples: SurfaceSamples
    traced: np.ndarray  # (N,) bool
    units: list[SimulationUnit] = field(default_factory=list)  # direct-pass units
    rows: list[np.ndarray] = field(default_factory=list)  # sample rows of each unit

    def chunks(self):
        """``(unit, rows)`` pairs: each direct-pass unit and the sample rows it covers."""
        return zip(self.units, self.rows, strict=True)


@dataclass(eq=False)
class MemberPlan:
    """One shape of a simulation and its sample sets.

    ``sets["vertex"]`` (vertex targets, and every member when bounces are gathered) and
    ``sets["texel"]`` (receivers with TexTargets).
    """

    obj: SceneObject
    material: PrtMaterial  # its PRT material of this index (receiver or blocker)
    sets: dict[str, SamplePlan]
    subsurface: DipoleMaterial | None = None  # SSS(1) receivers: the medium's coefficients

    @property
    def is_receiver(self) -> bool:
        return self.material.is_receiver

    @property
    def target(self) -> str:
        """Where the output goes: ``"texel"`` with TexTargets, else ``"vertex"``."""
        return "texel" if self.material.tex_targets else "vertex"


@dataclass(eq=False)
class SimulationPlan:
    """All work of one PRT material index.

    ``members`` are the receivers, then the blockers, in the order of ``shapes``. With
    ``bounces`` > 1 every member's vertices are simulated at ``sh_order`` (the largest of the
    receivers') with ``channels`` (3 when a receiver is Spectral(1), else 1), so that bounces can
    gather from any of them; with 1 bounce only receivers are simulated, each at its own order.
    """

    prt_index: int
    shapes: tuple[Shape, ...]
    members: list[MemberPlan]
    bounces: int
    sh_order: int
    channels: int
    extra: dict[str, SamplePlan] = field(default_factory=dict)  # e.g. camera-pixel samples
    mm_per_unit: float = 1.0  # the scene's length scale (subsurface coefficients are per mm)

    @property
    def receivers(self) -> list[MemberPlan]:
        return [m for m in self.members if m.is_receiver]

    @property
    def blockers(self) -> list[SceneObject]:
        return [m.obj for m in self.members if not m.is_receiver]

    @property
    def digest(self) -> str:
        """SHA-256 over the digests of every shape in the simulation."""
        h = hashlib.sha256()
        for shape in self.shapes:
            h.update(shape.digest.encode())
        return h.hexdigest()

    def order_of(self, member: MemberPlan) -> int:
        return self.sh_order if self.bounces > 1 else member.material.sh_order

    def channels_of(self, member: MemberPlan) -> int:
        if self.bounces > 1:
            return self.channels
        return 3 if member.material.spectral else 1


def world_shape(obj: SceneObject) -> Shape:
    """The object's mesh in world space; a mirroring transform (det < 0) reverses the faces'
    winding, so front faces stay front faces (bounces only gather from the front)."""
    faces = obj.mesh.faces
    if np.linalg.det(obj.world_from_object[:3, :3]) < 0:
        faces = faces[:, ::-1]
    return Shape(obj.name, transform_points(obj.world_from_object, obj.mesh.vertices), faces)


def plan_simulation(
    scene: Scene,
    prt_index: int,
    seed: int = 0,
    chunk_points: int = DEFAULT_CHUNK_POINTS,
    extra: dict[str, SurfaceSamples] | None = None,
    extra_rays: int | None = None,
) -> SimulationPlan:
    """Group the members of ``prt_index``, take their surface samples, find the samples that
    need rays, and cut those into units. Raises input errors before any ray is traced.

    ``extra`` sample sets not tied to a member (e.g. the primary hits of camera pixels) are
    simulated like a receiver with the simulation's order, channels and bounces, with
    ``extra_rays`` rays (default: the largest receiver's)."""
    receivers, blockers = scene.members(prt_index)
    members = receivers + blockers
    shapes = tuple(world_shape(obj) for obj in members)
    boxes = np.stack([s.bbox() for s in shapes])
    materials = [r.shader.receiver(prt_index) for r in receivers]
    bounces = max(m.bounces for m in materials)
    sh_order = max(m.sh_order for m in materials)
    channels = 3 if any(m.spectral for m in materials) else 1
    blocker_rays = max(m.rays for m in materials)
    plans = []
    for k, obj in enumerate(members):
        material = obj.shader.material(prt_index)
        translucent = material.is_receiver and material.sss
        medium = sss.dipole_material(obj, material) if translucent else None
        kinds = []
        if bounces > 1 or (material.is_receiver and not material.tex_targets):
            kinds.append("vertex")
        if material.is_receiver and material.tex_targets:
            kinds.append("texel")
        self_free = bool(kinds) and is_self_occlusion_free(shapes[k].vertices, shapes[k].faces)
        others = np.delete(boxes, k, axis=0)
        sets = {}
        for kind in kinds:
            samples = (vertex_samples if kind == "vertex" else texel_samples)(obj, material)
            if self_free:
                traced = can_occlude(samples.positions, samples.normals, others)
            else:
                traced = np.ones(len(samples), dtype=bool)
            traced &= np.linalg.norm(samples.normals, axis=1) > 0.5  # undefined: zero transfer
            plan = _sample_plan(
                samples,
                traced,
                prt_index,
                obj.name if kind == "vertex" else f"{obj.name}/texels",
                shapes,
                sh_order if bounces > 1 else material.sh_order,
                material.rays if material.is_receiver else blocker_rays,
                seed,
                chunk_points,
                0.0 if medium is None else medium.eta,
            )
            sets[kind] = plan
        plans.append(MemberPlan(obj, material, sets, medium))
    plan = SimulationPlan(
        prt_index, shapes, plans, bounces, sh_order, channels, mm_per_unit=scene.mm_per_unit
    )
    if extra and any(m.subsurface is not None for m in plans):
        raise NotSupportedYetError(
            f"PRT {prt_index}: per-point transfer at extra samples (camera pixels) is not "
            "supported yet for SSS(1) receivers (the dipole sums over a member's own surface "
            "samples); use the baked transfer there"
        )
    for name, samples in (extra or {}).items():
        traced = np.linalg.norm(samples.normals, axis=1) > 0.5
        plan.extra[name] = _sample_plan(
            samples,
            traced,
            prt_index,
            name,
            shapes,
            sh_order,
            extra_rays or blocker_rays,
            seed,
            chunk_points,
        )
    return plan


def _sample_plan(
    samples, traced, prt_index, name, shapes, sh_order, rays, seed, chunk_points, eta=0.0
):
    """A :class:`SamplePlan` of ``samples`` with direct-pass units for the ``traced`` ones."""
    plan = SamplePlan(samples, traced)
    ids = np.flatnonzero(traced)
    for start in range(0, len(ids), chunk_points):
        chunk = ids[start : start + chunk_points]
        plan.rows.append(chunk)
        plan.units.append(
            SimulationUnit(
                prt_index=prt_index,
                receiver=name,
                shapes=shapes,
                positions=samples.positions[chunk],
                normals=samples.normals[chunk],
                offsets=samples.offsets[chunk],
                point_ids=samples.ids[chunk],
                sh_order=sh_order,
                rays=rays,
                seed=seed,
                eta=eta,
            )
        )
    return plan


Runner = Callable[[SimulationUnit], UnitResult]
Progress = Callable[[int], None]  # called with the number of points a unit just finished


def simulate(
    plan: SimulationPlan, run: Runner | None = None, progress: Progress | None = None
) -> tuple[dict[str, list[np.ndarray]], dict[str, int]]:
    """Run every pass of ``plan``.

    Returns, per receiver name (and per name of ``plan.extra``), the transfer of each pass at
    its target samples
    ``[(N, C, n²) float64, ...]`` with ρ multiplied in (C and n² as
    :meth:`SimulationPlan.channels_of` / :meth:`~SimulationPlan.order_of` say), and per receiver
    the number of rays its samples traced. ``run`` runs one unit (default: :func:`run_unit`).
    """
    run = run or run_unit
    rays: dict[str, int] = {m.obj.name: 0 for m in plan.members}

    def execute(member: MemberPlan | None, unit: SimulationUnit) -> np.ndarray:
        result = run(unit)
        name = unit.receiver if member is None else member.obj.name
        rays[name] = rays.get(name, 0) + result.rays_traced
        if progress is not None:
            progress(len(unit.point_ids))
        return result.values

    extra = [(None, name, sp) for name, sp in plan.extra.items()]
    work = [(m, kind, sp) for m in plan.members for kind, sp in m.sets.items()] + extra

    def finish(member: MemberPlan | None, sample_plan: SamplePlan, arriving, channels: int):
        """A pass's output from the light ``arriving`` at its samples (N, C or 1, n²): ρ times
        it, or for an SSS receiver the dipole's exit transfer tinted by ρ (the SS pass)."""
        samples = sample_plan.samples
        if member is None or member.subsurface is None:
            return albedo_channels(samples.albedo, channels)[:, :, None] * arriving
        exit_transfer = sss.scatter(
            member.obj, samples, arriving, member.subsurface, plan.mm_per_unit
        )
        return to_channels(albedo_channels(samples.albedo, 3)[:, :, None] * exit_transfer, channels)

    passes: dict[tuple[str, str], list[np.ndarray]] = {}
    for member, kind, sample_plan in work:
        order = plan.sh_order if member is None else plan.order_of(member)
        channels = plan.channels if member is None else plan.channels_of(member)
        key = ("", kind) if member is None else (member.obj.name, kind)
        visibility = direct_transfer(
            member, sample_plan, order, lambda unit, m=member: execute(m, unit)
        )
        passes[key] = [finish(member, sample_plan, visibility[:, None, :], channels)]

    for bounce in range(2, plan.bounces + 1):
        previous = np.concatenate(
            [
                _leaving(m, passes[(m.obj.name, "vertex")][-1]).reshape(
                    len(m.sets["vertex"].samples), -1
                )
                for m in plan.members
            ]
        ).astype(np.float32)
        for member, kind, sample_plan in work:
            key = ("", kind) if member is None else (member.obj.name, kind)
            gathered = np.zeros(passes[key][-1].shape)
            for unit, rows in sample_plan.chunks():
                values = execute(member, unit.with_pass(bounce, previous))
                gathered[rows] = values.reshape(len(unit.point_ids), plan.channels, -1)
            passes[key].append(finish(member, sample_plan, gathered, plan.channels))

    outputs = {m.obj.name: passes[(m.obj.name, m.target)] for m in plan.receivers}
    outputs.update({name: passes[("", name)] for name in plan.extra})
    return outputs, {m.obj.name: rays[m.obj.name] for m in plan.receivers}


def direct_transfer(
    member: MemberPlan | None,
    sample_plan: SamplePlan,
    order: int,
    run: Callable[[SimulationUnit], np.ndarray] | None = None,
) -> np.ndarray:
    """The direct pass at ``sample_plan``'s samples before ρ, ``(N, order**2)``: the visibility
    transfer, or for an SSS receiver the Fresnel-weighted irradiance transfer t_E. ``run``
    gives a unit's occluded estimate (default: :func:`run_unit` on this machine)."""
    run = run or (lambda unit: run_unit(unit).values)
    samples = sample_plan.samples
    occluded = np.zeros((len(samples), order * order))
    for unit, rows in sample_plan.chunks():
        occluded[rows] = run(unit)
    eta = None if member is None or member.subsurface is None else member.subsurface.eta
    return shadowed_transfer(samples.normals, occluded, order, eta)


def _leaving(member: MemberPlan, transfer: np.ndarray) -> np.ndarray:
    """The transfer of the light ``member`` sends to others in a bounce: its pass output, for
    an SSS receiver times the hemispherical mean of the outgoing Fresnel factor (the gather
    does not track the exit direction)."""
    if member.subsurface is None:
        return transfer
    return diffuse_transmittance(member.subsurface.eta) * transfer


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


def mitsuba_mesh(
    mi, name: str, vertices, faces, normals=None, texcoords=None, bsdf=None, emitter=None
):
    """A ``mi.Mesh`` from numpy arrays (copied into fresh Dr.Jit buffers), with an optional
    ``bsdf`` and ``emitter``; ``texcoords (V, 2)`` in Mitsuba's convention (v down)."""
    props = mi.Properties()
    if bsdf is not None:
        props["bsdf"] = bsdf
    if emitter is not None:
        props["emitter"] = emitter
    mesh = mi.Mesh(
        name,
        len(vertices),
        len(faces),
        props=props,
        has_vertex_normals=normals is not None,
        has_vertex_texcoords=texcoords is not None,
    )
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(np.ascontiguousarray(vertices, np.float32).ravel())
    params["faces"] = mi.UInt32(np.ascontiguousarray(faces, np.uint32).ravel())
    if normals is not None:
        params["vertex_normals"] = mi.Float(np.ascontiguousarray(normals, np.float32).ravel())
    if texcoords is not None:
        params["vertex_texcoords"] = mi.Float(np.ascontiguousarray(texcoords, np.float32).ravel())
    params.update()
    return mesh


def make_integrator(
    sh_order: int, rays: int, seed: int, sampling: str = "lattice", eta: float = 0.0
):
    from .backend import mitsuba

    mi = mitsuba()
    return mi.load_dict(
        {
            "type": "prt_transfer",
            "sh_order": sh_order,
            "rays": rays,
            "seed": seed,
            "sampling": sampling,
            "eta": float(eta),
        }
    )


def run_unit(unit: SimulationUnit) -> UnitResult:
    """Trace one unit on this machine."""
    integrator = make_integrator(unit.sh_order, unit.rays, unit.seed, eta=unit.eta)
    scene = _mitsuba_scene(unit.shapes)
    args = (scene, unit.positions, unit.normals, unit.point_ids, unit.offsets, unit.stream)
    if unit.bounce == 1:
        values = integrator.occluded_projection(*args)
    else:
        values = integrator.gather_bounce(*args, _bounce_surface(scene, unit))
    return UnitResult(values, integrator.rays_traced)


_SURFACE_CACHE: list = []  # [(scene, previous, surface)]: the last pass's device buffers


def _bounce_surface(scene, unit: SimulationUnit):
    """The device buffers a bounce gathers from, shared by the chunks of one pass. The cache
    holds the scene and the previous-pass array themselves and matches them by identity (an
    ``id()`` key could be reused by a later pass's array once the earlier one is freed)."""
    from mitsuba_plugins.prt_transfer import BounceSurface

    if _SURFACE_CACHE and _SURFACE_CACHE[0][0] is scene and _SURFACE_CACHE[0][1] is unit.previous:
        return _SURFACE_CACHE[0][2]
    counts = [len(s.vertices) for s in unit.shapes]
    vertex_start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    face_start = np.concatenate([[0], np.cumsum([len(s.faces) for s in unit.shapes])[:-1]])
    surface = BounceSurface(
        scene,
        [f"shape{k}" for k in range(len(unit.shapes))],
        np.concatenate([s.vertices for s in unit.shapes]),
        np.concatenate([s.faces + v0 for s, v0 in zip(unit.shapes, vertex_start, strict=True)]),
        face_start,
        unit.previous,
    )
    _SURFACE_CACHE[:] = [(scene, unit.previous, surface)]
    return surface
