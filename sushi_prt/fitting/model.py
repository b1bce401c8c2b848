"""Fitting dipole coefficients to images: a differentiable dipole kernel in Dr.Jit.

Given the fixed geometry of a translucent object (surface samples, the exit points that the
image sees and the (exit, sample) pairs within a cut-off), the irradiance each sample receives
and a target image, :func:`fit` finds the reduced scattering σs' and absorption σa per colour
channel (η fixed) whose dipole image matches the target. The forward model is the one of
:func:`sushi_prt.sss.dipole.scatter_sum`, with the same normalisation :func:`dipole.area_kernel`
(R_d integrated over each sample's disc of radius ρ = √(A/π))::

    B[o, c]   = Σ_(o, i) K_c(r_oi, ρ_i) E[i, c]                 exit radiance (radiant exitance)
    img[p, c] = f[p] Σ_(q: pixel q = p) w_q B[exit_q, c]         image, f = outgoing Fresnel · tint

with ``E`` the (lighting-applied, entry-Fresnel-weighted) irradiance, fixed while fitting.

Public names:

- :func:`area_kernel_dr`: the kernel of :func:`dipole.area_kernel` in Dr.Jit (``Float64`` of
  the variant's namespace, :func:`sushi_prt.base.backend.array_namespace`), differentiable
  w.r.t. σs' and σa. It agrees with numpy to ~1e-13 relative for ρ >= 0.3 mm; for discs far
  smaller than z_r = 1/σt' both lose digits alike in the difference D(r + ρ) − D(r − ρ) (~1e-9
  at ρ = 1 µm), and agree to ~1e-15 of the terms that cancel (Dr.Jit's exp is within 2 ulp of
  libm's).
- :class:`FitProblem`: the fixed data (pairs, disc radii, irradiance, pixel map, target, mask);
  :func:`build_pairs` finds the pairs with a k-d tree.
- :func:`render` (numpy, through :func:`dipole.area_kernel`: independent of Dr.Jit) and
  :func:`render_dr` (Dr.Jit): the image of a material, ``(H, W, 3)``.
- :func:`to_params`, :func:`from_params` (numpy) and :func:`from_params_dr` (Dr.Jit): the fit's
  parameterisation (below).
- :func:`loss`, :func:`loss_and_gradient`: the objective and its gradient (reverse-mode AD);
  :func:`residuals_and_jacobian`: the residuals and their Jacobian (forward mode, for
  Levenberg–Marquardt).
- :func:`fit` → :class:`FitResult`: Adam, then Levenberg–Marquardt.
- :func:`header_options`: a material's coefficients as header options (``fit.json``'s line).

Parameterisation. Per channel the fit works on ::

    u = log(1 − α')     v = log ℓd,  ℓd = 1/σtr,  σtr = √(3 σa σt')

and maps back with α' = 1 − e^u, σtr = e^{−v}, σt' = σtr / √(3 (1 − α')), σs' = α' σt',
σa = (1 − α') σt'. Why: the total diffuse reflectance R_d,total depends on α' only and sets the
overall brightness, while ℓd sets the width of the blur (how far light bleeds past a shadow edge
or through a thin part). The two are nearly orthogonal in the image. σa and σs' each change
both, so in (σa, σs') the loss is a long, curved, ill-conditioned valley (the ridge of
REFERENCE.md) where gradient steps zig-zag. The logarithms keep every coefficient positive
without constraints and make steps scale-free (a step of 0.01 is a 1 % change at any
magnitude); and albedos close to 1 (marble α' = 0.999) would be crushed together in plain α'
units, while log(1 − α') spreads them out (0.99 → −4.6, 0.999 → −6.9). σa = 0 (spectralon) has
u = −∞ and ℓd = ∞, so :func:`to_params` refuses it with a ``ValueError``: give such a start a
small σa instead. The optimiser keeps u in [−30, −1e-6] (α' in (1e-6, 1)).

Loss. The mean over masked pixels and the three channels of the squared relative error::

    L = mean_(p in mask, c) ((img[p, c] − target[p, c]) / max(target[p, c], floor_c))²

Relative, so dark and bright channels and regions weigh alike (the shadow side and the
terminator, which carry the blur width, are dim). The floor keeps near-black pixels from
dominating: by default 1 % of the channel's largest masked target value
(:attr:`FitProblem.floor` sets an absolute value instead).

Optimiser. :func:`fit` runs Adam on the six parameters (gradients by Dr.Jit's reverse mode,
``dr.backward_from``), then Levenberg–Marquardt steps on the relative residuals: a channel's
image depends only on its own (u, v), so the Jacobian is block diagonal and two forward-mode
passes (``dr.forward_to``) give all of it; each channel solves a 2×2 system with its own
damping. In the synthetic tests (``tests/test_fit.py``) 30 Adam steps and 5–6 LM steps from a
start off by ×2 and ×0.5 recover every coefficient to ~1e-15 relative (LM alone, 12 steps,
does too; Adam alone reaches ~1e-7 in 300 steps).

Determinism. Dr.Jit's atomic scatter-add rounds in a scheduling-dependent order, so no sum uses
it: the pairs are laid out sorted by exit in chunks of a fixed width and summed with two
``dr.block_sum(..., mode="evaluated")`` (the second gathers each exit's chunk sums, every chunk
once). The reverse pass seeds each pair's kernel value with dL/dB[exit] · E[sample] and sums
the per-pair gradients with an evaluated ``dr.sum``. The pixel map, the loss and the optimiser
are numpy (scipy.sparse). Repeated fits give bit-identical results.

Cost: one forward evaluation is ~P · 250 flops per channel (≈ 35 ms per channel for 3 M pairs on
2 cores); a gradient is ~2.5 of them, a Levenberg–Marquardt step ~5. Memory: ~6 float64 per
pair, plus 4 per pair for one channel during the reverse pass.

Units: mm, mm⁻¹, mm² as in :mod:`sushi_prt.sss.dipole`. Channel order R, G, B.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable
from dataclasses import dataclass, field

import drjit as dr  # the package's __init__ has pointed Dr.Jit at a usable libLLVM
import numpy as np
import scipy.sparse
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from ..base.backend import array_namespace
from ..base.errors import SetupError
from ..base.materials import DipoleMaterial
from ..sss import dipole

# Dr.Jit array types of sushi-prt's variant (drjit.llvm.ad by default, drjit.cuda.ad on a GPU)
_arrays = array_namespace()
Bool, Float64, UInt32 = _arrays.Bool, _arrays.Float64, _arrays.UInt32

__all__ = [
    "FitProblem",
    "FitResult",
    "area_kernel_dr",
    "build_pairs",
    "fit",
    "header_options",
    "from_params",
    "from_params_dr",
    "loss",
    "loss_and_gradient",
    "render",
    "render_dr",
    "residuals_and_jacobian",
    "to_params",
]

log = logging.getLogger(__name__)

DEFAULT_RELATIVE_FLOOR = 1e-2  # default loss floor: this share of a channel's largest target
U_RANGE = (-30.0, -1e-6)  # u = log(1 − α') is kept in here: α' in (1e-6, 1 − 1e-13)
V_RANGE = (-30.0, 30.0)  # v = log ℓd (mm)

_ADAM_BETAS = (0.9, 0.999)
_ADAM_EPS = 1e-8
_LM_DAMPING = 1e-3  # initial Levenberg–Marquardt damping (relative to diag(JᵀJ))
_LM_MAX_DAMPING = 1e12
_LM_REL_DECREASE = 1e-12  # a channel has converged when its loss drops by less than this share
_LM_MIN_STEP = 1e-10  # ... or its step is shorter than this (in u, v)


# ---------------------------------------------------------------------------------------------
# The kernel in Dr.Jit
# ---------------------------------------------------------------------------------------------


def area_kernel_dr(
    sigma_s_prime: Float64, sigma_a: Float64, eta: float, r: Float64, rho: Float64
) -> Float64:
    """:func:`sushi_prt.sss.dipole.area_kernel` of one channel in Dr.Jit, differentiable w.r.t. the
    coefficients.

    ==================  ==================  ===============================================
    Argument            Type                Meaning
    ==================  ==================  ===============================================
    ``sigma_s_prime``   Float64 (1 or P)    reduced scattering σs' (mm⁻¹), > 0
    ``sigma_a``         Float64 (1 or P)    absorption σa (mm⁻¹), >= 0 (> 0 for gradients:
                                            σtr = √(3 σa σt') has an infinite slope at 0)
    ``eta``             float               relative index of refraction (not differentiated)
    ``r``               Float64 (P,)        exit-to-sample distances (mm), >= 0
    ``rho``             Float64 (P,)        disc radii √(A/π) of the samples (mm), >= 0
    ==================  ==================  ===============================================

    Returns ``Float64 (P,)``: the weight of each (exit point, sample) pair, the same closed form
    as ``dipole._kernel_channel`` (r > ρ: ρ (D(r + ρ) − D(r − ρ)) / 4r; r ≤ ρ: ρ² D(r + ρ) /
    (r + ρ)²; 0 where r = ρ = 0). The branch that :func:`dr.select` discards is evaluated too,
    so its denominators are made safe (1 where unused): an infinite or NaN value there would
    turn into a NaN gradient (0 · ∞) even though the value is not selected.
    """
    boundary = _boundary_term(float(eta))
    sigma_t = sigma_a + sigma_s_prime
    alpha = sigma_s_prime / sigma_t
    sigma_tr = dr.sqrt(3.0 * sigma_a * sigma_t)
    z_r = 1.0 / sigma_t
    z_v = z_r * (1.0 + 4.0 * boundary / 3.0)

    def tail(r2):  # ∫_r^∞ R_d 2πs ds, as dipole._tail_channel
        d_r = dr.sqrt(r2 + z_r * z_r)
        d_v = dr.sqrt(r2 + z_v * z_v)
        real = z_r * dr.exp(-sigma_tr * d_r) / d_r
        virtual = z_v * dr.exp(-sigma_tr * d_v) / d_v
        return 0.5 * alpha * (real + virtual)

    far = r > rho
    has_area = (r + rho) > 0.0
    inner = dr.select(far, r - rho, 0.0)
    outer = r + rho
    ring = tail(inner * inner) - tail(outer * outer)  # D(outer) − D(inner), not via R_d,total
    annulus = rho * ring / (4.0 * dr.select(far, r, 1.0))
    disc = rho * rho * ring / dr.select(has_area, outer * outer, 1.0)
    return dr.select(has_area, dr.select(far, annulus, disc), 0.0)


@functools.cache
def _boundary_term(eta: float) -> float:
    """The dipole's A(η), taken from :class:`DipoleMaterial` so that there is one formula."""
    return float(DipoleMaterial(np.ones(3), np.zeros(3), eta).A)


# ---------------------------------------------------------------------------------------------
# Parameterisation
# ---------------------------------------------------------------------------------------------


def to_params(material: DipoleMaterial) -> tuple[np.ndarray, np.ndarray]:
    """The fit parameters of ``material``: ``u = log(1 − α')`` and ``v = log ℓd`` (ℓd = 1/σtr in
    mm), each ``(3,)`` float64 (see the module docstring for why).

    1 − α' is computed as σa / σt' (no cancellation for α' near 1). Raises ``ValueError`` when a
    channel has σa = 0 (spectralon): there u = −∞ and ℓd = ∞.
    """
    if not isinstance(material, DipoleMaterial):
        raise ValueError(f"to_params: expected a DipoleMaterial, got {type(material).__name__}")
    if np.any(material.sigma_a <= 0):
        raise ValueError(
            f"to_params: sigma_a must be > 0 in every channel, got {material.sigma_a}: with no "
            "absorption log(1 - alpha') = -inf and the diffusion length is infinite; start the "
            "fit from a small sigma_a instead"
        )
    u = np.log(material.sigma_a / material.sigma_t_prime)
    v = -np.log(material.sigma_tr)
    return u, v


def from_params(u: ArrayLike, v: ArrayLike, eta: float) -> DipoleMaterial:
    """The material of fit parameters ``u = log(1 − α')`` and ``v = log ℓd`` (each ``(3,)``) and
    index ``eta``: α' = 1 − e^u, σtr = e^{−v}, σt' = σtr / √(3 (1 − α')), σs' = α' σt',
    σa = (1 − α') σt'. Raises ``ValueError`` for non-finite values, wrong shapes or u >= 0."""
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    for name, value in (("u", u), ("v", v)):
        if value.shape != (3,):
            raise ValueError(f"from_params: {name} must have shape (3,), got {value.shape}")
        if not np.all(np.isfinite(value)):
            raise ValueError(f"from_params: {name} must be finite, got {value}")
    if np.any(u >= 0):
        raise ValueError(f"from_params: u = log(1 - alpha') must be < 0, got {u}")
    absorbed = np.exp(u)  # 1 − α'
    sigma_t = np.exp(-v) / np.sqrt(3.0 * absorbed)
    return DipoleMaterial(-np.expm1(u) * sigma_t, absorbed * sigma_t, eta)


def from_params_dr(u: Float64, v: Float64) -> tuple[Float64, Float64]:
    """Dr.Jit version of :func:`from_params` for one channel: ``u``, ``v`` Float64 → (σs', σa)
    as Float64, differentiable."""
    absorbed = dr.exp(u)  # 1 − α'
    sigma_t = dr.exp(-v) / dr.sqrt(3.0 * absorbed)
    return (1.0 - absorbed) * sigma_t, absorbed * sigma_t


# ---------------------------------------------------------------------------------------------
# The problem
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class FitProblem:
    """The fixed data of a fit: which samples reach which exit point, what they receive, how exit
    points make pixels, and the target image.

    ==================  ===========  ==================================================
    Field               Shape        Meaning
    ==================  ===========  ==================================================
    ``pair_exit``       (P,) int     exit point of each (exit, sample) pair, in [0, M)
    ``pair_sample``     (P,) int     sample of each pair, in [0, N)
    ``pair_r``          (P,)         exit-to-sample distance (mm), >= 0
    ``sample_rho``      (N,)         disc radius √(A_i/π) of each sample (mm), >= 0
    ``irradiance``      (N, 3)       irradiance E per sample and channel (lighting and entry
                                     Fresnel applied; independent of σ)
    ``pixel_index``     (Q,) int     pixel (flat, row-major, in [0, H·W)) of each entry
    ``pixel_exit``      (Q,) int     exit point of each entry, in [0, M)
    ``pixel_weight``    (Q,)         weight of each entry: pixel p = Σ w B[exit]
    ``exit_factor``     (H·W,)       per-pixel multiplier (outgoing Fresnel · tint)
    ``target``          (H, W, 3)    target image; finite where ``mask`` is set
    ``mask``            (H, W) bool  pixels that enter the loss (at least one)
    ``floor``           float|None   loss floor (absolute); None: 1 % of each channel's
                                     largest masked target value
    ==================  ===========  ==================================================

    M (``n_exits``) is one more than the largest exit index. Arrays are stored read-only;
    :meth:`per_exit` builds the problem where every exit point is one pixel.
    """

    pair_exit: np.ndarray
    pair_sample: np.ndarray
    pair_r: np.ndarray
    sample_rho: np.ndarray
    irradiance: np.ndarray
    pixel_index: np.ndarray
    pixel_exit: np.ndarray
    pixel_weight: np.ndarray
    exit_factor: np.ndarray
    target: np.ndarray
    mask: np.ndarray
    floor: float | None = None

    def __post_init__(self) -> None:
        def store(name: str, value: np.ndarray) -> np.ndarray:
            value = np.array(value)
            value.flags.writeable = False
            object.__setattr__(self, name, value)
            return value

        def as_float(name: str, shape: tuple[int, ...] | None, ndim: int) -> np.ndarray:
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.ndim != ndim or (shape is not None and value.shape != shape):
                want = shape if shape is not None else f"{ndim} dimensions"
                raise ValueError(f"FitProblem.{name}: expected shape {want}, got {value.shape}")
            return store(name, value)

        def as_index(name: str, length: int | None, upper: int | None) -> np.ndarray:
            raw = np.asarray(getattr(self, name))
            if raw.ndim != 1 or (length is not None and raw.shape != (length,)):
                want = f"({length},)" if length is not None else "(n,)"
                raise ValueError(f"FitProblem.{name}: expected shape {want}, got {raw.shape}")
            if raw.size and not np.issubdtype(raw.dtype, np.integer):
                raise ValueError(f"FitProblem.{name}: expected integers, got {raw.dtype}")
            value = raw.astype(np.int64)
            if value.size and (value.min() < 0 or (upper is not None and value.max() >= upper)):
                bound = f"[0, {upper})" if upper is not None else ">= 0"
                raise ValueError(
                    f"FitProblem.{name}: indices must be in {bound}, got "
                    f"[{value.min()}, {value.max()}]"
                )
            return store(name, value)

        target = as_float("target", None, 3)
        if target.shape[2] != 3:
            raise ValueError(f"FitProblem.target: expected shape (H, W, 3), got {target.shape}")
        height, width = target.shape[:2]
        mask = np.asarray(self.mask)
        if mask.shape != (height, width) or mask.dtype != np.bool_:
            raise ValueError(
                f"FitProblem.mask: expected a bool array of shape {(height, width)}, got "
                f"{mask.dtype} {mask.shape}"
            )
        store("mask", mask)
        if not mask.any():
            raise ValueError("FitProblem.mask: no pixel is selected")
        bad = int(np.count_nonzero(~np.isfinite(target[mask])))
        if bad:
            raise ValueError(f"FitProblem.target: {bad} non-finite values in masked pixels")

        sample_rho = as_float("sample_rho", None, 1)
        n_samples = len(sample_rho)
        if not (np.all(np.isfinite(sample_rho)) and np.all(sample_rho >= 0)):
            raise ValueError("FitProblem.sample_rho: disc radii must be finite and >= 0")
        irradiance = as_float("irradiance", (n_samples, 3), 2)
        if not np.all(np.isfinite(irradiance)):
            raise ValueError("FitProblem.irradiance: must be finite")

        pair_exit = as_index("pair_exit", None, None)
        n_pairs = len(pair_exit)
        if n_pairs == 0:
            raise ValueError("FitProblem.pair_exit: no (exit, sample) pairs")
        as_index("pair_sample", n_pairs, n_samples)
        pair_r = as_float("pair_r", (n_pairs,), 1)
        if not (np.all(np.isfinite(pair_r)) and np.all(pair_r >= 0)):
            raise ValueError("FitProblem.pair_r: distances must be finite and >= 0")

        pixel_index = as_index("pixel_index", None, height * width)
        n_entries = len(pixel_index)
        pixel_exit = as_index("pixel_exit", n_entries, None)
        pixel_weight = as_float("pixel_weight", (n_entries,), 1)
        if not np.all(np.isfinite(pixel_weight)):
            raise ValueError("FitProblem.pixel_weight: must be finite")
        exit_factor = as_float("exit_factor", (height * width,), 1)
        if not np.all(np.isfinite(exit_factor)):
            raise ValueError("FitProblem.exit_factor: must be finite")
        if n_entries == 0:
            raise ValueError("FitProblem.pixel_index: no pixel entries")
        object.__setattr__(
            self, "_n_exits", int(max(pair_exit.max(), pixel_exit.max(initial=0))) + 1
        )

        if self.floor is not None:
            floor = float(self.floor)
            if not (np.isfinite(floor) and floor > 0):
                raise ValueError(f"FitProblem.floor: must be finite and > 0, got {self.floor}")
            object.__setattr__(self, "floor", floor)

    @classmethod
    def per_exit(
        cls,
        pair_exit,
        pair_sample,
        pair_r,
        sample_rho,
        irradiance,
        target,
        mask=None,
        floor: float | None = None,
    ) -> FitProblem:
        """The problem where exit point o is pixel (0, o): ``target (M, 3)``, ``mask (M,)``
        (default all), weight and exit factor 1, image shape (1, M)."""
        target = np.asarray(target, dtype=np.float64)
        if target.ndim != 2 or target.shape[1] != 3:
            raise ValueError(f"FitProblem.per_exit: target must be (M, 3), got {target.shape}")
        n = len(target)
        mask = np.ones(n, dtype=bool) if mask is None else np.asarray(mask)
        if mask.shape != (n,):
            raise ValueError(f"FitProblem.per_exit: mask must be ({n},), got {mask.shape}")
        return cls(
            pair_exit=pair_exit,
            pair_sample=pair_sample,
            pair_r=pair_r,
            sample_rho=sample_rho,
            irradiance=irradiance,
            pixel_index=np.arange(n),
            pixel_exit=np.arange(n),
            pixel_weight=np.ones(n),
            exit_factor=np.ones(n),
            target=target[None],
            mask=mask[None],
            floor=floor,
        )

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape (H, W)."""
        return self.target.shape[0], self.target.shape[1]

    @property
    def n_exits(self) -> int:
        """Number of exit points M."""
        return self._n_exits

    @property
    def n_samples(self) -> int:
        """Number of irradiance samples N."""
        return len(self.sample_rho)

    @property
    def n_pairs(self) -> int:
        """Number of (exit, sample) pairs P."""
        return len(self.pair_exit)

    def channel_floor(self) -> np.ndarray:
        """The loss floor per channel, (3,): :attr:`floor`, or 1 % of the channel's largest
        masked target value (1 where that is <= 0)."""
        if self.floor is not None:
            return np.full(3, self.floor)
        peak = self.target[self.mask].max(axis=0)
        return np.where(peak > 0, DEFAULT_RELATIVE_FLOOR * peak, 1.0)

    @functools.cached_property
    def _pixel_map(self) -> _PixelMap:
        return _PixelMap.build(self)

    @functools.cached_property
    def _layout(self) -> _PairLayout:
        return _PairLayout.build(self)


def build_pairs(
    positions: ArrayLike, areas: ArrayLike, exits: ArrayLike, cutoff_mm: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The (exit, sample) pairs closer than ``cutoff_mm``, for :class:`FitProblem`.

    ``positions (N, 3)`` sample points (mm), ``areas (N,)`` their areas (mm²), ``exits (M, 3)``
    exit points (mm). Returns ``pair_exit (P,) int64``, ``pair_sample (P,) int64``,
    ``pair_r (P,) float64`` (mm) sorted by exit then sample, and ``sample_rho (N,)`` = √(A/π).
    The pairs are those of :func:`dipole.scatter_sum` with the same cut-off (r < cut-off, found
    with a scipy ``cKDTree``; distances recomputed from coordinate differences so that
    coincident points give exactly 0).
    """
    points = np.asarray(positions, dtype=np.float64)
    targets = np.asarray(exits, dtype=np.float64)
    weights = np.asarray(areas, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"build_pairs: positions must be (N, 3), got {points.shape}")
    if targets.ndim != 2 or targets.shape[1] != 3:
        raise ValueError(f"build_pairs: exits must be (M, 3), got {targets.shape}")
    if weights.shape != (len(points),):
        raise ValueError(f"build_pairs: areas must be ({len(points)},), got {weights.shape}")
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(targets))):
        raise ValueError("build_pairs: positions and exits must be finite")
    if not (np.all(np.isfinite(weights)) and np.all(weights >= 0)):
        raise ValueError("build_pairs: areas must be finite and >= 0")
    cutoff = float(cutoff_mm)
    if not (np.isfinite(cutoff) and cutoff > 0):
        raise ValueError(f"build_pairs: cutoff_mm must be finite and > 0, got {cutoff_mm}")
    found = cKDTree(targets).sparse_distance_matrix(cKDTree(points), cutoff, output_type="ndarray")
    pair_exit = found["i"].astype(np.int64)
    pair_sample = found["j"].astype(np.int64)
    pair_r = np.linalg.norm(targets[pair_exit] - points[pair_sample], axis=1)
    keep = pair_r < cutoff  # as scatter_sum; the tree keeps r = cut-off and r = 0 pairs
    order = np.lexsort((pair_sample[keep], pair_exit[keep]))
    pair_exit, pair_sample, pair_r = (a[keep][order] for a in (pair_exit, pair_sample, pair_r))
    return pair_exit, pair_sample, pair_r, np.sqrt(weights / np.pi)


