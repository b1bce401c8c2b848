"""Bounded memory: bakes whose results stream to disk are the same bytes as in-memory ones.

With an output folder, a set of :data:`sushi_prt.baking.store.STREAM_BYTES` or more is written
into its file as its rows are computed and read back memory-mapped; the per-sample steps run by
blocks of :data:`sushi_prt.baking.passes.BLOCK_ROWS` rows. Both knobs are set tiny here (every
set streamed, blocks of a few rows, so blocks straddle units and untraced rows), and the
results are compared byte for byte with whole-array arithmetic written out in the test
(:func:`_whole_array_sets`: today's formula over :func:`~sushi_prt.baking.passes.simulate`'s
passes in one block), with the in-memory bake, through export and relight, and after kills.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import test_resume as resume
from conftest import grid_plane, icosphere

import sushi_prt
from sushi_prt.baking import passes as passes_module
from sushi_prt.baking import store as store_module
from sushi_prt.baking.passes import run_here, simulate
from sushi_prt.baking.plan import plan_simulation
from sushi_prt.base.mesh import MeshData
from sushi_prt.sh.transfer import to_channels

TINY_BLOCK = 7  # rows per block: several blocks per unit, blocks across unit edges
CHUNK = resume.CHUNK
_bake, _files, _kill_and_resume = resume._bake, resume._files, resume._kill_and_resume
scene_file = resume.scene_file  # fixtures: the kill harness's scene and its uninterrupted bake
reference = resume.reference


@pytest.fixture
def streamed(monkeypatch):
    """Every set streamed, tiny blocks (in this process and in CLI subprocesses)."""
    monkeypatch.setattr(store_module, "STREAM_BYTES", 0)
    monkeypatch.setattr(passes_module, "BLOCK_ROWS", TINY_BLOCK)
    monkeypatch.setenv("SUSHI_PRT_STREAM_BYTES", "0")
    monkeypatch.setenv("SUSHI_PRT_BLOCK_ROWS", str(TINY_BLOCK))


def _uv_plane(n: int = 6, size: float = 2.0) -> MeshData:
    v, f = grid_plane(size, n)
    uvs = np.stack([(v[:, 0] / size) + 0.5, 0.5 - v[:, 2] / size], axis=1)
    return MeshData.from_arrays(v, f, uvs=uvs)


def mixed_scene() -> sushi_prt.Scene:
    """One simulation with every kind of output: a mono receiver whose ρ is applied at run time
    (Bounces(3)), a Spectral(1) one of another order (Bounces(2)), a texel-target plane with
    CPCA and BC3 targets; a light group for relighting."""
    scene = sushi_prt.Scene("streaming")
    v, f = grid_plane(3.0, 10)
    scene.add_object("floor", mesh=(v, f), shader="PrtReceiver0 SHOrder(4) Rays(32) Bounces(3)")
    v, f = icosphere(2, 0.5, (0.0, 0.6, 0.0))
    scene.add_object(
        "ball",
        mesh=(v, f),
        shader="PrtReceiver0 SHOrder(3) Rays(32) Spectral(1) Bounces(2) DiffuseCoef(0.8, 0.5, 0.2)",
    )
    scene.add_object(
        "tile",
        mesh=_uv_plane(),
        shader="PrtReceiver0 SHOrder(3) Rays(32) Spectral(1) PCAWeightVectors(1) PCAClusters(2)"
        ' TexTargets("w0") Dilation(1)',
        texel_resolution=12,
        transform={"translate": [0.0, 1.4, 0.0]},
        bc3="all",
    )
    sun = {"type": "directional", "direction": [0.3, 1, 0.2], "colour": [1.0, 0.9, 0.8]}
    scene.add_light_group("sun", [0], [sun])
    return scene


def _whole_array_sets(scene: sushi_prt.Scene) -> dict[str, np.ndarray]:
    """Each receiver's stored transfer by the formula in one piece: the float64 sum of its
    first Bounces passes, sliced to its order, reduced to its channels, cast to float32."""
    plan = plan_simulation(scene, 0, chunk_points=CHUNK)
    passes, _ = simulate(plan)
    out = {}
    for member in plan.receivers:
        material = member.material
        total = sum(passes[member.obj.name][: material.bounces])[:, :, : material.sh_order**2]
        out[member.obj.name] = to_channels(total, 3 if material.spectral else 1).astype(np.float32)
    return out


def _reversed(units):
    """An executor that returns a pass's units last first (as a farm may)."""
    results = [(k, next(run_here([unit]))[1]) for k, unit in enumerate(units)]
    yield from reversed(results)


