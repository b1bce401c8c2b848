"""The bake farm on Ray (:mod:`sushi_prt.baking.farm`): a farm bake gives the same bytes as a
local one, every unit is computed and saved once by the driver, a worker killed mid-unit has
its unit run again with nothing lost or saved twice, a farm bake whose driver was killed is
resumed, and bad set-ups (Ray not installed, an unreachable cluster, a bad ``--farm``) fail at
once with a message that says what to do.

One local Ray instance of 2 CPUs serves the module (the 2-worker cluster of the fault test).
Its workers run a setup hook that can kill a worker once: after a bounce unit is computed and
before its result is returned, when the test has created an "arm" file (whoever removes the
file is the worker that dies, so it happens once)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import ray
import trimesh
from conftest import grid_plane, icosphere, interrupt_after_saves

import sushi_prt
from sushi_prt.baking import farm as farm_module
from sushi_prt.baking import journal as journal_module
from sushi_prt.base.errors import SetupError, SushiPrtError
from sushi_prt.cli import main as cli_main

CHUNK = 24  # points per unit: several units per pass
OBJECT_STORE_BYTES = 200 * 2**20
FAIL_FAST_S = 15.0  # an unreachable cluster: the 5 s connect timeout, Python's start-up, margin

SCENE = """
[scene]
name = "farm"

[[object]]
name = "floor"
mesh = "floor.ply"
shader = "floor.fx"
texel_resolution = 8

[[object]]
name = "ball"
mesh = "ball.ply"
shader = "ball.fx"
"""


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    """A plane under a ball: PRT 0 the floor's vertices and texels with a bounce (the ball's
    vertices simulated too, for the bounce to gather), PRT 1 the ball over the floor."""
    root = tmp_path_factory.mktemp("farm_scene")
    v, f = grid_plane(3.0, 12)
    trimesh.Trimesh(v, f, process=False).export(root / "floor.ply")
    v, f = icosphere(2, 0.5, (0.0, 0.6, 0.0))
    trimesh.Trimesh(v, f, process=False).export(root / "ball.ply")
    (root / "floor.fx").write_text(
        "/*PRT\nPrtReceiver0 SHOrder(2) Rays(64) Spectral(1) Bounces(2) "
        'TexTargets("t0", "t1", "t2") PrtBlocker1\n*/\n'
    )
    (root / "ball.fx").write_text("/*PRT\nPrtBlocker0 PrtReceiver1 SHOrder(2) Rays(32)\n*/\n")
    (root / "scene.toml").write_text(SCENE)
    return root / "scene.toml"


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A local 2-CPU Ray instance for the module; yields the path of its workers' arm file."""
    arm = tmp_path_factory.mktemp("farm_fault") / "arm"
    ray.init(
        num_cpus=2,
        include_dashboard=False,
        object_store_memory=OBJECT_STORE_BYTES,
        runtime_env={"worker_process_setup_hook": _fault_hook(str(arm))},
        log_to_driver=False,
    )
    try:
        yield arm
    finally:
        ray.shutdown()


@pytest.fixture(scope="module")
def farm(cluster):
    with farm_module.RayExecutor(cpus_per_unit=1) as executor:  # 2 workers at once
        yield executor


def _bake(scene_file, out, **kwargs):
    return sushi_prt.bake(sushi_prt.Scene.load(scene_file), out=out, chunk_points=CHUNK, **kwargs)


def _files(out: Path) -> dict[str, bytes]:
    """The bytes of a bake's results: manifest and transfer files."""
    paths = [out / "manifest.json", *sorted((out / "transfer").glob("*.npz"))]
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in paths}


def _unit_files(out: Path) -> list[Path]:
    root = out / journal_module.UNITS_DIR
    return sorted(p for p in root.glob("*/*.npz") if not p.name.startswith("."))


@pytest.fixture(scope="module")
def reference(scene_file, tmp_path_factory):
    """A local bake: its files and unit counts."""
    out = tmp_path_factory.mktemp("farm_reference")
    result = _bake(scene_file, out)
    return _files(out), result.units


def _count_saves(monkeypatch) -> list[str]:
    """Record the file name of every unit the driver saves."""
    saved = []
    real = journal_module.UnitJournal.save

    def save(self, unit, result):
        saved.append(self.path(unit).name)
        real(self, unit, result)

    monkeypatch.setattr(journal_module.UnitJournal, "save", save)
    return saved


def _check_saved_once(saved: list[str], counts: dict) -> None:
    duplicates = sorted({name for name in saved if saved.count(name) > 1})
    assert not duplicates, f"units saved twice: {duplicates}"
    assert len(saved) == counts["total"], (len(saved), counts["total"])


