"""Hierarchical dipole scatter sum (Jensen & Buhler 2002): an octree of irradiance samples.

The exit transfer of :func:`sushi_prt.sss.dipole.scatter_sum`,
``T(x_o) = Σ_i K(|x_o − x_i|, A_i) E(x_i)``, without its cut-off and in O(M log N) instead of
O(M · neighbours): the samples are put in an octree whose every node stores its total area
``A = Σ A_i``, the area-weighted mean position ``x̄ = Σ A_i x_i / A`` and the area-weighted
irradiance ``S = Σ A_i E_i``. For each exit point the tree is walked from the root; a node that
is small as seen from the exit point,

    size / |x_o − x̄| < ε          size = 2 max_i (|x_i − x̄| + ρ_i),   ρ_i = √(A_i / π)

(Jensen & Buhler's criterion, the node's extent including the discs its samples stand for), is
used whole; otherwise its children are visited, and the samples of a leaf that fails the test are
summed exactly with :func:`sushi_prt.sss.dipole.area_kernel`. A node used whole contributes the
second-order expansion of its samples' kernels about its mean position (beyond Jensen & Buhler's
monopole ``R_d(|x_o − x̄|) S``)::

    S · [f + ½ (f'' · c_uu + (f'/r) (tr C − c_uu))],   f = R_d(r),  r = |x_o − x̄|

with C the node's area-weighted second moments about x̄ (each sample's disc adding ρ_i²/3 per
axis, the spread its area kernel has to second order) and ``c_uu`` C along x_o − x̄. The mean
position makes the first-order term vanish for irradiance uniform over the node, the second
moments remove the second-order one — the bias of the monopole, which under-counts a convex
kernel (a slab's energy 8e-4 low at ε = 0.35 without them, 6e-5 at ε = 0.5 with them). The
error left is third order in size / distance plus the terms of the irradiance's variation
within a node, first order in its gradient (``tests/test_sss_hierarchy.py`` checks the order).
Measured relative RMS against the exact sum at the default ε = 0.5 (and at 0.7): 1.4e-4
(6.5e-4) on the issue's skin1 100 mm sphere of 20 k samples with irradiance uniform in [0, 1];
8e-4 (2.2e-3) on a skin1 slab of 40 mm at 1 mm spacing under the smooth irradiance (1, x, x²,
cos 3x) of ``tests/test_subsurface.py``, whose signed and curved coefficients are the hard
part; 2.4e-4 (8e-4) for (1, x, y, z) on a 20 mm sphere. White noise of both signs, whose exit
transfer is small, is the worst case: 3.3e-3 (1e-2) on 800 samples of a 10 mm sphere (spacing
1.3 mm, about skin1's blue diffusion length). Storing each node's first moments of the
irradiance (3 · 3K more values per node) cut these errors 4-5× at the same ε but tripled the
time, a worse trade than a smaller ε. With ``epsilon = 0`` no node is used whole and the sum
is the exact all-pairs sum (to the float32 rounding of the weights).

Stages, one private function each: the tree (``_build_tree``: Morton order, then level by level
nodes as runs of that order, aggregates with ``np.add.reduceat``), its depth-first flattening
(``_flatten``: nodes and samples as one sequence of *items*, each with the item to go on with
when its subtree is skipped), and the traversal (``_traverse``: a Dr.Jit kernel, one lane per
exit point, a stackless walk of that sequence with the exit transfer as loop state). The
kernel's R_d and area kernel are ``_rd_channel`` and ``_kernel_channel`` of the dipole module
written in Dr.Jit (``_weights``); ``tests/test_sss_hierarchy.py`` holds them to the exact sum.

Precision: positions, distances and the sums are float64; the kernel weights are evaluated in
float32 (relative rounding ~1e-7, four orders below the error bound; ``_weights``).

Determinism: each exit point's sum is accumulated by one lane in the fixed item order, so the
result does not depend on the number of threads (or on how targets are blocked).

Arrays: ``positions (N, 3)``, ``areas (N,)``, irradiance transfer ``(N, 3, K)`` (3 channels, K
SH coefficients each, index ``l*l + l + m``, not touched), exit transfer ``(M, 3, K)`` float64,
the same as :func:`sushi_prt.sss.dipole.scatter_sum`.

Nodes (and samples) wholly beyond the radius outside which the dipole leaves a share
``negligible`` (1e-6) of R_d,total are skipped (a far lower share than the cut-off of
``scatter_sum``, 1e-3, since the hierarchy makes the light from far away cheap, not free).

Cost: about 800 items per exit point at 200 k samples (330 nodes used whole, 270 samples, 140
nodes descended into); ``benchmarks/sss_hierarchy.py`` times it.

Public names: :data:`DEFAULT_EPSILON`, :data:`DEFAULT_NEGLIGIBLE`,
:func:`hierarchical_scatter_sum`.

Reference: H. W. Jensen, J. Buhler, "A Rapid Hierarchical Rendering Technique for Translucent
Materials", SIGGRAPH 2002 (the octree, the area-weighted node values and the solid-angle-like
error criterion). The second-moment term is the quadrupole of a Barnes–Hut / multipole
expansion (J. Barnes, P. Hut, Nature 324, 1986) of the radial kernel R_d.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable
from dataclasses import dataclass

import drjit as dr
import numpy as np

from ..base.backend import array_namespace
from ..base.materials import DipoleMaterial
from ..sh.transfer import diffuse_transmittance
from . import dipole
from .dipole import Profile
from .tabulated import TabulatedProfile

__all__ = ["DEFAULT_EPSILON", "DEFAULT_NEGLIGIBLE", "hierarchical_scatter_sum"]

log = logging.getLogger(__name__)

# Dr.Jit array types of sushi-prt's variant (drjit.llvm.ad by default, drjit.cuda.ad on a GPU)
_arrays = array_namespace()
Array4f, Array4f64, Bool, Float32, Float64, UInt32 = (
    _arrays.Array4f,
    _arrays.Array4f64,
    _arrays.Bool,
    _arrays.Float32,
    _arrays.Float64,
    _arrays.UInt32,
)

DEFAULT_EPSILON = 0.5  # size / distance; relative RMS 1.4e-4 on the 20 k skin1 sphere
DEFAULT_NEGLIGIBLE = 1e-6  # share of R_d,total beyond the skip radius (44 mm for skin1)
_LEAF_SIZE = 16  # samples per leaf at most (unless the maximum depth is reached)
_MAX_DEPTH = 16  # Morton bits per axis: 65,536 cells per side at the deepest level
_BLOCK_TARGETS = 1 << 16  # exit points per kernel launch (progress is reported per launch)
_COEFFS_PER_LAUNCH = 16  # SH coefficients per channel summed by one launch (its loop state)

Progress = Callable[[int, int], None]  # (exit points done, exit points in all)


def hierarchical_scatter_sum(
    positions,
    areas,
    irradiance,
    material: Profile,
    epsilon: float = DEFAULT_EPSILON,
    *,
    receivers=None,
    mm_per_unit: float = 1.0,
    negligible: float = DEFAULT_NEGLIGIBLE,
    leaf_size: int = _LEAF_SIZE,
    progress: Progress | None = None,
) -> np.ndarray:
    """Exit transfer t_o(x_o) ≈ Σ_i K(|x_o − x_i|, A_i) E(x_i) by the octree (module docstring).

    ===============  ==================  ==================================================
    Argument         Shape               Meaning
    ===============  ==================  ==================================================
    ``positions``    (N, 3)              irradiance sample points x_i (scene units)
    ``areas``        (N,)                surface area A_i each sample stands for (units²)
    ``irradiance``   (N, 3, K)           irradiance transfer E(x_i), 3 channels, K coeffs
    ``material``     Profile             the kernel: a DipoleMaterial (the dipole) or a
                                         TabulatedProfile (coefficients per mm)
    ``epsilon``      float (0.5)         a node is used whole when size / distance < ε;
                                         0 gives the exact all-pairs sum
    ``receivers``    (M, 3) or None      exit points x_o (scene units); default the samples
    ``mm_per_unit``  float (1.0)         length scale: millimetres per scene unit
    ``negligible``   float (1e-6)        nodes wholly beyond the radius whose tail holds this
                                         share of R_d,total are skipped
                                         (:func:`sushi_prt.sss.dipole.cutoff_radius`); 0
                                         skips none
    ``leaf_size``    int (16)            samples per octree leaf at most
    ``progress``     callable or None    ``progress(done, total)`` after each block of exit
                                         points (M in all)
    ===============  ==================  ==================================================

    Returns ``(M, 3, K)`` float64, like :func:`sushi_prt.sss.dipole.scatter_sum` (whose
    ``exact=True`` sum this approximates; no cut-off radius). Raises ``ValueError`` naming the
    argument for bad shapes, non-finite positions or irradiance, negative areas, ε < 0,
    ``negligible`` outside [0, 1) or leaf_size < 1. With ``epsilon=0, negligible=0`` it is the
    exact sum.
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
    m, k = len(targets), values.shape[2]
    out = np.zeros((m, 3, k))  # (M, 3, K)
    if len(points) == 0 or m == 0 or k == 0:
        if progress is not None:
            progress(m, m)
        return out
    tree = _build_tree(points, weights, values, int(leaf_size))
    items = _flatten(tree)
    nodes = len(tree.area)
    # Exit points in Morton order (the samples' own when they are the exit points): the lanes of
    # a SIMD packet then walk nearly the same items; out is restored at the end.
    order = tree.order if receivers is None else np.argsort(_morton_codes(targets), kind="stable")
    del tree  # copied into the items; the host arrays go as soon as they are on the device
    targets = targets[order]
    sorted_out = np.empty_like(out)
    device = _DeviceItems.upload(items)
    weigh = _kernel(material)  # a tabulated profile's tables go to the device once
    chunks = [(lo, hi, *_value_table(items, lo, hi)) for lo, hi in _coefficient_chunks(k)]
    del items
    for start in range(0, m, _BLOCK_TARGETS):
        block = slice(start, min(m, start + _BLOCK_TARGETS))
        xyz = [Float64(np.ascontiguousarray(targets[block, axis])) for axis in range(3)]
        for lo, hi, table, quads in chunks:
            sums = _traverse(weigh, device, table, quads, xyz, epsilon, skip, hi - lo)
            sorted_out[block, :, lo:hi] = np.moveaxis(sums, 2, 0)  # sums (3, hi − lo, m)
        if progress is not None:
            progress(block.stop, m)
    out[order] = sorted_out
    log.debug(
        "hierarchical_scatter_sum: %d receivers, %d samples, %d nodes, ε %.3g, skip %.3g mm",
        m,
        len(points),
        nodes,
        epsilon,
        skip,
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
    second: np.ndarray  # (Nn, 6) second moments about x̄ (xx, yy, zz, xy, xz, yz), discs in
    sums: np.ndarray  # (3, Nn, K) area-weighted irradiance sum per channel
    first: np.ndarray  # (Nn,) first sample (sorted order)
    count: np.ndarray  # (Nn,) samples
    level_sizes: np.ndarray  # (depth + 1,) nodes per level (level 0: the root)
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

    # Concatenate the levels (a node's children are the next level's runs within it).
    offsets = np.cumsum([0] + [len(s) for s, _ in levels])
    first = np.concatenate([s for s, _ in levels])
    last = np.concatenate([e for _, e in levels])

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
    # Node extents, max over its samples of |x_i − x̄| + ρ_i, and second moments about x̄,
    # level by level. A sample's area kernel is, to second order in ρ / r, R_d spread
    # isotropically with variance ρ²/3 per axis (the annulus mean: R + R'' ρ²/6 + R' ρ²/(3r));
    # that spread is added to the diagonal, so a node's expansion matches its samples' kernels.
    reach = np.empty(len(first))
    second = np.zeros((len(first), 6))  # xx, yy, zz, xy, xz, yz: Σ A_i δ_a δ_b / A (mm²)
    pairs = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))
    for depth, (s, e) in enumerate(levels):
        node = np.arange(offsets[depth], offsets[depth + 1])
        counts = e - s
        owner = np.repeat(node, counts)
        members = _ranges(s, e)
        delta = pts[members] - mean[owner]
        d = np.sqrt(np.sum(delta**2, axis=1)) + rho[members]
        heads = np.concatenate([[0], np.cumsum(counts)[:-1]])
        reach[node] = np.maximum.reduceat(d, heads)
        spread = w[members] * rho[members] ** 2 / 3.0
        moments = np.stack(
            [
                w[members] * delta[:, a] * delta[:, b] + (spread if a == b else 0.0)
                for a, b in pairs
            ],
            axis=1,
        )
        with np.errstate(invalid="ignore", divide="ignore"):
            second[node] = np.add.reduceat(moments, heads, axis=0) / area[node, None]
    second[~(area > 0)] = 0.0
    return _Tree(
        mean=mean,
        area=area,
        size2=(2.0 * reach) ** 2,
        reach=reach,
        second=second,
        sums=sums,
        first=first,
        count=last - first,
        level_sizes=np.diff(offsets),
        points=pts,
        order=order,
        rho=rho,
        values=np.ascontiguousarray(np.moveaxis(vals, 1, 0)),
    )


