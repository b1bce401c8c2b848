"""``sushi-prt fit`` and ``sushi_prt.fit`` end to end: targets of known coefficients are
recovered."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from conftest import grid_plane, icosphere
from tolerances import FIT_SCENE as TOL

import sushi_prt
from sushi_prt.base.materials import MATERIALS, DipoleMaterial

ROOT = Path(__file__).resolve().parents[1]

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


def _small_scene(tmp_path, subdivisions: int = 2, sky: bool = False):
    """The scene above with a coarser ball, for the library tests (seconds); ``sky``: lit by a
    hemisphere sky instead of the sun (whose SH rings: negative irradiance in the shadow)."""
    vertices, faces = icosphere(subdivisions, 0.6, (0.0, 0.6, 0.0))
    trimesh.Trimesh(vertices, faces, process=False).export(tmp_path / "ball.ply")
    vertices, faces = grid_plane(6.0, 2)
    trimesh.Trimesh(vertices, faces, process=False).export(tmp_path / "ground.ply")
    (tmp_path / "ball.fx").write_text(
        "/*PRT\nPrtReceiver0 SHOrder(3) Rays(64) Spectral(1) SSS(1) SSSMaterial(skin1)\n*/\n"
    )
    (tmp_path / "ground.fx").write_text("/*PRT\nPrtBlocker0\n*/\n")
    text = SCENE.replace("[40, 30]", "[24, 18]")
    if sky:
        text = text.replace(
            'type = "directional"\ndirection = [0.6, 1.0, 0.3]\ncolour = [1.0, 1.0, 1.0]',
            'type = "hemisphere"\ndirection = [0.6, 1.0, 0.3]\ntop = [1.0, 1.0, 1.0]\n'
            "bottom = [0.05, 0.05, 0.05]",
        )
        assert "hemisphere" in text
    (tmp_path / "scene.toml").write_text(text)
    return sushi_prt.Scene.load(tmp_path / "scene.toml")


def _errors(summary: dict) -> np.ndarray:
    error = summary["relative_error"]
    return np.abs(np.concatenate([error["sigma_s_prime"], error["sigma_a"]]))


def test_library_fit_recovers_the_scene_material(tmp_path, monkeypatch):
    """``sushi_prt.fit`` from a sushi-prt target: the truth is the object's own material, read
    from the header, and is recovered against the published table; the caller's matplotlib
    back end is left alone."""
    import matplotlib

    scene = _small_scene(tmp_path)
    backend = matplotlib.rcParams["backend"]
    monkeypatch.setattr(matplotlib, "use", lambda *a, **k: pytest.fail("matplotlib.use called"))
    summary = sushi_prt.fit(scene, "ball", tmp_path / "out", iterations=30, refine_iterations=30)
    assert matplotlib.rcParams["backend"] == backend
    skin1 = MATERIALS["skin1"]
    print(f"fitted {summary['fitted']} vs skin1 {skin1} (start {summary['start']})")
    assert np.array_equal(summary["truth"]["sigma_s_prime"], skin1.sigma_s_prime)
    assert np.array_equal(summary["start"]["sigma_a"], 0.5 * skin1.sigma_a)
    fitted = np.concatenate([summary["fitted"]["sigma_s_prime"], summary["fitted"]["sigma_a"]])
    table = np.concatenate([skin1.sigma_s_prime, skin1.sigma_a])
    assert np.all(np.abs(fitted / table - 1) <= TOL["recovery"]), f"{fitted} vs {table}"
    assert np.array_equal(_errors(summary), np.abs(fitted / table - 1))
    assert json.loads((tmp_path / "out" / "fit.json").read_text()) == summary
    assert (tmp_path / "out" / "loss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_fitting_plots_through_the_object_api():
    """No pyplot (global figure state) and no ``matplotlib.use`` in the fitting stage."""
    for path in sorted((ROOT / "sushi_prt" / "fitting").glob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [f"{node.module}.{a.name}" for a in node.names]
            assert not any("pyplot" in n for n in names), f"{path.name}:{node.lineno}: {names}"
            if isinstance(node, ast.Attribute) and node.attr == "use":
                assert not (isinstance(node.value, ast.Name) and node.value.id == "matplotlib"), (
                    f"{path.name}:{node.lineno}: matplotlib.use"
                )


def test_library_fit_of_an_image_subtracts_the_mirror_term(tmp_path):
    """An image target is an image of the real object: the dipole image plus the boundary's
    mirror reflection of the sky, which the fit subtracts; from a start given as coefficients
    it recovers the material that made the image (a measured one, not the header's). Under a
    sky, so that the dipole image is >= 0 (a real image cannot be negative: the target less the
    mirror term is clamped at 0)."""
    from sushi_prt.fitting import model
    from sushi_prt.fitting.scene import fit_problem

    scene = _small_scene(tmp_path, sky=True)
    eta = MATERIALS["skin1"].eta  # the header's: a start given as coefficients takes it
    marble = MATERIALS["marble"]
    truth = DipoleMaterial(marble.sigma_s_prime, marble.sigma_a, eta)
    start = (1.3 * truth.sigma_s_prime, 0.7 * truth.sigma_a)
    problem, mirror = fit_problem(scene, "ball", 0, scene.camera, DipoleMaterial(*start, eta))
    assert np.max(mirror) > 0
    image = model.render(problem, truth)
    assert image.min() >= 0, image.min()
    image = image + mirror
    summary = sushi_prt.fit(
        scene, "ball", tmp_path / "out", target=image, truth=truth, start=start, iterations=20
    )
    print(f"fitted {summary['fitted']} vs {truth}")
    assert _errors(summary).max() <= TOL["recovery"], _errors(summary)
    with pytest.raises(ValueError, match="target_model"):
        sushi_prt.fit(scene, "ball", tmp_path / "o", target_model="path")
