"""Fitting σs', σa of a small skin1 ball to a ``volpath`` target: random walks against the dipole.

Run::

    PYTHONPATH=$PWD .venv/bin/python benchmarks/fit_volpath.py [--size-mm 12 16]
        [--resolution 96 72] [--spp 256] [--walks 64] [--starts 2x marble] [--quick]

The scene: a ball of skin1 (icosphere(4), 2 562 vertices, flat facets in the path tracer) alone
under a sun from behind and to the left (a lit crescent, a terminator and light through the thin
rim: the blur width ℓd is visible) plus a dim hemisphere sky, SHOrder(6); the camera frames the
ball. For each ball size the target is traced once by Mitsuba's ``volpath``
(:func:`sushi_prt.validate.volpath.volpath_image`: split channels, no Russian roulette) at
``--spp`` samples per pixel, with its standard error. Then for each start (``2x``: 2 σs' and
σa / 2 of skin1; ``marble``: marble's coefficients with skin1's η, 1 − α' 20–30× too small)
:func:`sushi_prt.fit` with ``model="walk"`` fits both models to that same target by the same
derivative-free search (:mod:`sushi_prt.fitting.search`: Nelder–Mead per channel on
(log(1 − α'), log ℓd) from a brightness-matched start; the walk model with common random
numbers, ``--walks`` walks per pixel and channel) — the per-pixel random walk
(:mod:`sushi_prt.fitting.walk`) and the dipole of the same pixels.

Figures per ball, start and model: the fitted σs' and σa per channel and their error against
skin1 (the goal: within 5 % per channel for the walk), the image's relative RMSE against the
target (the report's definition) and with the target's own noise removed in quadrature, the
model evaluations, the seconds of the search and per evaluation. Timings are medians of one
run each on a shared machine (load average recorded before and after): compare the two models'
seconds per evaluation, measured in the same run, not absolute times.

Prints a table and writes ``benchmarks/results/fit_volpath.json``; ``--quick`` is a smoke run
(48×36 pixels, 32 spp, 16 walks, 12 mm, the 2x start: a minute or two, not the figures).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

import sushi_prt
from sushi_prt.base.atomic import atomic_write
from sushi_prt.base.materials import MATERIALS, DipoleMaterial

RESULTS = Path(__file__).parent / "results" / "fit_volpath.json"
MM_PER_UNIT = 10.0  # a ball of radius 0.6 units is 12 mm across
SHADER = "/*PRT\nPrtReceiver0 SHOrder(6) Rays(256) Spectral(1) SSS(1) SSSMaterial(skin1)\n*/\n"
SCENE = """
[scene]
name = "fit_volpath"
mm_per_unit = {mm_per_unit}

[[object]]
name = "ball"
mesh = "ball.ply"
shader = "ball.fx"

[[light_group]]
name = "sun"
prt_indices = [0]
[[light_group.light]]
type = "directional"
direction = [-0.8, 0.45, -0.4]
colour = [1.0, 1.0, 1.0]
[[light_group.light]]
type = "hemisphere"
direction = [0.0, 1.0, 0.0]
top = [0.08, 0.08, 0.08]
bottom = [0.02, 0.02, 0.02]

