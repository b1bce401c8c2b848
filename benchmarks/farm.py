"""The bake farm's overhead: a Ray farm bake against a local bake of the same scene, side by side.

Run::

    .venv/bin/python benchmarks/farm.py [--scenes default large] [--repeats 2]
        [--samples 200000] [--rays 16] [--order 4] [--bounces 2]

Scenes: ``default``, the bundled hall (``scenes/default/hall.toml``, every PRT index); ``large``,
one receiver of ``--samples`` vertices (a grid plane, ``SHOrder(--order) Spectral(1)
Rays(--rays) Bounces(--bounces)``) under a blocking sphere, whose bounce ships the previous
pass of every vertex to the workers.

Configurations, each a full ``sushi_prt.bake`` into a fresh folder (journal and sets written):

- ``local``: this process (Dr.Jit on every core);
- ``farm 1×2``: one local Ray instance of this machine's CPUs, one unit at a time on a worker
  given 2 CPUs (Dr.Jit 2 threads) — the scheduling and shipping overhead alone;
- ``farm 2×1``: the same instance, two units at once, each worker given 1 CPU (Dr.Jit 1 thread).

On a 2-core machine Dr.Jit already uses both cores locally, so a local farm cannot be faster:
the figure is the *overhead* (farm time / local time), not a speed-up. The configurations run
in rounds (local, farm 1×2, farm 2×1, then again), so machine noise hits all alike; the first
round is reported apart as ``cold`` (worker processes start, import Mitsuba, compile kernels)
and the medians are over the later rounds. The Ray instance's start is timed apart. Each farm
bake's files are compared with the local bake's bytes.

Data moved (from the units themselves): each unit's own arrays (points) and its result, the
per-pass shared objects (shapes, previous pass) put once per pass; and the driver's write rate
(unit files saved per second, MB/s, seconds per save, from the journal's saves).

Writes ``benchmarks/results/farm.json`` and prints a table; the load average (``os.getloadavg``)
before and after is in the JSON: the machine is shared, compare the ratios.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

import sushi_prt
from sushi_prt.baking import journal as journal_module
from sushi_prt.baking.farm import RayExecutor
from sushi_prt.baking.passes import run_here

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
DEFAULT_SCENE = ROOT / "scenes" / "default" / "hall.toml"


def large_scene(samples: int, rays: int, order: int, bounces: int) -> sushi_prt.Scene:
    """A grid plane of about ``samples`` vertices under a sphere that blocks (and, with
    bounces, is simulated for the bounce to gather from)."""
    n = max(2, round(np.sqrt(samples)))
    x, z = np.meshgrid(np.linspace(-2, 2, n), np.linspace(-2, 2, n), indexing="ij")
    vertices = np.stack([x.ravel(), np.zeros(n * n), z.ravel()], axis=1)
    ids = np.arange(n * n).reshape(n, n)
    a, b, c, d = ids[:-1, :-1], ids[1:, :-1], ids[1:, 1:], ids[:-1, 1:]
    faces = np.concatenate(
        [np.stack([a, d, c], -1).reshape(-1, 3), np.stack([a, c, b], -1).reshape(-1, 3)]
    )
    scene = sushi_prt.Scene("farm_large")
    header = f"PrtReceiver0 SHOrder({order}) Spectral(1) Rays({rays}) Bounces({bounces})"
    scene.add_object("plane", mesh=(vertices, faces), shader=header)
    ball = trimesh.creation.icosphere(subdivisions=4, radius=0.6)
    scene.add_object("ball", mesh=(ball.vertices + [0, 0.8, 0], ball.faces), shader="PrtBlocker0")
    return scene


class Recorder:
    """Wraps an executor: records each batch's unit sizes (bytes) and the results' bytes."""

    def __init__(self, executor):
        self.executor = executor
        self.own, self.results, self.points, self.shared, self.batches = [], [], [], [], 0

    def __call__(self, units):
        self.batches += 1
        shared = {id(u.shapes): _shapes_bytes(u.shapes) for u in units}
        shared.update({id(u.previous): u.previous.nbytes for u in units if u.previous is not None})
        self.shared.append(sum(shared.values()))
        for k, result in self.executor(units):
            unit = units[k]
            own = (unit.positions, unit.normals, unit.offsets, unit.point_ids)
            self.own.append(sum(a.nbytes for a in own))
            self.points.append(len(unit.point_ids))
            self.results.append(result.values.nbytes)
            yield k, result


def _shapes_bytes(shapes) -> int:
    return sum(s.vertices.nbytes + s.faces.nbytes for s in shapes)


def _files(out: Path) -> str:
    """SHA-256 over a bake's manifest and transfer files."""
    h = hashlib.sha256()
    for path in [out / "manifest.json", *sorted((out / "transfer").glob("*.npz"))]:
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def timed_bake(scene, executor, work: Path, saves: list) -> tuple[float, str, Recorder]:
    """One bake into a fresh folder: (seconds, digest of its files, the executor's record)."""
    out = Path(tempfile.mkdtemp(dir=work))
    recorder = Recorder(executor)
    del saves[:]
    start = time.perf_counter()
    sushi_prt.bake(scene, out=out, executor=recorder)
    seconds = time.perf_counter() - start
    digest = _files(out)
    shutil.rmtree(out)
    return seconds, digest, recorder


