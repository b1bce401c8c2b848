"""Tests of sushi_prt.surface.texel: UV rasterisation, interpolation, dilation, target packing,
unwrap."""

from __future__ import annotations

import numpy as np
import pytest
from tolerances import TEXEL as TOL

from sushi_prt.base.errors import InputError
from sushi_prt.surface import texel


def _unit_square():
    uvs = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    return uvs, faces


def _grid(n, rng, jitter=0.3):
    """An n x n grid of quads over [0, 1]^2 (two triangles each), interior vertices jittered."""
    g = np.linspace(0.0, 1.0, n + 1)
    u, v = np.meshgrid(g, g, indexing="xy")
    uvs = np.column_stack([u.ravel(), v.ravel()])
    interior = (uvs > 0) & (uvs < 1)
    uvs = uvs + np.where(interior, rng.uniform(-jitter, jitter, uvs.shape) / n, 0.0)
    i = np.arange(n)
    a = (i[None, :] + (n + 1) * i[:, None]).ravel()
    quads = np.column_stack([a, a + 1, a + n + 2, a + n + 1])
    faces = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    return uvs, faces


@pytest.fixture(scope="module")
def sphere_layout():
    import trimesh

    mesh = trimesh.creation.icosphere(3)
    vmap, faces2, uvs = texel.unwrap(mesh.vertices, mesh.faces)
    return mesh, vmap, faces2, uvs


def _uv_area_texels(uvs, faces, resolution):
    w, h = resolution
    p = uvs * [w, h]
    d1 = p[faces[:, 1]] - p[faces[:, 0]]
    d2 = p[faces[:, 2]] - p[faces[:, 0]]
    return 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])


def _check_samples(samples):
    """Invariants every TexelSamples must satisfy."""
    w, h = samples.resolution
    flat = samples.xy[:, 1] * w + samples.xy[:, 0]
    assert len(np.unique(flat)) == len(flat), "a texel was sampled more than once"
    assert samples.coverage.shape == (h, w)
    assert samples.coverage.sum() == len(samples)
    assert samples.coverage[samples.xy[:, 1], samples.xy[:, 0]].all()
    s = samples.barycentric.sum(axis=1)
    err = np.abs(s - 1).max(initial=0.0)
    assert err <= TOL["bary_sum"], f"barycentric sum error {err} > {TOL['bary_sum']}"
    low = samples.barycentric.min(initial=0.0)
    assert low >= TOL["bary_min"], f"barycentric weight {low} < {TOL['bary_min']}"


# --------------------------------------------------------------------------------------------
# Rasterisation
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("conservative", [False, True])
def test_unit_square_covers_every_texel_once(conservative):
    uvs, faces = _unit_square()
    samples = texel.rasterize_uv(uvs, faces, (8, 8), conservative=conservative)
    _check_samples(samples)
    assert len(samples) == 64, f"{len(samples)} samples, expected 64"
    assert samples.inside.all()
    assert samples.coverage.all()
    # texels on the diagonal x + y = 7 lie on the shared edge: the lower face index wins
    on_edge = samples.xy.sum(axis=1) == 7
    assert (samples.face[on_edge] == 0).all()


def test_interpolated_positions_are_texel_centres():
    rng = np.random.default_rng(1)
    uvs, faces = _grid(7, rng)
    world_from_uv = rng.normal(size=(3, 2))
    offset = rng.normal(size=3)
    positions = uvs @ world_from_uv.T + offset
    samples = texel.rasterize_uv(uvs, faces, (37, 23), conservative=False)
    assert len(samples) == 37 * 23, "a grid covering [0,1]^2 must hit every texel centre"
    got = texel.interpolate(positions, faces, samples)
    want = texel.texel_centers(samples) @ world_from_uv.T + offset
    err = np.abs(got - want).max()
    assert err <= TOL["affine"], f"affine interpolation error {err} > {TOL['affine']}"
    uv_err = np.abs(texel.interpolate(uvs, faces, samples) - texel.texel_centers(samples)).max()
    assert uv_err <= TOL["affine"], f"UV error {uv_err} > {TOL['affine']}"


def test_texel_centre_convention():
    uvs, faces = _unit_square()
    samples = texel.rasterize_uv(uvs, faces, (4, 2))
    centres = texel.texel_centers(samples)
    top_left = (samples.xy[:, 0] == 0) & (samples.xy[:, 1] == 0)
    np.testing.assert_allclose(centres[top_left], [[0.125, 0.75]])


