"""CPCA compression of the default scene's transfer: size against error, fast against high quality.

Run::

    .venv/bin/python benchmarks/cpca.py [BAKE_FOLDER] [--runs 3] [--large 1000000]
        [--sets statue.2,floor.0] [--plot docs/images/cpca.png]

``BAKE_FOLDER`` is a bake of ``scenes/default/hall.toml`` (``sushi_prt.bake(scene, out=...)``);
without it the scene is baked into ``build/cpca-hall`` first (reused when up to date).

For every transfer set chosen (default: all; ``--sets object.index,...``) and every point of the
grid ``PCAClusters`` × ``PCAWeightVectors`` (1, 4, 16, 64 × 1, 2, 4, 7, where 4v ≤ C·n²), both
modes (``HighQualityCPCA(0)`` fast, ``(1)`` high quality) are measured:

- ``ratio``: raw float32 bytes / compressed bytes; compressed bytes count the per-sample weights
  (float32) and cluster ids (uint8 up to 256 clusters) plus the cluster tables (means and bases,
  float32) — what export writes;
- ``transfer``: relative RMS error of the transfer, ‖x̂ − x‖ / ‖x‖ over all samples and values;
- ``relit``: relative RMS error of the exit radiance L·T under the light group that lights the
  set's PRT index (``sushi_prt.runtime.relight.index_lighting``), over samples and RGB (the
  albedo and Fresnel factors applied at shading scale both sides alike and are left out);
- ``seconds``: wall time of the compression, median of ``--runs`` runs.

Then the 1 M-sample timing: ``--large`` samples × 108 values (the statue's SHOrder(6)
Spectral(1) transfer tiled, each copy jittered by 1 % of its RMS, seeded), 16 clusters and
4·4 = 16 weights, fast and high quality, one run each, in the same process (goal: fast ≤ 60 s
on 2 cores, high quality within 5× of fast; ``high_quality_over_fast`` is that ratio, the
figure to compare across machines or loads).

Goals reported (not enforced): at SHOrder(6) Spectral(1) a point ≥ 8× smaller with ≤ 1 %
relit error; the error at the talk's ``PCAWeightVectors(7) PCAClusters(1)``; high quality
strictly below fast at equal size for every PCAClusters ≥ 2.

Writes ``benchmarks/results/cpca.json``, prints a table, and with ``--plot`` draws relit error
against compression ratio.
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

import sushi_prt
from sushi_prt.runtime.cpca import cpca
from sushi_prt.runtime.relight import index_lighting
from sushi_prt.sh.transfer import exit_radiance

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
SCENE = ROOT / "scenes" / "default" / "hall.toml"
CLUSTERS = (1, 4, 16, 64)
VECTORS = (1, 2, 4, 7)


def relative_rms(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def measure(transfer, lighting, clusters, weights, high_quality, runs) -> dict:
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        packed = cpca(transfer, clusters, weights, high_quality, seed=0)
        times.append(time.perf_counter() - start)
    return {
        "clusters": clusters,
        "weights": weights,
        "high_quality": high_quality,
        "bytes": packed.nbytes,
        "raw_bytes": packed.raw_nbytes,
        "ratio": packed.raw_nbytes / packed.nbytes,
        "transfer": relative_rms(packed.reconstruct(), transfer),
        "relit": relative_rms(packed.relight(lighting), exit_radiance(transfer, lighting)),
        "seconds": statistics.median(times),
    }


def large_timing(statue: np.ndarray, samples: int) -> dict:
    rng = np.random.default_rng(0)
    flat = statue.reshape(len(statue), -1)
    copies = -(-samples // len(flat))
    scale = 0.01 * float(np.sqrt(np.mean(flat.astype(np.float64) ** 2)))
    data = np.tile(flat, (copies, 1))[:samples]
    data = (data + rng.normal(scale=scale, size=data.shape).astype(np.float32)).astype(np.float32)
    out = {"samples": samples, "values": int(data.shape[1]), "clusters": 16, "weights": 16}
    for mode, hq in (("fast", False), ("high_quality", True)):
        start = time.perf_counter()
        packed = cpca(data, 16, 16, hq, seed=0)
        out[f"{mode}_seconds"] = time.perf_counter() - start
        out[f"{mode}_transfer"] = packed.rms_error(data)
    out["high_quality_over_fast"] = out["high_quality_seconds"] / out["fast_seconds"]
    return out


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4.5), layout="constrained")
    ax = fig.add_subplot()
    for (name, shape), group in _by_set(rows).items():
        for hq, marker in ((False, "o"), (True, "^")):
            pts = sorted((r["ratio"], r["relit"]) for r in group if r["high_quality"] == hq)
            label = f"{name} {shape} {'high quality' if hq else 'fast'}"
            ax.plot(*zip(*pts, strict=True), marker=marker, linestyle="none", label=label)
    ax.axhline(0.01, color="grey", linewidth=0.8, linestyle="--")
    ax.axvline(8.0, color="grey", linewidth=0.8, linestyle="--")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("compression ratio (raw float32 / compressed bytes)")
    ax.set_ylabel("relative RMS error of relit radiance")
    ax.set_title("CPCA of the default scene's transfer (PCAClusters × PCAWeightVectors grid)")
    ax.legend(fontsize=6)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=150)


def _by_set(rows):
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["set"], tuple(r["shape"])), []).append(r)
    return groups


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("bake", nargs="?", help="a bake folder of the default scene")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--large", type=int, default=1_000_000, help="0 skips the timing")
    parser.add_argument("--sets", default="", help="object.index,... (default: all)")
    parser.add_argument("--plot", default="", help="write the plot here (PNG)")
    parser.add_argument("--no-grid", action="store_true", help="only the 1 M timing")
    parser.add_argument("--out", default=str(RESULTS / "cpca.json"), help="the JSON written")
    args = parser.parse_args()

    scene = sushi_prt.Scene.load(SCENE)
    if args.bake:
        result = sushi_prt.BakeResult.load(args.bake)
    else:
        result = sushi_prt.bake(scene, out=ROOT / "build" / "cpca-hall")
    wanted = {tuple(s.rsplit(".", 1)) for s in args.sets.split(",") if s}
    rows = []
    for (name, index), ts in sorted(result.sets.items()):
        if args.no_grid or (wanted and (name, str(index)) not in wanted):
            continue
        transfer = ts.transfer
        _, channels, n2 = transfer.shape
        lighting = index_lighting(scene, index, int(round(np.sqrt(n2))))
        for clusters in CLUSTERS:
            for v in VECTORS:
                if 4 * v > channels * n2 or clusters > len(transfer):
                    continue
                for hq in (False, True):
                    row = measure(transfer, lighting, clusters, 4 * v, hq, args.runs)
                    row.update(set=f"{name}.{index}", shape=list(transfer.shape))
                    rows.append(row)
                    print(
                        f"{name}.{index:<2} {str(tuple(transfer.shape)):>15} k={clusters:<3}"
                        f" v={v} {'HQ  ' if hq else 'fast'} ratio {row['ratio']:6.2f}"
                        f"  transfer {row['transfer']:.4f}  relit {row['relit']:.5f}"
                        f"  {row['seconds']:.3f} s",
                        flush=True,
                    )
    goals = _goals(rows)
    large = None
    statue = result.sets.get(("statue", 2))
    if args.large and statue is not None:
        large = large_timing(statue.transfer, args.large)
        print(
            f"{args.large} x 108, 16 clusters, 16 weights: fast {large['fast_seconds']:.1f} s, "
            f"high quality {large['high_quality_seconds']:.1f} s "
            f"({large['high_quality_over_fast']:.2f}x fast; transfer error "
            f"{large['fast_transfer']:.4f} fast, {large['high_quality_transfer']:.4f} HQ)",
            flush=True,
        )
    report = {
        "machine": {
            "cpus": os.cpu_count(),
            "processor": platform.processor() or platform.machine(),
            "numpy": np.__version__,
        },
        "rows": rows,
        "goals": goals,
        "large": large,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=2))
    print(json.dumps(goals, indent=2))
    if args.plot:
        plot(rows, Path(args.plot))


def _goals(rows: list[dict]) -> dict:
    big = [r for r in rows if r["shape"][1:] == [3, 36]]
    meets = [r for r in big if r["ratio"] >= 8.0 and r["relit"] <= 0.01]
    talk = [r for r in big if r["clusters"] == 1 and r["weights"] == 28]
    hq_wins = []
    for r in rows:
        if r["high_quality"] or r["clusters"] < 2:
            continue
        (hq,) = [
            h
            for h in rows
            if h["high_quality"]
            and (h["set"], h["clusters"], h["weights"]) == (r["set"], r["clusters"], r["weights"])
        ]
        hq_wins.append((hq["transfer"] < r["transfer"], r["transfer"] < 1e-6, r["set"], r))
    lossy = [w for w in hq_wins if not w[1]]
    return {
        "order6_spectral_8x_at_1pct": [
            {k: r[k] for k in ("set", "clusters", "weights", "high_quality", "ratio", "relit")}
            for r in meets
        ],
        "talk_PCAWeightVectors7": [
            {k: r[k] for k in ("set", "high_quality", "ratio", "transfer", "relit")} for r in talk
        ],
        "high_quality_strictly_better": (
            f"{sum(w[0] for w in lossy)} of {len(lossy)} points with PCAClusters >= 2 whose fast "
            f"error is > 1e-6 ({len(hq_wins) - len(lossy)} points are exact in both modes)"
        ),
        "high_quality_not_better": [
            {k: w[3][k] for k in ("set", "clusters", "weights", "transfer")}
            for w in lossy
            if not w[0]
        ],
    }


if __name__ == "__main__":
    main()
