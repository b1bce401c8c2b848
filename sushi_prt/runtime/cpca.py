"""Compression: clustered principal component analysis (CPCA) of transfer vectors, as D3DX does it.

A sample's whole transfer vector ``x (D,)``, ``D = C * n²`` flattened channel-major
(``k = c * n² + i``, as :mod:`sushi_prt.surface.texel` packs targets), is approximated by its
cluster's mean plus a weighted sum of that cluster's principal directions::

    x_p ≈ m_k + Σ_{j < r} w_pj b_kj,   k = cluster[p],  r = 4 · PCAWeightVectors

(Sloan, Hall, Hart, Snyder 2003, "Clustered principal components for precomputed radiance
transfer"; ``D3DXCreatePRTCompBuffer(Quality, NumClusters, NumPCA)``). The basis rows of a
cluster are orthonormal and ordered by decreasing variance, so ``w_pj = b_kj · (x_p − m_k)``.

- **Fast** (``HighQualityCPCA(0)``, D3DX's fast mode): k-means (seeded k-means++ start, Lloyd
  iterations until at most 0.01 % of the samples change cluster or the inertia falls by less
  than 0.01 %, 50 at most), then PCA of each cluster (eigenvectors of its covariance).
- **High quality** (``HighQualityCPCA(1)``): Sloan et al.'s iterative CPCA, started from the
  fast result: reassign every sample to the cluster whose affine subspace (mean + r directions)
  reconstructs it with the least squared error, redo each cluster's PCA, until the total error
  stops falling (relative decrease below ``1e-3``) or after 16 rounds. Each round cannot raise
  the error (PCA is optimal for a fixed assignment, the reassignment for fixed bases), and the
  best state seen is kept, so high quality is never worse than fast. The reassignment's
  distances are float32 (``|x|² − 2x·m + |m|² − |B(x − m)|²``); where the fit is so close that
  the float32 total no longer falls, a round is accepted or refused by the float64 residual
  (one extra pass), and where the fast result is already within ~1e-4 relative RMS (~2e-3 for
  clusters of a few dozen samples fitted by 24 or more directions) even the float32
  reassignment is rounding noise and high quality returns the fast result.
  A round costs one pass over the samples: all ``k`` clusters' distances come from one
  ``(b, D + 1) × (D + 1, k + k r)`` float32 product per block of 4096 rows (``|x|²`` computed
  once), and the refit needs no second pass: each cluster's count, first and second moments
  (float64, about its starting mean) are updated with the samples that moved, then its ``r``
  top eigenvectors are recomputed (only for clusters whose membership changed). At 1 M × 108,
  16 clusters and 16 weights a round takes ~1.6 s of one core. On the 5 760-vertex statue tiled
  the squared error fell by 0.2–0.5 % a round after round 12 (1274 → 313.2 by round 25, 309.9
  by round 30; relative RMS 0.0411 at 25, fast 0.0829); on the 11 520-vertex statue k-means
  converges in 25 Lloyd rounds, so fast costs half as much, and running to the 1e-3 rule took
  21 rounds, 5.7× the fast CPU time (squared error 262.9 → 79.9 within 16 rounds, 77.2 within
  21: relative RMS 0.0305 and 0.0300, fast 0.0554). The cap of 16 rounds keeps high quality
  within 5× the fast time for ~1.5 % more error: ``benchmarks/cpca.py --large`` measured 3.5×
  the fast CPU time, relative RMS 0.0298 (fast 0.0554) on the final bake of that statue.

Both are deterministic for a seed (numpy's ``default_rng(seed)`` draws the k-means++ start from
a subsample of at most 65 536 samples). Arithmetic is blocked float32 matrix products with float64
accumulation of the sums (means, covariances, errors); no Python loop runs over samples.

Run time (D3DX's): exit radiance is linear in the transfer, ``R_p = x_p · M`` with ``M (D, 3)``
the lighting matrix (:func:`lighting_matrix`, the same product as
:func:`sushi_prt.sh.transfer.exit_radiance`), so ``R_p = (m_k · M) + Σ_j w_pj (b_kj · M)``: per
cluster ``r + 1`` RGB constants once per lighting (:meth:`Compressed.cluster_constants`), then an
``r``-term dot product per sample (:meth:`Compressed.relight`) — the transfer is never
decompressed.

Stored precision (D3DX's ``D3DXSHPRTCompNormalizeData``, "so that the PCA weights are between
−1 and 1, for use with textures of limited precision"): :meth:`Compressed.normalize` scales, per
cluster ``k`` and basis vector ``j``, the basis vector by ``s_kj = max_{p in k} |w_pj|`` and
divides the weights by it (``x̂`` unchanged up to float32 rounding; the basis rows stay orthogonal,
of norm ``s_kj``). :meth:`Compressed.stored` then quantises the weights to ``b``-bit signed
normalised integers ``q = round(w · Q)``, ``Q = 2^(b−1) − 1`` (glTF's and the GPU's snorm:
``w = max(q / Q, −1)``, :func:`decode_snorm`), ``b`` = 8 (snorm8: the talk's four-channel 8-bit
textures, one per weight vector) or 16 (snorm16), or keeps them float32 (``b`` = 32), and can
round the cluster tables (means and bases) to float16. The stored form's :meth:`reconstruct` and
:meth:`relight` use the decoded weights and rounded tables, so every error measured of it
includes quantisation: per value ``|x̂_stored − x̂| ≤ Σ_j |b_kj| / (2Q)`` (half a step of each
weight times its basis vector) plus, with float16 tables, ``2⁻¹¹ (|m_k| + Σ_j |w_j b_kj|)``.

The runtime's precision (:data:`RUNTIME_WEIGHT_BITS`, :data:`RUNTIME_TABLE_BITS`, what
:func:`compress_set` returns, so relight, export and ``scene.glb`` use the same numbers):
weights snorm8 (per vertex normalized BYTE VEC4 vertex attributes, per texel the v RGBA
targets whose values are exactly ``q / 127``), cluster ids uint8 (k ≤ 256) or uint16, cluster
tables float16: the talk's 8-bit textures, and on the default statue at SHOrder(6) Spectral(1)
(D = 108) the most compact stored form at ≤ 1 % relit error, quantisation adding little to the
fit's own error (``benchmarks/cpca.py``, the README's CPCA table).

Storage (:meth:`Compressed.save`, an ``.npz``): ``weights (N, r)`` int8/int16 codes ``q`` (or
float32), ``cluster (N,)`` ``uint8`` (k ≤ 256) or ``uint16`` (k ≤ 65 536), ``mean (k, D)`` and
``basis (k, r, D)`` float16 or float32, ``weight_bits``, ``table_bits``, ``normalized`` and
``shape`` (the transfer's per-sample shape, e.g. ``[C, n²]``). :attr:`Compressed.nbytes` counts
the weights, ids and tables at exactly these sizes.

Per texel (:func:`weight_images`, :func:`sample_bilinear`): weight ``j`` goes to target
``j // 4``, channel ``"RGBA"[j % 4]`` (the talk: one four-channel texture per weight vector), and
the cluster ids to a one-channel map; dilation copies weights and cluster id of the same chart
texel together. Bilinear filtering of the *weights* is wrong where texels of different clusters
meet (the weights of different bases would be mixed), so the runtime fetches the four nearest
texels unfiltered, reconstructs each texel's radiance with its own cluster's constants and then
blends the four radiances with the bilinear weights. That equals bilinear filtering of the
decompressed radiance image exactly, inside a cluster and across its border.

Public names: :func:`cpca`, :class:`Compressed`, :func:`load`, :func:`material_options`,
:func:`compress_set`, :func:`lighting_matrix`, :func:`weight_images`, :func:`sample_bilinear`,
:func:`decode_snorm`, :data:`MAX_CLUSTERS`, :data:`WEIGHT_BITS`, :data:`TABLE_BITS`,
:data:`RUNTIME_WEIGHT_BITS`, :data:`RUNTIME_TABLE_BITS`, :data:`FILTERING` (the runtime's
filtering rule, as export.json states it).
"""