@pytest.mark.parametrize("resolution", [(32, 32), (64, 64), (256, 128)])
def test_xatlas_mesh_triangles_get_texels(sphere_layout, resolution):
    """Centre sampling: a triangle whose inscribed circle is wider than a texel diagonal holds a
    texel centre. (UV area >= 1 texel is not enough: at 64^2, six sphere triangles of area up to
    1.9 texels hold no centre.) Conservative: every texel a triangle overlaps has a sample, and
    once triangles span a few texels each of them gets its own."""
    _, _, faces2, uvs = sphere_layout
    area = _uv_area_texels(uvs, faces2, resolution)
    p = uvs[faces2] * resolution
    perimeter = np.linalg.norm(p - np.roll(p, 1, axis=1), axis=2).sum(axis=1)
    inradius = 2 * area / perimeter
    plain = texel.rasterize_uv(uvs, faces2, resolution, conservative=False)
    _check_samples(plain)
    assert plain.inside.all()
    hits = np.bincount(plain.face, minlength=len(faces2))
    missed = np.flatnonzero((inradius > np.sqrt(0.5)) & (hits == 0))
    assert len(missed) == 0, f"{len(missed)} triangle(s) with inradius > 0.707 got no texel"

    cons = texel.rasterize_uv(uvs, faces2, resolution, conservative=True)
    _check_samples(cons)
    _assert_footprints_covered(uvs, faces2, cons, np.random.default_rng(7))
    # the inside samples are unchanged by the conservative rule
    covered = plain.coverage[cons.xy[:, 1], cons.xy[:, 0]]
    assert np.array_equal(covered, cons.inside)
    if resolution == (256, 128):
        hits = np.bincount(cons.face, minlength=len(faces2))
        missed = np.flatnonzero((area > 0) & (hits == 0))
        assert len(missed) == 0, f"{len(missed)} triangle(s) got no texel, areas {area[missed]}"


def _assert_footprints_covered(uvs, faces, samples, rng, per_face=200):
    """Independent check: texels holding random interior points of any triangle have a sample."""
    w, h = samples.resolution
    r = rng.dirichlet(np.ones(3), size=(len(faces), per_face))  # (F, N, 3), strictly inside
    points = np.einsum("fnk,fkd->fnd", r, uvs[faces]).reshape(-1, 2)
    x = np.minimum((points[:, 0] * w).astype(int), w - 1)
    y = np.minimum(((1 - points[:, 1]) * h).astype(int), h - 1)
    hole = ~samples.coverage[y, x]
    assert not hole.any(), f"{int(hole.sum())} interior point(s) fall in uncovered texels"


def test_conservative_covers_every_overlapped_texel():
    rng = np.random.default_rng(2)
    uvs, faces = _grid(5, rng, jitter=0.45)
    resolution = (13, 11)
    samples = texel.rasterize_uv(uvs, faces, resolution)
    _check_samples(samples)
    _assert_footprints_covered(uvs, faces, samples, rng, per_face=400)


def test_conservative_samples_are_nearest_points():
    rng = np.random.default_rng(3)
    uvs = rng.uniform(0.1, 0.9, size=(30, 2))
    faces = np.arange(30).reshape(10, 3)  # ten independent, overlapping triangles
    w, h = 17, 19
    samples = texel.rasterize_uv(uvs, faces, (w, h))
    _check_samples(samples)
    border = ~samples.inside
    assert border.any()
    point = texel.interpolate(uvs, faces, samples) * [w, h]
    point[:, 1] = h - point[:, 1]
    centre = samples.xy + 0.5
    dist = np.linalg.norm(point - centre, axis=1)
    assert (dist[samples.inside] <= 1e-9).all()
    limit = np.sqrt(0.5) + TOL["closest"]
    assert (dist[border] <= limit).all(), f"max distance {dist[border].max()} > {limit}"


def test_needle_triangles_get_a_texel():
    """Isolated needles thinner than a texel: missed by centre sampling, kept by conservative."""
    w = h = 16
    needles = []
    for k in range(6):
        y0 = (2 * k + 1.0) / h  # a texel boundary row: no texel centre anywhere near
        x0 = 0.05 + 0.15 * k
        thin = 0.02 / h
        needles.append([[x0, y0], [x0 + 0.1, y0 + thin], [x0 + 0.1, y0]])
    needles.append([[0.51, 0.01], [0.53, 0.012], [0.52, 0.016]])  # tiny, inside one texel
    needles.append([[0.0, 0.98], [1.0, 0.981], [1.0, 0.98]])  # full-width sliver at an edge
    uvs = np.array(needles).reshape(-1, 2)
    faces = np.arange(len(uvs)).reshape(-1, 3)
    plain = texel.rasterize_uv(uvs, faces, (w, h), conservative=False)
    assert len(plain) == 0, f"centre sampling found {len(plain)} texel(s) in the needles"
    cons = texel.rasterize_uv(uvs, faces, (w, h), conservative=True)
    _check_samples(cons)
    hits = np.bincount(cons.face, minlength=len(faces))
    assert (hits >= 1).all(), f"texels per needle {hits}"
    assert not cons.inside.any()


