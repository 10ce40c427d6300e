"""Batched array helpers shared by the float reference and the golden integer model.

Owns: 3-D patch extraction (im2col) with zero padding and 3-D max pooling windows, on arrays
with a leading batch axis. The helpers move data only; they never round or add, so the
float and the integer models use the very same index arithmetic (docs/bundle-format.md 4.3-4.4).
Must not: import torch.
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from uav.errors import InputError


def conv3d_out_shape(in_shape, kernel, stride, padding) -> tuple[int, int, int]:
    """Spatial output size floor((n + 2p - k) / s) + 1 per axis; InputError if < 1."""
    out = []
    for n, k, s, p in zip(in_shape, kernel, stride, padding):
        o = (n + 2 * p - k) // s + 1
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
    pd, ph, pw = padding
    if pd or ph or pw:
        x = np.pad(x, ((0, 0), (0, 0), (pd, pd), (ph, ph), (pw, pw)))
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
