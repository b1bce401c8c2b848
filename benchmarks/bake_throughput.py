"""Bake throughput: rays/s of the transfer kernel against raw ``scene.ray_test`` on the same rays.

Run::

    .venv/bin/python benchmarks/bake_throughput.py [--rays 1024] [--repeats 5] [--orders 3 6 10]
        [--scenes statue light] [--light-rays 4096]

Scenes:

- ``statue`` (heavy): the default scene's statue over a refined floor (the table prints the
  point and triangle counts); the points are the statue's vertices, all of which need rays;
  each SH order of ``--orders`` with Spectral(0/1).
- ``light``: a 96 × 96-vertex floor (9 216 points) under an 81 920-triangle ball, SHOrder(6)
  mono, ``--light-rays`` rays per point: tracing is cheap (most rays escape), so the SH
  accumulation and the planning show.

For each it measures, alternating in one run and reporting medians:

- ``raw``: Mrays/s of ``scene.ray_test`` alone on the very rays the bake traces (materialised
  beforehand, 16 rays of one point per packet, as in the kernel);
- ``kernel``: Mrays/s of ``occluded_projection`` (ray generation, tracing, SH accumulation and
  reduction), and its ratio to ``raw`` (target >= 0.8);
- ``bake``: Mrays/s of the whole ``sushi_prt.bake`` call (planning, kernel, albedo, checks), and
  its ratio to ``raw`` (target >= 0.9, issue 12 §4), also as a ratio of process CPU seconds
  (``cpu bake/raw``).

Machines are shared and noisy: compare the ratios, not the absolute rates (the JSON has the
process CPU seconds too, less sensitive to other processes). Writes
``benchmarks/results/bake_throughput.json`` and prints a table.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import trimesh
from bounces import grid  # benchmarks/bounces.py, beside this script

import sushi_prt
from sushi_prt.baking.plan import plan_simulation
from sushi_prt.baking.runner import make_integrator
from sushi_prt.base.backend import mitsuba
from sushi_prt.base.mitsuba_scene import mitsuba_scene

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
STATUE = ROOT / "scenes" / "default" / "meshes" / "statue.ply"


def build_scene(order: int, rays: int, spectral: bool, kind: str = "statue") -> sushi_prt.Scene:
    """The default scene's statue (all of whose vertices need rays) over a refined floor, or
    the light scene (a floor under a ball)."""
    if kind == "light":
        return light_scene(order, rays, spectral)
    scene = sushi_prt.Scene("throughput")
    header = f"PrtReceiver0 SHOrder({order}) Rays({rays}) Spectral({int(spectral)})"
    scene.add_object("statue", mesh=STATUE, shader=header)
    floor = trimesh.creation.box((8, 0.1, 8))
    vertices, faces = trimesh.remesh.subdivide_to_size(floor.vertices, floor.faces, 0.06)
    scene.add_object("floor", mesh=(vertices + [0, 1.0, 0], faces), shader="PrtBlocker0")
    return scene


def light_scene(order: int, rays: int, spectral: bool) -> sushi_prt.Scene:
    """A 96 × 96-vertex receiver floor under an icosphere(6) blocker (81 920 triangles)."""
    scene = sushi_prt.Scene("throughput-light")
    header = f"PrtReceiver0 SHOrder({order}) Rays({rays}) Spectral({int(spectral)})"
    scene.add_object("floor", mesh=grid(4.0, 95, 0.0, up=True), shader=header)
    ball = trimesh.creation.icosphere(subdivisions=6, radius=0.6)
    scene.add_object("ball", mesh=(ball.vertices + [0, 1.0, 0], ball.faces), shader="PrtBlocker0")
    return scene


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def measure(order: int, rays: int, spectral: bool, repeats: int, kind: str = "statue") -> dict:
    mi = mitsuba()
    import drjit as dr

    scene = build_scene(order, rays, spectral, kind)
    plan = plan_simulation(scene, 0)
    (receiver,) = plan.receivers
    unit = receiver.sets["vertex"].units[0]
    mscene = mitsuba_scene(plan.shapes)
    integrator = make_integrator(order, rays, 0)
    args = (unit.positions, unit.normals, unit.point_ids, unit.offsets)
    packets = integrator.packet_rays(*args, stream=unit.stream)
    total_rays = len(unit.positions) * rays
    triangles = sum(len(s.faces) for s in plan.shapes)

    def raw():
        for ray, active in packets:
            moved = mi.Ray3f(ray.o + dr.opaque(mi.Point3f, 0.0), ray.d)  # defeat CSE of repeats
            dr.eval(mscene.ray_test(moved, active))
        dr.sync_thread()  # the llvm backend runs kernels asynchronously: wait for them

    def kernel():
        integrator.occluded_projection(mscene, *args, stream=unit.stream)

    def whole_bake():
        sushi_prt.bake(scene)

    kernel()  # compile once (cached afterwards)
    whole_bake()
    raw()
    tasks = {"raw": raw, "kernel": kernel, "bake": whole_bake}
    samples = {k: [] for k in tasks}
    cpu = {k: [] for k in tasks}
    for _ in range(repeats):  # alternate, so that machine noise hits all three alike
        for name, fn in tasks.items():
            start_cpu = time.process_time()
            samples[name].append(median_time(fn, 1))
            cpu[name].append(time.process_time() - start_cpu)
    seconds = {k: statistics.median(v) for k, v in samples.items()}
    rate = {k: total_rays / s / 1e6 for k, s in seconds.items()}
    return {
        "scene": kind,
        "sh_order": order,
        "spectral": spectral,
        "points": len(unit.positions),
        "rays_per_point": rays,
        "triangles": triangles,
        "median_seconds": seconds,
        "median_cpu_seconds": {k: statistics.median(v) for k, v in cpu.items()},
        "mrays_per_s": rate,
        "kernel_over_raw": rate["kernel"] / rate["raw"],
        "bake_over_raw": rate["bake"] / rate["raw"],
        "bake_over_raw_cpu": statistics.median(cpu["raw"]) / statistics.median(cpu["bake"]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rays", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--orders", type=int, nargs="+", default=[3, 6, 10])
    scenes = ["statue", "light"]
    parser.add_argument("--scenes", nargs="+", choices=scenes, default=scenes)
    parser.add_argument("--light-rays", type=int, default=4096)
    args = parser.parse_args()
    rows = []
    if "statue" in args.scenes:
        rows += [
            measure(order, args.rays, spectral, args.repeats)
            for order in args.orders
            for spectral in (False, True)
        ]
    if "light" in args.scenes:
        rows.append(measure(6, args.light_rays, False, args.repeats, "light"))
    RESULTS.mkdir(exist_ok=True)
    out = RESULTS / "bake_throughput.json"
    load = os.getloadavg()
    out.write_text(
        json.dumps({"benchmark": "bake_throughput", "load_average": load, "rows": rows}, indent=2)
    )
    print(
        f"{'scene':>6} {'order':>5} {'spectral':>8} {'points':>7} {'rays':>5} {'tris':>7} "
        f"{'raw Mr/s':>9} {'kernel Mr/s':>11} {'bake Mr/s':>9} {'kernel/raw':>10} {'bake/raw':>8} "
        f"{'cpu bake/raw':>12}"
    )
    for r in rows:
        m = r["mrays_per_s"]
        print(
            f"{r['scene']:>6} {r['sh_order']:>5} {int(r['spectral']):>8} {r['points']:>7} "
            f"{r['rays_per_point']:>5} {r['triangles']:>7} "
            f"{m['raw']:>9.2f} {m['kernel']:>11.2f} {m['bake']:>9.2f} "
            f"{r['kernel_over_raw']:>10.2f} {r['bake_over_raw']:>8.2f} "
            f"{r['bake_over_raw_cpu']:>12.2f}"
        )
    print(f"(medians of {args.repeats}; load average {load[0]:.2f}; JSON: {out})")


if __name__ == "__main__":
    main()
