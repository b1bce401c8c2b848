"""CPCA compression (sushi_prt.runtime.cpca): exactness, Eckart–Young, determinism, the
high-quality iteration, D3DX's normalisation and the stored (quantised) precision, compressed
relighting, option checks, cluster borders per texel, export."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import grid_plane, icosphere
from tolerances import CPCA as TOL
from tolerances import U32

import sushi_prt
from sushi_prt.base.errors import HeaderError, InputError
from sushi_prt.base.imageio import read_exr
from sushi_prt.base.mesh import MeshData
from sushi_prt.config.header import parse_shader_text
from sushi_prt.runtime import cpca as cp
from sushi_prt.runtime.export import texel_samples_of
from sushi_prt.runtime.relight import index_lighting
from sushi_prt.sh.transfer import exit_radiance
from sushi_prt.surface import textures


def clustered_transfer(n=3000, channels=3, n2=9, groups=4, rank=3, seed=1) -> np.ndarray:
    """``(n, channels, n2) float32``: ``groups`` affine subspaces of dimension ``rank`` plus
    1 % noise — data CPCA is made for."""
    rng = np.random.default_rng(seed)
    d = channels * n2
    centres = rng.normal(size=(groups, d)) * 2.0
    spans = rng.normal(size=(groups, rank, d))
    label = rng.integers(groups, size=n)
    latent = rng.normal(size=(n, rank))
    x = centres[label] + np.einsum("nr,nrd->nd", latent, spans[label])
    x += 0.01 * rng.normal(size=(n, d))
    return x.reshape(n, channels, n2).astype(np.float32)


def relative_error(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


# --- The compression ---------------------------------------------------------------------------


@pytest.mark.parametrize("high_quality", [False, True])
def test_shapes_and_dtypes(high_quality):
    x = clustered_transfer()
    c = sushi_prt.cpca(x, clusters=5, weights=8, high_quality=high_quality, seed=3)
    assert c.reconstruct().shape == x.shape and c.reconstruct().dtype == np.float32
    assert c.cluster.shape == (3000,) and c.cluster.dtype == np.uint8
    assert c.weights.shape == (3000, 8) and c.weights.dtype == np.float32
    assert c.mean.shape == (5, 27) and c.basis.shape == (5, 8, 27)
    flat = sushi_prt.cpca(x.reshape(3000, 27), clusters=5, weights=8, seed=3)
    assert flat.reconstruct().shape == (3000, 27)
    assert c.nbytes == 3000 * (8 * 4 + 1) + 5 * 27 * 4 + 5 * 8 * 27 * 4
    assert c.raw_nbytes == 3000 * 27 * 4


def test_full_rank_weights_reconstruct_exactly():
    """With 4v >= D every cluster's basis spans the whole space: exact to float32 rounding."""
    x = clustered_transfer()
    c = sushi_prt.cpca(x, clusters=4, weights=27)
    err = relative_error(c.reconstruct(), x)
    assert err < TOL["exact_per_coefficient"] * 27, err


def test_small_clusters_reconstruct_exactly():
    """A cluster of at most r + 1 samples lies in its mean + r directions: exact."""
    x = clustered_transfer(n=12)
    c = sushi_prt.cpca(x, clusters=3, weights=11)  # 12 samples: no cluster exceeds 12 = r + 1
    assert relative_error(c.reconstruct(), x) < TOL["exact_per_coefficient"] * 27


@pytest.mark.parametrize("rank", [1, 4, 12])
def test_one_cluster_is_plain_pca_eckart_young(rank):
    """One cluster: the rank-r error equals the optimum, the tail of numpy's SVD spectrum."""
    x = clustered_transfer().reshape(3000, 27).astype(np.float64)
    c = sushi_prt.cpca(x, clusters=1, weights=rank)
    centred = x - x.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    optimum = float((s[rank:] ** 2).sum())
    ours = float(((c.reconstruct() - x) ** 2).sum())
    assert abs(ours - optimum) <= TOL["eckart_young"] * optimum, (ours, optimum)
    assert np.all(c.cluster == 0)


