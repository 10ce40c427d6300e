"""Pens: how ink looks on a page, and the normalization that makes every pen look alike.

Owns: a bit-parallel Zhang-Suen thinning (ink -> one-pixel skeleton), re-stroking a skeleton with a
pen of a chosen width (constant, or pressure-like: a smooth random width field), the random
pen of training (width from hairline to about 20 % of the letter height, pressure, blur, ink
bleed, binarization, elastic distortion, slant), the slant estimate (the shear that makes
the column profile sharpest) and `normalize_ink`, the recognition-time normalization of a
word image (slant removed, strokes thinned and redrawn with the canonical pen of
CANONICAL_PEN px), applied alike to training glyphs and to every recognized image.

Must not: import any UAV package or torch. Images are (H, W) float32 arrays in [0, 1], ink = high.
"""

from __future__ import annotations

import functools

import numpy as np
from PIL import Image
from scipy import ndimage

CANONICAL_PEN = 2.4  # px at 28 px height: the pen every image is redrawn with before recognition
MAX_SLANT = 0.6  # largest shear |dx/dy| the slant estimate considers
SLANT_STEPS = 13  # shears tried between -MAX_SLANT and +MAX_SLANT
MIN_SLANT = 0.1  # a smaller estimated shear is left alone


def _add3(x: int, y: int, z: int) -> tuple[int, int]:
    """A full adder on bit planes: (sum, carry) of three one-bit numbers per bit position."""
    t = x ^ y
    return t ^ z, (x & y) | (z & t)


def thin(mask: np.ndarray) -> np.ndarray:
    """Zhang-Suen thinning of a boolean mask (H, W) to a one-pixel-wide skeleton (bool).

    Bit-parallel: the padded image is one Python integer, column after column (H + 2 bits per
    column), so a pixel's eight neighbours are the image shifted by 1 and H + 2 bits, and each
    sub-iteration decides every pixel at once with a few dozen integer operations: the
    neighbour count B (2 <= B <= 6) from bit-plane adders, exactly one 0 -> 1 transition around
    the ring, and the sub-iteration's two products. Sub-iterations alternate until two in a row
    delete nothing. The same skeleton as the textbook sub-iterations over the whole image (tested).
    """
    mask = np.asarray(mask, dtype=bool)
    a, col = _to_bits(mask, 1)
    idle, step = 0, 0
    while idle < 2:  # until a whole iteration (both sub-iterations) deletes nothing
        p2, p6 = a << 1, a >> 1  # north, south (bit r + 1 of a column is row r)
        p4, p8 = a >> col, a << col  # east, west
        p3, p5, p9, p7 = p4 << 1, p4 >> 1, p8 << 1, p8 >> 1  # north-east, south-east, north-west, south-west
        s1, c1 = _add3(p2, p3, p4)
        s2, c2 = _add3(p5, p6, p7)
        b0, c4 = _add3(s1, s2, p8 ^ p9)
        t, c5 = _add3(c1, c2, p8 & p9)
        b1, c6 = t ^ c4, t & c4
        b2, b3 = c5 ^ c6, c5 & c6  # B = b0 + 2 b1 + 4 b2 + 8 b3
        count_ok = (b1 | b2 | b3) & ~(b3 | (b2 & b1 & b0))
        ring = (p2, p3, p4, p5, p6, p7, p8, p9, p2)
        once = twice = 0
        for k in range(8):  # 0 -> 1 transitions p2 -> p3 -> ... -> p9 -> p2
            up = ring[k + 1] & ~ring[k]
            twice |= once & up
            once |= up
        products = (p4 & p6 & (p2 | p8)) if step == 0 else (p2 & p8 & (p4 | p6))
        kill = a & count_ok & once & ~twice & ~products
        if kill:
            a &= ~kill
            idle = 0
        else:
            idle += 1
        step ^= 1
    return _from_bits(a, mask.shape, 1)


DISC_MAX_REACH = 4.5  # px: a constant pen up to this reach (radius + 0.5) is drawn from its disc of offsets


@functools.lru_cache(maxsize=16)
def _disc(reach: float) -> tuple[tuple[float, tuple[tuple[int, int], ...]], ...]:
    """The pixel offsets nearer than `reach` px, grouped by distance: ((reach - d clipped to 1, offsets), ...)."""
    k = int(np.ceil(reach))
    groups: dict[float, list[tuple[int, int]]] = {}
    for dy in range(-k, k + 1):
        for dx in range(-k, k + 1):
            d = float(np.sqrt(np.float64(dy * dy + dx * dx)))
            if d < reach:
                groups.setdefault(d, []).append((dy, dx))
    return tuple((min(reach - d, 1.0), tuple(v)) for d, v in sorted(groups.items()))


