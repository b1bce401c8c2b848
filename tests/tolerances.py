"""Every tolerance of the test suite, one line each saying where its number comes from.

A test module takes its table with ``from tolerances import STRESS as TOL`` (one table per
test module, named after it). A tolerance is one of:

- **noise**: k × a seed-to-seed spread, measured by re-running the test's very estimate with
  seeds 0–7 (``.venv/bin/python scripts/measure_test_spreads.py``; its output is quoted in the
  comments). The spread is the sample standard deviation across seeds, per entry (point,
  channel, SH coefficient), reduced as the comment says: the max over entries where the test
  compares a max. k = 5 where a test takes the max over many entries (a normal tail beyond 5σ
  has probability 5.7e-7 per entry, so hundreds of entries stay below 1e-3 together, and the
  margin absorbs the ~27 % uncertainty of a standard deviation from 8 seeds), k = 4 where it
  compares a few dozen. Two estimates of the *same* rays on different geometry (a mirrored or
  rescaled copy) differ only where rounding flips a grazing ray; such a difference is held to
  k × the estimator's noise at that ray count: a change that a reseed would hide cannot be told
  from one, and a real defect (lost bounces, self-shadowing) is many times larger (each test
  says how much).
- **stderr**: k × the estimator's own standard error, computed in the test from its samples
  (the path tracers); the script checks the error is that noise: (estimate − truth) / stderr
  has a standard deviation of about 1 or less over seeds.
- **bias**: a systematic difference measured against a reference of far lower noise (a
  discretisation or a model error), stated with its uncertainty; added to the noise terms.
- **float32** / **float64**: a rounding bound derived from the operation count, with
  u = 2⁻²⁴ (float32) and 2⁻⁵³ (float64) the unit roundoffs; the comment gives the
  derivation and what was measured on this machine (rounding differs between CPUs: FMA
  contraction, Embree's SIMD width).
- **closed form**: a deterministic float64 comparison (against scipy, a quadrature of stated
  order, a published table) or a claim's threshold, with its origin.

Spreads measured on a 2-core AMD EPYC (AVX2, FMA), ``llvm_ad_rgb``, Mitsuba 3.9.1, Dr.Jit 1.5.0.
"""

from __future__ import annotations

import math

U32 = 2.0**-24  # float32 unit roundoff
U64 = 2.0**-53  # float64 unit roundoff
Y00 = 0.5 / math.sqrt(math.pi)  # DC transfer of an unoccluded white point; |Y_00|


def sh_max_abs(order: int) -> float:
    """max |Y_lm| over the sphere and l < ``order``: √((2l + 1) / 4π) at l = order − 1 (the
    addition theorem: Σ_m Y_lm² = (2l + 1) / 4π)."""
    return math.sqrt((2 * order - 1) / (4.0 * math.pi))


def sh_float32_bound(order: int) -> float:
    """float32 error bound of one SH basis value below ``order``: order² · u · max |Y|. Each
    Y_lm takes ~l recurrence steps of a few roundings, and the forward recurrences in l carry
    earlier errors with at most linear growth: ≲ l · l · u · |Y|. Measured (special directions
    and 100 k random ones): 2.4e-6 at order 30 against this bound's 1.2e-4."""
    return order * order * U32 * sh_max_abs(order)


def sh_sum_float32_bound(coefficients, order: int) -> float:
    """float32 error bound of a reconstruction Σ_i c_i Y_i(d) (``coefficients (C, order²)``,
    largest channel): each basis value within :func:`sh_float32_bound`, the n²-term float32
    sum within n² · u · Σ|c_i Y_i|: 2 · n² · u · max |Y| · Σ|c_i|."""
    import numpy as np

    c = np.abs(np.asarray(coefficients, dtype=np.float64)).reshape(-1, order**2)
    return 2.0 * sh_float32_bound(order) * float(c.sum(axis=1).max())


# Kernel accumulation (prt_transfer): Σ_k Y_i(s_k) w_k over occluded rays. Each lane sums a block
# of 16 iterations in plain float32 (16 additions from 0: ≤ 16u of the block's Σ|terms|) and adds
# the block to its total with a Kahan step (≤ 2u), a float32 16-lane block sum (≤ 15u), the
# division by N (u): 34u of Σ|terms| ≤ N · max|Y| (occluded fraction 1 at worst), on top of each
# float32 basis value (n² u).
KERNEL_SUM_FLOAT32 = (3**2 + 34) * U32 * sh_max_abs(3)  # order 3, absolute: 1.6e-6
# The DC Y00 (1 − m/N) of the control variate: the same 34u plus the subtraction: 35u · Y00
# = 5.9e-7; tolerances use 1e-6 (1.7× that).
DC_FLOAT32 = 1e-6
# The bounce kernel's gather: each gathered value b0 t0 + b1 t1 + b2 t2 (two fma and a product:
# 3u of Σ|b t|), the lane's blocked sum (18u), the 16-lane block sum (15u), the division by N
# (u): 37u of the mean Σ_c |b_c t_c| over rays.
GATHER_FLOAT32 = 37 * U32
# Factored (rank-1) gather, the previous pass given as float32 ρ_vc and t_vj: the weight
# w = b_v ρ_vc is one more float32 product (u of |b ρ t|) before the same chain: 38u of the mean
# Σ_v |b_v ρ_vc t_vj| over rays, against the float64 products of the float32 ρ and t. (Against a
# float32 product ρ t formed in float64 and gathered, the old path, ρ and t are each rounded
# once more: 2u more per term than that path's 1u.)
GATHER_FACTORED_FLOAT32 = 38 * U32
# A ray whose front/back classification is within rounding (|cos| between its direction and the
# face normal below this) may count either way: its |value| joins the bound.
GRAZING_COS = 1e-5


# ---------------------------------------------------------------------------------------------
# tests/test_stress.py
# ---------------------------------------------------------------------------------------------