def record_saves() -> list:
    """Patch the journal to note each save's (seconds, bytes)."""
    saves: list[tuple[float, int]] = []
    real = journal_module.UnitJournal.save

    def save(self, unit, result):
        start = time.perf_counter()
        real(self, unit, result)
        saves.append((time.perf_counter() - start, self.path(unit).stat().st_size))

    journal_module.UnitJournal.save = save
    return saves


def measure(name: str, scene, repeats: int, farms: dict, work: Path) -> dict:
    configs = {"local": run_here, **farms}
    seconds = {c: [] for c in configs}
    digests, record, save_log = {}, None, {}
    saves = record_saves()
    for round_ in range(repeats + 1):
        for config, executor in configs.items():
            s, digest, recorder = timed_bake(scene, executor, work, saves)
            seconds[config].append(s)
            digests.setdefault(config, set()).add(digest)
            record = record or recorder
            save_log[config] = list(saves)
            kind = "cold" if round_ == 0 else f"round {round_}"
            print(f"  {name:<8} {config:<9} {kind:<8} {s:8.2f} s", flush=True)
    local = statistics.median(seconds["local"][1:])
    rows = {}
    for config in configs:
        warm = statistics.median(seconds[config][1:])
        times, sizes = zip(*save_log[config], strict=True) if save_log[config] else ((), ())
        rows[config] = {
            "cold_seconds": seconds[config][0],
            "median_seconds": warm,
            "seconds": seconds[config],
            "over_local": warm / local,
            "identical_to_local": digests[config] == digests["local"] and len(digests[config]) == 1,
            "unit_saves": len(times),
            "saves_per_s": len(times) / warm,
            "written_mb_per_s": sum(sizes) / warm / 1e6,
            "seconds_per_save": statistics.mean(times) if times else 0.0,
        }
    units = len(record.own)
    return {
        "scene": name,
        "units": units,
        "passes": record.batches,
        "points_per_unit": statistics.mean(record.points),
        "unit_bytes": statistics.mean(record.own),
        "result_bytes": statistics.mean(record.results),
        "shared_bytes_per_pass": statistics.mean(record.shared),
        "configs": rows,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenes", nargs="+", default=["default", "large"])
    parser.add_argument("--repeats", type=int, default=2, help="warm rounds after the cold one")
    parser.add_argument("--samples", type=int, default=200_000, help="large: receiver vertices")
    parser.add_argument("--rays", type=int, default=16, help="large: rays per sample")
    parser.add_argument("--order", type=int, default=4, help="large: SH order")
    parser.add_argument("--bounces", type=int, default=2, help="large: passes")
    args = parser.parse_args()

    import ray

    load_before = os.getloadavg()
    cpus = os.cpu_count() or 1
    start = time.perf_counter()
    ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False)
    ray_start = time.perf_counter() - start
    farms = {
        f"farm 1×{cpus}": RayExecutor(cpus_per_unit=cpus),
        f"farm {cpus}×1": RayExecutor(cpus_per_unit=1),
    }
    print(f"Ray instance of {cpus} CPUs started in {ray_start:.2f} s", flush=True)
    scenes = {
        "default": lambda: sushi_prt.Scene.load(DEFAULT_SCENE),
        "large": lambda: large_scene(args.samples, args.rays, args.order, args.bounces),
    }
    rows = []
    with tempfile.TemporaryDirectory(prefix="farm-bench-") as work:
        for name in args.scenes:
            rows.append(measure(name, scenes[name](), args.repeats, farms, Path(work)))
    ray.shutdown()
    RESULTS.mkdir(exist_ok=True)
    out = RESULTS / "farm.json"
    meta = {
        "benchmark": "farm",
        "cpus": cpus,
        "ray": ray.__version__,
        "ray_start_seconds": ray_start,
        "large": {k: getattr(args, k) for k in ("samples", "rays", "order", "bounces")},
        "repeats": args.repeats,
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "python": sys.version.split()[0],
    }
    out.write_text(json.dumps({**meta, "rows": rows}, indent=2, ensure_ascii=False))
    print(
        f"\n{'scene':<8} {'config':<10} {'cold s':>7} {'median s':>8} {'×local':>7} "
        f"{'same':>5} {'saves/s':>7} {'MB/s':>6} {'ms/save':>7}"
    )
    for row in rows:
        for config, r in row["configs"].items():
            print(
                f"{row['scene']:<8} {config:<10} {r['cold_seconds']:>7.2f} "
                f"{r['median_seconds']:>8.2f} {r['over_local']:>7.3f} "
                f"{'yes' if r['identical_to_local'] else 'NO':>5} {r['saves_per_s']:>7.1f} "
                f"{r['written_mb_per_s']:>6.2f} {1e3 * r['seconds_per_save']:>7.1f}"
            )
    print(
        f"\n{'scene':<8} {'units':>6} {'passes':>6} {'pts/unit':>8} {'unit KB':>8} "
        f"{'result KB':>9} {'shared MB/pass':>14}"
    )
    for row in rows:
        print(
            f"{row['scene']:<8} {row['units']:>6} {row['passes']:>6} "
            f"{row['points_per_unit']:>8.0f} {row['unit_bytes'] / 1e3:>8.1f} "
            f"{row['result_bytes'] / 1e3:>9.1f} {row['shared_bytes_per_pass'] / 1e6:>14.2f}"
        )
    print(
        f"(medians of {args.repeats} warm rounds; load average {load_before[0]:.2f} before, "
        f"{meta['load_average_after'][0]:.2f} after; JSON: {out})"
    )


if __name__ == "__main__":
    main()
