"""Tabulated thick-object profile: Monte Carlo transport in a semi-infinite medium.

``SSSModel(tabulated)``'s kernel. The semi-infinite problem — a homogeneous medium of reduced
scattering σs′ and absorption σa with an isotropic phase function below a flat smooth
dielectric boundary of relative index η — is scale free in mean free paths 1/σt′ and depends on
α′ = σs′/σt′ and η only. :func:`walk_table` solves it once per (α′, η) by Monte Carlo, exact up
to its noise (and a stated truncation), and :class:`TabulatedProfile` turns the tables of a
material's three channels into the kernel of the SS pass (the same ``tail`` / area kernel /
hierarchy as the dipole: :mod:`sushi_prt.sss.dipole`, :mod:`sushi_prt.sss.hierarchy`).

The walks (adjoint, from the exit point; a Dr.Jit kernel, one lane per walk, seeded PCG32, so
deterministic for any thread count). Units σt′ = 1, medium z < 0, start at the origin on the
boundary going inward:

* start direction: ``"normal"`` straight down (−n: the view along the normal refracted in;
  exact for the normal view, the goal's view) or ``"cosine"`` (the outside direction drawn
  cosine weighted, weight F_t(η, μ_o)/c, refracted in: the average over views that the bake's
  view-independent exit transfer stands for; c = 1 − F_dr,ext);
* free flight of length −ln(1 − u); if it crosses z = 0 the walk is moved to the crossing and
  leaves with probability F_t(1/η, μ) (μ its cosine with the normal, 0 past the critical angle),
  else it is mirrored (Russian roulette on the Fresnel split, so each walk leaves once);
* at an interaction the weight is multiplied by α′ and the direction is drawn isotropically;
  below a weight of :data:`_ROULETTE` an unbiased roulette (survive with probability w/
  :data:`_ROULETTE`, then carry :data:`_ROULETTE`) ends the walk;
* walks still inside after ``max_steps`` interactions are truncated: their weight, an upper
  bound on the exit weight lost, is the table's ``truncated`` (only α′ ≈ 1 leaves any: at the
  default 2¹⁶ interactions and α′ = 1 (spectralon) it is 9.6e-3 of the walks' weight, so the
  exact total lies in [p_exit, p_exit + truncated]; cream red, α′ = 0.99997, 1.6e-3; none of
  the other measured channels leaves any).

Where a walk leaves, at radius r from its start, is where (by reciprocity) the light it stands
for entered. The exit weights give the table: ``p_exit`` = E[weight of the walks that leave]
and its standard error, and the radial cumulative ``tail(r)`` = E[weight leaving beyond r] on
log-spaced radii (:data:`_GRID`).

Normalisation (derived, not fitted). The bake computes T(x_o) = Σ_i K(|x_o − x_i|, A_i) t_E(x_i)
with t_E the Fresnel-weighted irradiance transfer (E_t = π L·t_E the irradiance that enters)
and shades L_o = F_t(η, n·ω_o) L·T (:mod:`sushi_prt.sss.dipole`). A uniform sky L over a flat
slab gives t_E = c and so L_o = F_t(η, μ_o) c L ∫K dA. The exact radiance leaving along the
normal is F_t(η, 1) L p_exit("normal") (the adjoint walk above: F_t(η, 1) on the way in, the
sky L where it leaves; the η² radiance factors of the two crossings cancel). Hence::

    ∫ K dA = p_exit / c,     K(r) = −(d tail / d(π r²)) σt′² / c   (mm⁻²)

and a thick slab's bake gives F_t(η, 1) p_exit L along the normal: exact for the "normal"
table; the "cosine" table gives the view-averaged exitance instead (by reciprocity, B = π L c
p_exit("cosine")), so its value along the normal differs by the slab's departure from a
Fresnel-shaped exit distribution (measured in ``benchmarks/sss_profiles.py``).

Measured (``benchmarks/sss_profiles.py``, 2^20 walks per channel): on the 12 measured
materials' thick slabs every channel with ``volpath`` >= 0.1 within 0.95 % of it (spectralon
−0.9 %, its truncation), the three below within 0.0006 absolute; p_exit's standard error 1e-4 to
4e-4. A table takes 1.3 s (ketchup red) to 15 s (marble red,
α′ = 0.999) per channel on 2 shared cores and is cached on disk (:func:`_cached_table`).

Public names: :data:`STARTS`, :data:`DEFAULT_WALKS`, :class:`WalkTable`, :func:`walk_table`,
:class:`TabulatedProfile`, :func:`tabulated_profile`, :func:`thick_object_profile`,
:func:`table_settings`, :func:`tabulated_slab_radiance`.

References: S. Chandrasekhar, "Radiative Transfer" (1950), ch. V (the index-matched check,
``tests/test_tabulated.py``); M. Pharr, W. Jakob, G. Humphreys, "Physically Based Rendering",
3rd ed., §15.5 (pbrt-v3 tabulates its BSSRDF profile per albedo the same way, from photon beam
diffusion rather than walks); H. W. Jensen et al. 2001 (the bake convention).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import drjit as dr
import numpy as np
from scipy.interpolate import CubicSpline

from ..base.atomic import atomic_write
from ..base.backend import array_namespace
from ..base.materials import DipoleMaterial, fresnel_transmittance
from ..sh.transfer import diffuse_transmittance

__all__ = [
    "DEFAULT_WALKS",
    "STARTS",
    "TabulatedProfile",
    "WalkTable",
    "tabulated_profile",
    "table_settings",
    "tabulated_slab_radiance",
    "thick_object_profile",
    "walk_table",
]

log = logging.getLogger(__name__)

_arrays = array_namespace()
Bool, Float32, Float64, UInt32, UInt64, PCG32 = (
    _arrays.Bool,
    _arrays.Float32,
    _arrays.Float64,
    _arrays.UInt32,
    _arrays.UInt64,
    _arrays.PCG32,
)

STARTS = ("normal", "cosine")  # walk_table(start=...): module docstring
DEFAULT_WALKS = 1 << 20  # walks per table (p_exit's stderr: benchmarks/sss_profiles.py)
DEFAULT_START = "normal"
DEFAULT_MAX_STEPS = 1 << 16  # interactions before a walk is truncated (module docstring)
_ROULETTE = 1e-3  # weight below which the walk plays Russian roulette
_PCG_STATE = 0x853C49E6748FEA9B  # PCG32's default state; the seed is added to it
_LAUNCH = 1 << 18  # walks per kernel launch (progress is reported per launch)
#: Radii of the cumulative table, mean free paths: 2^-14 … 2^14 at 32 per octave.
_GRID = np.exp2(np.arange(-14 * 32, 14 * 32 + 1) / 32.0)

Progress = Callable[[int, int], None]  # (walks done, walks in all)


@dataclass(frozen=True, eq=False)
class WalkTable:
    """The semi-infinite medium's exit statistics for one (α′, η, start), σt′ = 1.

    ===============  ========  =====================================================
    Field            Shape     Meaning
    ===============  ========  =====================================================
    ``alpha``        scalar    single-scattering albedo α′ of the reduced medium
    ``eta``          scalar    relative index of refraction (medium / outside)
    ``start``        str       start direction (:data:`STARTS`)
    ``walks``        int       number of walks
    ``p_exit``       scalar    E[weight leaving the medium]
    ``stderr``       scalar    its standard error (over the walks)
    ``truncated``    scalar    E[weight still inside at the step cap] (an upper bound on
                               the exit weight the cap loses)
    ``radii``        (G,)      radii r_k, mean free paths (:data:`_GRID`)
    ``tail``         (G,)      E[weight leaving beyond r_k]; tail at 0 is ``p_exit``
    ``mean_steps``   scalar    interactions per walk (the cost)
    ===============  ========  =====================================================
    """

    alpha: float
    eta: float
    start: str
    walks: int
    p_exit: float
    stderr: float
    truncated: float
    radii: np.ndarray
    tail: np.ndarray
    mean_steps: float


def walk_table(
    alpha: float,
    eta: float,
    *,
    start: str = DEFAULT_START,
    walks: int = DEFAULT_WALKS,
    seed: int = 0,
    max_steps: int = DEFAULT_MAX_STEPS,
    progress: Progress | None = None,
) -> WalkTable:
    """Monte Carlo exit table of the semi-infinite medium (module docstring), σt′ = 1.

    ``alpha`` in [0, 1], ``eta`` > 0 and finite, ``start`` one of :data:`STARTS`, ``walks`` and
    ``max_steps`` >= 1, else ``ValueError`` naming the argument. Deterministic: the same
    arguments give the same table (one PCG32 stream per walk, ``seed`` its state)."""
    alpha, eta = float(alpha), float(eta)
    if not (0.0 <= alpha <= 1.0):
        raise ValueError(f"walk_table: alpha must be in [0, 1], got {alpha}")
    if not (np.isfinite(eta) and eta > 0):
        raise ValueError(f"walk_table: eta must be finite and > 0, got {eta}")
    if start not in STARTS:
        raise ValueError(f"walk_table: start must be one of {', '.join(STARTS)}, got {start!r}")
    walks, max_steps = int(walks), int(max_steps)
    if walks < 1 or max_steps < 1:
        raise ValueError(f"walk_table: walks and max_steps must be >= 1, got {walks}, {max_steps}")
    radius, weight, left, steps = [], [], [], []
    for lo in range(0, walks, _LAUNCH):
        n = min(_LAUNCH, walks - lo)
        out = _walks(alpha, eta, start, lo, n, int(seed), max_steps)
        radius.append(out[0])
        weight.append(out[1])
        left.append(out[2])
        steps.append(out[3])
        if progress is not None:
            progress(lo + n, walks)
    radius, weight = np.concatenate(radius), np.concatenate(weight)
    left, steps = np.concatenate(left), np.concatenate(steps)
    if not (np.all(np.isfinite(radius)) and np.all(np.isfinite(weight))):
        raise RuntimeError("walk_table: non-finite walk result")  # pragma: no cover
    p_exit = float(weight.mean())
    stderr = float(weight.std(ddof=1) / np.sqrt(walks)) if walks > 1 else float("inf")
    # tail(r_k) = E[w; r > r_k]: weights sorted by radius, summed from the far end
    order = np.argsort(radius, kind="stable")
    cumulative = np.concatenate([np.cumsum(weight[order][::-1])[::-1], [0.0]])
    first_beyond = np.searchsorted(radius[order], _GRID, side="right")
    tail = cumulative[first_beyond] / walks
    return WalkTable(
        alpha=alpha,
        eta=eta,
        start=start,
        walks=walks,
        p_exit=p_exit,
        stderr=stderr,
        truncated=float(left.sum() / walks),
        radii=_GRID.copy(),
        tail=tail,
        mean_steps=float(steps.mean()),
    )


@dataclass(frozen=True, eq=False)
class TabulatedProfile:
    """A material's tabulated kernel: one :class:`WalkTable` per channel, in the bake's units.

    The kernel K(r) (mm⁻²) of the SS pass (module docstring: Normalisation) with what the
    scatter sums need of it, per channel ``c`` at squared distances ``r2`` (mm², any shape):
    :meth:`tail_channel` ∫_r^∞ K 2πs ds (the area kernel and the cut-off use it, as the
    dipole's closed form), :meth:`rd_channel` K itself and :meth:`diffuse_reflectance` ∫K dA
    (the analogue of the dipole's R_d,total). The hierarchy's expansion of a node about its
    mean also needs K′ and K″: :meth:`node_tables`.

    The tail is the walks' cumulative (no smoothing), linear in log r between the grid radii
    and linear in r below the first (2⁻¹⁴ mean free paths, where the exits are single
    scatterings near the start). K is the derivative of a cubic spline through ln K on the
    grid's quarter octaves (K from the cumulative's differences over each: smooth where it
    matters, the node expansion's second-order term, ≲ (size/r)²/8 of a node's weight).
    """

    material: DipoleMaterial
    tables: tuple[WalkTable, WalkTable, WalkTable]
    _splines: dict = field(default_factory=dict, repr=False)  # channel -> (K, K′/r, K″)

    def diffuse_reflectance(self) -> np.ndarray:
        """∫ K dA = p_exit / (1 − F_dr,ext) per channel, ``(3,)``."""
        return np.array([t.p_exit for t in self.tables]) / diffuse_transmittance(self.material.eta)

    @property
    def sigma_t(self) -> np.ndarray:
        """σt′ per channel (mm⁻¹): the tables' unit of length is 1/σt′."""
        return self.material.sigma_t_prime

    @property
    def eta(self) -> float:
        return self.material.eta

    def length_scale(self, c: int) -> float:
        """A radius (mm) inside the bulk of channel ``c``'s kernel: the median exit radius."""
        table = self.tables[c]
        k = int(np.searchsorted(-table.tail, -0.5 * table.p_exit))
        return float(table.radii[min(k, len(table.radii) - 1)] / self.sigma_t[c])

    def cutoff_radius(self, tolerance: float, criterion: str = "energy") -> float:
        """:func:`sushi_prt.sss.dipole.cutoff_radius` of the tables (mm): the smallest grid
        radius beyond which the tail (``"energy"``) or K (``"value"``) is below ``tolerance``
        of its value at the first grid radius, the largest over the channels."""
        radius = 0.0
        for c, table in enumerate(self.tables):
            if criterion == "energy":
                level = table.tail
            else:
                level = self._spline_values(c)[0]
            below = np.flatnonzero(level[::-1] >= tolerance * level[0])
            k = len(level) - 1 - int(below[0]) if below.size else 0
            k = min(k + 1, len(level) - 1)
            radius = max(radius, float(table.radii[k] / self.sigma_t[c]))
        return radius

    def tail_channel(self, c: int, r2) -> np.ndarray:
        """∫_r^∞ K 2πs ds of channel ``c`` at squared distances ``r2`` (mm²), same shape."""
        r = np.sqrt(np.asarray(r2, dtype=np.float64)) * self.sigma_t[c]
        table = self.tables[c]
        u = np.log2(np.maximum(r, _GRID[0]))
        out = np.interp(u, _LOG_GRID, table.tail, right=0.0)
        near = r < _GRID[0]  # linear in r from p_exit at 0
        if np.any(near):
            ramp = table.p_exit + (table.tail[0] - table.p_exit) * r / _GRID[0]
            out = np.where(near, ramp, out)
        return out / diffuse_transmittance(self.material.eta)

    def rd_channel(self, c: int, r2) -> np.ndarray:
        """K of channel ``c`` at squared distances ``r2`` (mm²), same shape (mm⁻²)."""
        f, _, _ = self._node_values(c, np.sqrt(np.asarray(r2, dtype=np.float64)))
        return f

    def node_tables(self) -> tuple[float, float, np.ndarray]:
        """K, K′/r and K″ of the three channels on the grid, in units of σt′ (multiply by
        σt′², σt′⁴, σt′⁴ for mm): ``(u0, per_unit, table (3, 3, G) float32)``, u = log2(r σt′),
        grid index (u − u0) · per_unit (the hierarchy's Dr.Jit lookup)."""
        out = np.stack([np.stack(self._spline_values(c)) for c in range(3)])
        return float(_LOG_GRID[0]), float(1.0 / (_LOG_GRID[1] - _LOG_GRID[0])), out

    def _node_values(self, c: int, r: np.ndarray):
        """(K, K′/r, K″) at distances ``r`` (mm) by linear interpolation of the grid."""
        values = self._spline_values(c)
        u = np.log2(np.maximum(r * self.sigma_t[c], _GRID[0]))
        scale = (self.sigma_t[c] ** 2, self.sigma_t[c] ** 4, self.sigma_t[c] ** 4)
        return tuple(
            np.interp(u, _LOG_GRID, v, right=0.0) * s for v, s in zip(values, scale, strict=True)
        )

    def _spline_values(self, c: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if c not in self._splines:
            c_ext = diffuse_transmittance(self.material.eta)
            self._splines[c] = _spline_values(self.tables[c], c_ext)
        return self._splines[c]


def tabulated_profile(
    material: DipoleMaterial,
    *,
    start: str = DEFAULT_START,
    walks: int | None = None,
    seed: int = 0,
    progress: Progress | None = None,
) -> TabulatedProfile:
    """The :class:`TabulatedProfile` of ``material`` (its three channels' :func:`walk_table`,
    computed once per (α′, η, start, walks, seed) in this process; ``progress(done, total)``
    over the walks of the tables still to compute). ``walks`` defaults to
    :data:`DEFAULT_WALKS` (read at the call)."""
    walks = DEFAULT_WALKS if walks is None else int(walks)
    if start not in STARTS:
        raise ValueError(
            f"tabulated_profile: start must be one of {', '.join(STARTS)}, got {start!r}"
        )
    keys = [(float(a), float(material.eta), start, walks, int(seed)) for a in material.alpha_prime]
    missing = [k for k in dict.fromkeys(keys) if k not in _TABLES]
    total = len(missing) * walks
    for j, key in enumerate(missing):
        report = None
        if progress is not None:
            report = lambda done, _all, j=j: progress(j * walks + done, total)  # noqa: E731
        _TABLES[key] = _cached_table(key, report)
    return TabulatedProfile(material, tuple(_TABLES[k] for k in keys))


def thick_object_profile(material: DipoleMaterial, **kwargs) -> TabulatedProfile:
    """The thick-object kernel of ``material``: its :class:`TabulatedProfile` with the
    defaults (``SSSModel(tabulated)``; what ``auto`` uses where an object is thick)."""
    return tabulated_profile(material, **kwargs)


def table_settings() -> dict:
    """What the tables of a bake depend on besides the medium (JSON values): walks, seed,
    start, step cap and :data:`TABLE_VERSION`. Part of a tabulated bake's key and settings."""
    return {
        "walks": DEFAULT_WALKS,
        "seed": 0,
        "start": DEFAULT_START,
        "max_steps": DEFAULT_MAX_STEPS,
        "table_version": TABLE_VERSION,
    }


def tabulated_slab_radiance(profile: TabulatedProfile, radiance: float = 1.0) -> np.ndarray:
    """The tabulated model's radiance leaving a flat semi-infinite slab along its normal under a
    uniform sky of ``radiance`` (subsurface light only): F_t(η, 1) p_exit L per channel, ``(3,)``
    (module docstring: Normalisation; exact for the ``"normal"`` start up to the walks' noise
    and truncation)."""
    exit_ = float(fresnel_transmittance(1.0, profile.eta))
    return exit_ * np.array([t.p_exit for t in profile.tables]) * float(radiance)


_TABLES: dict[tuple, WalkTable] = {}  # the tables of this process, by (α′, η, start, walks, seed)
#: Version of the walks' estimator: part of the on-disk cache's key (bump when walk_table's
#: numbers change).
TABLE_VERSION = 2
_LOG_GRID = np.log2(_GRID)


# ---- private helpers ----------------------------------------------------------------------


def _cache_dir() -> Path | None:
    """Where walk tables are kept between runs: ``$SUSHI_PRT_CACHE/sss_tables`` (``off``: not
    kept), else ``~/.cache/sushi-prt/sss_tables``."""
    root = os.environ.get("SUSHI_PRT_CACHE")
    if root == "off":
        return None
    base = Path(root) if root else Path.home() / ".cache" / "sushi-prt"
    return base / "sss_tables"


def _cached_table(key: tuple, progress: Progress | None) -> WalkTable:
    """:func:`walk_table` of ``key`` = (α′, η, start, walks, seed), read from the on-disk cache
    when there (keyed by the exact arguments and :data:`TABLE_VERSION`), else computed and
    written atomically (a cache that cannot be written is only logged)."""
    alpha, eta, start, walks, seed = key
    folder = _cache_dir()
    name = hashlib.sha256(
        json.dumps(
            [TABLE_VERSION, alpha.hex(), eta.hex(), start, walks, seed, DEFAULT_MAX_STEPS]
        ).encode()
    ).hexdigest()[:32]
    path = None if folder is None else folder / f"{name}.npz"
    if path is not None and path.exists():
        try:
            with np.load(path) as data:
                scalars = data["scalars"]
                table = WalkTable(
                    alpha=alpha,
                    eta=eta,
                    start=start,
                    walks=walks,
                    p_exit=float(scalars[0]),
                    stderr=float(scalars[1]),
                    truncated=float(scalars[2]),
                    radii=_GRID.copy(),
                    tail=np.asarray(data["tail"], dtype=np.float64),
                    mean_steps=float(scalars[3]),
                )
            if table.tail.shape == _GRID.shape and np.all(np.isfinite(table.tail)):
                return table
        except (OSError, KeyError, ValueError) as exc:
            log.warning("tabulated profile: ignoring unreadable cache %s (%s)", path, exc)
    log.info("tabulated profile: %d walks for alpha' %.6g, eta %.4g (%s start)", walks, *key[:3])
    began = time.perf_counter()

    def report(done: int, total: int) -> None:
        elapsed = time.perf_counter() - began
        eta_s = elapsed * (total - done) / max(done, 1)
        log.info(
            "tabulated profile: alpha' %.6g, %d/%d walks, ETA %.0f s", alpha, done, total, eta_s
        )
        if progress is not None:
            progress(done, total)

    table = walk_table(alpha, eta, start=start, walks=walks, seed=seed, progress=report)
    log.info(
        "tabulated profile: alpha' %.6g done in %.1f s (p_exit %.5f ± %.1e, truncated %.1e)",
        alpha,
        time.perf_counter() - began,
        table.p_exit,
        table.stderr,
        table.truncated,
    )
    if path is not None:
        scalars = np.array([table.p_exit, table.stderr, table.truncated, table.mean_steps])
        try:
            atomic_write(
                path,
                lambda tmp: _save_npz(tmp, scalars=scalars, tail=table.tail),
                suffix=".npz",
            )
        except OSError as exc:
            log.warning("tabulated profile: could not cache %s (%s)", path, exc)
    return table


def _save_npz(tmp: str, **arrays) -> None:
    with open(tmp, "wb") as handle:
        np.savez(handle, **arrays)


def _spline_values(table: WalkTable, c_ext: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(K, K′/r, K″) on the grid (units of σt′), from ln K on the grid's octaves (cubic
    spline of u = ln r; K = e^φ: K′ = K φ′/r, K″ = K (φ″ + φ′² − φ′)/r²); 0 beyond the last
    octave with exits."""
    step = 8  # grid points per bin: a quarter octave
    edges = table.radii[::step]
    mass = -np.diff(table.tail[::step])  # weight leaving in each octave
    centre = np.sqrt(edges[:-1] * edges[1:])
    density = mass / (np.pi * (edges[1:] ** 2 - edges[:-1] ** 2)) / c_ext
    good = mass > 0
    # the octaves from the last empty one below the bulk up to the last with exits (ln K needs
    # K > 0; an empty octave among the first ones ends the run there)
    last = int(np.flatnonzero(good)[-1]) if good.any() else -1
    empty = np.flatnonzero(~good[: last + 1])
    first = int(empty[-1]) + 1 if empty.size else 0
    good[:] = False
    good[first : last + 1] = True
    u = np.log(centre[good])
    r = table.radii
    f = np.zeros(len(r))
    f1 = np.zeros(len(r))
    f2 = np.zeros(len(r))
    if good.sum() >= 4:
        spline = CubicSpline(u, np.log(density[good]), bc_type="natural")
        x = np.log(r)
        inside = x <= u[-1]
        x_in = np.clip(x[inside], u[0], None)
        phi, d1, d2 = spline(x_in), spline(x_in, 1), spline(x_in, 2)
        rr = r[inside]
        f[inside] = np.exp(phi)
        f1[inside] = f[inside] * d1 / rr**2
        f2[inside] = f[inside] * (d2 + d1 * d1 - d1) / rr**2
    return f, f1, f2


def _fresnel_out(cos_i: Float32, eta) -> Float32:
    """Unpolarised F_t leaving the medium of relative index ``eta`` at inside cosine ``cos_i``
    (> 0): :func:`sushi_prt.base.materials.fresnel_transmittance` ``(cos_i, 1/eta)`` in Dr.Jit."""
    rel = 1.0 / eta  # outside / inside
    sin_t2 = (1.0 - cos_i * cos_i) / (rel * rel)
    cos_t = dr.safe_sqrt(1.0 - sin_t2)
    r_s = (cos_i - rel * cos_t) / (cos_i + rel * cos_t)
    r_p = (rel * cos_i - cos_t) / (rel * cos_i + cos_t)
    reflect = 0.5 * (r_s * r_s + r_p * r_p)
    return dr.select(sin_t2 >= 1.0, 0.0, dr.clip(1.0 - reflect, 0.0, 1.0))


def _walks(
    alpha: float, eta: float, start: str, offset: int, n: int, seed: int, max_steps: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Walks ``offset`` … ``offset + n − 1`` (module docstring): per walk its exit radius
    (mean free paths), exit weight (0 if it did not leave), weight left at the step cap and
    number of interactions, each ``(n,)`` float64.

    The walks advance in rounds of at most :data:`_ROUND` flights; after each round the walks
    still going are packed into a new, smaller launch. Their lengths are heavy tailed at
    α′ ≈ 1 and a SIMD packet runs as long as its longest walk, so packing saves most of the
    work there. Each walk's random stream goes with it, so the result does not depend on the
    rounds."""
    rng = _streams(offset, n, seed)
    state = _start(rng, start, eta, n)
    radius = np.zeros(n)
    exit_weight = np.zeros(n)
    left = np.zeros(n)
    steps = np.zeros(n)
    alive = np.arange(n)
    while alive.size:
        state = _advance(state, alpha, eta, max_steps)
        weight, going, out_w, out_r, done_steps = (
            np.asarray(state["weight"], dtype=np.float64),
            np.asarray(state["going"], dtype=bool),
            np.asarray(state["exit_weight"], dtype=np.float64),
            np.asarray(state["radius"], dtype=np.float64),
            np.asarray(state["steps"], dtype=np.float64),
        )
        capped = ~going & (out_w == 0.0) & (done_steps >= max_steps)
        finished = ~going
        ids = alive[finished]
        exit_weight[ids] = out_w[finished]
        radius[ids] = out_r[finished]
        left[ids] = np.where(capped[finished], weight[finished], 0.0)
        steps[ids] = done_steps[finished]
        if going.all():
            continue
        keep = np.flatnonzero(going)
        alive = alive[keep]
        if alive.size:
            state = _pack(state, keep)
    return radius, exit_weight, left, steps


def _streams(offset: int, n: int, seed: int):
    """PCG32 streams of walks ``offset`` … ``offset + n − 1``: walk i's stream is O'Neill's
    pcg32 seeded with (state ``_PCG_STATE + seed``, sequence i), whatever the launch it is in
    (Dr.Jit's own seeding mixes in the lane, so it is done here)."""
    multiplier = UInt64(0x5851F42D4C957F2D)
    index = UInt64(np.arange(offset, offset + n, dtype=np.uint64))
    inc = (index << 1) | 1
    state = inc  # pcg32_srandom: state = 0, step, += initstate, step
    state = state + UInt64((_PCG_STATE + seed) % (1 << 64))
    state = state * multiplier + inc
    rng = PCG32(n)
    rng.state, rng.inc = state, inc
    return rng


_ROUND = 256  # flights per launch of _advance (the walks still going are then packed)

_STATE = ("x", "y", "z", "dx", "dy", "dz", "weight", "exit_weight", "radius", "steps", "going")


def _start(rng, start: str, eta: float, n: int) -> dict:
    """The walks' initial state (module docstring: start direction), Dr.Jit arrays of ``n``."""
    zero = dr.zeros(Float32, n)
    if start == "normal":
        dx, dz = zero, -dr.ones(Float32, n)
        weight = dr.ones(Float32, n)
    else:
        # outside cosine drawn ∝ μ_o (pdf 2μ_o over μ_o ∈ [0, 1]), weight F_t(η, μ_o) / c;
        # F_t is symmetric in the two sides' angles (materials.fresnel_transmittance)
        mu_o = dr.sqrt(rng.next_float32())
        sin_i = dr.safe_sqrt(1.0 - mu_o * mu_o) / eta
        cos_i = dr.safe_sqrt(1.0 - sin_i * sin_i)
        dx, dz = sin_i, -cos_i
        weight = _fresnel_out(cos_i, eta) / diffuse_transmittance(eta)
    return {
        "rng": rng,
        "x": Float32(zero),
        "y": Float32(zero),
        "z": Float32(zero),
        "dx": Float32(dx),
        "dy": Float32(zero),
        "dz": Float32(dz),
        "weight": Float32(weight),
        "exit_weight": Float32(zero),  # weight of the walk when it left
        "radius": Float32(zero),  # its distance from the start when it left (mfp)
        "steps": dr.zeros(UInt32, n),  # interactions so far
        "going": weight > 0.0,
    }


def _pack(state: dict, keep: np.ndarray) -> dict:
    """The walks ``keep`` of ``state`` (their random streams included) as a new state."""
    index = UInt32(keep.astype(np.uint32))
    out = {name: dr.gather(type(state[name]), state[name], index) for name in _STATE}
    rng = PCG32(len(keep))
    rng.state = dr.gather(UInt64, state["rng"].state, index)
    rng.inc = dr.gather(UInt64, state["rng"].inc, index)
    out["rng"] = rng
    return out


@dr.syntax
def _advance(state: dict, alpha: float, eta: float, max_steps: int) -> dict:
    """At most :data:`_ROUND` flights of every walk of ``state`` (module docstring); returns
    the new state, evaluated."""
    rng = state["rng"]
    x, y, z = state["x"], state["y"], state["z"]
    dx, dy, dz = state["dx"], state["dy"], state["dz"]
    weight, exit_weight, radius = state["weight"], state["exit_weight"], state["radius"]
    steps, going = state["steps"], state["going"]
    # the medium as opaque values: one compiled kernel for every (α′, η, cap)
    alpha, eta = dr.opaque(Float32, alpha), dr.opaque(Float32, eta)
    cap = dr.opaque(UInt32, max_steps)
    # ---- loop state ------------------------------------------------------------------------
    flights = dr.zeros(UInt32, dr.width(x))  # flights in this round
    one = Float32(1.0)
    active = Bool(going)

    while dr.hint(active, max_iterations=-1, label="sss_walk_table"):
        # ---- free flight, clipped at the boundary -------------------------------------------
        t = -dr.log(one - rng.next_float32())
        to_boundary = dr.select(dz > 0.0, -z / dr.select(dz > 0.0, dz, one), float("inf"))
        hit = to_boundary <= t
        s = dr.select(hit, to_boundary, t)
        x = dr.fma(s, dx, x)
        y = dr.fma(s, dy, y)
        z = dr.select(hit, 0.0, dr.fma(s, dz, z))
        # ---- boundary: leave with probability F_t, else mirror ------------------------------
        u = rng.next_float32()
        leave = hit & (u < _fresnel_out(dz, eta))
        exit_weight = dr.select(leave, weight, exit_weight)
        radius = dr.select(leave, dr.sqrt(x * x + y * y), radius)
        dz = dr.select(hit, -dz, dz)
        # ---- interaction: absorption weight, isotropic direction, roulette ------------------
        scatter = ~hit
        weight = dr.select(scatter, weight * alpha, weight)
        cos_t = 1.0 - 2.0 * rng.next_float32()
        phi = 2.0 * np.pi * rng.next_float32()
        sin_t = dr.safe_sqrt(1.0 - cos_t * cos_t)
        dx = dr.select(scatter, sin_t * dr.cos(phi), dx)
        dy = dr.select(scatter, sin_t * dr.sin(phi), dy)
        dz = dr.select(scatter, cos_t, dz)
        steps = dr.select(scatter, steps + 1, steps)
        low = scatter & (weight < _ROULETTE)
        v = rng.next_float32()
        dead = low & (v * _ROULETTE >= weight)
        weight = dr.select(low, dr.select(dead, 0.0, _ROULETTE), weight)
        going = ~leave & ~dead & (steps < cap)
        flights += 1
        active = going & (flights < _ROUND)

    out = {
        "rng": rng,
        "x": x,
        "y": y,
        "z": z,
        "dx": dx,
        "dy": dy,
        "dz": dz,
        "weight": weight,
        "exit_weight": exit_weight,
        "radius": radius,
        "steps": steps,
        "going": going,
    }
    dr.eval(out["rng"].state, *(out[name] for name in _STATE))
    return out