STRESS = {
    # float32: max abs, float32 basis (numpy or Dr.Jit) vs float64 at order 30 (l = 29):
    # sh_float32_bound(30) = 1.2e-4; measured 2.4e-6 (README)
    "sh_float32_order30": sh_float32_bound(30),
    # float32: float32 M (or float64 M) on float32 c vs all float64, order 30, max abs with
    # ‖c‖ = 1: a band-l row has 2l + 1 entries of an orthogonal M (‖row‖ = 1), so rounding M
    # to float32 (u) and the float32 dot product (γ_{2l+1}) give ≤ (2l + 2) u = 60u = 3.6e-6
    # at l = 29 (Cauchy–Schwarz); measured 1.2e-8
    "sh_rotate_float32": 60 * U32,
    # float32: max abs of Y(R d)·(M c) − Y(d)·c with those float32 coefficients: ≤ ‖Y‖₂ ‖δ‖₂,
    # ‖Y‖₂ = n / √(4π) (addition theorem), ‖δ‖₂ ≤ u √(Σ_l (2l+1)(2l+2)²): 6.6e-4 at n = 30;
    # measured 4.0e-8 (float32 M), 4.8e-15 (float64 M)
    "sh_rotate_contract": 30
    / math.sqrt(4 * math.pi)
    * math.sqrt(sum((2 * l + 1) * (2 * l + 2) ** 2 for l in range(30)))
    * U32,
    # noise (same rays, other scale), k = 5: torus over a floor at 256 rays, max over entries of
    # the seed std of the transfer 7.25e-3 (seeds 0-7); measured change between scales 1e-4 /
    # 1e4 and 1: < 1e-16 for every seed. Self-shadowing at a scale changes DC by ~0.1-0.28.
    "scale_max_abs": 5 * 7.25e-3,
    # noise, k = 5: the mean over entries of the same seed std, 1.32e-3 (a mean |change| that a
    # reseed would give); measured change < 2e-19
    "scale_mean_abs": 5 * 1.32e-3,
    # noise (same rays, mirrored geometry), k = 5: direct transfer of the mirror scene at 256
    # rays, max over points and coefficients of the seed std 2.94e-3 (seeds 0-7); measured
    # mirrored − plain: 0 for every seed and case. A normal that does not follow the inverse
    # transpose flips a hemisphere: DC off by ~0.28.
    "mirror_direct": 5 * 2.94e-3,
    # noise (same rays, mirrored blocker), k = 5: bounce part of the mirror scene, max over
    # points and coefficients of the seed std 1.62e-3 (seeds 0-7; DC up to 0.028); measured
    # mirrored − plain 2.1e-4 (seed 0; 5.6e-5 on another CPU), 0-1.3e-3 over seeds 0-7, zero
    # on average (1.2e-4 ± 2.2e-4): grazing rays near the ball. A blocker that reflects
    # nothing loses the whole bounce part (0.028): the test requires it above 2× this.
    "mirror_bounce": 5 * 1.62e-3,
    # float32: max |kernel − float64 sum of the same rays| / DC: KERNEL_SUM_FLOAT32 / Y00 =
    # 5.7e-6 (DC = Y00 × occluded fraction, the terms' share ≤ max|Y| / Y00); measured
    # 1.2e-7-1.8e-7 at 2^18 rays (seeds 0-3); uncompensated float32 drifted 1.6e-4 at 2^20
    "accumulation_drift": KERNEL_SUM_FLOAT32 / Y00,
    # float32: the same, absolute, at 4 096 rays: 1.6e-6
    "kernel_vs_float64": KERNEL_SUM_FLOAT32,
    # float32: DC below 0, above the unoccluded Y00, or above 0 when every ray is occluded:
    # DC_FLOAT32 (1.7× the 35u · Y00 = 5.9e-7 of the control variate's arithmetic)
    "graze_dc": DC_FLOAT32,
}


# ---------------------------------------------------------------------------------------------
# tests/test_transfer.py
# ---------------------------------------------------------------------------------------------

TRANSFER = {
    # float32: exactly computed values (|t| ≤ 0.5) stored in float32 (u/2 · 0.5) and computed
    # from float32-rounded normals (u · |∇t| ≤ u): ≤ 2u = 1.2e-7; 1e-6 (8×)
    "analytic": 1e-6,
    # closed form: (1/π) ∫ Y max(n·s, 0) by 200 × 400 Gauss–Legendre × midpoint quadrature:
    # the kink of max(n·s, 0) limits it (as sh_basis "cosine_projection", / π)
    "quadrature_200x400": 5e-5,
    # float32: the DC of a point every ray of which is occluded: Y00 (1 − N/N); measured 1.5e-8
    "enclosed_dc": DC_FLOAT32,
    # noise, k = 5: bands >= 1 of the fully occluded patch at 1024 rays (true value 0), max over
    # points and coefficients of the seed std 8.66e-4 (seeds 0-7); measured max |t| 1.1e-3-2.0e-3
    # per seed (the former 2e-3 was at the edge)
    "enclosed": 5 * 8.66e-4,
    # noise, k = 5: the point under a 40° opening at 4096 rays vs the closed form, max over
    # coefficients of the seed std 2.59e-4 (seeds 0-7); measured max error 2.5e-4-4.8e-4 per
    # seed; bias of the seed mean 1.4e-4 ± 0.9e-4 (not significant: the 512-gon opening is
    # smaller than the circle by 1.3e-5 of its area)
    "cone": 5 * 2.59e-4,
    # stderr, k = 5: the brute force's own standard error (65 536 uniform rays, in the test) ...
    "brute_sigma": 5.0,
    # ... combined with our estimate's seed std at 1024 rays, max over both receivers'
    # vertices and coefficients 1.60e-3 (seeds 0-7), the same k: k · hypot(σ_brute, this)
    "brute_ours_spread": 1.60e-3,
    # float32: order 12 (generic recurrence) vs order 10 (dr.sh_eval) on the same rays: two
    # float32 evaluations of each basis value, 2 · sh_float32_bound(10) = 1.5e-5; measured
    # 9e-9-1.5e-8 (seeds 0-2)
    "orders_beyond": 2 * sh_float32_bound(10),
    # noise, k = 5: the uniform baseline at 65 536 rays vs the lattice at 65 536 rays, max over
    # entries of the uniform estimate's seed std 2.39e-3 (seeds 0-7); measured max difference
    # 4.1e-3-5.8e-3
    "uniform_far": 5 * 2.39e-3,
    # noise, k = 5 (a claim's threshold): RMS error of the uniform baseline / the lattice at
    # 1024 rays, at least this; measured 21.9-24.9 (mean 23.0, seed std 1.13): 23.0 − 5 × 1.13
    "baseline_ratio": 17.0,
    # float32: rays from a lifted origin (caller's offset + 2^-15 |x|_inf, ~250 ulps) cannot hit
    # the flat or convex surface they leave unless Embree's intersection rounding (a few ulps
    # of the coordinates) exceeded the lift 50-fold: no self-shadowed ray at all
    "self_shadow_hits": 0,
}


# ---------------------------------------------------------------------------------------------
# tests/test_bounces.py
# ---------------------------------------------------------------------------------------------

BOUNCES = {
    # k on the combined noise of the reference (its standard error, from its samples) and of
    # the bake: 8 points × 3 channels = 24 comparisons per test, k = 4 (6e-5 per entry)
    "sigma": 4.0,
    # noise: the PRT exit radiance's seed std at the tests' floor points, 1024 rays, max over
    # points, channels and the four cases (Bounces 1, 2, 3; SH sky): 1.87e-3 (seeds 0-7; 1.21e-3
    # at Bounces(1)). Combined with the reference's standard error in quadrature.
    "bake_spread": 1.87e-3,
    # bias: seed mean of PRT − path tracer at 2^20 spp, max over points and channels: 0.8e-3,
    # 1.6e-3 (4.6 of its standard errors: significant), 1.3e-3, 1.9e-3 (SH sky) for Bounces
    # 1, 2, 3 and the SH sky: the previous pass interpolated linearly over the triangles, and
    # lat-long resampling; 1.5 × 1.9e-3. For scale: one bounce adds up to 0.08 (red) here.
    "bake_bias": 3e-3,
    # mono patch vs the luminance of the same patch's RGB transfer on the same rays: the sum of
    # three float32 channel values weighted in float64 (relative ~3 × 2^-24 = 1.8e-7), × 10
    "mono_luminance": 2e-6,
}