from __future__ import annotations

import hashlib
import logging
import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from ..base.atomic import atomic_write
from ..base.errors import InputError
from ..config.header import PrtMaterial

__all__ = [
    "FILTERING",
    "MAX_CLUSTERS",
    "RUNTIME_TABLE_BITS",
    "RUNTIME_WEIGHT_BITS",
    "TABLE_BITS",
    "WEIGHT_BITS",
    "Compressed",
    "compress_set",
    "cpca",
    "decode_snorm",
    "lighting_matrix",
    "load",
    "material_options",
    "sample_bilinear",
    "weight_images",
]

log = logging.getLogger(__name__)

MAX_CLUSTERS = 65536  # cluster ids are stored as uint16
WEIGHT_BITS = (8, 16, 32)  # stored weights: snorm8, snorm16, float32
TABLE_BITS = (16, 32)  # stored cluster tables (means, bases): float16, float32
RUNTIME_WEIGHT_BITS = 8  # what export, scene.glb and relight use (module docstring)
RUNTIME_TABLE_BITS = 16
FILTERING = (
    "per-texel reconstruction before filtering: fetch the 4 nearest texels unfiltered (weights "
    "and cluster id), shade each with its own cluster's constants (R = c_k0 + sum_j w_j c_kj), "
    "then blend the 4 radiances bilinearly; never filter the weights across cluster borders"
)
_BLOCK = 1 << 16  # rows per blocked matrix product (28 MB of float32 at D = 108)
_INIT_SAMPLES = 1 << 16  # k-means++ draws its start from at most this many samples
_KMEANS_ROUNDS = 50  # Lloyd iterations at most
_KMEANS_MOVED = 1e-4  # Lloyd stops when at most this fraction of the samples changes cluster
_KMEANS_TOLERANCE = 1e-4  # ... or when the inertia falls by less than this fraction
_HQ_ROUNDS = 16  # iterative CPCA rounds at most (module docstring: the measured trade-off)
_HQ_TOLERANCE = 1e-3  # stop when the total error falls by less than this fraction
_HQ_BLOCK = 1 << 12  # rows per reassignment block: its (b, k + k r) float32 terms stay in cache
_SNORM = {8: np.int8, 16: np.int16}  # stored weight codes
_FLOAT16_MAX = float(np.finfo(np.float16).max)