@dataclass
class _Items:
    """The tree flattened depth first: its nodes and, after each leaf, that leaf's samples.

    A walk that goes on with ``i + 1`` descends (into a node's first child or a leaf's first
    sample, or on to the next sample); ``after[i]`` is the first item not under item ``i``
    (``i + 1`` for a sample), where a walk goes on when it uses a node whole or skips it."""

    position: np.ndarray  # (I, 3) node mean or sample position (mm)
    size2: np.ndarray  # (I,) node: squared size; sample: −1 (never used as a node)
    reach: np.ndarray  # (I,) node: half its size; sample: its disc radius ρ (mm)
    after: np.ndarray  # (I,) first item past the subtree
    second: np.ndarray  # (I, 6) node: second moments (_Tree.second); sample: 0
    values: np.ndarray  # (I, 3, K) node: area-weighted sums S; sample: irradiance E


def _flatten(tree: _Tree) -> _Items:
    """``tree``'s nodes and samples in depth-first order (:class:`_Items`).

    A depth-first preorder of runs of the Morton order is the order of (first sample, depth):
    a node comes right after its parent's earlier children's subtrees. A leaf's samples follow
    it (key (sample, ∞)); a node's subtree is every item whose first sample is below its end."""
    nodes = len(tree.first)
    n = len(tree.points)
    depth = np.repeat(np.arange(len(tree.level_sizes)), tree.level_sizes)
    first = np.concatenate([tree.first, np.arange(n)])
    rank = np.concatenate([depth, np.full(n, _MAX_DEPTH + 1)])
    end = np.concatenate([tree.first + tree.count, np.arange(n) + 1])
    order = np.lexsort((rank, first))
    first, end = first[order], end[order]
    after = np.searchsorted(first, end, side="left")
    is_node = order < nodes
    node, sample = order[is_node], order[~is_node] - nodes
    position = np.empty((len(order), 3))
    position[is_node], position[~is_node] = tree.mean[node], tree.points[sample]
    size2 = np.full(len(order), -1.0)
    size2[is_node] = tree.size2[node]
    reach = np.empty(len(order))
    reach[is_node], reach[~is_node] = tree.reach[node], tree.rho[sample]
    second = np.zeros((len(order), 6))
    second[is_node] = tree.second[node]
    values = np.empty((len(order), 3, tree.values.shape[2]))
    values[is_node] = np.moveaxis(tree.sums, 0, 1)[node]
    values[~is_node] = np.moveaxis(tree.values, 0, 1)[sample]
    return _Items(
        position=position, size2=size2, reach=reach, after=after, second=second, values=values
    )


