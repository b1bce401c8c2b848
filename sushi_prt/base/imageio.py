"""Image files: OpenEXR (linear float) and PNG (8-bit sRGB) reading and writing.

Public names and shapes:

- :func:`read_exr` ``path -> (H, W, C) float32``: ``C = 3`` for an R, G, B file, 4 with A,
  1 for a single channel (e.g. ``Y``); other channel sets come in sorted name order, or in the
  order asked for with ``channels=[...]``. Half-float files are widened to float32.
- :func:`write_exr` ``(path, image (H, W, C) or (H, W))`` writes float32 (float16 input stays
  half), ZIP-compressed, scanline. Channel names default to ``Y`` / ``R, G, B`` /
  ``R, G, B, A`` for 1 / 3 / 4 channels; other counts need ``channel_names``.
- :func:`read_png_linear` ``path -> (H, W, C) float32`` in linear light: colour channels are
  decoded with colour-science's sRGB EOTF (``colour.cctf_decoding(x, "sRGB")``), alpha stays
  linear. 8- and 16-bit PNGs are read (through Mitsuba's ``mi.Bitmap``).
- :func:`write_png` ``(path, linear_image (H, W[, C]))``: colour channels encoded with
  ``colour.cctf_encoding(x, "sRGB")``, alpha linear, clipped to [0, 1], 8-bit.

Both writers are atomic (a temporary file in the target's folder, then ``os.replace``), so a
reader never sees half a file. Non-finite pixels are rejected by the writers and by
:func:`read_exr` unless ``allow_nonfinite=True``: in a baker a NaN sky is a bug, not data.
Every failure raises :class:`sushi_prt.base.errors.InputError` with ``file`` set to the path.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .atomic import atomic_write
from .errors import InputError

__all__ = ["read_exr", "read_png_linear", "write_exr", "write_png"]

PathLike = str | os.PathLike

_DEFAULT_NAMES = {1: ("Y",), 3: ("R", "G", "B"), 4: ("R", "G", "B", "A")}


# --------------------------------------------------------------------------------------------
# OpenEXR
# --------------------------------------------------------------------------------------------


def read_exr(
    path: PathLike,
    channels: Sequence[str] | None = None,
    *,
    allow_nonfinite: bool = False,
) -> NDArray[np.float32]:
    """Read an OpenEXR file into ``(H, W, C) float32``.

    Without ``channels``: R, G, B (+ A) when the file has R, G, B; the only channel of a
    one-channel file; otherwise all channels in sorted name order. ``channels`` picks and
    orders channels by name. Raises :class:`InputError` (``file=path``) when the file cannot
    be read, a requested channel is missing, or a pixel is NaN/Inf (unless
    ``allow_nonfinite``).
    """
    import OpenEXR

    name = os.fspath(path)
    if not Path(name).is_file():
        raise InputError("EXR file not found", file=name)
    try:
        with OpenEXR.File(name, separate_channels=True) as exr:
            planes = {key: np.asarray(ch.pixels) for key, ch in exr.channels().items()}
    except Exception as exc:  # OpenEXR raises RuntimeError with a C-level message
        raise InputError(f"cannot read EXR: {exc}", file=name) from exc

    if channels is not None:
        missing = [c for c in channels if c not in planes]
        if missing:
            raise InputError(
                f"EXR has no channel(s) {missing}", file=name, expected=f"some of {sorted(planes)}"
            )
        order = list(channels)
    elif {"R", "G", "B"} <= planes.keys():
        order = ["R", "G", "B"] + (["A"] if "A" in planes else [])
    else:
        order = sorted(planes)
    if not order:
        raise InputError("EXR has no channels", file=name)
    try:
        image = np.stack([planes[c].astype(np.float32, copy=False) for c in order], axis=-1)
    except ValueError as exc:  # channels with different sampling rates
        raise InputError(f"EXR channels {order} have different sizes: {exc}", file=name) from exc
    if not allow_nonfinite:
        _check_finite(image, name, "read")
    return image


def write_exr(
    path: PathLike,
    image: ArrayLike,
    channel_names: Sequence[str] | None = None,
    *,
    allow_nonfinite: bool = False,
) -> None:
    """Write ``image (H, W, C)`` or ``(H, W)`` to an OpenEXR file, atomically.

    float16 input is stored as half, anything else as float32 (a float32 round trip is
    bit-exact). Raises :class:`InputError` (``file=path``) on a bad shape, a channel-name
    mismatch, non-finite pixels or values beyond float32's range (unless ``allow_nonfinite``), or
    a failed write.
    """
    import OpenEXR

    name = os.fspath(path)
    pixels = _as_hwc(image, name)
    dtype = np.float16 if pixels.dtype == np.float16 else np.float32
    if not allow_nonfinite:
        _check_finite(pixels, name, "write")
        too_big = np.abs(pixels) > np.finfo(dtype).max
        if too_big.any():
            raise InputError(
                f"{int(too_big.sum())} pixel value(s) exceed the {np.dtype(dtype).name} range "
                "and would be stored as non-finite (Inf)",
                file=name,
            )
    with np.errstate(over="ignore"):
        pixels = pixels.astype(dtype, copy=False)
    n_channels = pixels.shape[-1]
    if channel_names is None:
        if n_channels not in _DEFAULT_NAMES:
            raise InputError(
                f"{n_channels} channels need explicit channel_names", file=name, field="image"
            )
        channel_names = _DEFAULT_NAMES[n_channels]
    channel_names = [str(c) for c in channel_names]
    if len(channel_names) != n_channels or len(set(channel_names)) != n_channels:
        raise InputError(
            f"channel_names {channel_names} do not name the {n_channels} channels uniquely",
            file=name,
            field="channel_names",
        )

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    planes = {c: np.ascontiguousarray(pixels[..., k]) for k, c in enumerate(channel_names)}

    def write(tmp: str) -> None:
        with OpenEXR.File(header, planes) as exr:
            exr.write(tmp)

    _write_atomically(name, write, ".exr")


# --------------------------------------------------------------------------------------------
# PNG
# --------------------------------------------------------------------------------------------


def read_png_linear(path: PathLike) -> NDArray[np.float32]:
    """Read an 8- or 16-bit PNG and return linear-light ``(H, W, C) float32`` in [0, 1].

    Colour channels go through the sRGB EOTF (colour-science), alpha is left linear.
    Raises :class:`InputError` (``file=path``) when the file cannot be read.
    """
    import colour

    name = os.fspath(path)
    if not Path(name).is_file():
        raise InputError("PNG file not found", file=name)
    mi = _mitsuba_core()
    try:
        bitmap = mi.Bitmap(name)
        pixels = np.array(bitmap, copy=True)
        has_alpha = bitmap.has_alpha()
    except Exception as exc:
        raise InputError(f"cannot read PNG: {exc}", file=name) from exc
    if pixels.ndim == 2:
        pixels = pixels[..., None]
    if pixels.dtype == np.uint8:
        encoded = pixels.astype(np.float64) / 255.0
    elif pixels.dtype == np.uint16:
        encoded = pixels.astype(np.float64) / 65535.0
    else:
        raise InputError(f"unsupported PNG sample type {pixels.dtype}", file=name)
    n_colour = encoded.shape[-1] - (1 if has_alpha else 0)
    linear = encoded.copy()
    linear[..., :n_colour] = colour.cctf_decoding(encoded[..., :n_colour], "sRGB")
    return linear.astype(np.float32)


def write_png(path: PathLike, linear_image: ArrayLike, *, allow_nonfinite: bool = False) -> None:
    """Write a linear-light image ``(H, W)`` or ``(H, W, C)``, C in 1..4, as an 8-bit sRGB PNG.

    Colour channels are sRGB-encoded (colour-science) after clipping to [0, 1]; a second
    (grey + alpha) or fourth channel is alpha and stays linear. Atomic. Raises
    :class:`InputError` (``file=path``) on a bad shape, non-finite pixels (unless
    ``allow_nonfinite``, when NaN becomes 0 and +-Inf clip) or a failed write.
    """
    import colour

    name = os.fspath(path)
    pixels = _as_hwc(linear_image, name).astype(np.float64)
    n_channels = pixels.shape[-1]
    if n_channels not in (1, 2, 3, 4):
        raise InputError(f"PNG needs 1 to 4 channels, got {n_channels}", file=name, field="image")
    if not allow_nonfinite:
        _check_finite(pixels, name, "write")
    pixels = np.clip(np.nan_to_num(pixels, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    n_colour = 3 if n_channels >= 3 else 1
    encoded = pixels.copy()
    encoded[..., :n_colour] = colour.cctf_encoding(pixels[..., :n_colour], "sRGB")
    quantised = np.ascontiguousarray(np.round(np.clip(encoded, 0.0, 1.0) * 255.0).astype(np.uint8))

    mi = _mitsuba_core()
    formats = mi.Bitmap.PixelFormat
    pixel_format = {1: formats.Y, 2: formats.YA, 3: formats.RGB, 4: formats.RGBA}[n_channels]
    bitmap = mi.Bitmap(quantised, pixel_format=pixel_format)
    bitmap.set_srgb_gamma(True)
    _write_atomically(name, lambda tmp: bitmap.write(tmp, mi.Bitmap.FileFormat.PNG), ".png")


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


def _as_hwc(image: ArrayLike, name: str) -> NDArray:
    """``image`` as an ``(H, W, C)`` float array (``(H, W)`` gains C = 1)."""
    pixels = np.asarray(image)
    if pixels.ndim == 2:
        pixels = pixels[..., None]
    if pixels.ndim != 3 or min(pixels.shape) < 1:
        raise InputError(
            f"image must have shape (H, W) or (H, W, C), got {pixels.shape}",
            file=name,
            field="image",
        )
    if not np.issubdtype(pixels.dtype, np.floating):
        if not np.issubdtype(pixels.dtype, np.number) or np.issubdtype(
            pixels.dtype, np.complexfloating
        ):
            raise InputError(f"image must be real numbers, got {pixels.dtype}", file=name)
        pixels = pixels.astype(np.float64)
    return pixels


def _check_finite(pixels: NDArray, name: str, action: str) -> None:
    bad = ~np.isfinite(pixels)
    if bad.any():
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        raise InputError(
            f"refusing to {action} {int(bad.sum())} non-finite pixel value(s) "
            f"(first at (row, column, channel) = {first}); pass allow_nonfinite=True to allow",
            file=name,
        )


def _write_atomically(name: str, write, suffix: str) -> None:
    """:func:`~sushi_prt.base.atomic.atomic_write` with failures reported as :class:`InputError`."""
    folder = os.path.dirname(os.path.abspath(name))
    if not os.path.isdir(folder):
        raise InputError(f"folder {folder!r} does not exist", file=name)
    try:
        atomic_write(name, write, suffix)
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"cannot write image: {exc}", file=name) from exc


def _mitsuba_core():
    """Mitsuba for its variant-independent ``Bitmap`` (configures Dr.Jit's LLVM first)."""
    from .backend import configure_llvm

    configure_llvm()
    import mitsuba as mi

    return mi