@pytest.mark.parametrize("high_quality", [False, True])
def test_deterministic_for_a_seed(high_quality):
    x = clustered_transfer()
    a, b = (sushi_prt.cpca(x, 6, 4, high_quality, seed=7) for _ in range(2))
    for name in ("mean", "basis", "cluster", "weights"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


@pytest.mark.parametrize("clusters, weights", [(2, 4), (4, 4), (8, 8)])
def test_high_quality_is_better_than_fast(clusters, weights):
    """The iteration starts from the fast result and keeps its best state: never worse; on
    data k-means cuts across subspaces, strictly better."""
    x = clustered_transfer(groups=6, rank=6)
    fast = sushi_prt.cpca(x, clusters, weights, high_quality=False)
    best = sushi_prt.cpca(x, clusters, weights, high_quality=True)
    assert best.nbytes == fast.nbytes
    assert best.rms_error(x) < fast.rms_error(x), (best.rms_error(x), fast.rms_error(x))


def test_moments_follow_moved_samples():
    """The high-quality refit's per-cluster moments, updated with the samples that moved,
    equal moments summed afresh for the new assignment (float64 sums of the same terms)."""
    x = clustered_transfer(n=2000).reshape(2000, -1)
    rng = np.random.default_rng(4)
    labels = rng.integers(4, size=len(x))
    origin = np.stack([x[labels == c].mean(axis=0) for c in range(4)])
    moments = cp._Moments(x, labels, 4, origin)
    moved = np.sort(rng.choice(len(x), 300, replace=False))
    new = labels.copy()
    new[moved] = rng.integers(4, size=len(moved))
    moments.move(x, moved, labels[moved], new[moved])
    fresh = cp._Moments(x, new, 4, origin)
    np.testing.assert_array_equal(moments.count, fresh.count)
    for name in ("first", "second"):
        a, b = getattr(moments, name), getattr(fresh, name)
        err = np.abs(a - b).max() / np.abs(b).max()
        assert err <= TOL["moments_update"], (name, err)


def test_reassignment_errors_are_the_subspace_residuals():
    """The blocked float32 distances of a reassignment pass against the explicit float64
    residual ``|x − m − Bᵀ B (x − m)|²`` of every sample in every cluster."""
    x = clustered_transfer(n=5000, groups=6, rank=6).reshape(5000, -1)
    labels = sushi_prt.cpca(x, 6, 4).cluster.astype(np.int64)
    mean, basis = cp._fit_bases(x, labels, 6, 4)
    centre = x.mean(axis=0)
    x_norm = np.einsum("nd,nd->n", x - centre, x - centre)
    new, worst, total = cp._reassign(x, centre, x_norm, mean, basis, labels)
    exact = np.empty((len(x), 6))
    for c in range(6):
        centred = x.astype(np.float64) - mean[c]
        b = basis[c].astype(np.float64)
        residual = centred - (centred @ b.T) @ b
        exact[:, c] = np.einsum("nd,nd->n", residual, residual)
    scale = x_norm.astype(np.float64) + np.square(mean - centre).sum(axis=1).max()
    err = np.abs(worst - exact[np.arange(len(x)), new]) / scale
    assert err.max() <= TOL["reassign_float32"], err.max()
    # the pick is the explicit argmin up to that rounding
    picked = exact[np.arange(len(x)), new]
    assert (picked <= exact.min(axis=1) + TOL["reassign_float32"] * scale).all()
    own = exact[np.arange(len(x)), labels].sum()
    assert abs(total - own) <= TOL["reassign_float32"] * scale.sum(), (total, own)


def test_high_quality_error_falls_every_round(caplog):
    """Each high-quality round's total squared error (logged) is below the previous one."""
    x = clustered_transfer(groups=6, rank=6)
    with caplog.at_level("DEBUG", logger="sushi_prt.runtime.cpca"):
        sushi_prt.cpca(x, 4, 4, high_quality=True)
    errors = [
        float(r.getMessage().split("squared error ")[1].split(",")[0])
        for r in caplog.records
        if "CPCA round" in r.getMessage()
    ]
    assert len(errors) >= 2, errors
    assert (np.diff(errors) < 0).all(), errors


def test_save_and_load_round_trip(tmp_path):
    x = clustered_transfer()
    c = sushi_prt.cpca(x, 3, 4, True, seed=2)
    back = cp.load(c.save(tmp_path / "a.npz"))
    np.testing.assert_array_equal(back.reconstruct(), c.reconstruct())
    assert (back.shape, back.high_quality, back.seed) == ((3, 9), True, 2)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"clusters": 0}, "PCAClusters"),
        ({"clusters": 3001}, "PCAClusters"),
        ({"weights": 28}, "PCAWeightVectors"),
        ({"weights": 0}, "PCAWeightVectors"),
        ({"clusters": 2.5}, "PCAClusters"),
    ],
)
def test_bad_arguments_are_refused(kwargs, field):
    with pytest.raises(InputError) as err:
        sushi_prt.cpca(clustered_transfer(), **kwargs)
    assert err.value.field == field


