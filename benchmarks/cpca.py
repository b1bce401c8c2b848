"""CPCA compression of the default scene's transfer: size against error, fast against high quality.

Run::

    .venv/bin/python benchmarks/cpca.py [BAKE_FOLDER] [--runs 3] [--large 1000000]
        [--sets statue.2,floor.0] [--plot docs/images/cpca.png]

``BAKE_FOLDER`` is a bake of ``scenes/default/hall.toml`` (``sushi_prt.bake(scene, out=...)``);
without it the scene is baked into ``build/cpca-hall`` first (reused when up to date).

For every transfer set chosen (default: all; ``--sets object.index,...``) and every point of the
grid ``PCAClusters`` × ``PCAWeightVectors`` (1, 4, 16, 64 × 1, 2, 4, 6, 7, where 4v ≤ C·n²), both
modes (``HighQualityCPCA(0)`` fast, ``(1)`` high quality) are compressed once each, and every
stored precision of that result (``Compressed.stored(weight_bits, table_bits)``: weights
float32, snorm16 or snorm8 after D3DX's normalisation, cluster tables float32 or float16; the
runtime's is 8/16) is measured:

- ``ratio``: raw float32 bytes / compressed bytes; compressed bytes count the per-sample weights
  at their stored precision (``weight_bits``) and cluster ids (uint8 up to 256 clusters) plus the
  cluster tables (means and bases, ``table_bits``) — what export writes;
- ``transfer``: relative RMS error of the transfer, ‖x̂ − x‖ / ‖x‖ over all samples and values;
- ``relit``: relative RMS error of the exit radiance L·T under the light group that lights the
  set's PRT index (``sushi_prt.runtime.relight.index_lighting``), over samples and RGB (the
  albedo and Fresnel factors applied at shading scale both sides alike and are left out), lit
  from the stored weights and tables (``Compressed.relight``), so quantisation is included;
- ``seconds``: wall time of the compression (float32), median of ``--runs`` runs.

Then the 1 M-sample timing: ``--large`` samples × 108 values (the statue's SHOrder(6)
Spectral(1) transfer tiled, each copy jittered by 1 % of its RMS, seeded), 16 clusters and
4·4 = 16 weights, fast and high quality, one run each, in the same process (goal: fast ≤ 60 s
on 2 cores, high quality within 5× of fast; ``high_quality_over_fast`` is that ratio, the
figure to compare across machines, and ``high_quality_over_fast_cpu`` the same ratio of process
CPU time, which other processes' load hardly moves: run with ``OPENBLAS_NUM_THREADS=1`` for a
CPU time free of BLAS threads spinning; ``load_average`` is recorded with it).

Goals reported (not enforced): at SHOrder(6) Spectral(1) the points ≥ 8× smaller with ≤ 1 %
relit error, and the best error at ≥ 8× and best ratio at ≤ 1 % per precision; the error at the
talk's ``PCAWeightVectors(7)`` (every PCAClusters); high quality strictly below fast at equal
size (the same precision) for every PCAClusters ≥ 2.

Writes ``benchmarks/results/cpca.json`` (with the bake's set shapes), prints a table, and with
``--plot`` draws relit error against compression ratio: the SHOrder(6) Spectral(1) statue at
every precision, and every set at the runtime's precision, fast against high quality.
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
from sushi_prt.runtime.cpca import RUNTIME_TABLE_BITS, RUNTIME_WEIGHT_BITS, cpca
from sushi_prt.runtime.relight import index_lighting
from sushi_prt.sh.transfer import exit_radiance

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
SCENE = ROOT / "scenes" / "default" / "hall.toml"
CLUSTERS = (1, 4, 16, 64)
VECTORS = (1, 2, 4, 6, 7)
PRECISIONS = ((32, 32), (16, 32), (16, 16), (8, 32), (8, 16))  # (weight_bits, table_bits)
RUNTIME = (RUNTIME_WEIGHT_BITS, RUNTIME_TABLE_BITS)


def relative_rms(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def measure(transfer, lighting, clusters, weights, high_quality, runs) -> list[dict]:
    """One row per stored precision of one compression (timed over ``runs``)."""
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        packed = cpca(transfer, clusters, weights, high_quality, seed=0)
        times.append(time.perf_counter() - start)
    reference = exit_radiance(transfer, lighting)
    rows = []
    for weight_bits, table_bits in PRECISIONS:
        stored = packed.stored(weight_bits, table_bits)
        rows.append(
            {
                "clusters": clusters,
                "weights": weights,
                "high_quality": high_quality,
                "weight_bits": weight_bits,
                "table_bits": table_bits,
                "bytes": stored.nbytes,
                "raw_bytes": stored.raw_nbytes,
                "ratio": stored.raw_nbytes / stored.nbytes,
                "transfer": relative_rms(stored.reconstruct(), transfer),
                "relit": relative_rms(stored.relight(lighting), reference),
                "seconds": statistics.median(times),
            }
        )
    return rows


def large_timing(statue: np.ndarray, samples: int) -> dict:
    rng = np.random.default_rng(0)
    flat = statue.reshape(len(statue), -1)
    copies = -(-samples // len(flat))
    scale = 0.01 * float(np.sqrt(np.mean(flat.astype(np.float64) ** 2)))
    data = np.tile(flat, (copies, 1))[:samples]
    data = (data + rng.normal(scale=scale, size=data.shape).astype(np.float32)).astype(np.float32)
    out = {"samples": samples, "values": int(data.shape[1]), "clusters": 16, "weights": 16}
    for mode, hq in (("fast", False), ("high_quality", True)):
        start, cpu = time.perf_counter(), time.process_time()
        packed = cpca(data, 16, 16, hq, seed=0)
        out[f"{mode}_seconds"] = time.perf_counter() - start
        out[f"{mode}_cpu_seconds"] = time.process_time() - cpu  # all threads: robust to load
        out[f"{mode}_transfer"] = packed.rms_error(data)
        start = time.perf_counter()
        stored = packed.stored(*RUNTIME)
        out[f"{mode}_stored_seconds"] = time.perf_counter() - start
        out[f"{mode}_stored_transfer"] = stored.rms_error(data)
    out["high_quality_over_fast"] = out["high_quality_seconds"] / out["fast_seconds"]
    out["high_quality_over_fast_cpu"] = out["high_quality_cpu_seconds"] / out["fast_cpu_seconds"]
    out["load_average"] = os.getloadavg()  # other processes on the machine during the timing
    return out


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 5), layout="constrained")
    left, right = fig.subplots(1, 2, sharey=True)
    statue = [r for r in rows if r["set"] == "statue.2"]
    for (bits, tables), colour in zip(PRECISIONS, ("C0", "C1", "C2", "C3", "C4"), strict=True):
        for hq, marker in ((False, "o"), (True, "^")):
            pts = sorted(
                (r["ratio"], r["relit"])
                for r in statue
                if (r["weight_bits"], r["table_bits"], r["high_quality"]) == (bits, tables, hq)
            )
            if pts:
                label = f"weights {bits} bit, tables {tables} bit, {'HQ' if hq else 'fast'}"
                left.plot(
                    *zip(*pts, strict=True),
                    marker=marker,
                    color=colour,
                    linestyle="none",
                    fillstyle="full" if hq else "none",
                    label=label,
                )
    shape = statue[0]["shape"] if statue else "?"
    left.set_title(f"statue {tuple(shape)}: every stored precision")
    objects = sorted({name.rsplit(".", 1)[0] for name, _ in _by_set(rows)})
    colours = {obj: f"C{k % 10}" for k, obj in enumerate(objects)}  # one colour per object
    labelled = set()
    for (name, shape), group in _by_set(rows).items():
        obj = name.rsplit(".", 1)[0]
        for hq, marker in ((False, "o"), (True, "^")):
            pts = sorted(
                (r["ratio"], r["relit"])
                for r in group
                if r["high_quality"] == hq and (r["weight_bits"], r["table_bits"]) == RUNTIME
            )
            label = f"{obj} {tuple(shape[1:])} {'HQ' if hq else 'fast'}"
            right.plot(
                *zip(*pts, strict=True),
                marker=marker,
                color=colours[obj],
                fillstyle="full" if hq else "none",
                linestyle="none",
                label=None if (obj, hq) in labelled else label,
            )
            labelled.add((obj, hq))
    right.set_title(f"every set, runtime precision (weights {RUNTIME[0]}, tables {RUNTIME[1]} bit)")
    for ax in (left, right):
        ax.axhline(0.01, color="grey", linewidth=0.8, linestyle="--")
        ax.axvline(8.0, color="grey", linewidth=0.8, linestyle="--")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("compression ratio (raw float32 / stored bytes)")
        ax.legend(fontsize=6)
    left.set_ylabel("relative RMS error of relit radiance")
    fig.suptitle("CPCA of the default scene's transfer (PCAClusters × PCAWeightVectors grid)")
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
                    for row in measure(transfer, lighting, clusters, 4 * v, hq, args.runs):
                        row.update(set=f"{name}.{index}", shape=list(transfer.shape))
                        rows.append(row)
                        print(
                            f"{name}.{index:<2} {str(tuple(transfer.shape)):>15} k={clusters:<3}"
                            f" v={v} {'HQ  ' if hq else 'fast'}"
                            f" w{row['weight_bits']:<2}/t{row['table_bits']:<2}"
                            f" ratio {row['ratio']:6.2f}  transfer {row['transfer']:.4f}"
                            f"  relit {row['relit']:.5f}  {row['seconds']:.3f} s",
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
        "bake": {
            "folder": str(args.bake or ROOT / "build" / "cpca-hall"),
            "sets": {f"{n}.{i}": list(ts.transfer.shape) for (n, i), ts in result.sets.items()},
        },
        "runtime_precision": {"weight_bits": RUNTIME[0], "table_bits": RUNTIME[1]},
        "rows": rows,
        "goals": goals,
        "large": large,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=2))
    print(json.dumps(goals, indent=2))
    if args.plot:
        plot(rows, Path(args.plot))


_KEYS = ("set", "clusters", "weights", "high_quality", "weight_bits", "table_bits")


def _goals(rows: list[dict]) -> dict:
    big = [r for r in rows if r["shape"][1:] == [3, 36]]
    meets = [r for r in big if r["ratio"] >= 8.0 and r["relit"] <= 0.01]
    talk = [r for r in big if r["weights"] == 28]
    best = {}
    for bits in PRECISIONS:
        group = [r for r in big if (r["weight_bits"], r["table_bits"]) == bits]
        small = [r for r in group if r["ratio"] >= 8.0]
        good = [r for r in group if r["relit"] <= 0.01]
        best[f"weights{bits[0]}_tables{bits[1]}"] = {
            "lowest_relit_at_8x": (
                {k: r[k] for k in (*_KEYS, "ratio", "relit")}
                if (r := min(small, key=lambda r: r["relit"], default=None))
                else None
            ),
            "highest_ratio_at_1pct": (
                {k: r[k] for k in (*_KEYS, "ratio", "relit")}
                if (r := max(good, key=lambda r: r["ratio"], default=None))
                else None
            ),
        }
    hq_wins = []
    for r in rows:
        if r["high_quality"] or r["clusters"] < 2:
            continue
        same = ("set", "clusters", "weights", "weight_bits", "table_bits")
        (hq,) = [h for h in rows if h["high_quality"] and all(h[k] == r[k] for k in same)]
        assert hq["bytes"] == r["bytes"]
        hq_wins.append((hq["transfer"] < r["transfer"], r["transfer"] < 1e-6, r["set"], r))
    lossy = [w for w in hq_wins if not w[1]]
    return {
        "order6_spectral_8x_at_1pct": [
            {k: r[k] for k in (*_KEYS, "ratio", "relit")} for r in meets
        ],
        "order6_spectral_best": best,
        "talk_PCAWeightVectors7": [
            {k: r[k] for k in (*_KEYS, "ratio", "transfer", "relit")} for r in talk
        ],
        "high_quality_strictly_better": (
            f"{sum(w[0] for w in lossy)} of {len(lossy)} points with PCAClusters >= 2 whose fast "
            f"error is > 1e-6 ({len(hq_wins) - len(lossy)} points are exact in both modes)"
        ),
        # per stored precision: HQ better / lossy points, and the largest fast transfer error
        # among the others (ties: HQ returns the fast result where its error is rounding noise;
        # quantised, where the quantisation error exceeds what HQ gains)
        "high_quality_strictly_better_by_precision": {
            f"weights{bits[0]}_tables{bits[1]}": {
                "better": sum(w[0] for w in lossy if _bits(w[3]) == bits),
                "points": sum(1 for w in lossy if _bits(w[3]) == bits),
                "largest_fast_error_not_better": max(
                    (w[3]["transfer"] for w in lossy if _bits(w[3]) == bits and not w[0]),
                    default=None,
                ),
            }
            for bits in PRECISIONS
        },
        "high_quality_not_better": [
            {k: w[3][k] for k in (*_KEYS[:3], *_KEYS[4:], "transfer")} for w in lossy if not w[0]
        ],
    }


def _bits(row: dict) -> tuple[int, int]:
    return row["weight_bits"], row["table_bits"]


if __name__ == "__main__":
    main()
