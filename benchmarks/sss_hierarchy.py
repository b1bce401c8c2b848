"""Hierarchical dipole scatter sum (the bake's SS pass) vs the exact and cut-off sums, and the
issue's skin1 ball bake with and without SSS(1).

Run::

    .venv/bin/python benchmarks/sss_hierarchy.py                    # quick: N = 20 k
    .venv/bin/python benchmarks/sss_hierarchy.py --sizes 20000 200000 1000000 --subset 200
    .venv/bin/python benchmarks/sss_hierarchy.py --sizes --ball     # the ball bake alone

Scatter sums (issue 12 §3 set-up): skin1 on a 100 mm sphere, N Fibonacci points (area weights
= sphere area / N), random irradiance transfer (N, 3, 9) uniform in [0, 1] (SHOrder(3) per
channel, Spectral(1) gives the 3 channels). Times
:func:`sushi_prt.sss.hierarchy.hierarchical_scatter_sum` (default ε; Dr.Jit's threads, all
cores), wall-clock and process CPU time (every thread of the process: what an idle machine's
cores would give; wall / CPU ≈ 1 / cores when idle), the median of ``--repeats`` runs; the
first run of a process also compiles the kernel, so a warm-up run on 1,000 points comes first.
For N <= ``--cutoff-max`` (50 k) it also times today's cut-off sum
(:func:`sushi_prt.sss.dipole.scatter_sum`, once above 20 k). For N <= ``--exact-max`` (20 k)
it computes the exact all-pairs sum (``scatter_sum(exact=True)``, once) and reports the
relative RMS error over samples, channels and coefficients, ||sum − exact|| / ||exact||, of
both sums; above it, with ``--subset K``, the same error at K random exit points (the exact
sum at those points only: K · N pairs). Goals (issue 12 §3): 200 k ≤ 10 s, 1 M ≤ 60 s on 2
cores, error ≤ 2e-3 at 20 k.

``--ball``: the issue's user-facing case, a skin1 ball of 163,842 vertices (an icosphere of 7
subdivisions, radius 50 mm), ``PrtReceiver0 SHOrder(3) Spectral(1) Rays(16)`` baked with and
without ``SSS(1) SSSMaterial(skin1)``, one after the other in this process (median of
``--ball-repeats``), wall and CPU time and their ratio (the issue measured 2.9 s and 467 s
with the cut-off sum).

Prints tables and writes ``benchmarks/results/sss_hierarchy.json`` (with the load average
before and after: machines are shared, compare times measured in the same run).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import scipy
from sss import sphere_samples  # benchmarks/sss.py, beside this script

from sushi_prt.base import materials
from sushi_prt.sss import dipole, hierarchy

SH_COEFFS = 9
BALL_VERTICES = 163_842  # icosphere(7)
BALL_RADIUS_MM = 50.0
RESULTS = Path(__file__).parent / "results" / "sss_hierarchy.json"


def timed(fn, repeats: int) -> tuple[float, float, object]:
    """Median wall-clock and process CPU seconds of ``repeats`` calls, and the last result."""
    walls, cpus, out = [], [], None
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - wall)
        cpus.append(time.process_time() - cpu)
    return statistics.median(walls), statistics.median(cpus), out


def relative_rms(got: np.ndarray, want: np.ndarray) -> float:
    return float(np.linalg.norm(got - want) / np.linalg.norm(want))


def scatter_rows(args, m) -> list[dict]:
    rng = np.random.default_rng(0)
    warm_points, warm_areas = sphere_samples(1000, args.radius)
    hierarchy.hierarchical_scatter_sum(
        warm_points, warm_areas, np.ones((1000, 3, SH_COEFFS)), m, args.epsilon
    )  # compiles the kernel
    rows = []
    for n in args.sizes:
        points, areas = sphere_samples(n, args.radius)
        irradiance = rng.uniform(size=(n, 3, SH_COEFFS))
        start = time.perf_counter()

        def progress(done, total, start=start, n=n):
            if done < total:
                rate = done / max(time.perf_counter() - start, 1e-9)
                eta = (total - done) / rate
                print(f"    N = {n}: {done}/{total} exit points, ETA {eta:.0f} s", flush=True)

        t_h, c_h, hier = timed(
            lambda p=points, a=areas, e=irradiance, cb=progress: hierarchy.hierarchical_scatter_sum(
                p, a, e, m, args.epsilon, progress=cb
            ),
            args.repeats,
        )
        row = {
            "n": n,
            "time_hierarchy_s": t_h,
            "cpu_hierarchy_s": c_h,
            "time_cutoff_s": None,
            "cpu_cutoff_s": None,
            "cutoff_repeats": 0,
            "speedup": None,
            "error_hierarchy": None,
            "error_cutoff": None,
            "error_receivers": None,
            "time_exact_s": None,
        }
        cut = None
        if n <= args.cutoff_max:
            reps = args.repeats if n <= 20_000 else 1
            t_c, c_c, cut = timed(
                lambda p=points, a=areas, e=irradiance: dipole.scatter_sum(p, a, e, m), reps
            )
            row.update(time_cutoff_s=t_c, cpu_cutoff_s=c_c, cutoff_repeats=reps, speedup=t_c / t_h)
        if n <= args.exact_max:
            t_e, _, exact = timed(
                lambda p=points, a=areas, e=irradiance: dipole.scatter_sum(p, a, e, m, exact=True),
                1,
            )
            row.update(
                time_exact_s=t_e, error_hierarchy=relative_rms(hier, exact), error_receivers=n
            )
            if cut is not None:
                row["error_cutoff"] = relative_rms(cut, exact)
        elif args.subset > 0:
            pick = np.sort(np.random.default_rng(1).choice(n, args.subset, replace=False))
            t_e, _, exact = timed(
                lambda p=points, a=areas, e=irradiance, q=pick: dipole.scatter_sum(
                    p, a, e, m, exact=True, receivers=p[q]
                ),
                1,
            )
            row.update(
                time_exact_s=t_e,
                error_hierarchy=relative_rms(hier[pick], exact),
                error_receivers=int(args.subset),
            )
            if cut is not None:
                row["error_cutoff"] = relative_rms(cut[pick], exact)
        rows.append(row)
        print(f"  done N = {n}: hierarchy {t_h:.2f} s wall, {c_h:.2f} s CPU", flush=True)
    return rows


def ball_row(args) -> dict:
    """The skin1 ball bake with and without SSS(1), side by side."""
    import trimesh

    import sushi_prt

    sphere = trimesh.creation.icosphere(subdivisions=7, radius=BALL_RADIUS_MM)
    vertices, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    assert len(vertices) == BALL_VERTICES, len(vertices)
    base = "PrtReceiver0 SHOrder(3) Spectral(1) Rays(16)"
    out = {"vertices": len(vertices), "radius_mm": BALL_RADIUS_MM, "shader": base}
    for label, shader in (("opaque", base), ("sss", base + " SSS(1) SSSMaterial(skin1)")):
        scene = sushi_prt.Scene(mm_per_unit=1.0)
        scene.add_object("ball", mesh=(vertices, faces), shader=shader)
        wall, cpu, _ = timed(lambda s=scene: sushi_prt.bake(s), args.ball_repeats)
        out[f"time_{label}_s"], out[f"cpu_{label}_s"] = wall, cpu
        print(f"  ball bake {label}: {wall:.2f} s wall, {cpu:.2f} s CPU", flush=True)
    out["ratio_wall"] = out["time_sss_s"] / out["time_opaque_s"]
    out["ratio_cpu"] = out["cpu_sss_s"] / out["cpu_opaque_s"]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--sizes", type=int, nargs="*", default=[20_000])
    parser.add_argument("--epsilon", type=float, default=hierarchy.DEFAULT_EPSILON)
    parser.add_argument("--material", default="skin1")
    parser.add_argument("--radius", type=float, default=100.0, help="sphere radius (mm)")
    parser.add_argument("--exact-max", type=int, default=20_000, help="exact sum up to this N")
    parser.add_argument("--cutoff-max", type=int, default=50_000, help="cut-off sum up to this N")
    parser.add_argument("--subset", type=int, default=0, help="exit points for the error above")
    parser.add_argument("--ball", action="store_true", help="the 163,842-vertex ball bake")
    parser.add_argument("--ball-repeats", type=int, default=1)
    args = parser.parse_args()

    m = materials.material(args.material)
    load_before = os.getloadavg()
    rows = scatter_rows(args, m) if args.sizes else []
    ball = ball_row(args) if args.ball else None
    load_after = os.getloadavg()

    def fmt(value, spec):
        return "-" if value is None else format(value, spec)

    if rows:
        print(
            f"{args.material} on a {args.radius:g} mm sphere, ε {args.epsilon}, "
            f"{os.cpu_count()} cores, median of {args.repeats}; load average "
            f"{load_before[0]:.1f} → {load_after[0]:.1f}"
        )
        print(
            f"{'N':>8} {'hier s':>8} {'hier CPU':>9} {'cut-off s':>10} {'speed-up':>9} "
            f"{'err hier':>9} {'err cut':>9} {'at':>6}"
        )
        for r in rows:
            print(
                f"{r['n']:>8} {r['time_hierarchy_s']:>8.2f} {r['cpu_hierarchy_s']:>9.2f} "
                f"{fmt(r['time_cutoff_s'], '.2f'):>10} {fmt(r['speedup'], '.1f'):>9} "
                f"{fmt(r['error_hierarchy'], '.2e'):>9} {fmt(r['error_cutoff'], '.2e'):>9} "
                f"{fmt(r['error_receivers'], 'd'):>6}"
            )
    if ball is not None:
        print(
            f"ball of {ball['vertices']} vertices, {ball['shader']}: without SSS "
            f"{ball['time_opaque_s']:.2f} s ({ball['cpu_opaque_s']:.2f} s CPU), with SSS(1) "
            f"{ball['time_sss_s']:.2f} s ({ball['cpu_sss_s']:.2f} s CPU): ratio "
            f"{ball['ratio_wall']:.2f} wall, {ball['ratio_cpu']:.2f} CPU"
        )

    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(
        json.dumps(
            {
                "benchmark": "sss_hierarchy",
                "material": args.material,
                "sphere_radius_mm": args.radius,
                "sh_coeffs_per_channel": SH_COEFFS,
                "epsilon": args.epsilon,
                "negligible": hierarchy.DEFAULT_NEGLIGIBLE,
                "repeats": args.repeats,
                "cores": os.cpu_count(),
                "load_average_before": list(load_before),
                "load_average_after": list(load_after),
                "goals": {"200k_s": 10.0, "1M_s": 60.0, "relative_rms_20k": 2e-3},
                "versions": {
                    "python": platform.python_version(),
                    "numpy": np.__version__,
                    "scipy": scipy.__version__,
                },
                "machine": platform.platform(),
                "rows": rows,
                "ball": ball,
            },
            indent=2,
        )
        + "\n"
    )
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