_HEAD = 12  # doubles per item in _DeviceItems.head: x y z size² | reach after cxx cyy | czz ...


@dataclass
class _DeviceItems:
    """:class:`_Items`' geometry as a flat Dr.Jit array in rows of 4 doubles (packet gathers)."""

    head: Float64  # (I · 12,): x, y, z, size², reach, after, cxx, cyy, czz, cxy, cxz, cyz
    count: int

    @classmethod
    def upload(cls, items: _Items) -> _DeviceItems:
        head = np.concatenate(
            [
                items.position,
                items.size2[:, None],
                items.reach[:, None],
                items.after[:, None].astype(np.float64),  # exact below 2⁵³
                items.second,
            ],
            axis=1,
        )
        return cls(head=Float64(np.ascontiguousarray(head).ravel()), count=len(head))


def _value_table(items: _Items, lo: int, hi: int) -> tuple[Float64, int]:
    """Coefficients [lo, hi) of every item's values, channel-major, padded to rows of 4:
    ``(flat Float64 (I · 4q,), q)``; item i, channel c, coefficient lo + j is at
    4 q i + c (hi − lo) + j."""
    part = items.values[:, :, lo:hi].reshape(len(items.values), -1)  # (I, 3 (hi − lo))
    quads = -(-part.shape[1] // 4)
    table = np.zeros((len(part), 4 * quads))
    table[:, : part.shape[1]] = part
    return Float64(table.ravel()), quads


def _coefficient_chunks(k: int) -> list[tuple[int, int]]:
    """Coefficient ranges [lo, hi) of at most :data:`_COEFFS_PER_LAUNCH`, nearly equal."""
    launches = -(-k // _COEFFS_PER_LAUNCH)
    bounds = np.linspace(0, k, launches + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


@dr.syntax
def _traverse(
    weigh: Callable[..., list[Float32]],
    items: _DeviceItems,
    values: Float64,
    quads: int,
    target: list[Float64],
    epsilon: float,
    skip: float,
    width: int,
) -> np.ndarray:
    """The hierarchical sum at exit points ``target`` (x, y, z, each ``Float64 (m,)``, mm) of
    ``width`` coefficients per channel, ``values`` as :func:`_value_table` lays them out:
    ``(3, width, m)`` float64. One lane per exit point walks the items (:class:`_Items`) from
    the root: a node wholly beyond ``skip`` (mm) is skipped, a node with size < ε · distance is
    used whole, otherwise the walk descends; samples are summed with the area kernel, the
    weights from ``weigh`` (:func:`_kernel`)."""
    eps2 = dr.opaque(Float64, epsilon * epsilon)
    reach_skip = dr.opaque(Float64, skip)
    count = dr.opaque(UInt32, items.count)
    tx, ty, tz = target

    # ---- loop state ------------------------------------------------------------------------
    i = dr.zeros(UInt32, dr.width(tx))  # the item this lane visits (0: the root)
    acc = [Float64(0.0) for _ in range(4 * quads)]  # exit transfer, channel c coeff j at c·w + j

    while dr.hint(i < count, label="sss_hierarchy"):
        # ---- the item: a node (size² >= 0) or a sample --------------------------------------
        row = i * (_HEAD // 4)
        h0 = dr.gather(Array4f64, items.head, row)
        h1 = dr.gather(Array4f64, items.head, row + 1)
        h2 = dr.gather(Array4f64, items.head, row + 2)
        dx, dy, dz = tx - h0[0], ty - h0[1], tz - h0[2]
        d2 = dx * dx + dy * dy + dz * dz
        size2, reach, after = h0[3], h1[0], UInt32(h1[1])
        limit = reach_skip + reach
        beyond = d2 >= limit * limit  # every sample under it farther than skip
        is_sample = size2 < 0.0
        far = ~is_sample & (size2 < eps2 * d2)  # size / distance < ε: used whole
        active = ~beyond & (far | is_sample)
        # ---- second moment along the direction, trace --------------------------------------
        along = (
            h1[2] * dx * dx
            + h1[3] * dy * dy
            + h2[0] * dz * dz
            + 2.0 * (h2[1] * dx * dy + h2[2] * dx * dz + h2[3] * dy * dz)
        ) / dr.select(far, d2, 1.0)
        trace = h1[2] + h1[3] + h2[0]
        # ---- weights per channel (float32) and accumulation (float64) -----------------------
        weights = weigh(Float32(d2), Float32(reach), far, Float32(along), Float32(trace))
        weights = [Float64(w) for w in weights]
        for q in range(quads):
            value = dr.gather(Array4f64, values, i * quads + q, active)
            for lane in range(4):
                slot = 4 * q + lane
                c = min(slot // width, 2)  # padding slots (c would be 3) are zeros
                acc[slot] = dr.fma(weights[c], value[lane], acc[slot])
        i = dr.select(beyond | far, after, i + 1)

    dr.eval(acc)  # every output of the loop at once (reading one would re-run the loop)
    sums = np.stack([np.asarray(a) for a in acc[: 3 * width]])
    return sums.reshape(3, width, -1)


def _kernel(profile: Profile) -> Callable[..., list[Float32]]:
    """The Dr.Jit weights of ``profile``'s kernel, ``(d2, rho, far, along, trace) -> [w_R, w_G,
    w_B]`` (:func:`_weights`' arguments): the dipole's closed form, or the tabulated profile's
    lookups (:func:`_tabulated_weights`)."""
    if isinstance(profile, TabulatedProfile):
        tables = _TabulatedTables.upload(profile)
        return functools.partial(_tabulated_weights, tables)
    return functools.partial(_weights, _coefficients(profile))


@dataclass
class _TabulatedTables:
    """A :class:`TabulatedProfile`'s tables on the device: rows of 4 float32 (tail ∫_r^∞ K 2πs
    ds, K, K′/r, K″, in units of σt′, the tail divided by 1 − F_dr,ext as the kernel), channel
    c's grid point j in row c · size + j, on the grid u = log2(r σt′) = u0 + j / per_unit;
    ``sigma`` σt′ and ``at_zero`` the tail at r = 0, per channel."""

    rows: Float32
    size: int
    u0: float
    per_unit: float
    first: float
    sigma: tuple[float, float, float]
    at_zero: tuple[float, float, float]

    @classmethod
    def upload(cls, profile: TabulatedProfile) -> _TabulatedTables:
        u0, per_unit, nodes = profile.node_tables()  # (3, 3, G)
        c_ext = diffuse_transmittance(profile.eta)
        tail = np.stack([t.tail for t in profile.tables]) / c_ext  # (3, G)
        rows = np.concatenate([tail[:, None, :], nodes], axis=1)  # (3, 4, G)
        rows = np.moveaxis(rows, 1, 2).astype(np.float32)  # (3, G, 4)
        return cls(
            rows=Float32(np.ascontiguousarray(rows).ravel()),
            size=tail.shape[1],
            u0=u0,
            per_unit=per_unit,
            first=float(2.0**u0),
            sigma=tuple(float(s) for s in profile.sigma_t),
            at_zero=tuple(float(t.p_exit / c_ext) for t in profile.tables),
        )


def _lookup(tables: _TabulatedTables, c: int, x: Float32) -> Array4f:
    """Channel ``c``'s (tail, K, K′/r, K″) at radii ``x`` (mean free paths), linear in the
    grid's u = log2 x; below the grid the tail is linear in x from its value at 0 and the
    others are the first row's; beyond it all are 0."""
    u = dr.log2(dr.maximum(x, tables.first))
    t = (u - tables.u0) * tables.per_unit
    j = UInt32(dr.clip(dr.floor(t), 0.0, tables.size - 2))
    frac = dr.clip(t - Float32(j), 0.0, 1.0)
    row = j + c * tables.size
    a = dr.gather(Array4f, tables.rows, row)
    b = dr.gather(Array4f, tables.rows, row + 1)
    out = dr.select(t > tables.size - 1, 0.0, dr.fma(frac, b - a, a))
    zero = tables.at_zero[c]
    out[0] = dr.select(x < tables.first, zero + (out[0] - zero) * x / tables.first, out[0])
    return out


def _tabulated_weights(
    tables: _TabulatedTables,
    d2: Float32,
    rho: Float32,
    far: Bool,
    along: Float32,
    trace: Float32,
) -> list[Float32]:
    """:func:`_weights` for a :class:`TabulatedProfile`: the node expansion from the tables'
    K, K′/r, K″ and a sample's area kernel from the tail (the same formulas), in float32."""
    r = dr.sqrt(d2)
    inside = r <= rho
    inner = dr.select(far, r, dr.select(inside, 0.0, r - rho))
    outer = r + rho
    outer2 = outer * outer
    has_area = outer > 0.0
    across = trace - along
    out = []
    for c in range(3):
        sigma = tables.sigma[c]
        at_inner = _lookup(tables, c, inner * sigma)
        tail_out = _lookup(tables, c, outer * sigma)[0]
        ring = at_inner[0] - tail_out
        annulus = rho * ring / (4.0 * dr.select(inside, 1.0, r))
        disc = rho * rho * ring / dr.select(has_area, outer2, 1.0)
        sample = dr.select(has_area, dr.select(inside, disc, annulus), 0.0)
        s2, s4 = sigma * sigma, sigma**4
        node = at_inner[1] * s2 + 0.5 * s4 * (at_inner[3] * along + at_inner[2] * across)
        out.append(dr.select(far, node, sample))
    return out


def _coefficients(material: DipoleMaterial) -> tuple[tuple[float, float, float, float], ...]:
    """(σtr, α', z_r, z_v) per channel as Python floats: literals of the traced kernel."""
    return tuple(
        (
            float(material.sigma_tr[c]),
            float(material.alpha_prime[c]),
            float(material.z_r[c]),
            float(material.z_v[c]),
        )
        for c in range(3)
    )


def _weights(
    medium: tuple[tuple[float, float, float, float], ...],
    d2: Float32,
    rho: Float32,
    far: Bool,
    along: Float32,
    trace: Float32,
) -> list[Float32]:
    """The weight of an item per channel, in Dr.Jit (0 where the caller's mask is off), in
    float32: twice the SIMD lanes of float64 (1.3× faster overall), relative rounding ~1e-7 per
    weight, far below the sum's error bound (the ring's difference of tails loses a factor
    ~r/ρ of that for distant samples, whose share of the sum is small).

    A node used whole (``far``) at squared distance ``d2`` (mm²), with second moments ``along``
    its direction and ``trace`` (mm²): the second-order expansion of Σ A_i R_d(|x_o − x_i|)
    about its mean, per unit area: f + ½ (f'' along + (f'/r)(trace − along)), f = R_d (it
    multiplies the node's area-weighted sum S). With d = √(r² + z²) and each pole term
    g = z (σd + 1) e^{−σd} / d³: f'/r = z h, h = −e^{−σd} (σ²d² + 3σd + 3) / d⁵, and
    f'' = z (h + r² h'/d), h' = e^{−σd} (σ³d³ + 6σ²d² + 15σd + 15) / d⁶ — the same exponential.

    A sample of disc radius ``rho``: the area kernel (``dipole._kernel_channel``: r > ρ:
    ρ (tail(r − ρ) − tail(r + ρ)) / 4r, r ≤ ρ: ρ² (tail(0) − tail(r + ρ)) / (r + ρ)², 0 where
    r = ρ = 0). Both share the exponentials at the inner radius (r for a node)."""
    r = dr.sqrt(d2)
    inside = r <= rho
    inner = dr.select(far, r, dr.select(inside, 0.0, r - rho))
    outer = r + rho
    inner2, outer2 = inner * inner, outer * outer
    has_area = outer > 0.0
    across = trace - along
    out = []
    for sigma, alpha, z_r, z_v in medium:
        node = tail_in = tail_out = 0.0
        for z in (z_r, z_v):
            d = dr.sqrt(inner2 + z * z)
            e = dr.exp(-sigma * d)
            sd = sigma * d
            inv = 1.0 / d
            inv3 = inv * inv * inv
            g = dr.fma(sigma, d, 1.0) * inv3
            h = -(dr.fma(sd, sd + 3.0, 3.0)) * inv3 * inv * inv
            hp = dr.fma(sd, dr.fma(sd, sd + 6.0, 15.0), 15.0) * inv3 * inv3
            curvature = h + inner2 * hp * inv
            node += z * e * (g + 0.5 * (curvature * along + h * across))
            tail_in += z * e * inv
            d_out = dr.sqrt(outer2 + z * z)
            tail_out += z * dr.exp(-sigma * d_out) / d_out
        ring = 0.5 * alpha * (tail_in - tail_out)  # D(outer) − D(inner)
        annulus = rho * ring / (4.0 * dr.select(inside, 1.0, r))
        disc = rho * rho * ring / dr.select(has_area, outer2, 1.0)
        sample = dr.select(has_area, dr.select(inside, disc, annulus), 0.0)
        out.append(dr.select(far, alpha / (4.0 * np.pi) * node, sample))
    return out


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
