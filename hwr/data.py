"""Character data: Chars74K strokes -> images, the writer split, augmentation, font glyphs.

Owns: locating and loading the read-only data in ../shared/data, rendering pen strokes to
grey images (ink = 1.0, background = 0.0, float32) at a chosen height and stroke thickness,
the canonical 28 x 28 normalization shared by training images and word crops (trim to the
ink box, fit the longer side into 20 px, centre of mass at the centre, as MNIST), the split
by sample index (train 0-31, validation 32-41, test 42-54: 32 / 10 / 13 per class), the
augmentations (slant, rotation, thickness, elastic distortion, neighbour fragments), and
optional glyphs from Debian handwriting fonts (training only, never test).

Must not: import any UAV package, or use font glyphs or test writers for anything but what
their split allows. Image arrays are (H, W) float32 in [0, 1]; pixel units throughout.
"""

from __future__ import annotations

import functools
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont
from scipy import ndimage

from hwr import ALPHABET
from hwr.errors import InputError

GLYPH_SIZE = 28  # px, the LeNet input side (§2.3.2)
GLYPH_BOX = 20  # px, the longer side of the ink box inside the 28 x 28 glyph
WORD_HEIGHT = 28  # px, height of synthetic word images (§2.3.1)
SAMPLES_PER_CLASS = 55
SPLITS = {"train": range(0, 32), "val": range(32, 42), "test": range(42, 55)}
"""Sample-index ranges per split: the index is the writer/drawing, so test writers are unseen."""

FONT_FILES = (
    # Debian handwriting fonts with lowercase glyphs (optional; missing files are skipped).
    "truetype/fifthhorseman/dkg.ttf",
    "truetype/fifthhorseman/dkgIt.ttf",
    "truetype/fifthhorseman/dkgBd.ttf",
    "truetype/breip/Breip.ttf",
    "truetype/femkeklaver/femkeklaver.ttf",
    "truetype/rufscript/Rufscript010.ttf",
    "truetype/kristi/Kristi.ttf",
    "truetype/klee/KleeOne-Regular.ttf",
    "truetype/klee/KleeOne-SemiBold.ttf",
    "opentype/dancingscript/DancingScript-Regular.otf",
    "opentype/dancingscript/DancingScript-Bold.otf",
    "opentype/kaushanscript/KaushanScript-Regular.otf",
    "opentype/comic-neue/ComicNeue-Regular.otf",
    "opentype/comic-neue/ComicNeue-Italic.otf",
    "opentype/comic-neue/ComicNeue-Light.otf",
    "opentype/comic-neue/ComicNeue-Bold.otf",
)
FONT_ROOT = Path("/usr/share/fonts")


def data_dir() -> Path:
    """The shared data folder: $EDGEFLIGHT_DATA if set, else <repo>/../shared/data."""
    env = os.environ.get("EDGEFLIGHT_DATA")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[1].parent / "shared" / "data"


@functools.lru_cache(maxsize=2)
def load_strokes(path: str | None = None) -> dict[str, list]:
    """Lowercase Chars74K pen strokes: {letter: [55 samples]}, sample = [stroke [[x, y], ...]].

    Coordinates are canvas pixels. Raises InputError when the file is missing or malformed.
    """
    p = Path(path) if path else data_dir() / "chars74k" / "char74k.json"
    if not p.is_file():
        raise InputError(f"Chars74K stroke file not found: {p} (set EDGEFLIGHT_DATA)")
    try:
        raw = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"Chars74K stroke file is not valid JSON: {p}: {exc}") from None
    if not isinstance(raw, dict):
        raise InputError(f"Chars74K stroke file is not a JSON object of letters: {p}")
    missing = [c for c in ALPHABET if not isinstance(raw.get(c), list) or len(raw[c]) != SAMPLES_PER_CLASS]
    if missing:
        raise InputError(f"Chars74K stroke file lacks 55 samples for: {''.join(missing)}")
    return {c: raw[c] for c in ALPHABET}


def default_words_path() -> Path:
    """The shipped dictionary, package data of hwr (words/corncob_lowercase.txt): found from any folder."""
    return Path(__file__).resolve().parent / "words" / "corncob_lowercase.txt"


def load_words(path: str | None = None) -> list[str]:
    """The dictionary: Mieliestronk's corncob list (shipped), lowercase a-z words only (drops 'cross-bun')."""
    p = Path(path) if path else default_words_path()
    if not p.is_file():
        raise InputError(f"word list not found: {p} (set EDGEFLIGHT_DATA)")
    letters = set(ALPHABET)
    words = []
    for line in p.read_text().splitlines():
        w = line.strip().lower()
        if w and set(w) <= letters:
            words.append(w)
    if not words:
        raise InputError(f"word list has no a-z words: {p}")
    return sorted(set(words))


