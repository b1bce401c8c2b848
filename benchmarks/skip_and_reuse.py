"""Skipping and reuse: what a bake costs when little or nothing changed, and what bounces cost.

Run::

    .venv/bin/python benchmarks/skip_and_reuse.py [--repeats 5] [--rays 512]

Scene: ten statues (the default scene's knot, 5 760 vertices each), each exported separately as
the talk recommends: statue k is the receiver of PRT material k, with a shared floor as its
blocker. Measured in one run, medians of ``--repeats``:

- ``repeat / first``: a second bake of the unchanged scene into the same folder (every
  simulation's content hash matches: nothing is simulated) against the first bake (target
  <= 5 %);
- ``one changed / full``: a bake after moving 1 of the 10 statues (only its simulation runs)
  against a full bake of the same scene (target <= 15 %);
- ``bounce k / direct``: the extra time of each bounce pass against the direct pass, from
  bakes of one statue with Bounces(1), (2) and (3).

Writes ``benchmarks/results/skip_and_reuse.json`` and prints a table.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import trimesh

import sushi_prt

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
STATUE = ROOT / "scenes" / "default" / "meshes" / "statue.ply"


def statues(rays: int, moved: int | None = None, bounces: int = 1, count: int = 10):
    """The scene, read afresh (every mesh loaded and hashed again, as a new bake would)."""
    scene = sushi_prt.Scene("statues")
    floor = trimesh.creation.box((30, 0.1, 30))
    blockers = " ".join(f"PrtBlocker{k}" for k in range(count))
    scene.add_object("floor", mesh=(floor.vertices, floor.faces), shader=blockers)
    for k in range(count):
        x = 2.0 * k + (0.25 if k == moved else 0.0)
        header = f"PrtReceiver{k} SHOrder(4) Rays({rays}) Bounces({bounces})"
        scene.add_object(
            f"statue{k}", mesh=STATUE, shader=header, transform={"translate": [x - 9.0, -1.1, 0.0]}
        )
    return scene


def bake_seconds(rays: int, out=None, reuse: bool = True, **scene_args) -> float:
    """Wall time of loading the scene (meshes read and hashed) and baking it."""
    start = time.perf_counter()
    sushi_prt.bake(statues(rays, **scene_args), out=out, reuse=reuse)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--rays", type=int, default=1024)
    args = parser.parse_args()
    sushi_prt.bake(statues(args.rays, count=1))  # compile the kernels once
    samples = {"first": [], "repeat": [], "full": [], "one_changed": []}
    bounce = {1: [], 2: [], 3: []}
    for _ in range(args.repeats):
        folder = Path(tempfile.mkdtemp(prefix="sushi-prt-bench-"))
        try:
            samples["first"].append(bake_seconds(args.rays, folder))
            samples["repeat"].append(bake_seconds(args.rays, folder))
            samples["one_changed"].append(bake_seconds(args.rays, folder, moved=3))
            samples["full"].append(bake_seconds(args.rays, folder, reuse=False, moved=3))
        finally:
            shutil.rmtree(folder)
        for b in bounce:
            bounce[b].append(bake_seconds(args.rays, bounces=b, count=1))
    med = {k: statistics.median(v) for k, v in samples.items()}
    bmed = {k: statistics.median(v) for k, v in bounce.items()}
    rows = {
        "repeat_over_first": med["repeat"] / med["first"],
        "one_changed_over_full": med["one_changed"] / med["full"],
        "bounce2_over_direct": (bmed[2] - bmed[1]) / bmed[1],
        "bounce3_over_direct": (bmed[3] - bmed[2]) / bmed[1],
    }
    RESULTS.mkdir(exist_ok=True)
    out = RESULTS / "skip_and_reuse.json"
    report = {
        "benchmark": "skip_and_reuse",
        "median_seconds": med,
        "bounce_median_seconds": bmed,
        "ratios": rows,
        "repeats": args.repeats,
        "rays": args.rays,
    }
    out.write_text(json.dumps(report, indent=2))
    table = [
        ("first bake (10 statues)", med["first"], None, ""),
        ("repeat, unchanged", med["repeat"], rows["repeat_over_first"], "<=0.05"),
        ("full bake", med["full"], None, ""),
        ("1 of 10 changed", med["one_changed"], rows["one_changed_over_full"], "<=0.15"),
        ("one statue, Bounces(1)", bmed[1], None, ""),
        ("+ bounce 2 / direct", bmed[2] - bmed[1], rows["bounce2_over_direct"], ""),
        ("+ bounce 3 / direct", bmed[3] - bmed[2], rows["bounce3_over_direct"], ""),
    ]
    print(f"{'measure':<28} {'median s':>9} {'ratio':>7} {'target':>7}")
    for label, seconds, ratio, target in table:
        shown = "" if ratio is None else f"{ratio:.3f}"
        print(f"{label:<28} {seconds:>9.3f} {shown:>7} {target:>7}")
    print(f"(medians of {args.repeats}; JSON: {out})")


if __name__ == "__main__":
    main()
