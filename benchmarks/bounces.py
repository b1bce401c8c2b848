"""Bounce pass cost: the gather kernel against the direct pass and raw ``ray_intersect``.

Run::

    .venv/bin/python benchmarks/bounces.py [--rays 1024] [--repeats 3] [--baseline /work/main]

Scene: a floor (64² quads), a ball (icosphere, 2 562 vertices) resting on it and a canopy above
(a downward-facing 48² plane), all receivers with ``Bounces(2)``, so every vertex gathers a
bounce: 9 187 traced points × 1 024 rays = 9.4 M rays, 17 920 triangles (the issue's floor +
ball + canopy had 10.9 M). For SHOrder(4) mono and SHOrder(6) Spectral(1) it measures,
alternating in one run and reporting medians of wall-clock and of process CPU seconds:

- ``direct``: seconds of ``occluded_projection`` (the direct pass) over every unit;
- ``bounce``: seconds of ``gather_bounce`` (one bounce pass: bounce 2) from the previous
  pass's transfer, built as a bake builds it (``SimulationUnit.with_pass`` and
  ``runner.bounce_surface``): at Spectral(1) in factored form, float32 ρ (ΣV, 3) and the mono
  transfer t (ΣV, n²) per vertex, so the gather loads n² (padded to 8) + 4 floats per vertex
  instead of 3 n² (a ``--baseline`` checkout without it gathers the products ρ t);
- ``raw_intersect``: seconds of ``scene.ray_intersect_preliminary`` alone on the very rays the
  bounce traces (materialised beforehand, 16 rays of one point per packet, as in the kernel),
  the floor of a gather; ``raw_test``: ``scene.ray_test`` on the direct pass's rays;
- the ratios ``bounce/direct`` (goal <= 2 at SHOrder(6) Spectral(1)) and
  ``bounce/raw_intersect`` (goal <= 1.3).

With ``--baseline DIR`` the same measurement first runs in a subprocess with
``PYTHONPATH=DIR`` (e.g. the main branch's checkout), row by row just before this code's, so
the table compares the old kernels with these on nearly the same machine state. Machines are
shared and noisy: compare the ratios (the CPU-second ratios suffer least from other
processes). Writes ``benchmarks/results/bounces.json`` and prints a table.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

import sushi_prt
from sushi_prt.baking.plan import plan_simulation
from sushi_prt.baking.runner import make_integrator
from sushi_prt.baking.units import SimulationUnit
from sushi_prt.base.backend import mitsuba
from sushi_prt.base.mitsuba_scene import mitsuba_scene

try:
    from sushi_prt.baking.runner import bounce_surface
except ImportError:  # --baseline: a checkout from before it was public
    from sushi_prt.baking.runner import _bounce_surface as bounce_surface

# the factored (rank-1) gather of bounce 2 (absent from a --baseline checkout before it)
FACTORED = "previous_albedo" in inspect.signature(SimulationUnit.with_pass).parameters
ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
CONFIGS = [(4, False), (6, True)]  # (SH order, spectral)


def grid(size: float, n: int, y: float, up: bool) -> tuple[np.ndarray, np.ndarray]:
    """An n × n-quad square in the plane y, facing +y (``up``) or -y."""
    xs = np.linspace(-size / 2, size / 2, n + 1)
    x, z = np.meshgrid(xs, xs, indexing="ij")
    vertices = np.stack([x.ravel(), np.full(x.size, y), z.ravel()], axis=1)
    idx = np.arange(len(vertices)).reshape(n + 1, n + 1)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, d, c], 1), np.stack([a, c, b], 1)])
    return vertices, faces if up else faces[:, ::-1]


def build_scene(order: int, rays: int, spectral: bool) -> sushi_prt.Scene:
    """Floor + ball + canopy, every member a receiver that gathers one bounce."""
    scene = sushi_prt.Scene("bounces")
    header = f"PrtReceiver0 SHOrder({order}) Rays({rays}) Spectral({int(spectral)}) Bounces(2)"
    scene.add_object("floor", mesh=grid(4.0, 64, 0.0, True), shader=f"{header} DiffuseCoef(0.8)")
    ball = trimesh.creation.icosphere(subdivisions=4, radius=0.5)
    scene.add_object(
        "ball", mesh=(ball.vertices + [0, 0.5, 0], ball.faces), shader=f"{header} DiffuseCoef(0.6)"
    )
    scene.add_object("canopy", mesh=grid(2.5, 48, 1.6, False), shader=f"{header} DiffuseCoef(0.7)")
    return scene


def measure(order: int, rays: int, spectral: bool, repeats: int) -> dict:
    """Median seconds of the direct pass, a bounce pass and raw ray tests of the same rays."""
    mi = mitsuba()
    import drjit as dr

    plan = plan_simulation(build_scene(order, rays, spectral), 0)
    units = [u for m in plan.members for u in m.sets["vertex"].units]
    mscene = mitsuba_scene(plan.shapes)
    integrator = make_integrator(order, rays, 0)
    channels = 3 if spectral else 1
    vertices = sum(len(m.sets["vertex"].samples) for m in plan.members)
    rng = np.random.default_rng(1)
    # bounce 2's previous pass as a bake builds it: ρ_vc · t_vj (t the mono direct transfer)
    transfer = rng.uniform(0, 0.3, (vertices, order**2)).astype(np.float32)
    albedo = rng.uniform(0.2, 0.9, (vertices, channels)).astype(np.float32)
    factored = spectral and FACTORED  # passes.stream_passes: C = 3 and no SSS member
    if factored:
        bounce_units = [u.with_pass(2, transfer, albedo) for u in units]
    else:  # a mono pass, or the code before the factored gather: the products themselves
        previous = albedo.astype(np.float64)[:, :, None] * transfer[:, None, :]
        previous = previous.reshape(vertices, -1).astype(np.float32)
        bounce_units = [u.with_pass(2, previous) for u in units]
    surface = bounce_surface(mscene, bounce_units[0])
    gathered = surface.row_packets * surface.packet + (4 if factored else 0)
    total_rays = sum(len(u.positions) for u in units) * rays

    def packets(unit, stream):
        args = (unit.positions, unit.normals, unit.point_ids, unit.offsets)
        return integrator.packet_rays(*args, stream=stream)

    direct_rays = [packets(u, u.stream) for u in units]
    bounce_rays = [packets(u, u.stream) for u in bounce_units]

    def raw(batches, intersect):
        for batch in batches:
            for ray, active in batch:
                moved = mi.Ray3f(ray.o + dr.opaque(mi.Point3f, 0.0), ray.d)  # defeat CSE
                if intersect:
                    pi = mscene.ray_intersect_preliminary(moved, active=active)
                    dr.eval(pi.t, pi.prim_uv, pi.prim_index, pi.shape_index)
                else:
                    dr.eval(mscene.ray_test(moved, active))
        dr.sync_thread()

    def direct():
        for u in units:
            integrator.occluded_projection(
                mscene, u.positions, u.normals, u.point_ids, u.offsets, u.stream
            )

    def bounce():
        for u in bounce_units:
            integrator.gather_bounce(
                mscene, u.positions, u.normals, u.point_ids, u.offsets, u.stream, surface
            )

    tasks = {
        "direct": direct,
        "bounce": bounce,
        "raw_intersect": lambda: raw(bounce_rays, True),
        "raw_test": lambda: raw(direct_rays, False),
    }
    for fn in tasks.values():
        fn()  # compile once (cached afterwards)
    samples = {k: [] for k in tasks}
    cpu = {k: [] for k in tasks}
    for _ in range(repeats):  # alternate, so that machine noise hits all alike
        for name, fn in tasks.items():
            start, start_cpu = time.perf_counter(), time.process_time()
            fn()
            samples[name].append(time.perf_counter() - start)
            cpu[name].append(time.process_time() - start_cpu)
    seconds = {k: statistics.median(v) for k, v in samples.items()}
    cpu_seconds = {k: statistics.median(v) for k, v in cpu.items()}
    return {
        "sh_order": order,
        "spectral": spectral,
        "points": sum(len(u.positions) for u in units),
        "rays_per_point": rays,
        "total_rays": total_rays,
        "triangles": sum(len(s.faces) for s in plan.shapes),
        "factored": factored,
        "gathered_floats_per_vertex": gathered,
        "median_seconds": seconds,
        "median_cpu_seconds": cpu_seconds,
        "bounce_over_direct": seconds["bounce"] / seconds["direct"],
        "bounce_over_raw_intersect": seconds["bounce"] / seconds["raw_intersect"],
        "mrays_per_s": {k: total_rays / s / 1e6 for k, s in seconds.items()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rays", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--baseline", help="also measure this checkout (PYTHONPATH) alongside")
    parser.add_argument("--json-only", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--only", help=argparse.SUPPRESS)  # "order,spectral": one row
    args = parser.parse_args()
    configs = CONFIGS
    if args.only:
        order, spectral = (int(x) for x in args.only.split(","))
        configs = [(order, bool(spectral))]
    rows = []
    for order, spectral in configs:
        base = None
        if args.baseline:  # the old code, same machine state, in its own process
            env = dict(os.environ, PYTHONPATH=args.baseline)
            cmd = [sys.executable, __file__, "--json-only", "--rays", str(args.rays)]
            cmd += ["--repeats", str(args.repeats), "--only", f"{order},{int(spectral)}"]
            out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True)
            base = json.loads(out.stdout)
        row = measure(order, args.rays, spectral, args.repeats)
        row["baseline"] = base
        rows.append(row)
    if args.json_only:
        print(json.dumps(rows[0]))
        return
    RESULTS.mkdir(exist_ok=True)
    out = RESULTS / "bounces.json"
    load = os.getloadavg()
    out.write_text(
        json.dumps({"benchmark": "bounces", "load_average": load, "rows": rows}, indent=2)
    )
    print(
        f"{'order':>5} {'spec':>4} {'code':>8} {'direct s':>8} {'bounce s':>8} {'isect s':>8} "
        f"{'test s':>7} {'b/direct':>8} {'b/isect':>7} {'cpu b/direct':>12} {'cpu b/isect':>11}"
    )
    for r in rows:
        for name, x in (("this", r), ("baseline", r["baseline"])):
            if x is None:
                continue
            s, c = x["median_seconds"], x["median_cpu_seconds"]
            print(
                f"{r['sh_order']:>5} {int(r['spectral']):>4} {name:>8} {s['direct']:>8.2f} "
                f"{s['bounce']:>8.2f} {s['raw_intersect']:>8.2f} {s['raw_test']:>7.2f} "
                f"{x['bounce_over_direct']:>8.2f} {x['bounce_over_raw_intersect']:>7.2f} "
                f"{c['bounce'] / c['direct']:>12.2f} {c['bounce'] / c['raw_intersect']:>11.2f}"
            )
    print(
        f"({rows[0]['total_rays'] / 1e6:.1f} M rays, {rows[0]['triangles']} triangles; medians "
        f"of {args.repeats}; load average {load[0]:.2f}; JSON: {out})"
    )


if __name__ == "__main__":
    main()