def split_indices(split: str) -> range:
    """Sample indices (writers) of a split: 'train' (32), 'val' (10) or 'test' (13)."""
    if split not in SPLITS:
        raise InputError(f"unknown split {split!r}; expected one of {sorted(SPLITS)}")
    return SPLITS[split]


@dataclass(frozen=True)
class StrokeStyle:
    """How one rendering draws a sample (all defaults = the plain, undistorted rendering)."""

    thickness: float = 2.2  # px at the output height
    slant: float = 0.0  # x shear per unit of height (positive leans right)
    rotation: float = 0.0  # rad
    x_scale: float = 1.0  # horizontal stretch before fitting the height


def _transform_points(strokes: list, style: StrokeStyle) -> list[np.ndarray]:
    c, s = np.cos(style.rotation), np.sin(style.rotation)
    # y grows downwards in canvas pixels; shear leans the top to the right for slant > 0.
    m = np.array([[style.x_scale, -style.slant], [0.0, 1.0]]) @ np.array([[c, -s], [s, c]])
    return [np.asarray(st, dtype=np.float64).reshape(-1, 2) @ m.T for st in strokes if len(st)]


def render_strokes(strokes: list, height: int = WORD_HEIGHT, style: StrokeStyle = StrokeStyle(),
                   supersample: int = 4, max_width: int | None = None) -> np.ndarray:
    """Draw pen strokes as an ink image `height` px tall, aspect kept, cropped to the ink.

    strokes: list of strokes, each a list of [x, y] canvas points. Returns (height, W) float32
    in [0, 1]. The stroke is `style.thickness` px wide at the output resolution; drawing is
    supersampled and box-filtered down for anti-aliasing. With max_width, a letter that would
    be wider is drawn smaller (aspect kept) and centred vertically.
    """
    pts = _transform_points(strokes, style)
    if not pts:
        raise InputError("sample has no stroke points")
    allp = np.concatenate(pts)
    lo, hi = allp.min(0), allp.max(0)
    span_y = max(hi[1] - lo[1], 1e-6)
    t = style.thickness
    scale = (height - t) / span_y  # px per canvas px, so the ink incl. pen width fills height
    if max_width is not None and (hi[0] - lo[0]) * scale + t > max_width:
        scale = (max_width - t) / max(hi[0] - lo[0], 1e-6)
    y_off = (height - (span_y * scale + t)) / 2.0
    width = int(np.ceil((hi[0] - lo[0]) * scale + t)) + 1
    ss = supersample
    img = Image.new("L", (width * ss, height * ss), 0)
    draw = ImageDraw.Draw(img)
    r = t * ss / 2.0
    for st in pts:
        q = ((st - lo) * scale + t / 2.0 + np.array([0.0, y_off])) * ss
        flat = [tuple(p) for p in q]
        if len(flat) > 1:
            draw.line(flat, fill=255, width=max(1, int(round(t * ss))), joint="curve")
        for x, y in flat[:: max(1, len(flat) - 1)] if len(flat) > 1 else flat:
            draw.ellipse([x - r, y - r, x + r, y + r], fill=255)  # round caps
    arr = np.asarray(img, dtype=np.float32).reshape(height, ss, width, ss).mean(axis=(1, 3))
    return trim_columns(arr / 255.0)


def trim_columns(img: np.ndarray, level: float = 0.05) -> np.ndarray:
    """Drop blank columns at the left and right (rows are kept)."""
    cols = np.flatnonzero(img.max(axis=0) > level)
    if cols.size == 0:
        return img[:, :0]
    return img[:, cols[0]: cols[-1] + 1]


def normalize_glyph(img: np.ndarray, level: float = 0.05) -> np.ndarray:
    """The canonical 28 x 28 recognizer input of any ink crop (training sample or word crop).

    Trims to the ink box, resizes the longer side to 20 px (aspect kept), pastes so that the
    centre of mass is at the centre (MNIST convention). Returns (28, 28) float32 in [0, 1].
    Raises InputError for a crop with no ink.
    """
    img = np.asarray(img, dtype=np.float32)
    rows = np.flatnonzero(img.max(axis=1) > level)
    cols = np.flatnonzero(img.max(axis=0) > level)
    if rows.size == 0 or cols.size == 0:
        raise InputError("crop has no ink")
    box = img[rows[0]: rows[-1] + 1, cols[0]: cols[-1] + 1]
    h, w = box.shape
    f = GLYPH_BOX / max(h, w)
    nh, nw = max(1, int(round(h * f))), max(1, int(round(w * f)))
    small = np.asarray(Image.fromarray(box).resize((nw, nh), Image.BILINEAR), dtype=np.float32)
    return _place(np.clip(small, 0.0, 1.0))


