"""Textures for the bake: albedo maps (``DiffuseCoef("tBase")``) and world-space normal maps
(``WSNormals("tBump")``), loaded, found by shader name and sampled at UVs or PRT texels.

Conventions (shared with the texel module): a texture of resolution ``(W, H)`` is stored as an
``(H, W, C)`` array, texel ``(x, y)`` with ``y`` counted DOWN from the top row (image row order).
A UV ``(u, v)`` (u right, v up) maps to continuous pixel coordinates

    ``px = u * W - 0.5``,  ``py = (1 - v) * H - 0.5``

so texel centres sit at integer ``(px, py)``.

Public names and shapes:

- :class:`Texture`: ``image (H, W, C) float32`` (linear for colour maps, raw stored values for
  normal and data maps), ``name``, ``file``, ``kind``; ``digest``, a SHA-256 of the loaded
  content (what a bake consumes, so a reuse key made of it cannot go stale).
- :func:`load_texture` ``(path, kind="color"|"normal"|"data") -> Texture``. EXR is read as
  linear floats. PNG colour maps are sRGB-decoded (:func:`~sushi_prt.base.imageio.read_png_linear`);
  PNG normal and data maps are NOT: their stored 8/16-bit codes are read with ``mi.Bitmap`` and
  divided by 255 / 65535, because a normal map's bytes encode vectors, not light.
- :func:`resolve_texture` ``(name, base_dir, textures) -> Path``: a shader texture name (e.g.
  ``"tBase"``) to a file, through the scene's per-object ``textures = { tBase = "..." }`` table,
  else ``<base_dir>/<name>.exr``, else ``<base_dir>/<name>.png``.
- :func:`sample_bilinear`, :func:`sample_nearest` ``(texture, uvs (N, 2), wrap) -> (N, C)``
  float64; ``wrap`` is ``"clamp"`` (to the edge texels) or ``"repeat"``.
- :func:`albedo_from_texture` ``(texture, uvs (N, 2)) -> (N, 3)`` linear RGB albedo >= 0;
  :func:`check_albedo_map` raises, before any sampling, what it would raise.
- :func:`decode_normals` ``(values (N, 3), encoding) -> (normals (N, 3), valid (N,))``:
  ``"unsigned"`` ([0, 1] codes, ``n = 2 x - 1``; the usual PNG encoding) or ``"signed"``
  (already in [-1, 1]; EXR). Zero-length normals come back as the zero vector with
  ``valid = False``; the caller falls back to the geometric normal there.
- :func:`downsample_normals` ``(normal_map (Hn, Wn, 3), coverage_hi (Hn, Wn), (W, H)) ->
  (normals (H, W, 3), valid (H, W))``: a normal map an integer multiple of the PRT map's size
  is reduced by averaging only the covered (in-chart) texels of each block, never the gutter.
- :func:`normals_at_texels` ``(texture, coverage_hi, (W, H), xy (T, 2), encoding) ->
  ((T, 3), (T,))`` for texel bakes, :func:`normals_at_uvs` ``(texture, uvs (N, 2), encoding)
  -> ((N, 3), (N,))`` for vertex bakes (bilinear, then renormalised); :func:`check_normal_map`
  ``(texture, target_resolution=None)`` raises, before any sampling, what they would raise.

On normal maps larger than the PRT map the talk warns: "If they're bigger than PRT maps...
you'll down-sample them right? But what happens to gutter regions of normal map? Badness. Start
with 1:1 mapping of normal map texels to PRT texels." Hence: equal size is the identity (1:1),
integer multiples are reduced over covered texels only, and any other ratio is refused.

Every failure raises :class:`~sushi_prt.base.errors.InputError`, with ``file`` set to the texture's
file where there is one.
"""

from __future__ import annotations

import difflib
import hashlib
import os
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..base.errors import InputError
from ..base.imageio import read_exr, read_png_linear

__all__ = [
    "Texture",
    "albedo_from_texture",
    "check_albedo_map",
    "check_normal_map",
    "decode_normals",
    "default_normal_encoding",
    "downsample_normals",
    "load_texture",
    "normals_at_texels",
    "normals_at_uvs",
    "resolve_texture",
    "sample_bilinear",
    "sample_nearest",
]

