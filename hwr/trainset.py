"""The training material of the character recognizer: letter pools of every source, pens, views.

Owns: the letter pools of a split (Chars74K pen strokes drawn as hairlines at 56 px, the real
letters of omniglot_latin and emnist_sample, Debian handwriting-font glyphs for training only),
one epoch of training glyphs (every pool letter redrawn by a random pen (hwr.pens), then the
recognition-time normalization, then the canonical 28 x 28 crop; real letters oversampled),
the word views (random letter strings composed with one pen per word and touching neighbours;
T_w-wide windows centred near each letter and Algorithm 1 segments lying mostly inside one
letter, labelled with that letter: the views the word recognizer gives its LeNet), the
lattice views (the spans of hwr.segment.build_lattice over dictionary words composed from
training letters, cropped as recognition crops them, labelled by the letter with the most ink
in the span and weighted by its share and coverage), and the
labelled observations of composed validation words from which the confusion statistics come.

Must not: import any UAV package or torch; use test writers.
"""

from __future__ import annotations

import numpy as np

from hwr import ALPHABET, pens
from hwr import data as hd
from hwr import letters as hl

SOURCES = ("chars74k", "omniglot_latin", "emnist_sample")


def letter_pool(split: str, sources: tuple[str, ...] = SOURCES) -> list[tuple[np.ndarray, int, str]]:
    """[(ink crop at its own resolution, class index, source)] of the writers of a split."""
    out = []
    if "chars74k" in sources:
        strokes = hd.load_strokes()
        thin = hd.StrokeStyle(thickness=1.0)
        for k, c in enumerate(ALPHABET):
            for i in hd.split_indices(split):
                out.append((hd.render_strokes(strokes[c][i], 56, thin, max_width=64), k, "chars74k"))
    for name in (s for s in sources if s in hl.LETTER_SETS):
        for c, paths in hl.split_files(name, split).items():
            out += [(hl.letter_ink(p), ALPHABET.index(c), name) for p in paths]
    return out


