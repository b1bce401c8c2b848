"""Render the README's images of the default scene: outdoor light only, indoor only, and both.

The talk's "Results of Outdoor Illumination Only", "... Indoor Illumination Only" and
"Outdoor + Indoor Illumination", for ``scenes/default/hall.toml``: the scene is relit
(:func:`sushi_prt.runtime.relight.relight`) three times and rendered through its camera
(:func:`sushi_prt.runtime.relight.render_preview`). A light group is turned off as
``sushi-prt relight --group NAME=off`` does it (``group_scales={NAME: 0}``: its indices are
still lit, by zero), so every receiver is drawn in all three images. Where no object covers a
pixel (the skylights, the open front), the environment maps of the groups that are on show
through, as the camera would see the sky. Run from the repository root::

    .venv/bin/python scripts/render_readme_images.py [BAKE_DIR] [--out docs/images]
        [--time 0.0] [--spp 16]

Without ``BAKE_DIR`` the scene is baked into ``build/readme-hall`` first (reused when up to
date). ``--time`` is the tracks' time in seconds (the statue's and the banners' blend
positions); at 0 both are at key 0 (the full-scale statue, the banners at rest). Writes
``hall_outdoor.png``, ``hall_indoor.png`` and ``hall_combined.png``; progress goes to stderr.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import sushi_prt
from sushi_prt.baking.preprocess import BakeResult
from sushi_prt.base.backend import mitsuba
from sushi_prt.base.imageio import write_png
from sushi_prt.base.mitsuba_scene import sensor_dict
from sushi_prt.runtime.relight import Relit, relight, render_preview

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "default" / "hall.toml"
IMAGES = {  # file name -> the light groups kept on
    "hall_outdoor.png": ("outdoor",),
    "hall_indoor.png": ("indoor",),
    "hall_combined.png": ("outdoor", "indoor"),
}


def off_groups(scene: sushi_prt.Scene, keep: tuple[str, ...]) -> dict[str, float]:
    """relight's ``group_scales`` that turn off every light group not in ``keep``."""
    names = {group.name for group in scene.light_groups}
    unknown = set(keep) - names
    if unknown:
        raise SystemExit(f"the scene has no light group {sorted(unknown)} (it has {sorted(names)})")
    return {name: 0.0 for name in names - set(keep)}


def coverage(scene: sushi_prt.Scene, relit: dict[str, Relit], spp: int) -> np.ndarray:
    """``(H, W, 1)``: the fraction of each pixel the drawn objects cover (their front faces),
    rendered as :func:`render_preview` renders them, every object emitting radiance 1."""
    ones = {
        name: Relit(
            np.ones_like(lit.vertex),
            None if lit.image is None else np.ones_like(lit.image),
            lit.layout,
            lit.mesh,
        )
        for name, lit in relit.items()
    }
    with tempfile.TemporaryDirectory() as tmp:
        image = render_preview(scene, ones, Path(tmp) / "coverage.png", spp=spp)
    return np.clip(image[..., :1], 0.0, 1.0)


def sky(scene: sushi_prt.Scene, keep: tuple[str, ...], spp: int) -> np.ndarray:
    """``(H, W, 3)``: the environment lights of the groups in ``keep`` seen through the
    scene's camera (Mitsuba's ``envmap``, the scene files' lat-long convention)."""
    mi = mitsuba()
    width, height = scene.camera.resolution
    image = np.zeros((height, width, 3))
    for group in scene.light_groups:
        if group.name not in keep:
            continue
        for light in group.lights:
            if light["type"] != "environment":
                continue
            desc = {
                "type": "scene",
                "integrator": {"type": "path", "max_depth": 1},
                "sensor": sensor_dict(mi, scene.camera, spp),
                "sky": {
                    "type": "envmap",
                    "filename": str(Path(group.base_dir) / light["file"]),
                    "scale": float(light.get("intensity", 1.0)),
                },
            }
            image += np.asarray(mi.render(mi.load_dict(desc)))[..., :3]
    return image


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


class BakeProgress:
    """The bake's ``progress(done, total)``: a line on stderr at every further tenth."""

    def __init__(self):
        self.shown = -1

    def __call__(self, done: int, total: int) -> None:
        tenth = 10 * done // max(total, 1)
        if tenth > self.shown:
            self.shown = tenth
            log(f"  simulated {done} of {total} points")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("bake", nargs="?", type=Path, help="a bake folder of the default scene")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "images")
    parser.add_argument("--time", type=float, default=0.0, help="tracks' time, seconds")
    parser.add_argument("--spp", type=int, default=16, help="samples per pixel")
    args = parser.parse_args(argv)

    scene = sushi_prt.Scene.load(SCENE)
    start = time.perf_counter()
    if args.bake is None:
        out = ROOT / "build" / "readme-hall"
        log(f"baking {SCENE.relative_to(ROOT)} into {out} (reused where up to date) ...")
        result = sushi_prt.bake(scene, out=out, seed=0, progress=BakeProgress())
        log(f"baked in {time.perf_counter() - start:.1f} s")
    else:
        result = BakeResult.load(args.bake)
    args.out.mkdir(parents=True, exist_ok=True)
    for name, keep in IMAGES.items():
        relit = relight(scene, result, time=args.time, group_scales=off_groups(scene, keep))
        path = args.out / name
        image = render_preview(scene, relit, path, spp=args.spp)
        image = image + (1.0 - coverage(scene, relit, args.spp)) * sky(scene, keep, args.spp)
        write_png(path, image)
        log(f"{path}: {' + '.join(keep)}, mean linear radiance {image.mean():.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
