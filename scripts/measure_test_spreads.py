"""Re-measure the seed-to-seed spreads that the test tolerances in ``tests/tolerances.py`` are
built on.

Run::

    .venv/bin/python scripts/measure_test_spreads.py [--seeds 8] [NAME ...]

with no NAME to run every measurement (about 6 minutes on an idle 2-core machine), or some of
``--list``. Each measurement re-runs the very estimate a test makes (the tests' own scene
builders, imported from ``tests/``), once per seed (seeds 0 .. N-1; the bake's ``seed`` picks
the per-point lattice shifts, the path tracers' ``seed`` their samplers), and prints one line
per quantity:

    name: spread S (what S is), mean M, per seed [v_0, v_1, ...]; extra figures

(M is the mean of the per-seed values v). A ``.z`` line is about an estimate that carries its
own standard error: its S is the standard deviation of z = (estimate − reference) / stderr
over seeds (and points, channels): about 1 when the in-test standard error is the whole error.

"spread" is the sample standard deviation across seeds (ddof = 1), taken per entry (point,
channel, SH coefficient) and then reduced as the line says (the max over entries for a test
that compares a max; the RMS for a test that compares an RMS). Where a test compares against a
closed form or a high-sample reference, the line also gives the bias: the seed mean minus the
reference, with its own uncertainty. Float32 bounds that tests use are printed next to the
measured rounding error they bound (``float32`` group), so the margins can be checked too.

The tolerances are k × these spreads, with k written next to each in ``tests/tolerances.py``;
paste the new figures into the comments there when the estimators, scenes or ray counts change.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import sushi_prt  # noqa: E402

MEASUREMENTS = {}


def measurement(func):
    MEASUREMENTS[func.__name__] = func
    return func


def spread(values: np.ndarray) -> np.ndarray:
    """Per-entry sample standard deviation across seeds (axis 0)."""
    return np.std(np.asarray(values, dtype=np.float64), axis=0, ddof=1)


def report(name: str, per_seed, spread_value: float, what: str, extra: str = "") -> None:
    per_seed = np.asarray(per_seed, dtype=np.float64)
    shown = "[" + ", ".join(f"{x:.3g}" for x in per_seed.ravel()) + "]"
    mean = float(np.mean(per_seed)) if per_seed.size else float("nan")
    print(
        f"{name}: spread {spread_value:.3g} ({what}), mean {mean:.3g}, per seed {shown}"
        + (f"; {extra}" if extra else ""),
        flush=True,
    )


# ---------------------------------------------------------------------------------------------
# tests/test_stress.py
# ---------------------------------------------------------------------------------------------


@measurement
def stress_mirror(seeds):
    """Direct transfer and bounce part of the mirror scene (plain blocker): seed spread, and the
    mirrored-vs-plain differences each seed gives (for comparison; not a spread)."""
    from test_stress import _bake_finite, _mirror_scene

    direct, bounce, diff_direct, diff_bounce = [], [], [], []
    for seed in seeds:
        d = _bake_finite(_mirror_scene(False, False, 1), seed=seed).transfer("floor")
        two = _bake_finite(_mirror_scene(False, False, 2), seed=seed).transfer("floor")
        mirrored_two = _bake_finite(_mirror_scene(False, True, 2), seed=seed).transfer("floor")
        worst = 0.0
        for receiver, blocker in [(True, False), (False, True), (True, True)]:
            got = _bake_finite(_mirror_scene(receiver, blocker, 1), seed=seed).transfer("floor")
            worst = max(worst, float(np.abs(got - d).max()))
        direct.append(d)
        bounce.append(two - d)
        diff_direct.append(worst)
        diff_bounce.append(float(np.abs((mirrored_two - d) - (two - d)).max()))
    s_direct = float(spread(direct).max())
    s_bounce = float(spread(bounce).max())
    report("stress.mirror_direct.spread", [x.max() for x in direct], s_direct,
           "max over points and coefficients of the seed std of the direct transfer")
    report("stress.mirror_direct.mirrored_minus_plain", diff_direct, s_direct,
           "as above; per seed: max |mirrored - plain| over the three mirrored cases")
    report("stress.mirror_bounce.spread", [b[:, 0, 0].max() for b in bounce], s_bounce,
           "max over points and coefficients of the seed std of the bounce part; per seed: "
           "max bounce DC")
    report("stress.mirror_bounce.mirrored_minus_plain", diff_bounce, s_bounce,
           "as above; per seed: max |mirrored - plain| of the bounce part")


@measurement
def stress_scale(seeds):
    """The occluded torus over a floor at 256 rays: seed spread of the transfer, and the change
    between scales 1e-4 / 1e4 and 1 that each seed gives."""
    from test_stress import _bake_finite, _scale_change, _torus_over_floor

    values, worst, mean = [], [], []
    for seed in seeds:
        reference = _bake_finite(_torus_over_floor(1.0), seed=seed)
        values.append(np.concatenate([reference.transfer(n).ravel() for n in ("floor", "torus")]))
        for scale in (1e-4, 1e4):
            w, m = _scale_change(_bake_finite(_torus_over_floor(scale), seed=seed), reference)
            worst.append(w)
            mean.append(m)
    s = spread(values)
    report("stress.scale_max_abs.spread", worst, float(s.max()),
           "max over entries of the seed std of the transfer; per seed and scale: max |change|")
    report("stress.scale_mean_abs.spread", mean, float(s.mean()),
           "mean over entries of the seed std of the transfer; per seed and scale: mean |change|")


@measurement
def stress_drift(seeds):
    """Kernel vs float64 sum of the same 2^18 rays, relative to the DC (a float32 bound in the
    tests; printed here to show its margin)."""
    from test_stress import _drift_case

    drift = []
    for seed in list(seeds)[:4]:
        kernel, reference = _drift_case(1 << 18, seed=seed)
        relative = np.abs(kernel - reference).max(axis=1) / np.abs(reference[:, 0])
        drift.append(float(relative.max()))
    report("stress.accumulation_drift.measured", drift, float(max(drift)),
           "max over seeds of max |kernel - float64| / DC (rounding, not a spread)")


# ---------------------------------------------------------------------------------------------
# tests/test_transfer.py
# ---------------------------------------------------------------------------------------------


@measurement
def transfer_enclosed(seeds):
    """Higher bands of a fully occluded patch (true value 0) at 1024 rays."""
    from test_transfer import enclosed_scene

    t = np.array([sushi_prt.bake(enclosed_scene(), seed=s).transfer("patch", 0)[:, 0, :]
                  for s in seeds])
    s = spread(t[..., 1:])
    report("transfer.enclosed.spread", np.abs(t[..., 1:]).max(axis=(1, 2)), float(s.max()),
           "max over points and bands >= 1 of the seed std; per seed: max |t|",
           f"DC per seed max {np.abs(t[..., 0]).max():.3g}")


@measurement
def transfer_cone(seeds):
    """The point under a circular opening at 4096 rays vs the closed form."""
    from test_transfer import OPENING_HALF_ANGLE, cone_transfer, opening_scene

    expected = cone_transfer(OPENING_HALF_ANGLE, 6)
    t = np.array([sushi_prt.bake(opening_scene(), seed=s).transfer("patch", 0)[4, 0, :]
                  for s in seeds])
    s = spread(t)
    bias = t.mean(axis=0) - expected
    report("transfer.cone.spread", np.abs(t - expected).max(axis=1), float(s.max()),
           "max over coefficients of the seed std; per seed: max |t - closed form|",
           f"bias max {np.abs(bias).max():.3g} (its std error {s.max() / math.sqrt(len(t)):.3g})")


@measurement
def transfer_brute(seeds):
    """Our 1024-ray estimate on the torus-on-floor scene (the brute-force comparison)."""
    from test_transfer import torus_on_floor_scene

    per = {"torus": [], "floor": []}
    for seed in seeds:
        result = sushi_prt.bake(torus_on_floor_scene(), seed=seed)
        for name in per:
            per[name].append(result.transfer(name, 0)[:, 0, :])
    s = max(float(spread(v).max()) for v in per.values())
    report("transfer.brute_floor.spread", [v.max() for v in per["torus"]], s,
           "max over both receivers' vertices and coefficients of the seed std at 1024 rays")


@measurement
def transfer_uniform(seeds):
    """The uniform baseline at 65 536 rays against the lattice at 65 536 rays, and the RMS
    errors of both estimators at 1024 rays."""
    from test_transfer import torus_occluded_projection as occluded

    truth = occluded(1 << 16, "lattice")
    far, ratio, uniform = [], [], []
    for seed in seeds:
        u = occluded(1 << 16, "uniform", seed)
        uniform.append(u)
        far.append(float(np.abs(u - truth).max()))
        ours = np.sqrt(np.mean((occluded(1024, "lattice", seed) - truth) ** 2))
        base = np.sqrt(np.mean((occluded(1024, "uniform", seed) - truth) ** 2))
        ratio.append(base / ours)
    report("transfer.uniform_far.spread", far, float(spread(uniform).max()),
           "max over entries of the seed std of the uniform estimate at 65536 rays; per seed: "
           "max |uniform - lattice|")
    report("transfer.baseline_ratio", ratio, float(np.std(ratio, ddof=1)),
           "seed std of the ratio; per seed: RMS error uniform / lattice at 1024 rays")


@measurement
def transfer_orders(seeds):
    """Order 12 vs order 10 leading coefficients on the same rays (float32 rounding)."""
    from test_transfer import torus_scene

    err = []
    for seed in list(seeds)[:3]:
        t10 = sushi_prt.bake(torus_scene("PrtReceiver0 SHOrder(10) Rays(128)"), seed=seed)
        t12 = sushi_prt.bake(torus_scene("PrtReceiver0 SHOrder(12) Rays(128)"), seed=seed)
        diff = t12.transfer("torus", 0)[..., :100] - t10.transfer("torus", 0)
        err.append(float(np.abs(diff).max()))
    report("transfer.orders_beyond.measured", err, max(err), "max |t12 - t10| (rounding)")


# ---------------------------------------------------------------------------------------------
# tests/test_bounces.py
# ---------------------------------------------------------------------------------------------


@measurement
def bounces(seeds):
    """PRT exit radiance at the tests' floor points: seed spread at 1024 rays, and the bias of
    the seed mean against Mitsuba's path tracer at 2^20 spp."""
    from test_bounces import box_scene, floor_points, sh_sky

    from sushi_prt import sh
    from sushi_prt.sh.transfer import exit_radiance
    from sushi_prt.validate.reference import path_traced_radiance

    cases = [(b, False, 0, None) for b in (1, 2, 3)] + [(2, True, 1, sh_sky())]
    worst_spread = 0.0
    for bounces_, box_is_receiver, pick_seed, image in cases:
        scene = box_scene(bounces_, box_is_receiver=box_is_receiver)
        pick, points, normals = floor_points(scene, 8, seed=pick_seed)
        prt = []
        for seed in seeds:
            t = sushi_prt.bake(box_scene(bounces_, box_is_receiver), seed=seed).transfer("floor", 0)
            if image is None:
                prt.append(t[pick][:, :, 0] * np.sqrt(4 * np.pi))
            else:
                prt.append(exit_radiance(t[pick], sh.project_latlong(image, 3)))
        prt = np.array(prt)
        s = spread(prt)
        worst_spread = max(worst_spread, float(s.max()))
        kw = {} if image is None else {"environment": image}
        ref = path_traced_radiance(scene, 0, points, normals, max_depth=bounces_ + 1,
                                   spp=1 << 20, **kw)
        bias = prt.mean(axis=0) - ref.mean
        sigma = np.hypot(s / math.sqrt(len(prt)), ref.stderr)
        label = f"bounces.B{bounces_}" + ("_sh_sky" if image is not None else "")
        report(f"{label}.spread", prt.max(axis=(1, 2)), float(s.max()),
               "max over points and channels of the seed std of the PRT radiance",
               f"bias (seed mean - path tracer at 2^20 spp) max |.| {np.abs(bias).max():.3g}, "
               f"max |bias| / its std error {np.max(np.abs(bias) / sigma):.2f}")
    print(f"bounces.bake.spread: {worst_spread:.3g} (max over the four cases)", flush=True)


