"""BC3 (DXT5) of PRT texel targets: the error per texture and in the relit image, per policy.

Run::

    .venv/bin/python benchmarks/bc3.py [--scene scenes/default/hall.toml] [--object floor]
                                       [--index 0] [--bake build/bc3-bench] [--repeats 3]

Bakes the scene into ``--bake`` (reused when unchanged), takes ``--object``'s texel-target set of
PRT ``--index`` and compresses every one of its targets as the second pass does
(:mod:`sushi_prt.runtime.bc3`: the dilated image, per-channel scale and bias, etcpak's BC3,
decoded with texture2ddecoder). Per texture it reports the coefficients it holds, the RMS and max
abs error of the decoded texture against the float transfer over the covered texels (all four
channels), the RMS relative to the RMS of the texture's values, and the part of the error that
8-bit scale and bias alone cause (no BC3). For the relit error, each policy's decoded transfer
(compressed targets decoded, the others float) is lit with the light group of the index
(:func:`sushi_prt.runtime.relight.index_lighting`): relative RMS of L·T over the covered texels,
``‖L·T_bc3 − L·T‖ / ‖L·T‖`` (RGB, before any run-time albedo), against the float transfer. The
policies are ``none``, ``alternate`` (targets 0, 2, 4, …), ``odd`` (1, 3, 5, …: the other half),
``all``, and each target alone; each with the encoding export uses (G and B oriented,
:func:`sushi_prt.runtime.bc3.compress_image`) and without the orientation ("plain": bias = min,
scale = max − min for every channel). Sizes: float32 EXR on disk (as exported), raw float32
and 8-bit RGBA (W·H·16 and W·H·4 bytes per texture) and the BC3 DDS (W·H bytes + 128-byte
header).
Encoding time: median of ``--repeats`` runs of the compression of all targets.

Prints the tables and writes ``benchmarks/results/bc3.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

import sushi_prt
from sushi_prt.runtime import bc3
from sushi_prt.runtime.export import texel_samples_of
from sushi_prt.runtime.relight import index_lighting
from sushi_prt.sh.transfer import exit_radiance
from sushi_prt.surface import texel

RESULTS = Path(__file__).parent / "results" / "bc3.json"


def coefficient_label(k: int, n2: int, channels: int) -> str:
    """``R l0`` style label of flat coefficient ``k = c · n² + i`` (index i = l² + l + m)."""
    if k >= channels * n2:
        return "pad"
    c, i = divmod(k, n2)
    l = int(np.floor(np.sqrt(i)))
    return f"{'RGB'[c] if channels == 3 else 'Y'}{i}(l{l})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="scenes/default/hall.toml")
    parser.add_argument("--object", default="floor")
    parser.add_argument("--index", type=int, default=0)
    parser.add_argument("--bake", default="build/bc3-bench")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    scene = sushi_prt.Scene.load(args.scene)
    result = sushi_prt.bake(scene, out=args.bake, seed=0)
    ts = result.sets[(args.object, args.index)]
    settings = ts.meta["settings"]
    names, dilation = list(settings["tex_targets"]), settings["dilation"]
    samples = texel_samples_of(ts)
    width, height = samples.resolution
    n_texels, channels, n2 = ts.transfer.shape
    images = texel.pack_channels(ts.transfer, samples)
    covered = samples.coverage

    # compress every target as export does (and without the orientation); time the whole set
    def compress_all(orient: bool) -> list[bc3.Bc3Texture]:
        out = []
        for image in images:
            pixels, valid = _dilated(image, covered, dilation)
            out.append(bc3.compress_image(pixels, valid, orient=orient))
        return out

    times: dict[bool, list[float]] = {True: [], False: []}
    encoded: dict[bool, list[bc3.Bc3Texture]] = {}
    for _ in range(args.repeats):
        for orient in (False, True):
            start = time.perf_counter()
            encoded[orient] = compress_all(orient)
            times[orient].append(time.perf_counter() - start)
    textures = encoded[True]
    decoded = [t.decode() for t in textures]
    decoded_plain = [t.decode() for t in encoded[False]]

    with tempfile.TemporaryDirectory() as tmp:
        exr_paths = texel.write_targets(tmp, names, images, dilation, coverage=covered)
        exr_bytes = [p.stat().st_size for p in exr_paths]
        bc3.write_bc3(Path(tmp) / "t.dds", textures[0])
        dds_bytes = (Path(tmp) / "t.dds").stat().st_size

    per_texture = []
    for j, (name, image, tex, dec) in enumerate(zip(names, images, textures, decoded, strict=True)):
        err = bc3.texture_error(dec, image, covered)
        err_plain = bc3.texture_error(decoded_plain[j], image, covered)
        values = np.asarray(image, np.float64)[covered]
        quantized = bc3.dequantize(*bc3.quantize(*_dilated(image, covered, dilation)))
        per_texture.append(
            {
                "target": name,
                "coefficients": [coefficient_label(4 * j + q, n2, channels) for q in range(4)],
                "rms": err["rms"],
                "max_abs": err["max_abs"],
                "rms_relative": err["rms"] / float(np.sqrt(np.mean(values**2))),
                "rms_per_channel": err["rms_per_channel"],
                "rms_8bit_only": bc3.texture_error(quantized, image, covered)["rms"],
                "rms_without_orientation": err_plain["rms"],
                "max_abs_without_orientation": err_plain["max_abs"],
                "scale": [float(v) for v in tex.scale],
                "bias": [float(v) for v in tex.bias],
                "exr_bytes": exr_bytes[j],
            }
        )

    signal = index_lighting(scene, args.index, int(round(np.sqrt(n2))))
    reference = exit_radiance(ts.transfer.astype(np.float64), signal)
    norm = float(np.sqrt(np.mean(reference**2)))

    def relit_error(chosen: set[int], source=decoded) -> float:
        parts = [
            texel.image_to_samples(source[j] if j in chosen else images[j], samples)
            for j in range(len(images))
        ]
        flat = np.concatenate(parts, axis=1)[:, : channels * n2]
        transfer = flat.reshape(n_texels, channels, n2).astype(np.float64)
        diff = exit_radiance(transfer, signal) - reference
        return float(np.sqrt(np.mean(diff**2))) / norm

    count = len(names)
    policies = {
        "none": set(),
        "alternate": set(range(0, count, 2)),
        "odd": set(range(1, count, 2)),
        "all": set(range(count)),
    }
    per_policy = []
    for policy, chosen in policies.items():
        size = sum(dds_bytes if j in chosen else exr_bytes[j] for j in range(count))
        per_policy.append(
            {
                "policy": policy,
                "targets": [names[j] for j in sorted(chosen)],
                "relit_relative_rms": relit_error(chosen),
                "relit_relative_rms_without_orientation": relit_error(chosen, decoded_plain),
                "bytes": size,
                "bytes_vs_all_exr": size / sum(exr_bytes),
            }
        )
    single = {names[j]: relit_error({j}) for j in range(count)}
    single_plain = {names[j]: relit_error({j}, decoded_plain) for j in range(count)}

    texels = width * height
    summary = {
        "scene": args.scene,
        "object": args.object,
        "prt_index": args.index,
        "resolution": [width, height],
        "covered_texels": int(covered.sum()),
        "sh_order": int(round(np.sqrt(n2))),
        "channels": channels,
        "dilation": dilation,
        "per_texture": per_texture,
        "per_policy": per_policy,
        "relit_relative_rms_single_target": single,
        "relit_relative_rms_single_target_without_orientation": single_plain,
        "bytes_per_texture": {
            "exr_float32_on_disk_median": int(statistics.median(exr_bytes)),
            "raw_float32": texels * 16,
            "raw_8bit_rgba": texels * 4,
            "bc3_dds": dds_bytes,
        },
        "encode_seconds_all_targets_median": statistics.median(times[True]),
        "encode_seconds_all_targets_median_without_orientation": statistics.median(times[False]),
        "repeats": args.repeats,
        "machine": platform.platform(),
        "versions": {
            "etcpak": _version("etcpak"),
            "texture2ddecoder": _version("texture2ddecoder"),
        },
    }

    print(f"{args.object} / PRT {args.index}: {width}x{height}, {int(covered.sum())} texels")
    print("errors against the float transfer over covered texels; 'plain' = without orientation")
    print(
        f"{'target':<12} {'coefficients':<30} {'RMS':>9} {'max abs':>9} {'RMS rel':>8} "
        f"{'relit':>7} | {'plain RMS':>9} {'max abs':>9} {'relit':>7} | {'8-bit RMS':>9}"
    )
    for row in per_texture:
        name = row["target"]
        print(
            f"{name:<12} {' '.join(row['coefficients']):<30} {row['rms']:9.2e} "
            f"{row['max_abs']:9.2e} {row['rms_relative']:8.2%} {single[name]:7.2%} | "
            f"{row['rms_without_orientation']:9.2e} {row['max_abs_without_orientation']:9.2e} "
            f"{single_plain[name]:7.2%} | {row['rms_8bit_only']:9.2e}"
        )
    print("('relit': relative RMS of L.T with that target alone compressed)")
    print()
    print(
        f"{'policy':<10} {'relit rel. RMS':>15} {'plain':>7} {'bytes':>10} {'vs EXR':>7}  targets"
    )
    for row in per_policy:
        print(
            f"{row['policy']:<10} {row['relit_relative_rms']:15.3%} "
            f"{row['relit_relative_rms_without_orientation']:7.2%} {row['bytes']:10d} "
            f"{row['bytes_vs_all_exr']:7.1%}  {', '.join(row['targets']) or '-'}"
        )
    sizes = summary["bytes_per_texture"]
    print()
    print(
        f"bytes per texture: float32 EXR on disk {sizes['exr_float32_on_disk_median']}, "
        f"raw float32 {sizes['raw_float32']}, 8-bit RGBA {sizes['raw_8bit_rgba']}, "
        f"BC3 DDS {sizes['bc3_dds']}; encoding all {count} targets "
        f"{summary['encode_seconds_all_targets_median'] * 1e3:.0f} ms "
        f"({summary['encode_seconds_all_targets_median_without_orientation'] * 1e3:.0f} ms "
        f"plain), median of {args.repeats}"
    )
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(summary, indent=2))
    print(f"wrote {RESULTS}")


def _dilated(image, covered, dilation):
    return texel.dilate(image, covered, dilation) if dilation else (image, covered)


def _version(name: str) -> str:
    from importlib.metadata import version

    return version(name)


if __name__ == "__main__":
    main()
