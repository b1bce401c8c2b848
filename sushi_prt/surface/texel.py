"""Per-texel surface samples: UV rasterisation, interpolation, dilation and texture targets.

This is the "surface samples" stage for ``TexTargets(...)`` materials: instead of one transfer
vector per vertex, one per texel of a texture laid over the mesh's UV charts.

Conventions
-----------
- A texture has resolution ``(W, H)``. Texel ``(x, y)`` has ``x`` to the right and ``y`` *down*
  from the top row: image row order, as stored in arrays ``(H, W, K)`` and written to EXR.
- Texel centre in UV (``u`` right, ``v`` up, as in :class:`sushi_prt.base.mesh.MeshData`):
  ``u = (x + 0.5) / W``, ``v = 1 - (y + 0.5) / H``. Internally triangles are rasterised in
  texel space ``(px, py) = (u * W, (1 - v) * H)``, where texel ``(x, y)`` is the square
  ``[x, x + 1] x [y, y + 1]``.
- UVs must lie in ``[0, 1]``; anything else is an :class:`~sushi_prt.base.errors.InputError` naming
  the first bad vertex. There is no wrapping: a PRT texel belongs to one chart.

Public names and shapes
-----------------------
- :class:`TexelSamples`: ``resolution (W, H)``, ``xy (T, 2) int64`` texel coordinates
  ``(x, y)``, ``face (T,) int64``, ``barycentric (T, 3) float64`` weights of the face's three
  vertices (``>= 0``, sum 1), ``inside (T,) bool``, ``coverage (H, W) bool``. Each texel appears
  at most once; samples are sorted by texel index ``y * W + x``.
- :func:`rasterize_uv` ``(uvs (V, 2), faces (F, 3), (W, H), conservative=True) -> TexelSamples``.
  A texel whose centre lies in a triangle gets that triangle (``inside=True``); a centre on an
  edge or vertex shared by several triangles goes to the lowest face index (edge functions are
  evaluated so that a shared edge gives exactly opposite values on its two sides, so no centre
  falls through a crack). With ``conservative``, each texel whose square overlaps the interior
  of a triangle but whose centre lies in none gets the overlapping triangle whose closest point
  to the centre is nearest (ties: lowest face index), with the barycentrics of that closest
  point (``inside=False``). So every texel overlapped by a triangle has a sample, and a triangle
  whose footprint no other triangle claims (a thin sliver at a chart edge, an isolated needle)
  gets at least one texel. A sub-texel triangle *between* larger ones can still get none: its
  texels are taken by its neighbours' centres, and texels are unique. Triangles with
  ``|2 * area| <= 1e-12 * (longest edge)**2`` in texel space are degenerate and skipped.
- :func:`interpolate` ``(values (V, ...), faces, samples) -> (T, ...)``, barycentric; and
  :func:`interpolate_normals` ``-> (T, 3)`` unit length. :func:`texel_centers`
  ``samples -> (T, 2)`` UV of each sample's texel centre.
- :func:`samples_to_image` ``(values (T, K), samples, fill=0.0) -> (H, W, K)`` and
  :func:`image_to_samples` ``(image (H, W, K), samples) -> (T, K)``.
- :func:`dilate` ``(image (H, W, K), valid (H, W), width) -> (image, valid)``: grows the valid
  region by ``width`` rings of the 8-neighbourhood. Each new texel *copies* (no averaging) the
  value of one valid texel of the previous rings, picked from its neighbours in the order left,
  right, up, down, then up-left, up-right, down-left, down-right; values in the gutter are
  therefore always values of the chart (bit-exact), never blends across charts. Texels already
  valid, and texels farther than ``width`` (Chebyshev distance), are left as they are.
- Texture targets: :func:`targets_needed` ``(C, n2) = ceil(C * n2 / 4)``;
  :func:`check_target_count`; :func:`pack_channels` ``(transfer (T, C, n2), samples) -> list of
  (H, W, 4) float32``; :func:`write_targets`; :func:`read_targets` ``-> (T, C, n2) float32``.
- :func:`unwrap` ``(vertices (V, 3), faces (F, 3)) -> (vmap (V2,), faces2 (F, 3), uvs (V2, 2))``
  with xatlas.

Target packing
--------------
``transfer[t, c, i]`` (coefficient ``i = l*l + l + m`` of colour channel ``c``) is flattened
channel-major to ``k = c * n2 + i``: all coefficients of R, then of G, then of B (``C = 3``
with ``Spectral(1)``, else ``C = 1``). Flat coefficient ``k`` goes to target ``k // 4``,
channel ``"RGBA"[k % 4]``; the last target is zero-padded. E.g. ``SHOrder(4) Spectral(1)``:
48 coefficients in 12 targets, target 3 holds R's coefficients 12..15 and target 4 holds G's
0..3. Targets are float32 RGBA EXR files ``<folder>/<name>.exr``, one per ``TexTargets`` name,
in the order listed; texels without a sample are 0 (or a dilated copy of a neighbour). The
caller writes any metadata (SH order, channels, resolution) next to them.

Per-texel results after :func:`unwrap` refer to the *unwrapped* layout (``faces2``, ``uvs``):
vertices are split at chart seams and ``vmap`` gives each new vertex's original vertex, so
per-vertex attributes are carried over as ``attribute[vmap]``.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..base.errors import InputError
from ..base.imageio import read_exr, write_exr

__all__ = [
    "TexelSamples",
    "check_target_count",
    "dilate",
    "image_to_samples",
    "interpolate",
    "interpolate_normals",
    "pack_channels",
    "rasterize_uv",
    "read_targets",
    "samples_to_image",
    "targets_needed",
    "texel_centers",
    "unwrap",
    "write_targets",
]

log = logging.getLogger(__name__)

# A triangle is degenerate when |2 * area| <= _DEGENERATE * (longest edge)^2 in texel space.
_DEGENERATE = 1e-12
# Candidate (triangle, texel) pairs examined per chunk; bounds the rasteriser's memory.
_CHUNK_CANDIDATES = 1 << 21
# Dilation neighbour order: the four edge neighbours (nearest) first, then the diagonals.
_DILATION_OFFSETS = ((0, -1), (0, 1), (-1, 0), (1, 0), (-1, -1), (-1, 1), (1, -1), (1, 1))
_TARGET_CHANNELS = ("R", "G", "B", "A")


@dataclass(frozen=True, eq=False)
class TexelSamples:
    """One sample per covered texel of a ``(W, H)`` texture; arrays are read-only."""

    resolution: tuple[int, int]  # (W, H)
    xy: np.ndarray  # (T, 2) int64, texel (x right, y down from the top row)
    face: np.ndarray  # (T,) int64, triangle of the sample
    barycentric: np.ndarray  # (T, 3) float64, weights of the face's vertices, >= 0, sum 1
    inside: np.ndarray  # (T,) bool, texel centre inside the face (False: conservative texel)
    coverage: np.ndarray  # (H, W) bool, texels that have a sample

    def __post_init__(self):
        for name in ("xy", "face", "barycentric", "inside", "coverage"):
            getattr(self, name).setflags(write=False)

    def __len__(self) -> int:
        return len(self.face)


# --------------------------------------------------------------------------------------------
# Rasterisation
# --------------------------------------------------------------------------------------------


def rasterize_uv(
    uvs: ArrayLike,
    faces: ArrayLike,
    resolution: tuple[int, int],
    conservative: bool = True,
) -> TexelSamples:
    """Assign texels of a ``(W, H)`` texture to the triangles of a UV layout.

    ``uvs (V, 2)`` in ``[0, 1]`` (u right, v up), ``faces (F, 3)``. See the module docstring for
    the inside and conservative rules. Raises :class:`InputError` (``field="uvs"``,
    ``"faces"`` or ``"resolution"``) on bad input.
    """
    width, height = _check_resolution(resolution)
    uv, tri = _check_layout(uvs, faces)

    # Texel space: px = u W, py = (1 - v) H, texel (x, y) = [x, x+1] x [y, y+1].
    pts = np.column_stack([uv[:, 0] * width, (1.0 - uv[:, 1]) * height])
    corners = pts[tri]  # (F, 3, 2)
    edge_a, edge_b, edge_c, keep = _edge_functions(corners)
    kept = np.flatnonzero(keep)
    if len(kept) < len(tri):
        log.debug("rasterize_uv: skipping %d degenerate UV triangle(s)", len(tri) - len(kept))

    # Square bounding box per triangle: squares with positive overlap of the triangle's box.
    lo = np.floor(corners[kept].min(axis=1)).astype(np.int64)
    hi = np.ceil(corners[kept].max(axis=1)).astype(np.int64) - 1
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [width - 1, height - 1])
    span = np.maximum(hi - lo + 1, 0)  # (F', 2): squares in x and y
    counts = span[:, 0] * span[:, 1]

    inside_parts: list[tuple[np.ndarray, ...]] = []
    border_parts: list[tuple[np.ndarray, ...]] = []
    for start, stop in _chunks(counts, _CHUNK_CANDIDATES):
        ids = np.arange(start, stop)
        n = counts[ids]
        cand = np.repeat(ids, n)  # index into `kept`
        first = np.cumsum(n) - n
        local = np.arange(len(cand), dtype=np.int64) - np.repeat(first, n)
        nx = span[cand, 0]
        x = lo[cand, 0] + local % nx
        y = lo[cand, 1] + local // nx
        f = kept[cand]
        px = x + 0.5
        py = y + 0.5
        # e_k at the centre, in the order A px + B py + C (exactly antisymmetric on shared edges)
        e = edge_a[f] * px[:, None] + edge_b[f] * py[:, None] + edge_c[f]  # (N, 3)
        inside = (e >= 0.0).all(axis=1)
        texel = y * width + x
        if inside.any():
            ei = e[inside]
            inside_parts.append((texel[inside], f[inside], ei / ei.sum(axis=1, keepdims=True)))
        if conservative:
            # Square [x, x+1] x [y, y+1] meets the open half-plane e_k > 0 iff
            # e_k(centre) + (|A_k| + |B_k|) / 2 > 0; with the box test (by construction) this is
            # the separating-axis test for a square and a triangle.
            reach = 0.5 * (np.abs(edge_a[f]) + np.abs(edge_b[f]))
            border = ~inside & (e + reach > 0.0).all(axis=1)
            if border.any():
                border_parts.append((texel[border], f[border]))

    coverage = np.zeros(width * height, dtype=bool)
    tex_in, face_in, bary_in = _first_per_texel(inside_parts, width * height)
    coverage[tex_in] = True
    tex_all, face_all, bary_all = [tex_in], [face_in], [bary_in]
    inside_all = [np.ones(len(tex_in), dtype=bool)]

    if border_parts:
        tex_b = np.concatenate([p[0] for p in border_parts])
        face_b = np.concatenate([p[1] for p in border_parts])
        todo = ~coverage[tex_b]
        tex_b, face_b = tex_b[todo], face_b[todo]
        centre = np.column_stack([tex_b % width + 0.5, tex_b // width + 0.5])
        dist2, bary_b = _closest_point(corners[face_b], centre)
        order = np.lexsort((face_b, dist2, tex_b))
        tex_b, face_b, bary_b = tex_b[order], face_b[order], bary_b[order]
        first = np.flatnonzero(np.r_[True, tex_b[1:] != tex_b[:-1]]) if len(tex_b) else []
        tex_all.append(tex_b[first])
        face_all.append(face_b[first])
        bary_all.append(bary_b[first])
        inside_all.append(np.zeros(len(first), dtype=bool))
        coverage[tex_b[first]] = True

    texel = np.concatenate(tex_all)
    order = np.argsort(texel, kind="stable")
    texel = texel[order]
    samples = TexelSamples(
        resolution=(width, height),
        xy=np.column_stack([texel % width, texel // width]).astype(np.int64),
        face=np.concatenate(face_all)[order].astype(np.int64),
        barycentric=np.concatenate(bary_all)[order].astype(np.float64),
        inside=np.concatenate(inside_all)[order],
        coverage=coverage.reshape(height, width),
    )
    log.debug(
        "rasterize_uv: %d texel(s) at %dx%d, %d conservative",
        len(samples),
        width,
        height,
        int((~samples.inside).sum()),
    )
    return samples


def texel_centers(samples: TexelSamples) -> NDArray[np.float64]:
    """UV ``(T, 2)`` of each sample's texel centre: ``((x + 0.5) / W, 1 - (y + 0.5) / H)``."""
    width, height = samples.resolution
    x, y = samples.xy[:, 0], samples.xy[:, 1]
    return np.column_stack([(x + 0.5) / width, 1.0 - (y + 0.5) / height])