def test_streamed_bake_is_the_whole_array_result(tmp_path, monkeypatch, streamed):
    expected = _whole_array_sets(mixed_scene())  # simulate() at tiny blocks: same numbers
    monkeypatch.setattr(passes_module, "BLOCK_ROWS", 1 << 30)
    assert _whole_array_sets(mixed_scene()).keys() == expected.keys()
    for name, transfer in _whole_array_sets(mixed_scene()).items():
        assert transfer.tobytes() == expected[name].tobytes(), name
    monkeypatch.setattr(passes_module, "BLOCK_ROWS", TINY_BLOCK)
    result = sushi_prt.bake(
        mixed_scene(), out=tmp_path / "bake", chunk_points=CHUNK, executor=_reversed
    )
    for name, transfer in expected.items():
        got = result.transfer(name)
        assert isinstance(got, np.memmap) and not got.flags.writeable, type(got)
        assert got.dtype == np.float32 and got.shape == transfer.shape, (got.shape, transfer.shape)
        assert got.tobytes() == transfer.tobytes(), f"{name}: streamed bake differs"
    in_memory = sushi_prt.bake(mixed_scene(), chunk_points=CHUNK)  # no folder: nothing streamed
    for name, transfer in expected.items():
        assert not isinstance(in_memory.transfer(name), np.memmap)
        assert in_memory.transfer(name).tobytes() == transfer.tobytes(), name


def test_streamed_files_are_the_in_memory_files(tmp_path, monkeypatch, streamed):
    sushi_prt.bake(mixed_scene(), out=tmp_path / "streamed", chunk_points=CHUNK)
    monkeypatch.setattr(store_module, "STREAM_BYTES", 1 << 40)
    monkeypatch.setattr(passes_module, "BLOCK_ROWS", 1 << 30)
    sushi_prt.bake(mixed_scene(), out=tmp_path / "in_memory", chunk_points=CHUNK)
    streamed_files, memory_files = _files(tmp_path / "streamed"), _files(tmp_path / "in_memory")
    assert streamed_files.keys() == memory_files.keys()
    for name, data in memory_files.items():
        assert streamed_files[name] == data, f"{name} differs"
    leftovers = [p for p in (tmp_path / "streamed").rglob("*") if p.name.startswith(".")]
    assert not leftovers and not (tmp_path / "streamed" / "units").exists(), leftovers


def test_memory_mapped_results_load_export_and_relight(tmp_path, monkeypatch, streamed):
    from sushi_prt.runtime.relight import relight

    scene = mixed_scene()
    streamed_result = sushi_prt.bake(scene, out=tmp_path / "bake", chunk_points=CHUNK)
    loaded = sushi_prt.BakeResult.load(tmp_path / "bake")  # STREAM_BYTES 0: every set mapped
    monkeypatch.setattr(store_module, "STREAM_BYTES", 1 << 40)
    in_memory = sushi_prt.bake(scene, chunk_points=CHUNK)
    loaded_in_memory = sushi_prt.BakeResult.load(tmp_path / "bake")
    for key, ts in loaded.sets.items():
        assert isinstance(ts.transfer, np.memmap), key
        assert not isinstance(loaded_in_memory.sets[key].transfer, np.memmap), key
        with pytest.raises(ValueError, match="read-only"):
            ts.transfer[0, 0, 0] = 1.0
    # a loaded result's metadata comes from the manifest (keys sorted): compare like with like
    pairs = [("streamed", streamed_result, in_memory), ("loaded", loaded, loaded_in_memory)]
    for label, mapped, held in pairs:
        sushi_prt.export(scene, mapped, tmp_path / f"{label}_mapped")
        sushi_prt.export(scene, held, tmp_path / f"{label}_held")
        files = _tree(tmp_path / f"{label}_held")
        assert any(name.startswith("cpca/") for name in files), sorted(files)
        assert _tree(tmp_path / f"{label}_mapped") == files, f"{label}: export differs"
        relit_mapped, relit_held = relight(scene, mapped), relight(scene, held)
        assert relit_mapped.keys() == relit_held.keys()
        for name, relit in relit_held.items():
            np.testing.assert_array_equal(relit_mapped[name].vertex, relit.vertex)
            if relit.image is not None:
                np.testing.assert_array_equal(relit_mapped[name].image, relit.image)