# ---------------------------------------------------------------------------------------------
# tests/test_pixels.py
# ---------------------------------------------------------------------------------------------

PIXELS = {
    # The per-pixel relative RMSE must stay within hypot(reference noise, this). Its parts:
    # noise of the PRT image, the relative RMS over valid pixels of its seed std at 1024 rays:
    # 1.36e-3, 1.43e-3, 1.42e-3 for Bounces 1-3 (seeds 0-7), k = 4; bias: the excess
    # sqrt(rmse² − noise²) per seed (PRT noise included) 0-3.5e-3, 0-2.9e-3, 3.5e-3-4.6e-3 for
    # Bounces 1-3 (seeds 0-7), 1.5 × 4.6e-3: hypot(4 × 1.43e-3, 1.5 × 4.6e-3) = 9.0e-3
    "bias": math.hypot(4 * 1.43e-3, 1.5 * 4.6e-3),
    # float32: a hit point rebuilt from trace_members' barycentrics against the numpy one, for
    # coordinates <= 1.5 and rays of length 1: ~4 u (|o| + t) = 6e-7; 1e-5 leaves 16× (a wrong
    # vertex order is off by up to a cell, 0.67 here)
    "hit_point": 1e-5,
}


# ---------------------------------------------------------------------------------------------
# tests/test_report.py
# ---------------------------------------------------------------------------------------------

REPORT = {
    # noise, k = 5: per-pixel relative RMSE − the reference's own noise estimate on the small
    # scene (256 rays, 128 spp × 2; bake and path tracer seeded together): seed std 1.04e-3,
    # mean 2.5e-4, range −1.2e-3 … 1.8e-3 (seeds 0-7)
    "per_pixel_gap": 5 * 1.04e-3,
}


# ---------------------------------------------------------------------------------------------
# tests/test_mirror.py
# ---------------------------------------------------------------------------------------------

MIRROR = {
    # float64: F_t from base.materials against the test's own Snell/Fresnel amplitudes, a few
    # float64 operations on values <= 1 (~10 u = 2e-15); 1e-12 leaves any FMA order a margin
    "fresnel": 1e-12,
    # float32: the SH sky L ≡ 1 reconstructed through Y_00 (sh.reconstruct may evaluate the
    # basis in float32: 2 roundings, 1.2e-7) times (1 − F_t) <= 1; 1e-6: 8× margin
    "sky": 1e-6,
    # float32: Embree's hit point off by ~3 u (|origin| + t) <= 3 · 6e-8 · 22 = 4e-6 units for
    # t <= max_distance (plus the direction's rounding, u · t = 1.2e-6), and within a cell of
    # 1 unit the plane's per-vertex radiance (<= ρ L = 0.5) changes by <= 0.5 per unit: <= 3e-6
    # of radiance; 2e-5 leaves 6× (the ball's shadow on the plane is > 10× this, checked)
    "plane": 2e-5,
    "max_distance": 20.0,  # the ray length the float32 bound above is derived for
    # float32: rays whose numpy hit lies within this fraction of the plane's size from its edge
    # (hit-point error <= 3 u · 30 units = 5e-6, ≪ 1e-4 · 8 = 8e-4) are not classified
    "edge": 1e-4,
}


# ---------------------------------------------------------------------------------------------
# tests/test_sh_emitter.py
# ---------------------------------------------------------------------------------------------

# The sh_emitter kernel's radiance vs numpy's float64 reconstruction is held to
# sh_sum_float32_bound(coefficients, order) (2 n² u max|Y| Σ|c|: 2.1e-4 of max |L| at order 12
# for the test's random coefficients); measured 5e-8, 1.7e-7, 5.7e-7, 9.7e-7 of max |L| at
# orders 1, 3, 8, 12 (the former fixed 2e-6 left 2× margin), 3.0e-7 for the rotated sky.
SH_EMITTER = {
    # closed form: bilinear interpolation of a 256 × 512 map of an order-3 sky, relative
    "envmap": 2e-3,
    # float32: constant sky of radiance k ≤ 2: c_00 Y_00 in float32, ≤ 2u · k = 2.4e-7
    "constant": 1e-6,
    # stderr, k = 4: the path-traced estimates' own standard error (65 536 samples, in the test);
    # measured (mean − closed form) / stderr over seeds 0-7 and channels: std 0.48-0.55 (plane),
    # 0.89 (sample_ray), mean −0.49 … 0.31: the stderr is the whole error
    "mc_sigma": 4.0,
    # float32, relative to the expected radiance: each sample's weight carries ≤ 10u of
    # rounding (1.2e-6 of the value at k = 2), averaged in float64; 1e-5
    "mc_floor": 1e-5,
    # closed form: 400 × 800 Gauss–Legendre quadrature of a piecewise-constant pdf (its jumps)
    "pdf_integral": 1e-3,
    # stderr, k = 5: histogram bins vs the pdf's mass, binomial standard errors (in the test):
    # 288 bins, 288 × 5.7e-7 = 1.6e-4
    "histogram_sigma": 5.0,
    # float32: the sample weight vs L / pdf, relative: a few float32 operations apart (≤ 10u);
    # 1e-5
    "weight": 1e-5,
    # closed form: negative fraction left after dering (its grid's resolution)
    "dering_fraction": 1e-4,
}


# ---------------------------------------------------------------------------------------------
# tests/test_volpath.py
# ---------------------------------------------------------------------------------------------

VOLPATH = {
    # float32: a path that stays in a non-absorbing medium and its dielectric keeps weight 1 up
    # to rounding, ≤ 3u per event (≤ 5 000 events: 9e-4); its noise (channel splitting) and that
    # of paths meeting the diffuse box are in the standard error. Measured (mean − 1) / stderr
    # over seeds 0-7, points and channels: std 0.73, mean 0.06
    "furnace": 1e-3,
    # stderr, k = 4: Monte Carlo estimates against each other or a closed form, in standard
    # errors of the difference (in the test); measured z std over seeds 0-7: 0.96 (Beer-Lambert),
    # 1.06, 1.24, 1.01 (volpath vs path: constant, lat-long, SH sky) ...
    "sigma": 4.0,
    # ... plus a bias: Beer-Lambert seed means − closed form +1.3e-3 ± 1.6e-3, +1.7e-3 ± 0.8e-3,
    # +2.4e-3 ± 0.7e-3 (R, G, B; 16 384 spp, seeds 0-7: blue 3.4 standard errors, about 1.1 of
    # the test's own stderr); volpath − path ≤ 3.2e-3 ± 2.8e-3 (not significant). The largest,
    # 2.4e-3, plus one of its standard errors
    "floor": 3e-3,
    # closed form (a model error): dipole vs volumetric path tracing on a thick slab, relative
    # (a few % to ~20 % published; dipole / volpath − 1 for skin1 here: −7 %, −0.1 %, +7 %)
    "dipole": 0.30,
    # closed form: quadrature of 2 ∫ F_t μ dμ against the reciprocity identity T(1/η) = T(η)/η²
    "quadrature": 1e-8,
    # closed form: Egan and Hilgeman's fit of the internal F_dr against the quadrature (its
    # fitting error)
    "f_dr_fit": 0.01,
}