# --------------------------------------------------------------------------------------------
# Interpolation and images
# --------------------------------------------------------------------------------------------


def interpolate(values: ArrayLike, faces: ArrayLike, samples: TexelSamples) -> np.ndarray:
    """Barycentric interpolation of per-vertex ``values (V, ...)`` at the samples: ``(T, ...)``.

    Positions, albedo, any attribute linear over a triangle. ``faces`` must be the layout the
    samples were rasterised from. Normals: use :func:`interpolate_normals`.
    """
    vals = np.asarray(values)
    tri = np.asarray(faces, dtype=np.int64)
    corner = vals[tri[samples.face]]  # (T, 3, ...)
    return np.einsum("tk,tk...->t...", samples.barycentric, corner)


def interpolate_normals(
    normals: ArrayLike, faces: ArrayLike, samples: TexelSamples, vanishing: str = "raise"
) -> NDArray[np.float64]:
    """Interpolated per-vertex ``normals (V, 3)``, renormalised to unit length: ``(T, 3)``.

    Raises :class:`InputError` (``field="normals"``) where the interpolated normal vanishes
    (opposite vertex normals), naming the first such texel; with ``vanishing="zero"`` such
    texels (length below 1e-12) get the zero vector instead, for callers that treat a zero
    normal as "no transfer".
    """
    n = interpolate(np.asarray(normals, dtype=np.float64), faces, samples)
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    if vanishing == "zero":
        return np.divide(n, length, out=np.zeros_like(n), where=length > 1e-12)
    bad = ~(length[:, 0] > 0.0) | ~np.isfinite(length[:, 0])
    if bad.any():
        t = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"interpolated normal of texel {tuple(int(c) for c in samples.xy[t])} "
            f"(face {int(samples.face[t])}) has zero length; {int(bad.sum())} texel(s) affected",
            field="normals",
        )
    return n / length


