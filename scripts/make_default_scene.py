"""Generate the meshes and sky of the bundled default scene, ``scenes/default/``.

A small hall in the spirit of the Sushi talk: a tiled floor and a back wall, four columns, a
pedestal and a statue-like knot on it. The meshes are committed; run this script only to change
them (it is deterministic)::

    .venv/bin/python scripts/make_default_scene.py

The scene file ``hall.toml`` and the shaders are written by hand: the three columns of one stone
are one bake (``column_left_front``) and two instances of it rotated about the vertical, with
blocker-only stand-ins for their shadows on the floor; the bluish column is its own bake.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1] / "scenes" / "default"


def grid(size_x: float, size_z: float, nx: int, nz: int) -> trimesh.Trimesh:
    """A subdivided plane y = 0, normal +y, centred at the origin."""
    xs = np.linspace(-size_x / 2, size_x / 2, nx + 1)
    zs = np.linspace(-size_z / 2, size_z / 2, nz + 1)
    x, z = np.meshgrid(xs, zs, indexing="ij")
    vertices = np.stack([x.ravel(), np.zeros(x.size), z.ravel()], axis=1)
    idx = np.arange(vertices.shape[0]).reshape(nx + 1, nz + 1)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, d, c], 1), np.stack([a, c, b], 1)])
    return trimesh.Trimesh(vertices, faces, process=False)


def floor() -> trimesh.Trimesh:
    """The floor, with UVs spanning [0, 1]² (it is baked per texel) and a checker albedo map."""
    mesh = grid(12.0, 12.0, 48, 48)
    x, z = mesh.vertices[:, 0], mesh.vertices[:, 2]
    uv = np.stack([x / 12.0 + 0.5, 0.5 - z / 12.0], axis=1)
    mesh.visual = trimesh.visual.TextureVisuals(uv=uv)
    return mesh


def floor_albedo(size: int = 256) -> np.ndarray:
    """8 x 8 stone tiles, linear RGB (written as an sRGB PNG)."""
    cells = (np.arange(size) * 8) // size
    tile = (cells[:, None] + cells[None, :]) % 2 == 0
    light, dark = np.array([0.58, 0.52, 0.42]), np.array([0.26, 0.24, 0.21])
    return np.where(tile[..., None], light, dark).astype(np.float32)


def back_wall() -> trimesh.Trimesh:
    mesh = grid(12.0, 5.0, 48, 20)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    mesh.apply_translation([0.0, 2.5, -6.0])
    return mesh


def hard_edged(mesh: trimesh.Trimesh, max_edge: float = 0.12) -> trimesh.Trimesh:
    """``mesh`` with its vertices split at hard edges (faces meeting at more than 30°) and its
    triangles split until no edge is longer than ``max_edge``. Per-vertex transfer needs
    vertices across flat faces, and its interpolated normals must be the face normals at hard
    edges, as a flat-shaded reference sees them."""
    smooth = trimesh.graph.smooth_shade(mesh, angle=np.radians(30.0))
    vertices, faces = trimesh.remesh.subdivide_to_size(smooth.vertices, smooth.faces, max_edge)
    return trimesh.Trimesh(vertices, faces, process=False)


def boxes(*specs) -> trimesh.Trimesh:
    """Union (concatenation) of axis-aligned boxes given as (size, centre), hard-edged."""
    parts = []
    for size, centre in specs:
        box = trimesh.creation.box(extents=size)
        box.apply_translation(centre)
        parts.append(hard_edged(box))
    return trimesh.util.concatenate(parts)


def column() -> trimesh.Trimesh:
    shaft = trimesh.creation.cylinder(radius=0.28, height=3.6, sections=32)  # along z
    shaft.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    shaft.apply_translation([0, 0.2 + 1.8, 0])
    shaft = hard_edged(shaft, 0.15)
    base = boxes(((0.8, 0.2, 0.8), (0, 0.1, 0)), ((0.8, 0.2, 0.8), (0, 3.9, 0)))
    return trimesh.util.concatenate([shaft, base])


def pedestal() -> trimesh.Trimesh:
    return boxes(
        ((1.6, 0.15, 1.6), (0, 0.075, 0)),
        ((1.2, 0.9, 1.2), (0, 0.6, 0)),
        ((1.4, 0.12, 1.4), (0, 1.11, 0)),
    )


def statue() -> trimesh.Trimesh:
    """A (2, 3) torus knot tube: a statue-like object with self-shadowing."""
    t = np.linspace(0, 2 * np.pi, 241)[:-1]
    p, q, r_tube = 2, 3, 0.13
    radius = 0.45 + 0.2 * np.cos(q * t)
    curve = np.stack([radius * np.cos(p * t), 0.2 * np.sin(q * t), radius * np.sin(p * t)], 1)
    tangent = np.gradient(curve, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.cross(tangent, [0.0, 1.0, 0.0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    binormal = np.cross(tangent, normal)
    angles = np.linspace(0, 2 * np.pi, 25)[:-1]
    ring = (
        np.cos(angles)[None, :, None] * normal[:, None]
        + np.sin(angles)[None, :, None] * binormal[:, None]
    )
    vertices = (curve[:, None] + r_tube * ring).reshape(-1, 3)
    n_t, n_a = len(t), len(angles)
    i, j = np.meshgrid(np.arange(n_t), np.arange(n_a), indexing="ij")
    a = (i * n_a + j).ravel()
    b = (((i + 1) % n_t) * n_a + j).ravel()
    c = (((i + 1) % n_t) * n_a + (j + 1) % n_a).ravel()
    d = (i * n_a + (j + 1) % n_a).ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    if mesh.volume < 0:
        mesh.invert()
    mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    mesh.apply_translation([0, 1.17 + 0.65, 0])
    return mesh


def sky(width: int = 128, height: int = 64) -> np.ndarray:
    """Lat-long sky (Mitsuba envmap convention, Y up): blue zenith, bright horizon, dark ground."""
    from sushi_prt.sh.projection import latlong_directions

    up = latlong_directions(height, width)[..., 1:2]
    zenith = np.array([0.25, 0.45, 0.9])
    horizon = np.array([0.9, 0.9, 0.85])
    ground = np.array([0.12, 0.1, 0.08])
    above = horizon + (zenith - horizon) * np.clip(up, 0, 1) ** 0.6
    return np.where(up > 0, above, ground).astype(np.float32)


def main() -> None:
    meshes = ROOT / "meshes"
    meshes.mkdir(parents=True, exist_ok=True)
    for name, mesh in [
        ("floor", floor()),
        ("back_wall", back_wall()),
        ("column", column()),
        ("pedestal", pedestal()),
        ("statue", statue()),
    ]:
        mesh.export(meshes / f"{name}.ply", encoding="binary")
        print(f"{name}: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces")
    from sushi_prt.base.imageio import write_exr, write_png

    write_exr(ROOT / "sky.exr", sky())
    (ROOT / "textures").mkdir(exist_ok=True)
    write_png(ROOT / "textures" / "floor_albedo.png", floor_albedo())


if __name__ == "__main__":
    main()
