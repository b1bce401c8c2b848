"""``prt_transfer``: sushi-prt's SH transfer integrator for Mitsuba 3 (Python, Dr.Jit kernels).

The plugin's manual — its parameters, what it computes and how to call it — is the docstring of
:class:`PrtTransferIntegrator`. :class:`BounceSurface` carries what a bounce gathers from.
Adaptive sampling (opt-in): :meth:`PrtTransferIntegrator.adaptive_projection` gives an
:class:`AdaptiveEstimate`; :func:`adaptive_rays` is its ray-count rule, :func:`replicate_variance`
its variance estimate, :func:`check_adaptive_rays` the check of its cap.
Importing this module sets sushi-prt's variant (:func:`sushi_prt.base.backend.mitsuba`) and
registers the plugin (last line).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from sushi_prt.base.backend import mitsuba

mi = mitsuba()  # sushi-prt's variant, set before the classes below derive from its types

import drjit as dr  # noqa: E402  (configured by the line above)

from mitsuba_plugins import owen_sobol  # noqa: E402

__all__ = [
    "ADAPTIVE_MIN_FRACTION",
    "ADAPTIVE_MIN_RAYS",
    "ADAPTIVE_PILOT_RAYS",
    "REPLICATES",
    "AdaptiveEstimate",
    "BounceSurface",
    "PrtTransferIntegrator",
    "adaptive_rays",
    "check_adaptive_rays",
    "replicate_variance",
]

PLUGIN_NAME = "prt_transfer"
LANES_PER_POINT = 16  # one Embree packet per point
# Adaptive sampling: a pilot of REPLICATES independent Owen-scrambled Sobol replicates (4 lanes
# each) estimates each point's variance; the lattice then traces between ADAPTIVE_MIN_FRACTION
# of the cap and the cap (``rays`` >= ADAPTIVE_MIN_RAYS) rays.
REPLICATES = 4
ADAPTIVE_PILOT_RAYS = 64
ADAPTIVE_MIN_FRACTION = 0.25
ADAPTIVE_MIN_RAYS = 256
_LANES_PER_REPLICATE = LANES_PER_POINT // REPLICATES
_SQRT_4PI = 3.5449077018110318  # √(4π)
# Ray origins move off the surface along the normal by the caller's per-point offset (a fraction
# of the local feature size) plus this fraction of |x|_inf: ~250 float32 ulps of the coordinates,
# which covers the rounding of ray-triangle tests at any scale.
ORIGIN_OFFSET = 2.0**-15
_GOLDEN_U32 = 2654435769  # 2^32 / golden ratio
# Loop iterations (one ray each per lane, 256 rays of a point) a lane sums in plain float32
# before a Kahan step adds the block sum to its total: a block's sum is off by <= 15u of the
# Σ|x| of its terms, the Kahan total by <= 2u of Σ|block sums| + O(N u²), so a lane's sum is
# within 17u Σ|x| (u = 2^-24: 1.0e-6), for any number of rays (plain float32 drifts as N u).
# The Kahan step per ray it replaces (2u) cost ~15 % of a light scene's direct pass.
SUM_BLOCK = 16


class PrtTransferIntegrator(mi.SamplingIntegrator):
    r"""SH transfer simulation: the occluded part of each surface point's SH transfer, and
    interreflection bounces, traced with Dr.Jit kernels.

    .. list-table:: Plugin parameters
       :header-rows: 1

       * - Parameter
         - Type
         - Default
         - Description
       * - ``sh_order``
         - int
         - 3
         - SH order n (n² coefficients), 1..30.
       * - ``rays``
         - int
         - 1024
         - Cosine-weighted rays per surface point, >= 1.
       * - ``seed``
         - int
         - 0
         - Seed of the per-point sequence rotation, 0..2³² − 1; same seed, same bits.
       * - ``launch_budget_mb``
         - int
         - 256
         - Bound on the accumulator memory of one kernel launch; points are chunked to fit.
       * - ``eta``
         - float
         - 0
         - Relative index of refraction of a smooth boundary the light enters through (SSS
           receivers): each ray is weighted by the Fresnel transmittance F_t(η, n·s). 0: no
           boundary (weight 1).
       * - ``sampling``
         - string
         - ``lattice``
         - ``lattice``: the estimator below. ``uniform``: the plain Monte Carlo baseline that
           benchmarks compare against — independent uniform hemisphere directions, no control
           variate (what common PRT bakers do); not with ``eta``.

    Every parameter is read and checked once, in ``__init__``; a bad value raises
    ``ValueError`` naming the parameter and the value.

    The simulation entry point is :meth:`occluded_projection`: for points ``x_p`` with normals
    ``n_p`` it returns the Monte Carlo estimate of ::

        o_pi = (1/π) ∫ Y_i(s) (1 − V_p(s)) max(n_p·s, 0) ds        (P, sh_order**2)

    (with ``eta`` > 0 the integrand carries the Fresnel transmittance F_t(η, n_p·s) as well),
    i.e. the occluded part of the unoccluded transfer. The caller subtracts it from the analytic
    unoccluded transfer (a control variate, :func:`sushi_prt.sh.transfer.unoccluded_transfer`):
    points whose rays all escape get the exact analytic result, and the error shrinks with the
    occluded fraction. :meth:`gather_bounce` gathers one interreflection bounce from a
    :class:`BounceSurface` along the same kind of rays; :meth:`packet_rays` materialises the
    rays (benchmarks, tests).

    Kernel layout: 16 lanes per point (one Embree packet holds rays of one point), each lane
    loops over rays k = 16·i + lane in a symbolic loop and accumulates Y(s_k) of its occluded
    rays in registers (plain float32 over blocks of ``SUM_BLOCK`` iterations, Kahan-compensated
    across blocks, so 2^20 rays per point do not drift); the accumulators are evaluated together
    once and reduced with ``dr.block_sum``. A bounce reads the previous pass's rows with packet
    gathers (one contiguous load of 8 floats per lane, :class:`BounceSurface`) instead of one
    gather per scalar. Directions: a rank-1 lattice
    ((k + ½)/N, k·φ⁻¹ mod 1) with a per-point Cranley–Patterson shift hashed from (seed, stream,
    point id), mapped to the cosine-weighted hemisphere. Every value that changes between
    launches (ray count, seed, offsets, η) enters the kernel as an opaque variable, so a kernel
    compiles once per SH order and scene.

    **Adaptive sampling** (opt-in; the header's ``AdaptiveRays(1)``):
    :meth:`adaptive_projection` estimates the same o_p with a ray count per point chosen from
    that point's own estimated variance, ``rays`` being the *cap*. First a pilot of
    :data:`ADAPTIVE_PILOT_RAYS` rays: :data:`REPLICATES` independent randomisations (4 lanes
    each) of a 16-point Owen-scrambled Sobol net (:mod:`mitsuba_plugins.owen_sobol`: an
    extensible (0, 2)-sequence whose randomisations are independent, so the spread of the
    replicate means is an unbiased estimate of their average's squared error,
    :func:`replicate_variance`; :meth:`replicate_means`). Then each point traces N_p fresh
    lattice rays (:meth:`lattice_sums`, the lattice above with N = N_p), N_p ∝ the pilot's
    per-ray standard deviation, relative to its largest possible value 1/√(4π), times the cap,
    within [``rays``/4, ``rays``] (:func:`adaptive_rays`). The estimate is the lattice's alone: the
    pilot only decides N_p, so the estimate is unbiased (its rays are independent of the
    decision) and its convention (normalisation, control variate) is the fixed-count one. A
    point's N_p depends on its own pilot only: the result is deterministic for a seed and the
    same whatever the chunking. The pilot's rays count in ``rays_traced``.

    It computes transfer only and renders no image (there is no ``sample()``): sushi-prt shows
    relit objects with Mitsuba's own ``path`` integrator at ``max_depth = 1``, the objects
    being area emitters of their radiance (:mod:`sushi_prt.runtime.relight`).

    Example (points on a floor under a ball)::

        import numpy as np
        from sushi_prt.base.backend import mitsuba
        from sushi_prt.sh.transfer import unoccluded_transfer

        mi = mitsuba()                      # sushi-prt's variant
        import mitsuba_plugins.prt_transfer  # registers "prt_transfer"

        integrator = mi.load_dict({"type": "prt_transfer", "sh_order": 6, "rays": 1024})
        scene = mi.load_dict({
            "type": "scene",
            "floor": {"type": "rectangle"},  # z = 0, facing +z
            "ball": {"type": "sphere", "center": [0, 0, 1], "radius": 0.5},
        })
        positions = np.array([[0.0, 0.0, 0.0], [0.9, 0.9, 0.0]])
        normals = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
        occluded = integrator.occluded_projection(scene, positions, normals, np.arange(2))
        transfer = unoccluded_transfer(normals, 6) - occluded  # (2, 36), ρ = 1
    """

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        self.sh_order = _int_property(props, "sh_order", 3, lo=1, hi=30)
        self.rays = _int_property(props, "rays", 1024, lo=1)
        self.seed = _int_property(props, "seed", 0, lo=0, hi=2**32 - 1)
        self.launch_budget_mb = _int_property(props, "launch_budget_mb", 256, lo=1)
        self.eta = props.get("eta", 0.0)
        if not isinstance(self.eta, (int, float)) or not (self.eta == 0 or 0 < self.eta < 1e3):
            raise ValueError(
                f"{PLUGIN_NAME}: parameter 'eta' must be 0 (no boundary) or a relative index of "
                f"refraction > 0, got {self.eta!r}"
            )
        self.eta = float(self.eta)
        self.sampling = props.get("sampling", "lattice")
        if self.sampling not in ("lattice", "uniform"):
            raise ValueError(
                f"{PLUGIN_NAME}: parameter 'sampling' must be 'lattice' or 'uniform', "
                f"got {self.sampling!r}"
            )
        if self.sampling == "uniform" and self.eta > 0:
            raise ValueError(f"{PLUGIN_NAME}: the uniform baseline has no Fresnel weighting")
        self.rays_traced = 0  # statistics: rays traced by occluded_projection so far

    # ---- simulation ----------------------------------------------------------------------
    def points_per_launch(self) -> int:
        """Largest point count whose accumulators fit the launch budget (at least 64)."""
        per_point = LANES_PER_POINT * self.sh_order**2 * 4
        return max(64, (self.launch_budget_mb << 20) // per_point)

    def occluded_projection(
        self,
        scene: mi.Scene,
        positions: np.ndarray,
        normals: np.ndarray,
        point_ids: np.ndarray,
        offsets: np.ndarray | None = None,
        stream: int = 0,
    ) -> np.ndarray:
        """Occluded part of the transfer, ``(P, sh_order**2) float32`` (class docstring).

        ``positions, normals (P, 3)`` world space, unit normals; ``point_ids (P,)`` stable ids
        that, with ``stream`` and the seed, fix each point's directions (independent of
        chunking); ``offsets (P,)`` how far to lift each ray origin along the normal, on top of
        the float-precision term (default 0).
        """
        count = len(positions)
        n2 = self.sh_order**2
        out = np.empty((count, n2), dtype=np.float32)
        if count == 0:
            return out
        if offsets is None:
            offsets = np.zeros(count)
        key = _stream_key(self.seed, stream)
        step = self.points_per_launch()
        for start in range(0, count, step):
            stop = min(count, start + step)
            span = slice(start, stop)
            sums = self._launch(
                scene,
                *self._lane_inputs(
                    positions[span], normals[span], point_ids[span], offsets[span], key
                ),
                self._eta_input(),
            )
            out[start:stop] = np.stack([np.asarray(s) for s in sums], axis=1) / self.rays
            self.rays_traced += (stop - start) * self.rays
        if self.sampling == "uniform":  # the kernel estimated the visible part: no control variate
            from sushi_prt.sh.transfer import unoccluded_transfer

            out = (unoccluded_transfer(normals, self.sh_order) - out).astype(np.float32)
        return out

    def _lane_inputs(self, positions, normals, point_ids, offsets, key: int) -> tuple:
        """Fresh Dr.Jit copies of one launch's inputs, every varying scalar opaque."""
        return (
            _device_vector(mi.Point3f, positions),
            _device_vector(mi.Vector3f, normals),
            _device_array(mi.UInt32, np.asarray(point_ids, dtype=np.uint32)),
            _device_array(mi.Float, np.asarray(offsets, dtype=np.float32)),
            dr.opaque(mi.UInt32, self.rays),
            dr.opaque(mi.UInt32, key),
        )

    def _eta_input(self):
        """The boundary's index as an opaque variable (one kernel for every η)."""
        return dr.opaque(mi.Float, self.eta if self.eta > 0 else 1.0)

    def _launch(self, scene, position, normal, point_id, lift, n_rays, key, eta):
        """The direct-pass kernel over 16 lanes per point (:meth:`_launch_lanes`)."""
        uniform = self.sampling == "uniform"
        lanes = _Lanes(position, normal, point_id, lift, n_rays, key, uniform)
        return self._launch_lanes(scene, lanes, eta, LANES_PER_POINT, uniform)

    def gather_bounce(
        self,
        scene: mi.Scene,
        positions: np.ndarray,
        normals: np.ndarray,
        point_ids: np.ndarray,
        offsets: np.ndarray,
        stream: int,
        surface: BounceSurface,
    ) -> np.ndarray:
        """One interreflection bounce gathered at points: ``(P, K) float32``,

            g_p = (1/π) ∫ T_prev(h(x_p, s)) max(n_p·s, 0) ds      (× F_t(η, n_p·s) with ``eta``)

        estimated with the same cosine-weighted sequences as :meth:`occluded_projection` (another
        ``stream`` per bounce): each ray that hits the front of a triangle contributes the
        previous pass's transfer interpolated with the hit's barycentrics; escaping rays and
        back-face hits contribute 0. The caller multiplies by ρ of the gathering point.
        """
        count = len(positions)
        out = np.empty((count, surface.width), dtype=np.float32)
        key = _stream_key(self.seed, stream)
        step = max(64, self.points_per_launch() * self.sh_order**2 // max(surface.width, 1))
        for start in range(0, count, step):
            span = slice(start, min(count, start + step))
            inputs = self._lane_inputs(
                positions[span], normals[span], point_ids[span], offsets[span], key
            )
            sums = self._launch_gather(scene, *inputs, self._eta_input(), surface)
            out[span] = np.stack([np.asarray(x) for x in sums], axis=1) / self.rays
            self.rays_traced += (span.stop - start) * self.rays
        return out

    @dr.syntax
    def _launch_gather(self, scene, position, normal, point_id, lift, n_rays, key, eta, surface):
        width, packet, row_packets = surface.width, surface.packet, surface.row_packets
        columns = surface.columns  # gathered per vertex: width, or n² when factored
        fresnel = self.eta > 0
        lanes = _Lanes(position, normal, point_id, lift, n_rays, key)
        n_iter = (n_rays + (LANES_PER_POINT - 1)) // LANES_PER_POINT

        # ---- loop state ---------------------------------------------------------------------
        i = mi.UInt32(0)  # iteration; this lane traces ray k = 16 i + sub
        acc = [mi.Float(0.0) for _ in range(width)]  # Σ of block sums (Kahan sum)
        comp = [mi.Float(0.0) for _ in range(width)]  # its running compensation

        while dr.hint(i < n_iter, label="prt_bounce"):
            block_end = dr.minimum(i + SUM_BLOCK, n_iter)
            part = [mi.Float(0.0) for _ in range(width)]  # this block's plain float32 sum
            while dr.hint(i < block_end, label="prt_bounce_block"):
                ray, active = lanes.ray(i)
                pi = scene.ray_intersect_preliminary(ray, active=active)
                active_hit = active & pi.is_valid()
                # ---- the hit triangle's global vertices and its winding ----------------------
                face = dr.gather(mi.UInt32, surface.face_offset, pi.shape_index, active_hit)
                face += pi.prim_index
                v = _gather_packet(mi.ArrayXu, surface.faces, face, active_hit, 4)
                cross = _gather_packet(mi.ArrayXf, surface.face_cross, face, active_hit, 4)
                active_hit &= dr.dot(mi.Vector3f(cross[0], cross[1], cross[2]), ray.d) < 0.0
                # ---- previous pass interpolated with the hit's barycentrics -------------------
                b1, b2 = pi.prim_uv.x, pi.prim_uv.y
                b0 = 1.0 - b1 - b2
                if dr.hint(fresnel, mode="scalar"):  # the gatherer is behind a smooth boundary
                    entry = 1.0 - mi.fresnel(dr.dot(ray.d, lanes.frame.n), eta)[0]
                    b0, b1, b2 = b0 * entry, b1 * entry, b2 * entry
                # zero weights off the front faces (masked gathers read 0 there): values are 0
                b0, b1, b2 = (dr.select(active_hit, b, 0.0) for b in (b0, b1, b2))
                # per output channel the weights of the 3 vertices: (b0, b1, b2), or factored
                # b_v ρ_vc (one 4-float albedo gather per vertex)
                weights = _vertex_weights(surface, v, (b0, b1, b2), active_hit)
                rows = (v[0] * row_packets, v[1] * row_packets, v[2] * row_packets)
                for q in range(row_packets):  # a packet of contiguous columns per vertex at once
                    t0, t1, t2 = (
                        _gather_packet(mi.ArrayXf, surface.previous, r + q, active_hit, packet)
                        for r in rows
                    )
                    for c in range(min(packet, columns - q * packet)):
                        j = q * packet + c
                        for channel, (w0, w1, w2) in enumerate(weights):
                            part[channel * columns + j] += dr.fma(
                                w0, t0[c], dr.fma(w1, t1[c], w2 * t2[c])
                            )
                i += 1
            for j in range(width):
                acc[j], comp[j] = _kahan_add(acc[j], comp[j], part[j])

        dr.eval(acc)
        sums = [dr.block_sum(a, LANES_PER_POINT) for a in acc]
        dr.eval(sums)
        return sums

    def ray_lanes(self, positions, normals, point_ids, offsets=None, stream: int = 0):
        """The ray generator of :meth:`occluded_projection` for these points (16 lanes per
        point, lane ``16 p + j`` of point ``p``): its ``ray(i)`` returns ``(mi.Ray3f, active)``,
        the rays k = 16 i + j of loop iteration ``i`` (a ``mi.UInt32`` per lane, so one launch
        can cover many iterations), ``active`` where k < rays (for benchmarks and tests)."""
        offsets = np.zeros(len(positions)) if offsets is None else offsets
        key = _stream_key(self.seed, stream)
        return _Lanes(*self._lane_inputs(positions, normals, point_ids, offsets, key))

    def packet_rays(self, positions, normals, point_ids, offsets=None, stream: int = 0):
        """The rays :meth:`occluded_projection` traces, materialised per loop iteration:
        a list of ``(mi.Ray3f, active)`` over 16 lanes per point (for benchmarks and tests)."""
        lanes = self.ray_lanes(positions, normals, point_ids, offsets, stream)
        out = []
        for i in range((self.rays + LANES_PER_POINT - 1) // LANES_PER_POINT):
            ray, active = lanes.ray(mi.UInt32(i))
            dr.eval(ray, active)
            out.append((ray, active))
        return out

    # ---- adaptive sampling (opt-in: header AdaptiveRays(1)) -----------------------------
    def adaptive_projection(
        self,
        scene: mi.Scene,
        positions: np.ndarray,
        normals: np.ndarray,
        point_ids: np.ndarray,
        offsets: np.ndarray | None = None,
        stream: int = 0,
    ) -> AdaptiveEstimate:
        """The occluded part of the transfer, as :meth:`occluded_projection`, with each point's
        ray count chosen from its own estimated variance; ``rays`` is the cap (class
        docstring, "Adaptive sampling"). Returns an :class:`AdaptiveEstimate`."""
        if self.sampling != "lattice":
            raise ValueError(
                f"{PLUGIN_NAME}: adaptive sampling refines the lattice estimator; it has no "
                f"{self.sampling!r} variant"
            )
        check_adaptive_rays(self.rays)
        count = len(positions)
        if count == 0:
            empty = np.empty(0, dtype=np.int64)
            return AdaptiveEstimate(np.empty((0, self.sh_order**2), np.float32), empty, empty * 0.0)
        offsets = np.zeros(count) if offsets is None else offsets
        inputs = (scene, positions, normals, point_ids, offsets)
        per_replicate = np.full(count, ADAPTIVE_PILOT_RAYS // REPLICATES)
        pilot = self.replicate_means(*inputs, per_replicate, _pilot_key(self.seed, stream))
        variance = replicate_variance(pilot)
        rays = adaptive_rays(variance, self.rays)
        sums = self.lattice_sums(*inputs, rays, _stream_key(self.seed, stream))
        return AdaptiveEstimate((sums / rays[:, None]).astype(np.float32), rays, variance)

    def replicate_means(
        self,
        scene: mi.Scene,
        positions: np.ndarray,
        normals: np.ndarray,
        point_ids: np.ndarray,
        offsets: np.ndarray,
        per_replicate: np.ndarray,
        key: int,
    ) -> np.ndarray:
        """``(P, REPLICATES, sh_order**2) float64``: per point p and replicate r, the mean of
        Y(s)(1 − V(s)) (× F_t with ``eta``) over the first ``per_replicate[p]`` (>= 1) points
        of replicate r's Owen-scrambled Sobol sequence (:mod:`mitsuba_plugins.owen_sobol`)
        mapped to the cosine-weighted hemisphere as the lattice is, scramble seeds hashed
        from (``key``, point id, r): R independent unbiased estimates of the occluded part."""
        per_replicate = np.asarray(per_replicate, dtype=np.int64)
        if len(per_replicate) and per_replicate.min() < 1:
            raise ValueError(f"{PLUGIN_NAME}: every replicate needs at least one ray")

        def lanes(span, device_key):
            counts = _device_array(mi.UInt32, per_replicate[span].astype(np.uint32))
            inputs = _point_inputs(positions[span], normals[span], point_ids[span], offsets[span])
            return _SobolLanes(*inputs, counts, device_key)

        sums = self._per_point_sums(scene, len(positions), lanes, key, REPLICATES)
        self.rays_traced += int(per_replicate.sum()) * REPLICATES
        return sums.reshape(len(positions), REPLICATES, -1) / per_replicate[:, None, None]

    def lattice_sums(
        self,
        scene: mi.Scene,
        positions: np.ndarray,
        normals: np.ndarray,
        point_ids: np.ndarray,
        offsets: np.ndarray,
        rays: np.ndarray,
        key: int,
    ) -> np.ndarray:
        """``(P, sh_order**2) float64``: Σ_k Y(s_k)(1 − V(s_k)) (× F_t) over the ``rays[p]``
        (>= 1) directions of each point's own rank-1 lattice, the lattice of
        :meth:`occluded_projection` with N = ``rays[p]`` (the same bits where rays[p] equals
        the plugin's ``rays``)."""
        rays = np.asarray(rays, dtype=np.int64)
        if len(rays) and rays.min() < 1:
            raise ValueError(f"{PLUGIN_NAME}: every point needs at least one ray")

        def lanes(span, device_key):
            counts = _device_array(mi.UInt32, rays[span].astype(np.uint32))
            lane_point = dr.arange(mi.UInt32, (span.stop - span.start) * LANES_PER_POINT)
            per_lane = dr.gather(mi.UInt32, counts, lane_point // LANES_PER_POINT)
            inputs = _point_inputs(positions[span], normals[span], point_ids[span], offsets[span])
            return _Lanes(*inputs, per_lane, device_key)

        sums = self._per_point_sums(scene, len(positions), lanes, key, 1)
        self.rays_traced += int(rays.sum())
        return sums

    def _per_point_sums(self, scene, count: int, make_lanes, key: int, groups: int) -> np.ndarray:
        """``(P·groups, sh_order**2) float64``: the occluded sums of ``make_lanes(span, key)``'s
        lanes, ``LANES_PER_POINT // groups`` consecutive lanes per sum, chunked to the launch
        budget."""
        n2 = self.sh_order**2
        out = np.empty((count * groups, n2))
        step = self.points_per_launch()
        for start in range(0, count, step):
            span = slice(start, min(count, start + step))
            lanes = make_lanes(span, dr.opaque(mi.UInt32, key))
            sums = self._launch_lanes(scene, lanes, self._eta_input(), LANES_PER_POINT // groups)
            rows = slice(start * groups, span.stop * groups)
            out[rows] = np.stack([np.asarray(x, dtype=np.float64) for x in sums], axis=1)
        return out

    @dr.syntax
    def _launch_lanes(self, scene, lanes, eta, block: int, uniform: bool = False):
        """The direct-pass kernel: each lane loops over the rays ``lanes.ray(i)`` gives (the
        lattice of :class:`_Lanes`, or the scrambled nets of :class:`_SobolLanes`), sums the SH
        of its occluded rays (``uniform``: of its visible rays, weight 2 cos θ) in blocks of
        :data:`SUM_BLOCK` iterations, and returns one sum per ``block`` consecutive lanes."""
        n2 = self.sh_order**2
        fresnel = self.eta > 0
        n_iter = lanes.iterations()

        # ---- loop state ---------------------------------------------------------------------
        i = mi.UInt32(0)  # iteration
        acc = [mi.Float(0.0) for _ in range(n2)]  # Σ of block sums (Kahan sum)
        comp = [mi.Float(0.0) for _ in range(n2)]  # its running compensation

        while dr.hint(i < n_iter, label="prt_transfer"):
            block_end = dr.minimum(i + SUM_BLOCK, n_iter)
            part = [mi.Float(0.0) for _ in range(n2)]  # this block's plain float32 sum
            while dr.hint(i < block_end, label="prt_transfer_block"):
                ray, active = lanes.ray(i)
                occluded = scene.ray_test(ray, active)
                if dr.hint(uniform, mode="scalar"):  # baseline: visible rays, weight 2 cos θ
                    cos_theta = dr.dot(ray.d, lanes.frame.n)
                    weight = dr.select(active & ~occluded, 2.0 * cos_theta, 0.0)
                else:
                    weight = dr.select(occluded, 1.0, 0.0)
                if dr.hint(fresnel, mode="scalar"):  # light enters through a smooth boundary
                    weight *= 1.0 - mi.fresnel(dr.dot(ray.d, lanes.frame.n), eta)[0]
                basis = _sh_basis(ray.d, self.sh_order)
                for j in range(n2):
                    part[j] = dr.fma(basis[j], weight, part[j])
                i += 1
            for j in range(n2):
                acc[j], comp[j] = _kahan_add(acc[j], comp[j], part[j])

        dr.eval(acc)
        sums = [dr.block_sum(a, block) for a in acc]  # one sum per `block` consecutive lanes
        dr.eval(sums)
        return sums

    def to_string(self):
        return (
            f"PrtTransferIntegrator[sh_order={self.sh_order}, rays={self.rays}, seed={self.seed}]"
        )


class BounceSurface:
    """Everything a bounce gathers from, on the device: every shape of the simulation as one
    vertex/face buffer, and the previous pass's transfer per vertex.

    Arguments: ``positions (V, 3)`` world, ``faces (F, 3)`` global vertex indices,
    ``face_offset (S,)`` first face of each shape, ``previous (V, width)`` float32 (width =
    channels × n²); ``shape_ids`` the Mitsuba ids of the shapes in that order (to map
    ``shape_index``). Factored (rank-1) form, with ``albedo (V, C)`` float32: ``previous`` is
    ``(V, n²)`` and the pass it stands for is ``albedo[v, c] · previous[v, j]`` at column
    ``c·n² + j`` (the output keeps that width, ``C·n²``), gathered as n² + 4 floats per vertex
    instead of C·n²; each product is rounded in float32 in the kernel (``b_v ρ_vc`` once, then
    the same fma chain): one more rounding per term than gathering the product.

    Device layout, for packet gathers (one contiguous load per lane instead of one gather per
    scalar): ``faces (F, 4)`` uint32 (the 4th is padding), ``face_cross (F, 4)`` float32 the
    unnormalised normal (p1 − p0) × (p2 − p0) of each face (padded), ``face_offset`` indexed by
    Mitsuba's ``shape_index``, and ``previous (V, row_packets · packet)`` float32, each row
    zero-padded to whole packets of ``packet`` (a power of two, at most 8: an AVX2 register)
    columns; factored, ``albedo (V, 4)`` float32 (zero-padded).
    """

    def __init__(self, scene, shape_ids, positions, faces, face_offset, previous, albedo=None):
        order = {sid: k for k, sid in enumerate(shape_ids)}
        table = np.asarray([order[s.id()] for s in scene.shapes()], dtype=np.int64)
        self.columns = int(previous.shape[1])  # gathered per vertex
        self.channels = 1 if albedo is None else int(np.shape(albedo)[1])
        shape = (len(previous), self.channels)
        if albedo is not None and (np.shape(albedo) != shape or not 1 <= self.channels <= 4):
            raise ValueError(
                f"BounceSurface: albedo must be (V, C) with C in 1..4 and V = {len(previous)} "
                f"previous rows, got {np.shape(albedo)}"
            )
        self.width = self.channels * self.columns  # output columns c·n² + j
        self.packet = min(8, 1 << max(0, self.columns - 1).bit_length())
        self.row_packets = -(-self.columns // self.packet)
        self.albedo = None
        if albedo is not None:
            padded_albedo = np.zeros((len(albedo), 4), np.float32)
            padded_albedo[:, : self.channels] = albedo
            self.albedo = _device_array(mi.Float, padded_albedo.ravel())
        self.face_offset = _device_array(mi.UInt32, np.asarray(face_offset, np.uint32)[table])
        faces = np.ascontiguousarray(faces, np.uint32)
        padded = np.zeros((len(faces), 4), np.uint32)
        padded[:, :3] = faces
        self.faces = _device_array(mi.UInt32, padded.ravel())
        self.face_cross = _face_cross(_device_vector(mi.Point3f, positions), faces)
        rows = np.zeros((len(previous), self.row_packets * self.packet), np.float32)
        rows[:, : self.columns] = previous
        self.previous = _device_array(mi.Float, rows.ravel())


class _Lanes:
    """Per-lane state of a launch (16 lanes per point) and the ray of each loop iteration."""

    def __init__(self, position, normal, point_id, lift, n_rays, key, uniform=False):
        self.uniform = uniform
        self.key = key
        lane = dr.arange(mi.UInt32, dr.width(point_id) * LANES_PER_POINT)
        point = lane // LANES_PER_POINT
        self.sub = lane % LANES_PER_POINT
        x = dr.gather(mi.Point3f, position, point)
        self.frame = mi.Frame3f(dr.gather(mi.Vector3f, normal, point))
        pid = dr.gather(mi.UInt32, point_id, point)
        self.shift_u = mi.sample_tea_float32(pid, key, 6)
        self.shift_v = mi.sample_tea_32(pid, key ^ 0x9E3779B9, 6)[0]
        offset = dr.gather(mi.Float, lift, point) + ORIGIN_OFFSET * dr.max(dr.abs(x))
        self.origin = x + self.frame.n * offset
        self.n_rays = n_rays
        self.inv_n = dr.rcp(mi.Float(n_rays))
        self.pid = pid

    def iterations(self):
        """Loop iterations of each lane: ⌈rays / 16⌉."""
        return (self.n_rays + (LANES_PER_POINT - 1)) // LANES_PER_POINT

    def ray(self, i):
        """Ray k = 16 i + lane of each lane's point, and whether k < rays."""
        k = i * LANES_PER_POINT + self.sub
        active = k < self.n_rays
        if self.uniform:  # the baseline: independent uniform directions over the hemisphere
            seed = self.pid * 0x9E3779B1 + self.key
            cos_theta = mi.sample_tea_float32(seed, k, 6)
            phi = dr.two_pi * mi.sample_tea_float32(seed ^ 0x85EBCA6B, k, 6)
            sin_theta = dr.safe_sqrt(1.0 - cos_theta * cos_theta)
            sin_phi, cos_phi = dr.sincos(phi)
            local = mi.Vector3f(cos_phi * sin_theta, sin_phi * sin_theta, cos_theta)
            return mi.Ray3f(self.origin, self.frame.to_world(local)), active
        # rank-1 lattice point, shifted per point, mapped to the cosine-weighted hemisphere
        u = dr.fma(mi.Float(k) + 0.5, self.inv_n, self.shift_u)
        u = u - dr.floor(u)
        v = mi.Float((k * _GOLDEN_U32 + self.shift_v) >> 8) * (1.0 / 16777216.0)
        sin_theta = dr.sqrt(u)
        cos_theta = dr.safe_sqrt(1.0 - u)
        sin_phi, cos_phi = dr.sincos(dr.two_pi * v)
        local = mi.Vector3f(cos_phi * sin_theta, sin_phi * sin_theta, cos_theta)
        return mi.Ray3f(self.origin, self.frame.to_world(local)), active


class _SobolLanes(_Lanes):
    """Lanes of the replicate estimator: lane 16 p + 4 r + j of point p traces, at loop
    iteration i, point k = 4 i + j of replicate r's Owen-scrambled Sobol sequence
    (:mod:`mitsuba_plugins.owen_sobol`), while k < ``per_replicate[p]``."""

    def __init__(self, position, normal, point_id, lift, per_replicate, key):
        super().__init__(position, normal, point_id, lift, dr.opaque(mi.UInt32, 1), key)
        point = dr.arange(mi.UInt32, dr.width(point_id) * LANES_PER_POINT) // LANES_PER_POINT
        self.count = dr.gather(mi.UInt32, per_replicate, point)
        self.within = self.sub % _LANES_PER_REPLICATE
        replicate = self.sub // _LANES_PER_REPLICATE
        self.seed0, self.seed1 = owen_sobol.scramble_seeds(self.pid, key, replicate)

    def iterations(self):
        """Loop iterations of each lane: ⌈count / 4⌉."""
        return (self.count + (_LANES_PER_REPLICATE - 1)) // _LANES_PER_REPLICATE

    def ray(self, i):
        """Ray k = 4 i + j of each lane's replicate, and whether k < its count."""
        k = i * _LANES_PER_REPLICATE + self.within
        u, v = owen_sobol.owen_sobol_2d(k, self.seed0, self.seed1)
        return mi.Ray3f(self.origin, self.frame.to_world(_cosine_hemisphere(u, v))), k < self.count


def _cosine_hemisphere(u, v):
    """(u, v) in [0, 1)² to the cosine-weighted hemisphere about +z, as the lattice maps it:
    sin²θ = u, φ = 2π v."""
    sin_theta = dr.sqrt(u)
    cos_theta = dr.safe_sqrt(1.0 - u)
    sin_phi, cos_phi = dr.sincos(dr.two_pi * v)
    return mi.Vector3f(cos_phi * sin_theta, sin_phi * sin_theta, cos_theta)


@dataclass(frozen=True)
class AdaptiveEstimate:
    """What :meth:`PrtTransferIntegrator.adaptive_projection` gives, per point p:
    ``occluded (P, n²) float32`` the estimate, ``rays (P,) int64`` the lattice rays it was
    made of (the pilot's :data:`ADAPTIVE_PILOT_RAYS` not included), ``pilot_variance (P,)
    float64`` the pilot's estimated squared error (:func:`replicate_variance`)."""

    occluded: np.ndarray
    rays: np.ndarray
    pilot_variance: np.ndarray

    @property
    def rays_traced(self) -> int:
        """Every ray traced: the lattice rays and the pilots."""
        return int(self.rays.sum()) + ADAPTIVE_PILOT_RAYS * len(self.rays)


def check_adaptive_rays(rays: int) -> None:
    """``ValueError`` unless ``rays`` can cap adaptive sampling: >= :data:`ADAPTIVE_MIN_RAYS`."""
    if rays < ADAPTIVE_MIN_RAYS:
        raise ValueError(
            f"{PLUGIN_NAME}: adaptive sampling needs rays >= {ADAPTIVE_MIN_RAYS} (a "
            f"{ADAPTIVE_PILOT_RAYS}-ray pilot per point, then up to rays), got {rays}"
        )


def adaptive_rays(pilot_variance: np.ndarray, cap: int) -> np.ndarray:
    """``(P,) int64``: the lattice rays of each point from its pilot's estimated squared error
    (``pilot_variance (P,)``, the mean over coefficients at :data:`ADAPTIVE_PILOT_RAYS` rays).

    The rule (class docstring): the pilot's per-ray standard deviation
    s = √(ADAPTIVE_PILOT_RAYS · variance) relative to 1/√(4π) — the largest a cosine-weighted
    ray's can be (Σ_i Y_i² = n²/(4π) in every direction) — times ``cap``, so rays ∝ s (what
    minimises the summed squared error of points of independent errors for a given total),
    no fewer than :data:`ADAPTIVE_MIN_FRACTION` of the cap (a pilot of 64 rays can miss a
    small occluder: with a floor of 16 rays such points dominated the error on a floor under a
    small ball), rounded up to a multiple of 16 (one iteration of the 16 lanes), at most
    ``cap``. A point's count depends on its own pilot only.
    """
    pilot_variance = np.asarray(pilot_variance, dtype=np.float64)
    if not np.all(np.isfinite(pilot_variance)) or np.any(pilot_variance < 0):
        bad = np.flatnonzero(~np.isfinite(pilot_variance) | (pilot_variance < 0))
        raise ValueError(f"{PLUGIN_NAME}: pilot variance not finite and >= 0 at points {bad[:8]}")
    s = np.sqrt(ADAPTIVE_PILOT_RAYS * pilot_variance)
    share = np.clip(s * _SQRT_4PI, ADAPTIVE_MIN_FRACTION, 1.0)
    want = np.ceil(cap * share / LANES_PER_POINT) * LANES_PER_POINT
    return np.minimum(want, cap).astype(np.int64)


def replicate_variance(means: np.ndarray) -> np.ndarray:
    """``(P,)``: the unbiased estimate of the squared error of the replicates' average,
    mean over coefficients, from ``means (P, R, K)`` (R independent replicate means):
    Σ_r |ŷ_r − ȳ|² / (R (R − 1) K)."""
    r = means.shape[1]
    spread = means - means.mean(axis=1, keepdims=True)
    return np.einsum("prk,prk->p", spread, spread) / (r * (r - 1) * means.shape[2])


def _pilot_key(seed: int, stream: int) -> int:
    """32-bit key of the pilot batch of adaptive sampling (independent of the final rays)."""
    digest = hashlib.sha256(f"sushi-prt/{seed}/{stream}/pilot".encode()).digest()
    return int.from_bytes(digest[:4], "little")


def _kahan_add(total, compensation, value):
    """Compensated (Kahan) summation step, applied once per block of ``SUM_BLOCK`` rays: plain
    float32 sums of 2^16 terms per lane would drift by ~1e-4 of the result (measured at 2^20
    rays per point; blocked and compensated: 1e-7)."""
    y = value - compensation
    t = total + y
    return t, (t - total) - y


def _gather_packet(cls, source, index, active, packet: int):
    """Row ``index`` of ``source`` viewed as rows of ``packet`` values: a list of ``packet``
    per-lane arrays (one packet gather, ``packet`` a power of two)."""
    if packet == 1:
        return [dr.gather(dr.value_t(cls), source, index, active)]
    return dr.gather(cls, source, index, active, shape=(packet, dr.width(index)))


def _vertex_weights(surface: BounceSurface, v, b: tuple, active) -> list[tuple]:
    """The weights of a hit's 3 vertices per output channel: ``[(b0, b1, b2)]`` (a full
    previous pass), or factored (:class:`BounceSurface` with ``albedo``) ``[(b0 ρ_0c, b1 ρ_1c,
    b2 ρ_2c) for c]``, ``ρ_vc`` gathered as one packet of 4 per vertex (plain Python: which
    mode is fixed per surface, so it never enters the traced kernel as a condition)."""
    if surface.albedo is None:
        return [b]
    rho = [_gather_packet(mi.ArrayXf, surface.albedo, v[k], active, 4) for k in range(3)]
    return [tuple(b[k] * rho[k][c] for k in range(3)) for c in range(surface.channels)]


def _face_cross(positions, faces: np.ndarray):
    """``(F, 4)`` float32 flattened on the device: (p1 − p0) × (p2 − p0) of each face and a
    zero, computed with the same Dr.Jit arithmetic a gather kernel would use in its loop."""
    index = [_device_array(mi.UInt32, faces[:, k]) for k in range(3)]
    p0, p1, p2 = (dr.gather(mi.Point3f, positions, k) for k in index)
    cross = dr.cross(p1 - p0, p2 - p0)
    out = dr.zeros(mi.Float, 4 * len(faces))
    slot = dr.arange(mi.UInt32, len(faces)) * 4
    for k in range(3):
        dr.scatter(out, cross[k], slot + k)
    dr.eval(out)
    return out


def _sh_basis(d, order: int) -> list:
    from sushi_prt.sh import eval_basis_drjit

    return eval_basis_drjit(d, order)


def _stream_key(seed: int, stream: int) -> int:
    """32-bit key of a (seed, stream) pair: decorrelates simulations that share point ids."""
    digest = hashlib.sha256(f"sushi-prt/{seed}/{stream}".encode()).digest()
    return int.from_bytes(digest[:4], "little")


def _int_property(props: mi.Properties, name: str, default: int, lo: int, hi: int | None = None):
    value = props.get(name, default)
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if not isinstance(value, int) or value < lo or (hi is not None and value > hi):
        bound = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ValueError(
            f"{PLUGIN_NAME}: parameter {name!r} must be an integer {bound}, got {value!r}"
        )
    return value


def _point_inputs(positions, normals, point_ids, offsets) -> tuple:
    """Fresh Dr.Jit copies of the per-point inputs of a launch: positions, normals, ids, lifts."""
    return (
        _device_vector(mi.Point3f, positions),
        _device_vector(mi.Vector3f, normals),
        _device_array(mi.UInt32, np.asarray(point_ids, dtype=np.uint32)),
        _device_array(mi.Float, np.asarray(offsets, dtype=np.float32)),
    )


def _device_array(cls, values: np.ndarray):
    """Copy numpy data into a fresh Dr.Jit array (a wrapped numpy buffer's alignment would enter
    the kernel key and defeat the kernel cache)."""
    array = cls(np.ascontiguousarray(values))
    array = array + dr.opaque(cls, 0)
    dr.eval(array)
    return array


def _device_vector(cls, values: np.ndarray):
    return cls(*[_device_array(mi.Float, values[:, k].astype(np.float32)) for k in range(3)])


mi.register_integrator(PLUGIN_NAME, lambda props: PrtTransferIntegrator(props))
