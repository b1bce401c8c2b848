"""Run time against error: sushi-prt's estimator vs plain Monte Carlo, the path tracer, relighting.

Run::

    .venv/bin/python benchmarks/time_vs_error.py [--repeats 3]

Two scenes: the default scene's statue and pedestal (PRT material 2), and a strongly occluded
one (the statue inside an open-topped box). For each, Rays is swept from 64 to 4096 for

- ``sushi-prt``: the bake's estimator (rank-1 lattice, cosine-weighted, control variate);
- ``uniform MC``: the plain baseline measured in the same run (independent uniform hemisphere
  directions, no control variate — what common PRT bakers do),

timing the transfer kernel (median of ``--repeats``) and measuring the RMS error of the transfer
against a converged estimate (2^15 lattice rays per vertex); at 1024 rays it also sweeps the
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


def kernel_curve(scene, index, name, sampling, repeats, order=None, rays_list=RAYS):
    plan = plan_simulation(scene, index)
    member = next(m for m in plan.receivers if m.obj.name == name)
    samples = member.sets["vertex"]
    (unit,) = samples.units
    mscene = mitsuba_scene(plan.shapes)
    order = order or member.material.sh_order
    args = (mscene, unit.positions, unit.normals, unit.point_ids, unit.offsets, unit.stream)

    def transfer(rays, how):
        integrator = make_integrator(order, rays, 0, how)
        start = time.perf_counter()
        occluded = integrator.occluded_projection(*args)
        return time.perf_counter() - start, shadowed_transfer(unit.normals, occluded, order)

    _, truth = transfer(CONVERGED, "lattice")
    rows = []
    for rays in rays_list:
        transfer(rays, sampling)  # compile
        times, errors = [], []
        for _ in range(repeats):
            seconds, estimate = transfer(rays, sampling)
            times.append(seconds)
            errors.append(float(np.sqrt(np.mean((estimate - truth) ** 2))))
        rows.append(
            {
                "rays": rays,
                "seconds": statistics.median(times),
                "rms_error": statistics.median(errors),
            }
        )
    return rows, truth, unit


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
    args = parser.parse_args()
    report = {"benchmark": "time_vs_error", "scenes": {}}
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, (label, build) in zip(
        axes, [("default statue", default_statue), ("boxed statue", boxed_statue)], strict=True
    ):
        scene, index, name = build()
        ours, truth, unit = kernel_curve(scene, index, name, "lattice", args.repeats)
        base, _, _ = kernel_curve(scene, index, name, "uniform", args.repeats)
        at = next(r for r in ours if r["rays"] == 1024)
        base_error = error_at_time(base, at["seconds"])
        entry = {
            "sushi_prt": ours,
            "uniform_mc": base,
            "at_1024_rays": at,
            "baseline_error_at_equal_time": base_error,
            "error_ratio_at_equal_time": base_error / at["rms_error"],
        }
        if label == "default statue":
            rows, needed = path_tracer_time_to_error(
                scene, index, unit, truth, at["rms_error"] * np.sqrt(4 * np.pi), args.repeats
            )
            entry["path_tracer"] = rows
            entry["path_tracer_seconds_to_bake_error"] = needed
            entry["path_tracer_over_bake"] = needed / at["seconds"]
        report["scenes"][label] = entry
        for curve, tag in ((ours, "sushi-prt"), (base, "uniform MC")):
            ax.loglog(
                [r["seconds"] for r in curve], [r["rms_error"] for r in curve], "o-", label=tag
            )
        ax.set_title(f"{label} ({len(unit.positions)} vertices)")
        ax.set_xlabel("kernel seconds")
        ax.set_ylabel("RMS transfer error")
        ax.legend()
    figure.tight_layout()
    orders = {}
    scene, index, name = default_statue()
    for order in (3, 6, 10):
        ours, _, _ = kernel_curve(scene, index, name, "lattice", args.repeats, order, [1024])
        base, _, _ = kernel_curve(scene, index, name, "uniform", args.repeats, order, [1024])
        orders[order] = {"sushi_prt": ours[0], "uniform_mc": base[0]}
    report["sh_orders_at_1024_rays"] = orders
    RESULTS.mkdir(exist_ok=True)
    figure.savefig(RESULTS / "time_vs_error.png", dpi=100)
    report["relight"] = relight_rate(args.repeats * 3)
    (RESULTS / "time_vs_error.json").write_text(json.dumps(report, indent=2))
    print(f"{'scene':<16} {'rays':>5} {'ours s':>8} {'ours err':>9} {'base s':>8} {'base err':>9}")
    for label, entry in report["scenes"].items():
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
    print(
        f"{'SH order':>8} {'ours s':>8} {'ours err':>9} {'base s':>8} {'base err':>9}  (1024 rays)"
    )
    for order, entry in orders.items():
        a, b = entry["sushi_prt"], entry["uniform_mc"]
        print(
            f"{order:>8} {a['seconds']:>8.3f} {a['rms_error']:>9.2e} {b['seconds']:>8.3f} "
            f"{b['rms_error']:>9.2e}"
        )
    r = report["relight"]
    print(
        f"relighting the default scene ({r['points']} points): "
        f"{r['lightings_per_second']:.0f} lightings/s"
    )
    print(f"JSON and plot: {RESULTS / 'time_vs_error.json'}, {RESULTS / 'time_vs_error.png'}")


if __name__ == "__main__":
    main()
