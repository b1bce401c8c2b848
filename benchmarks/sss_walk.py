"""Random-walk subsurface transfer against the dipole on the 12 mm skin1 ball (issue 13 §2).

Run::

    .venv/bin/python benchmarks/sss_walk.py [--subdivisions 5] [--spp 256] [--walks 16 64 256]
        [--dipole-rays 64 256] [--resolution 64 48] [--lights sun sky] [--repeats 1]

The scene is the fit set-up of the README (``tests/test_fit_scene.py``): a skin1 ball of 12 mm
(an icosphere, subdivision 5: 10 242 vertices, radius 0.6 units at 10 mm per unit),
``SHOrder(3) Spectral(1) Bounces(1)``, alone or (``--ground``) on a ground blocker of albedo 0.3
with ``Bounces(2)``, seen by the fit scene's camera, lit
either by the fit scene's sun (SH order 3, deringed for both sides as the report does) or by a
constant sky (a hemisphere light with equal top and bottom). For each lighting:

- the ``volpath`` reference, twice with independent seeds (:mod:`sushi_prt.validate.volpath`,
  ``--spp`` samples per pixel each), and the noise of their mean;
- bakes with ``SSSModel(walk)`` at each ``--walks`` (walks per vertex per channel) and with the
  dipole (``SSSModel(dipole)``) at each ``--dipole-rays``, each timed (median of ``--repeats``,
  after a warm-up bake of a coarse ball per model so that no timing includes kernel compiles);
- the baked image (per-vertex, interpolated at the pixels' hits, with the outgoing Fresnel
  factor and the boundary's mirror term, as ``sushi-prt report`` makes it), and its relative RMSE
  over the ball's pixels against the reference mean, with the reference's own noise removed in
  quadrature: e = √(max(rmse² − noise², 0)) (the report's measure, on the ball's pixels).

Goal (issue 13 §2): e <= 5 % under the sun and under the sky for the walk. ``--statue WALKS``
instead measures the default scene's statue at its small-scale coefficients (PRT 4's), alone
under a constant sky: walk and dipole bakes and a per-point walk against ``volpath`` at 64
vertices seen along their normals (``sss_walk_statue.json``). Prints a table, writes
``benchmarks/results/sss_walk.json`` and ``sss_walk.png`` (bake time against error, per
lighting; the dipole's points beside the walk's curve). Times are shared-machine wall-clock
times: compare the ratios of one run (the load average is recorded).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import sushi_prt
from sushi_prt.base.atomic import atomic_write
from sushi_prt.config.scene import Camera

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
sys.path.insert(0, str(ROOT / "tests"))

LIGHTS = {
    "sun": {"type": "directional", "direction": [0.6, 1.0, 0.3], "colour": [1.0, 1.0, 1.0]},
    "sky": {
        "type": "hemisphere",
        "direction": [0.0, 1.0, 0.0],
        "top": [1.0, 1.0, 1.0],
        "bottom": [1.0, 1.0, 1.0],
    },
}


def ball_scene(
    model: str, rays: int, light: str, subdivisions: int, resolution, ground: bool = False
) -> sushi_prt.Scene:
    """The 12 mm skin1 ball on a ground blocker (module docstring); ``ground`` False: alone."""
    from conftest import grid_plane, icosphere

    scene = sushi_prt.Scene("ball", mm_per_unit=10.0)
    header = (
        f"PrtReceiver0 SHOrder(3) Rays({rays}) Spectral(1) Bounces({2 if ground else 1}) SSS(1) "
        f"SSSMaterial(skin1) SSSModel({model})"
    )
    scene.add_object("ball", mesh=icosphere(subdivisions, 0.6, (0.0, 0.6, 0.0)), shader=header)
    if ground:
        scene.add_object("ground", mesh=grid_plane(6.0, 16), shader="PrtBlocker0 DiffuseCoef(0.3)")
    scene.add_light_group(light, [0], [LIGHTS[light]])
    scene.camera = Camera(
        origin=(0.0, 1.5, 4.0), target=(0.0, 0.4, 0.0), fov=35.0, resolution=tuple(resolution)
    )
    return scene


def reference(scene: sushi_prt.Scene, spp: int, seed: int = 0):
    """The report's references of PRT index 0: two volpath images, the SH sky, the ball mask."""
    from sushi_prt.runtime.relight import light_group_signals
    from sushi_prt.sss.subsurface import media
    from sushi_prt.validate.pixels import primary_hits
    from sushi_prt.validate.reference import traceable_sky
    from sushi_prt.validate.volpath import volpath_image

    sky, _, _ = traceable_sky(light_group_signals(scene.light_groups[0], 3))
    common = {
        "environment": sky,
        "spp": spp,
        "subsurface": media(scene, 0),
        "mm_per_unit": scene.mm_per_unit,
    }
    started = time.perf_counter()
    images = []
    for k, s in enumerate((seed, seed + 7919)):
        progress = _eta(f"volpath {k + 1}/2")
        images.append(volpath_image(scene, 0, scene.camera, seed=s, progress=progress, **common)[0])
    hits = primary_hits(scene, 0, scene.camera)
    mask = (hits.member == 0).reshape(images[0].shape[:2])
    return sky, images, hits, mask, time.perf_counter() - started