# ---------------------------------------------------------------------------------------------
# tests/test_pixels.py and tests/test_report.py
# ---------------------------------------------------------------------------------------------


@measurement
def pixels(seeds):
    """Per-pixel PRT against the path-traced image: the PRT image's own seed spread (relative
    RMS over valid pixels) and, per seed, the excess sqrt(rmse² − noise²) the test bounds."""
    from test_pixels import CAMERA, scene_with

    from sushi_prt.validate.pixels import render_pixels
    from sushi_prt.validate.reference import path_traced_image

    lighting = np.zeros((3, 9))
    lighting[:, 0] = np.sqrt(4 * np.pi)
    for bounces_ in (1, 2, 3):
        scene = scene_with(bounces_)
        images, excess = [], []
        for seed in seeds:
            prt = render_pixels(scene, 0, lighting, CAMERA, seed=seed)
            ref, err = path_traced_image(scene, 0, CAMERA, max_depth=bounces_ + 1, spp=1024,
                                         seed=seed)
            v = prt.valid
            scale = np.sqrt(np.mean(ref[v] ** 2))
            rmse = np.sqrt(np.mean((prt.radiance[v] - ref[v]) ** 2)) / scale
            noise = np.sqrt(np.mean(err[v] ** 2)) / scale
            excess.append(math.sqrt(max(rmse**2 - noise**2, 0.0)))
            images.append(prt.radiance[v])
        relative = float(np.sqrt(np.mean(spread(images) ** 2)) / scale)
        report(f"pixels.B{bounces_}.spread", excess, relative,
               "relative RMS over valid pixels of the seed std of the PRT image; per seed: "
               "sqrt(rmse^2 - noise^2)")


