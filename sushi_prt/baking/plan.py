"""Simulation planning: which samples of which members trace which rays, cut into units.

For each PRT material index the receivers and blockers of that index form one *simulation*:
every shape in it can occlude every receiver sample (receivers shadow each other and
themselves; blockers only cast shadows). A member's samples are its vertices in world space, or
the texels of its UV layout with ``TexTargets`` (:mod:`sushi_prt.surface.samples`).

A plan is made from a resolved simulation (:mod:`sushi_prt.baking.resolve`, where every input is
loaded and checked): :func:`plan_resolved`; :func:`plan_simulation` resolves a scene's index
first.

Work a scene doesn't need is skipped before any ray is traced: a sample none of whose possible
occluders reaches above its tangent plane (and whose own mesh cannot shadow itself, e.g. a
convex receiver) gets the exact analytic transfer; an ``SSSModel(walk)`` receiver's samples
are all traced (random-walk units, :mod:`sushi_prt.sss.walk`: no analytic part).

A unit covers at most ``chunk_points`` samples (:data:`DEFAULT_CHUNK_POINTS`) and
:data:`UNIT_RAYS` rays; how samples are cut into units changes no number.

Public names: :data:`DEFAULT_CHUNK_POINTS`, :data:`UNIT_RAYS`, :class:`SamplePlan`,
:class:`MemberPlan`, :class:`SimulationPlan`, :func:`plan_simulation`, :func:`plan_resolved`.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np

from ..base.errors import NotSupportedYetError
from ..base.materials import DipoleMaterial
from ..base.mesh import can_occlude, is_self_occlusion_free
from ..base.mitsuba_scene import Shape
from ..config.header import PrtMaterial
from ..config.scene import Scene, SceneObject, world_shape
from ..sss.walk import medium_coefficients
from ..surface.samples import SurfaceSamples, texel_samples, vertex_samples
from .resolve import ResolvedMember, ResolvedSimulation, resolve_simulation
from .units import SimulationUnit

__all__ = [
    "DEFAULT_CHUNK_POINTS",
    "MemberPlan",
    "SamplePlan",
    "SimulationPlan",
    "UNIT_RAYS",
    "plan_resolved",
    "plan_simulation",
]

DEFAULT_CHUNK_POINTS = 32768
# Rays per unit at most (32768 points × 4096 rays): a unit is also what a killed bake loses
# (:mod:`sushi_prt.baking.journal`), about 10 s of direct pass at 12 Mrays/s and a minute of
# an SHOrder(6) Spectral(1) bounce; receivers with more rays get fewer points per unit.
UNIT_RAYS = 2**27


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
    """One shape of a simulation (``resolved``) and its sample sets.

    ``sets["vertex"]`` (vertex targets, and every member when bounces are gathered) and
    ``sets["texel"]`` (receivers with TexTargets), as ``resolved.kinds`` says.
    """

    resolved: ResolvedMember
    sets: dict[str, SamplePlan]

    @property
    def obj(self) -> SceneObject:
        return self.resolved.obj

    @property
    def material(self) -> PrtMaterial:
        """Its PRT material of this index (receiver or blocker)."""
        return self.resolved.material

    @property
    def subsurface(self) -> DipoleMaterial | None:
        """SSS(1) receivers: the medium's coefficients."""
        return self.resolved.medium

    @property
    def walks(self) -> bool:
        """An SSS(1) receiver whose light is followed by random walks (``SSSModel(walk)``, or
        ``auto`` resolved to it): its units give the exit transfer in every pass."""
        return self.resolved.sss_model == "walk"

    @property
    def is_receiver(self) -> bool:
        return self.material.is_receiver

    @property
    def target(self) -> str:
        """Where the output goes: ``"texel"`` with TexTargets, else ``"vertex"``."""
        return self.resolved.target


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
    resolved: ResolvedSimulation | None = None  # what it was planned from (its key: .key)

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


