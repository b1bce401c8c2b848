"""Run time against error: sushi-prt's estimator vs plain Monte Carlo, the path tracer, relighting.

Run::

    .venv/bin/python benchmarks/time_vs_error.py [--repeats 3] [--only adaptive]

Two scenes: the default scene's statue and pedestal (PRT material 2), and a strongly occluded
one (the statue inside an open-topped box). For each, Rays is swept from 64 to 4096 for

- ``sushi-prt``: the bake's estimator (rank-1 lattice, cosine-weighted, control variate);
- ``uniform MC``: the plain baseline measured in the same run (independent uniform hemisphere
  directions, no control variate — what common PRT bakers do),

- ``adaptive`` (on a third scene as well: a floor under a small ball, where per-vertex errors
  differ more): ``AdaptiveRays(1)`` (:meth:`PrtTransferIntegrator.adaptive_projection`: a
  64-ray Owen-scrambled Sobol pilot, then lattice rays per vertex ∝ its estimated standard
  deviation) with the cap Rays swept from 256 to 8192,

timing the transfer kernel (median of ``--repeats``; for adaptive sampling everything: pilot,
rule and lattice pass) and measuring the RMS error of the transfer against a converged
estimate (2^15 lattice rays per vertex). For adaptive sampling it reports the speed-up at equal
RMS error (the fixed curve's time at the adaptive run's error, log-log interpolated, over the
adaptive run's time; > 1 is a gain, goal >= 2), and the ceiling of any per-vertex ray
allocation: G = mean(e²)/mean(e)² of the fixed 1024-ray run's per-vertex errors e (the time
an allocation n_p ∝ e_p saves at equal RMS error when errors fall as n^-½). With
``--only adaptive`` only the sushi-prt and adaptive curves run (written to
``time_vs_error_adaptive.json`` / ``.png``). At 1024 rays it also sweeps the
SH order (3, 6, 10) on the default statue. From the two curves it reports the
baseline's error at the time sushi-prt takes with 1024 rays (log-log interpolation) and the
ratio (target >= 4). It also measures, on the default statue, how long Mitsuba's path tracer
needs for the per-vertex radiance under a constant sky to reach the error of a 1024-ray bake
(vs the bake time), and the relighting rate of the whole default scene once baked.

Writes ``benchmarks/results/time_vs_error.json`` and ``time_vs_error.png`` (Pareto curves) and
prints a table. Machines are shared: compare ratios measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np

import sushi_prt
from sushi_prt.baking.plan import plan_simulation
from sushi_prt.baking.runner import make_integrator
from sushi_prt.base.mesh import load_mesh
from sushi_prt.base.mitsuba_scene import mitsuba_scene
from sushi_prt.runtime.relight import light_group_signals
from sushi_prt.sh.transfer import exit_radiance, shadowed_transfer
from sushi_prt.validate.reference import path_traced_radiance

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
RAYS = [64, 128, 256, 512, 1024, 2048, 4096]
ADAPTIVE_CAPS = [256, 512, 1024, 2048, 4096, 8192]
CONVERGED = 1 << 15


def default_statue():
    scene = sushi_prt.Scene.load(ROOT / "scenes" / "default" / "hall.toml")
    return scene, 2, "statue"


def boxed_statue():
    import trimesh

    scene = sushi_prt.Scene("boxed")
    statue = load_mesh(ROOT / "scenes" / "default" / "meshes" / "statue.ply")
    scene.add_object("statue", mesh=statue, shader="PrtReceiver0 SHOrder(6) Rays(1024)")
    box = trimesh.creation.box((3.0, 3.0, 3.0))
    keep = box.face_normals[:, 1] < 0.5  # no top: light enters from above only
    scene.add_object(
        "box", mesh=(box.vertices + [0, 1.4, 0], box.faces[keep]), shader="PrtBlocker0"
    )
    return scene, 0, "statue"


def floor_and_ball():
    """An 8 m floor (3 721 vertices) under a ball of radius 0.3 m: most vertices see the ball
    small, so per-vertex errors differ more than on the statues (adaptive curve only)."""
    import trimesh

    n = 60
    xs = np.linspace(-4.0, 4.0, n + 1)
    x, z = np.meshgrid(xs, xs, indexing="ij")
    vertices = np.stack([x.ravel(), np.zeros(x.size), z.ravel()], axis=1)
    idx = np.arange(len(vertices)).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:]
    d = d.ravel()
    faces = np.concatenate([np.stack([a, d, c], 1), np.stack([a, c, b], 1)])
    scene = sushi_prt.Scene("floor_and_ball")
    scene.add_object("floor", mesh=(vertices, faces), shader="PrtReceiver0 SHOrder(3) Rays(1024)")
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    scene.add_object("ball", mesh=(ball.vertices + [0, 0.5, 0], ball.faces), shader="PrtBlocker0")
    return scene, 0, "floor"


def kernel_curve(scene, index, name, sampling, repeats, order=None, rays_list=RAYS, truth=None):
    """Rows ``{rays, seconds, cpu_seconds, rms_error}`` of ``sampling`` (``lattice``,
    ``uniform`` or ``adaptive``), the converged transfer ``(P, n²)`` (computed unless given)
    and the unit: :func:`kernel_curves` with one curve."""
    (rows,), truth, unit = kernel_curves(
        scene, index, name, [(sampling, rays_list)], repeats, order, truth
    )
    return rows, truth, unit


def kernel_curves(scene, index, name, specs, repeats, order=None, truth=None):
    """One curve of rows per ``(sampling, rays_list)`` of ``specs``, measured interleaved (each
    repeat runs every curve's i-th point before the (i+1)-th), so that a change of the shared
    machine's load falls on all curves alike. ``adaptive`` rows take ``rays`` as the cap and
    add ``mean_rays`` (the pilot included); the lattice's 1024-ray row adds
    ``allocation_ceiling`` (module docstring)."""
    plan = plan_simulation(scene, index)
    member = next(m for m in plan.receivers if m.obj.name == name)
    samples = member.sets["vertex"]
    (unit,) = samples.units
    mscene = mitsuba_scene(plan.shapes)
    order = order or member.material.sh_order
    args = (mscene, unit.positions, unit.normals, unit.point_ids, unit.offsets, unit.stream)

    def transfer(rays, how):
        integrator = make_integrator(order, rays, 0, "lattice" if how == "adaptive" else how)
        start, cpu = time.perf_counter(), time.process_time()
        if how == "adaptive":
            occluded = integrator.adaptive_projection(*args).occluded
        else:
            occluded = integrator.occluded_projection(*args)
        seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
        mean_rays = integrator.rays_traced / len(unit.positions)
        return seconds, shadowed_transfer(unit.normals, occluded, order), mean_rays, cpu

    if truth is None:
        _, truth, _, _ = transfer(CONVERGED, "lattice")
    runs = {(k, rays): [] for k, (_, rays_list) in enumerate(specs) for rays in rays_list}
    for sampling, rays_list in specs:
        for rays in rays_list:
            transfer(rays, sampling)  # compile
    for _ in range(repeats):
        for i in range(max(len(rays_list) for _, rays_list in specs)):
            for k, (sampling, rays_list) in enumerate(specs):
                if i < len(rays_list):
                    runs[(k, rays_list[i])].append(transfer(rays_list[i], sampling))
    curves = []
    for k, (sampling, rays_list) in enumerate(specs):
        rows = []
        for rays in rays_list:
            results = runs[(k, rays)]
            errors = [float(np.sqrt(np.mean((r[1] - truth) ** 2))) for r in results]
            row = {
                "rays": rays,
                "seconds": statistics.median(r[0] for r in results),
                "cpu_seconds": statistics.median(r[3] for r in results),
                "rms_error": statistics.median(errors),
            }
            if sampling == "adaptive":
                row["mean_rays"] = results[-1][2]
            if rays == 1024 and sampling == "lattice":
                e = np.sqrt(np.mean((results[-1][1] - truth) ** 2, axis=1))  # per vertex
                row["allocation_ceiling"] = float(np.mean(e**2) / np.mean(e) ** 2)
            rows.append(row)
        curves.append(rows)
    return curves, truth, unit


def time_at_error(curve, error, key="seconds"):
    """Log-log interpolation of a (``key``, rms_error) curve's ``key`` at ``error`` (``None``
    outside the curve)."""
    e = np.log([r["rms_error"] for r in curve])[::-1]
    t = np.log([r[key] for r in curve])[::-1]
    if not e[0] <= np.log(error) <= e[-1]:
        return None
    return float(np.exp(np.interp(np.log(error), e, t)))


def adaptive_entry(fixed, adaptive):
    """The adaptive curve with each row's speed-up at equal RMS error over ``fixed``: in
    kernel time, and in rays (load-independent; the pilot's rays included)."""
    for row in adaptive:
        seconds = time_at_error(fixed, row["rms_error"])
        rays = time_at_error(fixed, row["rms_error"], "rays")
        row["fixed_seconds_at_equal_error"] = seconds
        row["speedup_at_equal_error"] = None if seconds is None else seconds / row["seconds"]
        row["fixed_rays_at_equal_error"] = rays
        row["ray_saving_at_equal_error"] = None if rays is None else rays / row["mean_rays"]
        cpu = time_at_error(fixed, row["rms_error"], "cpu_seconds")
        row["cpu_speedup_at_equal_error"] = None if cpu is None else cpu / row["cpu_seconds"]

    def median(name):
        values = [r[name] for r in adaptive if r[name] is not None]
        return statistics.median(values) if values else None

    return {
        "curve": adaptive,
        "median_speedup_at_equal_error": median("speedup_at_equal_error"),
        "median_ray_saving_at_equal_error": median("ray_saving_at_equal_error"),
        "median_cpu_speedup_at_equal_error": median("cpu_speedup_at_equal_error"),
        "allocation_ceiling_at_1024": next(
            r["allocation_ceiling"] for r in fixed if "allocation_ceiling" in r
        ),
    }


def error_at_time(curve, seconds):
    """Log-log interpolation of a (seconds, rms_error) curve at ``seconds``."""
    t = np.log([r["seconds"] for r in curve])
    e = np.log([r["rms_error"] for r in curve])
    return float(np.exp(np.interp(np.log(seconds), t, e)))


def path_tracer_time_to_error(scene, index, unit, truth, target_error, repeats):
    """Seconds the path tracer needs, per vertex set, to reach ``target_error`` (radiance RMS)."""
    pick = np.linspace(0, len(unit.positions) - 1, 256).astype(int)
    radiance_truth = truth[pick, 0] * np.sqrt(4 * np.pi)  # L ≡ 1; ρ = 1 in the transfer kernel
    rows = []
    for spp in (16, 64, 256):
        times, errors = [], []
        for r in range(repeats):
            start = time.perf_counter()
            ref = path_traced_radiance(
                white(scene, index),
                index,
                unit.positions[pick],
                unit.normals[pick],
                max_depth=2,
                spp=spp,
                seed=r,
                off_surface="nan",
            )
            times.append((time.perf_counter() - start) * len(unit.positions) / len(pick))
            errors.append(float(np.sqrt(np.nanmean((ref.mean[:, 0] - radiance_truth) ** 2))))
        rows.append(
            {
                "spp": spp,
                "seconds": statistics.median(times),
                "rms_error": statistics.median(errors),
            }
        )
    # error ∝ spp^-1/2: time to reach the target from the last point
    last = rows[-1]
    needed = last["seconds"] * (last["rms_error"] / target_error) ** 2
    return rows, needed


def white(scene, index):
    """The same geometry with white diffuse members (the transfer kernel's ρ = 1)."""
    out = sushi_prt.Scene(scene.name)
    receivers, blockers = scene.members(index)
    for obj in receivers + blockers:
        kind = "Receiver" if obj in receivers else "Blocker"
        out.add_object(
            obj.name,
            mesh=obj.mesh,
            shader=f"Prt{kind}{index} DiffuseCoef(1)",
            transform=obj.world_from_object,
        )
    return out


def relight_rate(repeats):
    scene = sushi_prt.Scene.load(ROOT / "scenes" / "default" / "hall.toml")
    result = sushi_prt.bake(scene)
    signal = {o: light_group_signals(scene.light_groups[0], o) for o in (4, 6)}
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        for ts in result.sets.values():
            order = int(round(np.sqrt(ts.transfer.shape[-1])))
            exit_radiance(ts.transfer, signal[order])
        times.append(time.perf_counter() - start)
    points = sum(len(ts.transfer) for ts in result.sets.values())
    return {
        "points": points,
        "seconds": statistics.median(times),
        "lightings_per_second": 1.0 / statistics.median(times),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--only", choices=["adaptive"], help="only the sushi-prt and adaptive curves"
    )
    args = parser.parse_args()
    only_adaptive = args.only == "adaptive"
    report = {"benchmark": "time_vs_error", "scenes": {}, "load_average": os.getloadavg()}
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 3, figsize=(15, 4))
    scenes = [
        ("default statue", default_statue),
        ("boxed statue", boxed_statue),
        ("floor and ball", floor_and_ball),
    ]
    for ax, (label, build) in zip(axes, scenes, strict=True):
        scene, index, name = build()
        log(f"{label}: converged transfer, the fixed-count and adaptive curves (interleaved)")
        (ours, adaptive), truth, unit = kernel_curves(
            scene, index, name, [("lattice", RAYS), ("adaptive", ADAPTIVE_CAPS)], args.repeats
        )
        entry = {"sushi_prt": ours, "adaptive": adaptive_entry(ours, adaptive)}
        curves = [(ours, "sushi-prt (fixed Rays)"), (adaptive, "adaptive (Rays = cap)")]
        if not only_adaptive and label != "floor and ball":
            log(f"{label}: the uniform baseline")
            base, _, _ = kernel_curve(scene, index, name, "uniform", args.repeats, truth=truth)
            at = next(r for r in ours if r["rays"] == 1024)
            base_error = error_at_time(base, at["seconds"])
            entry.update(
                {
                    "uniform_mc": base,
                    "at_1024_rays": at,
                    "baseline_error_at_equal_time": base_error,
                    "error_ratio_at_equal_time": base_error / at["rms_error"],
                }
            )
            curves.append((base, "uniform MC"))
            if label == "default statue":
                log(f"{label}: the path tracer")
                rows, needed = path_tracer_time_to_error(
                    scene, index, unit, truth, at["rms_error"] * np.sqrt(4 * np.pi), args.repeats
                )
                entry["path_tracer"] = rows
                entry["path_tracer_seconds_to_bake_error"] = needed
                entry["path_tracer_over_bake"] = needed / at["seconds"]
        report["scenes"][label] = entry
        for curve, tag in curves:
            ax.loglog(
                [r["seconds"] for r in curve], [r["rms_error"] for r in curve], "o-", label=tag
            )
        ax.set_title(f"{label} ({len(unit.positions)} vertices)")
        ax.set_xlabel("kernel seconds")
        ax.set_ylabel("RMS transfer error")
        ax.legend()
    figure.tight_layout()
    RESULTS.mkdir(exist_ok=True)
    stem = "time_vs_error_adaptive" if only_adaptive else "time_vs_error"
    if not only_adaptive:
        orders = {}
        scene, index, name = default_statue()
        for order in (3, 6, 10):
            log(f"SH order {order}")
            ours, _, _ = kernel_curve(scene, index, name, "lattice", args.repeats, order, [1024])
            base, _, _ = kernel_curve(scene, index, name, "uniform", args.repeats, order, [1024])
            orders[order] = {"sushi_prt": ours[0], "uniform_mc": base[0]}
        report["sh_orders_at_1024_rays"] = orders
        report["relight"] = relight_rate(args.repeats * 3)
    report["load_average_end"] = os.getloadavg()
    figure.savefig(RESULTS / f"{stem}.png", dpi=100)
    (RESULTS / f"{stem}.json").write_text(json.dumps(report, indent=2))
    print_report(report)
    print(f"JSON and plot: {RESULTS / (stem + '.json')}, {RESULTS / (stem + '.png')}")


