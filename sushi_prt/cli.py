"""``sushi-prt``: the command-line front end over the library.

Subcommands and their options::

    sushi-prt [-v] bake SCENE.toml --out DIR [--seed N] [--no-progress] [--no-reuse]
                       [--farm ray[://HOST:PORT]]
        first pass: simulate transfer and save it (reusing an earlier bake's unchanged
        simulations in DIR unless --no-reuse); --farm runs the units on a Ray cluster
        (sushi_prt.baking.farm: 'ray' a local instance or $RAY_ADDRESS, ray://HOST:PORT a
        cluster's client address; the farm extra), the results written here as locally
    sushi-prt [-v] export SCENE.toml BAKE_DIR [--out DIR] [--no-progress]
        second pass: texel targets and runtime meshes (default DIR: BAKE_DIR/export)
    sushi-prt [-v] relight SCENE.toml BAKE_DIR [--out DIR]
        light the bake with the scene's light groups, write PLYs and preview.png
        (default DIR: BAKE_DIR/relit)
    sushi-prt [-v] report SCENE.toml --out DIR [--bake BAKE_DIR] [--spp N] [--rays N] [--seed N]
              [--no-progress]
        PRT against Mitsuba's path tracer: report.html, EXR images, summary.json (without
        --bake it bakes first; --spp: reference samples per pixel, default 512; --rays: rays
        per pixel of the per-pixel PRT image, default the largest receiver's Rays)
    sushi-prt [-v] fit SCENE.toml --object NAME --out DIR [--index N]
              [--target IMAGE | --target-model sushi-prt|volpath] [--model dipole|walk]
              [--truth MATERIAL | --truth-scattering R,G,B --truth-absorption R,G,B]
              [--start MATERIAL | --start-scattering R,G,B --start-absorption R,G,B]
              [--iterations N] [--walks N] [--resolution W H] [--spp N] [--seed N]
              [--no-progress]
        fit an SSS(1) receiver's σs' and σa to a target image (an EXR/PNG at the camera's
        resolution, or rendered by sushi-prt's own model, the default, or by volpath at --spp,
        default 256); --model: what is fitted, the dipole (default; Adam then
        Levenberg–Marquardt, --iterations Adam steps, default 100) or per-pixel random walks
        (--walks per pixel and channel, default 64; Nelder–Mead per channel, with the dipole
        fitted beside it and both printed side by side); the truth defaults to the object's
        own material, the start to 2σs' and σa/2 of the truth; writes fit.json, loss.png (the
        dipole) and target/start/fitted images (sushi_prt.fit)
    sushi-prt [-v] demo [--out DIR] [--seed N]
        bake, export and relight the default scene (default DIR: build/hall)
    sushi-prt [-v] view BAKE_OR_EXPORT_DIR [--port N] [--scene SCENE.toml]
              [--snapshot OUT.png [--width W --height H] [--rotate DEG] [--sun-elevation DEG]
               [--group NAME=SCALE ...] [--blend OBJECT:A:B@W ...] [--time T] [--exposure E]]
        serve the WebGL viewer of the runtime scene (export's scene.glb) on 127.0.0.1 and
        print its URL, until Ctrl-C; with --snapshot render one frame in headless Chromium
        instead: OUT.png (tone-mapped as relight's preview) and OUT.exr (linear); --scene
        gives the camera (the scene file's [camera]; default the page's own)

``report``, ``fit`` and ``export`` show their progress on stderr (unless --no-progress): a bar
per stage with its ETA on a terminal, otherwise lines (a stage's start, each quarter with its
ETA, its end). ``-v`` logs progress details. Errors of the input (header, scene, mesh) print
one located message and exit with status 2; options that are parsed but not implemented yet
exit with status 3.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from . import BakeResult, Camera, Scene, bake
from .base.errors import InputError, NotSupportedYetError, SushiPrtError
from .validate.report import ReferenceSettings

DEFAULT_SCENE = Path(__file__).resolve().parents[1] / "scenes" / "default" / "hall.toml"

log = logging.getLogger("sushi_prt")
_LINE_SECONDS = 15.0  # progress lines (not a terminal): at least one per this many seconds


def _progress_bar(enabled: bool):
    if not enabled:
        return None, lambda: None
    from tqdm import tqdm

    bar = tqdm(total=0, unit="pt", desc="simulating", leave=False, dynamic_ncols=True)

    def update(done: int, total: int) -> None:
        bar.total = total
        bar.n = done
        bar.refresh()

    return update, bar.close


def _stage_progress(enabled: bool):
    """``(progress, close)`` for the library's ``progress(stage, done, total)`` callbacks
    (:data:`sushi_prt.validate.report.StageProgress`): on a terminal a bar per stage with its
    ETA on stderr; otherwise (a pipe, a CI log) lines on stderr — a stage's start, each
    quarter with its ETA (and at least every ``_LINE_SECONDS`` of a long stage), its end with
    the seconds it took. Disabled: ``(None, no-op)``."""
    if not enabled:
        return None, lambda: None
    if sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=0, leave=False, dynamic_ncols=True)
        current = [None]

        def update(stage: str, done: int, total: int) -> None:
            if stage != current[0]:
                current[0] = stage
                bar.reset(total=total)
                bar.set_description(stage, refresh=False)
            bar.total = total
            bar.n = done
            bar.refresh()

        return update, bar.close

    state = {"stage": None, "start": 0.0, "quarter": 0, "last": 0.0}

    def line(text: str) -> None:
        print(f"sushi-prt: {text}", file=sys.stderr, flush=True)

    def update(stage: str, done: int, total: int) -> None:
        now = time.perf_counter()
        if stage != state["stage"]:  # its first call may come after some work
            state.update(stage=stage, start=now, quarter=4 * done // total if total > 0 else 0)
            state["last"] = now
            line(f"{stage}: {done}/{total}")
        elapsed = now - state["start"]
        if total > 0 and done >= total:
            if state["quarter"] < 4:
                line(f"{stage}: {done}/{total} done in {elapsed:.1f} s")
            state["quarter"] = 4
            return
        quarter = 4 * done // total if total > 0 else 0
        due = now - state["last"] >= _LINE_SECONDS  # a long stage is never silent
        if 0 < done and (quarter > state["quarter"] or due):
            state["quarter"] = max(quarter, state["quarter"])
            state["last"] = now
            eta = elapsed * (total - done) / done
            line(f"{stage}: {done}/{total}, ETA {eta:.0f} s")

    return update, lambda: None


def _bake(
    scene_path: Path,
    out: Path,
    seed: int,
    progress: bool,
    reuse: bool = True,
    farm: str | None = None,
) -> BakeResult:
    scene = Scene.load(scene_path)
    executor = None
    if farm is not None:
        from .baking.farm import executor_for

        executor = executor_for(farm)  # connects (or starts a local instance) before any work
    update, close = _progress_bar(progress)
    start = time.perf_counter()
    try:
        result = bake(scene, out=out, seed=seed, progress=update, reuse=reuse, executor=executor)
    finally:
        close()
        if executor is not None:
            executor.close()
    seconds = time.perf_counter() - start
    rays = sum(ts.meta["stats"]["rays_traced"] for ts in result.sets.values())
    if result.reused:
        print(f"reused the unchanged simulations of PRT indices {result.reused} from {out}")
    if result.units.get("resumed"):
        print(
            f"resumed an interrupted bake: {result.units['resumed']} of "
            f"{result.units['total']} units loaded from {out / 'units'}, "
            f"{result.units['computed']} computed"
        )
    print(
        f"baked {len(result.sets)} transfer sets of {scene.name!r} in {seconds:.2f} s "
        f"({rays / 1e6:.1f} M rays) -> {out}"
    )
    for (name, index), ts in sorted(result.sets.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        stats = ts.meta["stats"]
        print(
            f"  PRT {index}  {name:<20} {ts.meta['header']:<60} "
            f"{stats['points']:>6} pts  {stats['analytic_points']:>6} analytic"
        )
    return result


def _export(scene_path: Path, bake_dir: Path, out: Path, progress: bool = False) -> None:
    from .runtime.export import export

    scene = Scene.load(scene_path)
    update, close = _stage_progress(progress)
    try:
        manifest = export(scene, BakeResult.load(bake_dir), out, progress=update)
    finally:
        close()
    textures = sum(len(t["files"]) for t in manifest["texel_targets"])
    print(f"exported {len(manifest['vertex'])} vertex sets and {textures} texel targets -> {out}")
    for item in manifest["resampled"]:
        report = item["report"]
        print(
            f"  {item['object']} PRT {item['prt_index']}: resampled onto the runtime mesh, "
            f"round-trip relative RMS {report['round_trip_rms']:.3g}, "
            f"max distance {report['relative_distance_max']:.3g} of the bbox diagonal"
        )


def _report(
    scene_path: Path,
    out: Path,
    bake_dir: Path | None,
    spp: int,
    rays: int | None,
    seed: int,
    progress: bool = False,
    reference: ReferenceSettings | None = None,
    max_pixels: int | None = 64_000,
) -> None:
    from .validate.report import make_report

    scene = Scene.load(scene_path)
    result = BakeResult.load(bake_dir) if bake_dir else None
    update, close = _stage_progress(progress)
    try:
        summary = make_report(
            scene,
            out,
            result=result,
            spp=spp,
            rays=rays,
            seed=seed,
            progress=update,
            reference=reference,
            max_pixels=max_pixels,
        )
    finally:
        close()
    for index, entry in summary["indices"].items():
        m = entry["metrics"]
        per_pixel = (
            "n/a" if m["per_pixel"] is None else f"{m['per_pixel'].get('relative_rmse', 0):.4f}"
        )
        print(
            f"  PRT {index} ({m['reference']}): relative RMSE per-pixel {per_pixel}, "
            f"baked {m['baked'].get('relative_rmse', 0):.4f}; "
            f"reference noise {m['reference_noise_relative_rmse']:.4f}; "
            f"baked beyond the noise {m['baked_beyond_noise'] or 0:.4f}"
        )
    print(f"report -> {out / 'report.html'}")


def _fit(args) -> None:
    import dataclasses

    from .fitting.scene import fit

    scene = Scene.load(args.scene)
    camera = scene.camera or Camera()
    if args.resolution:
        camera = dataclasses.replace(camera, resolution=tuple(args.resolution))
    update, close = _stage_progress(not args.no_progress)
    try:
        summary = fit(
            scene,
            args.object,
            args.out,
            index=args.index,
            target=args.target,
            target_model=args.target_model,
            model=args.model,
            truth=_material_arg(args.truth, args.truth_scattering, args.truth_absorption, "truth"),
            start=_material_arg(args.start, args.start_scattering, args.start_absorption, "start"),
            camera=camera,
            seed=args.seed,
            spp=args.spp,
            iterations=args.iterations,
            walks=args.walks,
            progress=update,
        )
    finally:
        close()
    if "models" in summary:
        _print_comparison(summary)
        print(f"header: {summary['header']}")
        print(f"fit -> {args.out}")
        return
    print(
        f"fitted ({args.iterations} Adam steps + LM): loss {summary['loss_start']:.3g} -> "
        f"{summary['loss_final']:.3g}"
    )
    for key in ("sigma_s_prime", "sigma_a"):
        line = f"  {key:14s} " + " ".join(f"{x:.4g}" for x in summary["fitted"][key])
        if "relative_error" in summary:
            line += (
                "   (error " + " ".join(f"{x:+.2%}" for x in summary["relative_error"][key]) + ")"
            )
        print(line)
    print(f"header: {summary['header']}")
    print(f"fit -> {args.out}")


def _print_comparison(summary: dict) -> None:
    """The models of a comparison fit side by side: coefficients per channel (with their errors
    against a known truth), loss, image error and evaluations."""
    models = summary["models"]
    names = list(models)
    print(f"fitted by {summary['optimiser']}, models side by side on one target:")
    print(f"  {'':18s}" + "".join(f"{n:>26s}" for n in names))
    for key, label in (("sigma_s_prime", "σs' (mm⁻¹)"), ("sigma_a", "σa (mm⁻¹)")):
        for c, channel in enumerate("RGB"):
            row = f"  {label + ' ' + channel:18s}"
            for n in names:
                value = models[n]["fitted"][key][c]
                cell = f"{value:.4g}"
                if "relative_error" in models[n]:
                    cell += f" ({models[n]['relative_error'][key][c]:+.1%})"
                row += f"{cell:>26s}"
            print(row)
    rows = (
        ("loss", lambda m: f"{m['loss_start']:.3g} -> {m['loss_final']:.3g}"),
        ("image rel. RMSE", lambda m: f"{m['image_relative_rmse']:.4f}"),
        (
            "  noise removed",
            lambda m: (
                "n/a"
                if m["image_relative_rmse_noise_removed"] is None
                else f"{m['image_relative_rmse_noise_removed']:.4f}"
            ),
        ),
        ("evaluations", lambda m: f"{sum(m['evaluations'])} in {m['seconds']:.1f} s"),
    )
    for label, cell in rows:
        print(f"  {label:18s}" + "".join(f"{cell(models[n]):>26s}" for n in names))
    if summary.get("target_noise_relative_rmse") is not None:
        print(f"  target noise (relative RMSE): {summary['target_noise_relative_rmse']:.4f}")


def _material_arg(name, scattering, absorption, which: str):
    """``--WHICH NAME`` or ``--WHICH-scattering`` with ``--WHICH-absorption`` as the material
    argument of :func:`sushi_prt.fitting.scene.fit`; None when neither is given."""
    if name:
        return name
    if scattering or absorption:
        if not (scattering and absorption):
            raise InputError(
                f"give both --{which}-scattering and --{which}-absorption (r,g,b per mm)",
                field=f"--{which}-scattering",
            )
        return scattering, absorption
    return None


def _rgb(text: str) -> tuple[float, float, float]:
    values = tuple(float(x) for x in text.split(","))
    if len(values) == 1:
        values = values * 3
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"expected r,g,b, got {text!r}")
    return values


def _relight(
    scene_path: Path,
    bake_dir: Path,
    out: Path,
    blends: list[str] | None = None,
    at_time: float | None = None,
    rotate_deg: float = 0.0,
    groups: list[str] | None = None,
    rotate_groups: list[str] | None = None,
) -> None:
    from .runtime.blend import parse_blend
    from .runtime.relight import relight, write_outputs

    blend = dict(parse_blend(text) for text in blends or [])
    scales = dict(_group_scale(text) for text in groups or [])
    scene = Scene.load(scene_path)
    result = BakeResult.load(bake_dir)
    relit = relight(
        scene,
        result,
        blend=blend,
        time=at_time,
        rotate_deg=rotate_deg,
        group_scales=scales,
        rotate_groups=rotate_groups or None,
    )
    write_outputs(scene, relit, out)
    print(f"relit {len(relit)} objects -> {out} (preview: {out / 'preview.png'})")


def _group_scale(text: str) -> tuple[str, float]:
    """``"indoor=0.5"`` -> ``("indoor", 0.5)``; ``"indoor=off"`` is 0."""
    name, _, value = text.partition("=")
    try:
        scale = 0.0 if value.strip().lower() == "off" else float(value)
    except ValueError:
        scale = float("nan")
    if not name or not _ or not scale >= 0:
        raise InputError(
            f"cannot read light-group scale {text!r}",
            field="--group",
            expected="NAME=SCALE with SCALE >= 0 (0 or off: the group is off), e.g. indoor=0.5",
        )
    return name.strip(), scale


def _view(args) -> None:
    from .runtime.blend import parse_blend
    from .viewer.server import serve

    only = ("scene", "width", "height", "sun_elevation", "group", "blend", "time", "rotate_group")
    given = [f"--{k.replace('_', '-')}" for k in only if getattr(args, k) not in (None, [])]
    if args.snapshot is None and (given or args.rotate or args.exposure != 1.0):
        raise InputError(
            "these options are for one frame: add --snapshot OUT.png",
            field=", ".join(given) or "--rotate/--exposure",
        )
    if args.snapshot is None:
        server, url = serve(args.folder, port=args.port)
        print(f"serving the viewer of {args.folder} at {url} (Ctrl-C stops)", flush=True)
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            pass
        finally:
            server.shutdown()
            server.server_close()
        return
    from .viewer.snapshot import camera_state, snapshot

    camera = Scene.load(args.scene).camera if args.scene else None
    width, height = camera.resolution if camera else (640, 400)
    state: dict = {
        "rotateDeg": args.rotate,
        "rotateGroups": args.rotate_group or None,
        "groups": dict(_group_scale(text) for text in args.group or []),
        "blend": {name: list(key) for name, key in map(parse_blend, args.blend or [])},
        "exposure": args.exposure,
    }
    if args.sun_elevation is not None:
        state["sunElevationDeg"] = args.sun_elevation
    state["time"] = args.time or 0.0  # relight's default: the tracks at 0 s
    if camera is not None:
        state["camera"] = camera_state(camera)
    shot = snapshot(args.folder, args.snapshot, args.width or width, args.height or height, state)
    print(
        f"snapshot {shot['width']} × {shot['height']} ({shot['covered_pixels']} covered "
        f"pixels) -> {shot['png']} and {shot['exr']}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sushi-prt", description=__doc__.split("\n")[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    sub = parser.add_subparsers(dest="command", required=True)

    p_bake = sub.add_parser("bake", help="simulate transfer and save it")
    p_bake.add_argument("scene", type=Path)
    p_bake.add_argument("--out", type=Path, required=True, help="bake folder to write")
    p_bake.add_argument("--seed", type=int, default=0)
    p_bake.add_argument("--no-progress", action="store_true")
    p_bake.add_argument(
        "--no-reuse", action="store_true", help="simulate everything, ignoring an earlier bake"
    )
    p_bake.add_argument(
        "--farm",
        default=None,
        metavar="ray[://HOST:PORT]",
        help="run the units on a Ray cluster (its client address; 'ray': a local instance, or "
        "$RAY_ADDRESS); needs the farm extra: pip install 'sushi-prt[farm]'",
    )

    p_export = sub.add_parser("export", help="second pass: texel targets, runtime meshes")
    p_export.add_argument("scene", type=Path)
    p_export.add_argument("bake_dir", type=Path)
    p_export.add_argument("--out", type=Path, default=None, help="default: BAKE_DIR/export")
    p_export.add_argument("--no-progress", action="store_true")

    p_relight = sub.add_parser("relight", help="light a bake with the scene's light groups")
    p_relight.add_argument("scene", type=Path)
    p_relight.add_argument("bake_dir", type=Path)
    p_relight.add_argument("--out", type=Path, default=None, help="default: BAKE_DIR/relit")
    p_relight.add_argument(
        "--blend",
        action="append",
        metavar="OBJECT:A:B@W",
        help="blend keys A and B of OBJECT with weight W in [0, 1] (repeatable), e.g. "
        "statue:0:1@0.3; overrides the object's track",
    )
    p_relight.add_argument(
        "--time", type=float, default=None, help="seconds: evaluate the scene's blend tracks"
    )
    p_relight.add_argument(
        "--rotate",
        type=float,
        default=0.0,
        metavar="DEG",
        help="rotate the lighting by DEG about the vertical (counter-clockwise seen from above): "
        "every light group, or those --rotate-group names",
    )
    p_relight.add_argument(
        "--rotate-group",
        action="append",
        metavar="NAME",
        help="a light group --rotate turns (repeatable; default: every group), e.g. outdoor",
    )
    p_relight.add_argument(
        "--group",
        action="append",
        metavar="NAME=SCALE",
        help="scale a light group (0 or off turns it off; repeatable), e.g. indoor=off",
    )

    p_report = sub.add_parser("report", help="PRT against Mitsuba's path tracer: HTML report")
    p_report.add_argument("scene", type=Path)
    p_report.add_argument("--out", type=Path, required=True, help="report folder")
    p_report.add_argument("--bake", type=Path, default=None, help="a bake folder (default: bake)")
    p_report.add_argument("--spp", type=int, default=512, help="reference samples per pixel")
    p_report.add_argument(
        "--rays",
        type=int,
        default=None,
        help="rays per pixel of the per-pixel PRT image (default: the largest receiver's Rays)",
    )
    p_report.add_argument("--seed", type=int, default=0)
    p_report.add_argument(
        "--noise-floor",
        type=float,
        default=ReferenceSettings.noise_floor,
        help="stop a reference once its relative noise is at most this (0: run to --spp)",
    )
    p_report.add_argument(
        "--noise-fraction",
        type=float,
        default=ReferenceSettings.noise_fraction,
        help="... or at most this fraction of the PRT error beyond it (0: the floor alone)",
    )
    p_report.add_argument(
        "--sss-max-depth",
        type=int,
        default=ReferenceSettings.sss_max_depth,
        help="volpath's max_depth for SSS indices (-1: unbounded); the cut light is bounded",
    )
    p_report.add_argument(
        "--max-pixels",
        type=int,
        default=64_000,
        help="render at the camera's resolution divided by the smallest integer that gives at "
        "most this many pixels (0: the camera's resolution)",
    )
    p_report.add_argument(
        "--trace-all-pixels",
        action="store_true",
        help="trace every pixel of the references, not only those that see a receiver",
    )
    p_report.add_argument("--no-progress", action="store_true")

    p_fit = sub.add_parser("fit", help="fit an SSS receiver's coefficients to a target image")
    p_fit.add_argument("scene", type=Path)
    p_fit.add_argument("--object", required=True, help="the SSS(1) receiver to fit")
    p_fit.add_argument("--index", type=int, default=0, help="its PRT material index")
    p_fit.add_argument("--out", type=Path, required=True, help="folder for fit.json and images")
    p_fit.add_argument("--target", type=Path, default=None, help="target EXR/PNG (camera size)")
    p_fit.add_argument(
        "--target-model",
        choices=("sushi-prt", "volpath"),
        default="sushi-prt",
        help="without --target: render it with sushi-prt's dipole or Mitsuba's volpath",
    )
    p_fit.add_argument(
        "--model",
        choices=("dipole", "walk"),
        default="dipole",
        help="the model fitted: the dipole, or per-pixel random walks (reported beside the dipole)",
    )
    p_fit.add_argument("--truth", default=None, help="material of a rendered target (a name)")
    p_fit.add_argument("--truth-scattering", type=_rgb, default=None, help="σs' r,g,b (mm⁻¹)")
    p_fit.add_argument("--truth-absorption", type=_rgb, default=None, help="σa r,g,b (mm⁻¹)")
    p_fit.add_argument("--start", default=None, help="start material (default: 2σs', σa/2)")
    p_fit.add_argument("--start-scattering", type=_rgb, default=None)
    p_fit.add_argument("--start-absorption", type=_rgb, default=None)
    p_fit.add_argument("--iterations", type=int, default=100, help="Adam steps before LM")
    p_fit.add_argument("--walks", type=int, default=64, help="walks per pixel and channel")
    p_fit.add_argument("--resolution", type=int, nargs=2, default=None, metavar=("W", "H"))
    p_fit.add_argument("--spp", type=int, default=256, help="volpath target samples per pixel")
    p_fit.add_argument("--seed", type=int, default=0)
    p_fit.add_argument("--no-progress", action="store_true")

    p_demo = sub.add_parser("demo", help="bake and relight the bundled default scene")
    p_demo.add_argument("--out", type=Path, default=Path("build/hall"))
    p_demo.add_argument("--seed", type=int, default=0)

    p_view = sub.add_parser("view", help="serve the WebGL viewer, or render a snapshot")
    p_view.add_argument("folder", type=Path, metavar="BAKE_OR_EXPORT_DIR")
    p_view.add_argument("--port", type=int, default=0, help="default: any free port")
    p_view.add_argument("--scene", type=Path, default=None, help="scene file for the camera")
    p_view.add_argument(
        "--snapshot", type=Path, default=None, metavar="OUT.png", help="render one frame headless"
    )
    p_view.add_argument("--width", type=int, default=None, help="default: the camera's")
    p_view.add_argument("--height", type=int, default=None, help="default: the camera's")
    p_view.add_argument("--rotate", type=float, default=0.0, metavar="DEG", help="as relight's")
    p_view.add_argument(
        "--rotate-group", action="append", metavar="NAME", help="as relight's (repeatable)"
    )
    p_view.add_argument(
        "--sun-elevation",
        type=float,
        default=None,
        metavar="DEG",
        help="move the directional lights to this elevation, keeping their azimuth",
    )
    p_view.add_argument("--group", action="append", metavar="NAME=SCALE", help="as relight's")
    p_view.add_argument("--blend", action="append", metavar="OBJECT:A:B@W", help="as relight's")
    p_view.add_argument("--time", type=float, default=None, help="seconds, as relight's")
    p_view.add_argument("--exposure", type=float, default=1.0, help="PNG scale before sRGB")

    args = parser.parse_args(argv)
    if args.command == "report":  # checked before any work: a bad value exits 2 with its name
        if args.max_pixels < 0:
            parser.error(f"--max-pixels must be >= 0 (0: no limit), got {args.max_pixels}")
        try:
            reference = ReferenceSettings(
                noise_floor=args.noise_floor,
                noise_fraction=args.noise_fraction,
                sss_max_depth=args.sss_max_depth,
                traced_pixels="all" if args.trace_all_pixels else "receivers",
            )
        except ValueError as exc:
            parser.error(str(exc))
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
        force=True,
    )
    try:
        if args.command == "bake":
            _bake(
                args.scene,
                args.out,
                args.seed,
                not args.no_progress,
                reuse=not args.no_reuse,
                farm=args.farm,
            )
        elif args.command == "export":
            _export(
                args.scene,
                args.bake_dir,
                args.out or args.bake_dir / "export",
                progress=not args.no_progress,
            )
        elif args.command == "report":
            _report(
                args.scene,
                args.out,
                args.bake,
                args.spp,
                args.rays,
                args.seed,
                progress=not args.no_progress,
                reference=reference,
                max_pixels=args.max_pixels or None,
            )
        elif args.command == "fit":
            _fit(args)
        elif args.command == "view":
            _view(args)
        elif args.command == "relight":
            _relight(
                args.scene,
                args.bake_dir,
                args.out or args.bake_dir / "relit",
                args.blend,
                args.time,
                args.rotate,
                args.group,
                args.rotate_group,
            )
        else:
            _bake(DEFAULT_SCENE, args.out, args.seed, progress=sys.stderr.isatty())
            _export(DEFAULT_SCENE, args.out, args.out / "export")
            _relight(DEFAULT_SCENE, args.out, args.out / "relit")
    except InputError as exc:
        print(f"sushi-prt: error: {exc}", file=sys.stderr)
        return 2
    except NotSupportedYetError as exc:
        print(f"sushi-prt: not supported yet: {exc}", file=sys.stderr)
        return 3
    except SushiPrtError as exc:
        print(f"sushi-prt: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