def test_non_finite_transfer_is_refused():
    x = clustered_transfer()
    x[5, 1, 2] = np.nan
    with pytest.raises(InputError, match="NaN"):
        sushi_prt.cpca(x)


# --- Normalisation and stored precision ---------------------------------------------------------


def terms_of(c: cp.Compressed) -> np.ndarray:
    """``(N, D)`` per value ``|m_k| + Σ_j |w_j b_kj|``: the magnitude rounding bounds scale with."""
    return np.abs(c.mean[c.cluster]) + np.einsum(
        "nj,njd->nd", np.abs(c.weights), np.abs(c.basis[c.cluster])
    )


@pytest.mark.parametrize("high_quality, weights", [(False, 4), (True, 8), (False, 27)])
def test_normalisation_leaves_the_reconstruction_unchanged(high_quality, weights):
    """D3DX's normalisation: weights in [−1, 1], each (cluster, basis vector) reaching |w| = 1,
    bases still orthogonal, and x̂ unchanged up to float32 rounding."""
    x = clustered_transfer()
    c = sushi_prt.cpca(x, 5, weights, high_quality, seed=1)
    n = c.normalize()
    assert n.normalized and not c.normalized and n.normalize() is n
    assert np.abs(n.weights).max() <= 1.0
    for k in range(c.clusters):
        rows = c.cluster == k
        np.testing.assert_array_equal(np.abs(n.weights[rows]).max(axis=0), 1.0)
        gram = n.basis[k].astype(np.float64) @ n.basis[k].T
        off = np.abs(gram - np.diag(np.diag(gram))).max() / np.diag(gram).max()
        assert off < TOL["exact_per_coefficient"] * 27, off
    r = c.n_weights
    bound = TOL["normalize_gamma"] * (2 * r + 4) * U32 * terms_of(c).reshape(x.shape)
    excess = np.abs(n.reconstruct().astype(np.float64) - c.reconstruct()) / bound
    assert excess.max() <= 1.0, excess.max()
    assert n.nbytes == c.nbytes  # normalising alone stores the same float32 arrays


@pytest.mark.parametrize("bits", [8, 16])
def test_quantised_weights_lie_on_the_snorm_grid(bits):
    """Stored weights are q / Q with integer |q| ≤ Q = 2^(b−1) − 1 (decoded as glTF does),
    the full range used in every (cluster, basis vector)."""
    x = clustered_transfer()
    c = sushi_prt.cpca(x, 4, 8, seed=2).stored(bits, 32)
    q = 2 ** (bits - 1) - 1
    assert c.codes.dtype == (np.int8 if bits == 8 else np.int16)
    assert np.abs(c.codes.astype(np.int64)).max() == q
    np.testing.assert_array_equal(c.weights, cp.decode_snorm(c.codes))
    assert np.abs(c.weights).max() <= 1.0
    np.testing.assert_array_equal(np.rint(c.weights.astype(np.float64) * q), c.codes)
    for k in range(c.clusters):
        np.testing.assert_array_equal(np.abs(c.codes[c.cluster == k]).max(axis=0), q)
    assert c.nbytes == 3000 * 8 * bits // 8 + 3000 + 4 * (4 * 27 + 4 * 8 * 27)


