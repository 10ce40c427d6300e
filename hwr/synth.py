"""Synthetic handwritten word images (§2.3.1) and word-image files.

Owns: composing a word image from one character sample per letter, each letter drawn by a
different writer of the chosen split (so styles vary within a word), all letters 28 px
high (aspect kept; letters wider than 32 px are drawn smaller), placed left to right with
a random gap of -3 .. +3 px so that adjacent letters may touch or overlap (ink combined by
maximum); writing datasets of such images (PNG, dark ink on white) with a labels file; and
reading word images back with the bad-input checks of the command line.

Must not: import any UAV package or torch; use test writers for anything but test words.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError
from scipy import ndimage

from hwr import ALPHABET
from hwr import data as hd
from hwr.errors import InputError

GAP_RANGE = (-3, 3)  # px, inclusive range of the space between adjacent letters
MARGIN = 2  # px of blank on the left and right of a word image
MAX_LETTER_WIDTH = 32  # px
MAX_IMAGE_SIDE = 20000  # px, a longer side is refused
MAX_IMAGE_PIXELS = 40_000_000  # px in all, larger images (decompression bombs) are refused
ACCEPTED_MODES = {"1", "L", "LA", "P", "PA", "RGB", "RGBA", "I;16", "I", "F"}
LINE_GAP_RATIO = 0.4  # x line height: a blank run at least this wide separates two words


@dataclass(frozen=True)
class WordImage:
    """A synthetic word image (28, W) float32 (ink = 1), its label and letter boxes [x0, x1)."""

    image: np.ndarray
    word: str
    boxes: tuple[tuple[int, int], ...]
    writers: tuple[int, ...]


def synth_word(word: str, rng: np.random.Generator, split: str = "test",
               strokes: dict | None = None) -> WordImage:
    """Compose one image of `word` from the writers of `split` (see the module docstring)."""
    if not word or any(c not in ALPHABET for c in word):
        raise InputError(f"word must be non-empty lowercase a-z, got {word!r}")
    strokes = strokes or hd.load_strokes()
    pool = np.asarray(list(hd.split_indices(split)))
    writers = rng.choice(pool, size=len(word), replace=len(word) > pool.size)
    thickness = float(rng.uniform(1.6, 3.2))
    slant = float(rng.uniform(-0.2, 0.2))
    glyphs = []
    for c, w in zip(word, writers):
        style = hd.StrokeStyle(thickness=thickness * float(rng.uniform(0.85, 1.15)),
                               slant=slant + float(rng.uniform(-0.08, 0.08)),
                               x_scale=float(rng.uniform(0.9, 1.1)))
        glyphs.append(hd.render_strokes(strokes[c][int(w)], hd.WORD_HEIGHT, style,
                                        max_width=MAX_LETTER_WIDTH))
    gaps = rng.integers(GAP_RANGE[0], GAP_RANGE[1] + 1, size=len(word))
    gaps[0] = MARGIN
    xs = []
    x = 0
    for g, img in zip(gaps, glyphs):
        x = max(x + int(g), 0 if not xs else xs[-1][0] + 1)
        xs.append((x, x + img.shape[1]))
        x += img.shape[1]
    width = xs[-1][1] + MARGIN
    canvas = np.zeros((hd.WORD_HEIGHT, width), np.float32)
    for (a, b), img in zip(xs, glyphs):
        np.maximum(canvas[:, a:b], img, out=canvas[:, a:b])
    return WordImage(canvas, word, tuple(xs), tuple(int(w) for w in writers))


def pick_words(words: list[str], n: int, rng: np.random.Generator) -> list[str]:
    """n distinct dictionary words, uniformly at random (with replacement if n > len(words))."""
    if n <= 0:
        raise InputError(f"number of words must be positive, got {n}")
    idx = rng.choice(len(words), size=n, replace=n > len(words))
    return [words[int(i)] for i in idx]


def to_png_array(img: np.ndarray) -> np.ndarray:
    """Ink image (ink = 1) -> uint8 picture with dark ink on white."""
    return (255 - np.clip(img, 0, 1) * 255).round().astype(np.uint8)


def write_dataset(out_dir: str | Path, n_words: int, seed: int, images_per_word: int = 1,
                  split: str = "test", words: list[str] | None = None) -> list[dict]:
    """Write n_words x images_per_word PNGs and labels.csv (file, word, writers) to out_dir."""
    if images_per_word <= 0:
        raise InputError(f"images per word must be positive, got {images_per_word}")
    rng = np.random.default_rng(seed)
    words = words or hd.load_words()
    strokes = hd.load_strokes()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for i, w in enumerate(pick_words(words, n_words, rng)):
        for k in range(images_per_word):
            wi = synth_word(w, rng, split, strokes)
            name = f"{i:05d}_{k}_{w}.png"
            Image.fromarray(to_png_array(wi.image)).save(out / name)
            rows.append({"file": name, "word": w, "writers": " ".join(map(str, wi.writers))})
    with open(out / "labels.csv", "w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=["file", "word", "writers"])
        wr.writeheader()
        wr.writerows(rows)
    return rows


def load_grey(path: str | Path) -> np.ndarray:
    """A picture file as grey levels (H, W) float64 in [0, 1] (transparency composited onto white).

    Raises InputError (one line) for a missing or unreadable file, an unsupported mode, a
    picture over MAX_IMAGE_SIDE px or MAX_IMAGE_PIXELS in all (decompression bombs included)
    or under 2 px on a side.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"image not found: {p}")
    try:
        with Image.open(p) as im:
            w, h = im.size
            if w > MAX_IMAGE_SIDE or h > MAX_IMAGE_SIDE or w * h > MAX_IMAGE_PIXELS:
                raise InputError(f"image too large: {p} is {w} x {h} px "
                                 f"(at most {MAX_IMAGE_SIDE} px a side, {MAX_IMAGE_PIXELS} px in all)")
            if im.mode not in ACCEPTED_MODES:
                raise InputError(f"unsupported image mode {im.mode!r} in {p}")
            if w < 2 or h < 2:
                raise InputError(f"image too small: {p} is {w} x {h} px")
            im.load()
            grey = im.convert("LA") if im.mode in ("RGBA", "LA", "P", "PA") else None
            if grey is not None:  # composite transparency onto white
                arr = np.asarray(grey, dtype=np.float64) / 255.0
                g = arr[..., 0] * arr[..., 1] + (1.0 - arr[..., 1])
            elif im.mode in ("I;16", "I", "F"):
                g = np.asarray(im, dtype=np.float64)
                if not np.all(np.isfinite(g)):
                    raise InputError(f"{p} has non-finite pixels")
                span = g.max() - g.min()
                g = (g - g.min()) / span if span > 0 else np.ones_like(g)
            else:
                g = np.asarray(im.convert("L"), dtype=np.float64) / 255.0
    except InputError:
        raise
    except Image.DecompressionBombError:
        raise InputError(f"image too large: {p} (a decompression bomb)") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError, EOFError) as exc:  # PIL's ways to fail
        raise InputError(f"unreadable image file: {p} ({type(exc).__name__})") from None
    return g