def _to_bits(img: np.ndarray, pad: int) -> tuple[int, int]:
    """A boolean image (H, W) as one Python integer, column after column, with `pad` zero rows and
    columns around it: bit (x + pad) * (H + 2 pad) + y + pad is pixel (y, x). Returns (bits, column length)."""
    h, w = img.shape
    col = h + 2 * pad
    buf = np.zeros((w + 2 * pad, col), np.uint8)
    buf[pad: pad + w, pad: pad + h] = img.T
    return int.from_bytes(np.packbits(buf.reshape(-1), bitorder="little").tobytes(), "little"), col


def _from_bits(bits: int, shape: tuple[int, int], pad: int) -> np.ndarray:
    """The inverse of _to_bits: the boolean image (H, W)."""
    h, w = shape
    col = h + 2 * pad
    n = (w + 2 * pad) * col
    flat = np.unpackbits(np.frombuffer(bits.to_bytes((n + 7) // 8, "little"), np.uint8), bitorder="little")[:n]
    return flat.reshape(w + 2 * pad, col)[pad: pad + w, pad: pad + h].T.astype(bool)


def _restroke_disc(skeleton: np.ndarray, reach: float) -> np.ndarray:
    """clip(reach - d, 0, 1), d = distance to the nearest skeleton pixel, from the offsets nearer than
    reach: each pixel takes the value of the nearest offset group that holds a skeleton pixel. The
    skeleton is one integer (_to_bits), so an offset is a shift and a group the OR of its shifts."""
    k = int(np.ceil(reach))
    a, col = _to_bits(skeleton, k)
    out = np.zeros(skeleton.shape)
    covered, level, value = 0, 0, None
    for v, offsets in _disc(reach):  # nearest first; the values do not increase
        if v != value:
            if level:
                out[_from_bits(level, skeleton.shape, k)] = value
            value, level = v, 0
        hit = 0
        for dy, dx in offsets:
            off = dy + dx * col  # pixel (y, x) reads the skeleton at (y + dy, x + dx)
            hit |= a >> off if off >= 0 else a << -off
        level |= hit & ~covered
        covered |= hit
    if level:
        out[_from_bits(level, skeleton.shape, k)] = value
    return out.astype(np.float32)


def restroke(skeleton: np.ndarray, radius: float | np.ndarray) -> np.ndarray:
    """Draw a skeleton with a round pen of `radius` px (a number or a per-pixel field), anti-aliased."""
    if not skeleton.any():
        return np.zeros(skeleton.shape, np.float32)
    if np.ndim(radius) == 0 and 0 < radius + 0.5 <= DISC_MAX_REACH:  # the same values as below, faster
        return _restroke_disc(np.asarray(skeleton, bool), float(radius) + 0.5)
    d, (iy, ix) = ndimage.distance_transform_edt(~skeleton, return_indices=True)
    r = radius[iy, ix] if np.ndim(radius) == 2 else radius  # the pen width at the nearest skeleton pixel
    return np.clip(r + 0.5 - d, 0.0, 1.0).astype(np.float32)


def _resize(img: np.ndarray, h: int, w: int) -> np.ndarray:
    return np.asarray(Image.fromarray(np.asarray(img, np.float32)).resize((max(1, w), max(1, h)), Image.BILINEAR),
                      dtype=np.float32)


def skeleton_at(img: np.ndarray, scale: float, level: float = 0.35) -> np.ndarray:
    """Skeleton of an ink image resized by `scale` (bilinear), ink = above level * max."""
    h, w = img.shape
    big = _resize(img, int(round(h * scale)), int(round(w * scale))) if scale != 1 else np.asarray(img, np.float32)
    m = big.max()
    if m <= 0:
        return np.zeros(big.shape, bool)
    return thin(big > level * m)


def shear(img: np.ndarray, s: float) -> np.ndarray:
    """Shear x by s * (centre - y): adds a slant s (dx per unit of height, top to the right);
    shear(img, -estimate_slant(img)) removes the slant."""
    h, w = img.shape
    pad = int(np.ceil(abs(s) * h / 2)) + 1
    src = np.pad(img, ((0, 0), (pad, pad)))
    coords = np.empty((2, h, w + 2 * pad))  # the rows, and the columns shifted by each row's s * (centre - y)
    y = np.arange(h, dtype=np.float64)
    coords[0] = y[:, None]
    np.subtract(np.arange(w + 2 * pad, dtype=np.float64)[None, :], (s * (h / 2.0 - y))[:, None], out=coords[1])
    out = ndimage.map_coordinates(src, coords, order=1, mode="constant")
    cols = np.flatnonzero(out.max(axis=0) > 0.05)
    return out[:, cols[0]: cols[-1] + 1].astype(np.float32) if cols.size else out.astype(np.float32)


def estimate_slant(img: np.ndarray) -> float:
    """Slant (dx per unit of height, top to the right): the shear whose column profile is sharpest."""
    ys, xs = np.nonzero(img > 0.3)
    if xs.size < 4:
        return 0.0
    v = img[ys, xs]
    h = img.shape[0]
    best, best_s = -1.0, 0.0
    for s in np.linspace(-MAX_SLANT, MAX_SLANT, SLANT_STEPS):
        x = np.round(xs - s * (h / 2.0 - ys)).astype(np.int64)
        prof = np.bincount(x - x.min(), weights=v)
        score = float((prof ** 2).sum()) - (1e-3 * abs(s))  # ties go to the smaller shear
        if score > best:
            best, best_s = score, float(s)
    return best_s


def normalize_ink(img: np.ndarray, deslant: bool = True, pen: float = CANONICAL_PEN) -> np.ndarray:
    """The recognition-time normalization of an ink image (28 px high, any width).

    Removes the slant (when deslant and the estimate is at least MIN_SLANT), then thins the
    strokes at twice the resolution and redraws them with a round pen `pen` px wide, so a
    hairline, a marker and a blotted fountain pen all reach the recognizer as the same line.
    """
    img = np.asarray(img, np.float32)
    if deslant:
        s = estimate_slant(img)
        if abs(s) >= MIN_SLANT:
            img = shear(img, -s)
    h, w = img.shape
    skel = skeleton_at(img, 2.0)
    out = restroke(skel, pen)  # at 2x: radius = pen / 2 * 2
    return np.clip(_resize(out, h, w), 0.0, 1.0)


def _smooth_field(shape: tuple[int, int], rng: np.random.Generator, sigma: float) -> np.ndarray:
    f = ndimage.gaussian_filter(rng.standard_normal(shape), sigma)
    return f / max(float(f.std()), 1e-9)


def random_pen_width(rng: np.random.Generator, height: int = 28) -> float:
    """A pen width (px at `height`), log-uniform from a hairline (0.6 px) to 20 % of the height."""
    return float(np.exp(rng.uniform(np.log(0.6), np.log(0.2 * height))))


def random_pen(img: np.ndarray, rng: np.random.Generator, height: int = 28, width: float | None = None,
               geometric: bool = True) -> np.ndarray:
    """Redraw an ink image (a letter or a word, any resolution) as a random pen would, `height` px high.

    The pen: `width` px (default: random_pen_width), pressure-like
    variation (a smooth random width field, up to +-45 %), then with some probability
    blur, ink bleed, binarization; with geometric, elastic distortion and a slant come first.
    """
    img = np.asarray(img, np.float32)
    h, w = img.shape
    hi = 2 * height
    f = hi / h
    img = _resize(img, hi, int(round(w * f)))
    if geometric and rng.random() < 0.7:
        img = shear(img, float(rng.uniform(-0.4, 0.4)))
    if geometric and rng.random() < 0.6:
        img = np.pad(img, 4)
        hh, ww = img.shape
        a, sig = float(rng.uniform(1.0, 4.0)), 6.0
        dx = ndimage.gaussian_filter(rng.uniform(-1, 1, (hh, ww)), sig) * a * sig
        dy = ndimage.gaussian_filter(rng.uniform(-1, 1, (hh, ww)), sig) * a * sig
        yy, xx = np.mgrid[0:hh, 0:ww]
        img = ndimage.map_coordinates(img, [yy + dy, xx + dx], order=1, mode="constant").astype(np.float32)
    skel = thin(img > 0.35 * max(float(img.max()), 1e-6))
    width = random_pen_width(rng, height) if width is None else width  # px at `height`
    r = np.full(skel.shape, width, np.float64)  # radius at 2x resolution = width
    if rng.random() < 0.5:
        r = r * np.exp(float(rng.uniform(0.1, 0.45)) * np.clip(_smooth_field(skel.shape, rng, 8.0), -2, 2))
    ink = restroke(skel, np.maximum(r, 0.3))
    if rng.random() < 0.3:  # ink bleed: the ink spreads into the paper
        ink = np.clip(ndimage.gaussian_filter(ink, float(rng.uniform(1.0, 2.5))) * float(rng.uniform(1.5, 2.5)), 0, 1)
    if rng.random() < 0.3:
        ink = ndimage.gaussian_filter(ink, float(rng.uniform(0.5, 2.0)))
    rows = np.flatnonzero(ink.max(axis=1) > 0.05)
    cols = np.flatnonzero(ink.max(axis=0) > 0.05)
    if rows.size == 0:
        return np.zeros((height, 1), np.float32)
    ink = ink[rows[0]: rows[-1] + 1, cols[0]: cols[-1] + 1]
    ih, iw = ink.shape
    out = _resize(ink, height, int(round(iw * height / ih)))
    if rng.random() < 0.25:  # binarized scan
        out = (out > float(rng.uniform(0.3, 0.6)) * max(float(out.max()), 1e-6)).astype(np.float32)
    return np.clip(out, 0.0, 1.0)