def test_degenerate_triangles_are_skipped():
    uvs, faces = _unit_square()
    uvs = np.vstack([uvs, [[0.2, 0.2], [0.6, 0.6]]])
    faces = np.vstack([faces, [[4, 5, 2], [4, 4, 5]]])  # collinear, then a repeated vertex
    samples = texel.rasterize_uv(uvs, faces, (8, 8))
    assert len(samples) == 64
    assert set(np.unique(samples.face)) <= {0, 1}


def test_winding_does_not_matter():
    uvs, faces = _unit_square()
    a = texel.rasterize_uv(uvs, faces, (9, 7))
    b = texel.rasterize_uv(uvs, faces[:, ::-1], (9, 7))
    assert np.array_equal(a.xy, b.xy) and np.array_equal(a.face, b.face)
    np.testing.assert_allclose(a.barycentric, b.barycentric[:, ::-1], atol=1e-15)


def test_empty_layout():
    samples = texel.rasterize_uv(np.zeros((0, 2)), np.zeros((0, 3), dtype=int), (4, 4))
    assert len(samples) == 0 and not samples.coverage.any()


@pytest.mark.parametrize("bad", [[1.5, 0.5], [-1e-9, 0.5], [0.5, np.nan]])
def test_uvs_outside_unit_square_raise(bad):
    uvs, faces = _unit_square()
    uvs = uvs.copy()
    uvs[2] = bad
    with pytest.raises(InputError, match="vertex 2") as info:
        texel.rasterize_uv(uvs, faces, (8, 8))
    assert info.value.field == "uvs"


def test_bad_resolution_and_faces_raise():
    uvs, faces = _unit_square()
    with pytest.raises(InputError, match="resolution"):
        texel.rasterize_uv(uvs, faces, (0, 8))
    with pytest.raises(InputError, match="face indices"):
        texel.rasterize_uv(uvs, faces + 2, (8, 8))


def test_interpolate_normals_unit_length(sphere_layout):
    mesh, vmap, faces2, uvs = sphere_layout
    normals = np.asarray(mesh.vertex_normals)[vmap]
    samples = texel.rasterize_uv(uvs, faces2, (64, 64))
    n = texel.interpolate_normals(normals, faces2, samples)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    # on a sphere the interpolated position direction is close to the normal
    pos = texel.interpolate(np.asarray(mesh.vertices)[vmap], faces2, samples)
    cos = (n * pos / np.linalg.norm(pos, axis=1, keepdims=True)).sum(axis=1)
    assert cos.min() > 0.99, f"min cos {cos.min()}"
    with pytest.raises(InputError, match="zero length"):
        texel.interpolate_normals(np.zeros_like(normals), faces2, samples)


def test_samples_image_round_trip():
    rng = np.random.default_rng(4)
    uvs, faces = _grid(4, rng)
    samples = texel.rasterize_uv(uvs[:, ::-1], faces, (10, 6))
    values = rng.normal(size=(len(samples), 5))
    image = texel.samples_to_image(values, samples, fill=-7.0)
    assert image.shape == (6, 10, 5)
    assert np.array_equal(texel.image_to_samples(image, samples), values)
    assert (image[~samples.coverage] == -7.0).all()


# --------------------------------------------------------------------------------------------
# Dilation
# --------------------------------------------------------------------------------------------


def _chebyshev_distance(valid):
    from scipy import ndimage

    if not valid.any():
        return np.full(valid.shape, np.inf)
    return ndimage.distance_transform_cdt(~valid, metric="chessboard")


@pytest.mark.parametrize("width", [0, 1, 2, 5])
def test_dilation_reach_and_originals(width):
    rng = np.random.default_rng(5)
    valid = np.zeros((40, 50), dtype=bool)
    valid[5:12, 8:20] = True
    valid[25:27, 30:45] = True
    valid[38, 2] = True  # a single texel at the border
    image = rng.normal(size=(40, 50, 3)).astype(np.float32)
    out, grown = texel.dilate(image, valid, width)
    dist = _chebyshev_distance(valid)
    assert np.array_equal(grown, dist <= width), "grown region differs from Chebyshev <= width"
    assert np.array_equal(out[valid], image[valid]), "original texels changed"
    assert np.array_equal(out[~grown], image[~grown]), "texels beyond the gutter changed"
    # every gutter value is bit-identical to a chart texel at Chebyshev distance = its ring
    chart = image[valid]
    ys, xs = np.nonzero(valid)
    for y, x in zip(*np.nonzero(grown & ~valid), strict=True):
        match = (chart == out[y, x]).all(axis=1)
        ring = np.maximum(np.abs(ys[match] - y), np.abs(xs[match] - x))
        assert match.any() and ring.min() == dist[y, x], f"texel ({x}, {y})"