PathLike = str | os.PathLike
TextureKind = Literal["color", "normal", "data"]
Wrap = Literal["clamp", "repeat"]
NormalEncoding = Literal["unsigned", "signed"]

_KINDS = ("color", "normal", "data")
_WRAPS = ("clamp", "repeat")
_ENCODINGS = ("unsigned", "signed")
_SUFFIXES = (".exr", ".png")  # resolve_texture's search order

# A decoded or averaged normal shorter than this is "no normal" (valid = False). An 8-bit code
# of 128 gives 1/255 per component after 2x - 1, far above it.
_MIN_NORMAL_LENGTH = 1e-6
# Pixel coordinates within this many texels of an integer are snapped to it, so that a UV
# computed as (x + 0.5) / W returns the stored texel exactly despite float rounding.
_SNAP_TEXELS = 1e-9


@dataclass(frozen=True, eq=False)
class Texture:
    """One texture image and where it came from.

    ``image`` is ``(H, W, C) float32``: linear light for ``kind="color"``, the raw stored values
    (PNG codes scaled to [0, 1], EXR floats) for ``"normal"`` and ``"data"``. ``name`` is the
    shader's texture name (or the file stem), ``file`` the path it was read from (``None`` for
    a texture built in memory). Compared by identity (``eq=False``): it holds an array.
    """

    image: NDArray[np.float32]
    name: str
    file: str | None = None
    kind: TextureKind = "color"

    @property
    def resolution(self) -> tuple[int, int]:
        """``(W, H)``."""
        return int(self.image.shape[1]), int(self.image.shape[0])

    @cached_property
    def digest(self) -> str:
        """SHA-256 of ``kind``, shape and the loaded pixels (computed once). Hashing what was
        read, not the file, means the digest always describes the pixels a bake used."""
        h = hashlib.sha256(f"{self.kind} {self.image.shape} {self.image.dtype}".encode())
        h.update(np.ascontiguousarray(self.image).tobytes())
        return h.hexdigest()


# --------------------------------------------------------------------------------------------
# Loading and finding textures
# --------------------------------------------------------------------------------------------


def load_texture(
    path: PathLike, *, kind: TextureKind = "color", name: str | None = None
) -> Texture:
    """Read an EXR or PNG texture.

    ``kind="color"``: EXR as stored (linear), PNG sRGB-decoded to linear. ``kind="normal"`` or
    ``"data"``: EXR as stored, PNG codes divided by 255 (or 65535 for 16-bit) with no sRGB
    curve. ``name`` defaults to the file stem. Raises :class:`InputError` (``file=path``) for an
    unknown kind or suffix, an unreadable file, or non-finite EXR pixels.
    """
    file = os.fspath(path)
    if kind not in _KINDS:
        raise InputError(f"unknown texture kind {kind!r}", file=file, expected=" or ".join(_KINDS))
    suffix = Path(file).suffix.lower()
    if suffix == ".exr":
        image = read_exr(file)
    elif suffix == ".png":
        image = read_png_linear(file) if kind == "color" else _read_png_codes(file)
    else:
        raise InputError(
            f"unsupported texture format {suffix or '(no suffix)'!r}",
            file=file,
            expected=".exr or .png",
        )
    image = np.ascontiguousarray(image, dtype=np.float32)
    return Texture(image=image, name=name or Path(file).stem, file=file, kind=kind)