@dataclass(frozen=True, eq=False)
class Compressed:
    """A CPCA-compressed transfer set (module docstring for the layout).

    ``mean (k, D) float32``, ``basis (k, r, D) float32`` (orthonormal rows per cluster; after
    :meth:`normalize` orthogonal, of norm ``max |w|``), ``cluster (N,)`` uint8/uint16,
    ``weights (N, r) float32``; ``shape`` is the per-sample shape of the input (``(C, n²)`` or
    ``(D,)``); ``high_quality`` and ``seed`` record how it was made. ``weight_bits`` (8, 16:
    ``weights`` are decoded snorm codes, :attr:`codes`; 32: float32) and ``table_bits`` (16:
    ``mean`` and ``basis`` hold float16 values; 32) give the stored precision
    (:meth:`stored`); ``normalized``: the weights lie in [−1, 1] (:meth:`normalize`).
    """

    mean: NDArray[np.float32]
    basis: NDArray[np.float32]
    cluster: NDArray[np.unsignedinteger]
    weights: NDArray[np.float32]
    shape: tuple[int, ...]
    high_quality: bool = False
    seed: int = 0
    weight_bits: int = 32
    table_bits: int = 32
    normalized: bool = False

    @property
    def clusters(self) -> int:
        return int(self.mean.shape[0])

    @property
    def n_weights(self) -> int:
        return int(self.basis.shape[1])

    @property
    def nbytes(self) -> int:
        """Bytes stored: per-sample weights (``weight_bits`` each) and cluster ids plus the
        cluster tables (``table_bits`` per value)."""
        weights = self.weights.size * self.weight_bits // 8
        tables = (self.mean.size + self.basis.size) * self.table_bits // 8
        return weights + self.cluster.nbytes + tables

    @property
    def codes(self) -> NDArray:
        """The weights as stored: ``(N, r)`` int8/int16 snorm codes ``q`` (``weights`` =
        :func:`decode_snorm` ``(q)``) for 8/16 bits, the float32 weights for 32."""
        if self.weight_bits == 32:
            return self.weights
        scale = np.float32(2 ** (self.weight_bits - 1) - 1)
        return np.rint(self.weights * scale).astype(_SNORM[self.weight_bits])

    def normalize(self) -> Compressed:
        """D3DX's ``D3DXSHPRTCompNormalizeData``: per cluster ``k`` and basis vector ``j`` the
        basis vector times ``s_kj = max_{p in k} |w_pj|`` and the weights divided by it, so
        they lie in [−1, 1]; :meth:`reconstruct` is unchanged up to float32 rounding (two
        roundings per term). ``s_kj = 1`` where the weights are all 0."""
        if self.normalized:
            return self
        scale = np.ones((self.clusters, self.n_weights), dtype=np.float32)  # (k, r) s_kj
        for k, rows in _members(self.cluster, self.clusters):
            peak = np.abs(self.weights[rows]).max(axis=0)
            scale[k] = np.where(peak > 0, peak, np.float32(1.0))
        weights = np.clip(self.weights / scale[self.cluster], -1.0, 1.0).astype(np.float32)
        return replace(self, basis=self.basis * scale[:, :, None], weights=weights, normalized=True)

    def stored(
        self, weight_bits: int = RUNTIME_WEIGHT_BITS, table_bits: int = RUNTIME_TABLE_BITS
    ) -> Compressed:
        """The form that is stored (module docstring): :meth:`normalize`, then the weights
        quantised to ``weight_bits``-bit snorm codes ``q = round(w (2^(b−1) − 1))`` (8, 16; 32
        keeps float32 weights and does not normalise) and the tables rounded to float16
        (``table_bits`` 16; 32 keeps float32). Its ``weights``, ``mean`` and ``basis`` are the
        decoded float32 values a runtime reads, so :meth:`reconstruct`, :meth:`relight` and
        :meth:`rms_error` include the quantisation. Raises ``ValueError`` for other bit counts
        or when this is already stored at another precision; :class:`InputError` when a table
        value exceeds float16's range."""
        if weight_bits not in WEIGHT_BITS:
            raise ValueError(f"weight_bits must be one of {WEIGHT_BITS}, got {weight_bits!r}")
        if table_bits not in TABLE_BITS:
            raise ValueError(f"table_bits must be one of {TABLE_BITS}, got {table_bits!r}")
        if (self.weight_bits, self.table_bits) == (weight_bits, table_bits):
            return self
        if (self.weight_bits, self.table_bits) != (32, 32):
            raise ValueError(
                f"already stored at {self.weight_bits}/{self.table_bits} bits; quantise the "
                "float32 result of cpca() instead"
            )
        packed = self
        if weight_bits != 32:
            packed = self.normalize()
            scale = np.float32(2 ** (weight_bits - 1) - 1)
            codes = np.clip(np.rint(packed.weights * scale), -scale, scale)
            packed = replace(
                packed,
                weights=decode_snorm(codes.astype(_SNORM[weight_bits])),
                weight_bits=weight_bits,
            )
        if table_bits == 16:
            tables = (packed.mean, packed.basis)
            if max(float(np.abs(t).max(initial=0.0)) for t in tables) > _FLOAT16_MAX:
                raise InputError(
                    f"CPCA tables exceed float16's range ({_FLOAT16_MAX:g}): store them at 32 bits",
                    field="transfer",
                )
            mean, basis = (t.astype(np.float16).astype(np.float32) for t in tables)
            packed = replace(packed, mean=mean, basis=basis, table_bits=16)
        return packed

    @property
    def raw_nbytes(self) -> int:
        """Bytes of the uncompressed transfer as float32."""
        return 4 * len(self.weights) * self.mean.shape[1]

    def reconstruct(self) -> NDArray[np.float32]:
        """The decompressed transfer, ``(N, *shape) float32``: ``m_k + Σ_j w_j b_kj``."""
        n, d = len(self.weights), self.mean.shape[1]
        out = np.empty((n, d), dtype=np.float32)
        for k, rows in _members(self.cluster, self.clusters):
            out[rows] = self.weights[rows] @ self.basis[k] + self.mean[k]
        return out.reshape(n, *self.shape)

    def cluster_constants(self, lighting: ArrayLike) -> NDArray[np.float32]:
        """Per cluster the run time's constants under ``lighting (3, m²)`` (m ≥ n):
        ``(k, 1 + r, 3) float32``, row 0 ``m_k · M``, row ``1 + j`` ``b_kj · M``."""
        matrix = lighting_matrix(lighting, self.shape)
        constants = np.concatenate([self.mean[:, None, :], self.basis], axis=1) @ matrix
        return constants.astype(np.float32)

    def relight(self, lighting: ArrayLike) -> NDArray[np.float32]:
        """Exit radiance ``(N, 3) float32`` from the compressed data (no decompression):
        ``R_p = c_k0 + Σ_j w_pj c_k,1+j`` with :meth:`cluster_constants` ``c``."""
        constants = self.cluster_constants(lighting)
        out = np.empty((len(self.weights), 3), dtype=np.float32)
        for k, rows in _members(self.cluster, self.clusters):
            out[rows] = self.weights[rows] @ constants[k, 1:] + constants[k, 0]
        return out

    def rms_error(self, transfer: ArrayLike) -> float:
        """Relative RMS error of the reconstruction against ``transfer`` (the input):
        ``‖x̂ − x‖_F / ‖x‖_F`` (of the stored weights and tables, quantisation included)."""
        x = np.asarray(transfer, dtype=np.float32).reshape(len(self.weights), -1)
        err = 0.0
        for k, rows in _members(self.cluster, self.clusters):
            for s in _blocks(len(rows)):
                members = rows[s]
                residual = self.weights[members] @ self.basis[k] + self.mean[k] - x[members]
                err += float(np.einsum("nd,nd->", residual, residual, dtype=np.float64))
        total = float(np.einsum("nd,nd->", x, x, dtype=np.float64))
        return float(np.sqrt(err / total)) if total > 0 else float(np.sqrt(err))

    def save(self, path: str | os.PathLike) -> Path:
        """Write the ``.npz`` of the module docstring, atomically; returns the path."""
        path = Path(path)
        table = np.float16 if self.table_bits == 16 else np.float32
        arrays = {
            "weights": self.codes,
            "cluster": self.cluster,
            "mean": self.mean.astype(table),
            "basis": self.basis.astype(table),
            "shape": np.asarray(self.shape, dtype=np.int64),
            "high_quality": np.asarray(self.high_quality),
            "seed": np.asarray(self.seed, dtype=np.int64),
            "weight_bits": np.asarray(self.weight_bits, dtype=np.int64),
            "table_bits": np.asarray(self.table_bits, dtype=np.int64),
            "normalized": np.asarray(self.normalized),
        }
        atomic_write(path, lambda tmp: np.savez(open(tmp, "wb"), **arrays))
        return path