def test_decode_snorm_is_gltfs_normalized_decoding():
    """glTF: f = max(c / 127, −1) for BYTE, max(c / 32767, −1) for SHORT."""
    codes = np.array([-128, -127, -1, 0, 1, 64, 127], dtype=np.int8)
    expected = np.maximum(codes / 127.0, -1.0).astype(np.float32)
    np.testing.assert_array_equal(cp.decode_snorm(codes), expected)
    short = np.array([-32768, -32767, 0, 16384, 32767], dtype=np.int16)
    half = np.float32(16384) / np.float32(32767)  # float32 division, as a GPU decodes
    np.testing.assert_array_equal(cp.decode_snorm(short), [-1.0, -1.0, 0.0, half, 1.0])
    assert cp.decode_snorm(codes).dtype == np.float32
    with pytest.raises(ValueError, match="int8 or int16"):
        cp.decode_snorm(np.array([1, 2], dtype=np.uint8))


@pytest.mark.parametrize("bits, tables", [(8, 32), (16, 32), (8, 16), (32, 16)])
def test_quantisation_error_within_its_closed_form_bound(bits, tables):
    """Per value |x̂_stored − x̂_normalised| ≤ Σ_j |b_kj| / (2Q) (half a step per weight; 0 for
    float32 weights) + 2⁻¹¹ (|m| + Σ|w_j b_kj|) + 2⁻²⁵ (1 + Σ|w_j|) with float16 tables, plus
    float32 rounding; and the bound is not loose by orders of magnitude."""
    x = clustered_transfer()
    c = sushi_prt.cpca(x, 4, 8, seed=3)
    reference = c.normalize() if bits != 32 else c
    stored = c.stored(bits, tables)
    r = c.n_weights
    basis = np.abs(reference.basis[reference.cluster].astype(np.float64))  # (N, r, D)
    step = 0.0 if bits == 32 else 1.0 / (2 * (2 ** (bits - 1) - 1))
    bound = step * basis.sum(axis=1)
    magnitude = terms_of(reference)
    if tables == 16:
        bound += TOL["float16_roundoff"] * magnitude
        weights = np.abs(reference.weights.astype(np.float64)).sum(axis=1, keepdims=True)
        bound += TOL["float16_subnormal"] * (1.0 + weights)
    bound += TOL["quantise_gamma"] * (2 * r + 4) * U32 * magnitude
    diff = np.abs(stored.reconstruct().astype(np.float64) - reference.reconstruct())
    excess = diff.reshape(len(x), -1) / bound
    assert excess.max() <= 1.0, excess.max()
    assert excess.max() > 0.05, excess.max()  # a bound of the right size, not a vacuous one


def test_stored_rms_error_includes_quantisation():
    x = clustered_transfer(groups=6, rank=6)
    c = sushi_prt.cpca(x, 4, 8, seed=0)
    s8, s16 = c.stored(8, 16), c.stored(16, 32)
    explicit = relative_error(s8.reconstruct(), x)
    assert s8.rms_error(x) == pytest.approx(explicit, rel=1e-6)
    assert s8.rms_error(x) > s16.rms_error(x) >= c.rms_error(x) * (1 - 1e-6)
    assert s8.nbytes < s16.nbytes < c.nbytes


def test_stored_save_and_load_round_trip(tmp_path):
    """The .npz holds int8 codes and float16 tables; loading gives back the very values."""
    x = clustered_transfer()
    c = sushi_prt.cpca(x, 3, 4, True, seed=2).stored(8, 16)
    path = c.save(tmp_path / "s.npz")
    with np.load(path) as data:
        assert data["weights"].dtype == np.int8 and data["mean"].dtype == np.float16
        assert data["basis"].dtype == np.float16 and data["cluster"].dtype == np.uint8
    back = cp.load(path)
    for name in ("weights", "mean", "basis", "cluster"):
        np.testing.assert_array_equal(getattr(back, name), getattr(c, name))
    assert (back.weight_bits, back.table_bits, back.normalized) == (8, 16, True)
    assert back.nbytes == c.nbytes == 3000 * (4 + 1) + 2 * (3 * 27 + 3 * 4 * 27)


