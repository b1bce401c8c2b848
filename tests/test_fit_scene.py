"""``sushi-prt fit`` end to end: a sushi-prt target of known coefficients is recovered."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import trimesh
from conftest import grid_plane, icosphere

TOL = {"recovery": 0.02}  # every coefficient within 2 % (the bar)

SCENE = """
[scene]
name = "fit"
mm_per_unit = 10.0

[[object]]
name = "ball"
mesh = "ball.ply"
shader = "ball.fx"

[[object]]
name = "ground"
mesh = "ground.ply"
shader = "ground.fx"

[[light_group]]
name = "sun"
prt_indices = [0]
[[light_group.light]]
type = "directional"
direction = [0.6, 1.0, 0.3]
colour = [1.0, 1.0, 1.0]

[camera]
origin = [0.0, 1.5, 4.0]
target = [0.0, 0.4, 0.0]
fov = 35.0
resolution = [40, 30]
"""


def test_fit_recovers_known_coefficients_from_a_sushi_prt_target(tmp_path):
    vertices, faces = icosphere(3, 0.6, (0.0, 0.6, 0.0))  # 12 mm ball: thin for skin1's red
    trimesh.Trimesh(vertices, faces, process=False).export(tmp_path / "ball.ply")
    vertices, faces = grid_plane(6.0, 4)
    trimesh.Trimesh(vertices, faces, process=False).export(tmp_path / "ground.ply")
    (tmp_path / "ball.fx").write_text(
        "/*PRT\nPrtReceiver0 SHOrder(3) Rays(128) Spectral(1) SSS(1) SSSMaterial(skin1)\n*/\n"
    )
    (tmp_path / "ground.fx").write_text("/*PRT\nPrtBlocker0\n*/\n")
    (tmp_path / "scene.toml").write_text(SCENE)
    out = tmp_path / "fit"
    done = subprocess.run(
        [sys.executable, "-m", "sushi_prt.cli", "fit", str(tmp_path / "scene.toml")]
        + ["--object", "ball", "--out", str(out), "--iterations", "100"],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    print(done.stdout)
    summary = json.loads((out / "fit.json").read_text())
    errors = np.abs(
        np.concatenate(
            [summary["relative_error"]["sigma_s_prime"], summary["relative_error"]["sigma_a"]]
        )
    )
    print(f"fitted {summary['fitted']} vs truth {summary['truth']} (start {summary['start']})")
    assert errors.max() <= TOL["recovery"], errors
    assert summary["loss_final"] < 1e-3 * summary["loss_start"]
    assert "ScatteringCoef(0.74, 0.88, 1.01)" in summary["header"]
    assert summary["header"].startswith("PrtReceiver0 SHOrder(3)")
    for name in ("loss.png", "target.exr", "start.png", "fitted.png"):
        assert (out / name).is_file(), name


def test_fit_refuses_an_opaque_receiver(tmp_path):
    vertices, faces = icosphere(2)
    trimesh.Trimesh(vertices, faces, process=False).export(tmp_path / "ball.ply")
    (tmp_path / "ball.fx").write_text("/*PRT\nPrtReceiver0\n*/\n")
    (tmp_path / "ground.fx").write_text("/*PRT\nPrtBlocker0\n*/\n")
    vertices, faces = grid_plane(6.0, 2)
    trimesh.Trimesh(vertices, faces, process=False).export(tmp_path / "ground.ply")
    (tmp_path / "scene.toml").write_text(SCENE)
    done = subprocess.run(
        [sys.executable, "-m", "sushi_prt.cli", "fit", str(tmp_path / "scene.toml")]
        + ["--object", "ball", "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2 and "not an SSS(1) receiver" in done.stderr, done.stderr