@measurement
def report_small_scene(seeds):
    """``make_report`` on the test's small scene: per-pixel relative RMSE minus the reference
    noise, per seed (bake and path tracer seeded together)."""
    import json
    import tempfile

    from test_report import small_scene

    from sushi_prt.validate.report import make_report

    gaps = []
    for seed in seeds:
        scene, camera = small_scene()
        with tempfile.TemporaryDirectory() as out:
            make_report(scene, out, camera=camera, spp=128, seed=seed)
            saved = json.loads((Path(out) / "summary.json").read_text())
        metrics = saved["indices"]["0"]["metrics"]
        per_pixel = metrics["per_pixel"]["relative_rmse"]
        noise = metrics["reference_noise_relative_rmse"]
        gaps.append(per_pixel - noise)
    report("report.per_pixel_gap", gaps, float(np.std(gaps, ddof=1)),
           "seed std of (per-pixel relative RMSE - reference noise); per seed: the gap")


# ---------------------------------------------------------------------------------------------
# tests/test_sh_emitter.py and tests/test_volpath.py: estimates with their own standard error
# ---------------------------------------------------------------------------------------------


@measurement
def sh_emitter(seeds):
    """Path-traced plane under the sh_emitter: (mean − closed form) / stderr per seed and
    channel, to check the in-test standard error is the whole error (no floor needed)."""
    import test_sh_emitter as t

    from sushi_prt import sh
    from sushi_prt.base.backend import mitsuba

    mi = mitsuba()
    from mitsuba_plugins import sh_emitter as plugin

    k = np.array([0.5, 1.0, 2.0])
    constant = np.zeros((3, 9))
    constant[:, 0] = math.sqrt(4.0 * math.pi) * k
    coeffs = t.positive_sky(3)
    cases = [("constant", constant, [0.0, 0.0, 1.0], k)]
    for normal in ([0.0, 0.0, 1.0], [0.6, -0.48, 0.64], [-1.0, 0.0, 0.0]):
        n = np.asarray(normal)
        a_hat = sh.convolution_weights(3)[sh.degrees(3)]
        want = coeffs @ (a_hat * sh.eval_basis(n, 3)) / math.pi
        cases.append((f"sky n={normal}", coeffs, n, want))
    emitter = mi.load_dict(plugin.sh_emitter_dict(coeffs, radius=3.0))
    want = coeffs[:, 0] * math.sqrt(4.0 * math.pi)
    z = []
    for seed in seeds:
        n = 1 << 20
        rng = np.random.default_rng(seed)
        _, weight = emitter.sample_ray(
            mi.Float(0.0),
            mi.Float(rng.random(n).astype(np.float32)),
            mi.Point2f(rng.random((2, n)).astype(np.float32)),
            mi.Point2f(rng.random((2, n)).astype(np.float32)),
        )
        w = np.asarray(weight).T.astype(np.float64) / (math.pi * 9.0)
        z.append((w.mean(axis=0) - want) / (w.std(axis=0) / math.sqrt(n)))
    z = np.array(z)
    report("sh_emitter.sample_ray.z", np.abs(z).max(axis=1), float(np.std(z, ddof=1)),
           "std of z over seeds and channels; per seed: max |z|", f"mean z {z.mean():.2f}")
    for name, c, normal, want in cases:
        z, err = [], []
        for seed in seeds:
            mean, sigma = t.render_plane(mi, plugin, c, normal, seed=seed)
            z.append((mean - want) / sigma)
            err.append(np.abs(mean - want).max())
        z = np.array(z)
        report(f"sh_emitter.{name}.z", np.abs(z).max(axis=1), float(np.std(z, ddof=1)),
               "std of (mean - closed form) / stderr over seeds and channels (1 if the stderr is "
               "the whole error); per seed: max |z|",
               f"mean z {z.mean():.2f}, max |mean - closed form| {max(err):.3g}")


