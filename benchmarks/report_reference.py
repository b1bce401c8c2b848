"""The report's SSS reference: cost against bias and noise, by volpath depth, on the default scene.

Run::

    .venv/bin/python benchmarks/report_reference.py [--index 3] [--resolution 160 100]
        [--spp 16] [--depths 256 1024 4096 16384 -1] [--bound-spp 8] [--repeats 1]

The report (:mod:`sushi_prt.validate.report`) compares an SSS index of
``scenes/default/hall.toml`` with Mitsuba's ``volpath`` (no Russian roulette): in the 1.5 m
marble statue (α' ≈ 0.998, mean free path 0.3–0.5 mm) a path that enters wanders thousands of
events before it leaves, so the unbounded reference is slow. This traces the statue's pixels
only (as the report does) through the scene camera at ``--resolution``, under the index's own
lighting (its light group in SH, deringed as the report does), at each ``--depths`` value
(``-1``: unbounded), and gives per channel R, G, B over those pixels:

- ``time``: wall and CPU seconds of the render (median of ``--repeats``; scene set-up and
  Dr.Jit's compilation included, as in the report);
- ``mean`` ± ``stderr``: the radiance and the standard error of that mean (the noise);
- ``cut``: what the depth loses, the unbounded render's mean minus this one's (same seed, so
  the difference has far less noise than either), ± the two standard errors combined;
- ``bound``: the furnace bound the report states, L_max · D
  (:func:`sushi_prt.validate.volpath.truncation_deficit`, ``--bound-spp``), D the mean
  deficit over the pixels + 3 standard errors — a guarantee, not an estimate: expect it far
  above ``cut`` (the furnace keeps every path's weight at 1, the marble absorbs 0.1–0.2 % per
  event);
- ``spp@5%``: the samples per pixel the report's noise rule would take to reach a relative
  noise of 5 % for the mean of its two renders (noise ∝ spp^-½ from this render's).

Writes ``benchmarks/results/report_reference.json`` and prints a table. Machines are shared:
compare times measured in the same run (and read the load average it prints).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import time
from pathlib import Path

import numpy as np

import sushi_prt
from sushi_prt.runtime.relight import light_group_signals
from sushi_prt.sss.subsurface import media
from sushi_prt.validate.pixels import primary_hits
from sushi_prt.validate.reference import traceable_sky
from sushi_prt.validate.volpath import environment_max, truncation_deficit, volpath_image

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "default" / "hall.toml"
RESULTS = Path(__file__).parent / "results" / "report_reference.json"


def loadavg() -> list[float]:
    return [float(v) for v in Path("/proc/loadavg").read_text().split()[:3]]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--index", type=int, default=3)
    parser.add_argument("--resolution", type=int, nargs=2, default=[160, 100])
    parser.add_argument("--spp", type=int, default=16)
    parser.add_argument("--depths", type=int, nargs="+", default=[256, 1024, 4096, 16384, -1])
    parser.add_argument("--bound-spp", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    scene = sushi_prt.Scene.load(SCENE)
    camera = dataclasses.replace(scene.camera, resolution=tuple(args.resolution))
    translucent = media(scene, args.index)
    receivers, blockers = scene.members(args.index)
    order = max(r.shader.receiver(args.index).sh_order for r in receivers)
    group = next(g for g in scene.light_groups if args.index in g.prt_indices)
    sky, _, _ = traceable_sky(light_group_signals(group, order))
    lmax = environment_max(sky)
    hits = primary_hits(scene, args.index, camera)
    width, height = camera.resolution
    pixels = (hits.member >= 0) & (hits.member < len(receivers))
    pixels = pixels.reshape(height, width)
    sss = np.isin(hits.member, [k for k, r in enumerate(receivers) if r.name in translucent])
    sss = sss.reshape(height, width)
    count = int(sss.sum())
    common = {"subsurface": translucent, "environment": sky, "spp": args.spp, "seed": args.seed}
    common.update(mm_per_unit=scene.mm_per_unit, pixels=sss)
    print(
        f"PRT {args.index} ({', '.join(translucent)}), {count} SSS pixels of {width}x{height}, "
        f"{args.spp} spp, L_max {np.array2string(lmax, precision=3)}, load {loadavg()}"
    )
    volpath_image(scene, args.index, camera, max_depth=8, **{**common, "spp": 1})  # warm-up

    rows = {}
    for depth in args.depths:
        walls, cpus = [], []
        for _ in range(args.repeats):
            wall, cpu = time.perf_counter(), time.process_time()
            mean, error = volpath_image(scene, args.index, camera, max_depth=depth, **common)
            walls.append(time.perf_counter() - wall)
            cpus.append(time.process_time() - cpu)
        row = {
            "wall_s": float(np.median(walls)),
            "cpu_s": float(np.median(cpus)),
            "mean": mean[sss].mean(axis=0),
            "stderr": np.sqrt((error[sss] ** 2).sum(axis=0)) / count,
            "pixel_noise": np.sqrt((error[sss] ** 2).mean(axis=0))
            / np.sqrt((mean[sss] ** 2).mean(axis=0)),
            "load": loadavg(),
        }
        if depth != -1:
            deficit, spread = truncation_deficit(
                scene, args.index, camera, subsurface=translucent, max_depth=depth,
                mm_per_unit=scene.mm_per_unit, spp=args.bound_spp, seed=args.seed + 1, pixels=sss,
            )  # fmt: skip
            d = deficit[sss].mean(axis=0) + 3 * np.sqrt((spread[sss] ** 2).sum(axis=0)) / count
            row["bound"] = lmax * np.maximum(d, 0.0)
        rows[depth] = row
    if -1 in rows:
        full = rows[-1]
        for row in rows.values():
            row["cut"] = full["mean"] - row["mean"]
            row["cut_stderr"] = np.hypot(full["stderr"], row["stderr"])
    print(
        f"{'depth':>6} {'wall s':>7} {'cpu s':>7}  {'mean':^20}  {'± stderr':^20}  "
        f"{'cut':^20}  {'bound':^20} {'spp@5%':>7}"
    )
    for depth, row in rows.items():
        # the mean of two renders at n spp has noise pixel_noise · √(spp / n) / √2
        needed = int(np.ceil(args.spp * (row["pixel_noise"].max() / (0.05 * np.sqrt(2))) ** 2))
        row["spp_for_5_percent"] = needed
        cut = _triple(row["cut"]) if "cut" in row else " " * 20
        bound = _triple(row["bound"]) if "bound" in row else " " * 20
        print(
            f"{depth:>6} {row['wall_s']:>7.2f} {row['cpu_s']:>7.2f}  {_triple(row['mean'])}  "
            f"{_triple(row['stderr'])}  {cut}  {bound} {needed:>7}"
        )

    import drjit
    import mitsuba

    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    out = {
        "benchmark": "report_reference",
        "index": args.index,
        "resolution": args.resolution,
        "sss_pixels": count,
        "spp": args.spp,
        "bound_spp": args.bound_spp,
        "repeats": args.repeats,
        "seed": args.seed,
        "environment_max": lmax.tolist(),
        "rows": {
            str(k): {n: v.tolist() if isinstance(v, np.ndarray) else v for n, v in r.items()}
            for k, r in rows.items()
        },
        "versions": {"mitsuba": mitsuba.__version__, "drjit": drjit.__version__},
        "machine": platform.platform(),
    }
    RESULTS.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {RESULTS}")


def _triple(values, spec: str = "6.4f") -> str:
    return " ".join(f"{v:{spec}}" for v in values)


if __name__ == "__main__":
    main()
