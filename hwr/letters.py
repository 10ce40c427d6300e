"""Letter bitmaps (`<letter>/<n>.png` folders), their writer splits, and words composed from them.

Owns: reading a folder of letter images (any size, either polarity, grey or colour) as ink
crops, the writer splits of the two real letter sets (omniglot_latin: same file number =
same writer, writers 1-12 train, 13-16 validation, 17-20 test; emnist_sample: writers not
identified, per letter the files in number order, first 60 % train, next 20 % validation,
last 20 % test (the EMNIST test partition's files come last)), and composing dictionary
words from letter crops as the dissertation composes its test set: one letter image per
letter, drawn from the chosen files, every letter scaled to the word height (aspect kept,
wide letters drawn smaller), placed left to right with a random gap of -3 .. +3 px so that
neighbours may touch or overlap (ink combined by maximum).

Must not: import any UAV package or torch; use test writers for training or tuning.
"""

from __future__ import annotations

import csv
import functools
import re
from pathlib import Path

import numpy as np
from PIL import Image

from hwr import ALPHABET
from hwr.errors import InputError

GAP_RANGE = (-3, 3)  # px at 28 px height, inclusive: the space between adjacent letters
MARGIN = 2  # px of blank on the left and right
MAX_WIDTH_RATIO = 32 / 28  # a letter wider than this times the height is drawn smaller
LETTER_SETS = ("omniglot_latin", "emnist_sample")
OMNIGLOT_SPLITS = {"train": range(1, 13), "val": range(13, 17), "test": range(17, 21)}
FRACTION_SPLITS = {"train": (0.0, 0.6), "val": (0.6, 0.8), "test": (0.8, 1.0)}


def scan_folder(folder: str | Path) -> dict[str, dict[int, Path]]:
    """{letter: {n: path}} of a folder of `<letter>/<n>.png` files (a-z folders, integer names)."""
    root = Path(folder)
    if not root.is_dir():
        raise InputError(f"letter folder not found: {root}")
    out: dict[str, dict[int, Path]] = {}
    for c in ALPHABET:
        sub = root / c
        if sub.is_dir():
            files = {int(p.stem): p for p in sub.iterdir() if p.is_file() and re.fullmatch(r"\d+", p.stem)}
            if files:
                out[c] = dict(sorted(files.items()))
    if not out:
        raise InputError(f"no <letter>/<n>.png files in {root}")
    return out


def parse_writers(spec: str) -> set[int]:
    """'17-20' or '1,3,5-7' -> the set of file numbers."""
    out: set[int] = set()
    for part in spec.split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+))?\s*", part)
        if not m:
            raise InputError(f"bad writer list {spec!r}: expected numbers and ranges like 17-20")
        a, b = int(m.group(1)), int(m.group(2) or m.group(1))
        if b < a:
            raise InputError(f"bad writer range {part.strip()!r}")
        out |= set(range(a, b + 1))
    return out


def select(files: dict[str, dict[int, Path]], writers: set[int] | None = None,
           fraction: tuple[float, float] | None = None) -> dict[str, list[Path]]:
    """The files of each letter with a number in writers, or in a fraction range of number order."""
    out = {}
    for c, by_n in files.items():
        ns = sorted(by_n)
        if writers is not None:
            ns = [n for n in ns if n in writers]
        if fraction is not None:
            lo, hi = fraction
            ns = ns[int(round(lo * len(ns))): int(round(hi * len(ns)))]
        if ns:
            out[c] = [by_n[n] for n in ns]
    return out


def split_files(set_name: str, split: str, root: str | Path | None = None) -> dict[str, list[Path]]:
    """The files of one split of a shipped-data letter set (see the module docstring)."""
    from hwr.data import data_dir

    if set_name not in LETTER_SETS:
        raise InputError(f"unknown letter set {set_name!r}; expected one of {list(LETTER_SETS)}")
    if split not in FRACTION_SPLITS:
        raise InputError(f"unknown split {split!r}; expected train, val or test")
    files = scan_folder(Path(root) if root else data_dir() / "letters" / set_name)
    if set_name == "omniglot_latin":
        return select(files, writers=set(OMNIGLOT_SPLITS[split]))
    return select(files, fraction=FRACTION_SPLITS[split])


