"""Generate the meshes, banner and sky of the bundled default scene, ``scenes/default/``.

The demo scene of the Sushi talk, rebuilt: a hall open at the front towards the camera, with a
tiled floor, side walls, a back wall and a gabled roof with four skylights; four columns, a
pedestal with a marble statue-like knot, and two banners on the back wall that the wind blows
(a glTF with a morph target). The meshes are committed; run this script only to change them
(it is deterministic)::

    .venv/bin/python scripts/make_default_scene.py

The hall's shell (a side wall, half of the back wall and half of the roof) is symmetric about
the plane x = 0: only its left half is generated, as three meshes (``wall_side``,
``back_wall_half``, ``roof_half``); the scene draws the right half as mirrored instances, the
talk's "instancing symmetric object pieces". Every shell mesh is one-sided, its front faces
(and normals) towards the inside of the hall.

The scene file ``hall.toml`` and the shaders are written by hand (the PRT index plan is at the
top of ``hall.toml``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1] / "scenes" / "default"

HALF_WIDTH = 6.0  # the hall spans x in [-6, 6] and z in [-6, 6] (metres); open at z = +6
WALL_HEIGHT = 4.5  # eaves
RIDGE_HEIGHT = 6.3  # the roof's ridge, at x = 0
SKYLIGHTS_X = (-4.25, -1.75)  # the left roof half's openings, x range (mirrored on the right)
SKYLIGHTS_Z = ((-4.5, -2.0), (0.0, 2.5))  # ... and their z ranges
# the statue's rings along the knot and vertices per ring: 11 520 vertices, >= 10 k for the
# subsurface pass's accuracy (5 760 before the demo scene)
STATUE_SEGMENTS = (480, 24)


def grid(size_x: float, size_z: float, nx: int, nz: int) -> trimesh.Trimesh:
    """A subdivided plane y = 0, normal +y, centred at the origin."""
    xs = np.linspace(-size_x / 2, size_x / 2, nx + 1)
    zs = np.linspace(-size_z / 2, size_z / 2, nz + 1)
    x, z = np.meshgrid(xs, zs, indexing="ij")
    vertices = np.stack([x.ravel(), np.zeros(x.size), z.ravel()], axis=1)
    return trimesh.Trimesh(vertices, _grid_faces(nx, nz), process=False)


def _grid_faces(nx: int, nz: int, keep: np.ndarray | None = None) -> np.ndarray:
    """Two triangles per cell of an (nx + 1) x (nz + 1) vertex grid (row-major: vertex
    i * (nz + 1) + j), wound so that the normal is Q x P for grid axes P (i) and Q (j): +y for
    (x, z); cells where ``keep (nx, nz)`` is False are left out."""
    idx = np.arange((nx + 1) * (nz + 1)).reshape(nx + 1, nz + 1)
    cells = np.ones((nx, nz), bool) if keep is None else keep
    a, b = idx[:-1, :-1][cells], idx[1:, :-1][cells]
    c, d = idx[1:, 1:][cells], idx[:-1, 1:][cells]
    return np.concatenate([np.stack([a, d, c], 1), np.stack([a, c, b], 1)])


def _compact(vertices: np.ndarray, faces: np.ndarray) -> trimesh.Trimesh:
    """The mesh without the vertices no face uses (in their original order)."""
    used = np.unique(faces)
    remap = np.full(len(vertices), -1)
    remap[used] = np.arange(len(used))
    return trimesh.Trimesh(vertices[used], remap[faces], process=False)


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


def wall_side() -> trimesh.Trimesh:
    """The left wall, x = -6, z in [-6, 6], y in [0, WALL_HEIGHT], facing +x (inwards)."""
    nz, ny = 48, 18
    z, y = np.meshgrid(
        np.linspace(-HALF_WIDTH, HALF_WIDTH, nz + 1),
        np.linspace(0.0, WALL_HEIGHT, ny + 1),
        indexing="ij",
    )
    vertices = np.stack([np.full(z.size, -HALF_WIDTH), y.ravel(), z.ravel()], axis=1)
    return trimesh.Trimesh(vertices, _grid_faces(nz, ny), process=False)  # (z, y): y x z = +x


def back_wall_half() -> trimesh.Trimesh:
    """The left half of the back wall, z = -6, x in [-6, 0], from the floor up to the roof
    (the gable: its top follows the roof's slope), facing +z (inwards)."""
    nx, ny = 24, 24
    x, v = np.meshgrid(
        np.linspace(-HALF_WIDTH, 0.0, nx + 1), np.linspace(0, 1, ny + 1), indexing="ij"
    )
    top = WALL_HEIGHT + (RIDGE_HEIGHT - WALL_HEIGHT) * (x + HALF_WIDTH) / HALF_WIDTH
    vertices = np.stack([x.ravel(), (v * top).ravel(), np.full(x.size, -HALF_WIDTH)], axis=1)
    # grid axes (x, y): the normal would be y x x = -z; reversed, it points into the hall
    return trimesh.Trimesh(vertices, _grid_faces(nx, ny)[:, ::-1], process=False)


def roof_half() -> trimesh.Trimesh:
    """The left half of the gabled roof, from the eave (x = -6, y = WALL_HEIGHT) up to the ridge
    (x = 0, y = RIDGE_HEIGHT), z in [-6, 6], with two skylight openings; facing down and
    inwards (its normal points into the hall)."""
    nx, nz = 24, 48
    xs = np.linspace(-HALF_WIDTH, 0.0, nx + 1)
    zs = np.linspace(-HALF_WIDTH, HALF_WIDTH, nz + 1)
    x, z = np.meshgrid(xs, zs, indexing="ij")
    y = WALL_HEIGHT + (RIDGE_HEIGHT - WALL_HEIGHT) * (x + HALF_WIDTH) / HALF_WIDTH
    vertices = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    cx, cz = (xs[:-1] + xs[1:]) / 2, (zs[:-1] + zs[1:]) / 2
    in_x = (cx > SKYLIGHTS_X[0]) & (cx < SKYLIGHTS_X[1])
    opening = np.zeros((nx, nz), bool)
    for z0, z1 in SKYLIGHTS_Z:
        opening |= in_x[:, None] & ((cz > z0) & (cz < z1))[None, :]
    # grid axes (x, z): the normal would be z x x = +y; reversed, it points into the hall
    return _compact(vertices, _grid_faces(nx, nz, ~opening)[:, ::-1])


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


def statue(segments: tuple[int, int] = STATUE_SEGMENTS) -> trimesh.Trimesh:
    """A (2, 3) torus knot tube: a statue-like object with self-shadowing; ``segments`` rings
    along the knot of that many vertices each."""
    n_t, n_a = segments
    t = np.linspace(0, 2 * np.pi, n_t + 1)[:-1]
    p, q, r_tube = 2, 3, 0.13
    radius = 0.45 + 0.2 * np.cos(q * t)
    curve = np.stack([radius * np.cos(p * t), 0.2 * np.sin(q * t), radius * np.sin(p * t)], 1)
    tangent = np.gradient(curve, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.cross(tangent, [0.0, 1.0, 0.0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    binormal = np.cross(tangent, normal)
    angles = np.linspace(0, 2 * np.pi, n_a + 1)[:-1]
    ring = (
        np.cos(angles)[None, :, None] * normal[:, None]
        + np.sin(angles)[None, :, None] * binormal[:, None]
    )
    vertices = (curve[:, None] + r_tube * ring).reshape(-1, 3)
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


BANNER_CENTRES_X = (-2.6, 2.6)  # two banners, either side of the statue
BANNER_SIZE = (1.2, 2.8)  # width, height (m)
BANNER_TOP = 4.1  # hung from a rod at this height
BANNER_Z = -5.7  # 0.3 m in front of the back wall


def banners() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two hanging banners in one mesh, at rest (flat, facing +z) and a morph target that blows
    them into the hall (their lower ends lifted forwards, with a ripple across them).
    Returns ``vertices (V, 3)``, ``faces (F, 3)`` and the target's ``deltas (V, 3)``."""
    nu, nv = 12, 28  # cells across and down each banner
    width, height = BANNER_SIZE
    parts, faces, deltas = [], [], []
    for k, centre in enumerate(BANNER_CENTRES_X):
        u, v = np.meshgrid(np.linspace(-0.5, 0.5, nu + 1), np.linspace(0, 1, nv + 1), indexing="ij")
        u, v = u.ravel(), v.ravel()  # v: 0 at the rod, 1 at the hem
        rest = np.stack([centre + width * u, BANNER_TOP - height * v, np.full(u.size, BANNER_Z)], 1)
        side = np.sign(centre)  # the pair is mirror-symmetric about x = 0
        forward = 0.9 * v**2 + 0.12 * np.sin(2 * np.pi * (1.5 * v + side * u)) * v
        deltas.append(np.stack([0.05 * side * v, 0.25 * v**3, forward], 1))  # hem: out, up
        faces.append(_grid_faces(nu, nv) + k * len(rest))  # axes (x, -y): (-y) x x = +z
        parts.append(rest)
    return np.concatenate(parts), np.concatenate(faces), np.concatenate(deltas)


def write_banner_glb(path: Path) -> tuple[int, int]:
    """The banners as a GLB: one mesh, one morph target ("wind") and an animation whose
    ``weights`` sampler has two keyframes, rest (t = 0 s, weight 0) and blown (t = 1.5 s,
    weight 1): the two frames ``BindFrame(0)`` and ``BindFrame(1)`` pose."""
    import pygltflib

    vertices, faces, deltas = banners()
    blobs, views, accessors = [], [], []

    def add(array: np.ndarray, component: int, kind: str, target: int | None = None) -> int:
        data = np.ascontiguousarray(array).tobytes()
        offset = sum(len(b) for b in blobs)
        blobs.append(data + b"\0" * (-len(data) % 4))
        views.append(
            pygltflib.BufferView(buffer=0, byteOffset=offset, byteLength=len(data), target=target)
        )
        flat = np.asarray(array).reshape(len(array), -1)
        accessors.append(
            pygltflib.Accessor(
                bufferView=len(views) - 1,
                componentType=component,
                count=len(array),
                type=kind,
                min=flat.min(0).tolist() if kind in ("VEC3", "SCALAR") else None,
                max=flat.max(0).tolist() if kind in ("VEC3", "SCALAR") else None,
            )
        )
        return len(accessors) - 1

    position = add(vertices.astype(np.float32), pygltflib.FLOAT, "VEC3", pygltflib.ARRAY_BUFFER)
    indices = add(
        faces.astype(np.uint32).ravel(),
        pygltflib.UNSIGNED_INT,
        "SCALAR",
        pygltflib.ELEMENT_ARRAY_BUFFER,
    )
    target = add(deltas.astype(np.float32), pygltflib.FLOAT, "VEC3", pygltflib.ARRAY_BUFFER)
    times = add(np.array([0.0, 1.5], np.float32), pygltflib.FLOAT, "SCALAR")
    weights = add(np.array([0.0, 1.0], np.float32), pygltflib.FLOAT, "SCALAR")
    gltf = pygltflib.GLTF2(
        scene=0,
        scenes=[pygltflib.Scene(nodes=[0])],
        nodes=[pygltflib.Node(name="banners", mesh=0)],
        meshes=[
            pygltflib.Mesh(
                name="banners",
                primitives=[
                    pygltflib.Primitive(
                        attributes=pygltflib.Attributes(POSITION=position),
                        indices=indices,
                        targets=[{"POSITION": target}],
                    )
                ],
                weights=[0.0],
                extras={"targetNames": ["wind"]},
            )
        ],
        animations=[
            pygltflib.Animation(
                name="wind",
                samplers=[pygltflib.AnimationSampler(input=times, output=weights)],
                channels=[
                    pygltflib.AnimationChannel(
                        sampler=0, target=pygltflib.AnimationChannelTarget(node=0, path="weights")
                    )
                ],
            )
        ],
        accessors=accessors,
        bufferViews=views,
        buffers=[pygltflib.Buffer(byteLength=sum(len(b) for b in blobs))],
    )
    gltf.set_binary_blob(b"".join(blobs))
    gltf.save(str(path))
    return len(vertices), len(faces)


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
        ("wall_side", wall_side()),
        ("back_wall_half", back_wall_half()),
        ("roof_half", roof_half()),
        ("column", column()),
        ("pedestal", pedestal()),
        ("statue", statue()),
    ]:
        mesh.export(meshes / f"{name}.ply", encoding="binary")
        print(f"{name}: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces")
    v, f = write_banner_glb(meshes / "banners.glb")
    print(f"banners: {v} vertices, {f} faces, 2 frames")
    from sushi_prt.base.imageio import write_exr, write_png

    write_exr(ROOT / "sky.exr", sky())
    (ROOT / "textures").mkdir(exist_ok=True)
    write_png(ROOT / "textures" / "floor_albedo.png", floor_albedo())


if __name__ == "__main__":
    main()