@functools.lru_cache(maxsize=4096)
def _resize_weights(n_in: int, n_out: int) -> np.ndarray:
    """Pillow's BILINEAR resampling weights from n_in to n_out positions, (n_out, n_in) float64.

    As Pillow's precompute_coeffs computes them: a triangle filter of support
    max(1, n_in / n_out), window bounds truncated to ints, weights normalized per output.
    """
    scale = n_in / n_out
    fscale = max(scale, 1.0)
    center = (np.arange(n_out, dtype=np.float64)[:, None] + 0.5) * scale
    lo = np.maximum(np.trunc(center - fscale + 0.5), 0.0)
    hi = np.minimum(np.trunc(center + fscale + 0.5), n_in)
    x = np.arange(n_in, dtype=np.float64)[None, :]
    w = np.maximum(1.0 - np.abs((x - center + 0.5) * (1.0 / fscale)), 0.0) * ((x >= lo) & (x < hi))
    tot = w.sum(axis=1, keepdims=True)
    w = np.divide(w, tot, out=w, where=tot != 0)
    w.flags.writeable = False
    return w


def _place(small: np.ndarray) -> np.ndarray:
    """Paste a resized ink box (nh, nw) into the 28 x 28 glyph, centre of mass at the centre."""
    nh, nw = small.shape
    out = np.zeros((GLYPH_SIZE, GLYPH_SIZE), np.float32)
    mass = float(small.sum())
    if mass > 0:  # centre of mass (as scipy.ndimage.center_of_mass, without its per-call overhead)
        cy = float(small.sum(axis=1, dtype=np.float64) @ np.arange(nh)) / mass
        cx = float(small.sum(axis=0, dtype=np.float64) @ np.arange(nw)) / mass
    else:
        cy, cx = nh / 2, nw / 2
    oy = int(round(GLYPH_SIZE / 2 - cy))
    ox = int(round(GLYPH_SIZE / 2 - cx))
    oy = min(max(oy, 0), GLYPH_SIZE - nh)
    ox = min(max(ox, 0), GLYPH_SIZE - nw)
    out[oy: oy + nh, ox: ox + nw] = small
    return out


