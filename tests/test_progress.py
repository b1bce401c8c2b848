"""Progress of the long commands: ``report``, ``fit`` and ``export`` call their
``progress(stage, done, total)`` callback with counts that rise to each stage's total, change no
result, and the CLI prints progress lines on stderr when it is not a terminal."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import trimesh
from conftest import grid_plane, icosphere
from test_fit_scene import SCENE as FIT_SCENE
from test_report import small_scene

import sushi_prt
from sushi_prt.runtime.export import export
from sushi_prt.validate.report import make_report


def _check_stages(calls: list[tuple[str, int, int]]) -> list[str]:
    """Each stage's calls are contiguous, ``done`` never falls, the total stays, and the last
    call reaches it; returns the stages in order."""
    stages: list[str] = []
    for stage, done, total in calls:
        if not stages or stages[-1] != stage:
            assert stage not in stages, f"stage {stage!r} came back after another: {calls}"
            stages.append(stage)
            last_done, last_total = done, total
        assert 0 <= done <= total, (stage, done, total)
        assert done >= last_done and total == last_total, (stage, done, total, last_done)
        last_done = done
    by_stage = {stage: (done, total) for stage, done, total in calls}
    for stage, (done, total) in by_stage.items():
        assert done == total, f"stage {stage!r} ended at {done} of {total}"
    return stages


def test_report_progress_reaches_every_total_and_changes_nothing(tmp_path):
    scene, camera = small_scene()
    result = sushi_prt.bake(scene, seed=0)
    calls: list[tuple[str, int, int]] = []
    quiet = make_report(scene, tmp_path / "a", result=result, camera=camera, spp=8, rays=16)
    heard = make_report(
        scene,
        tmp_path / "b",
        result=result,
        camera=camera,
        spp=8,
        rays=16,
        progress=lambda *call: calls.append(call),
    )
    stages = _check_stages(calls)
    assert stages == [
        "PRT 0 per-pixel PRT",  # first: the references' noise rule compares with it
        "PRT 0 reference (path) 1/2",
        "PRT 0 reference (path) 2/2",
        "PRT 0 metrics and images",
    ], stages
    references = [c for c in calls if c[0].startswith("PRT 0 reference")]
    assert references[0][2] == 8  # the references count samples per pixel
    assert quiet["indices"] == heard["indices"]  # same numbers with progress as without


def test_report_without_a_bake_reports_the_bake(tmp_path):
    scene, camera = small_scene()
    calls: list[tuple[str, int, int]] = []
    make_report(scene, tmp_path, camera=camera, spp=2, rays=8, progress=lambda *c: calls.append(c))
    assert _check_stages(calls)[0] == "bake"


def _fit_scene(folder: Path) -> Path:
    vertices, faces = icosphere(2, 0.6, (0.0, 0.6, 0.0))
    trimesh.Trimesh(vertices, faces, process=False).export(folder / "ball.ply")
    vertices, faces = grid_plane(6.0, 4)
    trimesh.Trimesh(vertices, faces, process=False).export(folder / "ground.ply")
    (folder / "ball.fx").write_text(
        "/*PRT\nPrtReceiver0 SHOrder(3) Rays(32) Spectral(1) SSS(1) SSSMaterial(skin1)\n*/\n"
    )
    (folder / "ground.fx").write_text("/*PRT\nPrtBlocker0\n*/\n")
    text = FIT_SCENE.replace("resolution = [40, 30]", "resolution = [16, 12]")
    (folder / "scene.toml").write_text(text)
    return folder / "scene.toml"


def test_fit_progress_with_a_volpath_target(tmp_path):
    scene = sushi_prt.Scene.load(_fit_scene(tmp_path))
    calls: list[tuple[str, int, int]] = []
    from sushi_prt.fitting.scene import fit

    fit(
        scene,
        "ball",
        tmp_path / "fit",
        target_model="volpath",
        spp=4,
        iterations=3,
        refine_iterations=2,
        progress=lambda *c: calls.append(c),
    )
    stages = _check_stages(calls)
    assert stages == [
        "fit problem (direct pass)",
        "target (volpath)",
        "fit (3 Adam + up to 2 LM steps)",
    ], stages
    volpath = [c for c in calls if c[0] == "target (volpath)"]
    assert volpath[-1][2] == 3 * 4  # three grey passes (split channels) of 4 spp
    steps = [c for c in calls if c[0].startswith("fit (")]
    assert steps[0][1:] == (0, 5) and steps[-1][1:] == (5, 5), steps  # per Adam/LM step
    assert len(steps) >= 1 + 3, steps  # the start, then at least the three Adam steps


def test_export_progress_reaches_the_total(tmp_path):
    scene = sushi_prt.Scene.load(_fit_scene(tmp_path))
    result = sushi_prt.bake(scene, seed=0)
    calls: list[tuple[str, int, int]] = []
    export(scene, result, tmp_path / "export", progress=lambda *c: calls.append(c))
    done = [d for _, d, _ in calls]
    assert done == sorted(done) and done[-1] == calls[-1][2] == len(result.sets) + 1, calls
    assert calls[0][0] == "export ball PRT 0"


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "sushi_prt.cli", *args], capture_output=True, text=True
    )


def test_cli_prints_progress_lines_when_stderr_is_not_a_terminal(tmp_path):
    scene_path = _fit_scene(tmp_path)
    bake_dir = tmp_path / "bake"
    sushi_prt.bake(sushi_prt.Scene.load(scene_path), out=bake_dir, seed=0)
    done = _cli("export", str(scene_path), str(bake_dir))
    assert done.returncode == 0, done.stderr
    lines = [line for line in done.stderr.splitlines() if line.startswith("sushi-prt: ")]
    assert "sushi-prt: export ball PRT 0: 0/2" in lines, done.stderr
    assert any(line.startswith("sushi-prt: export scene.glb: 2/2 done in") for line in lines)
    assert json.loads((bake_dir / "export" / "export.json").read_text())["vertex"]

    done = _cli(
        "fit", str(scene_path), "--object", "ball", "--out", str(tmp_path / "fit"),
        "--iterations", "2",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "sushi-prt: fit (2 Adam + up to 30 LM steps): 0/32" in done.stderr, done.stderr

    done = _cli("export", str(scene_path), str(bake_dir), "--no-progress")
    assert done.returncode == 0, done.stderr
    assert "sushi-prt: export" not in done.stderr, done.stderr