def test_bad_precisions_are_refused():
    x = clustered_transfer()
    c = sushi_prt.cpca(x, 2, 4)
    with pytest.raises(ValueError, match="weight_bits"):
        c.stored(12, 32)
    with pytest.raises(ValueError, match="table_bits"):
        c.stored(8, 8)
    with pytest.raises(ValueError, match="already stored"):
        c.stored(8, 16).stored(16, 32)
    assert c.stored(32, 32) is c
    big = sushi_prt.cpca(x * np.float32(1e5), 2, 4)
    with pytest.raises(InputError, match="float16"):
        big.stored(8, 16)


# --- Relighting from the compressed data -------------------------------------------------------


@pytest.mark.parametrize(
    "channels, precision", [(1, (32, 32)), (3, (32, 32)), (3, (16, 32)), (1, (8, 16)), (3, (8, 16))]
)
def test_compressed_relighting_equals_relighting_the_reconstruction(channels, precision):
    """Lit from the stored weights and tables, relighting equals L · (the stored transfer's
    reconstruction) up to float32 rounding, at every precision."""
    x = clustered_transfer(channels=channels, n2=16)
    c = sushi_prt.cpca(x, clusters=4, weights=8).stored(*precision)
    lighting = np.random.default_rng(5).normal(size=(3, 25))  # a higher order is truncated
    compressed = c.relight(lighting).astype(np.float64)
    reference = exit_radiance(c.reconstruct(), lighting)
    d, r = channels * 16, 8
    matrix = np.abs(cp.lighting_matrix(lighting, (channels, 16)))
    terms = np.abs(c.mean[c.cluster]) + np.einsum(
        "nj,njd->nd", np.abs(c.weights), np.abs(c.basis[c.cluster])
    )
    bound = TOL["relight_gamma"] * (d + r + 2) * U32 * (terms @ matrix)
    excess = np.abs(compressed - reference) / bound
    assert excess.max() <= 1.0, excess.max()


def test_lighting_matrix_is_exit_radiance():
    x = clustered_transfer(n=50)
    lighting = np.random.default_rng(2).normal(size=(3, 9))
    via_matrix = x.reshape(50, 27).astype(np.float64) @ cp.lighting_matrix(lighting, (3, 9))
    np.testing.assert_allclose(via_matrix, exit_radiance(x.astype(np.float64), lighting))


# --- Cluster borders per texel -----------------------------------------------------------------


def test_filtering_across_a_cluster_border():
    """Two clusters side by side in a 4×1 texture: the documented fetch-4-then-reconstruct
    filter equals bilinear filtering of the decompressed radiance; filtering the weights
    (naive) mixes two bases and is wrong."""
    left = np.array([[1.0, 0.0, 0.0, 0.0], [0.9, 0.1, 0.0, 0.0]])
    right = np.array([[0.0, 0.0, 2.0, 1.0], [0.0, 0.0, 1.0, 3.0]])
    x = np.concatenate([left, right]).astype(np.float32)  # texels x = 0, 1 | 2, 3
    c = sushi_prt.cpca(x, clusters=2, weights=1)
    assert c.cluster[0] == c.cluster[1] != c.cluster[2] == c.cluster[3]
    xy = np.array([[0, 0], [1, 0], [2, 0], [3, 0]])
    (weights,), ids, coverage = cp.weight_images(c, xy, (4, 1))
    assert coverage.all() and np.array_equal(ids[0, :, 0], c.cluster)
    lighting = np.zeros((3, 4))
    lighting[:, :] = [[1.0, 0.5, 0.25, 0.125]] * 3
    constants = c.cluster_constants(lighting)
    uvs = np.array([[u, 0.5] for u in np.linspace(0.1, 0.9, 9)])  # u = 0.5: the border
    ours = cp.sample_bilinear(weights[..., :1], ids, constants, uvs)
    table = constants.astype(np.float64)  # each texel shaded with its own cluster
    radiance = table[c.cluster, 0] + c.weights[:, :1].astype(np.float64) * table[c.cluster, 1]
    np.testing.assert_allclose(radiance, c.relight(lighting), rtol=1e-6)
    radiance = radiance.reshape(1, 4, 3)
    reference = textures.sample_bilinear(textures.Texture(radiance, "r"), uvs)
    np.testing.assert_allclose(ours, reference, rtol=TOL["border_filtering"], atol=0)
    # naive: weights and cluster ids filtered (nearest id), one cluster's constants
    w = textures.sample_bilinear(textures.Texture(weights[..., :1], "w"), uvs)[:, 0]
    k = textures.sample_nearest(textures.Texture(ids, "k"), uvs)[:, 0].astype(int)
    naive = constants[k, 0] + w[:, None] * constants[k, 1]
    border = 4  # u = 0.5
    wrong = np.abs(naive[border] - reference[border]).max() / np.abs(reference).max()
    assert wrong > TOL["border_naive_wrong"], wrong


