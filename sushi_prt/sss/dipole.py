"""Dipole subsurface scattering (Jensen, Marschner, Levoy, Hanrahan 2001) for PRT transfer.

The classical dipole diffusion approximation: a translucent, homogeneous, semi-infinite medium
turns light entering at ``x_i`` into light leaving at ``x_o`` with the diffuse reflectance profile
``R_d(r)``, ``r = |x_o - x_i|``. For PRT the irradiance transfer ``t_E(x_i)`` (SH coefficients of
the incoming light weighted by the Fresnel transmittance of the smooth boundary and the cosine,
divided by π like all transfer: :mod:`sushi_prt.sh.transfer`) is baked at the surface samples, then
scattered to the exit points with :func:`scatter_sum`::

    T(x_o) = sum_i K(|x_o - x_i|, A_i) t_E(x_i)          K ~ R_d(r) A_i  (area_kernel)

per colour channel. The irradiance is E = π L·t_E and the radiant exitance B = Σ K E, so the
outgoing radiance is L_o = F_t(η, n·ω_o) B / π = F_t(η, n·ω_o) (L·T): the outgoing Fresnel
factor depends on the view and is applied where shading knows it (:mod:`sushi_prt.sh.transfer`).

Units. Coefficients are per millimetre, as in the published table (:data:`MATERIALS`); ``R_d`` is
per mm², distances are mm and areas mm², so ``R_d * A`` is dimensionless. Geometry given in scene
units is converted with the ``mm_per_unit`` length scale (like the length scale of D3DX's
``ID3DXPRTEngine::SetSamplingInfo``/``ComputeSS``): lengths are multiplied by ``mm_per_unit`` and
areas by ``mm_per_unit**2`` before anything else. Channel order is R, G, B.

Arrays: distances ``r (N,)`` (any shape works) give ``R_d (N, 3)``; samples ``positions (N, 3)``,
``areas (N,)``, irradiance transfer ``(N, C, K)`` with ``C = 3`` channels and ``K`` SH coefficients
per channel (index ``l*l + l + m``, not touched here); exit transfer ``(M, 3, K)``.

Normalisation. ``R_d`` integrates to the total diffuse reflectance,
``int_0^inf R_d(r) 2 pi r dr = R_d,total`` (:meth:`DipoleMaterial.diffuse_reflectance`), and the
weights K are R_d integrated over each sample's area (:func:`area_kernel`). So for a large flat
slab under a uniform irradiance E = 1, ``scatter_sum`` at a point far from the edges gives
``Σ_i K_i = R_d,total`` (within 2 % at any sample spacing, and to the quadrature's accuracy for
dense samples): the exit transfer is the fraction of the irradiance that re-emerges.

Public names: :class:`DipoleMaterial`, :data:`MATERIALS`, :func:`material`, :func:`rd`,
:func:`fresnel_transmittance`, :func:`tail_reflectance`, :func:`disc_reflectance`,
:func:`area_kernel`, :func:`cutoff_radius`, :func:`scatter_sum`.

References: H. W. Jensen, S. R. Marschner, M. Levoy, P. Hanrahan, "A Practical Model for
Subsurface Light Transport", SIGGRAPH 2001 (formulas and Figure 5's coefficients); H. W. Jensen,
J. Buhler, "A Rapid Hierarchical Rendering Technique for Translucent Materials", SIGGRAPH 2002.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator

import numpy as np
from scipy.optimize import brentq
from scipy.spatial import cKDTree

from ..base.materials import DipoleMaterial
from .tabulated import TabulatedProfile

__all__ = [
    "Profile",
    "area_kernel",
    "cutoff_radius",
    "disc_reflectance",
    "rd",
    "scatter_sum",
    "tail_reflectance",
]

log = logging.getLogger(__name__)

#: The kernel of the scatter sums: the dipole of a material's coefficients, or its tabulated
#: Monte Carlo profile (:mod:`sushi_prt.sss.tabulated`). Everything below takes either; what a
#: sum needs of it is the tail ∫_r^∞ K 2πs ds, K itself and its total ∫K dA.
Profile = DipoleMaterial | TabulatedProfile

_BLOCK_PAIRS = 1 << 21  # (receiver, sample) pairs per dense block, bounds temporary memory
_CELL_PER_CUTOFF = 0.5  # receivers are grouped in cubes of this many cut-off radii


def rd(material: Profile, r, mm_per_unit: float = 1.0) -> np.ndarray:
    """Dipole diffuse reflectance profile R_d(r) per channel (mm⁻²).

    ``r``: distances, shape (N,) (any shape S), in scene units times ``mm_per_unit`` (mm by
    default); must be >= 0, non-finite values give NaN. Returns shape (N, 3) (S + (3,)) float64.
    """
    r = np.asarray(r, dtype=np.float64) * float(mm_per_unit)
    if np.any(r < 0):
        raise ValueError("rd: distances r must be >= 0")
    return np.moveaxis(_rd_r2(material, r * r), 0, -1)


def tail_reflectance(material: Profile, r, mm_per_unit: float = 1.0) -> np.ndarray:
    """The share of R_d,total that leaves beyond distance ``r``: ∫_r^∞ R_d(s) 2πs ds per channel.

    Closed form: with d dd = s ds each dipole term integrates to z e^{−σtr d} / d, so the tail is
    (α'/2) [z_r e^{−σtr d_r} / d_r + z_v e^{−σtr d_v} / d_v]; at r = 0 it is R_d,total. ``r``
    shape S (mm after ``mm_per_unit``, >= 0) gives S + (3,).
    """
    r = np.asarray(r, dtype=np.float64) * float(mm_per_unit)
    if np.any(r < 0):
        raise ValueError("tail_reflectance: distances r must be >= 0")
    return np.moveaxis(np.stack([_tail_channel(material, c, r * r) for c in range(3)]), 0, -1)


def cutoff_radius(material: Profile, tolerance: float = 1e-3, criterion: str = "energy") -> float:
    """Distance (mm) beyond which the dipole is negligible in every channel.

    ``criterion="energy"`` (default): the tail beyond r (:func:`tail_reflectance`) <
    ``tolerance`` · R_d,total, so at most that share of the re-emerging light is left out.
    ``criterion="value"``: R_d(r) < ``tolerance`` · R_d(0). Both decrease monotonically in r, so
    this is the largest of the per-channel roots (the slowest-decaying channel decides).

    The value criterion bounds the profile, not its energy, and R_d(0) ~ 1/z_r² is a sharp peak:
    at 1e-4 the share of R_d,total left out beyond the radius is 0.3 % (skin1 red) to 3 % (cream
    red) and 7 % (spectralon, no absorption); hence the energy default.
    """
    tolerance = float(tolerance)
    if not (0.0 < tolerance < 1.0):
        raise ValueError(f"cutoff_radius: tolerance must be in (0, 1), got {tolerance}")
    if criterion not in ("value", "energy"):
        raise ValueError(f"cutoff_radius: criterion must be 'value' or 'energy', got {criterion!r}")
    if isinstance(material, TabulatedProfile):
        return material.cutoff_radius(tolerance, criterion)
    profile = _rd_channel if criterion == "value" else _tail_channel
    radius = 0.0
    for c in range(3):
        level = np.log(tolerance * profile(material, c, 0.0))

        def excess(r: float, c=c, level=level) -> float:
            return float(np.log(profile(material, c, r * r)) - level)

        hi = float(material.z_v[c])
        while excess(hi) > 0.0:
            hi *= 2.0
        radius = max(radius, brentq(excess, 0.0, hi, xtol=1e-12, rtol=1e-10))
    return radius


def scatter_sum(
    positions,
    areas,
    irradiance,
    material: Profile,
    cutoff: float | None = None,
    exact: bool = False,
    *,
    receivers=None,
    mm_per_unit: float = 1.0,
) -> np.ndarray:
    """Exit transfer t_o(x_o) = Σ_i R_d(|x_o − x_i|) A_i E(x_i), per channel and coefficient.

    ===============  ==================  ==================================================
    Argument         Shape               Meaning
    ===============  ==================  ==================================================
    ``positions``    (N, 3)              irradiance sample points x_i (scene units)
    ``areas``        (N,)                surface area A_i each sample stands for (units²)
    ``irradiance``   (N, C, K)           irradiance transfer E(x_i), C = 3 channels, K coeffs
    ``material``     Profile             the kernel: a DipoleMaterial (the dipole's
                                         coefficients per mm) or a TabulatedProfile
    ``cutoff``       float or None       sum only over |x_o − x_i| < cutoff (mm); default
                                         :func:`cutoff_radius` (tail < 1e-3 R_d,total)
    ``exact``        bool (False)        full O(N·M) sum in chunks, no cut-off
    ``receivers``    (M, 3) or None      exit points x_o (scene units); default the samples
    ``mm_per_unit``  float (1.0)         length scale: millimetres per scene unit
    ===============  ==================  ==================================================

    Returns ``(M, 3, K)`` float64 (M = N without ``receivers``). The sum over samples is a
    quadrature of ∫ R_d(|x_o − x|) E(x) dA(x), normalised so that a uniform E = 1 on a large flat
    slab gives R_d,total (see the module docstring). With a cut-off the samples are found with a
    k-d tree (scipy.spatial.cKDTree): receivers are grouped in cubes of half the cut-off and each
    cube gathers the samples within cut-off + its radius, then sums a dense masked block, so no
    all-pairs work is done. The stages, one private function each: the neighbour search
    (``_neighbour_groups``), blocking that bounds memory (``_sum_in_blocks``), the kernel of a
    block (``_block_kernel``) and its accumulation, a matrix product per channel
    (``_block_sum``).

    The weights are :func:`area_kernel`, R_d integrated over each sample's area (not the point
    rule R_d(r) A_i): R_d peaks within z_r of the source, far below the spacing of ordinary
    meshes, where the point rule overshoots without bound (marble at 10 mm spacing: ×40 on a
    slab). With it a uniformly lit slab comes out within 2 % of R_d,total at any spacing, from
    far below the diffusion length 1/σtr (the quadrature) to far above it (the local limit, a
    diffuse surface of albedo R_d,total); see ``tests/test_dipole.py``.
    """
    points, weights, values, targets = _scatter_inputs(
        positions, areas, irradiance, receivers, mm_per_unit
    )
    n = len(points)
    out = np.zeros((len(targets), 3, values.shape[2]))  # (M, 3, K)
    if n == 0 or len(targets) == 0:
        return out
    # Irradiance per channel, (3, N, K), contiguous for the block products; the areas enter
    # through the kernel as disc radii.
    weighted = np.ascontiguousarray(np.moveaxis(values, 1, 0))
    if np.any(weights < 0) or not np.all(np.isfinite(weights)):
        raise ValueError("scatter_sum: areas must be finite and >= 0")
    rho = np.sqrt(weights / np.pi)

    if exact:
        everyone = np.arange(len(targets))
        _sum_in_blocks(material, out, targets, everyone, points, rho, weighted, None)
        return out

    if cutoff is None:
        cutoff = cutoff_radius(material)
    cutoff = float(cutoff)
    if not (np.isfinite(cutoff) and cutoff > 0):
        raise ValueError(f"scatter_sum: cutoff must be finite and > 0 (mm), got {cutoff}")
    groups = pairs = 0
    for members, near in _neighbour_groups(targets, points, cutoff):
        groups += 1
        if near.size == 0:
            continue
        _sum_in_blocks(
            material, out, targets, members, points[near], rho[near], weighted[:, near], cutoff
        )
        pairs += members.size * near.size
    log.debug(
        "scatter_sum: %d receivers, %d samples, cutoff %.4g mm, %d groups, %.3g pairs/receiver",
        len(targets),
        n,
        cutoff,
        groups,
        pairs / len(targets),
    )
    return out


def disc_reflectance(material: Profile, radius, mm_per_unit: float = 1.0) -> np.ndarray:
    """∫_0^ρ R_d(r) 2πr dr = R_d,total − tail(ρ): the light re-emerging within ``radius`` ρ of
    the entry point, per channel. ``radius`` shape S (mm after ``mm_per_unit``) gives S + (3,)."""
    return material.diffuse_reflectance() - tail_reflectance(material, radius, mm_per_unit)


def area_kernel(material: Profile, r, areas, mm_per_unit: float = 1.0) -> np.ndarray:
    """R_d integrated over the area A of a sample at distance r: the weight of one (exit point,
    sample) pair, per channel. This is the normalisation of :func:`scatter_sum`.

    The sample stands for a disc of radius ρ = √(A/π); the weight is A times the mean of R_d
    over the annulus of width 2ρ around the exit point that holds the disc, which the closed form
    D(s) = ∫_0^s R_d 2πr dr (:func:`disc_reflectance`) gives exactly::

        r > ρ:  K = ρ (D(r + ρ) − D(r − ρ)) / (4 r)        → R_d(r) A   for r ≫ ρ
        r ≤ ρ:  K = ρ² D(r + ρ) / (r + ρ)²                 → D(ρ)       at r = 0

    (continuous at r = ρ). ``r`` and ``areas`` broadcast to a shape S (scene units and units²,
    times ``mm_per_unit`` and its square); returns S + (3,) float64.
    """
    scale = float(mm_per_unit)
    r = np.asarray(r, dtype=np.float64) * scale
    areas = np.asarray(areas, dtype=np.float64) * scale**2
    if np.any(r < 0) or np.any(areas < 0):
        raise ValueError("area_kernel: distances and areas must be >= 0")
    r, areas = np.broadcast_arrays(r, areas)
    return np.moveaxis(
        np.stack([_kernel_channel(material, c, r, np.sqrt(areas / np.pi)) for c in range(3)]),
        0,
        -1,
    )


def _kernel_channel(material: Profile, c: int, r, rho):
    """:func:`area_kernel` of channel ``c`` at distances ``r`` (mm) for disc radii ``rho``."""
    far = r > rho
    inner = np.where(far, r - rho, 0.0)
    outer = r + rho
    # D(outer) − D(inner) = tail(inner) − tail(outer): no cancellation against R_d,total.
    ring = _tail_channel(material, c, inner * inner) - _tail_channel(material, c, outer * outer)
    with np.errstate(divide="ignore", invalid="ignore"):
        annulus = rho * ring / (4.0 * r)
        disc = rho * rho * ring / (outer * outer)
    out = np.where(far, annulus, disc)
    return np.where(outer > 0, out, 0.0)  # a sample of no area at the exit point weighs nothing


def _scatter_inputs(positions, areas, irradiance, receivers, mm_per_unit):
    """:func:`scatter_sum`'s arguments checked and in mm: ``points (N, 3)``, ``weights (N,)``
    (mm²), ``values (N, 3, K)`` and ``targets (M, 3)`` (the points without ``receivers``)."""
    scale = float(mm_per_unit)
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scatter_sum: mm_per_unit must be finite and > 0, got {mm_per_unit}")
    points = np.asarray(positions, dtype=np.float64) * scale
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"scatter_sum: positions must be (N, 3), got {points.shape}")
    n = len(points)
    weights = np.asarray(areas, dtype=np.float64) * scale**2
    if weights.shape != (n,):
        raise ValueError(f"scatter_sum: areas must be ({n},), got {weights.shape}")
    values = np.asarray(irradiance, dtype=np.float64)
    if values.ndim != 3 or values.shape[:2] != (n, 3):
        raise ValueError(f"scatter_sum: irradiance must be ({n}, 3, K), got {values.shape}")
    if receivers is None:
        targets = points
    else:
        targets = np.asarray(receivers, dtype=np.float64) * scale
        if targets.ndim != 2 or targets.shape[1] != 3:
            raise ValueError(f"scatter_sum: receivers must be (M, 3), got {targets.shape}")
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(targets))):
        raise ValueError("scatter_sum: positions and receivers must be finite")
    if not np.all(np.isfinite(values)):
        bad = int(np.argmax(~np.isfinite(values).reshape(n, -1).all(axis=1)))
        raise ValueError(f"scatter_sum: irradiance must be finite (sample {bad} is not)")
    return points, weights, values, targets


def _neighbour_groups(
    targets: np.ndarray, points: np.ndarray, cutoff: float
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Neighbour search: the receivers ``targets (M, 3)`` grouped in cubes of
    :data:`_CELL_PER_CUTOFF` × ``cutoff`` (mm), each group with every sample of ``points
    (N, 3)`` closer than ``cutoff`` + the group's radius to its centre (a k-d tree query).
    Yields ``(members (m,), near (n,))`` int64 indices per group, ``near`` possibly empty;
    every receiver is in exactly one group."""
    tree = cKDTree(points)
    cell = _CELL_PER_CUTOFF * cutoff
    keys = np.floor((targets - targets.min(axis=0)) / cell).astype(np.int64)
    _, group, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    order = np.argsort(group.ravel(), kind="stable")
    starts = np.concatenate([[0], np.cumsum(counts)])
    for g in range(len(counts)):
        members = order[starts[g] : starts[g + 1]]
        centre = targets[members].mean(axis=0)
        spread = np.sqrt(np.max(np.sum((targets[members] - centre) ** 2, axis=1)))
        near = np.asarray(tree.query_ball_point(centre, cutoff + spread), dtype=np.int64)
        yield members, near