def resolve_texture(
    name: str,
    base_dir: PathLike,
    textures: Mapping[str, str] | None = None,
    *,
    source: str | None = None,
) -> Path:
    """The file for shader texture ``name``.

    If the object's ``textures`` table maps ``name``, that file (relative paths taken from
    ``base_dir``) must exist. Otherwise ``<base_dir>/<name>.exr`` then ``<base_dir>/<name>.png``
    are tried. Raises :class:`InputError` (``field=name``, ``file=source``: the scene or header
    that asked) listing every path tried.
    """
    base = Path(base_dir)
    if textures and name in textures:
        mapped = Path(textures[name])
        candidate = mapped if mapped.is_absolute() else base / mapped
        if candidate.is_file():
            return candidate
        raise InputError(
            f"texture file {str(candidate)!r} (mapped in the scene's textures table) not found",
            file=source,
            field=name,
        )
    tried = [base / f"{name}{suffix}" for suffix in _SUFFIXES]
    for candidate in tried:
        if candidate.is_file():
            return candidate
    close = difflib.get_close_matches(name, list(textures or ()), n=1)
    raise InputError(
        f"no file for texture {name!r}: tried {', '.join(repr(str(p)) for p in tried)}; "
        f'map it in the object\'s textures table, e.g. textures = {{ {name} = "path.png" }}',
        file=source,
        field=name,
        suggestion=close[0] if close else None,
    )


# --------------------------------------------------------------------------------------------
# Sampling
# --------------------------------------------------------------------------------------------


def sample_bilinear(texture: Texture, uvs: ArrayLike, wrap: Wrap = "clamp") -> NDArray[np.float64]:
    """Bilinearly filtered ``(N, C) float64`` values at ``uvs (N, 2)``.

    Texel centres return the stored values exactly; halfway between two centres gives their
    mean. ``wrap="clamp"`` repeats the edge texels beyond the border, ``"repeat"`` tiles.
    """
    image = texture.image
    px, py = _pixel_coords(texture, uvs)
    x0, y0 = np.floor(px), np.floor(py)
    fx, fy = (px - x0)[:, None], (py - y0)[:, None]
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    height, width = image.shape[:2]
    xa, xb = _wrap_index(x0, width, wrap), _wrap_index(x0 + 1, width, wrap)
    ya, yb = _wrap_index(y0, height, wrap), _wrap_index(y0 + 1, height, wrap)
    top = image[ya, xa] * (1.0 - fx) + image[ya, xb] * fx
    bottom = image[yb, xa] * (1.0 - fx) + image[yb, xb] * fx
    return top * (1.0 - fy) + bottom * fy


def sample_nearest(texture: Texture, uvs: ArrayLike, wrap: Wrap = "clamp") -> NDArray[np.float64]:
    """Nearest-texel ``(N, C) float64`` values at ``uvs (N, 2)`` (ties go to the higher index)."""
    px, py = _pixel_coords(texture, uvs)
    height, width = texture.image.shape[:2]
    x = _wrap_index(np.floor(px + 0.5).astype(np.int64), width, wrap)
    y = _wrap_index(np.floor(py + 0.5).astype(np.int64), height, wrap)
    return texture.image[y, x].astype(np.float64)


# --------------------------------------------------------------------------------------------
# Albedo
# --------------------------------------------------------------------------------------------


def albedo_from_texture(texture: Texture, uvs: ArrayLike, wrap: Wrap = "clamp") -> NDArray:
    """Linear RGB albedo ``(N, 3) float64`` at ``uvs (N, 2)``, bilinearly filtered.

    One channel (or grey + alpha) is grey; alpha is dropped; negative values are clamped to 0.
    Raises :class:`InputError` (``file=texture.file``) as :func:`check_albedo_map` does.
    """
    check_albedo_map(texture)
    values = sample_bilinear(texture, uvs, wrap)
    if values.shape[1] in (1, 2):
        rgb = np.repeat(values[:, :1], 3, axis=1)
    else:
        rgb = values[:, :3]
    return np.maximum(rgb, 0.0)


def check_albedo_map(texture: Texture) -> None:
    """Raise :class:`InputError` (``file=texture.file``) unless ``texture`` can be an albedo
    map: finite, with 1 (grey), 2 (grey + alpha), 3 (RGB) or 4 (RGBA) channels."""
    _check_finite(texture)
    n_channels = texture.image.shape[2] if texture.image.ndim == 3 else 0
    if n_channels not in (1, 2, 3, 4):
        raise InputError(
            f"albedo texture {texture.name!r} has {n_channels} channels",
            file=texture.file,
            expected="1 (grey), 2 (grey + alpha), 3 (RGB) or 4 (RGBA)",
        )


# --------------------------------------------------------------------------------------------
# World-space normal maps
# --------------------------------------------------------------------------------------------