def baked_image(scene, result, sky, hits) -> np.ndarray:
    """The baked image as the report makes it (Fresnel factor and mirror term on the ball)."""
    from sushi_prt.validate.report import _baked_image

    return _baked_image(scene, result, 0, sky.coeffs, scene.camera, hits)[0]


def ball_error(image, ref_a, ref_b, mask) -> dict:
    """Relative RMSE over the ball's pixels against the mean of the references, the noise of
    that mean (half the relative RMSE of their difference), and the error with the noise
    removed in quadrature."""
    from sushi_prt.validate.report import image_metrics

    mean = 0.5 * (ref_a + ref_b)
    rmse = image_metrics(image, mean, mask)["relative_rmse"]
    noise = image_metrics(ref_a, ref_b, mask)["relative_rmse"] / 2.0
    return {
        "relative_rmse": rmse,
        "reference_noise": noise,
        "error": float(np.sqrt(max(rmse**2 - noise**2, 0.0))),
        "mean_ratio": float(image[mask].mean() / mean[mask].mean()),
    }


def timed_bake(scene, repeats: int):
    times, result = [], None
    for _ in range(repeats):
        started = time.perf_counter()
        result = sushi_prt.bake(scene)
        times.append(time.perf_counter() - started)
    return result, statistics.median(times)


def _eta(stage: str):
    started = time.perf_counter()
    reported = [0.0]

    def progress(done: int, total: int) -> None:
        now = time.perf_counter()
        if done < total and now - reported[0] < 5.0:
            return
        reported[0] = now
        rate = done / max(now - started, 1e-9)
        eta = (total - done) / rate if rate > 0 else float("nan")
        print(f"    {stage}: {done}/{total}, ETA {eta:.0f} s", flush=True)

    return progress