def read_word_image(path: str | Path) -> np.ndarray:
    """Load a word picture as an ink image (28, W) float32, ink = 1 (see load_grey and ink_image)."""
    return ink_image(load_grey(path), str(path))


def split_line(ink: np.ndarray, gap_ratio: float = LINE_GAP_RATIO) -> list[np.ndarray]:
    """Split an ink image of a line (28, W) at word gaps: blank runs of at least gap_ratio * height.

    Each word is cropped to its own ink rows and brought back to 28 px height.
    """
    cols = ink.max(axis=0) > 0.1
    min_gap = max(2, int(round(gap_ratio * ink.shape[0])))
    edges = np.flatnonzero(np.diff(np.concatenate([[0], cols.astype(np.int8), [0]])))
    runs = list(zip(edges[::2], edges[1::2]))  # ink runs [a, b)
    words, start = [], runs[0][0] if runs else 0
    for (_a0, b0), (a1, _) in zip(runs[:-1], runs[1:]):
        if a1 - b0 >= min_gap:
            words.append((start, b0))
            start = a1
    if runs:
        words.append((start, runs[-1][1]))
    out = []
    for a, b in words:
        piece = ink[:, max(a - 1, 0): b + 1]
        if (piece > 0.2).sum() >= 4:
            out.append(ink_image(1.0 - piece, "word of the line"))
    if not out:
        raise InputError("line is blank (no ink found)")
    return out


def ink_image(grey: np.ndarray, name: str = "image") -> np.ndarray:
    """Grey picture (H, W) in [0, 1] -> ink image 28 px high (ink = 1); InputError if blank."""
    g = np.asarray(grey, dtype=np.float64)
    if not np.all(np.isfinite(g)):
        raise InputError(f"{name} has non-finite pixels")
    border = np.concatenate([g[0], g[-1], g[:, 0], g[:, -1]])
    ink = 1.0 - g if np.median(border) >= 0.5 else g
    ink = np.clip(ink - np.median(border if np.median(border) < 0.5 else 1.0 - border), 0, 1)
    if ink.max() < 0.2 or (ink > 0.2).sum() < 4:
        raise InputError(f"{name} is blank (no ink found)")
    rows = np.flatnonzero(ink.max(axis=1) > 0.1)
    ink = ink[rows[0]: rows[-1] + 1]
    h, w = ink.shape
    nw = max(1, int(round(w * hd.WORD_HEIGHT / h)))
    if nw > MAX_IMAGE_SIDE:
        raise InputError(f"{name} is too wide for its height ({w} x {h} px)")
    f = h / hd.WORD_HEIGHT
    if f > 2:  # a pen thinner than one output pixel is thickened first, so that it survives the reduction
        from hwr.segment import stroke_width

        pen = stroke_width(ink)
        if pen < f:
            ink = ndimage.maximum_filter(ink, size=max(2, int(round(f / max(pen, 1.0)))))
    out = np.asarray(Image.fromarray(ink.astype(np.float32)).resize((nw, hd.WORD_HEIGHT), Image.BILINEAR),
                     dtype=np.float32)
    out = np.clip(out, 0, 1)
    return out / max(float(out.max()), 1e-6)
