"""Batched array helpers shared by the float reference and the golden integer model.

Owns: 3-D patch extraction (im2col) with zero padding (symmetric or not) and 3-D max / sum
pooling windows, on arrays
with a leading batch axis. The helpers move data only; they never round or add, so the
float and the integer models use the very same index arithmetic (docs/bundle-format.md 4.3-4.4).
Must not: import torch.
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from uav.errors import InputError

LUT_FUNCTIONS = ("sigmoid", "tanh")


def pads(padding) -> tuple[tuple, tuple]:
    """(begin, end) zero padding per axis from three ints (symmetric) or six (D, H, W begin,
    then D, H, W end: the asymmetric form of docs/bundle-format.md 4.3)."""
    p = [int(v) for v in padding]
    if len(p) == 3:
        return tuple(p), tuple(p)
    if len(p) == 6:
        return tuple(p[:3]), tuple(p[3:])
    raise InputError(f"padding must be three or six ints, got {padding!r}")


def conv3d_out_shape(in_shape, kernel, stride, padding) -> tuple[int, int, int]:
    """Spatial output size floor((n + p_begin + p_end - k) / s) + 1 per axis; InputError if < 1."""
    out = []
    for n, k, s, pb, pe in zip(in_shape, kernel, stride, *pads(padding)):
        o = (n + pb + pe - k) // s + 1
        if o < 1:
            raise InputError(f"conv3d window {tuple(kernel)} does not fit input {tuple(in_shape)} "
                             f"with padding {tuple(padding)}")
        out.append(o)
    return tuple(out)


def pool3d_out_shape(in_shape, kernel, stride, ceil_mode: bool = False) -> tuple[int, int, int]:
    """Spatial output size per axis (no padding); InputError if < 1.

    floor mode: floor((n - k) / s) + 1. ceil mode: ceil((n - k) / s) + 1, minus one if the
    last window would start at or past the end (torch's rule), so every window starts inside.
    """
    out = []
    for n, k, s in zip(in_shape, kernel, stride):
        if ceil_mode:
            o = -(-(n - k) // s) + 1
            if (o - 1) * s >= n:
                o -= 1
        else:
            o = (n - k) // s + 1
        if o < 1 or k > n:
            raise InputError(f"maxpool3d window {tuple(kernel)} does not fit input {tuple(in_shape)}")
        out.append(o)
    return tuple(out)


def im2col3d(x: np.ndarray, kernel, stride, padding) -> np.ndarray:
    """Patches of x (B, C, D, H, W) -> (B, OD, OH, OW, C*KD*KH*KW), zero padded.

    The last axis is ordered (c, i, j, l) in C order, matching a weight of shape
    (M, C, KD, KH, KW) reshaped to (M, C*KD*KH*KW).
    """
    begin, end = pads(padding)
    if any(begin) or any(end):
        x = np.pad(x, ((0, 0), (0, 0)) + tuple(zip(begin, end)))
    win = sliding_window_view(x, tuple(kernel), axis=(2, 3, 4))  # (B, C, D', H', W', KD, KH, KW)
    sd, sh, sw = stride
    win = win[:, :, ::sd, ::sh, ::sw]
    b, c, od, oh, ow = win.shape[:5]
    win = np.moveaxis(win, 1, 4)  # (B, OD, OH, OW, C, KD, KH, KW)
    return win.reshape(b, od, oh, ow, -1)


def maxpool3d(x: np.ndarray, kernel, stride, ceil_mode: bool = False) -> np.ndarray:
    """Max over windows of x (B, C, D, H, W) -> (B, C, OD, OH, OW), no padding.

    In ceil mode the last windows may run past the edge; they take the max over the elements
    inside (implemented by padding with the dtype's lowest value, which never wins since each
    window holds at least one real element).
    """
    out_sp = pool3d_out_shape(x.shape[2:], kernel, stride, ceil_mode)
    if ceil_mode:
        pad = [max(0, (o - 1) * s + k - n) for o, s, k, n in zip(out_sp, stride, kernel, x.shape[2:])]
        if any(pad):
            low = -np.inf if np.issubdtype(x.dtype, np.floating) else np.iinfo(x.dtype).min
            x = np.pad(x, ((0, 0), (0, 0), (0, pad[0]), (0, pad[1]), (0, pad[2])), constant_values=low)
    win = sliding_window_view(x, tuple(kernel), axis=(2, 3, 4))
    sd, sh, sw = stride
    win = win[:, :, ::sd, ::sh, ::sw][:, :, :out_sp[0], :out_sp[1], :out_sp[2]]
    return win.max(axis=(5, 6, 7))


def sumpool3d(x: np.ndarray, kernel, stride) -> np.ndarray:
    """Sum over windows of x (B, C, D, H, W) -> (B, C, OD, OH, OW), no padding, floor mode.

    Integer inputs are summed exactly in int64 (the golden model's average pool), floats in float64.
    """
    out_sp = pool3d_out_shape(x.shape[2:], kernel, stride, False)
    x = x.astype(np.float64 if np.issubdtype(x.dtype, np.floating) else np.int64)
    win = sliding_window_view(x, tuple(kernel), axis=(2, 3, 4))
    sd, sh, sw = stride
    win = win[:, :, ::sd, ::sh, ::sw][:, :, :out_sp[0], :out_sp[1], :out_sp[2]]
    return win.sum(axis=(5, 6, 7))


def activate(y: np.ndarray, activation: str, slope: float, lo: float = 0.0, hi: float = np.inf) -> np.ndarray:
    """The float activation a conv3d/dense/add layer applies to its sum."""
    if activation == "relu":
        return np.maximum(y, 0.0)
    if activation == "leaky_relu":
        return np.where(y >= 0, y, y * slope)
    if activation == "clip":
        return np.clip(y, lo, hi)
    return y


def lut_function(name: str):
    """The float function of a `lut` node (numpy, elementwise)."""
    if name == "sigmoid":
        return lambda x: 0.5 * (1.0 + np.tanh(0.5 * np.asarray(x, dtype=np.float64)))  # overflow-free
    if name == "tanh":
        return np.tanh
    raise InputError(f"lookup-table function {name!r} is not one of {LUT_FUNCTIONS}")