def load(path: str | os.PathLike) -> Compressed:
    """Read a :class:`Compressed` written by :meth:`Compressed.save` (snorm codes decoded with
    :func:`decode_snorm`, float16 tables widened to float32: the values it was saved with)."""
    with np.load(path) as data:
        bits = int(data["weight_bits"]) if "weight_bits" in data else 32
        weights = data["weights"] if bits == 32 else decode_snorm(data["weights"])
        return Compressed(
            mean=data["mean"].astype(np.float32),
            basis=data["basis"].astype(np.float32),
            cluster=data["cluster"],
            weights=weights,
            shape=tuple(int(v) for v in data["shape"]),
            high_quality=bool(data["high_quality"]),
            seed=int(data["seed"]),
            weight_bits=bits,
            table_bits=int(data["table_bits"]) if "table_bits" in data else 32,
            normalized=bool(data["normalized"]) if "normalized" in data else False,
        )


def decode_snorm(codes: ArrayLike) -> NDArray[np.float32]:
    """Signed normalised integers (int8 or int16 ``q``) as float32 ``max(q / Q, −1)``,
    ``Q = 2^(b−1) − 1``: glTF's decoding of a normalized BYTE/SHORT accessor and the GPU's of
    an snorm texture."""
    q = np.asarray(codes)
    if q.dtype not in (np.int8, np.int16):
        raise ValueError(f"snorm codes must be int8 or int16, got {q.dtype}")
    scale = np.float32(np.iinfo(q.dtype).max)
    return np.maximum(q.astype(np.float32) / scale, np.float32(-1.0))