def _sum_in_blocks(
    material: Profile,
    out: np.ndarray,
    targets: np.ndarray,
    members: np.ndarray,
    points: np.ndarray,
    rho: np.ndarray,
    weighted: np.ndarray,
    cutoff: float | None,
) -> None:
    """Blocking: ``out[members] = Σ_i K E_i`` over the samples ``points (n, 3)``, disc radii
    ``rho (n,)`` and irradiance ``weighted (3, n, K)``, in dense blocks of at most
    :data:`_BLOCK_PAIRS` (receiver, sample) pairs, which bounds the temporary memory."""
    rows = max(1, _BLOCK_PAIRS // len(points))
    for start in range(0, members.size, rows):
        chunk = members[start : start + rows]
        out[chunk] = _block_sum(material, targets[chunk], points, rho, weighted, cutoff)


def _block_sum(
    material: Profile,
    targets: np.ndarray,
    points: np.ndarray,
    rho: np.ndarray,
    weighted: np.ndarray,
    cutoff: float | None,
) -> np.ndarray:
    """Σ_i K(|x_o − x_i|, ρ_i) E_i for a dense block: targets (m, 3), points (n, 3), disc radii
    rho (n,), irradiance weighted (3, n, K) → (m, 3, K). Pairs at distance >= cutoff are
    dropped."""
    r = _block_distances(targets, points)
    inside = np.nonzero(r < cutoff) if cutoff is not None else None
    out = np.empty((len(targets), 3, weighted.shape[2]))
    for c in range(3):
        out[:, c, :] = _block_kernel(material, c, r, rho, inside) @ weighted[c]  # accumulation
    return out


def _block_distances(targets: np.ndarray, points: np.ndarray) -> np.ndarray:
    """|x_o − x_i| of a block, ``(m, n)`` (mm), from coordinate differences."""
    # Differences, not |q|² + |p|² − 2 q·p: the kernel has a slope at r = 0, so r must be
    # exact for coincident points (the expansion leaves r ~ √ε |x| there).
    r = np.zeros((len(targets), len(points)))
    for axis in range(3):
        d = targets[:, axis, None] - points[None, :, axis]
        r += d * d
    np.sqrt(r, out=r)
    return r


def _block_kernel(
    material: Profile,
    c: int,
    r: np.ndarray,
    rho: np.ndarray,
    inside: tuple[np.ndarray, np.ndarray] | None,
) -> np.ndarray:
    """Kernel evaluation: the weights K of channel ``c`` for a block of distances ``r (m, n)``
    and disc radii ``rho (n,)``, ``(m, n)``; with ``inside`` (the (rows, cols) of the pairs
    within the cut-off) only those are evaluated (about half of the block), the rest are 0."""
    if inside is None:
        return _kernel_channel(material, c, r, rho[None, :])
    rows, cols = inside
    kernel = np.zeros_like(r)
    kernel[rows, cols] = _kernel_channel(material, c, r[rows, cols], rho[cols])
    return kernel


def _rd_channel(material: Profile, c: int, r2):
    """R_d of channel ``c`` at squared distances ``r2`` (mm²), same shape."""
    if isinstance(material, TabulatedProfile):
        return material.rd_channel(c, r2)
    r2 = np.asarray(r2, dtype=np.float64)
    shape = r2.shape
    r2 = r2.reshape(-1)  # in-place ufuncs need arrays, not 0-d scalars
    sigma_tr = material.sigma_tr[c]
    total = None
    for z in (material.z_r[c], material.z_v[c]):
        d2 = r2 + z * z  # one pole term z (σtr d + 1) e^{−σtr d} / d³, in place
        d = np.sqrt(d2)
        term = np.multiply(d, -sigma_tr)
        np.exp(term, out=term)
        d *= sigma_tr
        d += 1.0
        term *= d
        d -= 1.0
        d *= d2  # σtr d³
        if sigma_tr > 0:
            term *= z * sigma_tr
            term /= d
        else:
            term *= z
            term /= d2 * np.sqrt(d2)
        total = term if total is None else total + term
    return (material.alpha_prime[c] / (4.0 * np.pi) * total).reshape(shape)


def _tail_channel(material: Profile, c: int, r2):
    """∫_r^∞ R_d 2πs ds of channel ``c`` at squared distances ``r2`` (mm²), same shape."""
    if isinstance(material, TabulatedProfile):
        return material.tail_channel(c, r2)
    sigma_tr = material.sigma_tr[c]
    z_r = material.z_r[c]
    z_v = material.z_v[c]
    d_r = np.sqrt(r2 + z_r * z_r)
    d_v = np.sqrt(r2 + z_v * z_v)
    real = z_r * np.exp(-sigma_tr * d_r) / d_r
    virtual = z_v * np.exp(-sigma_tr * d_v) / d_v
    return 0.5 * material.alpha_prime[c] * (real + virtual)


def _rd_r2(material: Profile, r2: np.ndarray) -> np.ndarray:
    """R_d for all channels at squared distances ``r2`` (mm²): shape (3,) + r2.shape."""
    return np.stack([_rd_channel(material, c, r2) for c in range(3)])