# --- Header options and the second pass ---------------------------------------------------------


def test_zero_clusters_is_a_header_error():
    with pytest.raises(HeaderError) as err:
        parse_shader_text("PrtReceiver0 PCAWeightVectors(1) PCAClusters(0)")
    assert err.value.field == "PCAClusters" and err.value.line == 1


@pytest.mark.parametrize(
    "options, field, words",
    [
        ("SHOrder(2) PCAWeightVectors(2)", "PCAWeightVectors", "8 weights"),  # 8 > 4
        ("SHOrder(3) PCAWeightVectors(1) PCAClusters(10)", "PCAClusters", "9 vertices"),
        ("PCAClusters(2)", "PCAWeightVectors", "needs PCAWeightVectors"),
        ('PCAWeightVectors(1) TexTargets("a", "b")', "TexTargets", "1 four-channel"),
    ],
)
def test_bad_cpca_options_fail_before_any_ray(options, field, words):
    scene = sushi_prt.Scene()
    scene.add_object("plane", mesh=grid_plane(n=2), shader=f"PrtReceiver0 {options}")
    with pytest.raises(InputError) as err:
        sushi_prt.bake(scene)
    assert err.value.field == field and words in str(err.value), str(err.value)
    assert err.value.line == 1 and err.value.file is not None


def test_high_quality_alone_warns(caplog):
    scene = sushi_prt.Scene()
    scene.add_object("plane", mesh=grid_plane(n=2), shader="PrtReceiver0 HighQualityCPCA(1)")
    sushi_prt.bake(scene)
    assert any("HighQualityCPCA" in r.message and "no effect" in r.message for r in caplog.records)


def uv_plane(n=8, size=2.0):
    v, f = grid_plane(size, n)
    uvs = np.stack([(v[:, 0] / size) + 0.5, 0.5 - v[:, 2] / size], axis=1)
    return MeshData.from_arrays(v, f, uvs=uvs)


@pytest.fixture(scope="module")
def compressed_bake(tmp_path_factory):
    """A shadowed 16² texel plane (CPCA, 2 weight vectors, 3 clusters, dilated) and a ball
    receiver per vertex (1 weight vector, 2 clusters, high quality), exported."""
    scene = sushi_prt.Scene()
    scene.add_object(
        "plane",
        mesh=uv_plane(),
        shader="PrtReceiver0 SHOrder(3) Spectral(1) Rays(64) PCAWeightVectors(2) PCAClusters(3)"
        ' TexTargets("w0", "w1") Dilation(2)',
        texel_resolution=16,
    )
    bv, bf = icosphere(2, 0.3, (0.0, 0.4, 0.0))
    scene.add_object(
        "ball",
        mesh=(bv, bf),
        shader="PrtReceiver0 SHOrder(3) Rays(64) PCAWeightVectors(1) PCAClusters(2)"
        " HighQualityCPCA(1)",
    )
    sun = {"type": "directional", "direction": [0.3, 1, 0.2], "colour": [1.0, 0.9, 0.8]}
    scene.add_light_group("sun", [0], [sun])
    out = tmp_path_factory.mktemp("cpca")
    result = sushi_prt.bake(scene)
    manifest = sushi_prt.export(scene, result, out)
    return scene, result, manifest, out