def cpca(
    transfer: ArrayLike,
    clusters: int = 1,
    weights: int = 4,
    high_quality: bool = False,
    seed: int = 0,
) -> Compressed:
    """Compress ``transfer`` (``(N, C, n²)`` or ``(N, D)``) into ``clusters`` clusters of
    ``weights`` PCA weights per sample (module docstring); deterministic for ``seed``.

    Raises :class:`InputError` for non-finite transfer, ``clusters`` outside ``1..min(N,
    65536)`` and ``weights`` outside ``1..D``.
    """
    data = np.asarray(transfer)
    if data.ndim not in (2, 3) or data.shape[0] < 1 or data[0].size < 1:
        raise InputError(
            f"transfer must have shape (N, C, n2) or (N, D), got {data.shape}", field="transfer"
        )
    n = data.shape[0]
    x = np.ascontiguousarray(data.reshape(n, -1), dtype=np.float32)
    d = x.shape[1]
    if not np.isfinite(x).all():
        raise InputError("transfer contains NaN or Inf", field="transfer")
    _check_count(clusters, "PCAClusters", 1, min(n, MAX_CLUSTERS), f"at most the {n} samples")
    _check_count(weights, "PCAWeightVectors", 1, d, f"at most the {d} coefficients")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    rng = np.random.default_rng(int(seed))
    labels = _kmeans(x, int(clusters), rng)
    mean, basis = _fit_bases(x, labels, int(clusters), int(weights))
    if high_quality:
        mean, basis, labels = _iterate(x, mean, basis, labels, int(weights))
    dtype = np.uint8 if clusters <= 256 else np.uint16
    w = np.empty((n, int(weights)), dtype=np.float32)
    for k, rows in _members(labels, int(clusters)):
        w[rows] = (x[rows] - mean[k]) @ basis[k].T
    return Compressed(
        mean=mean,
        basis=basis,
        cluster=labels.astype(dtype),
        weights=w,
        shape=tuple(int(s) for s in data.shape[1:]),
        high_quality=bool(high_quality),
        seed=int(seed),
    )


def material_options(material: PrtMaterial) -> dict | None:
    """The CPCA settings a receiver's header asks for, ``{"clusters", "weights",
    "high_quality"}``, or ``None`` without ``PCAWeightVectors`` (no compression). The options
    were checked when the bake resolved them (:mod:`sushi_prt.baking.resolve`)."""
    if material.pca_weight_vectors is None:
        return None
    return {
        "clusters": int(material.pca_clusters or 1),
        "weights": 4 * int(material.pca_weight_vectors),
        "high_quality": bool(material.high_quality_cpca),
    }


def compress_set(
    transfer: ArrayLike,
    material: PrtMaterial,
    seed: int = 0,
    weight_bits: int = RUNTIME_WEIGHT_BITS,
    table_bits: int = RUNTIME_TABLE_BITS,
) -> Compressed | None:
    """``transfer`` compressed as ``material``'s header asks (:func:`material_options`) and in
    its stored form (:meth:`Compressed.stored`, by default the runtime's precision), or
    ``None`` when it asks for no compression. Export and relighting both call this, so what
    relighting shows is what the runtime gets, quantisation included."""
    options = material_options(material)
    if options is None:
        return None
    data = np.ascontiguousarray(transfer, dtype=np.float32)
    key = (
        hashlib.sha256(data.tobytes()).hexdigest(),
        data.shape,
        tuple(sorted(options.items())),
        seed,
        weight_bits,
        table_bits,
    )
    if key in _COMPRESSED:  # export and relight of one process compress a set once
        return _COMPRESSED[key]
    try:
        packed = cpca(data, seed=seed, **options).stored(weight_bits, table_bits)
    except InputError as exc:
        field = exc.field if exc.field in ("PCAClusters", "PCAWeightVectors") else None
        raise InputError(
            exc.message, file=material.file, line=material.line, field=field, expected=exc.expected
        ) from exc
    if len(_COMPRESSED) >= _COMPRESSED_MAX:
        _COMPRESSED.pop(next(iter(_COMPRESSED)))
    for value in vars(packed).values():  # shared by later calls: read-only
        if isinstance(value, np.ndarray):
            value.setflags(write=False)
    _COMPRESSED[key] = packed
    return packed


# compress_set's results by (transfer digest, shape, options, seed, precision): deterministic
# for a seed, so a second call (relight after export) returns the same object; oldest out first
_COMPRESSED: dict[tuple, Compressed] = {}
_COMPRESSED_MAX = 32


def lighting_matrix(lighting: ArrayLike, shape: tuple[int, ...]) -> NDArray[np.float64]:
    """``M (D, 3)`` with ``x · M`` = :func:`~sushi_prt.sh.transfer.exit_radiance` of a transfer
    vector of per-sample ``shape`` ``(C, n²)`` (or ``(n²,)``, mono): mono transfer lights each
    colour channel (``M[i, c] = L[c, i]``), ``C = 3`` channel ``c`` by ``L[c]``
    (``M[c n² + i, c] = L[c, i]``)."""
    light = np.asarray(lighting, dtype=np.float64)
    channels, n2 = (1, shape[0]) if len(shape) == 1 else shape
    if light.ndim != 2 or light.shape[0] != 3 or light.shape[1] < n2:
        raise InputError(
            f"lighting must have shape (3, m2) with m2 >= {n2}, got {light.shape}",
            field="lighting",
        )
    if channels == 1:
        return light[:, :n2].T.copy()
    if channels != 3:
        raise InputError(f"transfer must have 1 or 3 channels, got {channels}", field="transfer")
    matrix = np.zeros((3 * n2, 3))
    for c in range(3):
        matrix[c * n2 : (c + 1) * n2, c] = light[c, :n2]
    return matrix