def log(message: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {message}", flush=True)


def ratio(value) -> str:
    return "-" if value is None else f"{value:.2f}x"


def print_report(report: dict) -> None:
    for label, entry in report["scenes"].items():
        if "uniform_mc" in entry:
            print(
                f"{'scene':<16} {'rays':>5} {'ours s':>8} {'ours err':>9} {'base s':>8} "
                f"{'base err':>9}"
            )
            for a, b in zip(entry["sushi_prt"], entry["uniform_mc"], strict=True):
                print(
                    f"{label:<16} {a['rays']:>5} {a['seconds']:>8.3f} {a['rms_error']:>9.2e} "
                    f"{b['seconds']:>8.3f} {b['rms_error']:>9.2e}"
                )
            print(
                f"{label:<16} baseline error / ours at equal time (1024 rays): "
                f"{entry['error_ratio_at_equal_time']:.1f}x (target >= 4)"
            )
        if "path_tracer_over_bake" in entry:
            print(
                f"{label:<16} path tracer time to the bake's error / bake time: "
                f"{entry['path_tracer_over_bake']:.1f}x"
            )
        print(f"{'scene':<16} {'fixed':>5} {'s':>8} {'err':>9}")
        for a in entry["sushi_prt"]:
            print(f"{label:<16} {a['rays']:>5} {a['seconds']:>8.3f} {a['rms_error']:>9.2e}")
        print(
            f"{'scene':<16} {'cap':>5} {'mean':>7} {'s':>8} {'err':>9} {'speed-up':>9} "
            f"{'in CPU':>8} {'in rays':>8}"
        )
        adaptive = entry["adaptive"]
        for a in adaptive["curve"]:
            gain, saving = a["speedup_at_equal_error"], a["ray_saving_at_equal_error"]
            cpu = a["cpu_speedup_at_equal_error"]
            print(
                f"{label:<16} {a['rays']:>5} {a['mean_rays']:>7.0f} {a['seconds']:>8.3f} "
                f"{a['rms_error']:>9.2e} {ratio(gain):>9} {ratio(cpu):>8} {ratio(saving):>8}"
            )
        print(
            f"{label:<16} adaptive speed-up at equal RMS error (median): "
            f"{ratio(adaptive['median_speedup_at_equal_error'])} in kernel time (goal >= 2), "
            f"{ratio(adaptive['median_cpu_speedup_at_equal_error'])} in CPU time, "
            f"{ratio(adaptive['median_ray_saving_at_equal_error'])} in rays; ceiling of any "
            f"per-vertex allocation G = {adaptive['allocation_ceiling_at_1024']:.2f}x"
        )
    if "sh_orders_at_1024_rays" in report:
        print(
            f"{'SH order':>8} {'ours s':>8} {'ours err':>9} {'base s':>8} {'base err':>9}"
            "  (1024 rays)"
        )
        for order, entry in report["sh_orders_at_1024_rays"].items():
            a, b = entry["sushi_prt"], entry["uniform_mc"]
            print(
                f"{order:>8} {a['seconds']:>8.3f} {a['rms_error']:>9.2e} {b['seconds']:>8.3f} "
                f"{b['rms_error']:>9.2e}"
            )
    if "relight" in report:
        r = report["relight"]
        print(
            f"relighting the default scene ({r['points']} points): "
            f"{r['lightings_per_second']:.0f} lightings/s"
        )
    print(f"load average {report['load_average']} (start), {report['load_average_end']} (end)")


if __name__ == "__main__":
    main()