def test_export_writes_compressed_vertex_sets(compressed_bake):
    _, result, manifest, out = compressed_bake
    (entry,) = [e for e in manifest["vertex"] if e["object"] == "ball"]
    info = entry["cpca"]
    assert info["file"] == "cpca/ball.prt0.npz" and entry["shape"] == [162, 1, 9]
    assert (info["clusters"], info["weights"], info["high_quality"]) == (2, 4, True)
    assert (info["weight_bits"], info["table_bits"]) == (cp.RUNTIME_WEIGHT_BITS, 16) == (8, 16)
    back = cp.load(out / info["file"])
    transfer = result.sets[("ball", 0)].transfer
    expected = cp.cpca(transfer, 2, 4, True, seed=0).stored()  # the runtime's precision
    for name in ("weights", "mean", "basis", "cluster"):
        np.testing.assert_array_equal(getattr(back, name), getattr(expected, name))
    assert info["bytes"] == back.nbytes == 162 * (4 + 1) + 2 * (2 * 9 + 2 * 4 * 9)
    assert back.reconstruct().shape == transfer.shape
    assert relative_error(back.reconstruct(), transfer) == pytest.approx(info["rms_error"])
    (saved,) = [e for e in json.loads((out / "export.json").read_text())["vertex"] if "cpca" in e]
    assert saved["cpca"] == info


def test_export_writes_weight_targets_and_cluster_map(compressed_bake):
    _, result, manifest, out = compressed_bake
    (entry,) = [e for e in manifest["texel_targets"] if e["object"] == "plane"]
    assert entry["files"] == ["textures/w0.exr", "textures/w1.exr"]
    ts = result.sets[("plane", 0)]
    samples = texel_samples_of(ts)
    back = cp.load(out / entry["cpca"]["file"])
    images = [read_exr(out / f, channels=list("RGBA")) for f in entry["files"]]
    weights = np.concatenate(images, axis=2)
    ids = read_exr(out / entry["cpca"]["cluster_map"])[..., 0]
    ys, xs = samples.xy[:, 1], samples.xy[:, 0]
    np.testing.assert_array_equal(weights[ys, xs], back.weights)
    np.testing.assert_array_equal(ids[ys, xs], back.cluster)
    # the targets hold exactly the decoded snorm8 weights q / 127: an RGBA8 snorm upload is lossless
    codes = np.rint(weights.astype(np.float64) * 127)
    assert np.abs(codes).max() <= 127
    np.testing.assert_array_equal(cp.decode_snorm(codes.astype(np.int8)), weights)
    assert back.clusters == 3 and set(np.unique(back.cluster)) <= {0, 1, 2}
    # dilated together: every gutter texel holds the weights and cluster of one chart texel
    chart = {(tuple(w), k) for w, k in zip(back.weights, back.cluster, strict=True)}
    gutter = ~samples.coverage & (np.abs(weights).sum(axis=2) > 0)
    for y, x in zip(*np.nonzero(gutter), strict=True):
        assert (tuple(weights[y, x]), ids[y, x]) in chart
    assert "4 nearest texels" in entry["cpca"]["filtering"]


def test_relight_uses_the_compressed_path(compressed_bake):
    """What relight shows of a CPCA set is the compressed runtime's radiance, not the raw
    transfer's."""
    scene, result, _, _ = compressed_bake
    lit = sushi_prt.relight(scene, result)["ball"].vertex
    transfer = result.sets[("ball", 0)].transfer
    lighting = index_lighting(scene, 0, 3)
    runtime = cp.cpca(transfer, 2, 4, True, seed=0).stored().relight(lighting)  # quantised
    np.testing.assert_allclose(lit, runtime, rtol=TOL["relight_shown"], atol=0)
    raw = exit_radiance(transfer, lighting)
    assert np.abs(lit - raw).max() > 10 * TOL["relight_shown"] * np.abs(raw).max()


def test_cpca_options_do_not_change_the_simulation_key():
    """Compression is the second pass's: a bake is reused when only CPCA options change."""
    from sushi_prt.baking.resolve import simulation_key

    keys = []
    for options in ("", "PCAWeightVectors(1)", "PCAWeightVectors(2) PCAClusters(3)"):
        scene = sushi_prt.Scene()
        scene.add_object("plane", mesh=grid_plane(n=2), shader=f"PrtReceiver0 SHOrder(3) {options}")
        keys.append(simulation_key(scene, 0, seed=0))
    assert len(set(keys)) == 1