# ---------------------------------------------------------------------------------------------
# Forward models
# ---------------------------------------------------------------------------------------------


def render(problem: FitProblem, material: DipoleMaterial) -> np.ndarray:
    """The image of ``material``, ``(H, W, 3)`` float64, in numpy through
    :func:`dipole.area_kernel` (independent of the Dr.Jit path; for tests and targets)."""
    rho = problem.sample_rho[problem.pair_sample]
    kernel = dipole.area_kernel(material, problem.pair_r, np.pi * rho * rho)  # (P, 3)
    contribution = kernel * problem.irradiance[problem.pair_sample]
    exits = np.stack(
        [
            np.bincount(problem.pair_exit, contribution[:, c], minlength=problem.n_exits)
            for c in range(3)
        ],
        axis=1,
    )  # (M, 3)
    height, width = problem.shape
    entries = problem.pixel_weight[:, None] * exits[problem.pixel_exit]
    image = np.stack(
        [
            np.bincount(problem.pixel_index, entries[:, c], minlength=height * width)
            for c in range(3)
        ],
        axis=1,
    )
    return (problem.exit_factor[:, None] * image).reshape(height, width, 3)


def render_dr(problem: FitProblem, material: DipoleMaterial) -> np.ndarray:
    """The image of ``material``, ``(H, W, 3)`` float64, through the Dr.Jit kernel."""
    exits = [
        _exit_radiance(
            problem,
            dr.opaque(Float64, material.sigma_s_prime[c]),
            dr.opaque(Float64, material.sigma_a[c]),
            material.eta,
            c,
        ).numpy()
        for c in range(3)
    ]
    return problem._pixel_map.image(np.stack(exits, axis=1))