def plot(rows: list[dict], path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    lights = sorted({r["light"] for r in rows})
    figure = Figure(figsize=(5 * len(lights), 4))
    FigureCanvasAgg(figure)
    for k, light in enumerate(lights):
        axes = figure.add_subplot(1, len(lights), k + 1)
        for model, marker in (("walk", "o-"), ("dipole", "s")):
            mine = sorted(
                (r for r in rows if r["light"] == light and r["model"] == model),
                key=lambda r: r["bake_s"],
            )
            if mine:
                axes.plot(
                    [r["bake_s"] for r in mine],
                    [100 * r["error"] for r in mine],
                    marker,
                    label=f"{model} ({', '.join(str(r['rays']) for r in mine)} rays)",
                )
        axes.axhline(5.0, color="grey", linestyle=":", label="goal 5 %")
        axes.set_xscale("log")
        axes.set_yscale("log")
        axes.set_xlabel("bake time (s, median)")
        axes.set_ylabel("relative RMSE vs volpath, noise removed (%)")
        axes.set_title(f"12 mm skin1 ball, {light}")
        axes.legend(fontsize=8)
    figure.tight_layout()
    atomic_write(path, lambda tmp: figure.savefig(tmp, dpi=100, format="png"))


def statue(walks: int, spp: int, points: int) -> dict:
    """The default scene's statue alone at its small-scale coefficients (PRT 4's: marble x
    0.12, i.e. the statue at 12 % of its size) under a constant sky: the walk bake and the dipole
    bake (``Bounces(3)``: the statue's light falls back on its concave parts, which volpath
    includes) and a per-point walk along the normal (direct light only) against volpath at
    ``points`` vertices seen along their normals (vertices volpath cannot see along the normal
    are left out)."""
    from sushi_prt.base.materials import fresnel_transmittance
    from sushi_prt.config.scene import world_shape
    from sushi_prt.sss.subsurface import media
    from sushi_prt.sss.walk import walk_transfer
    from sushi_prt.surface.samples import world_normals
    from sushi_prt.validate.volpath import volpath_radiance

    hall = sushi_prt.Scene.load(ROOT / "scenes" / "default" / "hall.toml")
    header = hall.objects["statue"].shader.receiver(4)
    coefficients = (
        f"SHOrder(1) Rays({{rays}}) Spectral(1) Bounces(3) SSS(1) Refraction({header.refraction}) "
        f"ScatteringCoef{tuple(header.scattering_coef)} "
        f"AbsorptionCoef{tuple(header.absorption_coef)} SSSModel({{model}})"
    )
    obj = hall.objects["statue"]
    shape = world_shape(obj)
    normals = world_normals(obj)

    def scene_of(model: str) -> sushi_prt.Scene:
        scene = sushi_prt.Scene("statue", mm_per_unit=hall.mm_per_unit)
        mesh = (shape.vertices, shape.faces)
        shader = "PrtReceiver0 " + coefficients.format(rays=walks, model=model)
        scene.add_object("statue", mesh=mesh, shader=shader)
        return scene

    out: dict = {"walks": walks, "spp": spp, "vertices": len(shape.vertices)}
    material = media(scene_of("walk"), 0)["statue"]
    pick = np.random.default_rng(0).choice(len(shape.vertices), points, replace=False)
    ref = volpath_radiance(
        scene_of("walk"),
        0,
        shape.vertices[pick],
        normals[pick],
        subsurface={"statue": material},
        spp=spp,
        off_surface="nan",
        environment=1.0,
    )
    seen = np.all(np.isfinite(ref.mean), axis=1)
    exit_ = float(fresnel_transmittance(1.0, material.eta))
    mirror = 1.0 - exit_  # the mirror image of the constant sky (or of the statue, ~as bright)
    per_point = walk_transfer(
        [shape],
        0,
        shape.vertices[pick][seen],
        normals[pick][seen],
        material=material,
        mm_per_unit=hall.mm_per_unit,
        sh_order=1,
        walks=1024,
        directions=-normals[pick][seen],
        max_events=1 << 20,
    )
    # direct light only: the statue's light that falls back on itself (its concave parts) is in
    # volpath and in the bakes' bounces (Bounces(3)), not here
    radiance = {
        "walk per point, normal view, no interreflection": per_point.transfer[:, :, 0]
        * np.sqrt(4 * np.pi)
    }
    out["per_point_events_per_walk"] = per_point.statistics.events_per_walk
    for model in ("walk", "dipole"):
        started = time.perf_counter()
        result = sushi_prt.bake(scene_of(model))
        out[f"{model}_bake_s"] = time.perf_counter() - started
        transfer = result.sets[("statue", 0)].transfer[pick][seen]
        radiance[f"{model} bake"] = transfer[:, :, 0] * np.sqrt(4 * np.pi)
    truth, noise = ref.mean[seen], ref.stderr[seen]
    scale = float(np.sqrt(np.mean(truth**2)))
    for name, value in radiance.items():
        shaded = exit_ * value + mirror
        rmse = float(np.sqrt(np.mean((shaded - truth) ** 2)))
        floor = float(np.sqrt(np.mean(noise**2)))
        out[name] = {
            "relative_rmse": rmse / scale,
            "noise_removed": float(np.sqrt(max(rmse**2 - floor**2, 0.0))) / scale,
            "mean_ratio": float(shaded.mean() / truth.mean()),
        }
        print(f"  statue {name}: {out[name]}", flush=True)
    out["points"] = int(seen.sum())
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--subdivisions", type=int, default=5)
    parser.add_argument("--spp", type=int, default=256)
    parser.add_argument("--walks", type=int, nargs="+", default=[16, 64, 256])
    parser.add_argument("--dipole-rays", type=int, nargs="+", default=[64, 256])
    parser.add_argument("--resolution", type=int, nargs=2, default=[64, 48])
    parser.add_argument("--lights", nargs="+", default=["sun", "sky"], choices=sorted(LIGHTS))
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument(
        "--ground", action="store_true", help="the fit set-up's ground blocker (ρ 0.3, Bounces(2))"
    )
    parser.add_argument("--out", default=str(RESULTS / "sss_walk.json"))
    parser.add_argument(
        "--statue",
        type=int,
        metavar="WALKS",
        help="instead: the default statue at its small-scale coefficients, WALKS walks",
    )
    args = parser.parse_args()
    if args.statue:
        summary = statue(args.statue, args.spp, 64)
        summary["load_average"] = os.getloadavg()
        out = RESULTS / "sss_walk_statue.json"
        text = json.dumps(summary, indent=2)
        atomic_write(out, lambda tmp: Path(tmp).write_text(text))
        print(json.dumps(summary, indent=2))
        return

    rows, references = [], {}
    load = os.getloadavg()
    for model in ("walk", "dipole"):  # compile the kernels once, so no timed bake pays for it
        sushi_prt.bake(ball_scene(model, 16, args.lights[0], 2, args.resolution, args.ground))
    for light in args.lights:
        base = ball_scene("walk", 16, light, args.subdivisions, args.resolution, args.ground)
        vertices = len(base.objects["ball"].mesh.vertices)
        print(f"{light}: volpath reference, 2 x {args.spp} spp, {vertices} vertices", flush=True)
        sky, (ref_a, ref_b), hits, mask, seconds = reference(base, args.spp)
        references[light] = {"seconds": seconds, "ball_pixels": int(mask.sum())}
        runs = [("walk", w) for w in args.walks] + [("dipole", r) for r in args.dipole_rays]
        for model, rays in runs:
            scene = ball_scene(model, rays, light, args.subdivisions, args.resolution, args.ground)
            result, seconds = timed_bake(scene, args.repeats)
            errors = ball_error(baked_image(scene, result, sky, hits), ref_a, ref_b, mask)
            passes = 2 if args.ground else 1
            walks_total = vertices * 3 * rays * passes if model == "walk" else None
            rows.append(
                {
                    "light": light,
                    "model": model,
                    "rays": rays,
                    "vertices": vertices,
                    "bake_s": seconds,
                    "us_per_sample": 1e6 * seconds / vertices,
                    "us_per_walk": None if walks_total is None else 1e6 * seconds / walks_total,
                    **errors,
                }
            )
            r = rows[-1]
            per_walk = "" if r["us_per_walk"] is None else f", {r['us_per_walk']:.2f} µs/walk"
            print(
                f"  {model:>6} Rays({rays:>4}): {seconds:7.1f} s "
                f"({r['us_per_sample']:.0f} µs/sample{per_walk}), relative RMSE "
                f"{100 * r['relative_rmse']:.2f} %, noise "
                f"{100 * r['reference_noise']:.2f} %, error {100 * r['error']:.2f} %, "
                f"mean ratio {r['mean_ratio']:.3f}",
                flush=True,
            )
    print(f"\nload average at the start: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    print(f"{'light':<5} {'model':>6} {'rays':>5} {'bake s':>8} {'µs/sample':>10} {'error %':>8}")
    for r in rows:
        print(
            f"{r['light']:<5} {r['model']:>6} {r['rays']:>5} {r['bake_s']:>8.1f} "
            f"{r['us_per_sample']:>10.0f} {100 * r['error']:>8.2f}"
        )
    summary = {
        "load_average": load,
        "spp": args.spp,
        "resolution": args.resolution,
        "subdivisions": args.subdivisions,
        "ground": args.ground,
        "references": references,
        "rows": rows,
        "goal": "walk error <= 5 % under sun and sky",
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(summary, indent=2)
    atomic_write(out, lambda tmp: Path(tmp).write_text(text))
    plot(rows, out.with_suffix(".png"))
    print(f"JSON and plot: {out}, {out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