# ---------------------------------------------------------------------------------------------
# tests/test_subsurface.py (no rays: flat and convex receivers alone are analytic points)
# ---------------------------------------------------------------------------------------------

SUBSURFACE = {
    # closed form: diffuse_transmittance vs scipy.integrate.quad (float64)
    "diffuse_transmittance": 1e-9,
    # closed form: project_function (n_theta = 400) of the Fresnel-weighted clamped cosine vs
    # the zonal weights: the quadrature's error at the kink
    "fresnel_projection": 1e-4,
    # closed form: bake of a flat slab vs R_d,total × the Fresnel-weighted irradiance: the area
    # kernel's quadrature at 1 mm spacing (1-2 %; tests/test_dipole.py sweeps the spacing)
    "slab": 0.02,
    # closed form: a 100 m ketchup sphere vs a diffuse sphere of albedo R_d,total: curvature
    # ~ℓd / R = 5e-5 and the area kernel in its local limit
    "local_limit": 0.01,
    # closed form (a claim's threshold): mean relative change of the lit side between a 10 mm
    # and a 1 m marble sphere, at least this
    "scale_visible": 0.05,
    # float64: sample areas sum to the surface area (relative)
    "areas": 1e-9,
    # closed form: texel areas sum to the surface within this (conservative edge texels overlap)
    "texel_areas": 0.1,
}


# ---------------------------------------------------------------------------------------------
# Deterministic tables (float64 against closed forms, quadratures and published values)
# ---------------------------------------------------------------------------------------------

DIPOLE = {
    "table_rd": 0.01,  # published: Jensen et al. 2001 Fig. 5 lists R_d,total to 2 decimals
    "integral": 1e-6,  # closed form: ∫ R_d 2πr dr (scipy quad, epsrel 1e-12) vs R_d,total
    "tail": 1e-6,  # closed form: the tail's closed form vs quadrature (relative to R_d,total)
    "slab": 0.01,  # closed form: dense flat-slab quadrature vs R_d,total (relative)
    # closed form: the area kernel on a uniformly lit slab vs the disc's closed form, at any
    # sample spacing from 0.05 to 30 diffusion lengths (the kernel's quadrature error)
    "area_kernel_slab": 0.02,
    "same_sum": 1e-12,  # float64: cut-off sum = exact sum when the cut-off covers the object
    # closed form: a cut-off sum's relative error vs the exact sum, in units of the share of
    # R_d,total its cut-off leaves out (tail_reflectance(r) / R_d,total): the lost light is at
    # most share × R_d,total × E_max per receiver and E_max ≤ 2 E_mean for irradiance uniform
    # in [0, 1]; measured 0.87-1.03 × the share (skin1, 30 mm sphere, three cut-offs)
    "cutoff_share_factor": 2.0,
    "fresnel": 1e-12,  # float64: Fresnel closed forms
    "f_dr_fit": 2e-3,  # published fit: the F_dr polynomial vs the exact hemispherical average
}

SH_BASIS = {
    "scipy_float64": 1e-12,  # float64: max abs, eval_basis vs scipy, all orders <= 30
    "float32_order30": sh_float32_bound(30),  # float32: numpy float32 vs float64, order 30
    "drjit_float32": sh_float32_bound(20),  # float32: Dr.Jit vs numpy float64, orders <= 20
    # float32: generic recurrence vs dr.sh_eval (two float32 evaluations), orders <= 10
    "drjit_vs_sh_eval": 2 * sh_float32_bound(10),
    "orthonormal": 1e-12,  # float64: max abs of Gram - I with exact quadrature
    "rotation_contract": 1e-11,  # float64: max abs of Y(R d) . (M c) - Y(d) . c, unit-norm c
    "rotation_orthogonal": 1e-9,  # float64: max abs of M M^T - I at order 30
    "rotation_compose": 1e-11,  # float64: max abs of M(R1 R2) - M(R1) M(R2)
    "rotation_reprojection": 1e-9,  # float64: M c vs least-squares fit of f o R^-1
    "not_a_rotation_ok": 1e-7,  # a perturbation of R that must still be accepted
    "not_a_rotation_bad": 1e-4,  # a perturbation of R that must be rejected
    "closed_form": 1e-14,  # float64: relative, closed-form constants
    "funk_hecke_quad": 1e-11,  # closed form: A_l vs 2 pi int_0^1 t P_l(t) dt (scipy quad)
    "cosine_projection": 5e-5,  # closed form: A_l Y_lm(n) vs 200 x 400 quadrature (the kink)
    "cosine_series_at_pole": 5e-3,  # closed form: |sum_l A_l (2l+1)/(4 pi) - 1| at order 30
}

SH_PROJECTION = {
    "exact": 1e-10,  # float64: quadrature of band-limited integrands, closed-form sums
    "clamped_cosine": 1e-5,  # closed form: project_function of the (kinked) clamped cosine
    "latlong_constant": 2e-3,  # closed form: non-DC bands of a constant 65x128 map (O(h²) rule)
    "mitsuba_texel": 1e-5,  # float32: Mitsuba envmap eval at texel directions vs the texel
    "latlong_smooth": 2e-3,  # closed form: lat-long 64x128 of a low-order function
    "mitsuba_projection": 2e-3,  # closed form: project_latlong vs quadrature of Mitsuba's envmap
    "cubemap_smooth": 1e-3,  # closed form: cube map S = 64 of a low-order function
    "dering_min": -1e-6,  # closed form: deringed reconstruction on an independent grid
    "png_linear": 0.5 / 255 * 1.1,  # 8-bit quantisation, in encoded units (checked encoded)
}

SH_LIGHTS = {
    "exact": 1e-10,  # float64: closed forms and identities
    "tiny_cone": 1e-6,  # closed form: cone of half-angle 1e-4 vs its a -> 0 limit (O(a²))
    "quadrature_step": 2e-3,  # closed form: project_function of an indicator, n_theta = 400
    "file": 1e-6,  # float32: through a float32 EXR
}

TEXEL = {
    "affine": 1e-12,  # float64: interpolated affine attribute vs the exact texel centre
    "bary_sum": 1e-12,  # float64: |sum(barycentric) - 1|
    "bary_min": -1e-12,  # float64: smallest allowed barycentric weight
    "closest": 1e-9,  # float64: conservative sample distance beyond half a texel diagonal
}

