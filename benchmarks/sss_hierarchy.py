"""Hierarchical dipole scatter sum (Jensen & Buhler 2002 octree) vs today's cut-off sum.

Run::

    .venv/bin/python benchmarks/sss_hierarchy.py [--repeats 3] [--sizes 20000 200000]
        [--epsilon 0.5] [--material skin1] [--radius 100]

The issue-12 §3 set-up: skin1 on a 100 mm sphere, N Fibonacci points (area weights = sphere
area / N), random irradiance transfer (N, 3, 9) (SHOrder(3) per channel, Spectral(1) gives the
3 channels). Times :func:`sushi_prt.sss.hierarchy.hierarchical_scatter_sum` (default ε, all
cores) and :func:`sushi_prt.sss.dipole.scatter_sum` (its default cut-off) on the same machine in
the same run, the median of ``--repeats`` runs each; the cut-off sum at N > 50 k takes minutes,
so it runs once there (``cutoff_repeats`` in the JSON). At N ≤ 20 k it also computes the exact
all-pairs sum (``scatter_sum(exact=True)``, once) and reports both sums' relative RMS error over
samples, channels and coefficients, ||sum − exact|| / ||exact||. Goals (issue 12 §3): 200 k
≤ 10 s, 1 M ≤ 60 s on 2 cores, error ≤ 2e-3 at 20 k.

Prints a table and writes ``benchmarks/results/sss_hierarchy.json``. Machines are shared:
compare times measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from pathlib import Path

import numpy as np
import scipy
from sss import median_time, sphere_samples  # benchmarks/sss.py, beside this script

from sushi_prt.base import materials
from sushi_prt.sss import dipole, hierarchy

SH_COEFFS = 9
EXACT_MAX = 20_000
CUTOFF_REPEAT_MAX = 50_000  # above this the cut-off sum runs once
RESULTS = Path(__file__).parent / "results" / "sss_hierarchy.json"


def relative_rms(got: np.ndarray, want: np.ndarray) -> float:
    return float(np.linalg.norm(got - want) / np.linalg.norm(want))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sizes", type=int, nargs="+", default=[20_000, 200_000])
    parser.add_argument("--epsilon", type=float, default=hierarchy.DEFAULT_EPSILON)
    parser.add_argument("--material", default="skin1")
    parser.add_argument("--radius", type=float, default=100.0, help="sphere radius (mm)")
    parser.add_argument("--no-cutoff", action="store_true", help="time the hierarchy alone")
    args = parser.parse_args()

    m = materials.material(args.material)
    rng = np.random.default_rng(0)
    rows = []
    for n in args.sizes:
        points, areas = sphere_samples(n, args.radius)
        irradiance = rng.uniform(size=(n, 3, SH_COEFFS))
        t_h, hier = median_time(
            lambda p=points, a=areas, e=irradiance: hierarchy.hierarchical_scatter_sum(
                p, a, e, m, args.epsilon
            ),
            args.repeats,
        )
        row = {
            "n": n,
            "time_hierarchy_s": t_h,
            "time_cutoff_s": None,
            "cutoff_repeats": 0,
            "speedup": None,
            "error_hierarchy": None,
            "error_cutoff": None,
            "time_exact_s": None,
        }
        if not args.no_cutoff:
            reps = args.repeats if n <= CUTOFF_REPEAT_MAX else 1
            t_c, cut = median_time(
                lambda p=points, a=areas, e=irradiance: dipole.scatter_sum(p, a, e, m), reps
            )
            row.update(time_cutoff_s=t_c, cutoff_repeats=reps, speedup=t_c / t_h)
        if n <= EXACT_MAX:
            t_e, exact = median_time(
                lambda p=points, a=areas, e=irradiance: dipole.scatter_sum(p, a, e, m, exact=True),
                1,
            )
            row.update(time_exact_s=t_e, error_hierarchy=relative_rms(hier, exact))
            if not args.no_cutoff:
                row["error_cutoff"] = relative_rms(cut, exact)
        rows.append(row)
        print(f"  done N = {n}: hierarchy {t_h:.2f} s", flush=True)

    print(
        f"{args.material} on a {args.radius:g} mm sphere, ε {args.epsilon}, "
        f"{os.cpu_count()} cores, median of {args.repeats} (cut-off once above 50 k)"
    )
    print(
        f"{'N':>8} {'hier s':>9} {'cut-off s':>10} {'speed-up':>9} {'err hier':>10} {'err cut':>10}"
    )

    def fmt(value, spec):
        return "-" if value is None else format(value, spec)

    for r in rows:
        print(
            f"{r['n']:>8} {r['time_hierarchy_s']:>9.2f} {fmt(r['time_cutoff_s'], '.2f'):>10} "
            f"{fmt(r['speedup'], '.1f'):>9} {fmt(r['error_hierarchy'], '.2e'):>10} "
            f"{fmt(r['error_cutoff'], '.2e'):>10}"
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
                "goals": {"200k_s": 10.0, "1M_s": 60.0, "relative_rms_20k": 2e-3},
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