def test_farm_bake_is_the_local_bake(scene_file, reference, farm, tmp_path, monkeypatch):
    files, counts = reference
    assert counts["total"] >= 20, counts  # several units per pass, both passes, both indices
    saved = _count_saves(monkeypatch)
    result = _bake(scene_file, tmp_path / "farm", executor=farm)
    assert _files(tmp_path / "farm") == files, "farm bake differs from the local bake"
    assert result.units == counts, (result.units, counts)
    _check_saved_once(saved, counts)
    assert not (tmp_path / "farm" / journal_module.UNITS_DIR).exists()


def test_a_killed_worker_loses_nothing(scene_file, reference, farm, cluster, tmp_path, monkeypatch):
    files, counts = reference
    killed = Path(f"{cluster}.killed")
    cluster.write_text("armed")
    saved = _count_saves(monkeypatch)
    result = _bake(scene_file, tmp_path / "faulty", executor=farm)
    assert not cluster.exists() and killed.is_file(), "no worker was killed"
    pid = int(killed.read_text())
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # that worker is gone; its unit ran again on another
    assert _files(tmp_path / "faulty") == files, "farm bake with a killed worker differs"
    assert result.units["computed"] == counts["total"], result.units
    _check_saved_once(saved, counts)


def test_a_unit_lost_beyond_its_retries_is_an_error(scene_file, cluster, tmp_path):
    cluster.write_text("armed")
    with farm_module.RayExecutor(max_retries=0) as executor:
        assert executor.cpus_per_unit == 2, executor.cpus_per_unit  # default: a whole node
        with pytest.raises(SushiPrtError, match=r"lost on the farm after 0 retries"):
            _bake(scene_file, tmp_path / "lost", executor=executor)
    assert not cluster.exists(), "no worker was killed"


def test_workers_of_other_versions_are_refused(scene_file, farm, tmp_path, monkeypatch):
    """A worker whose package versions differ from the driver's would not give the same
    bytes: its unit fails with the worker's error, raised here as it was raised there."""
    expected = dict(farm._expected, versions={"sushi-prt": "0.0.0-other"})
    monkeypatch.setattr(farm, "_expected", expected)
    with pytest.raises(SetupError, match="install the same versions everywhere"):
        _bake(scene_file, tmp_path / "versions", executor=farm)


def test_a_stopped_farm_bake_resumes(scene_file, reference, farm, tmp_path, monkeypatch):
    """The driver stops (as if killed) after saving some units, with tasks still in flight;
    the next farm bake into the folder computes only the rest."""
    files, counts = reference
    out = tmp_path / "stopped"
    stop_after = counts["total"] // 2
    interrupt_after_saves(monkeypatch, stop_after, lambda: _bake(scene_file, out, executor=farm))
    assert len(_unit_files(out)) == stop_after
    saved = _count_saves(monkeypatch)
    result = _bake(scene_file, out, executor=farm)
    assert _files(out) == files
    assert result.units["resumed"] == stop_after, result.units
    assert result.units["computed"] == counts["total"] - stop_after, result.units
    assert len(saved) == len(set(saved)) == counts["total"] - stop_after