TEXEL_PIPELINE = {
    # float32 (no rays: unoccluded texels are analytic): transfer stored in float32 (u/2 · 0.5)
    "analytic": 1e-6,
    "texture": 1e-6,  # float32: albedo from a float32 EXR times the analytic transfer
    "png_albedo": 1e-5,  # float32, relative: an sRGB-decoded 8-bit code times the transfer
    # float32: normals from a float32 EXR normal map (u per component, |∇t| ≤ 1): 1e-5
    "normal_map": 1e-5,
    # closed form: round_trip_rms of the fine-to-coarse sphere resampling (measured 1.5e-2)
    "round_trip_rms": 3e-2,
    # closed form: resampled analytic transfer vs the coarse mesh's own analytic transfer
    # (normals of the coarse icosphere differ from the fine one's)
    "resampled_vs_analytic": 2e-2,
}

TEXTURES = {
    "exact": 0.0,  # texel centres, 1:1 identity
    "float64": 1e-12,  # float64: closed forms evaluated in float64
    "float32": 1e-6,  # float32: values that went through float32 storage
    "unit": 1e-12,  # float64: |n| - 1 of renormalised normals
}

RESAMPLE = {
    "closest": 1e-12,  # float64: closest-point distance and position against brute force
    "on_surface": 1e-12,  # float64: query on a vertex, edge or face: distance and position
    "linear": 1e-10,  # float64: a linear function of position resampled on the same plane
    "smooth_round_trip": 1e-2,  # closed form: round_trip_rms of a smooth function, 5120 -> 1280
    # wall time (not a numeric tolerance): 50 k triangles, 10 k queries with the round trip;
    # measured 0.6 s here, a 30× allowance for slower or loaded machines
    "seconds": 20.0,
}

FIT = {
    "kernel": 1e-12,  # float64: Dr.Jit vs numpy kernel (relative) where ρ >= 0.3 mm
    "kernel_terms": 1e-14,  # float64: for any ρ, relative to the tails that cancel
    "kernel_grad": 1e-6,  # float64: AD derivative vs central differences (h² truncation)
    "scatter_sum": 1e-12,  # float64: build_pairs + render vs dipole.scatter_sum (relative)
    "render": 1e-12,  # float64: render_dr vs render (relative to the largest pixel)
    "round_trip": 1e-13,  # float64: coefficients -> (u, v) -> coefficients (relative)
    "params_dr": 1e-14,  # float64: from_params_dr vs from_params (relative)
    "gradient": 1e-5,  # float64: loss gradient vs central differences (relative, h = 1e-5)
    "jacobian": 1e-10,  # float64: forward-mode 2 Jᵀr vs reverse-mode gradient (relative)
    "recovery": 5e-3,  # closed form: fitted σs', σa vs the truth (relative); the issue asks 2 %
    "fit_image": 1e-6,  # closed form: fitted image vs target (relative to the largest pixel)
}

FIT_SEARCH = {
    # closed form: the simplex stops when its vertices are within X_TOLERANCE = 1e-4 of each
    # other in (u, v); σa and σs' move by |δv| + |δu|/2 (from_params), ≤ 1.5e-4 relative: 2e-3
    # is 13× that, well inside the 5 % and FIT's 5e-3
    "recovery": 2e-3,
    # closed form: brentq's xtol (1e-3 in u) on a root that is exact (the target is the model);
    # v = −log(σt' √(3 e^u)) moves by half of that
    "brightness_u": 1e-3,
}

FIT_WALK = {
    # the per-pixel walk model vs volpath (stderr, k = 4: 3 channel sums; the walks' error from
    # the spread of 8 seeded replicates, known to ~27 %, hence 4 and not 3)
    "sigma": 4.0,
    "replicates": 8,
    "spp": 64,  # volpath samples per pixel of that comparison
    "walks": 16,  # walks per pixel and channel of each replicate
    # bias: with common random numbers the objective is piecewise smooth (a free flight that
    # crosses the boundary jumps): at 8 walks × ~60 pixels its kinks stop the simplex within
    # a few 1e-3 of the exact minimum (measured 3.4e-3 in blue, 5e-4 in red and green); 1 %
    "crn_recovery": 1e-2,
}

FIT_SCENE = {
    # closed form: every coefficient within 2 % (the bar); the target is sushi-prt's
    # own image of the same bake, so the fit recovers it to < 1e-6 (README) whatever the rays
    "recovery": 0.02,
}

SCENE_AND_BAKE = {
    # float32 (no rays: unoccluded planes are analytic): ρ × the white transfer, relative:
    # two float32 roundings (2u = 1.2e-7); 1e-6
    "albedo_scaling": 1e-6,
    # float32: an unoccluded plane's relit radiance vs its colour (values ≤ 0.4, float32
    # transfer and lighting, 9 terms): 1e-5
    "relight": 1e-5,
}

MESH = {
    "ply_float32": 1e-6,  # float32: PLY stores float32 positions and normals (relative)
    "repaired_normal": 1e-7,  # float32: transfer of a repaired normal = the face normal's
}


# ---------------------------------------------------------------------------------------------
# tests/test_instancing.py
# ---------------------------------------------------------------------------------------------

INSTANCING = {
    # float64: eval_basis at mirrored/reflected directions vs the mirror parities and the SH
    # matrix of a reflection, orders 1-11 (every l <= 10), unit directions; measured 8.5e-15
    # at order 10 for a random reflection (the rotation matrix's own float64 error, ~1e-14)
    "reflection": 1e-11,
    # float64: the instance's rotated lighting vs L @ rotation_matrix(Q), and its
    # reconstruction at d vs L's at Q d (rotation contract, SH_BASIS["rotation_contract"])
    "rotation": 1e-11,
    # float32: an instance that is only translated shares its source's transfer bit for bit;
    # the lighting passes through an identity SH matrix (float64) -> a few float64 ulps of the
    # float32 products, far under 1e-9
    "same": 1e-9,
    # float32: a flat texel plane (analytic transfer, no rays) relit as a rotated/mirrored
    # instance vs the direct bake of the transformed copy: the analytic transfer of two float32
    # normals that differ by rounding of the transform (~1e-7 per component), times |L| ~ 3
    "analytic_copy": 1e-5,
    # noise: seed-to-seed spread (sample std over seeds 0-7) of the relit radiance of the
    # direct bake of the transformed copy (torus-like self-shadowing mesh, 640 vertices x 3
    # channels, SHOrder(4) Rays(256) Spectral(1), sun + coloured hemisphere), per entry, reduced
    # by RMS over entries / max over entries. Measured (rotated copy / rotoreflected copy):
    # RMS 5.49e-3 / 5.13e-3, max 2.21e-2 / 2.31e-2. The test compares the instance (source
    # baked with seed 0) with the copy baked with seed 1: two independent estimates, so the
    # expected RMS difference is sqrt(2) x the RMS spread; measured 7.7e-3 / 6.9e-3 (1.40x,
    # 1.35x) and max 4.9e-2 / 6.9e-2 (2.2x, 3.0x the max spread).
    "spread_rms": 5.5e-3,
    "spread_max": 2.3e-2,
    # k for the RMS (a mean over 1 920 entries: its own scatter is a few %; sqrt(2) expected,
    # k = 2 leaves 40 % margin) and for the max (5, the suite's rule for a max over many
    # entries). The wrong direction (Q instead of Q^-1) measured RMS 0.18 / 0.29 and ignoring
    # the rotation 0.11 / 0.21: 10-25x the RMS bound, which the test also checks.
    "k_rms": 2.0,
    "k_max": 5.0,
    # noise: the same spread for the symmetric-pieces test (the mirrored right half of a ring,
    # 400 vertices x 3 channels, outdoor set with the left half as blocker + indoor set alone,
    # baked in place, seeds 0-7): RMS 4.95e-3, max 3.19e-2; instance (seed 0) vs in place
    # (seed 1) measured RMS 7.3e-3 (1.47x), max 8.2e-2 (2.6x); the same k as above
    "half_spread_rms": 5.0e-3,
    "half_spread_max": 3.2e-2,
}