@measurement
def volpath(seeds):
    """The volumetric path tracer's comparisons: z = difference / combined stderr, per seed."""
    import test_volpath as t

    from sushi_prt.validate.reference import path_traced_radiance
    from sushi_prt.validate.volpath import volpath_radiance

    seeds = list(seeds)
    z, raw = [], []
    for seed in seeds:
        ref = volpath_radiance(t.furnace_scene(), 0, t.FURNACE_POINTS, t.FURNACE_NORMALS,
                               subsurface={"slab": t.WHITE}, mm_per_unit=1.0, spp=2048, seed=seed)
        z.append((ref.mean - 1.0) / np.maximum(ref.stderr, 1e-30))
        raw.append(np.abs(ref.mean - 1.0))
    raw, z = np.array(raw), np.array(z)
    report("volpath.furnace.z", np.abs(z).max(axis=(1, 2)), float(np.std(z, ddof=1)),
           "std of (mean - 1) / stderr over seeds, points, channels; per seed: max |z|",
           f"mean z {z.mean():.2f}; medium-only points (0, 1): max |mean - 1| "
           f"{raw[:, :2].max():.3g}, stderr there {ref.stderr[:2].max():.3g}")
    for label, unit, mm, given in [("mm", 1.0, 1.0, "argument"), ("m", 1e-3, 1000.0, "scene")]:
        zs, diffs = [], []
        for seed in seeds:
            scene = sushi_prt.Scene(mm_per_unit=mm if given == "scene" else 1.0)
            v, f = t.box_mesh((20.0, 2.0, 20.0), (0.0, -1.0, 0.0))
            scene.add_object("slab", mesh=(v * unit, f), shader=t.HEADER)
            scale = {"mm_per_unit": mm} if given == "argument" else {}
            ref = volpath_radiance(scene, 0, t.FURNACE_POINTS[:1] * unit, t.FURNACE_NORMALS[:1],
                                   subsurface={"slab": t.ABSORBER}, spp=16384, seed=seed, **scale)
            diff = ref.mean[0] - t.beer_lambert(t.ABSORBER, 2.0)
            zs.append(diff / ref.stderr[0])
            diffs.append(diff)
        zs, diffs = np.array(zs), np.array(diffs)
        report(f"volpath.beer_lambert_{label}.z", np.abs(zs).max(axis=1),
               float(np.std(zs, ddof=1)), "std of z over seeds and channels; per seed: max |z|",
               f"mean z {zs.mean():.2f}; seed-mean difference per channel "
               f"{np.round(diffs.mean(axis=0), 5)} ± "
               f"{np.round(spread(diffs) / math.sqrt(len(diffs)), 5)}, "
               f"stderr {np.round(ref.stderr[0], 5)}")
    for kind in ("constant", "latlong", "sh"):
        from sushi_prt import sh
        from sushi_prt.validate.reference import SHSky

        environment = {
            "constant": 1.0,
            "latlong": t.latlong_sky(),
            "sh": SHSky(sh.dering(sh.directional_light([0.3, 0.8, 0.5], [1.0, 0.8, 0.6], 3))[0]),
        }[kind]
        points = np.array([[1.1, 0.0, 0.3], [-0.7, 0.0, -1.2], [0.1, 1.0, 0.2], [0.5, 0.3, 0.1]])
        normals = np.array([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
        zs, diffs = [], []
        for seed in seeds:
            args = dict(environment=environment, max_depth=3, spp=4096)
            ours = volpath_radiance(t.diffuse_scene(), 0, points, normals, subsurface={},
                                    seed=2 * seed, **args)
            theirs = path_traced_radiance(t.diffuse_scene(), 0, points, normals,
                                          seed=2 * seed + 1, **args)
            zs.append((ours.mean - theirs.mean) / np.hypot(ours.stderr, theirs.stderr))
            diffs.append(ours.mean - theirs.mean)
        zs, diffs = np.array(zs), np.array(diffs)
        bias = diffs.mean(axis=0)
        bias_err = spread(diffs) / math.sqrt(len(diffs))
        report(f"volpath.diffuse_{kind}.z", np.abs(zs).max(axis=(1, 2)),
               float(np.std(zs, ddof=1)), "std of z over seeds, points, channels; per seed: "
               "max |z|", f"mean z {zs.mean():.2f}; seed-mean volpath - path: max |.| "
               f"{np.abs(bias).max():.3g} (its std error {bias_err.max():.3g}), mean "
               f"{bias.mean():.3g}; combined stderr "
               f"{np.hypot(ours.stderr, theirs.stderr).max():.3g}")


# ---------------------------------------------------------------------------------------------
# Claims with a threshold (not tolerances): how far inside it each seed lands
# ---------------------------------------------------------------------------------------------


@measurement
def claims(seeds):
    """Ray-traced claims: the bowl's bounce / direct DC (test_subsurface), the shadowed texel's
    centre / corner DC (test_texel_pipeline), the floor's total DC per bounce count at 256 rays
    (test_bounces)."""
    from test_bounces import box_scene
    from test_subsurface import bowl_scene
    from test_texel_pipeline import shadowed_texel_scene

    from sushi_prt.baking.passes import simulate
    from sushi_prt.baking.plan import plan_simulation
    from sushi_prt.runtime.export import texel_samples_of
    from sushi_prt.surface import texel

    ratios, shadow, steps = [], [], []
    for seed in seeds:
        direct, bounce = simulate(plan_simulation(bowl_scene(), 0, seed=seed))[0]["bowl"]
        ratios.append(bounce[:, :, 0].mean(axis=0) / direct[:, :, 0].mean(axis=0))
        ts = sushi_prt.bake(shadowed_texel_scene(), seed=seed).sets[("plane", 0)]
        dc = texel.samples_to_image(ts.transfer[:, 0, :1], texel_samples_of(ts))[..., 0]
        shadow.append(dc[16, 16] / dc[1, 1])
        totals = [float(sushi_prt.bake(box_scene(b, rays=256), seed=seed).transfer("floor", 0)
                        [:, :, 0].sum()) for b in (1, 2, 3)]
        steps.append(min(totals[1] - totals[0], totals[2] - totals[1]) / totals[0])
    ratios = np.array(ratios)
    report("claims.bowl_bounce_over_direct", ratios.min(axis=1), float(spread(ratios).max()),
           "seed std, max over channels; per seed: min over channels (test: within (0.01, 1))",
           f"max {ratios.max():.3g}")
    report("claims.texel_shadow_ratio", shadow, float(np.std(shadow, ddof=1)),
           "seed std; per seed: centre / corner DC (test: < 0.6)")
    report("claims.bounce_totals_step", steps, float(np.std(steps, ddof=1)),
           "seed std; per seed: smallest added total DC per bounce / Bounces(1) total (test: > 0)")


# ---------------------------------------------------------------------------------------------
# float32 bounds: the measured rounding each one bounds (deterministic on one machine)
# ---------------------------------------------------------------------------------------------


@measurement
def float32(seeds):
    """SH basis in float32 (numpy and the kernel's Dr.Jit) at the special directions: the
    measured error next to the bound the tests use."""
    import tolerances as tol
    from test_stress import _drjit_basis_error, _special_directions

    from sushi_prt.sh import SH_MAX_ORDER, eval_basis

    d32 = _special_directions().astype(np.float32)
    exact = eval_basis(d32.astype(np.float64), SH_MAX_ORDER)
    err = float(np.abs(eval_basis(d32, SH_MAX_ORDER) - exact).max())
    print(f"float32.sh_basis_order30 numpy: measured {err:.3g}, bound "
          f"{tol.STRESS['sh_float32_order30']:.3g}", flush=True)
    for order in (10, 20, SH_MAX_ORDER):
        err, _ = _drjit_basis_error(_special_directions(), order)
        print(f"float32.sh_basis drjit order {order}: measured {err:.3g}, bound "
              f"{tol.sh_float32_bound(order):.3g}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("names", nargs="*", help="measurements to run (default: all)")
    parser.add_argument("--seeds", type=int, default=8, help="seeds 0 .. N-1 (default 8)")
    parser.add_argument("--list", action="store_true", help="list the measurements and exit")
    args = parser.parse_args()
    if args.list:
        for name, func in MEASUREMENTS.items():
            print(f"{name}: {(func.__doc__ or '').strip().splitlines()[0]}")
        return
    unknown = [n for n in args.names if n not in MEASUREMENTS]
    if unknown:
        parser.error(f"unknown measurement(s) {unknown}; see --list")
    seeds = range(args.seeds)
    for name in args.names or MEASUREMENTS:
        began = time.perf_counter()
        MEASUREMENTS[name](seeds)
        print(f"  ({name}: {time.perf_counter() - began:.1f} s, seeds {list(seeds)})", flush=True)


if __name__ == "__main__":
    main()
