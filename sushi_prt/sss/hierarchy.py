"""Hierarchical dipole scatter sum (Jensen & Buhler 2002): an octree of irradiance samples.

The exit transfer of :func:`sushi_prt.sss.dipole.scatter_sum`,
``T(x_o) = Σ_i K(|x_o − x_i|, A_i) E(x_i)``, without its cut-off and in O(M log N) instead of
O(M · neighbours): the samples are put in an octree whose every node stores its total area
``A = Σ A_i``, the area-weighted mean position ``x̄ = Σ A_i x_i / A`` and the area-weighted
irradiance ``S = Σ A_i E_i``. For each exit point the tree is walked from the root; a node that
is small as seen from the exit point,

    size / |x_o − x̄| < ε          size = 2 max_i (|x_i − x̄| + ρ_i),   ρ_i = √(A_i / π)

(Jensen & Buhler's criterion, the node's extent including the discs its samples stand for), is
used whole, ``R_d(|x_o − x̄|) S``; otherwise its children are visited, and the samples of a leaf
that fails the test are summed exactly with :func:`sushi_prt.sss.dipole.area_kernel`. The
mean position makes the error of a node second order in size / distance; with ``epsilon = 0`` no
node is used whole and the sum is the exact all-pairs sum (to float rounding).

Stages, one private function each: the tree (``_build_tree``: Morton order, then level by level
nodes as runs of that order, aggregates with ``np.add.reduceat``), the traversal of a block of
exit points (``_block_traverse``: the frontier of (exit point, node) pairs, level by level with
masks), and the accumulation (``_accumulate``: a sparse (exit point × node or sample) matrix per
channel times the node sums or the sample irradiance). The kernel functions are the dipole
module's own (``_rd_channel``, ``_kernel_channel``); there is no second dipole here.

Arrays: ``positions (N, 3)``, ``areas (N,)``, irradiance transfer ``(N, 3, K)`` (3 channels, K
SH coefficients each, index ``l*l + l + m``, not touched), exit transfer ``(M, 3, K)`` float64,
the same as :func:`sushi_prt.sss.dipole.scatter_sum`.

Nodes wholly beyond the radius outside which the dipole leaves a share ``negligible`` (1e-6) of
R_d,total are skipped (a far lower share than the cut-off of ``scatter_sum``, 1e-3, since the
hierarchy makes the light from far away cheap, not free).

Public names: :data:`DEFAULT_EPSILON`, :data:`DEFAULT_NEGLIGIBLE`,
:func:`hierarchical_scatter_sum`.

Reference: H. W. Jensen, J. Buhler, "A Rapid Hierarchical Rendering Technique for Translucent
Materials", SIGGRAPH 2002 (the octree, the area-weighted node values and the solid-angle-like
error criterion).
"""

from __future__ import annotations

import logging
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from scipy import sparse

from ..base.materials import DipoleMaterial
from . import dipole

__all__ = ["DEFAULT_EPSILON", "DEFAULT_NEGLIGIBLE", "hierarchical_scatter_sum"]

log = logging.getLogger(__name__)

DEFAULT_EPSILON = 0.35  # size / distance; relative RMS 1.4e-4 on the tests' skin1 sphere
DEFAULT_NEGLIGIBLE = 1e-6  # share of R_d,total beyond the skip radius (44 mm for skin1)
_LEAF_SIZE = 8  # samples per leaf at most (unless the maximum depth is reached)
_MAX_DEPTH = 16  # Morton bits per axis: 65,536 cells per side at the deepest level
_BLOCK_TARGETS = 1024  # exit points traversed together (bounds the frontier's memory)