BC3 = {
    # closed form: 8-bit quantisation with per-channel scale and bias rounds to nearest, so
    # |error| <= scale / 510; the factor allows float32 rounding of scale and bias
    "quantize": 1.0 / 510.0 * (1.0 + 1e-5),
    # closed form (BC3's colour block, in 8-bit codes): 2-bit indices over 4 levels between the
    # endpoints give half a palette step, block range / 6; the endpoints are RGB 5:6:5, and
    # etcpak truncates them (its to565 masks the low bits) after an inset of range / 16, so
    # up to one 5-bit (255 / 31, R and B) or 6-bit (255 / 63, G) step more; + 1 for the
    # decoder's truncation. Holds for a ramp whose channels rise together (measured: the G
    # channel of the slope-8 ramp reaches it within 0.05 code)
    "colour_step": (255.0 / 31.0, 255.0 / 63.0, 255.0 / 31.0),
    "colour_levels": 6.0,  # divisor of the block range: half of range / 3
    # closed form (alpha block): 8-bit endpoints and 3-bit indices over 8 levels: half a step,
    # block range / 14, + 1 for rounding
    "alpha_levels": 14.0,
    "rounding": 1.0,
    # texture2ddecoder truncates interpolated levels, our decode_blocks rounds to nearest (the
    # D3D format leaves this rounding to the implementation): they differ by at most 1 code
    "decoders": 1,
    # float32: relight's texel radiance of BC3-chosen targets (stored_transfer: the decode of the
    # same deterministic encoding) vs L·T of the transfer read back from the exported DDS: the
    # same float32 values, lit in float64 and dilated by the image path; ≤ a few u32 of the
    # peak (measured 0). 1e-6 relative to the peak radiance. The same bound for a CPCA set's
    # BC3 weight targets (stored_weights vs the DDS decode): the same float32 weights, lit by
    # the same Compressed.relight (float32 constants, 1 + r terms), dilated by the image path
    # (measured 0)
    "relight_from_dds": 1e-6,
}

GLTF = {
    # float32: scene.glb stores the light groups' SH signals (float64 in relight) and run-time
    # albedo colours as float32, one rounding each (u = 2⁻²⁴); the loader sums L·T in float64
    # from the same float32 transfer, so |Δ| ≤ 2u Σ|L_i t_i|; 4u leaves a factor 2
    "signal_rounding": 4 * 2.0**-24,
    "atol": 1e-12,  # float64: sums of exact zeros (unlit channels) may differ by a few ulps
    "float32": 2.0**-23,  # float32: positions and signals stored once in float32 (relative)
    # float32: a texture albedo read through TEXCOORD_0 = (u, 1 − v) in float32 moves the
    # bilinear lookup by ≤ 1e-7 in uv; an 8² checker of contrast 0.8 changes ρ by ≤ 1e-5 of
    # itself there
    "texture": 1e-5,
    # float32: a CPCA set is lit from float32 cluster constants and weights on both sides
    # (cpca.Compressed.relight); the float32 signal moves each constant by ≤ 1 ulp, and a sum
    # of 1 + 4 float32 terms ≤ the radiance's magnitude stays within a few ulps: 8 ulp = 1e-6
    # of the largest radiance
    "cpca_float32": 1e-6,
}

CPCA = {
    # float32: reconstruction with r >= D weights is exact up to rounding: w = B (x − m) is a
    # D-term float32 dot product (≤ D u relative to |x − m|), x̂ = m + Bᵀ w another (≤ D u), and
    # the float32-rounded eigenvectors are orthonormal to √D u; 4 D u (relative Frobenius) at
    # D = 27 is 6.4e-6. Measured 1.1e-7 at D = 27.
    "exact_per_coefficient": 4 * U32,  # × D
    # float64-accumulated covariance of float32 data vs numpy's float64 SVD: the residual is
    # quadratic in a basis error of ~D u, so the rank-r error equals Eckart–Young's optimum to
    # ~1e-6 relative; measured ≤ 9e-9 (relative, squared error, r = 1, 4, 12). 1e-5.
    "eckart_young": 1e-5,
    # float64: high-quality moments updated with the moved samples vs summed afresh: the same
    # float64 terms added in another order, plus the removed ones: ~n u64 of the largest sum for
    # n = 2000 terms, 4.4e-13; measured 3.3e-16; asked 1e-12.
    "moments_update": 1e-12,
    # float32: a reassignment distance |x|² + (|m|² − 2x·m) − Σ_j (x·b_j − b_j·m)² is a D + 1
    # term float32 product and a sum of r squares, then a cancelling difference: ≤ ~(D + r + 2) u
    # of |x|² + |m|² = 2.2e-6 at D = 27, r = 4; asked 4 (D + r + 2) u = 1.6e-5 (relative to
    # |x|² + max |m|²); measured 3.3e-7.
    "reassign_float32": 4 * (27 + 4 + 2) * U32,
    # float32: compressed relighting (m·M) + Σ_j w_j (b_j·M) vs (m + Σ_j w_j b_j)·M is the same
    # sum in another order: per sample ≤ (D + r + 2) u Σ_i |M_i| (|m_i| + Σ_j |w_j b_ji|)
    # (the test computes this bound per sample and channel); "relight_gamma" is the factor
    # multiplying u × (D + r + 2). Measured ≤ 0.064 of the bound (C = 1 and 3).
    "relight_gamma": 1.0,
    # float64: the documented per-texel filtering vs bilinear filtering of the reconstructed
    # radiance image: the same weights and terms, summed in another order: 1e-12 relative
    # (measured 0: the same float64 operations).
    "border_filtering": 1e-12,
    # closed form: naive bilinear of weights across a cluster border is badly wrong (two
    # bases, means far apart: measured 0.16 of the largest radiance at the border's midpoint);
    # asked > 0.05.
    "border_naive_wrong": 0.05,
    # float32: relight's vertex radiance of a CPCA set (float32 radiance times a white albedo,
    # summed into float64) vs Compressed.relight: one or two float32 roundings, 4 u = 2.4e-7
    # (measured 0: the same products); the raw transfer's radiance differs by 7 % here
    "relight_shown": 4 * U32,
    # float32: D3DX's normalisation (w / s, b · s: one rounding each, so each term w_j b_j moves
    # by ≤ 2u of itself) and the two float32 reconstructions m + Σ_j w_j b_j (r + 1 terms, each
    # ≤ (r + 1) u Σ|terms|): per value |x̂_normalised − x̂| ≤ (2r + 4) u (|m| + Σ_j |w_j b_j|);
    # "normalize_gamma" multiplies that bound. Measured ≤ 0.30 of it (r = 4, 8, 27).
    "normalize_gamma": 1.0,
    # closed form + float32: quantising a normalised weight to q / Q moves it by ≤ 1 / (2Q) (half
    # a step; the decode q / Q adds one float32 rounding, ≤ u), so per value
    # |x̂_stored − x̂_normalised| ≤ Σ_j |b_kj| / (2Q) plus the two reconstructions' rounding,
    # (2r + 4) u (|m| + Σ_j |w_j b_j|) as above; "quantise_gamma" multiplies the rounding part
    # (the step part is exact and nearly attained: measured 0.96–0.98 of the whole bound for
    # snorm8 / snorm16, 0.87 for float16 tables alone, where one basis vector dominates a value).
    "quantise_gamma": 1.0,
    # closed form: float16's unit roundoff 2⁻¹¹ — rounding a table value to binary16 moves it
    # by ≤ 2⁻¹¹ of itself in the normal range and by ≤ 2⁻²⁵ (half the subnormal spacing) below
    # 2⁻¹⁴, so per value |x̂_f16 − x̂_f32| ≤ 2⁻¹¹ (|m| + Σ_j |w_j b_j|) + 2⁻²⁵ (1 + Σ_j |w_j|)
    # plus the float32 rounding above
    "float16_roundoff": 2.0**-11,
    "float16_subnormal": 2.0**-25,
}