def weight_images(
    compressed: Compressed, xy: ArrayLike, resolution: tuple[int, int]
) -> tuple[list[NDArray[np.float32]], NDArray[np.float32], NDArray[np.bool_]]:
    """Per-texel layout of ``compressed`` (samples at texels ``xy (T, 2)`` = ``(x, y)`` of a
    ``(W, H)`` texture): ``r / 4`` weight images ``(H, W, 4) float32`` (image ``j`` holds
    weights ``4j .. 4j + 3``), the cluster map ``(H, W, 1) float32`` (exact small integers) and
    the coverage ``(H, W) bool``. Texels without a sample are 0."""
    xy = np.asarray(xy, dtype=np.int64)
    width, height = resolution
    r = compressed.n_weights
    count = -(-r // 4)
    flat = np.zeros((height, width, 4 * count), dtype=np.float32)
    flat[xy[:, 1], xy[:, 0], :r] = compressed.weights
    ids = np.zeros((height, width, 1), dtype=np.float32)
    ids[xy[:, 1], xy[:, 0], 0] = compressed.cluster
    coverage = np.zeros((height, width), dtype=bool)
    coverage[xy[:, 1], xy[:, 0]] = True
    return [flat[..., 4 * j : 4 * j + 4].copy() for j in range(count)], ids, coverage


def sample_bilinear(
    weights: ArrayLike, cluster: ArrayLike, constants: ArrayLike, uvs: ArrayLike
) -> NDArray[np.float64]:
    """Filtered exit radiance ``(N, 3)`` at ``uvs (N, 2)`` from per-texel CPCA data, the way
    the runtime must do it (module docstring): ``weights (H, W, r)``, ``cluster (H, W[, 1])``,
    ``constants (k, 1 + r, 3)`` (:meth:`Compressed.cluster_constants`). The four nearest texels
    (clamped at the edges, the convention of
    :func:`sushi_prt.surface.textures.sample_bilinear`) are each reconstructed with their own
    cluster, then blended bilinearly."""
    w = np.asarray(weights, dtype=np.float64)
    ids = np.asarray(cluster).reshape(w.shape[:2]).astype(np.int64)
    table = np.asarray(constants, dtype=np.float64)
    uvs = np.asarray(uvs, dtype=np.float64)
    height, width = w.shape[:2]
    px = uvs[:, 0] * width - 0.5
    py = (1.0 - uvs[:, 1]) * height - 0.5
    x0, y0 = np.floor(px), np.floor(py)
    fx, fy = (px - x0)[:, None], (py - y0)[:, None]
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)

    def radiance(y, x):
        y, x = np.clip(y, 0, height - 1), np.clip(x, 0, width - 1)
        k = ids[y, x]
        return table[k, 0] + np.einsum("nj,njc->nc", w[y, x], table[k, 1:])

    top = radiance(y0, x0) * (1.0 - fx) + radiance(y0, x0 + 1) * fx
    bottom = radiance(y0 + 1, x0) * (1.0 - fx) + radiance(y0 + 1, x0 + 1) * fx
    return top * (1.0 - fy) + bottom * fy


# --------------------------------------------------------------------------------------------
# Private helpers
# --------------------------------------------------------------------------------------------


def _check_count(value, field: str, lo: int, hi: int, bound: str) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= value <= hi:
        what = "clusters" if field == "PCAClusters" else "weights"
        raise InputError(
            f"CPCA needs {lo} to {hi} {what} ({bound}), got {value!r}",
            field=field,
            expected=f"an integer in {lo}..{hi}",
        )


def _members(labels: NDArray, k: int):
    """``(cluster, row indices)`` of every non-empty cluster, in cluster order."""
    order = np.argsort(labels, kind="stable")
    bounds = np.searchsorted(labels[order], np.arange(k + 1))
    for c in range(k):
        if bounds[c + 1] > bounds[c]:
            yield c, order[bounds[c] : bounds[c + 1]]


def _blocks(n: int, block: int = _BLOCK):
    for start in range(0, n, block):
        yield slice(start, min(start + block, n))


def _kmeans(x: NDArray[np.float32], k: int, rng: np.random.Generator) -> NDArray[np.int64]:
    """Labels ``(N,)`` of Lloyd's k-means from a k-means++ start (drawn from a subsample)."""
    n = len(x)
    if k == 1:
        return np.zeros(n, dtype=np.int64)
    pool = x if n <= _INIT_SAMPLES else x[np.sort(rng.choice(n, _INIT_SAMPLES, replace=False))]
    centres = _kmeans_plus_plus(pool.astype(np.float64), k, rng)
    labels = np.full(n, -1, dtype=np.int64)
    x_norm = float(np.einsum("nd,nd->", x, x, dtype=np.float64))
    previous = np.inf
    for round_ in range(_KMEANS_ROUNDS):
        c32 = centres.astype(np.float32)
        c_norm = np.einsum("kd,kd->k", c32, c32)
        new = np.empty(n, dtype=np.int64)
        dist = np.empty(n, dtype=np.float32)
        sums = np.zeros((k, x.shape[1]))
        for s in _blocks(n):
            # |x - c|² up to the per-row constant |x|²: the argmin is the same
            part = c_norm - 2.0 * (x[s] @ c32.T)
            new[s] = np.argmin(part, axis=1)
            dist[s] = part[np.arange(len(part)), new[s]]
            onehot = np.zeros((k, len(part)), dtype=np.float32)
            onehot[new[s], np.arange(len(part))] = 1.0
            sums += onehot @ x[s]
        counts = np.bincount(new, minlength=k)
        if (counts == 0).any():  # an empty cluster takes the sample farthest from its centre
            far = dist + np.einsum("nd,nd->n", x, x)
            for c in np.flatnonzero(counts == 0):
                pick = int(np.argmax(far))
                new[pick], far[pick] = c, -np.inf
            counts = np.bincount(new, minlength=k)
            sums = np.zeros((k, x.shape[1]))
            np.add.at(sums, new, x)
        moved = int(np.count_nonzero(new != labels))
        inertia = x_norm + float(dist[np.isfinite(dist)].sum(dtype=np.float64))
        log.debug("k-means round %d: %d samples moved, inertia %.6g", round_, moved, inertia)
        labels = new
        centres = sums / counts[:, None]
        if moved <= _KMEANS_MOVED * n or previous - inertia <= _KMEANS_TOLERANCE * inertia:
            break
        previous = inertia
    return labels


