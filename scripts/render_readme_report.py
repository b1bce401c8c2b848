"""Render the README's report image of the default scene: ``docs/images/report_default_scene.png``.

One row per PRT material index (default 0, the floor under the outdoor light, and 2, the
full-scale marble statue and its pedestal against ``volpath``), four columns: the reference
(the mean of its two renders), the PRT image (per-pixel PRT, or for an SSS index the baked
result, which is what it compares), the baked result interpolated at the same pixels, and
|PRT − reference| (black 0, white ≥ 10 % of the reference's RMS radiance). Each tile is the
report's PNG (320 × 200 at the report's default ``max_pixels``), averaged over k × k blocks
where it is wider than 320 pixels; each row is cropped to the box around the pixels its
receivers cover (the reference's non-black pixels; only those are traced), widened to the
tiles' aspect ratio and enlarged back to the tile size by pixel repetition, so that a small
object (the statue) is seen. Run from the repository root::

    .venv/bin/python scripts/render_readme_report.py [REPORT_DIR] [--indices 0 2]
        [--out docs/images/report_default_scene.png]

Without ``REPORT_DIR`` the report is made first, with its default settings (``sushi-prt report
scenes/default/hall.toml --out build/readme-report``, the bake reused from
``build/readme-hall`` when up to date); progress goes to stderr.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

import sushi_prt
from sushi_prt.base.imageio import read_png_linear, write_png
from sushi_prt.validate.report import make_report

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "default" / "hall.toml"
COLUMNS = ("reference", "prt", "baked", "prt_error")  # the report's PNG tags


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


class StageLog:
    """make_report's ``progress(stage, done, total)``: a line on stderr per stage and quarter."""

    def __init__(self):
        self.stage, self.quarter, self.start = None, -1, time.perf_counter()

    def __call__(self, stage: str, done: int, total: int) -> None:
        quarter = 4 * done // max(total, 1)
        if stage != self.stage or quarter > self.quarter:
            self.stage, self.quarter = stage, quarter
            log(f"  {time.perf_counter() - self.start:7.1f} s  {stage}: {done}/{total}")


TILE_WIDTH = 320


def tile(path: Path) -> np.ndarray:
    """The PNG at ``path`` in linear light, averaged over k × k pixel blocks, k the smallest
    integer that makes it at most ``TILE_WIDTH`` wide."""
    image = read_png_linear(path)[..., :3]
    k = -(-image.shape[1] // TILE_WIDTH)
    height, width = (image.shape[0] // k) * k, (image.shape[1] // k) * k
    blocks = image[:height, :width].reshape(height // k, k, width // k, k, 3)
    return blocks.mean(axis=(1, 3))


def crop_box(covered: np.ndarray) -> tuple[int, int, int, int]:
    """``(top, left, height, width)``: the box around ``covered (H, W)``, widened to the
    image's aspect ratio, shifted inside it, and at most the whole image."""
    height, width = covered.shape
    rows, cols = np.flatnonzero(covered.any(axis=1)), np.flatnonzero(covered.any(axis=0))
    if len(rows) == 0:
        return 0, 0, height, width
    top, bottom, left, right = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    # the smallest integer enlargement k whose (H/k, W/k) window holds the box
    k = max(1, min(height // max(bottom - top, 1), width // max(right - left, 1)))
    box_h, box_w = height // k, width // k
    y = int(np.clip((top + bottom - box_h) // 2, 0, height - box_h))
    x = int(np.clip((left + right - box_w) // 2, 0, width - box_w))
    return y, x, box_h, box_w


def enlarge(image: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
    """The ``box`` of ``image`` enlarged back to the image's size (nearest pixels)."""
    y, x, box_h, box_w = box
    height, width = image.shape[:2]
    rows = y + np.arange(height) * box_h // height
    cols = x + np.arange(width) * box_w // width
    return image[rows][:, cols]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("report", nargs="?", type=Path, help="a report folder of the default scene")
    parser.add_argument("--indices", type=int, nargs="+", default=[0, 2])
    parser.add_argument(
        "--out", type=Path, default=ROOT / "docs" / "images" / "report_default_scene.png"
    )
    args = parser.parse_args(argv)

    folder = args.report
    if folder is None:
        folder = ROOT / "build" / "readme-report"
        scene = sushi_prt.Scene.load(SCENE)
        start = time.perf_counter()
        log(
            f"baking {SCENE.relative_to(ROOT)} into build/readme-hall (reused where up to date) ..."
        )
        result = sushi_prt.bake(scene, out=ROOT / "build" / "readme-hall", seed=0)
        log(f"report into {folder} ...")
        make_report(scene, folder, result=result, progress=StageLog())
        log(f"bake and report in {time.perf_counter() - start:.1f} s")
    rows = []
    for index in args.indices:
        missing = [t for t in COLUMNS if not (folder / f"prt{index}_{t}.png").is_file()]
        if missing:
            raise SystemExit(f"{folder} has no PRT {index} images {missing}: is it a report?")
        tiles = [tile(folder / f"prt{index}_{t}.png") for t in COLUMNS]
        box = crop_box(tiles[0].max(axis=2) > 0)
        rows.append(np.concatenate([enlarge(t, box) for t in tiles], axis=1))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_png(args.out, np.concatenate(rows, axis=0))
    log(f"{args.out}: PRT {', '.join(map(str, args.indices))} from {folder}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
