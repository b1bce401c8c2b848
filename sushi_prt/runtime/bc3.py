"""BC3 (DXT5) compression of texel targets, written as DDS files with their scale and bias.

The talk's "Compression" slide: DXT5 of PRT textures "works... sometimes; try compressing every
other PRT texture". An object's scene-file ``bc3`` policy (:mod:`sushi_prt.config.scene`) names
which of its ``TexTargets`` the second pass also writes as ``<TexTarget>.dds`` (the EXR is always
written as well):

- ``"none"`` (default): none;
- ``"all"``: every target;
- ``"alternate"``: every other target of each receiver material's ``TexTargets`` list, starting
  with the first (positions 0, 2, 4, ...);
- a list of target names.

The targets are a plain texel set's transfer coefficients (target ``j`` = flat coefficients
``4j .. 4j + 3``) or, for a CPCA texel set (``PCAWeightVectors(v)``,
:mod:`sushi_prt.runtime.cpca`), its ``v`` weight targets (target ``j`` = weights ``4j .. 4j +
3``, the decoded snorm8 values ``q / 127``): the talk's PRT textures are those weight textures.
Either way :func:`stored_channels` gives the channels a run time reads (the chosen targets'
decoded BC3 texels): relight and the glTF loader light a plain set with
:func:`stored_transfer` and a CPCA set with :func:`stored_weights` (its cluster tables and ids
unchanged; the BC3-read weights are float32, no longer snorm codes).

Encoding a target image ``(H, W, 4) float32`` (R, G, B, A = four transfer coefficients or
CPCA weights):

1. **Scale and bias.** Transfer is signed and not in [0, 1], so each channel is mapped to 8 bits
   with its own range: ``value = code / 255 · scale + bias`` with ``bias = min`` and
   ``scale = max − min`` of that channel (alpha too) over the target's valid texels (the
   coverage grown by ``Dilation``; a constant channel has ``scale = 0``). This alone costs up to
   ``|scale| / 510`` per channel.
2. **Orientation.** A BC3 colour block is a line from one RGB endpoint to the other, and
   etcpak's fast encoder takes the line along the diagonal of the block's bounding box, from
   (min R, min G, min B) to (max R, max G, max B), and picks each texel's level from the sum of
   its channels: a channel that falls where another rises is coded badly. So G and B may each
   be stored flipped (``code' = 255 − code``, written as ``scale < 0`` and ``bias`` = the
   maximum: the same decode rule); of the four choices, the encoding whose decoded texture is
   closest to the float image over the valid texels is kept (on the default floor this makes
   the DC/first-band targets' error 3× smaller).
3. **Don't-care texels.** Texels outside the valid region are never sampled; before encoding they
   take the mean of their 4×4 block's valid texels (blocks with none keep the clamped value), so
   they do not widen the block's endpoints.
4. **Padding.** BC3 stores 4×4 blocks: a size that is not a multiple of 4 is padded by
   replicating the last row and column; the DDS keeps the true width and height.
5. **Blocks.** ``etcpak.compress_bc3`` (RGBA bytes in), 16 bytes per block: an alpha block (two
   8-bit endpoints, 3-bit indices, 8 levels) and a colour block (two RGB 5:6:5 endpoints, 2-bit
   indices, 4 levels). Blocks are in row-major block order, rows top first as in the EXR.

Decoding for the error figures uses an independent decoder, ``texture2ddecoder.decode_bc3``
(which returns BGRA; reordered here); :func:`decode_blocks` is this module's own reading of the
blocks after the format's definition (Microsoft's "Block Compression (Direct3D 10)"), to check
that the two agree.

DDS files: ``"DDS "``, a 124-byte ``DDS_HEADER`` (flags CAPS | HEIGHT | WIDTH | PIXELFORMAT |
LINEARSIZE, linear size ``max(1, ⌈W/4⌉) · max(1, ⌈H/4⌉) · 16``, no mipmaps, pixel format with
FourCC ``"DXT5"``, caps TEXTURE), then the blocks; written atomically. Scale and bias go beside it
in ``<TexTarget>.dds.json`` (``{"format": "BC3", "width", "height", "scale": [4], "bias": [4],
"decode": ...}``) and in ``export.json``.

Public names: :data:`BC3_POLICIES` (from the configuration), :class:`Bc3Texture`,
:func:`bc3_targets`, :func:`compress_image`, :func:`quantize`, :func:`dequantize`,
:func:`encode_blocks`, :func:`decode_bc3`, :func:`decode_blocks`, :func:`texture_error`,
:func:`write_dds`, :func:`read_dds`, :func:`write_bc3`, :func:`read_bc3`,
:func:`encode_target`, :func:`export_bc3_targets`, :func:`stored_channels`,
:func:`stored_transfer` and :func:`stored_weights` (what relight lights a BC3 set with),
:func:`with_weights` (a CPCA set with BC3-read weights, as the glTF loader builds it).
"""