def hierarchical_scatter_sum(
    positions,
    areas,
    irradiance,
    material: DipoleMaterial,
    epsilon: float = DEFAULT_EPSILON,
    *,
    receivers=None,
    mm_per_unit: float = 1.0,
    negligible: float = DEFAULT_NEGLIGIBLE,
    leaf_size: int = _LEAF_SIZE,
    workers: int | None = None,
) -> np.ndarray:
    """Exit transfer t_o(x_o) ≈ Σ_i K(|x_o − x_i|, A_i) E(x_i) by the octree (module docstring).

    ===============  ==================  ==================================================
    Argument         Shape               Meaning
    ===============  ==================  ==================================================
    ``positions``    (N, 3)              irradiance sample points x_i (scene units)
    ``areas``        (N,)                surface area A_i each sample stands for (units²)
    ``irradiance``   (N, 3, K)           irradiance transfer E(x_i), 3 channels, K coeffs
    ``material``     DipoleMaterial      the medium (coefficients per mm)
    ``epsilon``      float (0.35)        a node is used whole when size / distance < ε;
                                         0 gives the exact all-pairs sum
    ``receivers``    (M, 3) or None      exit points x_o (scene units); default the samples
    ``mm_per_unit``  float (1.0)         length scale: millimetres per scene unit
    ``negligible``   float (1e-6)        nodes wholly beyond the radius whose tail holds this
                                         share of R_d,total are skipped
                                         (:func:`sushi_prt.sss.dipole.cutoff_radius`); 0
                                         skips none
    ``leaf_size``    int (8)             samples per octree leaf at most
    ``workers``      int or None         threads over blocks of exit points (numpy releases
                                         the GIL in its kernels); default ``os.cpu_count()``
    ===============  ==================  ==================================================

    Returns ``(M, 3, K)`` float64, like :func:`sushi_prt.sss.dipole.scatter_sum` (whose
    ``exact=True`` sum this approximates; no cut-off radius). Raises ``ValueError`` naming the
    argument for bad shapes, non-finite positions, negative areas, ε < 0, ``negligible``
    outside [0, 1) or leaf_size < 1. With ``epsilon=0, negligible=0`` it is the exact sum.
    """
    points, weights, values, targets = dipole._scatter_inputs(
        positions, areas, irradiance, receivers, mm_per_unit
    )
    epsilon = float(epsilon)
    if not (np.isfinite(epsilon) and epsilon >= 0):
        raise ValueError(
            f"hierarchical_scatter_sum: epsilon must be finite and >= 0, got {epsilon}"
        )
    negligible = float(negligible)
    if not (0.0 <= negligible < 1.0):
        raise ValueError(
            f"hierarchical_scatter_sum: negligible must be in [0, 1), got {negligible}"
        )
    skip = dipole.cutoff_radius(material, negligible) if negligible > 0 else np.inf
    if int(leaf_size) < 1:
        raise ValueError(f"hierarchical_scatter_sum: leaf_size must be >= 1, got {leaf_size}")
    if np.any(weights < 0) or not np.all(np.isfinite(weights)):
        raise ValueError("hierarchical_scatter_sum: areas must be finite and >= 0")
    out = np.zeros((len(targets), 3, values.shape[2]))  # (M, 3, K)
    if len(points) == 0 or len(targets) == 0:
        return out
    tree = _build_tree(points, weights, values, int(leaf_size))
    # Exit points in Morton order (the samples' own when they are the exit points): a block's
    # pairs then touch few nodes, which keeps the gathers in cache; out is restored at the end.
    order = tree.order if receivers is None else np.argsort(_morton_codes(targets), kind="stable")
    targets = targets[order]
    sorted_out = np.zeros_like(out)

    def run(start: int) -> tuple[int, int]:
        block = slice(start, start + _BLOCK_TARGETS)  # disjoint rows of out per block
        return _block_traverse(material, tree, targets[block], epsilon, skip, sorted_out[block])

    workers = (os.cpu_count() or 1) if workers is None else int(workers)
    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        counts = list(pool.map(run, range(0, len(targets), _BLOCK_TARGETS)))
    pairs = np.sum(counts, axis=0)
    out[order] = sorted_out
    log.debug(
        "hierarchical_scatter_sum: %d receivers, %d samples, %d nodes, ε %.3g: %.3g nodes and "
        "%.3g samples per receiver",
        len(targets),
        len(points),
        len(tree.area),
        epsilon,
        pairs[0] / len(targets),
        pairs[1] / len(targets),
    )
    return out


# ---------------------------------------------------------------------------------------------
# Private helpers
# ---------------------------------------------------------------------------------------------


@dataclass
class _Tree:
    """The octree, nodes of all levels concatenated (root first), samples in Morton order."""

    mean: np.ndarray  # (Nn, 3) area-weighted mean position of each node (mm)
    area: np.ndarray  # (Nn,) total area (mm²)
    size2: np.ndarray  # (Nn,) squared size: (2 max_i (|x_i − x̄| + ρ_i))²
    reach: np.ndarray  # (Nn,) max_i (|x_i − x̄| + ρ_i): half the size
    sums: np.ndarray  # (3, Nn, K) area-weighted irradiance sum per channel
    first: np.ndarray  # (Nn,) first sample (sorted order)
    count: np.ndarray  # (Nn,) samples
    child_first: np.ndarray  # (Nn,) first child's node id (-1 for leaves)
    child_count: np.ndarray  # (Nn,) children (0 for leaves)
    points: np.ndarray  # (N, 3) samples in Morton order (mm)
    order: np.ndarray  # (N,) the input index of each sorted sample
    rho: np.ndarray  # (N,) disc radius √(A_i / π) of each sorted sample
    values: np.ndarray  # (3, N, K) irradiance per channel of each sorted sample