def _tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def test_killed_streaming_bakes_leave_no_partial_file(scene_file, reference, tmp_path, streamed):
    # every set streamed: kills land before, while and after set files are written
    rng = random.Random(7)
    for k in range(2):
        _kill_and_resume(scene_file, tmp_path / f"kill{k}", reference, rng)
        assert not list((tmp_path / f"kill{k}").rglob(".*")), "partial files left"


def test_kill_while_a_set_streams(scene_file, reference, tmp_path, streamed):
    """Kill the moment a set's temporary file exists: nothing under a final name, and the next
    bake removes the partial file and ends with the uninterrupted bytes."""
    out = tmp_path / "mid"
    env = dict(os.environ, SUSHI_PRT_CHUNK_POINTS=str(CHUNK))
    command = [sys.executable, "-m", "sushi_prt.cli", "bake", str(scene_file), "--out", str(out)]
    process = subprocess.Popen(
        [*command, "--no-progress"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        while process.poll() is None and not list((out / "transfer").glob(".*.tmp")):
            time.sleep(0.002)
        process.send_signal(signal.SIGKILL)
    finally:
        process.wait()
    partial = list((out / "transfer").glob(".*.tmp"))
    if not partial:
        pytest.skip("the bake finished before a partial file was seen")
    assert not (out / "manifest.json").exists()
    assert not list((out / "transfer").glob("*.npz")), "a set under its final name before save"
    _bake(scene_file, out)
    assert _files(out) == reference[0]
    assert not list(out.rglob(".*")), "partial files left after the resumed bake"


def test_non_finite_rows_fail_and_leave_no_file(tmp_path, streamed):
    from sushi_prt.baking.units import UnitResult
    from sushi_prt.base.errors import SushiPrtError

    def poisoned(units):  # one direct-pass value of the floor's second unit is NaN
        for k, result in run_here(units):
            values = np.array(result.values)
            if k == 1 and units[k].bounce == 1:
                assert units[k].receiver == "floor"
                values[3, 0] = np.nan
            yield k, UnitResult(values, result.rays_traced)

    out = tmp_path / "nan"
    with pytest.raises(SushiPrtError, match="non-finite transfer at .* of 'floor'"):
        sushi_prt.bake(mixed_scene(), out=out, chunk_points=CHUNK, executor=poisoned)
    folder = out / "transfer"
    left = sorted(p.name for p in folder.iterdir()) if folder.is_dir() else []
    assert left == [], left


def test_disk_full_while_streaming_keeps_earlier_results(tmp_path, monkeypatch, streamed):
    import errno

    from sushi_prt.base.errors import SushiPrtError

    out = tmp_path / "full"
    sushi_prt.bake(mixed_scene(), out=out, chunk_points=CHUNK, seed=5)
    before = _files(out)
    real = store_module.SetWriter.write

    def write(self, rows):
        if self.rows > 0:  # the first block goes in, the next finds the disk full
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self.path))
        real(self, rows)

    monkeypatch.setattr(store_module.SetWriter, "write", write)
    with pytest.raises(SushiPrtError, match="No space left on device") as caught:
        sushi_prt.bake(mixed_scene(), out=out, chunk_points=CHUNK)
    assert str(out) in str(caught.value)
    assert _files(out) == before, "earlier results changed"
    assert not list(out.rglob(".*")), "temporary files left"