from __future__ import annotations

import dataclasses
import json
import os
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..base.atomic import atomic_write
from ..base.errors import InputError
from ..config.scene import BC3_POLICIES
from ..surface import texel
from .cpca import Compressed

__all__ = [
    "BC3_POLICIES",
    "DECODE_RULE",
    "Bc3Texture",
    "bc3_targets",
    "compress_image",
    "decode_bc3",
    "decode_blocks",
    "dequantize",
    "encode_blocks",
    "encode_target",
    "export_bc3_targets",
    "read_bc3",
    "quantize",
    "read_dds",
    "stored_channels",
    "stored_transfer",
    "stored_weights",
    "texture_error",
    "with_weights",
    "write_bc3",
    "write_dds",
]

DECODE_RULE = "value = code / 255 * scale + bias, per channel R, G, B, A"

BLOCK_BYTES = 16  # one 4x4 BC3 block: 8 bytes alpha + 8 bytes colour

# DDS_HEADER (https://learn.microsoft.com/windows/win32/direct3ddds/dds-header)
_DDS_MAGIC = b"DDS "
_DDS_HEADER_SIZE = 124
_DDS_PIXELFORMAT_SIZE = 32
_DDSD_CAPS, _DDSD_HEIGHT, _DDSD_WIDTH = 0x1, 0x2, 0x4
_DDSD_PIXELFORMAT, _DDSD_LINEARSIZE = 0x1000, 0x80000
_DDS_FLAGS = _DDSD_CAPS | _DDSD_HEIGHT | _DDSD_WIDTH | _DDSD_PIXELFORMAT | _DDSD_LINEARSIZE
_DDPF_FOURCC = 0x4
_DDSCAPS_TEXTURE = 0x1000
_FOURCC = b"DXT5"
# magic, then size, flags, height, width, pitchOrLinearSize, depth, mipMapCount, reserved1[11],
# pixel format (size, flags, fourCC, RGBBitCount, R/G/B/A masks), caps, caps2-4, reserved2
_DDS_STRUCT = struct.Struct("<4s7I11I2I4s5I5I")


@dataclass(frozen=True, eq=False)
class Bc3Texture:
    """One BC3 texture: ``blocks`` (``⌈W/4⌉·⌈H/4⌉·16`` bytes), its true size and the per-channel
    ``scale (4,)`` and ``bias (4,)`` that map decoded 8-bit codes to values (``DECODE_RULE``)."""

    blocks: bytes
    width: int
    height: int
    scale: NDArray[np.float32]
    bias: NDArray[np.float32]

    def decode(self) -> NDArray[np.float32]:
        """The texture's values ``(H, W, 4) float32``, decoded with ``texture2ddecoder``."""
        codes = decode_bc3(self.blocks, self.width, self.height)
        return dequantize(codes, self.scale, self.bias)

    def metadata(self) -> dict:
        """JSON values: format, size, scale, bias and the decode rule."""
        return {
            "format": "BC3",
            "width": self.width,
            "height": self.height,
            "scale": [float(v) for v in self.scale],
            "bias": [float(v) for v in self.bias],
            "decode": DECODE_RULE,
        }


