"""Shared test helpers: small meshes built in numpy, Mitsuba set up once, the CLI."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest


def cli(*args) -> subprocess.CompletedProcess:
    """``sushi-prt ARGS`` in a subprocess (``python -m sushi_prt.cli``), output captured."""
    command = [sys.executable, "-m", "sushi_prt.cli", *(str(a) for a in args)]
    return subprocess.run(command, capture_output=True, text=True, check=False)


@pytest.fixture(scope="session", autouse=True)
def _own_table_cache(tmp_path_factory):
    """The suite builds the tabulated profile's walk tables into its own cache (never reads a
    user's ``~/.cache/sushi-prt``), so a run on a fresh machine and here do the same work."""
    patch = pytest.MonkeyPatch()
    patch.setenv("SUSHI_PRT_CACHE", str(tmp_path_factory.mktemp("cache")))
    yield
    patch.undo()


@pytest.fixture(scope="session")
def mi():
    """Mitsuba with sushi-prt's variant and plugins."""
    from sushi_prt.base.backend import mitsuba

    return mitsuba()


def interrupt_after_saves(monkeypatch, units: int, run) -> None:
    """Run ``run()`` (a bake into a folder) as if killed once it has saved ``units`` unit
    files: the journal's next ``atomic_write`` raises ``KeyboardInterrupt`` (which the test
    expects), and the real one is put back afterwards."""
    from sushi_prt.baking import journal

    real = journal.atomic_write
    written = []

    def write(path, writer, suffix=".tmp"):
        if len(written) == units:
            raise KeyboardInterrupt  # stands for the kill
        real(path, writer, suffix)
        written.append(path)

    monkeypatch.setattr(journal, "atomic_write", write)
    with pytest.raises(KeyboardInterrupt):
        run()
    monkeypatch.setattr(journal, "atomic_write", real)


def sphere_samples(n: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Fibonacci points (n, 3) on a sphere and equal areas (n,) = 4πR²/n."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    s = np.sqrt(1.0 - z * z)
    points = radius * np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)
    return points, np.full(n, 4.0 * np.pi * radius**2 / n)


def grid_plane(size: float = 2.0, n: int = 8, y: float = 0.0):
    """A subdivided square in the plane y = const, front face +y: (vertices, faces)."""
    xs = np.linspace(-size / 2, size / 2, n + 1)
    x, z = np.meshgrid(xs, xs, indexing="ij")
    vertices = np.stack([x.ravel(), np.full(x.size, y), z.ravel()], axis=1)
    idx = np.arange(len(vertices)).reshape(n + 1, n + 1)
    a, b, c, d = (
        idx[:-1, :-1].ravel(),
        idx[1:, :-1].ravel(),
        idx[1:, 1:].ravel(),
        idx[:-1, 1:].ravel(),
    )
    faces = np.concatenate([np.stack([a, d, c], 1), np.stack([a, c, b], 1)])
    return vertices, faces


def icosphere(subdivisions: int = 3, radius: float = 1.0, centre=(0.0, 0.0, 0.0)):
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(sphere.vertices) + np.asarray(centre), np.asarray(sphere.faces)


def annulus(inner: float, outer: float, height: float, segments: int = 256):
    """A flat ring at y = height: (vertices, faces). Radii grow geometrically from ``inner`` to
    ``outer`` so that no triangle is needle-thin (long slivers leak rays through shared edges)."""
    angle = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([np.cos(angle), np.zeros_like(angle), np.sin(angle)], axis=1)
    step = 1.0 + 2 * np.pi / segments  # radial step ~ tangential step: near-square quads
    radii = inner * step ** np.arange(int(np.ceil(np.log(outer / inner) / np.log(step))) + 1)
    radii[-1] = max(radii[-1], outer)
    vertices = np.concatenate([ring * r for r in radii]) + [0.0, height, 0.0]
    i = np.arange(segments)
    j = (i + 1) % segments
    faces = []
    for k in range(len(radii) - 1):
        a, b = k * segments, (k + 1) * segments
        faces += [np.stack([a + i, a + j, b + j], 1), np.stack([a + i, b + j, b + i], 1)]
    return vertices, np.concatenate(faces)


def hard_edged_box(size=1.0, n=6):
    """A box of six separately tessellated sides (split vertices at the edges, so the vertex
    normals PRT interpolates are the face normals the flat-shaded path tracer sees)."""
    v, f = grid_plane(size, n, y=size / 2)
    sides = []
    for axis, angle in [(0, 0), (0, 90), (0, 180), (0, 270), (2, 90), (2, 270)]:
        c, s = np.cos(np.radians(angle)), np.sin(np.radians(angle))
        r = np.eye(3)
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
        sides.append(v @ r.T)
    vertices = np.concatenate(sides) + [0.0, size / 2, 0.0]
    faces = np.concatenate([f + k * len(v) for k in range(6)])
    return vertices, faces
