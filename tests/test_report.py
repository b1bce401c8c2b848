"""The error report: files written, metrics present and consistent, noise estimated."""

from __future__ import annotations

import json

import numpy as np
from conftest import grid_plane, hard_edged_box
from tolerances import REPORT as TOL

import sushi_prt
from sushi_prt.config.scene import Camera
from sushi_prt.validate.report import ReferenceSettings, image_metrics, make_report


def small_scene() -> tuple[sushi_prt.Scene, Camera]:
    """A floor and a box under a sun and a hemisphere sky, and a 40 × 30 camera."""
    scene = sushi_prt.Scene("box")
    header = "SHOrder(3) Rays(256) Spectral(1)"
    scene.add_object(
        "floor", mesh=grid_plane(4.0, 12), shader=f"PrtReceiver0 {header} DiffuseCoef(0.8)"
    )
    scene.add_object(
        "box", mesh=hard_edged_box(), shader=f"PrtReceiver0 {header} DiffuseCoef(0.7, 0.3, 0.2)"
    )
    sun = {"type": "directional", "direction": [0.4, 1.0, 0.3], "colour": [1.0, 1.0, 1.0]}
    sky = {
        "type": "hemisphere",
        "direction": [0, 1, 0],
        "top": [0.3, 0.4, 0.6],
        "bottom": [0.1, 0.1, 0.1],
    }
    scene.add_light_group("outdoor", [0], [sun, sky])
    camera = Camera(origin=(2.5, 2.0, 3.0), target=(0.0, 0.3, 0.0), fov=50.0, resolution=(40, 30))
    return scene, camera


def test_report_on_a_small_scene(tmp_path):
    scene, camera = small_scene()
    exact = ReferenceSettings(noise_floor=0.0, noise_fraction=0.0)  # 128 spp, as measured
    summary = make_report(scene, tmp_path, camera=camera, spp=128, reference=exact)
    assert (tmp_path / "report.html").read_text().count("<img") == 6
    saved = json.loads((tmp_path / "summary.json").read_text())
    metrics = saved["indices"]["0"]["metrics"]
    assert metrics["sky_min_radiance"] < 0 and np.isfinite(metrics["dering_cutoff"])
    assert set(metrics["per_object"]) == {"floor", "box"}
    per_pixel = metrics["per_pixel"]["relative_rmse"]
    noise = metrics["reference_noise_relative_rmse"]
    assert per_pixel <= noise + TOL["per_pixel_gap"], (  # same lighting on both sides
        f"per-pixel relative RMSE {per_pixel:.4f} > reference noise {noise:.4f} "
        f"+ {TOL['per_pixel_gap']:.4f}"
    )
    for tag in ("reference", "prt", "baked"):
        assert (tmp_path / f"prt0_{tag}.exr").is_file()
    assert summary["versions"]["mitsuba"] == "3.9.1"


def test_image_metrics_closed_forms():
    ref = np.full((4, 4, 3), 0.5)
    test = ref * 1.1
    mask = np.ones((4, 4), bool)
    m = image_metrics(test, ref, mask)
    assert abs(m["relative_rmse"] - 0.1) < 1e-12 and abs(m["mean_relative_error"] - 0.1) < 1e-12
    assert image_metrics(ref, ref, mask)["delta_e2000_max"] == 0.0