def bc3_targets(policy: str | Sequence[str], names: Sequence[str]) -> tuple[str, ...]:
    """The targets of ``names`` (one material's ``TexTargets``, in order) that ``policy``
    compresses (module docstring); a list keeps those of its names that are in ``names``."""
    names = tuple(names)
    if isinstance(policy, str):
        if policy == "none":
            return ()
        if policy == "all":
            return names
        if policy == "alternate":
            return names[0::2]
        raise InputError(
            f"unknown BC3 policy {policy!r}", field="bc3", expected=", ".join(BC3_POLICIES)
        )
    chosen = set(policy)
    return tuple(n for n in names if n in chosen)


def compress_image(
    image: ArrayLike, valid: ArrayLike | None = None, orient: bool = True
) -> Bc3Texture:
    """Encode ``image (H, W, 4)`` as BC3 with per-channel scale and bias over the ``valid
    (H, W) bool`` texels (default: all); the steps are in the module docstring. With ``orient``
    the G and B channels may be stored flipped (``scale < 0``, ``bias`` = the maximum): of the
    four choices the one whose decoded texture is closest to ``image`` over ``valid`` (squared
    error) is kept."""
    codes, scale, bias = quantize(image, valid)
    height, width = codes.shape[:2]
    if not orient:
        return Bc3Texture(encode_blocks(codes), width, height, scale, bias)
    reference = np.asarray(image, dtype=np.float64)
    mask = np.ones((height, width), bool) if valid is None else np.asarray(valid, dtype=bool)
    if not mask.any():
        mask = np.ones_like(mask)
    best, best_error = None, np.inf
    for flips in ((), (1,), (2,), (1, 2)):
        flipped, flipped_scale, flipped_bias = codes.copy(), scale.copy(), bias.copy()
        for channel in flips:  # code' = 255 - code: value = code' / 255 · (−scale) + bias + scale
            flipped[..., channel] = 255 - codes[..., channel]
            flipped_bias[channel] = bias[channel] + scale[channel]
            flipped_scale[channel] = -scale[channel]
        tex = Bc3Texture(encode_blocks(flipped), width, height, flipped_scale, flipped_bias)
        error = float(np.sum((tex.decode() - reference)[mask] ** 2))
        if error < best_error:
            best, best_error = tex, error
    return best


def quantize(
    image: ArrayLike, valid: ArrayLike | None = None
) -> tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.float32]]:
    """``(codes (H, W, 4) uint8, scale (4,), bias (4,))`` of ``image (H, W, 4)``: ``bias`` the
    minimum and ``scale`` the range of each channel over the ``valid`` texels (default: all),
    codes rounded to nearest (error ≤ scale / 510 at valid texels), the others clamped into the
    range and then given their 4×4 block's mean of valid texels (module docstring)."""
    pixels = np.asarray(image, dtype=np.float64)
    if pixels.ndim != 3 or pixels.shape[2] != 4 or 0 in pixels.shape[:2]:
        raise InputError(f"a BC3 image must be (H, W, 4), got {pixels.shape}", field="image")
    if not np.all(np.isfinite(pixels)):
        raise InputError("a BC3 image must be finite", field="image")
    height, width = pixels.shape[:2]
    mask = np.ones((height, width), bool) if valid is None else np.asarray(valid, dtype=bool)
    if mask.shape != (height, width):
        raise InputError(f"valid must be ({height}, {width}), got {mask.shape}", field="valid")
    if not mask.any():
        mask = np.ones_like(mask)
    inside = pixels[mask]
    bias = inside.min(axis=0).astype(np.float32)
    scale = (inside.max(axis=0) - bias).astype(np.float32)
    unit = np.divide(pixels - bias, scale, out=np.zeros_like(pixels), where=scale > 0)
    unit = _fill_dont_care(np.clip(unit, 0.0, 1.0), mask)
    return np.rint(unit * 255.0).astype(np.uint8), scale, bias


def dequantize(codes: ArrayLike, scale: ArrayLike, bias: ArrayLike) -> NDArray[np.float32]:
    """Values ``(H, W, 4) float32`` of 8-bit ``codes``: ``code / 255 · scale + bias``."""
    values = np.asarray(codes, np.float64) / 255.0 * np.asarray(scale, np.float64)
    return (values + np.asarray(bias, np.float64)).astype(np.float32)