def plan_simulation(
    scene: Scene,
    prt_index: int,
    seed: int = 0,
    chunk_points: int = DEFAULT_CHUNK_POINTS,
    extra: dict[str, SurfaceSamples] | None = None,
    extra_rays: int | None = None,
) -> SimulationPlan:
    """Resolve ``prt_index`` of ``scene`` (:func:`~sushi_prt.baking.resolve.resolve_simulation`,
    raising input errors before any ray is traced) and plan it (:func:`plan_resolved`)."""
    resolved = resolve_simulation(scene, prt_index, seed)
    return plan_resolved(resolved, chunk_points, extra, extra_rays)


def plan_resolved(
    simulation: ResolvedSimulation,
    chunk_points: int = DEFAULT_CHUNK_POINTS,
    extra: dict[str, SurfaceSamples] | None = None,
    extra_rays: int | None = None,
) -> SimulationPlan:
    """Take the surface samples of a resolved simulation's members, find the samples that need
    rays, and cut those into units.

    ``extra`` sample sets not tied to a member (e.g. the primary hits of camera pixels) are
    simulated like a receiver with the simulation's order, channels and bounces, with
    ``extra_rays`` rays (default: the largest receiver's)."""
    prt_index, seed = simulation.prt_index, simulation.seed
    bounces, sh_order = simulation.bounces, simulation.sh_order
    blocker_rays = simulation.blocker_rays
    shapes = tuple(world_shape(m.obj) for m in simulation.members)
    boxes = np.stack([s.bbox() for s in shapes])
    plans = []
    for k, member in enumerate(simulation.members):
        obj, material, medium = member.obj, member.material, member.medium
        kinds = member.kinds
        walk = None  # a random-walk receiver: (its shape, σs' and σa per scene unit)
        if member.sss_model == "walk":
            walk = (k, *medium_coefficients(medium, simulation.mm_per_unit))
        # a walk's exit transfer has no analytic part: every sample is traced
        self_free = (
            bool(kinds)
            and walk is None
            and is_self_occlusion_free(shapes[k].vertices, shapes[k].faces)
        )
        others = np.delete(boxes, k, axis=0)
        sets = {}
        for kind in kinds:
            sampler = vertex_samples if kind == "vertex" else texel_samples
            samples = sampler(obj, material, member.surface)
            if self_free:
                traced = can_occlude(samples.positions, samples.normals, others)
            else:
                traced = np.ones(len(samples), dtype=bool)
            traced &= np.linalg.norm(samples.normals, axis=1) > 0.5  # undefined: zero transfer
            sets[kind] = _sample_plan(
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
                material.is_receiver and material.adaptive_rays,
                walk,
            )
        plans.append(MemberPlan(member, sets))
    plan = SimulationPlan(
        prt_index,
        shapes,
        plans,
        bounces,
        sh_order,
        simulation.channels,
        mm_per_unit=simulation.mm_per_unit,
        resolved=simulation,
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
    samples,
    traced,
    prt_index,
    name,
    shapes,
    sh_order,
    rays,
    seed,
    chunk_points,
    eta=0.0,
    adaptive=False,
    walk=None,
):
    """A :class:`SamplePlan` of ``samples`` with direct-pass units for the ``traced`` ones.

    A chunk of consecutive samples (every one traced) gives its unit views of the sample
    arrays, not copies: a million samples are not held twice."""
    plan = SamplePlan(samples, traced)
    ids = np.flatnonzero(traced)
    step = max(1, min(chunk_points, UNIT_RAYS // max(rays, 1)))
    for start in range(0, len(ids), step):
        chunk = ids[start : start + step]
        plan.rows.append(chunk)
        if chunk[-1] - chunk[0] + 1 == len(chunk):
            chunk = slice(int(chunk[0]), int(chunk[-1]) + 1)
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
                adaptive=adaptive,
                **_walk_fields(walk),
            )
        )
    return plan


def _walk_fields(walk) -> dict:
    """A random-walk unit's fields (:class:`SimulationUnit`) from ``(shape, σs', σa)``, or none."""
    if walk is None:
        return {}
    medium, sigma_s, sigma_a = walk
    return {"walk_medium": medium, "walk_sigma_s": sigma_s, "walk_sigma_a": sigma_a}
