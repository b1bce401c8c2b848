"""Crash safety and resume: a bake killed at any moment is resumed by the next bake into its
folder, recomputing only the units that had not finished, with the same bytes as an
uninterrupted bake; damaged unit files are detected and run again; an unwritable or full
output folder fails with a clear error and leaves earlier results intact.

The kill moments are seeded: a target count of saved units (and a short jitter after it) drawn
from ``random.Random(seed)``; what the tests check does not depend on timing."""

from __future__ import annotations

import errno
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
from conftest import grid_plane, icosphere, interrupt_after_saves

import sushi_prt
from sushi_prt.baking import journal as journal_module
from sushi_prt.baking import store as store_module
from sushi_prt.base.errors import SushiPrtError

CHUNK = 24  # points per unit: a small scene with several units per pass

SCENE = """
[scene]
name = "resume"

[[object]]
name = "floor"
mesh = "floor.ply"
shader = "floor.fx"

[[object]]
name = "ball"
mesh = "ball.ply"
shader = "ball.fx"
"""


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    """A plane under a ball: PRT 0 with two passes (the ball's vertices simulated too, for the
    bounce to gather), PRT 1 the ball as a receiver over the floor."""
    root = tmp_path_factory.mktemp("resume_scene")
    v, f = grid_plane(3.0, 12)
    trimesh.Trimesh(v, f, process=False).export(root / "floor.ply")
    v, f = icosphere(2, 0.5, (0.0, 0.6, 0.0))
    trimesh.Trimesh(v, f, process=False).export(root / "ball.ply")
    (root / "floor.fx").write_text(
        "/*PRT\nPrtReceiver0 SHOrder(2) Rays(64) Spectral(1) Bounces(2) PrtBlocker1\n*/\n"
    )
    (root / "ball.fx").write_text("/*PRT\nPrtBlocker0 PrtReceiver1 SHOrder(2) Rays(32)\n*/\n")
    (root / "scene.toml").write_text(SCENE)
    return root / "scene.toml"


def _bake(scene_file, out, **kwargs):
    return sushi_prt.bake(sushi_prt.Scene.load(scene_file), out=out, chunk_points=CHUNK, **kwargs)


def _files(out: Path) -> dict[str, bytes]:
    """The bytes of a bake's results: manifest and transfer files."""
    paths = [out / "manifest.json", *sorted((out / "transfer").glob("*.npz"))]
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in paths}


@pytest.fixture(scope="module")
def reference(scene_file, tmp_path_factory):
    """An uninterrupted bake: its files and unit counts."""
    out = tmp_path_factory.mktemp("reference")
    result = _bake(scene_file, out)
    return _files(out), result.units


def _unit_files(out: Path) -> list[Path]:
    """Unit files under their final names (temporary files start with a dot)."""
    root = out / journal_module.UNITS_DIR
    return sorted(p for p in root.glob("*/*.npz") if not p.name.startswith("."))