ANIMATION = {
    # float64: morph_positions' einsum vs the hand-written sum base + Σ w_i Δ_i: the same
    # products summed in another order, ≤ (T + 1) u64 Σ |terms| ≈ 1e-15 for terms of order 1
    # (measured 8.9e-16). 1e-12.
    "morph_closed_form": 1e-12,
    # float32: the glTF stores positions and deltas as float32; the posed bowl vs the float64
    # formula y = x² + z² + 0.5 · x/2 on the 2 × 2 plane (|terms| ≤ 2.5): 3 roundings of ≤ 2.5 u32
    # each ≈ 4.5e-7 (measured 0: these values are exact in float32). 1e-6.
    "morph_float32_target": 1e-6,
    # float32: the skinned plane's keyframes vs the hand-posed plane (float64 rotation of the
    # float32 positions): the stored quaternion and lift are float32, |p| ≤ 1.5: a few u32 of
    # 1.5, ≈ 3e-7 (measured ≤ 1.4e-8). 1e-6.
    "skin_float32_keys": 1e-6,
}

BLEND = {
    # float64: relight's blended vertex radiance (each set's L·T times its key coefficient,
    # summed) vs 0.7 a + 0.3 b of the keys' sums computed by hand: the same terms multiplied
    # and added in another order, a few u64 (1.1e-16) relative to the largest radiance;
    # blended positions likewise for |p| ≤ 1.5. 1e-12, relative (absolute for positions).
    "lerp_float64": 1e-12,
    # float32: a frame written as a PLY by trimesh (float32 positions) vs its float64 source,
    # |p| ≤ 1.5: half a float32 ulp of 1.5 = 6e-8. 1e-7.
    "ply_float32": 1e-7,
}

# tests/test_gltf_blend.py. Relighting the loaded blended scene is held to GLTF's float32 signal
# bound of each set times its key coefficient: the tests' track times and positions are float32
# numbers, so the stored track is the scene's and the coefficients are relight's (asserted
# exactly); relight multiplies c into the exit factor, the loader after ρ — the same float64
# product in another order, a few u64, far below the float32 bound.
GLTF_BLEND = {
    # float32: a loaded posed vertex POSITION + Σ_j c_j Δ_j (float32 POSITION and deltas, summed
    # in float64) vs blended_mesh's float64 Σ_k c_k pose_k: one rounding of the key-0 pose and
    # one of each delta, ≤ u32 (|p_0| + Σ_j c_j |Δ_j|) per coordinate; 2 u32 of that leaves a
    # factor 2 (measured 0 on PLY frames, which are float32 already)
    "pose_float32": 2 * U32,
    # float32: a morph weight of the glTF animation, sampled LINEAR from float32 keyframes, vs
    # c_j of the track's position: the stored weight (≤ u32 · 1) and a crossing time rounded to
    # float32 (≤ u32 |t| · |dc/dt|); 2 u32 · (1 + max|t| max|dw/dt|) leaves a factor 2
    "animation_float32": 2 * U32,
}

RELIGHT_CONTROLS = {
    # float64: an SH rotation matrix built by recurrence (sh.basis.rotation_matrix) applied to a
    # projected sun vs the sun projected at the rotated direction: ~order² products of terms
    # ≤ 1, rounding ≈ 1e-15 relative (measured ≤ 3e-15); the relight test sums a few such
    # signals' L·T (factor 10 there). 1e-12 relative to the largest value.
    "rotation_float64": 1e-12,
    # float64: relight's sum of the groups' L·T vs the sum of relights with one group each:
    # the same terms added in another order, a few u64. 1e-12 relative.
    "sum_float64": 1e-12,
}

# ---------------------------------------------------------------------------------------------
# tests/test_viewer.py (the WebGL page in headless Chromium against relight + render_preview)
# ---------------------------------------------------------------------------------------------