def ink_columns(img: np.ndarray, x0: np.ndarray, x1: np.ndarray,
                level: float = 0.05) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ink box columns normalize_glyph trims the column ranges x0[k] .. x1[k]-1 of img to.

    Returns (c0, c1, kept): the first and last column (inclusive) holding ink above level, and
    whether the range holds any (c0, c1 are meaningless where not kept). Ranges with the same
    (c0, c1) give the same glyph.
    """
    img = np.asarray(img)
    x0 = np.asarray(x0, dtype=np.int64).ravel()
    x1 = np.asarray(x1, dtype=np.int64).ravel()
    if img.ndim != 2 or x0.shape != x1.shape:
        raise InputError(f"ink_columns needs a 2-D image and equal-length ranges, got {img.shape}")
    width = img.shape[1]
    x0, x1 = np.clip(x0, 0, width), np.clip(x1, 0, width)
    col_ink = (img > level).any(axis=0)
    cols = np.arange(width)
    nxt = np.append(np.minimum.accumulate(np.where(col_ink, cols, width)[::-1])[::-1], width)  # first ink col >= x
    prv = np.maximum.accumulate(np.where(col_ink, cols, -1))  # last ink column <= x
    c0 = nxt[x0]
    c1 = np.where(x1 > 0, prv[np.maximum(x1 - 1, 0)], -1)
    return c0, c1, (x1 > x0) & (c0 < x1) & (c1 >= c0)


def normalize_spans(img: np.ndarray, x0: np.ndarray, x1: np.ndarray,
                    level: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """normalize_glyph of the column ranges x0[k] .. x1[k]-1 of one image, all at once.

    Gives the glyphs normalize_glyph(img[:, x0[k]:x1[k]]) gives (the same trim, Pillow's
    bilinear weights, float32 rounding after each resampling pass, the same centre-of-mass
    placement) with array operations over all crops instead of one Pillow call each; the few
    crops whose centre of mass lies within 1e-4 px of a rounding tie are placed one by one with
    normalize_glyph's own arithmetic. Returns (glyphs (K, 28, 28) float32, kept (K,) bool);
    a range with no ink is not kept.
    """
    img = np.asarray(img, dtype=np.float32)
    c0, c1, kept = ink_columns(img, x0, x1, level)
    c0, c1 = c0[kept], c1[kept]
    height, width = img.shape
    ink = img > level
    n = int(c0.size)
    if n == 0:
        return np.zeros((0, GLYPH_SIZE, GLYPH_SIZE), np.float32), kept
    csum = np.concatenate([np.zeros((height, 1), np.int64), np.cumsum(ink, axis=1)], axis=1)
    row_ink = (csum[:, c1 + 1] - csum[:, c0]).T > 0  # (n, H)
    r0 = np.argmax(row_ink, axis=1)
    r1 = height - 1 - np.argmax(row_ink[:, ::-1], axis=1)
    h, w = r1 - r0 + 1, c1 - c0 + 1
    f = GLYPH_BOX / np.maximum(h, w)
    nh = np.maximum(1, np.rint(h * f)).astype(np.int64)
    nw = np.maximum(1, np.rint(w * f)).astype(np.int64)
    # each crop's columns c0 .. c0 + wmax - 1 (zero weights past its own width)
    wmax = int(w.max())
    padded = np.concatenate([img, np.zeros((height, wmax), np.float32)], axis=1).astype(np.float64)
    patch = padded[:, c0[:, None] + np.arange(wmax)[None, :]].transpose(1, 0, 2)  # (n, H, wmax)
    wx = np.zeros((n, wmax, GLYPH_BOX))
    wy = np.zeros((n, GLYPH_BOX, height))
    for i, (hi, wi, nhi, nwi, ri) in enumerate(zip(h.tolist(), w.tolist(), nh.tolist(), nw.tolist(), r0.tolist())):
        wx[i, :wi, :nwi] = _resize_weights(wi, nwi).T
        wy[i, :nhi, ri: ri + hi] = _resize_weights(hi, nhi)
    # horizontal pass, then vertical, each rounded to float32 as Pillow stores its 'F' images;
    # rows and columns past a crop's nh x nw are zero
    tmp = np.matmul(patch, wx).astype(np.float32).astype(np.float64)  # (n, H, 20)
    small = np.matmul(wy, tmp).astype(np.float32)  # (n, 20, 20)
    np.clip(small, 0.0, 1.0, out=small)
    mass = small.sum(axis=(1, 2), dtype=np.float64)
    grid = np.arange(GLYPH_BOX, dtype=np.float64)
    safe = np.where(mass > 0, mass, 1.0)
    cy = np.where(mass > 0, small.sum(axis=2, dtype=np.float64) @ grid / safe, nh / 2)
    cx = np.where(mass > 0, small.sum(axis=1, dtype=np.float64) @ grid / safe, nw / 2)
    ty, tx = GLYPH_SIZE / 2 - cy, GLYPH_SIZE / 2 - cx
    oy = np.clip(np.rint(ty).astype(np.int64), 0, GLYPH_SIZE - nh)
    ox = np.clip(np.rint(tx).astype(np.int64), 0, GLYPH_SIZE - nw)
    side = GLYPH_SIZE + GLYPH_BOX
    big = np.zeros((n, side, side), np.float32)
    at = (np.arange(n)[:, None, None] * side + oy[:, None, None] + np.arange(GLYPH_BOX)[None, :, None]) * side \
        + ox[:, None, None] + np.arange(GLYPH_BOX)[None, None, :]
    big.reshape(-1)[at.reshape(-1)] = small.reshape(-1)
    out = np.ascontiguousarray(big[:, :GLYPH_SIZE, :GLYPH_SIZE])
    near_tie = (np.abs(ty - np.floor(ty) - 0.5) < 1e-4) | (np.abs(tx - np.floor(tx) - 0.5) < 1e-4)
    for i in np.flatnonzero(near_tie):
        out[i] = _place(np.ascontiguousarray(small[i, : nh[i], : nw[i]]))
    return out, kept


def elastic_distort(img: np.ndarray, rng: np.random.Generator, alpha: float = 3.0,
                    sigma: float = 3.0) -> np.ndarray:
    """Simard-style elastic distortion: smooth random displacement field (alpha px, sigma px)."""
    h, w = img.shape
    dx = ndimage.gaussian_filter(rng.uniform(-1, 1, (h, w)), sigma) * alpha * sigma
    dy = ndimage.gaussian_filter(rng.uniform(-1, 1, (h, w)), sigma) * alpha * sigma
    yy, xx = np.mgrid[0:h, 0:w]
    out = ndimage.map_coordinates(img, [yy + dy, xx + dx], order=1, mode="constant")
    return out.astype(np.float32)


def random_style(rng: np.random.Generator) -> StrokeStyle:
    """A random writing style for augmentation: thickness, slant, rotation, width."""
    return StrokeStyle(thickness=float(rng.uniform(1.3, 4.0)),
                       slant=float(rng.uniform(-0.35, 0.35)),
                       rotation=float(rng.uniform(-0.15, 0.15)),
                       x_scale=float(rng.uniform(0.8, 1.25)))


def glyph_dataset(split: str, strokes: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Plain (undistorted, default thickness) 28 x 28 glyphs of a split.

    Returns images (N, 28, 28) float32 and labels (N,) int64, ordered by class then sample.
    """
    strokes = strokes or load_strokes()
    imgs, labels = [], []
    for k, c in enumerate(ALPHABET):
        for i in split_indices(split):
            imgs.append(normalize_glyph(render_strokes(strokes[c][i])))
            labels.append(k)
    return np.stack(imgs), np.asarray(labels, np.int64)