def encode_blocks(codes: ArrayLike) -> bytes:
    """BC3 blocks of ``codes (H, W, 4) uint8`` (RGBA) with ``etcpak``, padded to a multiple of 4
    by edge replication."""
    import etcpak

    rgba = np.asarray(codes)
    if rgba.ndim != 3 or rgba.shape[2] != 4 or rgba.dtype != np.uint8:
        raise InputError(f"codes must be (H, W, 4) uint8, got {rgba.shape} {rgba.dtype}")
    height, width = rgba.shape[:2]
    padded = np.pad(rgba, ((0, -height % 4), (0, -width % 4), (0, 0)), mode="edge")
    data = np.ascontiguousarray(padded).tobytes()
    blocks = etcpak.compress_bc3(data, padded.shape[1], padded.shape[0])
    assert len(blocks) == _linear_size(width, height)
    return bytes(blocks)


def decode_bc3(blocks: bytes, width: int, height: int) -> NDArray[np.uint8]:
    """``(H, W, 4) uint8`` RGBA codes of BC3 ``blocks``, decoded by ``texture2ddecoder`` (whose
    BGRA output is reordered), the padding cropped."""
    import texture2ddecoder

    _check_length(blocks, width, height)
    pw, ph = _padded(width), _padded(height)
    bgra = np.frombuffer(texture2ddecoder.decode_bc3(bytes(blocks), pw, ph), dtype=np.uint8)
    bgra = bgra.reshape(ph, pw, 4)[:height, :width]
    return np.ascontiguousarray(bgra[..., [2, 1, 0, 3]])


