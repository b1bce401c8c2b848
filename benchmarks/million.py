"""A million samples: run time and peak memory of a bake as the number of samples grows.

Run::

    .venv/bin/python benchmarks/million.py                      # quick: 100 k vertices, 64 rays
    .venv/bin/python benchmarks/million.py --sizes 100000 300000 1000000 --rays 256 1024 \
        --texel 2048 --texel-rays 64                            # the README's figures
    .venv/bin/python benchmarks/million.py --sizes 1000000 --rays 64 --bounces 2 \
        --output million_bounces.json

Vertex cases: a receiver grid of N vertices (a flat square, SHOrder(6) Spectral(1), each of
``--rays``, ``--bounces`` passes) under a blocker box above it, so every vertex traces its rays
(each size × each ray count is a case). Texel case (``--texel W``): a square of 40 401
vertices with TexTargets at W × W texels (SHOrder(6) Spectral(1), Bounces(1), ``--texel-rays``
rays: 2048² is the issue's 4 M texels, 1.7 GB of float32 result).
Each case bakes into a fresh output folder in a fresh subprocess (so its peak memory is its
own) and reports:

- ``wall_s``: wall-clock seconds of ``sushi_prt.bake`` (the scene built beforehand);
- ``cpu_s``: CPU seconds of the process over the bake (all threads: Dr.Jit's included), a
  figure less sensitive to a shared machine's load than wall time;
- ``ns_per_ray``: ``wall_s`` / (samples × rays) in ns, and the same from ``cpu_s``: constant
  across sizes when run time is linear in samples × rays;
- ``peak_rss_gib``: the process's maximum resident set (``ru_maxrss``) over its whole life
  (scene building, bake, save), and ``base_rss_gib``, its resident set just before the bake.

Results stream to disk when the bake has an output folder (:mod:`sushi_prt.baking.store`), which
is what keeps the peak bounded. Writes ``benchmarks/results/million.json`` and prints a table.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
GIB = 2.0**30
TEXEL_GRID = 200  # the texel case's receiver: a grid of 200 × 200 quads (40 401 vertices)


def grid(n: int, size: float = 2.0):
    """A flat square of (n + 1)² vertices in the plane y = 0, front face +y, with UVs."""
    xs = np.linspace(-size / 2, size / 2, n + 1)
    x, z = np.meshgrid(xs, xs, indexing="ij")
    vertices = np.stack([x.ravel(), np.zeros(x.size), z.ravel()], axis=1)
    idx = np.arange(len(vertices)).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:]
    d = d.ravel()
    faces = np.concatenate([np.stack([a, d, c], 1), np.stack([a, c, b], 1)])
    uvs = np.stack([vertices[:, 0] / size + 0.5, 0.5 - vertices[:, 2] / size], axis=1)
    return vertices, faces, uvs


def build_scene(samples: int, rays: int, texel: int | None, bounces: int = 1):
    """The receiver (``samples`` vertices, or ``texel``² texels) under a blocker box."""
    import trimesh

    import sushi_prt
    from sushi_prt.base.mesh import MeshData

    scene = sushi_prt.Scene("million")
    n = TEXEL_GRID if texel else max(1, round(np.sqrt(samples)) - 1)
    vertices, faces, uvs = grid(n)
    header = f"PrtReceiver0 SHOrder(6) Spectral(1) Rays({rays}) Bounces({bounces})"
    extra = {}
    if texel:
        names = ", ".join(f'"t{k}"' for k in range(27))  # 3 channels × 36 coefficients / 4
        header += f" TexTargets({names})"
        extra = {"texel_resolution": texel}
    mesh = MeshData.from_arrays(vertices, faces, uvs=uvs)
    scene.add_object("receiver", mesh=mesh, shader=header, **extra)
    box = trimesh.creation.box((1.2, 0.1, 1.2))
    scene.add_object("blocker", mesh=(box.vertices + [0, 0.5, 0], box.faces), shader="PrtBlocker0")
    return scene


def worker(samples: int, rays: int, texel: int | None, bounces: int) -> dict:
    """One case in this process: bake into a temporary folder; the figures as a dict."""
    import sushi_prt

    scene = build_scene(samples, rays, texel, bounces)
    base_rss = _rss()
    with tempfile.TemporaryDirectory(dir=os.environ.get("SUSHI_PRT_BENCH_TMP")) as tmp:
        last = [0.0]
        start, cpu_start = time.perf_counter(), time.process_time()

        def progress(done: int, total: int) -> None:
            now = time.perf_counter()
            if now - last[0] > 10 or done == total:
                last[0] = now
                rate = done / max(now - start, 1e-9)
                eta = (total - done) / max(rate, 1e-9)
                print(
                    f"  {done}/{total} points, {now - start:.0f} s, ETA {eta:.0f} s, "
                    f"RSS {_rss() / GIB:.2f} GiB",
                    file=sys.stderr,
                    flush=True,
                )

        result = sushi_prt.bake(scene, out=Path(tmp) / "bake", progress=progress)
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu_start
        ts = result.sets[("receiver", 0)]
        points = ts.meta["stats"]["points"]
        traced = ts.meta["stats"]["traced_points"]
        rays_traced = ts.meta["stats"]["rays_traced"]
        bytes_on_disk = sum(p.stat().st_size for p in Path(tmp).rglob("*") if p.is_file())
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024.0  # KiB on Linux
    return {
        "case": "texel" if texel else "vertex",
        "samples": points,
        "traced_samples": traced,
        "rays": rays,
        "bounces": bounces,
        "rays_traced": rays_traced,
        "texel_resolution": texel,
        "wall_s": wall,
        "cpu_s": cpu,
        "ns_per_ray_wall": 1e9 * wall / max(traced * rays * bounces, 1),
        "ns_per_ray_cpu": 1e9 * cpu / max(traced * rays * bounces, 1),
        "peak_rss_gib": peak / GIB,
        "base_rss_gib": base_rss / GIB,
        "result_gib": points * 3 * 36 * 4 / GIB,
        "output_gib": bytes_on_disk / GIB,
    }


def _rss() -> float:
    """The resident set of this process now, bytes."""
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return float(line.split()[1]) * 1024
    return float("nan")


def run_case(samples: int, rays: int, texel: int | None, bounces: int) -> dict:
    """One case in a fresh subprocess (its own peak memory)."""
    case = [str(samples), str(rays), str(texel or 0), str(bounces)]
    command = [sys.executable, __file__, "--worker", *case]
    done = subprocess.run(command, stdout=subprocess.PIPE, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=int, nargs="*", default=[100_000], help="vertex counts")
    parser.add_argument("--rays", type=int, nargs="+", default=[64], help="rays per vertex")
    parser.add_argument("--bounces", type=int, default=1, help="passes of the vertex cases")
    parser.add_argument("--texel", type=int, default=0, help="texel case at W × W (0: none)")
    parser.add_argument("--texel-rays", type=int, default=16, help="rays per texel")
    parser.add_argument("--output", default="million.json", help="file in benchmarks/results")
    parser.add_argument("--worker", nargs=4, type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        samples, rays, texel, bounces = args.worker
        print(json.dumps(worker(samples, rays, texel or None, bounces)))
        return

    cases = [(n, r, None, args.bounces) for r in args.rays for n in args.sizes]
    if args.texel:
        cases.append((args.texel * args.texel, args.texel_rays, args.texel, 1))
    rows = []
    RESULTS.mkdir(parents=True, exist_ok=True)
    for samples, rays, texel, bounces in cases:
        kind = "texel" if texel else "vertex"
        print(f"{kind} case, {samples} samples, {rays} rays, {bounces} bounce(s) ...", flush=True)
        rows.append(dict(run_case(samples, rays, texel, bounces), load_average=os.getloadavg()))
        record = {"cpus": os.cpu_count(), "cases": rows}  # written after each case
        (RESULTS / args.output).write_text(json.dumps(record, indent=2))
    load = os.getloadavg()

    header = (
        f"{'case':6} {'samples':>9} {'rays':>5} {'b':>2} {'wall s':>8} {'cpu s':>8} {'ns/ray':>7} "
        f"{'cpu ns/ray':>10} {'peak GiB':>9} {'base GiB':>9} {'result GiB':>10}"
    )
    print(header)
    for r in rows:
        print(
            f"{r['case']:6} {r['samples']:>9} {r['rays']:>5} {r['bounces']:>2} {r['wall_s']:>8.1f} "
            f"{r['cpu_s']:>8.1f} {r['ns_per_ray_wall']:>7.2f} {r['ns_per_ray_cpu']:>10.2f} "
            f"{r['peak_rss_gib']:>9.2f} {r['base_rss_gib']:>9.2f} {r['result_gib']:>10.2f}"
        )
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