@functools.lru_cache(maxsize=4096)
def letter_ink(path: Path) -> np.ndarray:
    """A letter image as an ink crop (H, W) float32 at its own resolution (ink = 1, polarity detected)."""
    from hwr.synth import load_grey

    g = load_grey(path)
    border = np.concatenate([g[0], g[-1], g[:, 0], g[:, -1]])
    ink = 1.0 - g if np.median(border) >= 0.5 else g
    ink = np.clip((ink - np.percentile(ink, 5)) / max(float(ink.max() - np.percentile(ink, 5)), 1e-6), 0, 1)
    rows, cols = np.flatnonzero(ink.max(axis=1) > 0.1), np.flatnonzero(ink.max(axis=0) > 0.1)
    if rows.size == 0:
        raise InputError(f"letter image is blank: {path}")
    return ink[rows[0]: rows[-1] + 1, cols[0]: cols[-1] + 1].astype(np.float32)


def fit_height(ink: np.ndarray, height: int) -> np.ndarray:
    """Scale an ink crop to `height` px (aspect kept); wider than MAX_WIDTH_RATIO * height: drawn smaller."""
    h, w = ink.shape
    f = height / h
    max_w = MAX_WIDTH_RATIO * height
    if w * f > max_w:
        f2 = max_w / w
        small = np.asarray(Image.fromarray(ink).resize((int(round(max_w)), max(1, int(round(h * f2)))),
                                                       Image.BILINEAR), np.float32)
        out = np.zeros((height, small.shape[1]), np.float32)
        y = (height - small.shape[0]) // 2
        out[y: y + small.shape[0]] = small
        return np.clip(out, 0, 1)
    nw = max(1, int(round(w * f)))
    return np.clip(np.asarray(Image.fromarray(ink).resize((nw, height), Image.BILINEAR), np.float32), 0, 1)


def place(glyphs: list[np.ndarray], rng: np.random.Generator, height: int,
          gap_range: tuple[int, int] = GAP_RANGE) -> tuple[np.ndarray, tuple[tuple[int, int], ...]]:
    """Letters left to right with random gaps (scaled from 28 px to `height`); returns (image, boxes)."""
    k = height / 28.0
    lo, hi = int(np.floor(gap_range[0] * k)), int(np.ceil(gap_range[1] * k))
    gaps = rng.integers(lo, hi + 1, size=len(glyphs))
    gaps[0] = max(1, int(round(MARGIN * k)))
    xs, x = [], 0
    for g, img in zip(gaps, glyphs):
        x = max(x + int(g), 0 if not xs else xs[-1][0] + 1)
        xs.append((x, x + img.shape[1]))
        x += img.shape[1]
    canvas = np.zeros((height, xs[-1][1] + gaps[0]), np.float32)
    for (a, b), img in zip(xs, glyphs):
        np.maximum(canvas[:, a:b], img, out=canvas[:, a:b])
    return canvas, tuple(xs)


def compose_word(word: str, pool: dict[str, list[Path]], rng: np.random.Generator, height: int = 28):
    """One image of `word` from a letter pool; returns (image, boxes, files used)."""
    missing = sorted(set(word) - set(pool))
    if missing:
        raise InputError(f"no letter images for {''.join(missing)!r}")
    files = [pool[c][int(rng.integers(len(pool[c])))] for c in word]
    img, boxes = place([fit_height(letter_ink(p), height) for p in files], rng, height)
    return img, boxes, files


def compose_dataset(pool: dict[str, list[Path]], out_dir: str | Path, n_words: int, seed: int,
                    words: list[str], height: int = 28, root: Path | None = None, progress=None) -> list[dict]:
    """Write n_words composed dictionary words (PNG, dark on white) and labels.csv to out_dir.

    Only dictionary words whose letters all have images are drawn (uniformly, seeded).
    """
    from hwr.synth import to_png_array

    if n_words <= 0:
        raise InputError(f"number of words must be positive, got {n_words}")
    if height < 8 or height > 512:
        raise InputError(f"height must be 8 .. 512 px, got {height}")
    usable = [w for w in words if set(w) <= set(pool)]
    if not usable:
        raise InputError("no dictionary word can be composed from these letters")
    rng = np.random.default_rng(seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for i in range(n_words):
        w = usable[int(rng.integers(len(usable)))]
        img, _, files = compose_word(w, pool, rng, height)
        name = f"{i:05d}_{w}.png"
        Image.fromarray(to_png_array(img)).save(out / name)
        src = [str(p.relative_to(root)) if root else f"{p.parent.name}/{p.name}" for p in files]
        rows.append({"file": name, "word": w, "letters": " ".join(src)})
        if progress is not None:
            progress()
    with open(out / "labels.csv", "w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=["file", "word", "letters"])
        wr.writeheader()
        wr.writerows(rows)
    return rows