def glyph(img: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
    """28 x 28 recognizer input of a letter crop: random pen (if rng), normalization, canonical crop."""
    ink = pens.random_pen(img, rng) if rng is not None else hl.fit_height(img, 28)
    return hd.normalize_glyph(pens.normalize_ink(ink, deslant=False))


def epoch_glyphs(pool: list, fonts: tuple, rng: np.random.Generator, real_copies: int = 3,
                 neighbour_p: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """One epoch of isolated training glyphs: Chars74K and fonts once, real letters real_copies times."""
    items = []
    for img, k, src in pool:
        items += [(img, k)] * (1 if src == "chars74k" else real_copies)
    items += list(fonts)
    xs, ys = [], []
    for img, k in items:
        ink = pens.random_pen(img, rng)
        if rng.random() < neighbour_p:  # fragments of neighbours at the edges, as a window sees them
            parts = [ink]
            for side in (0, 1):
                if rng.random() < 0.6:
                    nb = pens.random_pen(items[int(rng.integers(len(items)))][0], rng)
                    cut = max(1, int(nb.shape[1] * rng.uniform(0.1, 0.3)))
                    frag = nb[:, -cut:] if side == 0 else nb[:, :cut]
                    parts = [frag] + parts if side == 0 else parts + [frag]
            ink = np.concatenate(parts, axis=1)
        xs.append(hd.normalize_glyph(pens.normalize_ink(ink, deslant=False)))
        ys.append(k)
    return np.stack(xs), np.asarray(ys, np.int64)


def composed_string(pool_by_class: dict[int, list[np.ndarray]], word: list[int], rng: np.random.Generator):
    """A word image of classes `word` from the pool, one pen for all letters; (28, W), boxes."""
    width = pens.random_pen_width(rng)
    glyphs = [pens.random_pen(pool_by_class[k][int(rng.integers(len(pool_by_class[k])))], rng, 28, width,
                              geometric=True) for k in word]
    img, boxes = hl.place(glyphs, rng, 28)
    return pens.normalize_ink(img, deslant=False), boxes


def by_class(pool: list) -> dict[int, list[np.ndarray]]:
    out: dict[int, list[np.ndarray]] = {k: [] for k in range(26)}
    for img, k, _ in pool:
        out[k].append(img)
    return out


def labelled_observations(img: np.ndarray, boxes, word: list[int], char_width: float,
                          min_share: float = 0.0) -> tuple[list, list[int]]:
    """The word recognizer's observations of a composed word, each labelled with the letter box it
    overlaps most; with min_share > 0 only observations with at least that share of their columns
    inside that box."""
    from hwr.segment import observations

    obs = observations(img, char_width)
    b = np.array(boxes)
    kept, labels = [], []
    for o in obs:
        ov = np.minimum(b[:, 1], o.x1) - np.maximum(b[:, 0], o.x0)
        j = int(np.argmax(ov))
        if ov[j] >= min_share * (o.x1 - o.x0):
            kept.append(o)
            labels.append(word[j])
    return kept, labels


def word_views(pool_by_class: dict, n_strings: int, char_width: float, rng: np.random.Generator,
               ) -> tuple[np.ndarray, np.ndarray]:
    """Windows centred near each letter and segments mostly inside one letter, of random strings."""
    from hwr.segment import crop_glyphs

    tw = int(round(char_width))
    xs, ys = [], []
    for _ in range(n_strings):
        word = [int(k) for k in rng.integers(0, 26, size=int(rng.integers(2, 7)))]
        img, boxes = composed_string(pool_by_class, word, rng)
        for k, (a, b) in zip(word, boxes):
            x0 = int(round((a + b) / 2 + rng.uniform(-0.15, 0.15) * tw - tw / 2))
            crop = img[:, max(x0, 0): max(x0 + tw, 1)]
            if crop.max() > 0.05:
                xs.append(hd.normalize_glyph(crop))
                ys.append(k)
        obs, labels = labelled_observations(img, boxes, word, char_width, min_share=0.7)
        segs = [(o, y) for o, y in zip(obs, labels) if o.kind == "segment"]
        if segs:
            g, kept = crop_glyphs(img, [o for o, _ in segs])
            xs += list(g)
            ys += [y for (_, y), k in zip(segs, kept) if k]
    return np.stack(xs), np.asarray(ys, np.int64)


def span_labels(spans: np.ndarray, cuts: np.ndarray, letter_ink: list[np.ndarray], boxes,
                coverage_full: float = 0.7) -> tuple[np.ndarray, np.ndarray]:
    """Label and weight of each lattice span of a composed word from its letters' ink.

    letter_ink[i]: the column sums of letter i (its own ink only) over its box boxes[i]. A span
    takes the letter with the most ink inside its columns; its weight is that letter's share of
    the span's ink (a span straddling two letters counts less) times min(1, coverage /
    coverage_full), coverage = the fraction of the letter's ink inside the span (a sliver of a
    letter counts less). Returns (labels: index into the word, (S,) int; weights (S,) float).
    """
    n = len(boxes)
    ink = np.zeros((len(spans), n))
    totals = np.array([max(float(c.sum()), 1e-9) for c in letter_ink])
    for k, ((a, b), col) in enumerate(zip(boxes, letter_ink)):
        cum = np.concatenate([[0.0], np.cumsum(col)])
        x0 = np.clip(cuts[spans[:, 0]] - a, 0, b - a)
        x1 = np.clip(cuts[spans[:, 1]] - a, 0, b - a)
        ink[:, k] = cum[x1] - cum[x0]
    return ink_labels(ink, totals, coverage_full)


def ink_labels(ink: np.ndarray, totals: np.ndarray, coverage_full: float = 0.7) -> tuple[np.ndarray, np.ndarray]:
    """span_labels from ink (S, n): the ink of each of the word's n letters inside each span, and
    totals (n,): each letter's whole ink."""
    lab = ink.argmax(axis=1)
    span_ink = np.maximum(ink.sum(axis=1), 1e-9)
    best = ink[np.arange(len(ink)), lab]
    share = best / span_ink
    coverage = best / totals[lab]
    return lab, share * np.minimum(1.0, coverage / coverage_full)


def masked_span_ink(img: np.ndarray, lattice, layers: list[np.ndarray]) -> np.ndarray:
    """(S, n): the ink of each letter layer (its own ink in the word's columns) that each span's
    masked crop holds (the span's columns, the components hwr.segment.span_masks keeps; a layer
    pixel belongs to the nearest component of the word's ink)."""
    from hwr.segment import ink_components, span_masks

    x0, x1 = lattice.cuts[lattice.spans[:, 0]], lattice.cuts[lattice.spans[:, 1]]
    _, keep = span_masks(img, x0, x1)
    lab, _ = ink_components(img, everywhere=True)  # a layer's pixels off the word's strokes: nearest component
    groups, gid = np.unique(keep, axis=0, return_inverse=True)
    gid = gid.ravel()
    stack = np.stack(layers).astype(np.float64)  # (n, H, W)
    ink = np.zeros((x0.size, len(layers)))
    for g in range(len(groups)):
        rows = np.flatnonzero(gid == g)
        cols = (stack * groups[g][lab][None]).sum(axis=1)  # (n, W)
        cum = np.concatenate([np.zeros((len(layers), 1)), np.cumsum(cols, axis=1)], axis=1)
        ink[rows] = (cum[:, x1[rows]] - cum[:, x0[rows]]).T
    return ink


def lattice_views(pools: dict | list[dict], n_words: int, char_width: float, rng: np.random.Generator,
                  words: list[str], spans_per_word: int = 40, plain_p: float = 0.5,
                  min_weight: float = 0.15, components: bool = True,
                  mask_p: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The recognizer's inputs at recognition time, labelled: the over-segmentation lattice's spans
    (hwr.segment.build_lattice with the default lattice parameters of hwr.eq21) of dictionary
    words composed from training letters, each span cropped as recognition crops it.

    pools: one by_class pool, or several (one per letter source): then every word takes all its
    letters from one of them, drawn uniformly, as a word of one writer or scan would. A word's
    letters are drawn as they are (scaled to 28 px, as `hwr compose` does) with
    probability plain_p, otherwise all by one random pen; neighbours touch (gaps -3..+3 px).
    Labels and weights: span_labels; spans weighing less than min_weight are left out, and at
    most spans_per_word are kept per word (drawn at random). components: the lattice with the
    component cuts (hwr.segment.candidate_cuts), as recognition builds it. mask_p: the share of
    words whose spans are cropped with the neighbours' components masked out
    (hwr.segment.span_glyphs with mask) and labelled by the letters' ink left in the masked
    crop (masked_span_ink); the others are cropped unmasked. Returns (glyphs (N, 28, 28),
    labels (N,), weights (N,)).
    """
    from hwr.eq21 import LatticeParams
    from hwr.segment import Lattice, build_lattice, crop_glyphs, span_glyphs

    lp = LatticeParams()
    pools = [pools] if isinstance(pools, dict) else list(pools)
    usable = [[w for w in words if 2 <= len(w) <= 10 and all(p[ALPHABET.index(c)] for c in w)] for p in pools]
    xs, ys, ws = [], [], []
    for _ in range(n_words):
        s = int(rng.integers(len(pools)))
        if not usable[s]:
            continue
        pool_by_class = pools[s]
        word = [ALPHABET.index(c) for c in usable[s][int(rng.integers(len(usable[s])))]]
        srcs = [pool_by_class[k][int(rng.integers(len(pool_by_class[k])))] for k in word]
        if rng.random() < plain_p:
            glyphs = [hl.fit_height(g, 28) for g in srcs]
        else:
            width = pens.random_pen_width(rng)
            glyphs = [pens.random_pen(g, rng, 28, width, geometric=True) for g in srcs]
        img, boxes = hl.place(glyphs, rng, 28)
        img = pens.normalize_ink(img, deslant=False)
        lat = build_lattice(img, char_width, span_min=lp.span_min, span_max=lp.span_max,
                            max_pieces=lp.max_pieces, delta_ratio=lp.delta_ratio, max_piece=lp.max_piece,
                            components=components)
        masked = mask_p > 0 and rng.random() < mask_p
        if masked:
            layers = []
            for (a, b), g in zip(boxes, glyphs):
                layer = np.zeros_like(img)
                layer[:, a:b] = g
                layers.append(layer)
            totals = np.array([max(float(g.sum()), 1e-9) for g in glyphs])
            lab, wt = ink_labels(masked_span_ink(img, lat, layers), totals)
        else:
            lab, wt = span_labels(lat.spans, lat.cuts, [g.sum(axis=0) for g in glyphs], boxes)
        keep = np.flatnonzero(wt >= min_weight)
        if keep.size > spans_per_word:
            keep = rng.choice(keep, spans_per_word, replace=False)
        if keep.size == 0:
            continue
        if masked:
            sub = Lattice(lat.cuts, lat.spans[keep])
            gl, inv, kept = span_glyphs(img, sub, mask=True)
            g = gl[inv]
        else:
            obs = lat.observations()
            g, kept = crop_glyphs(img, [obs[i] for i in keep])
        xs += list(g)
        ys += [word[lab[i]] for i, k in zip(keep, kept) if k]
        ws += [float(wt[i]) for i, k in zip(keep, kept) if k]
    if not xs:
        return np.zeros((0, 28, 28), np.float32), np.zeros(0, np.int64), np.zeros(0, np.float32)
    return np.stack(xs), np.asarray(ys, np.int64), np.asarray(ws, np.float32)


def validation_observations(char_width: float, n_words: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Glyphs (N, 28, 28) and labels of the observations of n_words validation-writer words per
    letter source, composed from dictionary words with random pens (the confusion statistics)."""
    from hwr.segment import crop_glyphs

    rng = np.random.default_rng(seed)
    words = hd.load_words()
    xs, ys = [], []
    for src in SOURCES:
        pool = by_class(letter_pool("val", (src,)))
        for _ in range(n_words):
            w = words[int(rng.integers(len(words)))]
            word = [ALPHABET.index(c) for c in w]
            if any(not pool[k] for k in word):
                continue
            img, boxes = composed_string(pool, word, rng)
            obs, labels = labelled_observations(img, boxes, word, char_width)
            g, kept = crop_glyphs(img, obs)
            xs += list(g)
            ys += [y for y, k in zip(labels, kept) if k]
    if not xs:
        return np.zeros((0, 28, 28), np.float32), np.zeros(0, np.int64)
    return np.stack(xs), np.asarray(ys, np.int64)


def mean_char_width(pool: list) -> float:
    """T_w: mean width (px) of the pool's letters scaled to 28 px height (§2.2.3)."""
    return float(np.mean([hl.fit_height(img, 28).shape[1] for img, _, _ in pool]))
