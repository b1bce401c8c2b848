"""Bake throughput: rays/s of the transfer kernel against raw ``scene.ray_test`` on the same rays.

Run::

    .venv/bin/python benchmarks/bake_throughput.py [--rays 1024] [--repeats 5] [--orders 3 6 10]

Scene: the default scene's statue (a torus knot, 5 760 vertices, 11 520 triangles) over a refined
floor (~100 k triangles in all); the points are the statue's vertices, all of which need rays.
For each SH order (3, 6, 10) and Spectral(0/1) it measures, alternating in one run and reporting
medians:

- ``raw``: Mrays/s of ``scene.ray_test`` alone on the very rays the bake traces (materialised
  beforehand, 16 rays of one point per packet, as in the kernel);
- ``kernel``: Mrays/s of ``occluded_projection`` (ray generation, tracing, SH accumulation and
  reduction), and its ratio to ``raw`` (target >= 0.8);
- ``bake``: Mrays/s of the whole ``sushi_prt.bake`` call (planning, kernel, albedo, checks).

Machines are shared and noisy: compare the ratios, not the absolute rates. Writes
``benchmarks/results/bake_throughput.json`` and prints a table.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import trimesh

import sushi_prt
from sushi_prt.baking.plan import plan_simulation
from sushi_prt.baking.runner import make_integrator
from sushi_prt.base.backend import mitsuba
from sushi_prt.base.mitsuba_scene import mitsuba_scene

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
STATUE = ROOT / "scenes" / "default" / "meshes" / "statue.ply"


def build_scene(order: int, rays: int, spectral: bool) -> sushi_prt.Scene:
    """The default scene's statue (all of whose vertices need rays) over a refined floor."""
    scene = sushi_prt.Scene("throughput")
    header = f"PrtReceiver0 SHOrder({order}) Rays({rays}) Spectral({int(spectral)})"
    scene.add_object("statue", mesh=STATUE, shader=header)
    floor = trimesh.creation.box((8, 0.1, 8))
    vertices, faces = trimesh.remesh.subdivide_to_size(floor.vertices, floor.faces, 0.06)
    scene.add_object("floor", mesh=(vertices + [0, 1.0, 0], faces), shader="PrtBlocker0")
    return scene


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def measure(order: int, rays: int, spectral: bool, repeats: int) -> dict:
    mi = mitsuba()
    import drjit as dr

    scene = build_scene(order, rays, spectral)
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
    samples = {"raw": [], "kernel": [], "bake": []}
    for _ in range(repeats):  # alternate, so that machine noise hits all three alike
        samples["raw"].append(median_time(raw, 1))
        samples["kernel"].append(median_time(kernel, 1))
        samples["bake"].append(median_time(whole_bake, 1))
    seconds = {k: statistics.median(v) for k, v in samples.items()}
    rate = {k: total_rays / s / 1e6 for k, s in seconds.items()}
    return {
        "sh_order": order,
        "spectral": spectral,
        "points": len(unit.positions),
        "rays_per_point": rays,
        "triangles": triangles,
        "median_seconds": seconds,
        "mrays_per_s": rate,
        "kernel_over_raw": rate["kernel"] / rate["raw"],
        "bake_over_raw": rate["bake"] / rate["raw"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rays", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--orders", type=int, nargs="+", default=[3, 6, 10])
    args = parser.parse_args()
    rows = [
        measure(order, args.rays, spectral, args.repeats)
        for order in args.orders
        for spectral in (False, True)
    ]
    RESULTS.mkdir(exist_ok=True)
    out = RESULTS / "bake_throughput.json"
    out.write_text(json.dumps({"benchmark": "bake_throughput", "rows": rows}, indent=2))
    print(
        f"{'order':>5} {'spectral':>8} {'points':>7} {'rays':>5} {'raw Mr/s':>9} "
        f"{'kernel Mr/s':>11} {'bake Mr/s':>9} {'kernel/raw':>10} {'bake/raw':>8}"
    )
    for r in rows:
        m = r["mrays_per_s"]
        print(
            f"{r['sh_order']:>5} {int(r['spectral']):>8} {r['points']:>7} {r['rays_per_point']:>5} "
            f"{m['raw']:>9.2f} {m['kernel']:>11.2f} {m['bake']:>9.2f} "
            f"{r['kernel_over_raw']:>10.2f} {r['bake_over_raw']:>8.2f}"
        )
    print(f"({rows[0]['triangles']} triangles; medians of {args.repeats}; JSON: {out})")


if __name__ == "__main__":
    main()