def _build_tree(points: np.ndarray, weights: np.ndarray, values: np.ndarray, leaf: int) -> _Tree:
    """The octree of samples ``points (N, 3)`` (mm), ``weights (N,)`` (mm²), ``values (N, 3,
    K)``: samples sorted by Morton code, every node a run of that order; a node with more than
    ``leaf`` samples (and above the deepest level) has as children the runs of its code at the
    next level."""
    codes = _morton_codes(points)
    order = np.argsort(codes, kind="stable")
    codes = codes[order]
    pts = points[order]
    w = weights[order]
    vals = values[order]  # (N, 3, K)
    n, k = len(pts), vals.shape[2]
    rho = np.sqrt(w / np.pi)
    # Per-sample rows to aggregate: area, area · position, area · irradiance (3 K), padded with a
    # zero row so that every (start, end) pair is a valid reduceat index.
    rows = np.zeros((n + 1, 4 + 3 * k))
    rows[:n, 0] = w
    rows[:n, 1:4] = w[:, None] * pts
    rows[:n, 4:] = (w[:, None, None] * vals).reshape(n, 3 * k)

    levels = []  # per level: (starts, ends)
    starts, ends = np.array([0]), np.array([n])
    for depth in range(_MAX_DEPTH + 1):
        levels.append((starts, ends))
        split = (ends - starts > leaf) & (depth < _MAX_DEPTH)
        if not split.any():
            break
        # Samples of the nodes that split, and where their next-level code changes (a change of
        # parent is a change of code, and gaps between split parents end a run too).
        idx = _ranges(starts[split], ends[split])
        key = codes[idx] >> np.uint64(3 * (_MAX_DEPTH - depth - 1))
        change = np.ones(len(idx), dtype=bool)
        change[1:] = (key[1:] != key[:-1]) | (idx[1:] != idx[:-1] + 1)
        heads = np.flatnonzero(change)
        starts = idx[heads]
        ends = idx[np.append(heads[1:], len(idx)) - 1] + 1

    # Concatenate the levels and link each split node to its children (the next level's runs).
    offsets = np.cumsum([0] + [len(s) for s, _ in levels])
    first = np.concatenate([s for s, _ in levels])
    last = np.concatenate([e for _, e in levels])
    child_first = np.full(len(first), -1, dtype=np.int64)
    child_count = np.zeros(len(first), dtype=np.int64)
    for depth in range(len(levels) - 1):
        s, e = levels[depth]
        nxt = levels[depth + 1][0]
        lo_c = np.searchsorted(nxt, s)
        hi_c = np.searchsorted(nxt, e)
        node = slice(offsets[depth], offsets[depth + 1])
        child_count[node] = hi_c - lo_c
        child_first[node] = np.where(hi_c > lo_c, lo_c + offsets[depth + 1], -1)

    bounds = np.stack([first, last], axis=1).ravel()
    agg = np.add.reduceat(rows, bounds, axis=0)[::2]  # (Nn, 4 + 3K)
    area = agg[:, 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(area[:, None] > 0, agg[:, 1:4] / area[:, None], np.nan)
    # Nodes of zero area: their plain centroid (they contribute nothing, but need a position).
    empty = ~(area > 0)
    if empty.any():
        plain = np.add.reduceat(np.vstack([pts, np.zeros((1, 3))]), bounds, axis=0)[::2]
        mean[empty] = plain[empty] / (last - first)[empty, None]
    sums = np.ascontiguousarray(np.moveaxis(agg[:, 4:].reshape(-1, 3, k), 1, 0))  # (3, Nn, K)
    # Node extents: max over its samples of |x_i − x̄| + ρ_i, level by level.
    reach = np.empty(len(first))
    for depth, (s, e) in enumerate(levels):
        node = np.arange(offsets[depth], offsets[depth + 1])
        counts = e - s
        owner = np.repeat(node, counts)
        members = _ranges(s, e)
        d = np.sqrt(np.sum((pts[members] - mean[owner]) ** 2, axis=1)) + rho[members]
        heads = np.concatenate([[0], np.cumsum(counts)[:-1]])
        reach[node] = np.maximum.reduceat(d, heads)
    return _Tree(
        mean=mean,
        area=area,
        size2=(2.0 * reach) ** 2,
        reach=reach,
        sums=sums,
        first=first,
        count=last - first,
        child_first=child_first,
        child_count=child_count,
        points=pts,
        order=order,
        rho=rho,
        values=np.ascontiguousarray(np.moveaxis(vals, 1, 0)),
    )


def _block_traverse(
    material: DipoleMaterial,
    tree: _Tree,
    targets: np.ndarray,
    epsilon: float,
    skip: float,
    out: np.ndarray,
) -> tuple[int, int]:
    """Adds the hierarchical sum at ``targets (m, 3)`` (mm) to ``out (m, 3, K)``; returns the
    numbers of (target, node) pairs used whole and (target, sample) pairs summed exactly.

    The frontier is a list of (target, node) pairs, sorted by target (the order every expansion
    keeps); each step classifies its pairs with masks: far (used whole), a leaf to sum exactly,
    or a node to replace by its children; pairs wholly beyond ``skip`` (mm) are dropped."""
    m = len(targets)
    eps2 = epsilon * epsilon
    t = np.arange(m)  # frontier: target of each pair
    node = np.zeros(m, dtype=np.int64)  # frontier: node of each pair (the root)
    whole = exact = 0
    while t.size:
        diff = targets[t] - tree.mean[node]
        dist2 = np.einsum("ij,ij->i", diff, diff)
        if np.isfinite(skip):
            keep = dist2 < (skip + tree.reach[node]) ** 2  # some sample closer than skip
            t, node, diff, dist2 = t[keep], node[keep], diff[keep], dist2[keep]
        far = tree.size2[node] < eps2 * dist2  # size / distance < ε
        if far.any():
            tf, nf = t[far], node[far]
            r2 = dist2[far]
            weights = [dipole._rd_channel(material, c, r2) for c in range(3)]
            _accumulate(out, m, tf, nf, weights, tree.sums)
            whole += tf.size
        near = ~far
        t, node = t[near], node[near]
        leaf = tree.child_count[node] == 0
        if leaf.any():
            tl, nl = t[leaf], node[leaf]
            ts = np.repeat(tl, tree.count[nl])
            samples = _ranges(tree.first[nl], tree.first[nl] + tree.count[nl])
            d = targets[ts] - tree.points[samples]
            r = np.sqrt(np.einsum("ij,ij->i", d, d))
            rho = tree.rho[samples]
            weights = [dipole._kernel_channel(material, c, r, rho) for c in range(3)]
            _accumulate(out, m, ts, samples, weights, tree.values)
            exact += ts.size
        inner = ~leaf
        t, node = t[inner], node[inner]
        counts = tree.child_count[node]
        t = np.repeat(t, counts)
        node = _ranges(tree.child_first[node], tree.child_first[node] + counts)
    return whole, exact


def _accumulate(out, m, rows, cols, weights, table) -> None:
    """``out[:, c] += W_c @ table[c]`` for the sparse (m × len(table[c])) matrices W_c of
    entries ``weights[c]`` at (``rows``, ``cols``); ``rows`` is sorted (a CSR layout)."""
    indptr = np.zeros(m + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=m), out=indptr[1:])
    shape = (m, table.shape[1])
    for c in range(3):
        matrix = sparse.csr_matrix((weights[c], cols, indptr), shape=shape)
        out[:, c, :] += matrix @ table[c]


