"""The fixed-point rules of docs/bundle-format.md section 4, as numpy functions.

Owns: the one rounding rule (round half up on every right shift), int16 saturation,
quantizing reals to codes and back, and choosing power-of-two formats (`frac_bits`).
Must not: import torch, or know about layers or files (that is `golden` and `bundle`).
Every other implementation (C kernel, RTL) is checked against these functions.
"""

from __future__ import annotations

import math

import numpy as np

from uav.errors import InputError

INT16_MIN = -32768
INT16_MAX = 32767
INT32_MIN = -(2**31)
INT32_MAX = 2**31 - 1
MAX_SHIFT = 62  # shift + leaky_shift <= 62 keeps v + 2^(n-1) inside int64
FRAC_MIN, FRAC_MAX = -32, 48  # allowed frac_bits of values
WEIGHT_FRAC_MAX = 30  # largest frac_bits export gives a weight tensor


def rshift(v: np.ndarray, n) -> np.ndarray:
    """Round-half-up right shift: floor((v + 2^(n-1)) / 2^n) for n >= 1, v for n == 0.

    v: integer array (int64 in the golden model); n: int or integer array broadcastable to v,
    every element in [0, MAX_SHIFT]. numpy's >> on signed ints is an arithmetic shift
    (floor division by 2^n), which is what the rule needs.
    """
    v = np.asarray(v, dtype=np.int64)
    if isinstance(n, (int, np.integer)):  # the common case: one shift for the whole tensor
        n = int(n)
        if not 0 <= n <= MAX_SHIFT:
            raise InputError(f"shift must lie in [0, {MAX_SHIFT}], got {n}")
        return v.copy() if n == 0 else (v + (1 << (n - 1))) >> n
    n = np.asarray(n, dtype=np.int64)
    if np.any(n < 0) or np.any(n > MAX_SHIFT):
        raise InputError(f"shift must lie in [0, {MAX_SHIFT}], got {n.min()}..{n.max()}")
    half = np.where(n > 0, np.left_shift(np.int64(1), np.maximum(n - 1, 0)), 0)
    return np.right_shift(v + half, n)


def sat16(v: np.ndarray) -> np.ndarray:
    """Saturate integers to int16 (no wrap-around); returns int64 codes in [-32768, 32767]."""
    v = np.asarray(v, dtype=np.int64)
    return np.minimum(np.maximum(v, INT16_MIN), INT16_MAX)


def saturation_count(v: np.ndarray) -> int:
    """How many elements of the exact integers `v` lie outside int16 (would be clipped)."""
    v = np.asarray(v)
    if v.size == 0:
        return 0
    if v.min() >= INT16_MIN and v.max() <= INT16_MAX:  # the usual case, two cheap reductions
        return 0
    return int(np.count_nonzero((v < INT16_MIN) | (v > INT16_MAX)))


def quantize(x: np.ndarray, frac_bits: int, bits: int = 16) -> tuple[np.ndarray, int]:
    """Reals -> two's-complement codes with `frac_bits`: sat(floor(x * 2^f + 1/2)).

    Returns (codes as int16 or int32 per `bits`, number of saturated elements).
    Raises InputError on NaN/inf. Multiplying by 2^f is exact in double precision.
    """
    x = np.asarray(x, dtype=np.float64)
    if not np.all(np.isfinite(x)):
        raise InputError("cannot quantize NaN or infinite values")
    lo, hi = (INT16_MIN, INT16_MAX) if bits == 16 else (INT32_MIN, INT32_MAX)
    scaled = np.floor(np.ldexp(x, int(frac_bits)) + 0.5)
    n_sat = int(np.count_nonzero((scaled < lo) | (scaled > hi)))
    codes = np.clip(scaled, lo, hi)
    return codes.astype(np.int16 if bits == 16 else np.int32), n_sat


def dequantize(q: np.ndarray, frac_bits: int) -> np.ndarray:
    """Codes -> reals: q * 2^-frac_bits (float64)."""
    return np.ldexp(np.asarray(q, dtype=np.float64), -int(frac_bits))


def frac_bits_for(max_abs: float, headroom: float = 1.0, limit: int = INT16_MAX,
                  lo: int = FRAC_MIN, hi: int = FRAC_MAX) -> int:
    """Largest f in [lo, hi] with headroom * max_abs * 2^f <= limit (power-of-two format).

    max_abs == 0 (a value that never moves) gets `hi`. The caller caps f further where the
    arithmetic needs it (shift >= 0).
    """
    if not math.isfinite(max_abs) or max_abs < 0:
        raise InputError(f"range must be a finite non-negative number, got {max_abs}")
    m = float(max_abs) * float(headroom)
    if m == 0.0:
        return hi
    f = math.floor(math.log2(limit / m))
    while f > lo and m * 2.0**f > limit:  # guard log2 rounding
        f -= 1
    while f < hi and m * 2.0 ** (f + 1) <= limit:
        f += 1
    return int(min(max(f, lo), hi))


def weight_frac_bits(w: np.ndarray, hi: int = WEIGHT_FRAC_MAX) -> int:
    """Largest f <= hi with round-half-up(max|w| * 2^f) <= 32767 (ties to the larger code)."""
    m = float(np.max(np.abs(w))) if np.size(w) else 0.0
    f = frac_bits_for(m, 1.0, INT16_MAX, lo=-64, hi=hi)
    # frac_bits_for guarantees m*2^f <= 32767; rounding can still produce 32768 only if
    # m*2^f > 32767.5, which it guarantees against; keep the check explicit anyway.
    while f > -64 and math.floor(m * 2.0**f + 0.5) > INT16_MAX:
        f -= 1
    return f