def default_normal_encoding(texture: Texture) -> NormalEncoding:
    """``"unsigned"`` for a PNG normal map (codes in [0, 1]), ``"signed"`` otherwise (EXR)."""
    is_png = texture.file is not None and Path(texture.file).suffix.lower() == ".png"
    return "unsigned" if is_png else "signed"


def decode_normals(
    values: ArrayLike, encoding: NormalEncoding = "unsigned"
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Unit normals ``(N, 3) float64`` and ``valid (N,) bool`` from stored ``values (N, 3)``.

    ``"unsigned"``: ``n = 2 x - 1`` (8/16-bit PNG convention); ``"signed"``: ``n = x``. Vectors
    shorter than ``_MIN_NORMAL_LENGTH`` become zero with ``valid = False``. Raises
    :class:`InputError` on a bad shape, unknown encoding or non-finite values.
    """
    if encoding not in _ENCODINGS:
        raise InputError(
            f"unknown normal encoding {encoding!r}",
            field="encoding",
            expected=" or ".join(_ENCODINGS),
        )
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 2 or values.shape[1] != 3:
        raise InputError(
            f"normal values must have shape (N, 3), got {values.shape}", field="values"
        )
    if not np.isfinite(values).all():
        raise InputError("normal values contain NaN or Inf", field="values")
    vectors = 2.0 * values - 1.0 if encoding == "unsigned" else values
    return _normalise(vectors)


def downsample_normals(
    normal_map: ArrayLike,
    coverage_hi: ArrayLike | None,
    target_resolution: tuple[int, int],
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Reduce decoded unit normals ``(Hn, Wn, 3)`` to the PRT map's ``target_resolution (W, H)``.

    Returns ``normals (H, W, 3) float64`` (unit or zero) and ``valid (H, W) bool``.

    - ``Wn, Hn == W, H``: the identity (the talk's 1:1 mapping); ``coverage_hi`` is not needed
      and is ignored, since at 1:1 the texel module decides which texels are baked and the
      normal map's own value (dilated gutter included) is the right one for each of them.
      ``valid`` is False only where the normal is zero.
    - ``Wn = kx W``, ``Hn = ky H`` for integers ``kx, ky``: PRT texel ``(x, y)`` averages the
      normals of block ``[kx x, kx x + kx) x [ky y, ky y + ky)`` that are covered
      (``coverage_hi``, the UV layout rasterised at the normal map's resolution) and non-zero,
      then renormalises. Gutter texels never contribute. A block with no covered texel, or
      whose covered normals cancel, is invalid (zero normal).
    - Anything else raises :class:`InputError` suggesting a 1:1 or integer-multiple size.
    """
    hi = np.asarray(normal_map, dtype=np.float64)
    if hi.ndim != 3 or hi.shape[2] != 3:
        raise InputError(
            f"normal_map must have shape (Hn, Wn, 3), got {hi.shape}", field="normal_map"
        )
    width, height = (int(n) for n in target_resolution)
    hn, wn = hi.shape[:2]
    _check_ratio((wn, hn), (width, height))
    if (wn, hn) == (width, height):
        return _normalise(hi.reshape(-1, 3), shape=(height, width))
    if coverage_hi is None:
        raise InputError(
            f"a {wn}x{hn} normal map for a {width}x{height} PRT map needs coverage_hi, so that "
            "gutter texels are left out of the average",
            field="coverage_hi",
        )
    coverage = np.asarray(coverage_hi, dtype=bool)
    if coverage.shape != (hn, wn):
        raise InputError(
            f"coverage_hi has shape {coverage.shape}, the normal map {(hn, wn)}",
            field="coverage_hi",
        )
    kx, ky = wn // width, hn // height
    use = coverage & (np.linalg.norm(hi, axis=-1) >= _MIN_NORMAL_LENGTH)
    # (H, ky, W, kx, 3) blocks, summed over each block's ky x kx texels.
    blocks = np.where(use[..., None], hi, 0.0).reshape(height, ky, width, kx, 3)
    summed = blocks.sum(axis=(1, 3))
    normals, valid = _normalise(summed.reshape(-1, 3), shape=(height, width))
    valid &= use.reshape(height, ky, width, kx).any(axis=(1, 3))
    normals[~valid] = 0.0
    return normals, valid


def check_normal_map(texture: Texture, target_resolution: tuple[int, int] | None = None) -> None:
    """Raise :class:`InputError` (``file=texture.file``) unless ``texture`` can be a normal map:
    finite, x, y, z in its first three channels, and with a PRT map of ``target_resolution
    (W, H)`` (texel bakes) the same size or an integer multiple of it."""
    _check_finite(texture)
    _normal_channels(texture)
    if target_resolution is not None:
        try:
            _check_ratio(texture.resolution, target_resolution)
        except InputError as exc:
            raise _with_file(exc, texture) from exc


def normals_at_texels(
    texture: Texture,
    coverage_hi: ArrayLike | None,
    target_resolution: tuple[int, int],
    xy: ArrayLike,
    encoding: NormalEncoding | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """World-space normals ``(T, 3)`` and ``valid (T,)`` at PRT texels ``xy (T, 2)`` (x, y down).

    Decodes the normal map (``encoding`` defaults to :func:`default_normal_encoding`), reduces it
    to ``target_resolution (W, H)`` with :func:`downsample_normals`, and gathers the texels.
    """
    _check_finite(texture)
    image = _normal_channels(texture)
    hn, wn = image.shape[:2]
    try:
        decoded, _ = decode_normals(
            image.reshape(-1, 3), encoding or default_normal_encoding(texture)
        )
        normals, valid = downsample_normals(
            decoded.reshape(hn, wn, 3), coverage_hi, target_resolution
        )
    except InputError as exc:
        raise _with_file(exc, texture) from exc
    xy = np.asarray(xy)
    width, height = (int(n) for n in target_resolution)
    if xy.ndim != 2 or xy.shape[1] != 2 or not np.issubdtype(xy.dtype, np.integer):
        raise InputError(
            f"xy must be (T, 2) integer texel coordinates, got {xy.shape} {xy.dtype}", field="xy"
        )
    outside = (xy[:, 0] < 0) | (xy[:, 0] >= width) | (xy[:, 1] < 0) | (xy[:, 1] >= height)
    if outside.any():
        raise InputError(
            f"{int(outside.sum())} texel coordinate(s) outside the {width}x{height} PRT map "
            f"(first {tuple(int(i) for i in xy[np.argmax(outside)])})",
            field="xy",
        )
    return normals[xy[:, 1], xy[:, 0]], valid[xy[:, 1], xy[:, 0]]


def normals_at_uvs(
    texture: Texture,
    uvs: ArrayLike,
    encoding: NormalEncoding | None = None,
    wrap: Wrap = "clamp",
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """World-space normals ``(N, 3)`` and ``valid (N,)`` at ``uvs (N, 2)``, for vertex bakes.

    The stored values are filtered bilinearly (decoding is affine, so filtering codes equals
    filtering vectors), then decoded and renormalised; ``encoding`` defaults to
    :func:`default_normal_encoding`.
    """
    _check_finite(texture)
    channels = _normal_channels(texture)
    values = sample_bilinear(Texture(channels, texture.name, texture.file, texture.kind), uvs, wrap)
    try:
        return decode_normals(values, encoding or default_normal_encoding(texture))
    except InputError as exc:
        raise _with_file(exc, texture) from exc


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


def _read_png_codes(file: str) -> NDArray[np.float32]:
    """A PNG's stored codes scaled to [0, 1] ``(H, W, C) float32``, with no sRGB decoding."""
    if not Path(file).is_file():
        raise InputError("PNG file not found", file=file)
    from ..base.backend import configure_llvm

    configure_llvm()
    import mitsuba as mi

    try:
        pixels = np.array(mi.Bitmap(file), copy=True)
    except Exception as exc:  # Mitsuba raises RuntimeError with a C-level message
        raise InputError(f"cannot read PNG: {exc}", file=file) from exc
    if pixels.ndim == 2:
        pixels = pixels[..., None]
    if pixels.dtype == np.uint8:
        return (pixels / 255.0).astype(np.float32)
    if pixels.dtype == np.uint16:
        return (pixels / 65535.0).astype(np.float32)
    raise InputError(f"unsupported PNG sample type {pixels.dtype}", file=file)


def _pixel_coords(texture: Texture, uvs: ArrayLike) -> tuple[NDArray, NDArray]:
    """Continuous pixel coordinates ``(px, py)``, each ``(N,)``, of ``uvs (N, 2)``."""
    image = texture.image
    if image.ndim != 3 or min(image.shape) < 1:
        raise InputError(
            f"texture image must have shape (H, W, C), got {image.shape}", file=texture.file
        )
    uvs = np.asarray(uvs, dtype=np.float64)
    if uvs.ndim != 2 or uvs.shape[1] != 2:
        raise InputError(f"uvs must have shape (N, 2), got {uvs.shape}", field="uvs")
    if not np.isfinite(uvs).all():
        raise InputError("uvs contain NaN or Inf", field="uvs")
    height, width = image.shape[:2]
    px = uvs[:, 0] * width - 0.5
    py = (1.0 - uvs[:, 1]) * height - 0.5
    return _snap(px), _snap(py)


def _snap(p: NDArray) -> NDArray:
    nearest = np.round(p)
    return np.where(np.abs(p - nearest) < _SNAP_TEXELS, nearest, p)


def _wrap_index(i: NDArray, n: int, wrap: str) -> NDArray:
    if wrap == "clamp":
        return np.clip(i, 0, n - 1)
    if wrap == "repeat":
        return np.mod(i, n)
    raise InputError(f"unknown wrap mode {wrap!r}", field="wrap", expected=" or ".join(_WRAPS))


def _normalise(
    vectors: NDArray, shape: tuple[int, ...] | None = None
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Unit vectors and validity of ``vectors (N, 3)``; too-short ones become zero, invalid."""
    length = np.linalg.norm(vectors, axis=-1)
    valid = length >= _MIN_NORMAL_LENGTH
    unit = np.zeros_like(vectors, dtype=np.float64)
    unit[valid] = vectors[valid] / length[valid, None]
    if shape is not None:
        return unit.reshape(*shape, 3), valid.reshape(shape)
    return unit, valid


def _check_ratio(normal_resolution: tuple[int, int], target_resolution: tuple[int, int]) -> None:
    """A normal map of ``(Wn, Hn)`` maps onto a PRT map of ``(W, H)`` 1:1 or by integer factors."""
    wn, hn = normal_resolution
    width, height = (int(n) for n in target_resolution)
    if width < 1 or height < 1:
        raise InputError(f"target_resolution must be positive, got {target_resolution}")
    if wn % width or hn % height:
        raise InputError(
            f"normal map of {wn}x{hn} texels cannot be mapped onto a {width}x{height} PRT map: "
            f"use a normal map of the same size (1:1, preferred) or an integer multiple of it "
            f"(e.g. {2 * width}x{2 * height}); other ratios would filter gutter texels into the "
            "charts",
            field="normal_map",
        )


def _normal_channels(texture: Texture) -> NDArray[np.float32]:
    """The first three channels of a normal map (a fourth, alpha, is dropped)."""
    if texture.image.ndim != 3 or texture.image.shape[2] < 3:
        raise InputError(
            f"normal map {texture.name!r} has shape {texture.image.shape}",
            file=texture.file,
            expected="(H, W, 3) or (H, W, 4) with x, y, z in R, G, B",
        )
    return texture.image[..., :3]


def _check_finite(texture: Texture) -> None:
    bad = ~np.isfinite(texture.image)
    if bad.any():
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        raise InputError(
            f"texture {texture.name!r} has {int(bad.sum())} non-finite value(s) "
            f"(first at (row, column, channel) = {first})",
            file=texture.file,
        )


def _with_file(exc: InputError, texture: Texture) -> InputError:
    """``exc`` located at ``texture.file`` (when it had no file of its own)."""
    if exc.file is not None:
        return exc
    return InputError(
        exc.message,
        file=texture.file,
        line=exc.line,
        column=exc.column,
        field=exc.field,
        expected=exc.expected,
        suggestion=exc.suggestion,
    )