def _ranges(starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """The integers of the ranges [starts[j], ends[j]) concatenated, int64."""
    counts = ends - starts
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    heads = np.cumsum(counts) - counts
    return np.repeat(starts - heads, counts) + np.arange(total, dtype=np.int64)


def _morton_codes(points: np.ndarray) -> np.ndarray:
    """Morton codes ``(N,) uint64`` of ``points (N, 3)`` on a grid of 2^16 cells per side over
    their bounding cube."""
    lo = points.min(axis=0)
    extent = max(float(np.max(points.max(axis=0) - lo)), 1e-300)
    cells = (1 << _MAX_DEPTH) - 1
    grid = np.minimum((points - lo) / extent * cells, cells).astype(np.uint64)
    return _morton(grid)


def _morton(grid: np.ndarray) -> np.ndarray:
    """Morton (z-order) codes of integer cells ``grid (N, 3)`` < 2^16, ``(N,) uint64``: the bits
    of x, y, z interleaved, x lowest."""
    code = np.zeros(len(grid), dtype=np.uint64)
    for axis in range(3):
        v = grid[:, axis].astype(np.uint64)
        v = (v | (v << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
        v = (v | (v << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
        v = (v | (v << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
        v = (v | (v << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
        v = (v | (v << np.uint64(2))) & np.uint64(0x1249249249249249)
        code |= v << np.uint64(axis)
    return code