@functools.lru_cache(maxsize=1)
def font_glyphs(height: int = WORD_HEIGHT) -> tuple[tuple[np.ndarray, int], ...]:
    """Lowercase glyphs from the installed Debian handwriting fonts (training only).

    Returns ((image (height, W) float32, class index), ...); empty when no font is installed.
    A font whose lowercase renders the same as its uppercase (capitals only) is skipped.
    """
    out = []
    for rel in FONT_FILES:
        path = FONT_ROOT / rel
        if not path.is_file():
            continue
        try:
            font = ImageFont.truetype(str(path), 96)
        except OSError:
            continue
        glyphs = []
        for k, c in enumerate(ALPHABET):
            glyphs.append((_font_char(font, c, height), k))
        if any(g is None for g, _ in glyphs):
            continue
        upper = _font_char(font, "A", height)
        if upper is not None and upper.shape == glyphs[0][0].shape and np.allclose(upper, glyphs[0][0]):
            continue
        out.extend(glyphs)
    return tuple(out)


def _font_char(font: ImageFont.FreeTypeFont, ch: str, height: int) -> np.ndarray | None:
    img = Image.new("L", (200, 200), 0)
    ImageDraw.Draw(img).text((40, 20), ch, fill=255, font=font)
    arr = np.asarray(img, dtype=np.float32) / 255.0
    rows = np.flatnonzero(arr.max(axis=1) > 0.1)
    cols = np.flatnonzero(arr.max(axis=0) > 0.1)
    if rows.size == 0:
        return None
    box = arr[rows[0]: rows[-1] + 1, cols[0]: cols[-1] + 1]
    f = height / box.shape[0]
    nw = max(1, int(round(box.shape[1] * f)))
    return np.asarray(Image.fromarray(box).resize((nw, height), Image.BILINEAR), dtype=np.float32)


def augmented_glyph(src: np.ndarray, rng: np.random.Generator,
                    neighbours: list[np.ndarray] | None = None) -> np.ndarray:
    """One augmented 28 x 28 training glyph from a rendered letter image (height, W).

    Adds, with some probability, fragments of neighbouring letters at the left/right edge
    (as a sliding window sees them), then elastic distortion, then the canonical normalization.
    """
    img = src
    if neighbours and rng.random() < 0.25:
        h = img.shape[0]
        parts = [img]
        for side in ("left", "right"):
            if rng.random() < 0.6:
                nb = neighbours[rng.integers(len(neighbours))]
                frac = rng.uniform(0.1, 0.3)
                cut = max(1, int(nb.shape[1] * frac))
                frag = nb[:, -cut:] if side == "left" else nb[:, :cut]
                gap = int(rng.integers(-1, 3))
                pad = np.zeros((h, max(gap, 0)), np.float32)
                parts = [frag, pad] + parts if side == "left" else parts + [pad, frag]
        img = np.concatenate(parts, axis=1)
    img = np.pad(img, 3)
    img = elastic_distort(img, rng, alpha=float(rng.uniform(0.5, 2.5)), sigma=3.0)
    return normalize_glyph(img)
