"""Dipole scatter sum: k-d tree cut-off vs the exact all-pairs sum.

Run::

    .venv/bin/python benchmarks/sss.py [--repeats 3] [--material skin1] [--radius 100]

Samples N = 10 k, 50 k, 200 k Fibonacci points on a sphere (radius in mm, area weights = sphere
area / N) with random irradiance transfer (N, 3, 9) (order-3 SH per channel), and times
:func:`sushi_prt.sss.dipole.scatter_sum` with the default cut-off (the tail beyond it < 1e-3
R_d,total) and, where it fits (N <= 20 k), the exact O(N²) sum: the median of ``--repeats`` runs
each. Where both are measured it reports the cut-off sum's relative error ||cut − exact|| /
||exact||. The bake's SS pass uses the hierarchical sum instead (``benchmarks/sss_hierarchy.py``).

Prints a table (N, cut-off, time of each, speed-up, error, candidate pairs per receiver) and writes
``benchmarks/results/sss.json``. Machines are shared: compare times measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import scipy

from sushi_prt.base import materials
from sushi_prt.sss import dipole

SIZES = (10_000, 50_000, 200_000)
EXACT_MAX = 20_000
SH_COEFFS = 9
RESULTS = Path(__file__).parent / "results" / "sss.json"


def sphere_samples(n: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Fibonacci points (n, 3) on a sphere and equal areas (n,) = 4πR²/n."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    s = np.sqrt(1.0 - z * z)
    points = radius * np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)
    return points, np.full(n, 4.0 * np.pi * radius**2 / n)


def median_time(fn, repeats: int) -> tuple[float, np.ndarray]:
    times, out = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--material", default="skin1")
    parser.add_argument("--radius", type=float, default=100.0, help="sphere radius (mm)")
    args = parser.parse_args()

    m = materials.material(args.material)
    cutoff = dipole.cutoff_radius(m)
    rng = np.random.default_rng(0)
    rows = []
    for n in SIZES:
        points, areas = sphere_samples(n, args.radius)
        irradiance = rng.uniform(size=(n, 3, SH_COEFFS))
        t_cut, cut = median_time(
            lambda p=points, a=areas, e=irradiance: dipole.scatter_sum(p, a, e, m), args.repeats
        )
        # Samples within chord distance c of a receiver: a cap of area π c² (Archimedes).
        cap = min(1.0, (cutoff / (2.0 * args.radius)) ** 2)
        row = {
            "n": n,
            "cutoff_mm": cutoff,
            "neighbours_per_receiver": cap * n,
            "time_cutoff_s": t_cut,
            "time_exact_s": None,
            "speedup": None,
            "rel_error": None,
        }
        if n <= EXACT_MAX:
            t_exact, exact = median_time(
                lambda p=points, a=areas, e=irradiance: dipole.scatter_sum(p, a, e, m, exact=True),
                args.repeats,
            )
            row["time_exact_s"] = t_exact
            row["speedup"] = t_exact / t_cut
            row["rel_error"] = float(np.linalg.norm(cut - exact) / np.linalg.norm(exact))
        rows.append(row)

    lost = dipole.tail_reflectance(m, cutoff) / m.diffuse_reflectance()
    print(
        f"{args.material} on a {args.radius:g} mm sphere, cut-off {cutoff:.2f} mm, "
        f"median of {args.repeats}; R_d,total share beyond the cut-off per channel: "
        + " ".join(f"{x:.2e}" for x in lost)
    )
    print(f"{'N':>8} {'nbrs':>8} {'cut-off s':>10} {'exact s':>10} {'speed-up':>9} {'rel err':>10}")
    for r in rows:
        exact = "-" if r["time_exact_s"] is None else f"{r['time_exact_s']:.3f}"
        speed = "-" if r["speedup"] is None else f"{r['speedup']:.1f}x"
        err = "-" if r["rel_error"] is None else f"{r['rel_error']:.2e}"
        print(
            f"{r['n']:>8} {r['neighbours_per_receiver']:>8.0f} {r['time_cutoff_s']:>10.3f} "
            f"{exact:>10} {speed:>9} {err:>10}"
        )

    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(
        json.dumps(
            {
                "benchmark": "sss",
                "material": args.material,
                "sphere_radius_mm": args.radius,
                "sh_coeffs_per_channel": SH_COEFFS,
                "repeats": args.repeats,
                "cutoff_mm": cutoff,
                "tail_share_beyond_cutoff": lost.tolist(),
                "versions": {
                    "python": platform.python_version(),
                    "numpy": np.__version__,
                    "scipy": scipy.__version__,
                },
                "machine": platform.platform(),
                "rows": rows,
            },
            indent=2,
        )
        + "\n"
    )
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
