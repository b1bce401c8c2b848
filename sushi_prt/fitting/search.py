"""Derivative-free fitting per channel: Nelder–Mead on (u, v) from a brightness-matched start.

For forward models without a cheap gradient (the random walk of :mod:`sushi_prt.sss.walk`,
whose image is a Monte Carlo estimate), :func:`fit_search` fits σs' and σa per colour channel
(η fixed) with scipy's bounded Nelder–Mead simplex on the two parameters of each channel,
u = log(1 − α') and v = log ℓd (:func:`sushi_prt.fitting.model.to_params`: R_d,total depends
on α' only, ℓd sets the blur), minimising the loss of :mod:`sushi_prt.fitting.model` (mean
squared relative error over the masked pixels, with its floor) channel by channel: a channel's
image depends on its own (u, v) only, so the six-parameter problem is three independent
two-parameter ones.

Why derivative-free. A channel has two parameters, so a simplex needs a handful of evaluations
per step, about what a finite-difference or forward-mode gradient would cost. Gradients of a
random walk by Dr.Jit's AD would have to differentiate through the free-flight sampling
(distances sampled by inverting e^{−σt s} move with σt, and a moving distance moves the boundary
hit, a discontinuity that plain AD misses: a path-space or reparameterised estimator is a
project of its own) and through a symbolic loop of unbounded length; a simplex needs only
values. The values must be a smooth function of the parameters for the simplex to converge:
the forward model is evaluated with *common random numbers* (the same seed at every
evaluation), so the estimate at nearby parameters uses the same random numbers and changes
smoothly with them, instead of by a fresh draw of noise each time.

Far starts. The loss of a far start (marble's α' = 0.999 for skin1's 0.96, a factor 25 in
1 − α') is flat in the wrong places and a local method can stop in a local minimum
(README: the dipole fit from marble stops with errors up to 27 %). Before the simplex, each
channel's α' is set so that the model's total masked brightness equals the target's, at the
start's σt' (:func:`brightness_start`): at fixed σt' the brightness of a lit object falls
monotonically with 1 − α', whatever its shape, so this is a one-dimensional root (scipy's
``brentq`` on the log ratio, a few evaluations), and it moves a far start next to the valley
the simplex then follows. The same match at the start's ℓd (:func:`brightness_at_length`,
monotone for thick objects) is a second starting point: a simplex runs from each (multi-start)
and the lower end point wins. ``starts`` adds further starting points (multi-start): the
best end point wins.

Noise. A squared loss against a *noisy model* is biased: with model m = μ + ε (the walks' own
error, fixed by the common random numbers but of variance v per pixel), E[(m − t)²] = (μ − t)² + v,
and since a walk estimate's variance grows with its mean (most walks carry little, a few carry
much), the minimum moves to dimmer images: at 32 walks per pixel skin1's blue came out 40 % low
in σs'. With ``second``, an independent estimate m₂ (another seed), the loss is
Σ w² (m₁ − t)(m₂ − t), whose expectation is (μ − t)² plus the target's variance, a constant:
unbiased. The weights must not depend on each pixel's noisy target either (pixels that came out
dark also have a small estimated error, and weights 1/t² or 1/σ² favour them, pulling the fit
dimmer by 10 % here). ``weighting="absolute"`` weighs every pixel of a channel alike, which
loses the dim side, where the blur shows (skin1's blue ℓd is 0.7 mm in a 12 mm ball): there a
point 15 % off in σs' had a lower loss than the truth. ``weighting="smoothed"`` weighs relative
errors against the target box-filtered over 5×5 pixels: the dim side counts, and a pixel's weight
hardly depends on its own noise.

Public names: :func:`fit_search` → :class:`SearchResult`, :func:`brightness_start`,
:func:`brightness_at_length`,
:func:`dipole_channels` (the dipole of a :class:`~sushi_prt.fitting.model.FitProblem` as a
channel model), :data:`ChannelModel`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.optimize

from ..base.materials import DipoleMaterial
from . import model

__all__ = [
    "ChannelModel",
    "SearchResult",
    "brightness_at_length",
    "brightness_start",
    "dipole_channels",
    "fit_search",
]

log = logging.getLogger(__name__)

# channel_model(c, sigma_s_prime, sigma_a) -> image of channel c, (H, W) float64 (mm⁻¹ in)
ChannelModel = Callable[[int, float, float], np.ndarray]

SIMPLEX_STEP = (0.3, 0.3)  # the first simplex's edges in (u, v): ±30 % in 1 − α' and in ℓd
X_TOLERANCE = 1e-4  # simplex size at which a channel stops (≈ 1e-4 relative in σs', σa)
# ... and loss spread, relative to the loss at the simplex's start: the common-random-number
# objective of a Monte Carlo model is smooth only down to kinks of ~1/(walks · pixels)
F_TOLERANCE = 1e-6
MAX_EVALUATIONS = 200  # per channel and start, brightness match included
WEIGHTINGS = ("relative", "absolute", "smoothed")  # fit_search's loss weights (its docstring)
SMOOTHING = 5  # "smoothed" weights: the box filter's width over the masked target, in pixels
_BRIGHTNESS_U = (-12.0, -0.05)  # bracket of the brightness match: 1 − α' from 6e-6 to 0.95
_BRIGHTNESS_XTOL = 1e-3  # in u


@dataclass(frozen=True, eq=False)
class SearchResult:
    """What :func:`fit_search` found.

    =================  ===============  =================================================
    Field              Type / shape     Meaning
    =================  ===============  =================================================
    ``material``       DipoleMaterial   fitted coefficients (η of the start)
    ``start``          DipoleMaterial   the given start
    ``image``          (H, W, 3)        the model's image at ``material``
    ``start_image``    (H, W, 3)        the model's image at ``start``
    ``channel_loss``   (3,)             each channel's share of the loss at the fit
    ``start_loss``     float            the loss at ``start``
    ``evaluations``    (3,) int         model evaluations per channel (all starts)
    ``begun``          (3, 2)           (u, v) where each channel's winning simplex began
    ``seconds``        float            wall time of the search
    =================  ===============  =================================================
    """

    material: DipoleMaterial
    start: DipoleMaterial
    image: np.ndarray
    start_image: np.ndarray
    channel_loss: np.ndarray
    start_loss: float
    evaluations: np.ndarray
    begun: np.ndarray
    seconds: float

    @property
    def loss(self) -> float:
        """The loss at the fit (the sum of :attr:`channel_loss`)."""
        return float(np.sum(self.channel_loss))


def dipole_channels(problem: model.FitProblem, eta: float) -> ChannelModel:
    """The dipole image of ``problem`` one channel at a time (the Dr.Jit kernel of
    :func:`sushi_prt.fitting.model.render_dr`), as :func:`fit_search` takes it."""
    import drjit as dr

    from ..base.backend import array_namespace

    float64 = array_namespace().Float64
    pixels = problem._pixel_map

    def channel(c: int, sigma_s_prime: float, sigma_a: float) -> np.ndarray:
        exits = model._exit_radiance(
            problem,
            dr.opaque(float64, float(sigma_s_prime)),
            dr.opaque(float64, float(sigma_a)),
            eta,
            c,
        ).numpy()
        return (pixels.exit_factor * (pixels.forward @ exits)).reshape(problem.shape)

    return channel


def brightness_start(
    problem: model.FitProblem,
    channel_model: ChannelModel,
    c: int,
    sigma_t: float,
    eta: float,
    counter: Callable[[], None] | None = None,
) -> tuple[float, float]:
    """The (u, v) of channel ``c`` on the line of constant σt' = ``sigma_t`` (mm⁻¹) at which the
    model's summed masked image equals the target's (module docstring): a root of
    log(Σ model / Σ target) in u = log(1 − α') by ``brentq`` in [−12, −0.05], with
    σs' = (1 − e^u) σt', σa = e^u σt' (so v = −log(σt' √(3 e^u))); the nearer end where the
    target lies outside what the model reaches there. ``counter()`` is called per evaluation.

    Why constant σt': the free flights, hence the paths, do not change along that line, and
    each scattering event multiplies a path's weight by α', so the brightness falls
    monotonically as u rises, for any shape (at constant ℓd instead, a small object becomes
    transparent as σt' falls, and brighter again: marble's ℓd in a 12 mm ball)."""
    mask = problem.mask
    wanted = float(np.sum(problem.target[mask][:, c]))
    if not wanted > 0:
        raise ValueError(f"brightness_start: channel {c} of the target is black where masked")
    sigma_t = float(sigma_t)

    def excess(u: float) -> float:
        image = channel_model(c, -np.expm1(u) * sigma_t, np.exp(u) * sigma_t)
        if counter is not None:
            counter()
        got = float(np.sum(image[mask]))
        return np.log(max(got, 1e-300) / wanted)

    lo, hi = _BRIGHTNESS_U
    at_lo, at_hi = excess(lo), excess(hi)
    if at_lo * at_hi > 0:  # no sign change: the end whose brightness is nearer
        u = lo if abs(at_lo) < abs(at_hi) else hi
    else:
        u = float(scipy.optimize.brentq(excess, lo, hi, xtol=_BRIGHTNESS_XTOL))
    return u, float(-np.log(sigma_t * np.sqrt(3.0 * np.exp(u))))


def brightness_at_length(
    problem: model.FitProblem,
    channel_model: ChannelModel,
    c: int,
    v: float,
    eta: float,
    counter: Callable[[], None] | None = None,
) -> float:
    """As :func:`brightness_start`, along the line of constant ℓd = e^v instead: the u whose
    summed image matches the target's (monotone for thick objects, where R_d,total depends on
    α' only; a small object can turn transparent at long ℓd: then the nearer end)."""
    mask = problem.mask
    wanted = float(np.sum(problem.target[mask][:, c]))
    if not wanted > 0:
        raise ValueError(f"brightness_at_length: channel {c} of the target is black where masked")

    def excess(u: float) -> float:
        material = model.from_params(np.full(3, u), np.full(3, v), eta)
        image = channel_model(c, material.sigma_s_prime[0], material.sigma_a[0])
        if counter is not None:
            counter()
        return np.log(max(float(np.sum(image[mask])), 1e-300) / wanted)

    lo, hi = _BRIGHTNESS_U
    at_lo, at_hi = excess(lo), excess(hi)
    if at_lo * at_hi > 0:
        return lo if abs(at_lo) < abs(at_hi) else hi
    return float(scipy.optimize.brentq(excess, lo, hi, xtol=_BRIGHTNESS_XTOL))


