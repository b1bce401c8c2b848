"""Owen-scrambled Sobol points in two dimensions, as Dr.Jit expressions (for kernels).

The first two dimensions of Sobol's sequence are a (0, 2)-sequence in base 2: every prefix of
2^m points, and every aligned block of 2^m points, has exactly one point in each elementary
interval [a/2^j, (a+1)/2^j) × [b/2^(m−j), (b+1)/2^(m−j)). A *nested uniform scramble* (Owen
1995) permutes the binary digits of each coordinate, each digit's flip depending only on the
digits above it; it keeps that stratification exactly, makes each point uniform on [0, 1)², and
with independent seeds gives independent randomisations of the same net — the replicates whose
spread estimates a Monte Carlo estimator's variance. The scramble is Burley's hash-based one
(the Laine–Karras permutation of the bit-reversed value with his constants): an approximation
of a fully random nested scramble that is exactly nested (so the stratification holds bit for
bit) and costs a handful of integer operations.

Public names: :func:`owen_sobol_2d` (the unit square, float), :func:`owen_sobol_2d_u32` (the
same points as 32-bit fixed point, for exact tests), :func:`scramble_seeds`.

References: A. B. Owen, "Randomly permuted (t,m,s)-nets and (t,s)-sequences", 1995;
S. Laine and T. Karras, "Stratified sampling for stochastic transparency", 2011;
B. Burley, "Practical Hash-based Owen Scrambling", JCGT 9(4), 2020.
"""

from __future__ import annotations

from typing import Any

from sushi_prt.base.backend import mitsuba

mi = mitsuba()  # sushi-prt's variant

import drjit as dr  # noqa: E402  (configured by the line above)

__all__ = ["owen_sobol_2d", "owen_sobol_2d_u32", "scramble_seeds"]

_TWO_M24 = 1.0 / 16777216.0  # 2^-24: the float keeps the top 24 bits


def owen_sobol_2d(index: Any, seed0: Any, seed1: Any) -> tuple[Any, Any]:
    """Point ``index`` (``UInt32``) of the Sobol (0, 2)-sequence, each coordinate scrambled
    with its own seed (``UInt32``, per lane): two ``Float`` arrays in [0, 1), the top 24 bits
    of :func:`owen_sobol_2d_u32` (so in [0, 1 − 2^-24])."""
    x, y = owen_sobol_2d_u32(index, seed0, seed1)
    return mi.Float(x >> 8) * _TWO_M24, mi.Float(y >> 8) * _TWO_M24


def owen_sobol_2d_u32(index: Any, seed0: Any, seed1: Any) -> tuple[Any, Any]:
    """As :func:`owen_sobol_2d`, as 32-bit fixed-point ``UInt32`` (value / 2^32)."""
    # dim 0 is the van der Corput sequence brev(i); scrambling brev's it first, so the
    # reversed-domain value is the index itself. dim 1 is built reversed directly.
    x = dr.brev(_laine_karras(index, seed0))
    y = dr.brev(_laine_karras(_sobol1_reversed(index), seed1))
    return x, y


def scramble_seeds(point_seed: Any, key: Any, replicate: Any) -> tuple[Any, Any]:
    """Two scramble seeds (dims 0 and 1, ``UInt32``) of replicate ``replicate`` (int or
    ``UInt32``) of a point, from its ``point_seed`` (``UInt32``, e.g. its id) and a 32-bit
    ``key`` (``UInt32``, opaque in kernels: seed and stream): TEA (:func:`mitsuba.sample_tea_32`,
    6 rounds) of the pair, so replicates and points are decorrelated."""
    salt = key + (replicate + 1) * _REPLICATE_SALT
    return mi.sample_tea_32(point_seed, salt, 6)


_REPLICATE_SALT = 0x632BE5AB


def _laine_karras(x: Any, seed: Any) -> Any:
    """Burley's Laine–Karras permutation: each output bit depends only on the input bits
    below it (a nested scramble of the bit-reversed value)."""
    x = x + seed
    x ^= x * 0x6C50B47C
    x ^= x * 0xB82F1E52
    x ^= x * 0xC7AFE638
    x ^= x * 0x8D22F6E6
    return x


def _direction_numbers() -> tuple[int, ...]:
    """Sobol's dimension 1 (primitive polynomial x + 1): v_0 = 2^31, v_(k+1) = v_k ^ v_k >> 1
    (the Pascal matrix mod 2), each bit-reversed."""
    v, out = 1 << 31, []
    for _ in range(32):
        out.append(int(f"{v:032b}"[::-1], 2))
        v ^= v >> 1
    return tuple(out)


_DIRECTIONS_REVERSED = _direction_numbers()


def _sobol1_reversed(index: Any) -> Any:
    """Bit-reversed Sobol dimension-1 value of ``index``: the XOR of the (reversed) direction
    numbers of its set bits."""
    out = index & 0
    for k, v in enumerate(_DIRECTIONS_REVERSED):
        bit = (index >> k) & 1
        out ^= (0 - bit) & v  # all ones where bit k is set
    return out