def samples_to_image(values: ArrayLike, samples: TexelSamples, fill: float = 0.0) -> np.ndarray:
    """Scatter ``values (T, K)`` (or ``(T,)``, as K = 1) into an ``(H, W, K)`` image.

    Texels without a sample get ``fill``. The dtype is that of ``values``.
    """
    vals = np.asarray(values)
    if vals.ndim == 1:
        vals = vals[:, None]
    if vals.ndim != 2 or len(vals) != len(samples):
        raise InputError(
            f"values must have shape (T={len(samples)}, K), got {vals.shape}", field="values"
        )
    width, height = samples.resolution
    image = np.full((height, width, vals.shape[1]), fill, dtype=vals.dtype)
    image[samples.xy[:, 1], samples.xy[:, 0]] = vals
    return image


def image_to_samples(image: ArrayLike, samples: TexelSamples) -> np.ndarray:
    """Gather the samples' texels from ``image (H, W, K)`` (or ``(H, W)``): ``(T, K)``."""
    img = np.asarray(image)
    if img.ndim == 2:
        img = img[..., None]
    width, height = samples.resolution
    if img.ndim != 3 or img.shape[:2] != (height, width):
        raise InputError(
            f"image must have shape (H={height}, W={width}, K), got {img.shape}", field="image"
        )
    return img[samples.xy[:, 1], samples.xy[:, 0]]