def fit_search(
    problem: model.FitProblem,
    channel_model: ChannelModel,
    start: DipoleMaterial,
    *,
    match_brightness: bool = True,
    starts: Sequence[DipoleMaterial] = (),
    x_tolerance: float = X_TOLERANCE,
    max_evaluations: int = MAX_EVALUATIONS,
    noise: np.ndarray | None = None,
    second: ChannelModel | None = None,
    weighting: str = "relative",
    progress: Callable[[int, int], None] | None = None,
) -> SearchResult:
    """Fit σs' and σa per channel of ``channel_model`` to ``problem``'s target by Nelder–Mead
    (module docstring).

    ====================  ===========  ====================================================
    Argument              Default      Meaning
    ====================  ===========  ====================================================
    ``problem``                        :class:`~sushi_prt.fitting.model.FitProblem`: its
                                       target, mask and loss floor (the rest is unused
                                       unless ``channel_model`` is :func:`dipole_channels`)
    ``channel_model``                  ``f(c, σs', σa) → (H, W)``, deterministic (common
                                       random numbers: the same seed at every call)
    ``start``                          starting material, σa > 0 in every channel
    ``match_brightness``  True         move the start's u to the brightness match
                                       (:func:`brightness_start`) before the simplex
    ``starts``            ()           further starting materials (multi-start)
    ``x_tolerance``       1e-4         simplex size in (u, v) at which a channel stops
    ``max_evaluations``   200          per channel and start
    ``noise``             None         the target's standard error ``(H, W, 3)``: weights
                                       1/σ (χ²) instead of ``weighting``'s
    ``second``            None         an independent estimate of the same model (another
                                       seed): the loss becomes Σ w² (m₁ − t)(m₂ − t),
                                       unbiased by the model's own noise (module docstring)
    ``weighting``         relative     ``"relative"``: the loss of
                                       :mod:`sushi_prt.fitting.model` (floored relative
                                       error); ``"absolute"``: squared error over the
                                       channel's RMS target; ``"smoothed"``: relative to
                                       the target box-filtered over 5×5 pixels of the
                                       object (weights that hardly depend on each pixel's
                                       own noise, but keep the dim side's information)
    ``progress``          None         ``progress(done, total)`` in model evaluations, total
                                       the budget (3 × simplexes × ``max_evaluations``); the
                                       last call has ``done = total``
    ====================  ===========  ====================================================

    Channels whose target is black where masked keep the start's values. Raises ``ValueError``
    for bad arguments (``to_params``: σa = 0)."""
    if not isinstance(problem, model.FitProblem):
        raise ValueError(f"fit_search: problem must be a FitProblem, got {type(problem)}")
    max_evaluations = int(max_evaluations)
    if max_evaluations < 10:
        raise ValueError(f"fit_search: max_evaluations must be >= 10, got {max_evaluations}")
    x_tolerance = float(x_tolerance)
    if not (np.isfinite(x_tolerance) and x_tolerance > 0):
        raise ValueError(f"fit_search: x_tolerance must be finite and > 0, got {x_tolerance}")
    eta = start.eta
    began_at = time.perf_counter()
    points = [np.stack(model.to_params(start))]  # (2, 3) each: rows u, v
    points += [np.stack(model.to_params(m)) for m in starts]
    budget = 3 * len(points) * (2 if match_brightness else 1) * max_evaluations
    spent = [0]

    def count() -> None:
        spent[0] += 1
        if progress is not None:
            progress(min(spent[0], budget), budget)

    if weighting not in WEIGHTINGS:
        raise ValueError(f"fit_search: weighting must be one of {WEIGHTINGS}, got {weighting!r}")
    residual = model._Residual(problem)
    weight = residual.weight
    if noise is not None:
        weight = _noise_weights(problem, noise)
    elif weighting == "absolute":  # 1 / (RMS target · √(3n)) per channel: scale-free
        rms = np.sqrt(np.mean(residual.target**2, axis=0))
        weight = np.broadcast_to(
            1.0 / (np.maximum(rms, 1e-300) * np.sqrt(residual.target.size)), weight.shape
        )
    elif weighting == "smoothed":
        weight = _smoothed_weights(problem)
    bounds = [model.U_RANGE, model.V_RANGE]
    fitted = np.empty((2, 3))
    begun = np.empty((3, 2))
    evaluations = np.zeros(3, dtype=int)
    channel_loss = np.empty(3)
    image = np.empty((*problem.shape, 3))
    start_image = np.empty((*problem.shape, 3))
    start_loss = 0.0
    for c in range(3):
        before = spent[0]

        def channel_image(x: np.ndarray, c: int = c) -> np.ndarray:
            """The model's image (H, W), or the pair of independent estimates (2, H, W)."""
            material = model.from_params(np.full(3, x[0]), np.full(3, x[1]), eta)
            models = (channel_model,) if second is None else (channel_model, second)
            out = np.stack([f(c, material.sigma_s_prime[0], material.sigma_a[0]) for f in models])
            count()
            if out.shape[1:] != problem.shape or not np.all(np.isfinite(out)):
                raise ValueError(
                    f"fit_search: the model's channel {c} image must be finite with shape "
                    f"{problem.shape}, got {out.shape[1:]} (finite: {np.all(np.isfinite(out))})"
                )
            return out

        def channel_loss_of(out: np.ndarray, c: int = c) -> float:
            """Σ (w (m − t))², or with two estimates Σ w² (m₁ − t)(m₂ − t): its expectation
            is that of the exact model's loss plus a constant, free of the estimates' own
            variance (which would otherwise pull a squared loss towards dimmer images)."""
            res = (out[:, problem.mask] - residual.target[:, c]) * weight[:, c]
            return float(np.sum(res[0] * res[-1]))

        first = channel_image(points[0][:, c])
        start_image[..., c] = first.mean(axis=0)
        start_loss += channel_loss_of(first)
        if not np.any(residual.target[:, c] > 0):
            fitted[:, c] = points[0][:, c]
            begun[c] = points[0][:, c]
            image[..., c] = first.mean(axis=0)
            channel_loss[c] = channel_loss_of(first)
            evaluations[c] = spent[0] - before
            continue
        best = None
        begins = []
        for point in points:
            x0 = np.clip(point[:, c], [b[0] for b in bounds], [b[1] for b in bounds])
            if not match_brightness:
                begins.append(x0)
                continue
            # the brightness match at the start's σt' and at its ℓd: the simplex runs from each
            at = model.from_params(np.full(3, x0[0]), np.full(3, x0[1]), eta)
            begins.append(
                np.array(
                    brightness_start(problem, channel_model, c, at.sigma_t_prime[0], eta, count)
                )
            )
            u_at = brightness_at_length(problem, channel_model, c, x0[1], eta, count)
            begins.append(np.array([u_at, x0[1]]))
        for x0 in begins:
            scale = max(abs(channel_loss_of(channel_image(x0))), 1e-300)

            def objective(x: np.ndarray, scale: float = scale) -> float:
                return channel_loss_of(channel_image(x)) / scale

            simplex = np.array([x0, x0 + [SIMPLEX_STEP[0], 0.0], x0 + [0.0, SIMPLEX_STEP[1]]])
            simplex = np.clip(simplex, [b[0] for b in bounds], [b[1] for b in bounds])
            found = scipy.optimize.minimize(
                objective,
                x0,
                method="Nelder-Mead",
                bounds=bounds,
                options={
                    "initial_simplex": simplex,
                    "xatol": x_tolerance,
                    "fatol": F_TOLERANCE,
                    "maxfev": max_evaluations,
                },
            )
            value = float(found.fun) * scale
            log.info(
                "fit_search: channel %d from u=%.4g v=%.4g: %d evaluations, loss %.4g (%s)",
                c,
                x0[0],
                x0[1],
                found.nfev,
                value,
                found.message,
            )
            if best is None or value < best[0]:
                best = (value, np.asarray(found.x, dtype=np.float64), x0)
        value, x, x0 = best
        fitted[:, c] = x
        begun[c] = x0
        final = channel_image(x)  # the winner's image (the model is deterministic)
        image[..., c] = final.mean(axis=0)
        channel_loss[c] = channel_loss_of(final)
        evaluations[c] = spent[0] - before
    if progress is not None:
        progress(budget, budget)
    material = model.from_params(fitted[0], fitted[1], eta)
    return SearchResult(
        material=material,
        start=start,
        image=image,
        start_image=start_image,
        channel_loss=channel_loss,
        start_loss=start_loss,
        evaluations=evaluations,
        begun=begun,
        seconds=time.perf_counter() - began_at,
    )