def loss(problem: FitProblem, image: ArrayLike) -> float:
    """The loss of ``image (H, W, 3)``: mean over masked pixels and channels of
    ((image − target) / max(target, floor))² (see the module docstring)."""
    image = np.asarray(image, dtype=np.float64)
    if image.shape != problem.target.shape:
        raise ValueError(f"loss: image must be {problem.target.shape}, got {image.shape}")
    return float(np.sum(_Residual(problem).channel_losses(image)))


def loss_and_gradient(
    problem: FitProblem, u: ArrayLike, v: ArrayLike, eta: float
) -> tuple[float, np.ndarray, np.ndarray]:
    """The loss at parameters ``u``, ``v`` ((3,) each, :func:`to_params`) and its gradient
    dL/du, dL/dv ((3,) each), by Dr.Jit's reverse mode."""
    u, v = _check_params(u, v)
    value, grad, _ = _loss_and_gradient(problem, _Residual(problem), np.stack([u, v]), eta)
    return value, grad[0], grad[1]


def residuals_and_jacobian(
    problem: FitProblem, u: ArrayLike, v: ArrayLike, eta: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The residuals ``r (n, 3)`` over the n masked pixels (the loss is Σ r²) at parameters
    ``u``, ``v`` ((3,) each) and their derivatives dr/du, dr/dv ((n, 3) each: channel c's
    residuals depend on u[c] and v[c] only), by Dr.Jit's forward mode, as the
    Levenberg–Marquardt refinement uses them."""
    u, v = _check_params(u, v)
    res, jac_u, jac_v, _ = _residuals_and_jacobian(
        problem, _Residual(problem), np.stack([u, v]), eta
    )
    return res, jac_u, jac_v


# ---------------------------------------------------------------------------------------------
# Fitting
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class FitResult:
    """What :func:`fit` found.

    ======================  ===============  ==============================================
    Field                   Type / shape     Meaning
    ======================  ===============  ==============================================
    ``material``            DipoleMaterial   the fitted coefficients (η of the start)
    ``start``               DipoleMaterial   the starting point
    ``loss_history``        list[float]      loss at each iterate, start first, final last
    ``param_history``       (T, 2, 3)        parameters at each iterate: rows u = log(1 − α'),
                                             v = log ℓd; T = len(loss_history)
    ``start_image``         (H, W, 3)        image of the start
    ``final_image``         (H, W, 3)        image of the fitted material
    ``iterations``          int              optimiser steps: Adam plus Levenberg–Marquardt
    ``adam_iterations``     int              Adam steps
    ``refine_iterations``   int              Levenberg–Marquardt steps
    ======================  ===============  ==============================================
    """

    material: DipoleMaterial
    start: DipoleMaterial
    loss_history: list[float]
    param_history: np.ndarray
    start_image: np.ndarray
    final_image: np.ndarray
    iterations: int
    adam_iterations: int
    refine_iterations: int

    @property
    def loss(self) -> float:
        """The final loss."""
        return self.loss_history[-1]

    def coefficient_history(self) -> np.ndarray:
        """σs' and σa at each iterate, ``(T, 2, 3)`` (rows σs', σa)."""
        out = np.empty_like(self.param_history)
        for k, (u, v) in enumerate(self.param_history):
            m = from_params(u, v, self.material.eta)
            out[k] = m.sigma_s_prime, m.sigma_a
        return out

    def header_options(self) -> str:
        """The fitted coefficients as header options (:func:`header_options`)."""
        return header_options(self.material)


def header_options(material: DipoleMaterial) -> str:
    """``material``'s coefficients as header options with 4 significant digits, e.g.
    ``ScatteringCoef(0.74, 0.88, 1.01) AbsorptionCoef(0.032, 0.17, 0.48)``."""

    def values(array: np.ndarray) -> str:
        return ", ".join(f"{x:.4g}" for x in array)

    return (
        f"ScatteringCoef({values(material.sigma_s_prime)}) "
        f"AbsorptionCoef({values(material.sigma_a)})"
    )


def fit(
    problem: FitProblem,
    start: DipoleMaterial,
    iterations: int = 100,
    learning_rate: float = 0.05,
    refine_iterations: int = 30,
    progress: Callable[[int, int, float], None] | None = None,
) -> FitResult:
    """Fit σs' and σa per channel (η of ``start``, fixed) so that the image matches the target.

    ======================  =========  =======================================================
    Argument                Default    Meaning
    ======================  =========  =======================================================
    ``problem``                        :class:`FitProblem`
    ``start``                          starting material, σa > 0 in every channel
    ``iterations``          100        Adam steps on (u, v) (0: Levenberg–Marquardt only)
    ``learning_rate``       0.05       Adam's step size, in units of u and v (log units: 0.05
                                       is about a 5 % change of ℓd per step)
    ``refine_iterations``   30         at most this many Levenberg–Marquardt steps afterwards
                                       (stops early once every channel has converged)
    ``progress``            None       ``progress(step, steps, loss)`` after each step, ``steps``
                                       = ``iterations + refine_iterations`` (LM may stop early:
                                       the last call then has ``step = steps``)
    ======================  =========  =======================================================

    Adam gets near the minimum from a rough start; Levenberg–Marquardt, whose Jacobian is block
    diagonal over channels and costs two forward-mode passes, then converges quadratically.
    The best iterate (lowest loss) is returned. Deterministic: the same inputs give the same
    result, bit for bit.
    """
    if not isinstance(problem, FitProblem):
        raise ValueError(f"fit: problem must be a FitProblem, got {type(problem).__name__}")
    iterations = int(iterations)
    refine_iterations = int(refine_iterations)
    if iterations < 0 or refine_iterations < 0:
        raise ValueError(
            f"fit: iterations and refine_iterations must be >= 0, got {iterations}, "
            f"{refine_iterations}"
        )
    learning_rate = float(learning_rate)
    if not (np.isfinite(learning_rate) and learning_rate > 0):
        raise ValueError(f"fit: learning_rate must be finite and > 0, got {learning_rate}")
    history = _History(progress=progress, steps=iterations + refine_iterations)
    residual = _Residual(problem)
    theta = _clamp(np.stack(to_params(start)))  # (2, 3): rows u, v
    theta = _adam(problem, residual, theta, start.eta, iterations, learning_rate, history)
    theta, image, refined = _levenberg_marquardt(
        problem, residual, theta, start.eta, refine_iterations, history
    )
    if progress is not None:  # LM stopped early (converged): the steps are done
        progress(history.steps, history.steps, min(history.losses))
    return _fit_result(problem, residual, start, theta, image, history, iterations, refined)


# --- the stages of fit(): Adam, Levenberg–Marquardt, the result ------------------------------


@dataclass(eq=False)
class _History:
    """The iterates of a fit in order, start first: the loss and the parameters ``(2, 3)`` of
    each, and the image of the start (the first image any stage computes)."""

    losses: list[float] = field(default_factory=list)
    params: list[np.ndarray] = field(default_factory=list)
    start_image: np.ndarray | None = None
    progress: Callable[[int, int, float], None] | None = None  # fit()'s, called per step
    steps: int = 0  # Adam + LM steps at most
    step: int = 0  # steps taken so far

    def record(self, value: float, theta: np.ndarray) -> None:
        self.losses.append(value)
        self.params.append(theta.copy())

    def stepped(self, value: float) -> None:
        """One Adam or LM step done, with loss ``value``."""
        self.step += 1
        if self.progress is not None:
            self.progress(min(self.step, self.steps), self.steps, value)

    def first_image(self, image: np.ndarray) -> None:
        if self.start_image is None:
            self.start_image = image


def _adam(
    problem: FitProblem,
    residual: _Residual,
    theta: np.ndarray,
    eta: float,
    iterations: int,
    learning_rate: float,
    history: _History,
) -> np.ndarray:
    """``iterations`` Adam steps from ``theta (2, 3)`` (gradients by reverse mode); each
    iterate's loss and parameters go to ``history``. Returns the last iterate (not yet
    evaluated)."""
    beta1, beta2 = _ADAM_BETAS
    first = np.zeros_like(theta)  # first-moment estimate
    second = np.zeros_like(theta)  # second-moment estimate
    for step in range(1, iterations + 1):
        value, grad, image = _loss_and_gradient(problem, residual, theta, eta)
        history.first_image(image)
        history.record(value, theta)
        first = beta1 * first + (1.0 - beta1) * grad
        second = beta2 * second + (1.0 - beta2) * grad * grad
        corrected = first / (1.0 - beta1**step)
        scale = np.sqrt(second / (1.0 - beta2**step)) + _ADAM_EPS
        theta = _clamp(theta - learning_rate * corrected / scale)
        log.debug("fit: Adam step %d, loss %.6g", step, value)
        history.stepped(value)
    return theta


def _levenberg_marquardt(
    problem: FitProblem,
    residual: _Residual,
    theta: np.ndarray,
    eta: float,
    max_steps: int,
    history: _History,
) -> tuple[np.ndarray, np.ndarray | None, int]:
    """At most ``max_steps`` Levenberg–Marquardt steps on the relative residuals, per channel,
    from ``theta (2, 3)`` — or from the best iterate in ``history`` when that is lower.

    A channel's image depends only on its own (u, v): the Jacobian is block diagonal, each
    channel solves a 2×2 system with its own damping and stops on its own
    (:data:`_LM_REL_DECREASE`, :data:`_LM_MIN_STEP`, :data:`_LM_MAX_DAMPING`). Appends each
    iterate to ``history``; returns the final parameters, their image (None where the last
    step kept some channels' old values and it was not recomputed) and the number of steps.
    """
    res, jac_u, jac_v, image = _residuals_and_jacobian(problem, residual, theta, eta)
    history.first_image(image)
    channel = np.sum(res * res, axis=0)  # (3,) loss per channel (res is scaled: Σ = L)
    losses = history.losses
    if losses and float(np.sum(channel)) > min(losses):  # Adam ended above its best iterate
        theta = history.params[int(np.argmin(losses))].copy()
        res, jac_u, jac_v, image = _residuals_and_jacobian(problem, residual, theta, eta)
        channel = np.sum(res * res, axis=0)
    history.record(float(np.sum(channel)), theta)
    damping = np.full(3, _LM_DAMPING)
    done = np.zeros(3, dtype=bool)
    refined = 0
    while refined < max_steps and not np.all(done):
        trial = _lm_trial(theta, res, jac_u, jac_v, damping, done)
        trial_res, trial_image = _residuals(problem, residual, trial, eta)
        trial_channel = np.sum(trial_res * trial_res, axis=0)
        accept = (trial_channel < channel) & ~done
        for c in range(3):
            if done[c]:
                continue
            step_length = float(np.max(np.abs(trial[:, c] - theta[:, c])))
            if accept[c]:
                decrease = (channel[c] - trial_channel[c]) / max(channel[c], 1e-300)
                if decrease < _LM_REL_DECREASE or step_length < _LM_MIN_STEP:
                    done[c] = True
                damping[c] = max(damping[c] / 3.0, 1e-12)
            else:
                damping[c] *= 4.0
                if damping[c] > _LM_MAX_DAMPING or step_length < _LM_MIN_STEP:
                    done[c] = True
        refined += 1
        if np.any(accept):
            theta = np.where(accept[None, :], trial, theta)
            channel = np.where(accept, trial_channel, channel)
            image = trial_image if np.all(accept) else None
            if not np.all(done):
                res, jac_u, jac_v, image = _residuals_and_jacobian(problem, residual, theta, eta)
        history.record(float(np.sum(channel)), theta)
        log.debug("fit: LM step %d, loss %.6g, damping %s", refined, history.losses[-1], damping)
        history.stepped(history.losses[-1])
    return theta, image, refined


def _lm_trial(
    theta: np.ndarray,
    res: np.ndarray,
    jac_u: np.ndarray,
    jac_v: np.ndarray,
    damping: np.ndarray,
    done: np.ndarray,
) -> np.ndarray:
    """The damped Gauss–Newton step of every channel not ``done``, ``(2, 3)`` clamped: solves
    (JᵀJ + λ diag(JᵀJ)) δ = −Jᵀr per channel with J = [∂r/∂u, ∂r/∂v] ``(n, 2)``. A singular
    system marks its channel ``done`` (in place) and leaves it where it is."""
    trial = theta.copy()
    for c in np.flatnonzero(~done):
        jac = np.stack([jac_u[:, c], jac_v[:, c]], axis=1)  # (n, 2)
        normal = jac.T @ jac
        rhs = -jac.T @ res[:, c]
        lhs = normal + damping[c] * np.diag(np.maximum(np.diag(normal), 1e-300))
        try:
            trial[:, c] = theta[:, c] + np.linalg.solve(lhs, rhs)
        except np.linalg.LinAlgError:
            done[c] = True
    return _clamp(trial)


def _fit_result(
    problem: FitProblem,
    residual: _Residual,
    start: DipoleMaterial,
    theta: np.ndarray,
    image: np.ndarray | None,
    history: _History,
    adam_steps: int,
    lm_steps: int,
) -> FitResult:
    """The :class:`FitResult` of the final parameters ``theta (2, 3)``: their material (η of
    ``start``) and image (rendered here when ``image`` is None), and the history."""
    if image is None:
        _, image = _residuals(problem, residual, theta, start.eta)
    result = FitResult(
        material=from_params(theta[0], theta[1], start.eta),
        start=start,
        loss_history=history.losses,
        param_history=np.array(history.params),
        start_image=history.start_image,
        final_image=image,
        iterations=adam_steps + lm_steps,
        adam_iterations=adam_steps,
        refine_iterations=lm_steps,
    )
    log.info(
        "fit: %d Adam + %d LM steps, loss %.4g -> %.4g; %s",
        adam_steps,
        lm_steps,
        history.losses[0],
        history.losses[-1],
        result.header_options(),
    )
    return result


# ---------------------------------------------------------------------------------------------
# Private helpers
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _PairLayout:
    """The pairs in Dr.Jit, laid out for deterministic sums (no atomics).

    The pairs are sorted by exit; each exit's pairs fill ``chunks[o]`` chunks of ``width``
    slots (the last one padded with E = 0). ``dr.block_sum(·, width)`` sums each chunk; a gather
    of ``(M, depth)`` chunk sums (``depth`` = most chunks of any exit; unused slots masked) and
    ``dr.block_sum(·, depth)`` give each exit's sum.
    """

    r: Float64  # (S,) slots: distance (mm); 1 in padding
    rho: Float64  # (S,) disc radius (mm); 1 in padding
    irradiance: tuple[Float64, Float64, Float64]  # (S,) per channel; 0 in padding
    slot_exit: UInt32  # (S,) exit of each slot; 0 in padding
    chunk_index: UInt32  # (M·depth,) chunk of each (exit, k) slot
    chunk_valid: Bool  # (M·depth,) whether it is used
    width: int
    depth: int

    @classmethod
    def build(cls, problem: FitProblem) -> _PairLayout:
        if not dr.is_diff_v(Float64):
            raise SetupError(
                f"sushi_prt.fitting.model needs an AD variant of Mitsuba/Dr.Jit, got "
                f"{_arrays.__name__} (set SUSHI_PRT_VARIANT to e.g. 'llvm_ad_rgb')"
            )
        if not dr.has_backend(dr.backend_v(Float64)):
            raise SetupError(
                f"sushi_prt.fitting.model needs Dr.Jit's {dr.backend_v(Float64).name.lower()} "
                "back end, which did not initialise; for llvm install libllvm19 or set "
                "DRJIT_LIBLLVM_PATH (see sushi_prt.base.backend)"
            )
        n_exits = problem.n_exits
        order = np.lexsort((problem.pair_sample, problem.pair_exit))
        exit_sorted = problem.pair_exit[order]
        counts = np.bincount(exit_sorted, minlength=n_exits)
        width = max(1, int(np.ceil(np.sqrt(counts.max()))))  # both levels ~ √(max count)
        chunks = -(-counts // width)
        chunk_start = np.concatenate([[0], np.cumsum(chunks)[:-1]])
        pair_start = np.concatenate([[0], np.cumsum(counts)[:-1]])
        rank = np.arange(len(order)) - pair_start[exit_sorted]
        slot = (chunk_start[exit_sorted] + rank // width) * width + rank % width
        size = int(chunks.sum()) * width
        r = np.ones(size)
        rho = np.ones(size)
        slot_exit = np.zeros(size, dtype=np.uint32)
        slot_exit[slot] = exit_sorted
        irradiance = np.zeros((3, size))
        samples = problem.pair_sample[order]
        r[slot] = problem.pair_r[order]
        rho[slot] = problem.sample_rho[samples]
        irradiance[:, slot] = problem.irradiance[samples].T
        depth = max(1, int(chunks.max()))
        k = np.arange(depth)
        valid = k[None, :] < chunks[:, None]
        index = np.where(valid, chunk_start[:, None] + k[None, :], 0)
        log.debug(
            "fit: %d pairs in %d slots (chunks of %d, up to %d per exit)",
            len(order),
            size,
            width,
            depth,
        )
        return cls(
            r=Float64(r),
            rho=Float64(rho),
            irradiance=tuple(Float64(irradiance[c]) for c in range(3)),
            slot_exit=UInt32(slot_exit),
            chunk_index=UInt32(index.ravel().astype(np.uint32)),
            chunk_valid=Bool(valid.ravel()),
            width=width,
            depth=depth,
        )

    def exit_sum(self, values, c: int):
        """Σ over each exit's pairs of ``values · E_c`` → Float64 (M,)."""
        partial = dr.block_sum(values * self.irradiance[c], self.width, mode="evaluated")
        gathered = dr.gather(Float64, partial, self.chunk_index, self.chunk_valid)
        return dr.block_sum(gathered, self.depth, mode="evaluated")

    def pair_seed(self, exit_values: np.ndarray, c: int):
        """``exit_values[exit] · E_c`` per slot (the adjoint of :meth:`exit_sum`), Float64 (S,);
        0 in padding."""
        return dr.gather(Float64, Float64(exit_values), self.slot_exit) * self.irradiance[c]


@dataclass(frozen=True, eq=False)
class _PixelMap:
    """Exit points → pixels, as sparse matrices (deterministic products)."""

    forward: scipy.sparse.csr_matrix  # (H·W, M)
    adjoint: scipy.sparse.csr_matrix  # (M, H·W), the transpose
    exit_factor: np.ndarray  # (H·W,)
    shape: tuple[int, int]

    @classmethod
    def build(cls, problem: FitProblem) -> _PixelMap:
        height, width = problem.shape
        forward = scipy.sparse.csr_matrix(
            (problem.pixel_weight, (problem.pixel_index, problem.pixel_exit)),
            shape=(height * width, problem.n_exits),
        )
        return cls(forward, forward.T.tocsr(), problem.exit_factor, (height, width))

    def image(self, exits: np.ndarray) -> np.ndarray:
        """Exit radiance (M, 3) → image (H, W, 3)."""
        pixels = self.exit_factor[:, None] * (self.forward @ exits)
        return pixels.reshape(*self.shape, 3)

    def image_adjoint(self, grad_image: np.ndarray) -> np.ndarray:
        """dL/d image (H, W, 3) → dL/d exit radiance (M, 3)."""
        return self.adjoint @ (self.exit_factor[:, None] * grad_image.reshape(-1, 3))


class _Residual:
    """The scaled relative residuals: res[k, c] = (img − t) / (max(t, floor_c) √(3n)) over the
    n masked pixels, so that Σ res² is the loss."""

    def __init__(self, problem: FitProblem) -> None:
        self.mask = problem.mask
        self.target = problem.target[problem.mask]  # (n, 3)
        scale = np.maximum(self.target, problem.channel_floor()[None, :])
        self.weight = 1.0 / (scale * np.sqrt(self.target.size))  # (n, 3)

    def of(self, image: np.ndarray) -> np.ndarray:
        return (image[self.mask] - self.target) * self.weight

    def channel_losses(self, image: np.ndarray) -> np.ndarray:
        res = self.of(image)
        return np.sum(res * res, axis=0)

    def tangent(self, image_tangent: np.ndarray) -> np.ndarray:
        return image_tangent[self.mask] * self.weight

    def image_gradient(self, image: np.ndarray) -> np.ndarray:
        """dL/d image (H, W, 3) with L = Σ res²."""
        out = np.zeros(image.shape)
        out[self.mask] = 2.0 * self.of(image) * self.weight
        return out


def _exit_radiance(problem: FitProblem, sigma_s_prime, sigma_a, eta: float, c: int):
    """Exit radiance of channel ``c`` at all exit points, Float64 (M,)."""
    layout = problem._layout
    kernel = area_kernel_dr(sigma_s_prime, sigma_a, eta, layout.r, layout.rho)
    return layout.exit_sum(kernel, c)


def _param_variables(theta: np.ndarray) -> tuple[list, list]:
    """Six opaque Float64 scalars (a literal would be baked into the kernel, which would then
    be compiled anew at every step)."""
    return (
        [dr.opaque(Float64, x) for x in theta[0]],
        [dr.opaque(Float64, x) for x in theta[1]],
    )


def _exits_from_params(problem: FitProblem, us: list, vs: list, eta: float) -> list:
    out = []
    for c in range(3):
        sigma_s_prime, sigma_a = from_params_dr(us[c], vs[c])
        out.append(_exit_radiance(problem, sigma_s_prime, sigma_a, eta, c))
    return out


def _residuals(problem: FitProblem, residual: _Residual, theta: np.ndarray, eta: float):
    """Residuals (n, 3) and image at ``theta (2, 3)``, no derivatives."""
    us, vs = _param_variables(theta)
    exits = _exits_from_params(problem, us, vs, eta)
    image = problem._pixel_map.image(np.stack([b.numpy() for b in exits], axis=1))
    return residual.of(image), image


def _loss_and_gradient(problem: FitProblem, residual: _Residual, theta: np.ndarray, eta: float):
    """Loss, gradient (2, 3) and image at ``theta (2, 3)`` by reverse mode.

    The exit radiance is computed first without AD; the pixel map and the loss are numpy, and
    their adjoint dL/dB (M, 3), times E, is the seed of each pair's kernel value:
    dL/dK[pair] = dL/dB[exit] E[sample]. ``dr.backward_from`` then runs one fused kernel per
    channel. The leaves are broadcast to one value per pair (opaque, so not compiled in) and
    their gradients summed with an evaluated (deterministic) reduction: with size-1 leaves
    Dr.Jit reduces at every edge that broadcasts them, a separate kernel each.
    """
    _, image = _residuals(problem, residual, theta, eta)
    value = float(np.sum(residual.channel_losses(image)))
    seed = problem._pixel_map.image_adjoint(residual.image_gradient(image))  # dL/dB (M, 3)
    layout = problem._layout
    size = dr.width(layout.r)
    grad = np.zeros((2, 3))
    for c in range(3):
        u = dr.opaque(Float64, theta[0, c], size)
        v = dr.opaque(Float64, theta[1, c], size)
        dr.enable_grad(u, v)
        sigma_s_prime, sigma_a = from_params_dr(u, v)
        kernel = area_kernel_dr(sigma_s_prime, sigma_a, eta, layout.r, layout.rho)
        dr.set_grad(kernel, layout.pair_seed(seed[:, c], c))
        dr.backward_from(kernel)
        grad_u, grad_v = dr.grad(u), dr.grad(v)
        dr.eval(grad_u, grad_v)  # one kernel for both
        grad[0, c] = dr.sum(grad_u, mode="evaluated")[0]
        grad[1, c] = dr.sum(grad_v, mode="evaluated")[0]
    return value, grad, image


def _residuals_and_jacobian(
    problem: FitProblem, residual: _Residual, theta: np.ndarray, eta: float
):
    """Residuals (n, 3), their derivatives w.r.t. each channel's own u and v ((n, 3) each: the
    Jacobian is block diagonal over channels) and the image, by two forward-mode passes."""
    tangents = []
    for row in range(2):
        us, vs = _param_variables(theta)
        seeds = (us, vs)[row]
        dr.enable_grad(seeds)
        exits = _exits_from_params(problem, us, vs, eta)
        for x in seeds:
            dr.set_grad(x, 1.0)
        grads = dr.forward_to(*exits)
        tangent = np.stack([g.numpy() for g in grads], axis=1)  # dB_c/dθ_c, (M, 3)
        tangents.append(residual.tangent(problem._pixel_map.image(tangent)))
        if row == 0:
            image = problem._pixel_map.image(
                np.stack([dr.detach(b).numpy() for b in exits], axis=1)
            )
    return residual.of(image), tangents[0], tangents[1], image


def _check_params(u, v) -> tuple[np.ndarray, np.ndarray]:
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    for name, value in (("u", u), ("v", v)):
        if value.shape != (3,) or not np.all(np.isfinite(value)):
            raise ValueError(f"{name} must be finite with shape (3,), got {value}")
    if np.any(u >= 0):
        raise ValueError(f"u = log(1 - alpha') must be < 0, got {u}")
    return u, v


def _clamp(theta: np.ndarray) -> np.ndarray:
    return np.stack([np.clip(theta[0], *U_RANGE), np.clip(theta[1], *V_RANGE)])