VIEWER = {
    "u32": U32,
    # closed form: the agreement threshold for the page's image against Mitsuba's
    # preview of relight, relative RMSE in linear light over the pixels both cover, each
    # object's pixels eroded by one pixel (outer and inner silhouettes). What remains is the
    # preview's random samples in a pixel (a box average) against the page's pixel centre,
    # across sub-pixel detail (albedo-texture edges, fluted columns), and float32 shading.
    "image_relative_rmse": 0.02,
    # the preview's samples per pixel in these comparisons: at relight's default 4 the
    # preview's own noise is 2.2 % on the default scene at 320 × 200 (measured: 4 spp against
    # the page 2.37 %, 64 spp 0.84 %); 64 keeps the comparison about the shading
    "preview_spp": 64,
    # noise (sub-pixel detail): one CPCA object's pixels alone in the default scene (the slow
    # test). The pedestal's creases lie inside its silhouette, where the preview's box average
    # and the page's pixel centre differ: 1.68 % without CPCA, 1.65–2.0 % with it (rotation 0 /
    # 90); the wall 0.02 %, the column 1.1 %. 3 % leaves a factor 1.5 (relight lights these
    # sets from their compressed data, as the page must).
    "cpca_object_relative_rmse": 0.03,
    # float32: band l of an SH rotation by the Ivanic–Ruedenberg recurrence is built from band
    # l − 1 and band 1 with a few products and sums per entry, so a float32 implementation's
    # error grows about linearly in l from ~u per entry (entries ≤ 1); order² · u · 4 bounds
    # it with a factor ≥ 4 at every order to 10 (2.4e-5 at order 10). The page's is float64
    # (JavaScript numbers) and the same recurrence: measured max |Δ| = 0 at orders 1–10, 16.
    "sh_rotation_per_band": 4.0,
    # float32: each group's L·T is a float32 dot product of ≤ C·n² = 27 terms, written to a
    # float32 target; "both" is the same two sums added once more: ≲ (27 + 2) u of the
    # magnitudes per pixel; 64 u leaves a factor 2 (measured 2.0 u, RGBA32F target).
    # Absolute floor for exact zeros: 1e-7.
    "group_sum_ulps": 64.0,
    "group_sum_atol": 1e-7,
}


# ---------------------------------------------------------------------------------------------
# tests/test_sss_hierarchy.py (deterministic: float64 sums of the dipole's area kernel)
# ---------------------------------------------------------------------------------------------

SSS_HIERARCHY = {
    # closed form (a claim's threshold): issue 12 §3's goal for the hierarchical scatter sum,
    # and the error bound its docstring states at the default ε: relative RMS over samples,
    # channels and coefficients against the exact all-pairs sum (today's 1e-3-energy cut-off
    # alone costs 9e-4 of it); also the slab's total energy, and a bake's exit transfer (float32
    # storage adds 6e-8). The default ε = 0.5 (second-moment nodes, leaves of 16) measured
    # 7.6e-5 on the test's skin1 50 mm sphere of 3,000 samples, 1.4e-4 on the 100 mm
    # sphere of 20 k and 8e-4 on test_subsurface's slab under (1, x, x², cos 3x), the hardest
    # smooth case (ε 0.7: 4.3e-4, 6.5e-4, 2.2e-3: the error grows like ε^3-4); the slab's energy
    # 6e-5 low. The tests hold the stated bound, not the measurement.
    "relative_rms": 2e-3,
    # float32: ε = 0 with nothing skipped sums the same N = 3000 positive terms per entry as the
    # all-pairs reference, each weight evaluated in float32 (~20 operations: ≲ 20 u = 1.2e-6,
    # u = 6e-8; the ring's difference of two tails loses up to r/ρ ≈ 100 more for the farthest
    # samples, whose share is ~e^{-σ r} small); the float64 sum adds ~N u64. Measured 8.9e-8
    "exact_float32": 1e-5,
    # order of the node expansion (closed form): halving a cluster's size at a fixed distance
    # divides the error of its second-order expansion by >= 2³ (third order; a symmetric
    # cluster gives 2⁴, measured 15-25), the monopole's by about 2² (measured 3.7-4.0)
    "third_order_ratio": 8.0,
}


# ---------------------------------------------------------------------------------------------
# The tabulated thick-object profile (sushi_prt.sss.tabulated; tests/test_tabulated.py)
# ---------------------------------------------------------------------------------------------

TABULATED = {
    # Monte Carlo: a table's p_exit vs the exact value, in its own standard errors (4σ: a false
    # failure once in ~16 000 runs) ...
    "sigmas": 4.0,
    # ... plus float32 rounding of the weights over a walk (~1e-7 per interaction, a few
    # hundred interactions at ω = 0.99)
    "float32": 2e-5,
    # closed form: K (a cubic spline of ln K through quarter-octave densities) integrated by
    # quadrature vs the table's cumulative: the spline's bias from placing each bin's mean
    # density at its geometric centre, (1/4)² of ~6 % for K ~ 1/r (0.5 % measured at 2^18
    # walks), and the bins' noise at 2^16 walks
    "density_integral": 0.01,
    # closed form: the area kernel on a uniformly lit slab vs the disc's total, any spacing
    # (the dipole's bound, TOL DIPOLE["area_kernel_slab"]; measured within 1.8 % on skin1)
    "area_kernel_slab": 0.02,
    # float32 + expansion: the hierarchy vs the exact sum (uniform [0, 1] irradiance on a
    # 10 mm skin1 sphere; measured 8.6e-4 at 2^18 walks, the node expansion's K″ from the
    # spline is the part beyond the dipole's 1e-4)
    "hierarchy": 3e-3,
    # closed form: a baked slab at 1 mm spacing vs the table's slab radiance (the area
    # kernel's quadrature, as SUBSURFACE["slab"])
    "slab_bake": 0.02,
}


# ---------------------------------------------------------------------------------------------
# tests/test_walk.py (random-walk subsurface transfer)
# ---------------------------------------------------------------------------------------------

WALK = {
    # float32: in a non-absorbing medium every walk leaves with weight exactly 1 (α' = 1.0, no
    # Russian roulette), so L·T = √(4π) · fl32(Y_00) summed in float64: <= 2u of 1 (u = 6e-8);
    # measured 5.2e-8 (icosphere, skin1-like σs', both start modes)
    "furnace": 4 * U32,
    # float32: the bake stores the transfer in float32 (+u) after ρ = 1 and the float64 pass sum
    "furnace_stored": 8 * U32,
    # float32: direct + bounce on the same walks is 1 up to the rounding of √(4π)·Y_00 (2u) and of
    # the barycentric interpolation of the constant previous pass (b0 + b1 + b2 = 1 within ~4u)
    "gather": 16 * U32,
    # stderr, k = 4: a dozen entries (points × channels × coefficients) against a closed form or
    # volpath, in standard errors of the difference computed in the test (the closed form's
    # exact variance; volpath's stderr and the walks' spread over seeded replicates). Measured
    # on the volpath comparison at 4x the test's samples: |z| <= 1.0; at the test's: <= 2.0
    "sigma": 4.0,
    # float32: SH of the exit direction and the refracted direction in float32 (~20 operations:
    # |ΔY| <= 20 u |Y|max = 1e-6 · 0.5), per entry of the Beer–Lambert slab
    "float32": 1e-6,
    # replicate walks (independent seeds) whose spread estimates the walk's standard error:
    # 8 replicates give a standard deviation to ~27 % (hence k = 4 above, not 3)
    "replicates": 8,
    # closed form (a claim's threshold): issue 13 §2's goal for the 12 mm skin1 ball, relative
    # RMSE against volpath with the reference noise removed; measured 4.4 % (sun) and 2.9 % (sky)
    # at the test's settings (benchmarks/sss_walk.py)
    "ball_goal": 0.05,
}
