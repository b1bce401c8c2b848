"""Volumetric random-walk subsurface transfer: light followed inside a receiver's closed mesh.

For small and thin objects no diffusion profile is reliable (the dipole assumes a semi-infinite
medium); this stage follows light through the medium as Mitsuba's ``volpath`` does
(:mod:`sushi_prt.validate.volpath`): a homogeneous medium of extinction σt = σs' + σa with an
isotropic phase function and scattering σs = σs' (the same scale trick), inside a smooth
dielectric boundary of relative index η = ``eta`` (medium / outside) — the receiver's own mesh,
closed and facing outward, flat-shaded.

What the transfer means. An SSS receiver's exit radiance is F_t(η, n·ω_o) · L·T(x) (the runtime
and the report apply the outgoing Fresnel factor; view-independent outputs use its
cosine-weighted mean, :func:`sushi_prt.sh.transfer.diffuse_transmittance`). Here, for a walk
started at x just inside the surface in direction d (into the medium), the radiance arriving at x
from inside along −d, divided by η², is estimated by following d backwards to the light:

- free flight with σt (channels are traced separately, each with a grey medium, as ``volpath``
  with ``split_channels``: one walk per lane per channel);
- at a scattering event the walk's weight is multiplied by α' = σs'/σt and it continues in a
  uniformly random direction (isotropic phase);
- at the boundary (the ray meets the receiver's mesh from inside) it is reflected with
  probability R = 1 − F_t(η, cos) (always under total internal reflection), else it leaves in
  the refracted direction ω and adds weight · Y(ω) · V(ω) to the transfer and ends; V is a shadow
  ray to the distant sphere against every shape of the simulation (blockers, other receivers,
  the receiver itself). With ``previous`` (a bounce) the exit ray gathers the previous pass at
  its hit instead (front faces, barycentric interpolation, as a diffuse bounce gathers;
  :meth:`mitsuba_plugins.prt_transfer.PrtTransferIntegrator.gather_bounce`).

So T(x, d) = E[ Π α' · Y(ω_exit) V(ω_exit) ] (the η² of entering and leaving cancel). A closed
non-absorbing medium under L ≡ 1 gives L·T = 1 on every walk (a zero-variance furnace test).
Start directions: given ones (the refracted view ray: an exact per-pixel comparison with
``volpath``), or, for the view-independent bake, the refractions of cosine-distributed outside
views: cosine-distributed inside the cone the boundary lets out (sin²θ_i = sin²θ_o / η², so
sin θ_i <= 1/η; a rank-1 lattice with a per-point shift, as the direct pass's rays). Directions
past the critical angle never reach a viewer: starting walks there (a cosine over the whole
inner hemisphere) begins them along the surface, where they escape before they are absorbed, and
made the 12 mm skin1 ball 5-20 % brighter than ``volpath`` at normal view (measured, black
ground, constant sky), where the cone's walks are 3-6 % brighter (the normal view is the darkest).

Termination. Below a weight of :data:`RR_WEIGHT` a walk survives each scattering event with
probability weight / RR_WEIGHT and then carries RR_WEIGHT (unbiased Russian roulette; weights
stay in [0, 1]); after ``max_events`` events (scattering and boundary) a walk is cut and its
weight counted in :attr:`WalkStatistics.truncated_weight` (the bias bound: the transfer's
L ≡ 1 value is low by at most that fraction). A walk whose ray leaves the mesh without meeting
it from inside (rounding at a grazing hit) ends with weight 0 and is counted in
:attr:`WalkStatistics.lost`. No NaN or Inf can reach the result (checked).

Kernel layout (Dr.Jit, one symbolic loop): 16 lanes per (point, channel) — one Embree packet —
each lane runs walks k = 16 i + lane one after another in the same loop (a walk that ends starts
the next at once, so lanes stay busy however long single walks are), accumulating Y(ω) in
float64 registers; the 16 lanes are summed with ``dr.block_sum``. Random numbers are hashed from
(seed, stream, point id, channel, walk, event) (TEA), so a point's result is the same bytes
whatever the chunking. Rays are traced in coordinates centred on the medium's bounding box, and
ray origins are offset by :data:`mitsuba_plugins.prt_transfer.ORIGIN_OFFSET` of the largest
coordinate (not Mitsuba's absolute spawn offset, which is a large part of a mean free path in a
scene in metres).

Cost grows with the number of events per walk, ~ 1/(1 − α') in a large medium (marble:
α' ≈ 0.999): :data:`sushi_prt.sss.walk.choose_model`'s ``auto`` keeps walks to thin objects.

Public names: :data:`MAX_EVENTS`, :data:`RR_WEIGHT`, :class:`WalkStatistics`,
:class:`WalkResult`, :func:`walk_transfer`, :func:`medium_coefficients`, :func:`check_medium`.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..base.errors import InputError
from ..base.materials import DipoleMaterial
from ..base.mesh import closed_mesh_problem, face_normals, signed_volume
from ..base.mitsuba_scene import Shape

__all__ = [
    "AUTO_THIN_CHORDS",
    "MAX_EVENTS",
    "RR_WEIGHT",
    "THICK_MODEL",
    "ModelChoice",
    "choose_model",
    "WalkResult",
    "WalkStatistics",
    "check_medium",
    "medium_coefficients",
    "walk_transfer",
]

log = logging.getLogger(__name__)

MAX_EVENTS = 1 << 16  # events (scattering + boundary) after which a walk is cut (counted)
RR_WEIGHT = 0.25  # below this weight, Russian roulette at each scattering event
LANES = 16  # lanes per (point, channel): one Embree packet
_TEA_ROUNDS = 8  # rounds of the per-event hash (TEA passes randomness tests from 8 rounds)

# SSSModel(auto): the model of objects that are not thin: the tabulated semi-infinite profile
# (sushi_prt.sss.tabulated), which matches volpath on thick slabs within 1 %. One name, so that
# switching auto's thick objects to another profile is this line.
THICK_MODEL = "tabulated"
# SSSModel(auto) walks an object whose mean chord 4V/A (Cauchy's formula: the mean length of
# random straight lines through a convex body) is below this many diffusion lengths ℓd = 1/σtr of
# its slowest channel (the largest ℓd). Light diffusing to depth z falls as e^{-z/ℓd}: at
# 4 ℓd the far side receives e^{-4} ≈ 2 % of what the semi-infinite profile assumes stays in,
# and light does cross thinner objects (the 12 mm skin1 ball: 8 mm = 2.2 ℓd, dipole 58 % off).
AUTO_THIN_CHORDS = 4.0


@dataclass(frozen=True)
class WalkStatistics:
    """What the walks of one :func:`walk_transfer` call did, over all points and channels.

    ``walks`` walks traced (points × channels × walks per sample); ``events`` scattering and
    boundary events in all; ``exits`` walks that left through the boundary; ``truncated_weight``
    the summed weight of walks cut at ``max_events`` divided by ``walks`` (the largest fraction of
    the L ≡ 1 transfer lost to the cap); ``lost`` rays that left the mesh through a crack
    (rounding) and were traced again from a nudged origin."""

    walks: int
    events: int
    exits: int
    truncated_weight: float
    lost: int

    @property
    def events_per_walk(self) -> float:
        return self.events / max(self.walks, 1)

    def to_array(self) -> np.ndarray:
        """``(walks, events, exits, truncated_weight, lost)`` float64, as a unit's result ships
        them (:class:`sushi_prt.baking.units.UnitResult`)."""
        fields = (self.walks, self.events, self.exits, self.truncated_weight, self.lost)
        return np.array(fields, np.float64)

    @classmethod
    def from_array(cls, values) -> WalkStatistics:
        walks, events, exits, truncated, lost = (float(v) for v in values)
        return cls(int(walks), int(events), int(exits), truncated, int(lost))

    def __add__(self, other: WalkStatistics) -> WalkStatistics:
        total = self.walks + other.walks
        truncated = (
            self.truncated_weight * self.walks + other.truncated_weight * other.walks
        ) / max(total, 1)
        return WalkStatistics(
            total,
            self.events + other.events,
            self.exits + other.exits,
            truncated,
            self.lost + other.lost,
        )


EMPTY_STATISTICS = WalkStatistics(0, 0, 0, 0.0, 0)


@dataclass(frozen=True, eq=False)
class WalkResult:
    """``transfer (P, C, n²) float64`` (module docstring: L_o = F_t(η, n·ω_o) L·T), and the
    :class:`WalkStatistics`."""

    transfer: np.ndarray
    statistics: WalkStatistics


@dataclass(frozen=True)
class ModelChoice:
    """What ``SSSModel(auto)`` chose for one object: ``model`` ("walk" or :data:`THICK_MODEL`),
    its mean chord 4V/A and slowest diffusion length ℓd (mm), and why (a sentence)."""

    model: str
    chord_mm: float
    diffusion_length_mm: float
    reason: str


def choose_model(shape: Shape, material: DipoleMaterial, mm_per_unit: float) -> ModelChoice:
    """``SSSModel(auto)`` for one object (world-space ``shape``, ``material`` per mm): walks
    where the mean chord 4V/A < :data:`AUTO_THIN_CHORDS` · ℓd (ℓd = 1/σtr of the slowest
    channel; a channel without absorption has ℓd = ∞), else :data:`THICK_MODEL`; a mesh that
    cannot bound a medium (not closed, inside out) gets :data:`THICK_MODEL` (the profile needs
    no volume)."""
    sigma_tr = float(np.min(material.sigma_tr))
    length = np.inf if sigma_tr <= 0 else 1.0 / sigma_tr
    problem = closed_mesh_problem(shape.vertices, shape.faces)
    if problem is not None:
        return ModelChoice(THICK_MODEL, np.nan, length, f"no walks: the mesh {problem}")
    area = 0.5 * np.linalg.norm(face_normals(shape.vertices, shape.faces), axis=1)
    chord = 4.0 * signed_volume(shape.vertices, shape.faces) / float(area.sum()) * mm_per_unit
    thin = chord < AUTO_THIN_CHORDS * length
    model = "walk" if thin else THICK_MODEL
    relation = "<" if thin else ">="
    return ModelChoice(
        model,
        chord,
        length,
        f"mean chord 4V/A = {chord:.3g} mm {relation} {AUTO_THIN_CHORDS:g} x diffusion length "
        f"{length:.3g} mm: {'thin' if thin else 'thick'}, {model}",
    )


def medium_coefficients(
    material: DipoleMaterial, mm_per_unit: float
) -> tuple[np.ndarray, np.ndarray]:
    """``(σs', σa)`` per scene unit ``(3,)`` of ``material`` (per mm) in a scene of
    ``mm_per_unit`` mm per unit."""
    scale = float(mm_per_unit)
    return material.sigma_s_prime * scale, material.sigma_a * scale


def check_medium(name: str, shape: Shape, sigma_s: np.ndarray, sigma_a: np.ndarray) -> None:
    """Raise :class:`InputError` naming object ``name`` unless ``shape`` can bound a medium
    (:func:`sushi_prt.base.mesh.closed_mesh_problem`) and the coefficients are finite,
    σs' >= 0, σa >= 0 and σt = σs' + σa > 0 in every channel (a walk in a medium with σt = 0
    would fly straight through it: not a medium)."""
    sigma_s = np.asarray(sigma_s, dtype=np.float64)
    sigma_a = np.asarray(sigma_a, dtype=np.float64)
    if sigma_s.shape != sigma_a.shape or sigma_s.ndim != 1 or len(sigma_s) < 1:
        raise InputError(
            f"object {name!r}: σs' and σa must be per channel (C,), got {sigma_s.shape} "
            f"and {sigma_a.shape}"
        )
    if not (np.all(np.isfinite(sigma_s)) and np.all(np.isfinite(sigma_a))):
        raise InputError(f"object {name!r}: non-finite medium coefficients {sigma_s}, {sigma_a}")
    if np.any(sigma_s < 0) or np.any(sigma_a < 0):
        raise InputError(f"object {name!r}: σs' {sigma_s} and σa {sigma_a} must be >= 0")
    if np.any(sigma_s + sigma_a <= 0):
        channels = np.flatnonzero(sigma_s + sigma_a <= 0).tolist()
        raise InputError(
            f"object {name!r}: the medium has σt = σs' + σa = 0 in channel(s) {channels}: "
            "nothing for a random walk to scatter or absorb (give ScatteringCoef or "
            "AbsorptionCoef > 0)"
        )
    problem = closed_mesh_problem(shape.vertices, shape.faces)
    if problem is not None:
        raise InputError(
            f"object {name!r}: a random-walk (SSSModel(walk)) receiver's mesh must be closed "
            f"with outward-facing triangles: {problem}"
        )


def walk_transfer(
    shapes: Sequence[Shape],
    medium: int,
    positions: np.ndarray,
    normals: np.ndarray,
    *,
    sigma_s: np.ndarray | None = None,
    sigma_a: np.ndarray | None = None,
    material: DipoleMaterial | None = None,
    mm_per_unit: float = 1.0,
    eta: float | None = None,
    sh_order: int = 3,
    walks: int = 256,
    seed: int = 0,
    directions: np.ndarray | None = None,
    previous: np.ndarray | None = None,
    point_ids: np.ndarray | None = None,
    stream: int = 0,
    offsets: np.ndarray | None = None,
    max_events: int = MAX_EVENTS,
    launch_budget_mb: int = 256,
    check: bool = True,
) -> WalkResult:
    """Random-walk transfer at surface samples of ``shapes[medium]`` (module docstring).

    ===================  ====================================================================
    Argument             Meaning
    ===================  ====================================================================
    ``shapes``           every shape of the simulation, world space (occluders of exit rays)
    ``medium``           index in ``shapes`` of the translucent receiver (closed, outward)
    ``positions``        ``(P, 3)`` sample positions on its surface, world space
    ``normals``          ``(P, 3)`` their outward unit normals
    ``sigma_s, sigma_a`` σs', σa per scene unit ``(C,)`` (C channels, traced separately), or
    ``material``         a :class:`DipoleMaterial` (per mm) with ``mm_per_unit``
    ``eta``              boundary index (medium / outside); default ``material.eta``
    ``sh_order``         SH order n of the transfer (n² coefficients), 1..9
    ``walks``            walks per sample per channel, >= 1
    ``seed``, ``stream`` the random numbers (with ``point_ids``, default 0..P−1)
    ``directions``       ``(P, 3)`` start directions into the medium (d·n < 0), e.g. the
                         refracted view ray; default: the refractions of cosine-distributed
                         views (module docstring)
    ``previous``         a bounce: the previous pass ``(ΣV, C'·n²)`` at every vertex of every
                         shape in shape order (C' = C or 1); the exit rays gather it
    ``offsets``          ``(P,)`` extra inward lift of the start points (default 0)
    ``max_events``       events after which a walk is cut (its weight counted)
    ===================  ====================================================================

    Returns a :class:`WalkResult`: ``transfer (P, C, n²) float64`` — L_o(x, ω_o) =
    F_t(η, n·ω_o) · L·T (with ``directions``: T for that view only) — and statistics.
    Raises ``ValueError`` (:class:`InputError` for the medium, naming the shape) on bad input."""
    shapes = tuple(shapes)
    if not isinstance(medium, (int, np.integer)) or not 0 <= medium < len(shapes):
        raise ValueError(f"walk_transfer: medium must index shapes (0..{len(shapes) - 1})")
    medium = int(medium)
    if material is not None:
        if sigma_s is not None or sigma_a is not None:
            raise ValueError("walk_transfer: give either material or sigma_s and sigma_a")
        sigma_s, sigma_a = medium_coefficients(material, mm_per_unit)
        eta = material.eta if eta is None else eta
    if sigma_s is None or sigma_a is None or eta is None:
        raise ValueError("walk_transfer: needs sigma_s, sigma_a and eta (or a material)")
    sigma_s = np.atleast_1d(np.asarray(sigma_s, dtype=np.float64))
    sigma_a = np.atleast_1d(np.asarray(sigma_a, dtype=np.float64))
    if check:
        check_medium(shapes[medium].name, shapes[medium], sigma_s, sigma_a)
    eta = float(eta)
    if not (np.isfinite(eta) and 0 < eta < 1e3):
        raise ValueError(f"walk_transfer: eta must be finite and > 0, got {eta}")
    positions = np.asarray(positions, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    count = len(positions)
    if positions.ndim != 2 or positions.shape[1] != 3 or normals.shape != positions.shape:
        raise ValueError(
            f"walk_transfer: positions and normals must both be (P, 3), got {positions.shape} "
            f"and {normals.shape}"
        )
    if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(normals))):
        raise ValueError("walk_transfer: positions and normals must be finite")
    length = np.linalg.norm(normals, axis=1)
    if np.any(np.abs(length - 1.0) > 1e-3):
        raise ValueError("walk_transfer: normals must be unit vectors")
    for name, value, lo, hi in (
        ("sh_order", sh_order, 1, 9),
        ("walks", walks, 1, 2**24),
        ("max_events", max_events, 1, 2**31),
        ("seed", seed, 0, 2**32 - 1),
    ):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ValueError(f"walk_transfer: {name} must be an integer, got {value!r}")
        if not lo <= value <= hi:
            raise ValueError(f"walk_transfer: {name} must be in [{lo}, {hi}], got {value}")
    if directions is not None:
        directions = np.asarray(directions, dtype=np.float64)
        if directions.shape != positions.shape or not np.all(np.isfinite(directions)):
            raise ValueError("walk_transfer: directions must be finite (P, 3)")
        directions = directions / np.linalg.norm(directions, axis=1, keepdims=True)
        if np.any(np.sum(directions * normals, axis=1) >= 0):
            raise ValueError("walk_transfer: start directions must point into the medium (d·n < 0)")
    channels, n2 = len(sigma_s), sh_order * sh_order
    if previous is not None:
        previous = np.asarray(previous, dtype=np.float32)
        vertices = sum(len(s.vertices) for s in shapes)
        if (
            previous.ndim != 2
            or previous.shape[0] != vertices
            or (previous.shape[1] not in (n2, channels * n2))
        ):
            raise ValueError(
                f"walk_transfer: previous must be (ΣV = {vertices}, {n2} or {channels * n2}), "
                f"got {previous.shape}"
            )
        if not np.all(np.isfinite(previous)):
            raise ValueError("walk_transfer: previous pass is not finite")
    point_ids = np.arange(count) if point_ids is None else np.asarray(point_ids)
    offsets = np.zeros(count) if offsets is None else np.asarray(offsets, dtype=np.float64)

    out = np.zeros((count, channels, n2))
    stats = EMPTY_STATISTICS
    if count == 0:
        return WalkResult(out, stats)
    kernel = _WalkKernel(shapes, medium, sh_order, previous)
    per_point = channels * LANES * (n2 * 8 + 128)
    step = max(64, (int(launch_budget_mb) << 20) // per_point)
    key = _walk_key(int(seed), int(stream))
    for start in range(0, count, step):
        span = slice(start, min(count, start + step))
        sums, part = kernel.launch(
            positions[span],
            normals[span],
            None if directions is None else directions[span],
            point_ids[span],
            offsets[span],
            sigma_s + sigma_a,
            np.divide(sigma_s, sigma_s + sigma_a),
            eta,
            int(walks),
            int(max_events),
            key,
        )
        out[span] = sums / walks
        stats = stats + part
    if not np.all(np.isfinite(out)):
        raise RuntimeError(f"walk_transfer: non-finite transfer for {shapes[medium].name!r}")
    return WalkResult(out, stats)


# ---- the kernel ----------------------------------------------------------------------------


class _WalkKernel:
    """The Mitsuba scenes (centred coordinates) and device buffers of one simulation, and the
    launch of the walk loop over a chunk of points."""

    def __init__(self, shapes: tuple[Shape, ...], medium: int, sh_order: int, previous):
        from mitsuba_plugins import prt_transfer as pt

        self.pt = pt
        self.mi = pt.mi
        self.sh_order = sh_order
        box = shapes[medium].bbox()
        self.centre = 0.5 * (box[0] + box[1])
        self.interior, self.outside = _scenes(shapes, medium, self.centre)
        self.surface = None
        self.previous_channels = 0
        if previous is not None:
            counts = [len(s.vertices) for s in shapes]
            vertex_start = np.concatenate([[0], np.cumsum(counts)[:-1]])
            face_start = np.concatenate([[0], np.cumsum([len(s.faces) for s in shapes])[:-1]])
            self.surface = pt.BounceSurface(
                self.outside,
                [f"shape{k}" for k in range(len(shapes))],
                np.concatenate([s.vertices - self.centre for s in shapes]),
                np.concatenate([s.faces + v0 for s, v0 in zip(shapes, vertex_start, strict=True)]),
                face_start,
                previous,
            )
            self.previous_channels = previous.shape[1] // (sh_order * sh_order)
            self.row_width = self.surface.row_packets * self.surface.packet

    def launch(
        self,
        positions,
        normals,
        directions,
        point_ids,
        offsets,
        sigma_t,
        albedo,
        eta,
        walks,
        max_events,
        key,
    ):
        mi, pt = self.mi, self.pt
        import drjit as dr

        local = positions - self.centre
        scale = float(np.abs(local).max()) + float(np.abs(offsets).max())
        channels = len(sigma_t)
        inputs = _Inputs(
            position=pt._device_vector(mi.Point3f, local),
            normal=pt._device_vector(mi.Vector3f, normals),
            direction=None if directions is None else pt._device_vector(mi.Vector3f, directions),
            point_id=pt._device_array(mi.UInt32, np.asarray(point_ids, dtype=np.uint32)),
            lift=pt._device_array(mi.Float, np.asarray(offsets, dtype=np.float32)),
            sigma_t=pt._device_array(mi.Float, np.asarray(sigma_t, dtype=np.float32)),
            albedo=pt._device_array(mi.Float, np.asarray(albedo, dtype=np.float32)),
            eta=dr.opaque(mi.Float, eta),
            walks=dr.opaque(mi.UInt32, walks),
            max_events=dr.opaque(mi.UInt32, max_events),
            key=dr.opaque(mi.UInt32, key),
            epsilon=dr.opaque(mi.Float, pt.ORIGIN_OFFSET * max(scale, 1e-30)),
            cone=dr.opaque(mi.Float, min(1.0, 1.0 / (eta * eta))),
            channels=channels,
        )
        acc, events, exits, truncated, lost = self._loop(inputs)
        sums = [dr.block_sum(a, LANES) for a in acc]
        totals = [dr.block_sum(x, LANES) for x in (events, exits, truncated, lost)]
        dr.eval(sums, totals)
        count = len(positions)
        values = np.stack([np.asarray(s, dtype=np.float64) for s in sums], axis=1)
        values = values.reshape(count, channels, -1)
        events, exits, truncated, lost = (np.asarray(t, dtype=np.float64) for t in totals)
        n_walks = count * channels * walks
        stats = WalkStatistics(
            n_walks,
            int(events.sum()),
            int(exits.sum()),
            float(truncated.sum()) / n_walks,
            int(lost.sum()),
        )
        return values, stats

    def _loop(self, inp: _Inputs):
        mi, pt = self.mi, self.pt
        import drjit as dr

        return _walk_loop(mi, dr, pt, self, inp)


@dataclass(frozen=True, eq=False)
class _Inputs:
    position: object
    normal: object
    direction: object | None
    point_id: object
    lift: object
    sigma_t: object
    albedo: object
    eta: object
    walks: object
    max_events: object
    key: object
    epsilon: object
    cone: object  # sin² of the exit cone's half-angle inside: min(1, 1/η²)
    channels: int


def _walk_loop(mi, dr, pt, kernel: _WalkKernel, inp: _Inputs):
    """The symbolic loop (module docstring, "Kernel layout"); returns per-lane accumulators
    ``[n² Float64]`` and per-lane events, exits, truncated weight, lost walks."""
    Float64 = mi.Float64  # noqa: N806
    n2 = kernel.sh_order**2
    gather = kernel.surface is not None
    channels = inp.channels

    # ---- lanes: 16 per (point, channel) -------------------------------------------------------
    lane = dr.arange(mi.UInt32, dr.width(inp.point_id) * channels * LANES)
    group = lane // LANES  # point · C + channel
    sub = lane % LANES
    point = group // channels
    channel = group % channels
    x = dr.gather(mi.Point3f, inp.position, point)
    n = dr.gather(mi.Vector3f, inp.normal, point)
    pid = dr.gather(mi.UInt32, inp.point_id, point)
    sigma_t = dr.gather(mi.Float, inp.sigma_t, channel)
    albedo = dr.gather(mi.Float, inp.albedo, channel)
    eps = inp.epsilon
    start = x - n * (dr.gather(mi.Float, inp.lift, point) + eps)
    base = mi.sample_tea_32(pid, inp.key ^ (channel * 0x9E3779B9), 6)[0]  # per (point, channel)
    shift_u = mi.sample_tea_float32(base, 0x68E31DA4, 6)
    shift_v = mi.sample_tea_32(base, 0xB5297A4D, 6)[0]
    inward = mi.Frame3f(-n)
    fixed = None if inp.direction is None else dr.gather(mi.Vector3f, inp.direction, point)
    inv_walks = dr.rcp(mi.Float(inp.walks))
    column = channel if kernel.previous_channels > 1 else mi.UInt32(0)

    def start_direction(k):
        if fixed is not None:
            return mi.Vector3f(fixed)
        u = dr.fma(mi.Float(k) + 0.5, inv_walks, shift_u)
        u = u - dr.floor(u)
        v = mi.Float((k * pt._GOLDEN_U32 + shift_v) >> 8) * (1.0 / 16777216.0)
        # the refraction of a cosine-distributed outside view: sin²θ_i = sin²θ_o / η² (module
        # docstring), i.e. cosine-distributed inside the cone the boundary lets out
        return inward.to_world(pt._cosine_hemisphere(u * inp.cone, v))

    def uniform(seed, counter):
        a, b = mi.sample_tea_32(seed, counter, _TEA_ROUNDS)
        to_unit = 1.0 / 16777216.0
        return mi.Float(a >> 8) * to_unit, mi.Float(b >> 8) * to_unit

    # ---- loop state -----------------------------------------------------------------------
    k = mi.UInt32(sub)  # this lane's walk (walks k = 16 i + sub of its point and channel)
    walk_seed = mi.sample_tea_32(base, k, 6)[0]  # the current walk's random numbers
    o = mi.Point3f(start)  # the current walk's next ray origin
    d = start_direction(k)  # and direction
    weight = mi.Float(1.0)  # product of albedos (Russian roulette keeps it <= 1)
    event = mi.UInt32(0)  # events of the current walk
    acc = [Float64(0.0) for _ in range(n2)]  # Σ over this lane's walks of weight · Y(ω) V(ω)
    events = Float64(0.0)  # statistics: events, exits, truncated weight, lost walks
    exits = Float64(0.0)
    truncated = Float64(0.0)
    lost = Float64(0.0)

    state = (k, walk_seed, o, d, weight, event, acc, events, exits, truncated, lost)

    def cond(k, walk_seed, o, d, weight, event, acc, events, exits, truncated, lost):
        return k < inp.walks

    def body(k, walk_seed, o, d, weight, event, acc, events, exits, truncated, lost):
        u_flight, u_choice = uniform(walk_seed, event * 2)
        u_dir1, u_dir2 = uniform(walk_seed, event * 2 + 1)
        ray = mi.Ray3f(o, d)
        si = kernel.interior.ray_intersect(ray, mi.RayFlags.Minimal, False)
        hit = si.is_valid()
        distance = -dr.log(1.0 - u_flight) / sigma_t
        scatter = hit & (distance < si.t)
        boundary = hit & ~scatter
        cos_out = dr.dot(d, si.n)  # > 0: meeting the outward-facing mesh from inside
        bad = ~hit | (boundary & (cos_out <= 0.0))
        boundary &= ~bad
        # ---- scattering: weight α', a new isotropic direction, Russian roulette ----------
        scattered_weight = weight * albedo
        roulette = scatter & (scattered_weight < RR_WEIGHT)
        survive = ~roulette | (u_choice * RR_WEIGHT < scattered_weight)
        absorbed = scatter & ~survive
        new_weight = dr.select(roulette, RR_WEIGHT, scattered_weight)
        iso = mi.warp.square_to_uniform_sphere(mi.Point2f(u_dir1, u_dir2))
        # ---- boundary: reflect with probability F, else leave refracted --------------------
        fresnel, cos_t, _, eta_ti = mi.fresnel(-cos_out, inp.eta)
        reflect = boundary & (u_choice < fresnel)
        leave = boundary & ~reflect
        mirrored = d - 2.0 * cos_out * si.n
        omega = dr.normalize(mi.refract(-d, si.n, cos_t, eta_ti))
        exit_ray = mi.Ray3f(si.p + si.n * eps, omega)
        if gather:
            contribution = _gathered(mi, dr, kernel, exit_ray, leave, column, n2)
        else:
            visible = ~kernel.outside.ray_test(exit_ray, leave)
            y = pt._sh_basis(omega, kernel.sh_order)
            contribution = [dr.select(visible, y[j], 0.0) for j in range(n2)]
        for j in range(n2):
            acc[j] += Float64(dr.select(leave, weight * contribution[j], 0.0))
        # ---- the walk goes on, or ends and the lane starts its next walk --------------------
        event += 1
        capped = (event >= inp.max_events) & ~(leave | absorbed)
        ended = leave | absorbed | capped
        events += Float64(event) * Float64(dr.select(ended, 1.0, 0.0))
        exits += Float64(dr.select(leave, 1.0, 0.0))
        lost += Float64(dr.select(bad, 1.0, 0.0))
        truncated += Float64(dr.select(capped, new_weight, 0.0))
        # a ray through a crack of the mesh (an edge or vertex hit within rounding) is traced
        # again from an origin moved by eps/2 across it: the walk stays inside, its path is
        # changed by far less than a mean free path
        nudge = dr.normalize(dr.cross(d, iso)) * (0.5 * eps)
        o = dr.select(bad, o + nudge, o)
        o = dr.select(scatter, ray(distance), dr.select(reflect, si.p - si.n * eps, o))
        d = dr.select(scatter, iso, dr.select(reflect, mirrored, d))
        weight = dr.select(scatter, new_weight, weight)
        k = dr.select(ended, k + LANES, k)
        walk_seed = dr.select(ended, mi.sample_tea_32(base, k, 6)[0], walk_seed)
        o = dr.select(ended, start, o)
        d = dr.select(ended, start_direction(k), d)
        weight = dr.select(ended, 1.0, weight)
        event = dr.select(ended, 0, event)
        return k, walk_seed, o, d, weight, event, acc, events, exits, truncated, lost

    state = dr.while_loop(state, cond, body, labels=_LABELS, label="sss_walk")
    _, _, _, _, _, _, acc, events, exits, truncated, lost = state
    dr.eval(acc, events, exits, truncated, lost)
    return acc, events, exits, truncated, lost


_LABELS = (
    "k",
    "walk_seed",
    "o",
    "d",
    "weight",
    "event",
    "acc",
    "events",
    "exits",
    "truncated",
    "lost",
)


def _gathered(mi, dr, kernel: _WalkKernel, ray, active, column, n2: int) -> list:
    """The previous pass at the exit ray's hit, ``n²`` per-lane values: front faces only,
    interpolated with the hit's barycentrics (a diffuse bounce's gather); 0 for a miss."""
    surface = kernel.surface
    pi = kernel.outside.ray_intersect_preliminary(ray, active=active)
    active_hit = active & pi.is_valid()
    face = dr.gather(mi.UInt32, surface.face_offset, pi.shape_index, active_hit) + pi.prim_index
    v = [dr.gather(mi.UInt32, surface.faces, face * 4 + c, active_hit) for c in range(3)]
    cross = [dr.gather(mi.Float, surface.face_cross, face * 4 + c, active_hit) for c in range(3)]
    active_hit &= dr.dot(mi.Vector3f(*cross), ray.d) < 0.0
    b1, b2 = pi.prim_uv.x, pi.prim_uv.y
    b = (1.0 - b1 - b2, b1, b2)
    first = column * n2
    out = []
    for j in range(n2):
        value = mi.Float(0.0)
        for c in range(3):
            index = v[c] * kernel.row_width + first + j
            value = dr.fma(b[c], dr.gather(mi.Float, surface.previous, index, active_hit), value)
        out.append(dr.select(active_hit, value, 0.0))
    return out


_SCENE_CACHE: dict = {}


def _scenes(shapes: tuple[Shape, ...], medium: int, centre: np.ndarray):
    """The medium's mesh alone (walk rays) and every shape (exit rays), ids ``shape{k}``, in
    coordinates centred on ``centre``; the last pair is cached."""
    from ..base.backend import mitsuba
    from ..base.mitsuba_scene import mitsuba_mesh

    mi = mitsuba()
    h = hashlib.sha256(f"{medium}/{centre.tobytes().hex()}".encode())
    for s in shapes:
        h.update(s.digest.encode())
    key = h.hexdigest()
    if key not in _SCENE_CACHE:
        _SCENE_CACHE.clear()
        inner = shapes[medium]
        interior = mi.load_dict(
            {
                "type": "scene",
                "medium": mitsuba_mesh(mi, inner.name, inner.vertices - centre, inner.faces),
            }
        )
        desc = {"type": "scene"}
        for k, s in enumerate(shapes):
            desc[f"shape{k}"] = mitsuba_mesh(mi, s.name, s.vertices - centre, s.faces)
        _SCENE_CACHE[key] = (interior, mi.load_dict(desc))
    return _SCENE_CACHE[key]


def _walk_key(seed: int, stream: int) -> int:
    """32-bit key of the walks of a (seed, stream) pair."""
    digest = hashlib.sha256(f"sushi-prt/walk/{seed}/{stream}".encode()).digest()
    return int.from_bytes(digest[:4], "little")