def _noise_weights(problem: model.FitProblem, noise: np.ndarray) -> np.ndarray:
    """Residual weights ``(n, 3)`` over the masked pixels from the target's standard error
    ``noise (H, W, 3)``: 1 / (σ √(3n)), σ floored at 1e-3 of the channel's median (a pixel
    whose samples happened to agree does not get an unbounded weight)."""
    sigma = np.asarray(noise, dtype=np.float64)[problem.mask]
    if sigma.shape != (int(problem.mask.sum()), 3) or not np.all(np.isfinite(sigma)):
        raise ValueError(f"fit_search: noise must be finite (H, W, 3), got {noise.shape}")
    floor = 1e-3 * np.maximum(np.median(sigma, axis=0), 1e-300)
    return 1.0 / (np.maximum(sigma, floor[None, :]) * np.sqrt(sigma.size))


def _smoothed_weights(problem: model.FitProblem) -> np.ndarray:
    """Residual weights ``(n, 3)``: 1 / (max(t̃, floor) √(3n)) with t̃ the masked target
    box-filtered over :data:`SMOOTHING` pixels (normalised by the mask's own filter, so the
    object's edge is not darkened) and the floor 1 % of the channel's largest t̃."""
    import scipy.ndimage

    mask = problem.mask.astype(np.float64)
    cover = scipy.ndimage.uniform_filter(mask, SMOOTHING, mode="constant")
    out = np.empty((int(problem.mask.sum()), 3))
    for c in range(3):
        blurred = scipy.ndimage.uniform_filter(problem.target[..., c] * mask, SMOOTHING)
        smooth = (blurred / np.maximum(cover, 1e-12))[problem.mask]
        floor = max(model.DEFAULT_RELATIVE_FLOOR * float(smooth.max()), 1e-300)
        out[:, c] = 1.0 / np.maximum(smooth, floor)
    return out / np.sqrt(out.size)