def test_dilation_constant_charts():
    valid = np.zeros((20, 20), dtype=bool)
    image = np.zeros((20, 20, 2))
    valid[2:8, 2:8] = True
    image[2:8, 2:8] = [3.0, -1.0]
    valid[12:18, 12:18] = True
    image[12:18, 12:18] = [5.0, 2.0]
    out, grown = texel.dilate(image, valid, 3)
    near_first = _chebyshev_distance(valid[:10, :10])
    assert (out[:10, :10][(near_first <= 3) & ~valid[:10, :10]] == [3.0, -1.0]).all()
    gutter = out[grown & ~valid]
    assert all(tuple(v) in {(3.0, -1.0), (5.0, 2.0)} for v in gutter)


def test_dilation_identity_and_errors():
    image = np.arange(12.0).reshape(3, 4)
    valid = image > 5
    out, grown = texel.dilate(image, valid, 0)
    assert np.array_equal(out, image) and np.array_equal(grown, valid)
    with pytest.raises(InputError):
        texel.dilate(image, valid, -1)
    with pytest.raises(InputError):
        texel.dilate(image, valid[:2], 1)


# --------------------------------------------------------------------------------------------
# Texture targets
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("channels", "n2", "needed"), [(1, 4, 1), (1, 9, 3), (3, 16, 12)])
def test_targets_needed(channels, n2, needed):
    assert texel.targets_needed(channels, n2) == needed


def test_pack_channel_major_order():
    uvs, faces = _unit_square()
    samples = texel.rasterize_uv(uvs, faces, (4, 4))
    channels, n2 = 3, 9
    transfer = np.broadcast_to(
        np.arange(channels * n2, dtype=np.float32).reshape(1, channels, n2),
        (len(samples), channels, n2),
    )
    images = texel.pack_channels(transfer, samples)
    assert len(images) == 7 and all(im.shape == (4, 4, 4) for im in images)
    flat = np.concatenate([im[1, 2] for im in images])  # one texel, all targets
    np.testing.assert_array_equal(flat[:27], np.arange(27))
    np.testing.assert_array_equal(flat[27:], 0.0)  # padding of the last target


@pytest.mark.parametrize("channels", [1, 3])
@pytest.mark.parametrize("n2", [4, 9, 36])
def test_targets_round_trip_bit_exact(tmp_path, sphere_layout, channels, n2):
    _, _, faces2, uvs = sphere_layout
    samples = texel.rasterize_uv(uvs, faces2, (48, 40))
    rng = np.random.default_rng(channels * 100 + n2)
    transfer = rng.normal(size=(len(samples), channels, n2)).astype(np.float32)
    images = texel.pack_channels(transfer, samples)
    names = [f"prt_{j}" for j in range(texel.targets_needed(channels, n2))]
    paths = texel.write_targets(tmp_path, names, images, 2, coverage=samples.coverage)
    assert all(p.is_file() for p in paths)
    back = texel.read_targets(tmp_path, names, channels, n2, samples)
    assert back.dtype == np.float32 and back.shape == transfer.shape
    assert np.array_equal(back.view(np.uint32), transfer.view(np.uint32))


def test_target_count_mismatch_raises(tmp_path):
    with pytest.raises(InputError, match="needs 12 four-channel targets") as info:
        texel.check_target_count(["a", "b"], 3, 16)
    assert info.value.field == "TexTargets"
    assert "SHOrder(4) Spectral(1)" in str(info.value) and "lists 2" in str(info.value)
    uvs, faces = _unit_square()
    samples = texel.rasterize_uv(uvs, faces, (4, 4))
    images = texel.pack_channels(np.zeros((len(samples), 1, 9)), samples)
    with pytest.raises(InputError, match="needs 3 four-channel targets") as info:
        texel.write_targets(tmp_path, ["a"], images, 0)
    assert info.value.field == "TexTargets"
    with pytest.raises(InputError, match="needs 3 four-channel targets"):
        texel.read_targets(tmp_path, ["a"], 1, 9, samples)


# --------------------------------------------------------------------------------------------
# Unwrapping
# --------------------------------------------------------------------------------------------


def test_unwrap_layout(sphere_layout):
    mesh, vmap, faces2, uvs = sphere_layout
    assert vmap.dtype == np.int64 and faces2.shape == mesh.faces.shape
    assert uvs.shape == (len(vmap), 2)
    assert ((uvs >= 0) & (uvs <= 1)).all()
    assert vmap.min() >= 0 and vmap.max() < len(mesh.vertices)
    assert faces2.min() >= 0 and faces2.max() < len(vmap)
    assert np.array_equal(vmap[faces2], mesh.faces)
    assert len(vmap) > len(mesh.vertices), "a closed sphere must be cut at seams"