def _kmeans_plus_plus(pool: NDArray[np.float64], k: int, rng: np.random.Generator) -> NDArray:
    """k-means++ seeding (Arthur & Vassilvitskii 2007) over ``pool``: ``(k, D)`` centres."""
    centres = [pool[rng.integers(len(pool))]]
    nearest = np.einsum("nd,nd->n", pool - centres[0], pool - centres[0])
    for _ in range(1, k):
        total = nearest.sum()
        if total <= 0:  # fewer distinct points than clusters: repeat one
            pick = int(rng.integers(len(pool)))
        else:
            pick = int(np.searchsorted(np.cumsum(nearest), rng.random() * total))
            pick = min(pick, len(pool) - 1)
        centres.append(pool[pick])
        diff = pool - pool[pick]
        nearest = np.minimum(nearest, np.einsum("nd,nd->n", diff, diff))
    return np.array(centres)


def _fit_bases(
    x: NDArray[np.float32], labels: NDArray, k: int, r: int
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Each cluster's mean ``(k, D)`` and top-``r`` principal directions ``(k, r, D)``
    (eigenvectors of the covariance, decreasing eigenvalue). An empty cluster gets mean 0 and
    the first ``r`` unit vectors."""
    d = x.shape[1]
    mean = np.zeros((k, d), dtype=np.float32)
    basis = np.tile(np.eye(r, d, dtype=np.float32), (k, 1, 1))
    for c, rows in _members(labels, k):
        members = x[rows]  # one gather per cluster
        m32 = members.mean(axis=0, dtype=np.float64).astype(np.float32)
        members -= m32
        cov = np.zeros((d, d))
        for s in _blocks(len(rows)):
            cov += members[s].T @ members[s]
        # the r largest eigenvalues' eigenvectors, ascending
        _, vectors = scipy.linalg.eigh(cov, subset_by_index=(d - r, d - 1))
        mean[c] = m32
        basis[c] = vectors[:, ::-1].T.astype(np.float32)
    return mean, basis


def _residual_sum(x: NDArray[np.float32], mean, basis, labels) -> float:
    """``Σ_p |x_p − x̂_p|²`` in float64, from the explicit reconstruction (accurate)."""
    total = 0.0
    for c, rows in _members(np.asarray(labels, dtype=np.int64), len(mean)):
        for s in _blocks(len(rows)):
            centred = x[rows[s]] - mean[c]
            residual = centred - (centred @ basis[c].T) @ basis[c]
            total += float(np.einsum("nd,nd->", residual, residual, dtype=np.float64))
    return total


def _iterate(x, mean, basis, labels, r: int):
    """Sloan et al.'s iterative CPCA from ``(mean, basis, labels)``: the best state seen.

    Each round is one pass of :func:`_reassign` over the samples (one float32 matrix product per
    block) and a refit from per-cluster moments that are updated with the samples that moved
    (:class:`_Moments`), so only the first round touches every sample's outer product."""
    k = len(mean)
    centre = x.mean(axis=0, dtype=np.float64).astype(np.float32)  # distances about the centroid
    x_norm = np.empty(len(x), dtype=np.float32)  # (N,) |x − centre|², the same every round
    for s in _blocks(len(x)):
        shifted = x[s] - centre
        x_norm[s] = np.einsum("nd,nd->n", shifted, shifted)
    moments = _Moments(x, labels, k, mean)
    start = (mean, basis, labels)
    best, best_err = start, np.inf
    best_accurate = None  # float64 residual of `best`, computed only when float32 cannot tell
    for round_ in range(_HQ_ROUNDS):
        new, worst, err = _reassign(x, centre, x_norm, mean, basis, labels)
        if err < best_err:
            improved = best_err - err
            best, best_err, best_accurate = (mean, basis, labels), err, None
            if improved <= _HQ_TOLERANCE * err:
                break
        else:
            # the float32 totals tie within rounding (a near-exact fit): decide in float64
            accurate = _residual_sum(x, mean, basis, labels)
            if best_accurate is None:
                best_accurate = _residual_sum(x, *best[:2], best[2])
            if not accurate < best_accurate:
                break
            improved = best_accurate - accurate
            best, best_err, best_accurate = (mean, basis, labels), err, accurate
            if improved <= _HQ_TOLERANCE * accurate:
                break
        counts = np.bincount(new, minlength=k)
        if (counts == 0).any():  # an empty cluster takes the worst-reconstructed sample
            for c in np.flatnonzero(counts == 0):
                pick = int(np.argmax(worst))
                new[pick], worst[pick] = c, -np.inf
        moved = np.flatnonzero(new != labels)
        if len(moved) == 0:
            break
        changed = moments.move(x, moved, labels[moved], new[moved])
        labels = new
        mean, basis = moments.fit(r, mean, basis, changed)
        log.debug("CPCA round %d: squared error %.6g, %d samples moved", round_, err, len(moved))
    if best is not start:
        accurate = _residual_sum(x, *best[:2], best[2])
        if accurate > _residual_sum(x, *start[:2], start[2]):  # rounding: never worse than fast
            best = start
    return best


def _reassign(x, centre, x_norm, mean, basis, labels):
    """One reassignment pass: every sample's best cluster ``(N,) int64``, its squared error
    there ``(N,) float32`` and the total squared error at ``labels`` (float64 sum).

    The error is translation invariant; samples and means are taken about ``centre (D,)`` (the
    data's centroid, ``x_norm (N,)`` = ``|x − centre|²``) so that a large common component
    does not cancel in float32.

    The error in cluster ``k`` is ``|x|² + (|m_k|² − 2 x·m_k) − Σ_j (x·b_kj − b_kj·m_k)²``.
    With ``x`` extended by a constant 1 (``x' (b, D + 1)``, one block of ``b`` rows), one float32
    product ``x' T`` with ``T (D + 1, k + k r)`` (columns ``−2 m_k | |m_k|²`` then ``b_kj |
    −b_kj·m_k`` at ``k + j k + c``) gives both bracketed terms of every cluster; the sum over
    ``j`` of the squares is a second product with the 0/1 matrix ``(k r, k)``."""
    n, d = x.shape
    k, r, _ = basis.shape
    mean = mean - centre
    table = np.empty((d + 1, k + r * k), dtype=np.float32)
    table[:d, :k] = -2.0 * mean.T
    table[d, :k] = np.einsum("kd,kd->k", mean, mean)
    table[:d, k:] = basis.transpose(2, 1, 0).reshape(d, r * k)
    table[d, k:] = -np.einsum("krd,kd->rk", basis, mean).reshape(r * k)
    fold = np.zeros((r * k, k), dtype=np.float32)  # sums the r squares of each cluster
    fold[np.arange(r * k), np.arange(r * k) % k] = 1.0
    new = np.empty(n, dtype=np.int64)
    worst = np.empty(n, dtype=np.float32)
    total = 0.0
    extended = np.ones((min(n, _HQ_BLOCK), d + 1), dtype=np.float32)  # x' of one block
    for s in _blocks(n, _HQ_BLOCK):
        rows = np.arange(s.stop - s.start)
        xs = extended[: len(rows)]
        np.subtract(x[s], centre, out=xs[:, :d])
        product = xs @ table
        proj = product[:, k:]
        np.square(proj, out=proj)
        err = product[:, :k] - proj @ fold
        err += x_norm[s, None]
        new[s] = np.argmin(err, axis=1)
        worst[s] = err[rows, new[s]]
        total += float(err[rows, labels[s]].sum(dtype=np.float64))
    return new, worst, total


class _Moments:
    """Per-cluster sample count, first and second moments about a fixed per-cluster origin
    ``o_k`` (the starting mean, so the float64 sums stay well conditioned): ``count (k,)``,
    ``first (k, D) = Σ (x − o_k)``, ``second (k, D, D) = Σ (x − o_k)(x − o_k)ᵀ`` (float64), kept
    exact under moves of samples between clusters."""

    def __init__(self, x, labels, k: int, origin) -> None:
        d = x.shape[1]
        self.origin = np.asarray(origin, dtype=np.float64)
        self.count = np.zeros(k, dtype=np.int64)
        self.first = np.zeros((k, d))
        self.second = np.zeros((k, d, d))
        for c, rows in _members(labels, k):
            for s in _blocks(len(rows)):
                self._add(c, x[rows[s]], 1.0)

    def _add(self, c: int, samples, sign: float) -> None:
        y = samples.astype(np.float64) - self.origin[c]
        self.count[c] += int(sign) * len(y)
        self.first[c] += sign * y.sum(axis=0)
        self.second[c] += sign * (y.T @ y)

    def move(self, x, moved, old, new) -> NDArray[np.int64]:
        """Move samples ``moved`` from clusters ``old`` to ``new``; the clusters changed."""
        k = len(self.count)
        for c, rows in _members(old, k):
            for s in _blocks(len(rows)):
                self._add(c, x[moved[rows[s]]], -1.0)
        for c, rows in _members(new, k):
            for s in _blocks(len(rows)):
                self._add(c, x[moved[rows[s]]], 1.0)
        return np.union1d(old, new)

    def fit(self, r: int, mean, basis, changed):
        """Mean ``(k, D)`` and top-``r`` principal directions ``(k, r, D)`` (float32) of the
        clusters ``changed``; the others keep ``mean`` and ``basis``."""
        mean, basis = mean.copy(), basis.copy()
        d = mean.shape[1]
        for c in changed:
            count = self.count[c]
            if count == 0:
                mean[c], basis[c] = 0.0, np.eye(r, d, dtype=np.float32)
                continue
            centre = self.first[c] / count
            scatter = self.second[c] - count * np.outer(centre, centre)
            _, vectors = scipy.linalg.eigh(scatter, subset_by_index=(d - r, d - 1))
            mean[c] = (self.origin[c] + centre).astype(np.float32)
            basis[c] = vectors[:, ::-1].T.astype(np.float32)
        return mean, basis