def test_a_killed_cli_farm_driver_resumes(scene_file, reference, farm, tmp_path):
    """``sushi-prt bake --farm ray`` on the module's cluster (``$RAY_ADDRESS``), SIGKILLed once
    a few units are saved; a farm bake into the folder resumes it."""
    files, counts = reference
    out = tmp_path / "cli"
    env = dict(
        os.environ,
        SUSHI_PRT_CHUNK_POINTS=str(CHUNK),
        RAY_ADDRESS=ray.get_runtime_context().gcs_address,
    )
    command = [sys.executable, "-m", "sushi_prt.cli", "bake", str(scene_file), "--out", str(out)]
    process = subprocess.Popen(
        [*command, "--farm", "ray", "--no-progress"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + 60
        while process.poll() is None and len(_unit_files(out)) < 4:
            assert time.monotonic() < deadline, "the CLI farm bake saved no unit in 60 s"
            time.sleep(0.005)
        process.send_signal(signal.SIGKILL)
    finally:
        _, stderr = process.communicate()
    assert process.returncode == -signal.SIGKILL, (process.returncode, stderr.decode())
    saved = len(_unit_files(out))
    assert not (out / "manifest.json").is_file(), "killed before the end"
    result = _bake(scene_file, out, executor=farm)
    assert _files(out) == files
    assert result.units["resumed"] == saved, (result.units, saved)
    assert result.units["computed"] == counts["total"] - saved, (result.units, saved)


@pytest.mark.slow
def test_a_ray_client_farm_bake_is_the_local_bake(scene_file, reference, cluster, tmp_path):
    """``sushi-prt bake --farm ray://HOST:PORT`` through a Ray Client server on the module's
    cluster (started as ``ray start --head`` starts it) has the local bake's bytes."""
    files, _ = reference
    node = next(n for n in ray.nodes() if n["Alive"])
    agent = f"{node['NodeManagerAddress']}:{node['RuntimeEnvAgentPort']}"
    port = _free_port()
    server = subprocess.Popen(
        [sys.executable, "-m", "ray.util.client.server", "--mode=proxy", "--host=127.0.0.1"]
        + [f"--port={port}", f"--address={ray.get_runtime_context().gcs_address}"]
        + [f"--runtime-env-agent-address=http://{agent}"]
        + [f"--node-id={node['NodeID']}"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # its own process group: the servers it starts end with it
    )
    address = f"ray://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                farm_module._check_reachable(address)
                break
            except SushiPrtError:
                assert time.monotonic() < deadline, "the Ray Client server did not start"
                time.sleep(0.5)
        out = tmp_path / "client"
        env = dict(os.environ, SUSHI_PRT_CHUNK_POINTS=str(CHUNK))
        command = [sys.executable, "-m", "sushi_prt.cli", "bake", str(scene_file)]
        done = subprocess.run(
            [*command, "--out", str(out), "--farm", address, "--no-progress"],
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
            check=False,
        )
    finally:
        os.killpg(server.pid, signal.SIGKILL)
        server.wait()
    assert done.returncode == 0, done.stderr
    assert _files(out) == files


def test_without_ray_says_which_extra_to_install(scene_file, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    with pytest.raises(SetupError, match=r"pip install 'sushi-prt\[farm\]'"):
        farm_module.RayExecutor()
    code = cli_main(["bake", str(scene_file), "--out", str(tmp_path / "x"), "--farm", "ray"])
    err = capsys.readouterr().err
    assert code == 1 and "pip install 'sushi-prt[farm]'" in err, (code, err)
    assert not (tmp_path / "x").exists(), "a bake started without its executor"


def test_an_unreachable_cluster_fails_fast_naming_it(scene_file, tmp_path):
    port = _free_port()
    address = f"ray://127.0.0.1:{port}"
    start = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-m", "sushi_prt.cli", "bake", str(scene_file), "--out", str(tmp_path)]
        + ["--farm", address, "--no-progress"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    seconds = time.monotonic() - start
    assert done.returncode == 1 and address in done.stderr, (done.returncode, done.stderr)
    assert seconds < FAIL_FAST_S, f"took {seconds:.1f} s (limit {FAIL_FAST_S} s)"


@pytest.mark.parametrize("address", ["203.0.113.1:6379", "ray://203.0.113.1:10001"])
def test_an_address_without_ray_fails_within_the_timeout(monkeypatch, address):
    """TEST-NET-3 (RFC 5737) routes nowhere: the TCP connection times out, or where a proxy
    accepts every connection (as in some sandboxes) the gRPC call finds no Ray service there;
    either way within the connect timeout, not after Ray's retries."""
    monkeypatch.setattr(farm_module, "CONNECT_TIMEOUT_S", 1.0)
    start = time.monotonic()
    with pytest.raises(SushiPrtError, match=address.replace(".", r"\.")) as caught:
        farm_module._check_reachable(address)  # what RayExecutor(address) does first
    seconds = time.monotonic() - start
    assert seconds < 2 * 1.0 + 1.0, f"took {seconds:.1f} s with a 1 s timeout: {caught.value}"


@pytest.mark.parametrize("spec", ["dask", "ray:", "ray://", "rays://host:1"])
def test_a_bad_farm_value_is_refused(scene_file, tmp_path, capsys, spec):
    code = cli_main(["bake", str(scene_file), "--out", str(tmp_path / "x"), "--farm", spec])
    err = capsys.readouterr().err
    assert code == 2 and repr(spec) in err and "ray://HOST:PORT" in err, (code, err)


def _free_port() -> int:
    """A local TCP port nothing listens on (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _fault_hook(arm: str):
    """The workers' setup hook: wrap ``run_unit`` so that, while ``arm`` exists, the first
    worker to finish a bounce unit removes it, notes its pid in ``arm.killed`` and dies by
    SIGKILL before returning the result (pickled by value: a closure)."""

    def hook() -> None:
        import os
        import signal

        from sushi_prt.baking import runner

        real = runner.run_unit

        def run_unit(unit):
            result = real(unit)
            if unit.bounce < 2:
                return result
            try:
                os.unlink(arm)  # atomic: one worker wins
            except FileNotFoundError:
                return result
            with open(f"{arm}.killed", "w") as stream:
                stream.write(str(os.getpid()))
            os.kill(os.getpid(), signal.SIGKILL)
            return result

        runner.run_unit = run_unit

    return hook
