"""The rounding rule and saturation on hand-computed cases and against exact rational math."""

import math
from fractions import Fraction

import numpy as np
import pytest

from export.fixedpoint import dequantize, frac_bits_for, quantize, rshift, sat16, saturation_count, weight_frac_bits
from export.golden import post_process
from uav.errors import InputError


@pytest.mark.parametrize("v,n,expect", [
    (5, 1, 3), (-5, 1, -2), (-6, 2, -1), (-7, 2, -2), (6, 2, 2), (-1, 5, 0),  # docs/bundle-format.md 4.1
    (7, 0, 7), (-7, 0, -7), (1, 1, 1), (-1, 1, 0), (-3, 1, -1), (3, 1, 2),    # ties go toward +inf
    (2**40 + 2**19, 20, 2**20 + 1), (-(2**40) - 2**19, 20, -(2**20)),
])
def test_rshift_hand_cases(v, n, expect):
    assert int(rshift(np.int64(v), n)) == expect


def test_rshift_equals_exact_round_half_up():
    rng = np.random.default_rng(0)
    v = rng.integers(-(2**45), 2**45, 2000)
    n = rng.integers(0, 30, 2000)
    got = rshift(v, n)
    for vi, ni, gi in zip(v[:400], n[:400], got[:400]):
        exact = math.floor(Fraction(int(vi), 2 ** int(ni)) + Fraction(1, 2)) if ni else int(vi)
        assert gi == exact
    # vectorised identity: floor((v + 2^(n-1)) / 2^n) == floor division in Python ints
    ref = [(int(a) + (1 << (int(b) - 1))) // (1 << int(b)) if b else int(a) for a, b in zip(v, n)]
    assert np.array_equal(got, np.array(ref))


def test_rshift_rejects_bad_shift():
    with pytest.raises(InputError, match="shift"):
        rshift(np.int64(1), -1)
    with pytest.raises(InputError, match="shift"):
        rshift(np.int64(1), 63)


def test_sat16_and_count():
    v = np.array([-(2**40), -32769, -32768, 0, 32767, 32768, 2**40])
    assert sat16(v).tolist() == [-32768, -32768, -32768, 0, 32767, 32767, 32767]
    assert saturation_count(v) == 4


def test_quantize_rounds_half_up_and_saturates():
    q, n = quantize(np.array([0.5, -0.5, 1.5, -1.5, 0.25, 1e9, -1e9]) / 8, 3)  # x * 2^3
    assert q.tolist() == [1, 0, 2, -1, 0, 32767, -32768]
    assert n == 2
    assert np.array_equal(dequantize(np.array([3, -4]), 2), [0.75, -1.0])
    with pytest.raises(InputError, match="NaN"):
        quantize(np.array([np.nan]), 4)


def test_frac_bits_choice_is_the_largest_that_fits():
    for m in (1e-3, 0.3, 1.0, 3.999, 4.0, 10.0, 1234.5, 40000.0):
        f = frac_bits_for(m)
        assert m * 2.0**f <= 32767 < m * 2.0 ** (f + 1)
    w = np.array([0.9999, -0.5])
    f = weight_frac_bits(w)
    assert f == 15 and quantize(w, f)[1] == 0
    assert weight_frac_bits(np.array([1.0])) == 14  # 1.0 * 2^15 = 32768 does not fit


def test_post_process_order_shift_then_relu_then_saturate():
    acc = np.array([-(2**20), -3, -2, -1, 0, 1, 2, 3, 2**40], dtype=np.int64)
    y, n = post_process(acc, 1, "none")
    assert y.tolist() == [-32768, -1, -1, 0, 0, 1, 1, 2, 32767] and n == 2  # -2^19 and 2^39 saturate
    y, n = post_process(acc, 1, "relu")
    assert y.tolist() == [0, 0, 0, 0, 0, 1, 1, 2, 32767] and n == 1
    # LeakyReLU 2^-3: negative accumulators take one shift of 1 + 3 bits (a single rounding)
    y, n = post_process(np.array([-80, -72, -4, 5], dtype=np.int64), 1, "leaky_relu", 3)
    assert y.tolist() == [-5, -4, 0, 3]  # -80/16 = -5; -72/16 = -4.5 -> -4 (half up); -0.25 -> 0
    assert n == 0
    y, n = post_process(np.array([-(2**40)], dtype=np.int64), 0, "leaky_relu", 2)
    assert y.tolist() == [-32768] and n == 1