def decode_blocks(blocks: bytes, width: int, height: int) -> NDArray[np.uint8]:
    """``(H, W, 4) uint8`` RGBA codes of BC3 ``blocks``, read after the format's definition:
    5:6:5 endpoints widened by bit replication, colours ``c0, c1, (2c0 + c1)/3, (c0 + 2c1)/3``
    (always four levels in BC3), alpha ``a0 > a1``: ``a0, a1`` and six levels between, else four
    levels between and 0, 255; interpolated values rounded to nearest."""
    _check_length(blocks, width, height)
    bw, bh = _padded(width) // 4, _padded(height) // 4
    raw = np.frombuffer(bytes(blocks), dtype=np.uint8).reshape(bh * bw, BLOCK_BYTES)
    # alpha: endpoints and 16 3-bit indices (48 bits, little-endian)
    a0, a1 = raw[:, 0].astype(np.int64), raw[:, 1].astype(np.int64)
    bits = np.zeros(len(raw), dtype=np.uint64)
    for k in range(6):
        bits |= raw[:, 2 + k].astype(np.uint64) << np.uint64(8 * k)
    shifts = np.arange(16, dtype=np.uint64) * np.uint64(3)
    a_index = ((bits[:, None] >> shifts) & np.uint64(7)).astype(np.int64)
    # palette entry 0: a0, 1: a1, then the interpolated levels from a0 towards a1
    w = np.array([0, 7, 1, 2, 3, 4, 5, 6])  # weight of a1 in sevenths
    eight = ((7 - w) * a0[:, None] + w * a1[:, None] + 3) // 7
    w = np.array([0, 5, 1, 2, 3, 4, 0, 0])  # weight of a1 in fifths
    six = ((5 - w) * a0[:, None] + w * a1[:, None] + 2) // 5
    six[:, 6], six[:, 7] = 0, 255
    alpha_palette = np.where((a0 > a1)[:, None], eight, six)
    alpha = np.take_along_axis(alpha_palette, a_index, axis=1)
    # colour: two 5:6:5 endpoints, 16 2-bit indices
    c0 = raw[:, 8].astype(np.int64) | raw[:, 9].astype(np.int64) << 8
    c1 = raw[:, 10].astype(np.int64) | raw[:, 11].astype(np.int64) << 8
    e0, e1 = _rgb565(c0), _rgb565(c1)  # (B, 3)
    palette = np.stack([e0, e1, (2 * e0 + e1 + 1) // 3, (e0 + 2 * e1 + 1) // 3], axis=1)
    cbits = (
        raw[:, 12].astype(np.int64)
        | raw[:, 13].astype(np.int64) << 8
        | raw[:, 14].astype(np.int64) << 16
        | raw[:, 15].astype(np.int64) << 24
    )
    c_index = (cbits[:, None] >> (2 * np.arange(16))) & 3
    colour = np.take_along_axis(palette, c_index[:, :, None], axis=1)  # (B, 16, 3)
    texels = np.concatenate([colour, alpha[:, :, None]], axis=2).astype(np.uint8)
    image = texels.reshape(bh, bw, 4, 4, 4).transpose(0, 2, 1, 3, 4).reshape(4 * bh, 4 * bw, 4)
    return np.ascontiguousarray(image[:height, :width])


def texture_error(decoded: ArrayLike, reference: ArrayLike, covered: ArrayLike) -> dict:
    """RMS and max abs of ``decoded − reference`` (``(H, W, 4)``) over the ``covered (H, W)``
    texels, all four channels, and the RMS per channel."""
    diff = (np.asarray(decoded, np.float64) - np.asarray(reference, np.float64))[
        np.asarray(covered, dtype=bool)
    ]
    if diff.size == 0:
        return {"rms": 0.0, "max_abs": 0.0, "rms_per_channel": [0.0] * 4}
    return {
        "rms": float(np.sqrt(np.mean(diff**2))),
        "max_abs": float(np.abs(diff).max()),
        "rms_per_channel": [float(v) for v in np.sqrt(np.mean(diff**2, axis=0))],
    }


def write_dds(path: str | os.PathLike, blocks: bytes, width: int, height: int) -> None:
    """Write BC3 ``blocks`` as a DDS file (module docstring), atomically."""
    _check_length(blocks, width, height)
    header = _DDS_STRUCT.pack(
        _DDS_MAGIC,
        _DDS_HEADER_SIZE,
        _DDS_FLAGS,
        height,
        width,
        _linear_size(width, height),
        0,  # depth
        0,  # mipmap count: none
        *([0] * 11),
        _DDS_PIXELFORMAT_SIZE,
        _DDPF_FOURCC,
        _FOURCC,
        *([0] * 5),  # RGB bit count and masks: unused with a FourCC
        _DDSCAPS_TEXTURE,
        *([0] * 4),
    )
    data = header + bytes(blocks)
    atomic_write(path, lambda tmp: Path(tmp).write_bytes(data))


def read_dds(path: str | os.PathLike) -> tuple[bytes, int, int]:
    """``(blocks, width, height)`` of a DXT5 DDS file as :func:`write_dds` writes it; raises a
    located :class:`InputError` for anything else."""
    data = Path(path).read_bytes()
    if len(data) < _DDS_STRUCT.size:
        raise InputError("not a DDS file (too short)", file=str(path))
    fields = _DDS_STRUCT.unpack_from(data)
    magic, size, flags, height, width, linear = fields[:6]
    pf_size, pf_flags, fourcc = fields[19:22]
    if magic != _DDS_MAGIC or size != _DDS_HEADER_SIZE or pf_size != _DDS_PIXELFORMAT_SIZE:
        raise InputError("not a DDS file (bad magic or header size)", file=str(path))
    if not pf_flags & _DDPF_FOURCC or fourcc != _FOURCC:
        raise InputError(f"not a DXT5 DDS file (FourCC {fourcc!r})", file=str(path))
    blocks = data[_DDS_STRUCT.size :]
    expected = _linear_size(width, height)
    if flags & _DDSD_LINEARSIZE and linear != expected or len(blocks) < expected:
        raise InputError(
            f"DDS of {width}x{height} needs {expected} bytes of blocks, has {len(blocks)}",
            file=str(path),
        )
    return blocks[:expected], width, height


def write_bc3(path: str | os.PathLike, texture: Bc3Texture) -> Path:
    """Write ``texture`` as ``path`` (DDS) and its metadata as ``<path>.json``; returns the
    sidecar's path."""
    write_dds(path, texture.blocks, texture.width, texture.height)
    sidecar = Path(f"{path}.json")
    text = json.dumps(texture.metadata(), indent=2)
    atomic_write(sidecar, lambda tmp: Path(tmp).write_text(text))
    return sidecar


def read_bc3(path: str | os.PathLike) -> Bc3Texture:
    """A texture written by :func:`write_bc3` (the DDS and its ``.json`` sidecar)."""
    blocks, width, height = read_dds(path)
    meta = json.loads(Path(f"{path}.json").read_text())
    if meta.get("format") != "BC3" or (meta.get("width"), meta.get("height")) != (width, height):
        raise InputError("the sidecar does not describe this DDS", file=f"{path}.json")
    return Bc3Texture(
        blocks,
        width,
        height,
        np.asarray(meta["scale"], dtype=np.float32),
        np.asarray(meta["bias"], dtype=np.float32),
    )


def export_bc3_targets(
    folder: str | os.PathLike,
    names: Sequence[str],
    images: Sequence[ArrayLike],
    chosen: Sequence[str],
    dilation: int,
    coverage: ArrayLike,
    root: str | os.PathLike | None = None,
) -> list[dict]:
    """Write the ``chosen`` of the targets ``names`` / ``images`` (as :func:`~sushi_prt.surface.
    texel.write_targets` takes them, undilated) as ``<folder>/<name>.dds`` with sidecars; the
    image is dilated as the EXR is, and its error is measured against the undilated float image
    over ``coverage``. Returns one entry per chosen target: ``name``, ``file`` and ``sidecar``
    (relative to ``root``, default ``folder``), format, size, scale, bias, ``error``
    (:func:`texture_error`: RMS and max abs over the covered texels) and ``bytes`` (the DDS)."""
    covered = np.asarray(coverage, dtype=bool)
    entries = []
    for name, image in zip(names, images, strict=True):
        if name not in chosen:
            continue
        tex = encode_target(image, covered, dilation)
        path = Path(folder) / f"{name}.dds"
        sidecar = write_bc3(path, tex)
        base = Path(folder if root is None else root)
        entries.append(
            {
                "name": name,
                "file": str(path.relative_to(base)),
                "sidecar": str(sidecar.relative_to(base)),
                **tex.metadata(),
                "error": texture_error(tex.decode(), image, covered),
                "bytes": path.stat().st_size,
            }
        )
    return entries


def encode_target(image: ArrayLike, coverage: ArrayLike, dilation: int) -> Bc3Texture:
    """One target image ``(H, W, 4)`` (undilated) as export encodes it: dilated by
    ``dilation`` texels from ``coverage``, then :func:`compress_image` over the dilated valid
    region."""
    pixels = np.asarray(image, dtype=np.float32)
    valid = np.asarray(coverage, dtype=bool)
    if dilation:
        pixels, valid = texel.dilate(pixels, valid, dilation)
    return compress_image(pixels, valid)


def stored_channels(
    values: ArrayLike,
    samples: texel.TexelSamples,
    names: Sequence[str],
    chosen: Sequence[str],
    dilation: int,
) -> NDArray[np.float32]:
    """Per-texel channels ``values (T, K)`` as a run time reads them when the ``chosen`` of the
    targets ``names`` are BC3: target ``j`` holds channels ``4j .. 4j + 3`` (R, G, B, A; the
    last zero-padded), scattered onto the texel grid as export scatters them; each chosen
    target's channels are replaced by its decoded BC3 texels at the samples (encoded as
    :func:`export_bc3_targets` encodes it, so equal to decoding the DDS export writes), the
    others unchanged. ``(T, K) float32``; without chosen targets, ``values`` itself.

    The channels are a plain set's transfer coefficients (:func:`stored_transfer`) or a CPCA
    set's weights (:func:`stored_weights`)."""
    data = np.asarray(values, dtype=np.float32)
    if not chosen:
        return data
    n_samples, width = data.shape
    count = len(names)
    if width > 4 * count:
        raise InputError(f"{width} channels do not fit {count} targets of 4", field="TexTargets")
    flat = np.zeros((n_samples, 4 * count), dtype=np.float32)
    flat[:, :width] = data
    x, y = samples.xy[:, 0], samples.xy[:, 1]
    for j, name in enumerate(names):
        if name in chosen:
            image = texel.samples_to_image(flat[:, 4 * j : 4 * j + 4], samples)
            flat[:, 4 * j : 4 * j + 4] = encode_target(image, samples.coverage, dilation).decode()[
                y, x
            ]
    return flat[:, :width]


def stored_transfer(
    transfer: ArrayLike,
    samples: texel.TexelSamples,
    names: Sequence[str],
    chosen: Sequence[str],
    dilation: int,
) -> NDArray[np.float32]:
    """The texel transfer ``(T, C, n²)`` a run time reads when the ``chosen`` of its targets
    ``names`` are BC3 (:func:`stored_channels` of the flat coefficients ``c·n² + i``, packed
    as :func:`~sushi_prt.surface.texel.pack_channels` packs them). Without chosen targets,
    ``transfer`` itself."""
    data = np.asarray(transfer, dtype=np.float32)
    flat = stored_channels(data.reshape(len(data), -1), samples, names, chosen, dilation)
    return flat.reshape(data.shape)


def stored_weights(
    compressed: Compressed,
    samples: texel.TexelSamples,
    names: Sequence[str],
    chosen: Sequence[str],
    dilation: int,
) -> Compressed:
    """A CPCA texel set (:class:`~sushi_prt.runtime.cpca.Compressed`, weights ``(T, r)`` in
    the texel order of ``samples``) as a run time reads it when the ``chosen`` of its weight
    targets ``names`` are BC3: the weights of :func:`stored_channels` (target ``j`` = weights
    ``4j .. 4j + 3``, as :func:`~sushi_prt.runtime.cpca.weight_images` lays them out), cluster
    ids and tables unchanged (:func:`with_weights`). Without chosen targets, ``compressed``."""
    if not chosen:
        return compressed
    weights = stored_channels(compressed.weights, samples, names, chosen, dilation)
    return with_weights(compressed, weights)


def with_weights(compressed: Compressed, weights: ArrayLike) -> Compressed:
    """``compressed`` with BC3-read ``weights (N, r)``: they are no longer snorm codes, so the
    result stores float32 weights (``weight_bits`` 32: its ``codes`` are ``weights``; tables,
    clusters and ``normalized`` unchanged, the BC3 decode stays within each channel's range)."""
    data = np.ascontiguousarray(weights, dtype=np.float32)
    if data.shape != compressed.weights.shape:
        raise InputError(
            f"weights must be {compressed.weights.shape}, got {data.shape}", field="weights"
        )
    return dataclasses.replace(compressed, weights=data, weight_bits=32)


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


def _fill_dont_care(unit: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Texels outside ``valid`` take the mean of their 4×4 block's valid texels."""
    if valid.all():
        return unit
    height, width = valid.shape
    ph, pw = _padded(height), _padded(width)
    u = np.zeros((ph, pw, 4))
    m = np.zeros((ph, pw))
    u[:height, :width], m[:height, :width] = unit, valid
    ub = u.reshape(ph // 4, 4, pw // 4, 4, 4)
    mb = m.reshape(ph // 4, 4, pw // 4, 4)
    count = mb.sum(axis=(1, 3))
    total = (ub * mb[..., None]).sum(axis=(1, 3))
    mean = np.divide(total, count[..., None], out=np.zeros_like(total), where=count[..., None] > 0)
    fill = np.repeat(np.repeat(mean, 4, axis=0), 4, axis=1)[:height, :width]
    has_valid = np.repeat(np.repeat(count > 0, 4, axis=0), 4, axis=1)[:height, :width]
    replace = ~valid & has_valid
    out = unit.copy()
    out[replace] = fill[replace]
    return out


def _rgb565(c: np.ndarray) -> np.ndarray:
    r, g, b = (c >> 11) & 31, (c >> 5) & 63, c & 31
    return np.stack([(r << 3) | (r >> 2), (g << 2) | (g >> 4), (b << 3) | (b >> 2)], axis=1)


def _padded(n: int) -> int:
    return max(4, (n + 3) // 4 * 4)


def _linear_size(width: int, height: int) -> int:
    return max(1, (width + 3) // 4) * max(1, (height + 3) // 4) * BLOCK_BYTES


def _check_length(blocks: bytes, width: int, height: int) -> None:
    if width < 1 or height < 1:
        raise InputError(f"a BC3 texture needs width, height >= 1, got {width}x{height}")
    if len(blocks) != _linear_size(width, height):
        raise InputError(
            f"{width}x{height} BC3 needs {_linear_size(width, height)} bytes, got {len(blocks)}"
        )