def dilate(image: ArrayLike, valid: ArrayLike, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Grow ``image (H, W[, K])``'s ``valid (H, W)`` region by ``width`` texel rings.

    Ring r fills the invalid texels with a valid 8-neighbour from rings < r; each copies one
    neighbour's value (edge neighbours before diagonals, see the module docstring), so gutter
    values are chart values. Returns a new image and the new valid mask; ``width = 0`` returns
    copies of the inputs.
    """
    img = np.array(image)
    mask = np.asarray(valid, dtype=bool)
    if isinstance(width, bool) or int(width) != width or width < 0:
        raise InputError(f"dilation width must be an integer >= 0, got {width!r}", field="Dilation")
    if mask.shape != img.shape[:2]:
        raise InputError(
            f"valid mask shape {mask.shape} does not match the image {img.shape[:2]}",
            field="valid",
        )
    height, w = mask.shape
    # source[y, x]: flat index of the original valid texel whose value (y, x) takes, -1 if none.
    source = np.where(mask.ravel(), np.arange(height * w), -1).reshape(height, w)
    for _ in range(int(width)):
        padded = np.pad(source, 1, constant_values=-1)
        todo = source < 0
        grown = source.copy()
        for dy, dx in _DILATION_OFFSETS:
            neighbour = padded[1 + dy : 1 + dy + height, 1 + dx : 1 + dx + w]
            take = todo & (neighbour >= 0)
            grown[take] = neighbour[take]
            todo &= ~take
        if np.array_equal(grown, source):
            break
        source = grown
    new_valid = source >= 0
    fill = new_valid & ~mask
    flat = img.reshape(height * w, *img.shape[2:])
    flat[fill.ravel()] = flat[source[fill]]
    return flat.reshape(img.shape), new_valid


# --------------------------------------------------------------------------------------------
# Texture targets
# --------------------------------------------------------------------------------------------


def targets_needed(channels: int, n2: int) -> int:
    """Four-channel targets for ``channels`` x ``n2`` coefficients: ``ceil(channels * n2 / 4)``."""
    if int(channels) != channels or channels < 1 or int(n2) != n2 or n2 < 1:
        raise InputError(f"channels and n2 must be integers >= 1, got {channels!r}, {n2!r}")
    return -(-int(channels) * int(n2) // 4)


def check_target_count(names: Sequence[str], channels: int, n2: int) -> None:
    """Raise :class:`InputError` (``field="TexTargets"``) unless ``names`` has one entry per target.

    Call it before baking, so a wrong header fails in seconds rather than after the bake.
    """
    needed = targets_needed(channels, n2)
    if len(names) != needed:
        order = int(round(np.sqrt(n2)))
        layout = f"SHOrder({order})" if order * order == n2 else f"{n2} coefficients"
        spectral = {1: " Spectral(0)", 3: " Spectral(1)"}.get(
            int(channels), f" {channels} channels"
        )
        raise InputError(
            f"{layout}{spectral} needs {needed} four-channel targets "
            f"({channels} × {n2} coefficients), TexTargets lists {len(names)}",
            field="TexTargets",
            expected=f"{needed} names",
        )


def pack_channels(transfer: ArrayLike, samples: TexelSamples) -> list[NDArray[np.float32]]:
    """Pack ``transfer (T, C, n2)`` into ``ceil(C * n2 / 4)`` images ``(H, W, 4) float32``.

    Flat coefficient ``k = c * n2 + i`` goes to image ``k // 4``, channel ``k % 4``; the last
    image is zero-padded and texels without a sample are 0.
    """
    data = np.asarray(transfer)
    if data.ndim != 3 or len(data) != len(samples):
        raise InputError(
            f"transfer must have shape (T={len(samples)}, C, n2), got {data.shape}",
            field="transfer",
        )
    n_samples, channels, n2 = data.shape
    count = targets_needed(channels, n2)
    flat = np.zeros((n_samples, 4 * count), dtype=np.float32)
    flat[:, : channels * n2] = data.reshape(n_samples, channels * n2)
    return [samples_to_image(flat[:, 4 * j : 4 * j + 4], samples) for j in range(count)]


def write_targets(
    folder: str | os.PathLike,
    names: Sequence[str],
    images: Sequence[ArrayLike],
    dilation: int = 0,
    *,
    coverage: ArrayLike | None = None,
) -> list[Path]:
    """Write each image as ``<folder>/<name>.exr`` (R, G, B, A float32), dilated first.

    ``coverage (H, W) bool`` (``samples.coverage``) is the valid region that ``dilation`` texels
    of gutter are grown from; it is required when ``dilation > 0``. Returns the paths written.
    Raises :class:`InputError` (``field="TexTargets"``) when the counts differ or a name is
    empty or repeated.
    """
    names = [str(n) for n in names]
    if len(names) != len(images):
        raise InputError(
            f"the packed transfer needs {len(images)} four-channel targets "
            f"(ceil(C × n2 / 4)), TexTargets lists {len(names)}",
            field="TexTargets",
            expected=f"{len(images)} names",
        )
    if any(not n or "/" in n or "\\" in n for n in names) or len(set(names)) != len(names):
        raise InputError(
            f"target names must be distinct, non-empty file names, got {names}",
            field="TexTargets",
        )
    if dilation and coverage is None:
        raise InputError("dilation needs the coverage mask (samples.coverage)", field="Dilation")
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, image in zip(names, images, strict=True):
        pixels = np.asarray(image, dtype=np.float32)
        if pixels.ndim != 3 or pixels.shape[2] != 4:
            raise InputError(
                f"target {name!r} must be (H, W, 4), got {pixels.shape}", field="TexTargets"
            )
        if dilation:
            pixels, _ = dilate(pixels, coverage, dilation)
        path = out / f"{name}.exr"
        write_exr(path, pixels, _TARGET_CHANNELS)
        paths.append(path)
    return paths


def read_targets(
    folder: str | os.PathLike,
    names: Sequence[str],
    channels: int,
    n2: int,
    samples: TexelSamples,
) -> NDArray[np.float32]:
    """Read targets written by :func:`write_targets` back into ``transfer (T, C, n2) float32``."""
    check_target_count(names, channels, n2)
    parts = []
    width, height = samples.resolution
    for name in names:
        path = Path(folder) / f"{name}.exr"
        image = read_exr(path, channels=_TARGET_CHANNELS)
        if image.shape[:2] != (height, width):
            raise InputError(
                f"target is {image.shape[1]}x{image.shape[0]}, the samples are {width}x{height}",
                file=str(path),
            )
        parts.append(image_to_samples(image, samples))
    flat = np.concatenate(parts, axis=1)[:, : channels * n2]
    return np.ascontiguousarray(flat.reshape(len(samples), channels, n2), dtype=np.float32)


# --------------------------------------------------------------------------------------------
# UV unwrapping
# --------------------------------------------------------------------------------------------


def unwrap(
    vertices: ArrayLike, faces: ArrayLike
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """Generate a UV atlas with xatlas: ``(vmap (V2,), faces2 (F, 3), uvs (V2, 2))``.

    Vertices are split at chart seams; ``vmap[j]`` is the original vertex of new vertex ``j``
    and ``faces2[f]`` is face ``f`` re-indexed into the new vertices (same face order), so
    ``vmap[faces2] == faces``. UVs are in ``[0, 1]`` (u right, v up). Per-texel results refer to
    this unwrapped layout. xatlas works in float32 and packs charts with its default options.
    """
    import xatlas

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise InputError(f"need vertices (V, 3) and faces (F, 3), got {v.shape} and {f.shape}")
    vmap, faces2, uvs = xatlas.parametrize(v.astype(np.float32), f.astype(np.uint32))
    uvs = np.clip(uvs.astype(np.float64), 0.0, 1.0)  # float32 rounding at the atlas border
    return vmap.astype(np.int64), faces2.astype(np.int64).reshape(-1, 3), uvs


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


def _check_resolution(resolution) -> tuple[int, int]:
    try:
        width, height = (int(r) for r in resolution)
        ok = all(int(r) == r for r in resolution)
    except (TypeError, ValueError):
        ok = False
    if not ok or width < 1 or height < 1:
        raise InputError(
            f"resolution must be two integers (W, H) >= 1, got {resolution!r}", field="resolution"
        )
    return width, height


def _check_layout(uvs, faces) -> tuple[np.ndarray, np.ndarray]:
    uv = np.asarray(uvs, dtype=np.float64)
    tri = np.asarray(faces)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise InputError(f"uvs must have shape (V, 2), got {uv.shape}", field="uvs")
    if tri.ndim != 2 or tri.shape[1] != 3 or not np.issubdtype(tri.dtype, np.integer):
        raise InputError(
            f"faces must be integer (F, 3), got {tri.shape} {tri.dtype}", field="faces"
        )
    tri = tri.astype(np.int64)
    if len(tri) and (tri.min() < 0 or tri.max() >= len(uv)):
        raise InputError(
            f"face indices must lie in [0, {len(uv)}), got [{tri.min()}, {tri.max()}]",
            field="faces",
        )
    bad = ~((uv >= 0.0) & (uv <= 1.0)).all(axis=1)  # NaN fails both comparisons
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"vertex {i} has UV ({uv[i, 0]!r}, {uv[i, 1]!r}) outside [0, 1] "
            f"({int(bad.sum())} vertex/vertices in all); texel charts are not wrapped",
            field="uvs",
        )
    return uv, tri


def _edge_functions(corners: np.ndarray):
    """Edge functions ``e_k(p) = A_k px + B_k py + C_k`` of the edge opposite vertex k.

    ``corners (F, 3, 2)``. Signs are flipped so that the interior is ``e_k > 0`` for either
    winding; ``e_k / sum(e)`` is barycentric weight k. Written so that the two faces sharing an
    edge get exactly negated coefficients (and values). Returns ``A, B, C (F, 3)`` and the
    non-degenerate mask ``(F,)``.
    """
    a = corners[:, [1, 2, 0]]  # edge k runs from vertex k+1 to vertex k+2
    b = corners[:, [2, 0, 1]]
    edge_a = a[..., 1] - b[..., 1]
    edge_b = b[..., 0] - a[..., 0]
    edge_c = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    d1 = corners[:, 1] - corners[:, 0]
    d2 = corners[:, 2] - corners[:, 0]
    area2 = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    longest2 = ((b - a) ** 2).sum(axis=-1).max(axis=1)
    keep = np.abs(area2) > _DEGENERATE * longest2
    sign = np.where(area2 < 0.0, -1.0, 1.0)[:, None]
    return edge_a * sign, edge_b * sign, edge_c * sign, keep


def _chunks(counts: np.ndarray, budget: int):
    """Contiguous ranges ``[start, stop)`` of ``counts`` summing to about ``budget`` each."""
    if len(counts) == 0:
        return []
    total = np.cumsum(counts)
    cuts = np.searchsorted(total, np.arange(budget, total[-1], budget), side="right")
    bounds = np.unique(np.concatenate([[0], cuts, [len(counts)]]))
    return [(int(s), int(e)) for s, e in zip(bounds[:-1], bounds[1:], strict=True) if e > s]


def _first_per_texel(parts, n_texels):
    """Concatenate (texel, face, bary) parts; keep the lowest face index per texel."""
    if not parts:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3))
    texel = np.concatenate([p[0] for p in parts])
    face = np.concatenate([p[1] for p in parts])
    bary = np.concatenate([p[2] for p in parts])
    order = np.lexsort((face, texel))
    texel, face, bary = texel[order], face[order], bary[order]
    first = np.flatnonzero(np.r_[True, texel[1:] != texel[:-1]])
    return texel[first], face[first], bary[first]


def _closest_point(tri: np.ndarray, p: np.ndarray):
    """Squared distance and barycentrics of the point of ``tri (N, 3, 2)`` nearest ``p (N, 2)``.

    Only for points outside their triangle, where the nearest point lies on an edge.
    """
    n = len(p)
    best_d2 = np.full(n, np.inf)
    best = np.zeros((n, 3))
    rows = np.arange(n)
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3
        a, d = tri[:, i], tri[:, j] - tri[:, i]
        t = np.clip(((p - a) * d).sum(axis=1) / (d * d).sum(axis=1), 0.0, 1.0)
        d2 = ((a + t[:, None] * d - p) ** 2).sum(axis=1)
        better = d2 < best_d2
        best_d2 = np.where(better, d2, best_d2)
        bary = np.zeros((n, 3))
        bary[rows, i] = 1.0 - t
        bary[rows, j] = t
        best[better] = bary[better]
    return best_d2, best