[camera]
origin = [0.0, 0.45, {distance}]
target = [0.0, 0.0, 0.0]
fov = 35.0
resolution = [{width}, {height}]
"""


def make_scene(folder: Path, size_mm: float, resolution: tuple[int, int]) -> sushi_prt.Scene:
    """The scene of the module docstring in ``folder``: a ball ``size_mm`` across, framed so
    that it spans about two thirds of the image height."""
    radius = 0.5 * size_mm / MM_PER_UNIT
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    sphere.export(folder / "ball.ply")
    (folder / "ball.fx").write_text(SHADER)
    distance = 2.0 * radius / (0.66 * 2.0 * np.tan(np.radians(35.0) / 2.0))
    text = SCENE.format(
        mm_per_unit=MM_PER_UNIT,
        distance=f"{distance:.6f}",
        width=resolution[0],
        height=resolution[1],
    )
    (folder / "scene.toml").write_text(text)
    return sushi_prt.Scene.load(folder / "scene.toml")


def stage_printer():
    """A ``progress(stage, done, total)`` printing each stage's start, quarters with an ETA
    and end on stderr (as the CLI does without a terminal)."""
    state = {"stage": None, "start": 0.0, "quarter": 0}

    def progress(stage: str, done: int, total: int) -> None:
        now = time.perf_counter()
        if stage != state["stage"]:
            state.update(stage=stage, start=now, quarter=0)
            print(f"  {stage}: {done}/{total}", file=sys.stderr, flush=True)
        elapsed = now - state["start"]
        quarter = 4 * done // total if total > 0 else 4
        if quarter > state["quarter"]:
            state["quarter"] = quarter
            eta = elapsed * (total - done) / max(done, 1)
            tail = "done" if done >= total else f"ETA {eta:.0f} s"
            print(f"  {stage}: {done}/{total}, {elapsed:.0f} s, {tail}", file=sys.stderr)

    return progress


def starts(name: str, truth: DipoleMaterial) -> DipoleMaterial:
    if name == "2x":
        return DipoleMaterial(2.0 * truth.sigma_s_prime, 0.5 * truth.sigma_a, truth.eta)
    if name == "marble":
        marble = MATERIALS["marble"]
        return DipoleMaterial(marble.sigma_s_prime, marble.sigma_a, truth.eta)
    raise SystemExit(f"unknown start {name!r} (2x, marble)")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--size-mm", type=float, nargs="+", default=[12.0, 16.0])
    parser.add_argument("--resolution", type=int, nargs=2, default=[96, 72])
    parser.add_argument("--spp", type=int, default=256)
    parser.add_argument("--walks", type=int, default=64)
    parser.add_argument("--starts", nargs="+", default=["2x", "marble"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    if args.quick:
        args.size_mm, args.resolution, args.spp, args.walks = [12.0], [48, 36], 32, 16
        args.starts = ["2x"]
    truth = MATERIALS["skin1"]
    load_before = os.getloadavg()
    rows = []
    progress = stage_printer()
    for size in args.size_mm:
        with tempfile.TemporaryDirectory() as folder:
            folder = Path(folder)
            scene = make_scene(folder, size, tuple(args.resolution))
            began = time.perf_counter()
            from sushi_prt.runtime.lighting import index_lighting
            from sushi_prt.validate.reference import traceable_sky
            from sushi_prt.validate.volpath import volpath_image

            order = scene.objects["ball"].shader.receiver(0).sh_order
            target, noise = volpath_image(
                scene,
                0,
                scene.camera,
                subsurface={"ball": truth},
                environment=traceable_sky(index_lighting(scene, 0, order))[0],
                spp=args.spp,
                seed=args.seed + 1000,  # not the walks' seed
                progress=lambda d, t, s=size: progress(f"{s:g} mm: target (volpath)", d, t),
            )
            target_seconds = time.perf_counter() - began
            for start_name in args.starts:
                print(f"{size:g} mm ball, start {start_name}", file=sys.stderr, flush=True)
                began = time.perf_counter()
                summary = sushi_prt.fit(
                    scene,
                    "ball",
                    folder / f"fit_{start_name}",
                    target=target,
                    target_noise=noise,
                    model="walk",
                    truth=truth,
                    start=starts(start_name, truth),
                    walks=args.walks,
                    seed=args.seed,
                    progress=progress,
                )
                rows.append(
                    {
                        "size_mm": size,
                        "start": start_name,
                        "start_coefficients": summary["start"],
                        "seconds": time.perf_counter() - began,
                        "target_seconds": target_seconds,
                        "pixels": summary["pixels"],
                        "events_per_walk": summary["events_per_walk"],
                        "target_noise_relative_rmse": summary["target_noise_relative_rmse"],
                        "models": summary["models"],
                    }
                )
                _print_rows(rows[-1:])
    result = {
        "benchmark": "fit_volpath",
        "truth": {"sigma_s_prime": truth.sigma_s_prime.tolist(), "sigma_a": truth.sigma_a.tolist()},
        "resolution": args.resolution,
        "spp": args.spp,
        "walks": args.walks,
        "seed": args.seed,
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "machine": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "rows": rows,
    }
    if not args.quick or args.out != RESULTS:
        text = json.dumps(result, indent=2)
        atomic_write(args.out, lambda tmp: Path(tmp).write_text(text))
    print(f"\nload average before {load_before}, after {os.getloadavg()}")
    _print_rows(rows)
    return 0


def _print_rows(rows) -> None:
    print(
        f"{'ball':>5} {'start':>6} {'model':>6}  {'σs′ error R G B':>24}  {'σa error R G B':>24}"
        f"  {'img err':>7} {'w/o noise':>9} {'evals':>5} {'s/eval':>7} {'s':>6}"
    )
    for row in rows:
        for name, m in row["models"].items():
            errors = m["relative_error"]
            ss = " ".join(f"{x:+7.1%}" for x in errors["sigma_s_prime"])
            sa = " ".join(f"{x:+7.1%}" for x in errors["sigma_a"])
            clean = m["image_relative_rmse_noise_removed"]
            print(
                f"{row['size_mm']:>4g}mm {row['start']:>6} {name:>6}  {ss:>24}  {sa:>24}  "
                f"{m['image_relative_rmse']:7.4f} {clean:9.4f} {sum(m['evaluations']):5d} "
                f"{m['seconds_per_evaluation']:7.3f} {m['seconds']:6.1f}"
            )


if __name__ == "__main__":
    sys.exit(main())
