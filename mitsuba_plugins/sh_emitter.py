"""``sh_emitter``: a distant (environment) emitter whose radiance is an SH reconstruction.

The plugin's manual — its parameters, the radiance it emits, its importance sampling and how
to build its scene entry — is the docstring of :class:`ShEmitter`; :func:`sh_emitter_dict`
builds the ``mi.load_dict`` entry. Importing this module sets sushi-prt's variant
(:func:`sushi_prt.base.backend.mitsuba`) and registers the plugin (last line).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from sushi_prt.base.backend import mitsuba

mi = mitsuba()  # sushi-prt's variant, set before the classes below derive from its types

import drjit as dr  # noqa: E402  (configured by the line above)

__all__ = ["ShEmitter", "sh_emitter_dict"]

PLUGIN_NAME = "sh_emitter"
NEGATIVE_POLICIES = ("clamp", "error", "allow")
NEGATIVE_TOLERANCE = 1e-6  # "negative" means below -NEGATIVE_TOLERANCE x the maximum radiance
GRID_ROWS = 64  # equal-z bands of the sampling table
GRID_COLS = 128  # equal-phi columns of the sampling table
GRID_SUBSAMPLES = 4  # per cell and axis: the table and the statistics use 4 x 4 sub-cells
UNIFORM_FRACTION = 0.1  # share of uniform sphere sampling in the sampling mixture
DEFAULT_RADIUS = 1e4

_log = logging.getLogger(__name__)


class ShEmitter(mi.Emitter):
    """Environment emitter of an SH reconstruction: Mitsuba's path tracer sees exactly the
    band-limited lighting that PRT integrates.

    The radiance arriving from world direction ``ω`` (``L(ω)`` seen when looking towards ``ω``, i.e.
    ``-si.wi`` on a ray that escapes the scene, the ``envmap`` convention) is

        L(ω) = scale · Σ_i c_i Y_i(object_from_world ω)            c: (3, order**2), index l*l+l+m

    with the basis of :mod:`sushi_prt.sh` (D3DX / Condon–Shortley), evaluated in the traced kernel
    by :func:`sushi_prt.sh.eval_basis_drjit`, never from a table: Mitsuba's path tracer sees exactly
    the band-limited lighting that PRT integrates (exit radiance ``Σ_i L_i t_i`` with
    ``L_i = ∫ L(ω) Y_i(ω) dω = scale · c_i``).

    .. list-table:: Plugin parameters
       :header-rows: 1

       * - Parameter
         - Type
         - Default
         - Description
       * - ``coefficients``
         - string
         - (required)
         - The SH coefficients as whitespace- or comma-separated floats, channel-major: ``3 n²``
           values (R's ``n²``, then G's, then B's, i.e. ``coeffs.ravel()`` of a ``(3, n²)`` array)
           or ``n²`` values (grey, used for all three channels); order ``n`` in 1..30. Build it with
           :func:`sh_emitter_dict` (``mi.Properties`` cannot carry arrays).
       * - ``negative``
         - string
         - ``"clamp"``
         - Where the reconstruction goes negative (ringing): ``"clamp"`` emits ``max(L, 0)`` per
           channel and logs a warning naming :attr:`~ShEmitter.negative_fraction` and
           :attr:`~ShEmitter.min_radiance`; ``"error"`` raises ``ValueError`` at construction when
           the minimum is below ``-1e-6`` × the maximum (window the coefficients with
           :func:`sushi_prt.sh.dering`); ``"allow"`` emits the signed reconstruction (exact linear
           comparisons; importance sampling then follows ``|L|`` and sample weights can be < 0).
       * - ``scale``
         - float
         - 1.0
         - Factor on the radiance, >= 0 (also on the measured minimum and maximum).
       * - ``to_world``
         - transform
         - identity
         - Rotation from the emitter's (SH) frame to the world; scale or shear is rejected.
       * - ``radius``
         - float
         - 1e4
         - Radius of a sphere about the origin that bounds the scene. Mitsuba does not forward
           ``set_scene`` to Python emitters, so the bounds are not known automatically: shadow rays
           towards the sky end ``2 · radius`` away and :meth:`~ShEmitter.sample_ray` starts rays on
           this sphere. Calling ``emitter.set_scene(scene)`` fits it to the loaded scene.

    Importance sampling (:meth:`~ShEmitter.sample_direction`, :meth:`~ShEmitter.pdf_direction`):
    piecewise constant over an equal-area grid in the emitter frame, :data:`GRID_ROWS` bands of
    equal ``Δz`` (``z = cos θ`` about the frame's +z) × :data:`GRID_COLS` equal ``Δφ``, every cell
    ``4π / (rows · cols)`` sr. A cell's weight is the mean over its 4×4 stratified sub-cells of the
    channel mean of ``|L|`` as emitted (clamped, or signed for ``"allow"``), mixed with a
    :data:`UNIFORM_FRACTION` uniform share so that every direction has ``pdf > 0`` (unbiased even
    where the table misses a lobe). A cell is picked with ``mi.DiscreteDistribution2D``, the point
    inside it is uniform in ``(z, φ)`` (uniform in solid angle), so ``pdf = 4π⁻¹ rows cols pmf`` is
    exact and ``weight = L / pdf`` with ``L`` from the SH kernel.

    The statistics of the signed reconstruction are measured once at construction:
    :attr:`~ShEmitter.negative_fraction` (fraction of the sphere's solid angle where some channel is
    below ``-1e-6`` × the maximum, from the 131 072 equal-area sub-cell centres),
    :attr:`~ShEmitter.min_radiance` (the true minimum over channels and directions,
    :func:`sushi_prt.sh.min_reconstruction`) and :attr:`~ShEmitter.max_radiance`.

    Example (a white sky, order 2, brighter towards +y)::

        import numpy as np
        from sushi_prt.base.backend import mitsuba

        mi = mitsuba()                      # sushi-prt's variant
        from mitsuba_plugins.sh_emitter import sh_emitter_dict  # registers "sh_emitter"

        coeffs = np.zeros((3, 4))
        coeffs[:, 0] = 1.0                  # Y_00 = 0.282: constant
        coeffs[:, 1] = -0.5                 # Y_1,-1 = -0.489 y (Condon–Shortley): brighter above
        scene = mi.load_dict({"type": "scene", "sky": sh_emitter_dict(coeffs)})
    """

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        self.m_flags = mi.EmitterFlags.Infinite | mi.EmitterFlags.SpatiallyVarying
        coeffs = _parse_coefficients(props.get("coefficients", None))
        self.negative = props.get("negative", "clamp")
        if self.negative not in NEGATIVE_POLICIES:
            raise ValueError(
                f"{PLUGIN_NAME}: parameter 'negative' must be one of {NEGATIVE_POLICIES}, "
                f"got {self.negative!r}"
            )
        self.scale = _float_property(props, "scale", 1.0, lo=0.0)
        radius = _float_property(props, "radius", DEFAULT_RADIUS, lo=0.0, open_lo=True)
        rotation = _rotation_property(props, "to_world")  # (3, 3) float64
        self.world_from_object = _linear_transform(rotation)
        self.object_from_world = _linear_transform(rotation.T)
        self.order = int(round(math.sqrt(coeffs.shape[1])))
        self.coefficients = coeffs  # (3, order**2) float64, unscaled
        self.bsphere = mi.ScalarBoundingSphere3f(mi.ScalarPoint3f(0.0), radius)
        self._build()

    # ---- set-up: kernel constants, statistics, sampling table --------------------------------
    def _build(self) -> None:
        from sushi_prt.sh import min_reconstruction

        scaled = self.coefficients * self.scale
        # one opaque RGB value per coefficient: new coefficients reuse the compiled kernels
        self._coeff = [
            dr.opaque(mi.Color3f, [float(v) for v in scaled[:, i]]) for i in range(scaled.shape[1])
        ]
        # signed radiance at the centres of the equal-area sub-cells, (rows*S, cols*S, 3)
        rows, cols = GRID_ROWS * GRID_SUBSAMPLES, GRID_COLS * GRID_SUBSAMPLES
        cell = dr.arange(mi.UInt32, rows * cols)
        u = (mi.Float(cell % cols) + 0.5) / cols
        v = (mi.Float(cell // cols) + 0.5) / rows
        signed = self._reconstruct(_grid_direction(mi.Point2f(u, v)), clamp=False)
        signed = np.stack([np.asarray(signed[k]) for k in range(3)], axis=-1)
        signed = signed.reshape(rows, cols, 3).astype(np.float64)

        self.max_radiance = float(max(signed.max(), 0.0))
        self.min_radiance = float(min_reconstruction(scaled).min())
        threshold = -NEGATIVE_TOLERANCE * self.max_radiance
        self.negative_fraction = float(np.mean(np.any(signed < threshold, axis=-1)))
        is_negative = self.min_radiance < threshold
        if is_negative and self.negative == "error":
            raise ValueError(
                f"{PLUGIN_NAME}: the SH reconstruction is negative (min_radiance = "
                f"{self.min_radiance:.6g}, max {self.max_radiance:.6g}, negative_fraction = "
                f"{self.negative_fraction:.4g}) and negative='error'; window the coefficients "
                "with sushi_prt.sh.dering (or pass negative='clamp' or 'allow')"
            )
        if is_negative and self.negative == "clamp":
            _log.warning(
                "%s: SH reconstruction is negative over negative_fraction = %.4g of the sphere "
                "(min_radiance = %.6g, max %.6g); emitting max(L, 0). Window the coefficients "
                "with sushi_prt.sh.dering to keep the lighting band-limited.",
                PLUGIN_NAME,
                self.negative_fraction,
                self.min_radiance,
                self.max_radiance,
            )

        # ---- sampling table: mean |L| as emitted per cell, mixed with uniform ----------------
        emitted = np.maximum(signed, 0.0) if self.negative != "allow" else np.abs(signed)
        s = GRID_SUBSAMPLES
        weight = emitted.mean(axis=-1).reshape(GRID_ROWS, s, GRID_COLS, s).mean(axis=(1, 3))
        total = weight.sum()
        uniform = np.full_like(weight, 1.0 / weight.size)
        pmf = uniform if total <= 0.0 else (1.0 - UNIFORM_FRACTION) * weight / total
        if total > 0.0:
            pmf += UNIFORM_FRACTION * uniform
        self._table = mi.DiscreteDistribution2D(pmf.astype(np.float32))  # (rows, cols)
        self._density_scale = GRID_ROWS * GRID_COLS / (4.0 * math.pi)  # pdf = pmf * this

    def _reconstruct(self, d_object, clamp: bool, active=True):
        """Σ c_i Y_i(d) of object-frame unit directions (clamped when ``clamp``)."""
        from sushi_prt.sh import eval_basis_drjit

        basis = eval_basis_drjit(d_object, self.order)
        value = mi.Color3f(0.0)
        for i, y in enumerate(basis):
            value = dr.fma(self._coeff[i], y, value)
        if clamp:
            value = dr.maximum(value, 0.0)
        return dr.select(active, value, 0.0)

    def _radiance(self, d_world, active=True):
        d = dr.normalize(self.object_from_world @ mi.Vector3f(d_world))
        return self._reconstruct(d, self.negative != "allow", active)  # "error": clamps rounding

    def _pdf_world(self, d_world, active=True):
        d = dr.normalize(self.object_from_world @ mi.Vector3f(d_world))
        return self._pdf_object(d, active)

    def _pdf_object(self, d_object, active=True):
        """Density (per sr) of :meth:`sample_direction` at an object-frame unit direction."""
        col = mi.UInt32(dr.clip(_phi_unit(d_object) * GRID_COLS, 0.0, GRID_COLS - 1.0))
        row = mi.UInt32(dr.clip((1.0 - d_object.z) * (0.5 * GRID_ROWS), 0.0, GRID_ROWS - 1.0))
        return self._table.pdf(mi.Point2u(col, row), active) * self._density_scale

    # ---- Emitter interface ---------------------------------------------------------------
    def set_scene(self, scene: mi.Scene) -> None:
        """Fit the bounding sphere to ``scene`` (Mitsuba does not call this for Python
        emitters; call it yourself to make :meth:`sample_ray` efficient)."""
        bsphere = scene.bbox().bounding_sphere()
        radius = max(1e-4, bsphere.radius * (1.0 + 1e-4))
        self.bsphere = mi.ScalarBoundingSphere3f(bsphere.center, radius)

    def eval(self, si, active=True):
        return self._radiance(-si.wi, active)

    def eval_direction(self, it, ds, active=True):
        return self._radiance(ds.d, active)

    def sample_direction(self, it, sample, active=True):
        d, pdf = self._sample_world(sample, active)
        dist = 2.0 * self.bsphere.radius
        ds = dr.zeros(mi.DirectionSample3f)
        ds.p = it.p + d * dist
        ds.n = -d
        ds.time = it.time
        ds.pdf = pdf
        ds.delta = False
        ds.emitter = mi.EmitterPtr(self)
        ds.d = d
        ds.dist = dist
        weight = dr.select(active & (pdf > 0.0), self._radiance(d, active) / pdf, 0.0)
        return ds, weight

    def pdf_direction(self, it, ds, active=True):
        return self._pdf_world(ds.d, active)

    def sample_ray(self, time, sample1, sample2, sample3, active=True):
        # direction the light comes from (table), then a point on the disk facing it
        d, pdf = self._sample_world(sample3, active)
        offset = mi.warp.square_to_uniform_disk_concentric(sample2)
        frame = mi.Frame3f(d)
        radius = self.bsphere.radius
        origin = mi.Point3f(self.bsphere.center) + radius * (
            d + frame.to_world(mi.Vector3f(offset.x, offset.y, 0.0))
        )
        ray = mi.Ray3f(origin, -d)
        ray.time = time
        area = math.pi * radius * radius
        weight = dr.select(active & (pdf > 0.0), self._radiance(d, active) * (area / pdf), 0.0)
        return ray, weight

    def bbox(self):
        return mi.ScalarBoundingBox3f()  # at infinity: no finite extent

    def to_string(self):
        return (
            f"ShEmitter[order={self.order}, scale={self.scale}, negative={self.negative!r}, "
            f"min_radiance={self.min_radiance:.6g}, negative_fraction="
            f"{self.negative_fraction:.4g}]"
        )

    def _sample_world(self, sample, active=True):
        """Table sample: world direction and its pdf (per sr).

        The pdf is recomputed from the direction (as :meth:`pdf_direction` does) rather than from
        the picked cell, so that it equals :meth:`pdf_direction` bit for bit even when float
        rounding puts a direction on the neighbouring cell's side of an edge.
        """
        cell, _, local = self._table.sample(mi.Point2f(sample), active)
        u = (mi.Float(cell.x) + local.x) * (1.0 / GRID_COLS)
        v = (mi.Float(cell.y) + local.y) * (1.0 / GRID_ROWS)
        d_object = _grid_direction(mi.Point2f(u, v))
        d = dr.normalize(self.world_from_object @ d_object)
        return d, self._pdf_world(d, active)


def sh_emitter_dict(
    coeffs: np.ndarray,
    negative: str = "clamp",
    to_world=None,
    scale: float = 1.0,
    radius: float = DEFAULT_RADIUS,
) -> dict:
    """``mi.load_dict`` entry of an ``sh_emitter`` with SH ``coeffs (3, n²)`` (or ``(n²,)``
    grey): the coefficients travel as an exact decimal string (``repr`` of each float64);
    ``to_world`` a ``mi.ScalarTransform4f`` or ``(4, 4)`` array (a rotation), or None."""
    c = np.asarray(coeffs, dtype=np.float64)
    if c.ndim == 1:
        c = c[None, :]
    if c.ndim != 2 or c.shape[0] not in (1, 3) or not c.size:
        raise ValueError(f"coeffs must have shape (3, n*n) or (n*n,), got {np.shape(coeffs)}")
    out = {
        "type": PLUGIN_NAME,
        "coefficients": " ".join(repr(float(x)) for x in c.ravel()),
        "negative": negative,
        "scale": float(scale),
        "radius": float(radius),
    }
    if to_world is not None:
        if not isinstance(to_world, mi.ScalarTransform4f):
            to_world = mi.ScalarTransform4f(np.asarray(to_world, dtype=np.float64))
        out["to_world"] = to_world
    return out


def _grid_direction(uv):
    """Object-frame direction of table coordinates ``uv`` in [0, 1)²: ``φ = 2π u`` (columns),
    ``z = 1 − 2 v`` (rows, +z first): uniform in ``uv`` is uniform in solid angle."""
    z = 1.0 - 2.0 * uv.y
    r = dr.safe_sqrt(1.0 - z * z)
    sin_phi, cos_phi = dr.sincos(dr.two_pi * uv.x)
    return mi.Vector3f(r * cos_phi, r * sin_phi, z)


def _phi_unit(d):
    """``φ / 2π`` in [0, 1) of a direction (inverse of :func:`_grid_direction`'s ``u``)."""
    phi = dr.atan2(d.y, d.x) * dr.inv_two_pi
    return dr.select(phi < 0.0, phi + 1.0, phi)


def _parse_coefficients(text) -> np.ndarray:
    if not isinstance(text, str):
        raise ValueError(
            f"{PLUGIN_NAME}: parameter 'coefficients' must be a string of 3*n*n (or n*n) floats, "
            f"got {text!r}"
        )
    try:
        values = np.array([float(x) for x in text.replace(",", " ").split()], dtype=np.float64)
    except ValueError as exc:
        raise ValueError(
            f"{PLUGIN_NAME}: parameter 'coefficients' is not a list of floats: {exc}"
        ) from None
    from sushi_prt.sh import SH_MAX_ORDER

    for channels in (1, 3):
        n2 = values.size // channels
        order = int(round(math.sqrt(n2)))
        if values.size == channels * n2 and order * order == n2 and 1 <= order <= SH_MAX_ORDER:
            if not np.all(np.isfinite(values)):
                raise ValueError(f"{PLUGIN_NAME}: parameter 'coefficients' has non-finite values")
            c = values.reshape(channels, n2)
            return np.repeat(c, 3, axis=0) if channels == 1 else c
    raise ValueError(
        f"{PLUGIN_NAME}: parameter 'coefficients' must hold 3*n*n or n*n floats with order n in "
        f"1..{SH_MAX_ORDER}, got {values.size} values"
    )


def _float_property(props, name: str, default: float, lo: float, open_lo: bool = False) -> float:
    value = props.get(name, default)
    ok = isinstance(value, (int, float)) and math.isfinite(value)
    ok = ok and (value > lo if open_lo else value >= lo)
    if not ok:
        bound = f"> {lo}" if open_lo else f">= {lo}"
        raise ValueError(
            f"{PLUGIN_NAME}: parameter {name!r} must be a finite float {bound}, got {value!r}"
        )
    return float(value)


def _rotation_property(props, name: str):
    transform = props.get(name, mi.ScalarTransform4f())
    m = np.array(transform.matrix, dtype=np.float64)
    linear = m[:3, :3]
    if not np.allclose(linear @ linear.T, np.eye(3), atol=1e-5) or np.linalg.det(linear) <= 0:
        raise ValueError(
            f"{PLUGIN_NAME}: parameter {name!r} must be a rotation (no scale, shear or "
            f"reflection), got\n{m}"
        )
    return linear


def _linear_transform(linear: np.ndarray):
    """``mi.Transform4f`` of a 3x3 matrix (no translation: directions only)."""
    m = np.eye(4, dtype=np.float32)
    m[:3, :3] = linear
    return mi.Transform4f(m)


mi.register_emitter(PLUGIN_NAME, lambda props: ShEmitter(props))