def _kill_and_resume(scene_file, out: Path, reference, rng: random.Random) -> tuple[int, int]:
    """Start a CLI bake into ``out``, SIGKILL it once a seeded number of units are saved (plus
    a seeded jitter), resume in-process and check the result; returns (resumed, computed)."""
    files, counts = reference
    target = rng.randint(0, counts["total"] - 1)
    jitter = rng.uniform(0.0, 0.02)
    env = dict(os.environ, SUSHI_PRT_CHUNK_POINTS=str(CHUNK))
    command = [sys.executable, "-m", "sushi_prt.cli", "bake", str(scene_file)]
    process = subprocess.Popen(
        [*command, "--out", str(out), "--no-progress"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        while process.poll() is None and len(_unit_files(out)) < target:
            time.sleep(0.005)
        time.sleep(jitter)
        process.send_signal(signal.SIGKILL)
    finally:
        process.wait()
    finished = (out / "manifest.json").is_file()  # written last: every set is there
    saved = _unit_files(out)
    for path in saved:  # every file under its final name is complete and valid
        with np.load(path, allow_pickle=False) as data:
            assert str(data["unit_key"]) == path.stem, path
    result = _bake(scene_file, out)
    assert _files(out) == files, f"kill after {len(saved)} units: result differs"
    assert not (out / journal_module.UNITS_DIR).exists(), "unit journal left after the bake"
    if finished:
        assert result.reused == [0, 1]
        return 0, 0
    assert result.units["resumed"] == len(saved), (result.units, len(saved))
    assert result.units["computed"] == counts["total"] - len(saved), (result.units, len(saved))
    return result.units["resumed"], result.units["computed"]


def test_reference_has_several_units_per_pass(reference):
    _, counts = reference
    # PRT 0: floor 169 + ball 162 vertices in 2 passes; PRT 1: the ball's traced vertices
    assert counts["total"] >= 20, counts
    assert counts["resumed"] == 0 and counts["computed"] == counts["total"], counts


def test_killed_bakes_resume_to_identical_bytes(scene_file, reference, tmp_path):
    rng = random.Random(12)
    log = [_kill_and_resume(scene_file, tmp_path / f"kill{k}", reference, rng) for k in range(3)]
    print("resumed, computed per kill:", log)


@pytest.mark.slow
def test_killed_bakes_resume_many(scene_file, reference, tmp_path):
    rng = random.Random(2026)
    log = [_kill_and_resume(scene_file, tmp_path / f"kill{k}", reference, rng) for k in range(24)]
    print("resumed, computed per kill:", log)
    assert sum(r > 0 and c > 0 for r, c in log) >= 10, log


def _partial_bake(scene_file, out: Path, monkeypatch, units: int) -> None:
    """A bake that stops (as if killed) after saving ``units`` units."""
    interrupt_after_saves(monkeypatch, units, lambda: _bake(scene_file, out))


def test_damaged_unit_files_are_run_again(scene_file, reference, tmp_path, monkeypatch, caplog):
    out = tmp_path / "damaged"
    _partial_bake(scene_file, out, monkeypatch, units=8)
    saved = _unit_files(out)
    assert len(saved) == 8
    truncated, flipped, emptied = saved[1], saved[4], saved[6]
    truncated.write_bytes(truncated.read_bytes()[:200])
    data = bytearray(flipped.read_bytes())
    data[len(data) // 2] ^= 0xFF  # inside the values: the file reads, its check does not
    flipped.write_bytes(bytes(data))
    emptied.write_bytes(b"")
    (out / "units" / saved[0].parent.name / ".stray.npz.tmp").write_bytes(b"partial")
    result = _bake(scene_file, out)
    files, counts = reference
    assert _files(out) == files
    assert result.units["resumed"] == 5, result.units
    assert result.units["computed"] == counts["total"] - 5, result.units
    warned = " ".join(r.getMessage() for r in caplog.records)
    for path in (truncated, flipped, emptied):
        assert path.name in warned, warned
    assert "resuming an interrupted bake: 8 of" in warned, warned


def test_journal_of_another_simulation_is_not_resumed(scene_file, tmp_path, monkeypatch, caplog):
    out = tmp_path / "other_seed"
    _partial_bake(scene_file, out, monkeypatch, units=5)
    result = _bake(scene_file, out, seed=3)
    assert result.units["resumed"] == 0 and result.units["computed"] == result.units["total"]
    assert "not part of this bake" in caplog.text, caplog.text
    assert not (out / "units").exists()


def _record_previous(monkeypatch) -> set[str]:
    """Digests of the previous pass every bounce unit that runs is given."""
    import hashlib

    import sushi_prt.baking.passes as passes

    seen = set()
    real = passes.run_unit

    def run(unit):
        if unit.bounce > 1:
            seen.add(hashlib.sha256(np.ascontiguousarray(unit.previous).tobytes()).hexdigest())
        return real(unit)

    monkeypatch.setattr(passes, "run_unit", run)
    return seen


def test_resumed_bounce_gathers_the_same_previous_pass(scene_file, tmp_path, monkeypatch):
    full = _record_previous(monkeypatch)
    _bake(scene_file, tmp_path / "full")
    monkeypatch.undo()
    out = tmp_path / "resumed"
    _partial_bake(scene_file, out, monkeypatch, units=17)  # the direct pass and 2 bounce units
    resumed = _record_previous(monkeypatch)
    result = _bake(scene_file, out)
    assert result.units["resumed"] == 17
    assert len(full) == 1 and resumed == full


def test_no_reuse_takes_no_saved_unit(scene_file, reference, tmp_path, monkeypatch):
    out = tmp_path / "no_reuse"
    _partial_bake(scene_file, out, monkeypatch, units=6)
    result = _bake(scene_file, out, reuse=False)
    assert result.units["resumed"] == 0 and result.units["computed"] == result.units["total"]
    assert _files(out) == reference[0]


def _fail_writes(monkeypatch, module, code: int, after: int = 0) -> None:
    """Make ``module``'s file writes (the journal's atomic writes, the store's staged files)
    fail with ``OSError(code)`` after ``after`` writes."""
    name = "atomic_write" if module is journal_module else "_write_staged"
    real = getattr(module, name)
    count = [0]

    def write(path, *args):
        if count[0] >= after:
            raise OSError(code, os.strerror(code), str(path))
        count[0] += 1
        return real(path, *args)

    monkeypatch.setattr(module, name, write)


@pytest.mark.parametrize(
    ("module", "after"), [(journal_module, 3), (store_module, 0)], ids=["units", "sets"]
)
def test_disk_full_keeps_earlier_results(
    scene_file, reference, tmp_path, monkeypatch, module, after
):
    out = tmp_path / "full"
    _bake(scene_file, out, seed=5)  # an earlier bake with another seed: every unit runs again
    before = _files(out)
    _fail_writes(monkeypatch, module, errno.ENOSPC, after=after)
    with pytest.raises(SushiPrtError, match=str(out)) as caught:
        _bake(scene_file, out)
    assert "No space left on device" in str(caught.value)
    assert _files(out) == before, "earlier results changed"
    saved = after if module is journal_module else reference[1]["total"]
    assert len(_unit_files(out)) == saved
    monkeypatch.undo()
    result = _bake(scene_file, out)
    assert _files(out) == reference[0]
    expected = saved
    assert result.units["resumed"] == expected, result.units


def test_unwritable_output_folder(scene_file, reference, tmp_path, monkeypatch):
    out = tmp_path / "locked"
    _bake(scene_file, out, seed=5)
    before = _files(out)
    out.chmod(0o500)
    try:
        if os.access(out, os.W_OK):  # root: chmod does not stop writes; simulate the refusal
            _fail_writes(monkeypatch, journal_module, errno.EACCES)
        with pytest.raises(SushiPrtError, match=str(out)) as caught:
            _bake(scene_file, out)
        assert "Permission denied" in str(caught.value)
    finally:
        out.chmod(0o755)
    assert _files(out) == before


def test_the_cli_says_how_much_it_resumed(scene_file, reference, tmp_path):
    _, counts = reference
    out = tmp_path / "cli"
    env = dict(os.environ, SUSHI_PRT_CHUNK_POINTS=str(CHUNK))
    command = [sys.executable, "-m", "sushi_prt.cli", "bake", str(scene_file), "--out", str(out)]
    process = subprocess.Popen(
        [*command, "--no-progress"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        while process.poll() is None and len(_unit_files(out)) < counts["total"] // 2:
            time.sleep(0.005)
        process.send_signal(signal.SIGKILL)
    finally:
        process.wait()
    saved = len(_unit_files(out))
    assert not (out / "manifest.json").is_file(), "killed before the end"
    done = subprocess.run(
        [*command, "--no-progress"], env=env, capture_output=True, text=True, check=False
    )
    assert done.returncode == 0, done.stderr
    expected = f"resumed an interrupted bake: {saved} of {counts['total']} units"
    assert expected in done.stdout, (expected, done.stdout)
