"""Segmentation of a word image: the local peak finder (Algorithm 1) and the sliding window.

Owns: the column-sum profile, Algorithm 1 (blank columns with profile <= T separate ink
blobs; inside a blob, peaks and valleys of the profile are found with hysteresis, and a
valley is a cut point when it lies at least 0.6 * Delta below both neighbouring peaks,
Delta = max - min of the blob's profile), the T_w-wide sliding window with 1-pixel steps
over segments wider than the mean letter width T_w (§2.2.3), and cropping observations to
the 28 x 28 recognizer input; for eq. 2.1, the over-segmentation lattice (candidate cuts,
touching-letter cuts inside wide ink components, spans) and the frame it is cut in (the word
deslanted only where that separates its letters better under vertical cuts). See docs/hwr.md
for the reading of Algorithm 1 used here.

Must not: import any UAV package or torch. Images are (H, W) float arrays, ink = high.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from hwr.data import normalize_spans
from hwr.errors import InputError

DELTA_RATIO = 0.6  # the "0.6 Delta" rule of Algorithm 1
MIN_SEGMENT_PX = 2  # px, narrower ink blobs are noise
BLANK_STROKES = 1.3  # default T in pen widths of column ink
WINDOW_FACTOR = 1.0  # segments wider than WINDOW_FACTOR * T_w get the sliding window


@dataclass(frozen=True)
class Observation:
    """One input to the recognizer: image columns x0 .. x1-1 (px).

    kind is 'segment' (a cut-to-cut piece no wider than T_w) or 'window' (one position of
    the sliding window inside a wider segment); segment is the index of the piece it came from.
    """

    x0: int
    x1: int
    kind: str
    segment: int


def column_profile(img: np.ndarray) -> np.ndarray:
    """Ink per column (sum over rows), (W,) float."""
    return np.asarray(img, dtype=np.float64).sum(axis=0)


def _peaks_valleys(s: np.ndarray, delta: float) -> tuple[list[int], list[int]]:
    """Alternating peaks and valleys of s with hysteresis delta (peak first)."""
    peaks, valleys = [], []
    hi_v, hi_i, lo_v, lo_i = -np.inf, 0, np.inf, 0
    looking_for_peak = True
    for i, v in enumerate(s):
        if v > hi_v:
            hi_v, hi_i = v, i
        if v < lo_v:
            lo_v, lo_i = v, i
        if looking_for_peak and v < hi_v - delta:
            peaks.append(hi_i)
            looking_for_peak = False
            lo_v, lo_i = v, i
        elif not looking_for_peak and v > lo_v + delta:
            valleys.append(lo_i)
            looking_for_peak = True
            hi_v, hi_i = v, i
    if looking_for_peak and hi_v > -np.inf and (not valleys or hi_i > valleys[-1]):
        peaks.append(hi_i)
    return peaks, valleys


def valley_cuts(prof: np.ndarray, delta_ratio: float) -> list[int]:
    """Algorithm 1's cut rule: the valleys of a profile at least delta_ratio * Delta below both
    neighbouring peaks (Delta = max - min of the profile), as indices into prof."""
    delta = delta_ratio * (prof.max() - prof.min())
    if delta <= 0:
        return []
    peaks, valleys = _peaks_valleys(prof, delta)
    cuts = []
    for v in valleys:
        left = [p for p in peaks if p < v]
        right = [p for p in peaks if p > v]
        if left and right and min(prof[left[-1]], prof[right[0]]) - prof[v] >= delta:
            cuts.append(int(v))
    return cuts


def _median_run(ink: np.ndarray) -> float:
    d = np.diff(np.pad(ink, ((1, 1), (0, 0))).astype(np.int8), axis=0)
    starts, ends = np.nonzero(d.T == 1), np.nonzero(d.T == -1)
    return float(np.median(ends[1] - starts[1])) if starts[0].size else np.inf


def stroke_width(img: np.ndarray, level: float = 0.5) -> float:
    """Pen width estimate (px): the median length of the vertical ink runs (column by column)."""
    ink = np.asarray(img) > level
    w = _median_run(ink)
    return 1.0 if not np.isfinite(w) else w


def local_peak_cuts(img: np.ndarray, blank_threshold: float | None = None,
                    delta_ratio: float = DELTA_RATIO) -> list[tuple[int, int]]:
    """Algorithm 1: split a word image into segments [x0, x1) (px), left to right.

    Columns whose ink sum is <= blank_threshold (T) are gaps; by default T = BLANK_STROKES
    pen widths (stroke_width), so a column crossed by a single pen stroke, the usual bridge
    between two touching letters, counts as a gap. Inside each blob of ink
    columns, a valley of the (3-tap smoothed) profile becomes a cut point when it is at least
    delta_ratio * Delta below both neighbouring peaks, Delta = max - min of the blob's
    smoothed profile; the cut column is assigned to the right segment. Blobs narrower than 2 px are dropped as noise.
    """
    img = np.asarray(img, dtype=np.float64)
    if img.ndim != 2:
        raise InputError(f"word image must be 2-D (H, W), got shape {img.shape}")
    s = column_profile(img)
    if blank_threshold is None:
        blank_threshold = BLANK_STROKES * stroke_width(img)
    ink = s > blank_threshold
    smooth = np.convolve(np.pad(s, 1, mode="edge"), np.ones(3) / 3, mode="valid")
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ink.astype(np.int8), [0]])))
    segments = []
    for b0, b1 in zip(edges[::2], edges[1::2]):
        if b1 - b0 < MIN_SEGMENT_PX:
            continue
        cuts = [b0] + [b0 + v for v in valley_cuts(smooth[b0:b1], delta_ratio)] + [b1]
        segments += [(a, b) for a, b in zip(cuts[:-1], cuts[1:]) if b - a >= 1]
    return segments


def observations(img: np.ndarray, char_width_px: float, segmentation: bool = True,
                 blank_threshold: float | None = None, window_factor: float | None = None) -> list[Observation]:
    """The recognizer inputs of a word image, left to right (§2.2.3).

    With segmentation, Algorithm 1's segments are used as they are when no wider than T_w
    (char_width_px) and a T_w-wide window slides over wider ones with 1-px steps. Without
    segmentation (the ablation baseline) the window slides over the whole ink extent.
    """
    tw = max(1, int(round(char_width_px)))
    if segmentation:
        segs = local_peak_cuts(img, blank_threshold)
    else:
        cols = np.flatnonzero(column_profile(img) > 0.5)
        segs = [(int(cols[0]), int(cols[-1]) + 1)] if cols.size else []
    obs = []
    for k, (a, b) in enumerate(segs):
        if b - a <= (WINDOW_FACTOR if window_factor is None else window_factor) * tw:
            obs.append(Observation(a, b, "segment", k))
        else:
            obs += [Observation(x, x + tw, "window", k) for x in range(a, b - tw + 1)]
    return obs


def crop_glyphs(img: np.ndarray, obs: list[Observation]) -> tuple[np.ndarray, np.ndarray]:
    """28 x 28 recognizer inputs of the observations; returns (glyphs (N, 28, 28), kept (N,) bool).

    The glyph of an observation is normalize_glyph of its columns, computed for all observations
    at once (hwr.data.normalize_spans). An observation whose columns hold no ink (possible only
    for hand-made lists) is dropped.
    """
    img = np.asarray(img, dtype=np.float32)
    if img.ndim != 2:
        raise InputError(f"word image must be 2-D (H, W), got shape {img.shape}")
    x0 = np.fromiter((o.x0 for o in obs), np.int64, len(obs))
    x1 = np.fromiter((o.x1 for o in obs), np.int64, len(obs))
    return normalize_spans(img, x0, x1)


# --- Over-segmentation lattice (Algorithm 1 over-segmenting; the belief network merges) ---

OVERSEG_DELTA = 0.15  # a valley this far (x Delta) below both neighbouring peaks is a candidate cut
MAX_PIECE = 0.5  # x T_w: longer runs between candidate cuts get evenly spaced extra cuts
SPAN_MIN = 0.3  # x T_w: narrowest letter hypothesis
SPAN_MAX = 1.6  # x T_w: widest letter hypothesis
MAX_PIECES = 6  # a letter hypothesis spans at most this many pieces
COMPONENT_LEVEL = 0.3  # ink above this level forms the connected components of component_cuts
COMPONENT_MIN_HEIGHT = 0.4  # x ink height: shorter components (dots, specks) give no cuts
COMPONENT_MERGE_PX = 2  # a component cut this close to another candidate cut is not added
TOUCH_WIDTH = 1.5  # x T_w: an ink component this wide holds touching letters and gets contour cuts
CONTOUR_DEPTH = 3.0  # px: a contour valley at least this deep below both neighbouring extremes is a cut
TOUCHING_CUTS = True  # candidate_cuts adds touching_cuts by default


@dataclass(frozen=True)
class Lattice:
    """Candidate cut columns of a word image and the letter hypotheses between them.

    cuts: (C,) increasing columns, cuts[0] = first ink column, cuts[-1] = one past the last;
    spans: (S, 2) pairs (i, j), i < j, of cut indices: columns cuts[i] .. cuts[j]-1 as one letter.
    Spans are ordered by end cut, then start cut.
    """

    cuts: np.ndarray
    spans: np.ndarray

    def observations(self) -> list[Observation]:
        """The spans as recognizer inputs (kind 'span', segment = the start cut index)."""
        return [Observation(int(self.cuts[i]), int(self.cuts[j]), "span", int(i)) for i, j in self.spans]


def component_extents(img: np.ndarray, level: float | None = None,
                      min_height: float | None = None) -> list[tuple[int, int]]:
    """Column extents [x0, x1) of the 8-connected ink components (ink > level) at least
    min_height x the word's ink height tall, sorted by left end (level and min_height default to
    COMPONENT_LEVEL and COMPONENT_MIN_HEIGHT, read at call time)."""
    level = COMPONENT_LEVEL if level is None else level
    min_height = COMPONENT_MIN_HEIGHT if min_height is None else min_height
    ink = np.asarray(img) > level
    lab, n = ndimage.label(ink, structure=np.ones((3, 3), bool))
    if n == 0:
        return []
    rows = np.flatnonzero(ink.any(axis=1))
    height = rows[-1] - rows[0] + 1
    return sorted((s[1].start, s[1].stop) for s in ndimage.find_objects(lab)
                  if s[0].stop - s[0].start >= min_height * height)


def component_cuts(img: np.ndarray, level: float | None = None, min_height: float | None = None) -> np.ndarray:
    """Cuts from the connected ink components (component_extents): the left end and one past the
    right end of every component at least min_height x the word's ink height tall, and the middle
    of every column overlap of two consecutive such components (by left end).

    Letters drawn apart but overlapping in x (a negative gap, a long crossbar over the
    neighbour) leave no valley in the column profile; their own components still end where
    the letters do. Returns sorted unique columns, (K,) int64 (empty without ink).
    """
    ext = component_extents(img, level, min_height)
    if not ext:
        return np.zeros(0, np.int64)
    out = {c for ab in ext for c in ab}
    for (_, b0), (a1, b1) in zip(ext[:-1], ext[1:]):
        if a1 < b0:
            out.add((a1 + min(b0, b1)) // 2)
    return np.array(sorted(out), np.int64)


def column_separation(img: np.ndarray) -> tuple[int, int]:
    """How badly vertical cuts separate the letters of an image, lower is better: (the px by which
    consecutive tall ink components (component_extents) overlap in x, summed; minus the number of
    gap columns: columns inside the ink extent with at most BLANK_STROKES pen widths of ink)."""
    ext = component_extents(img)
    overlap = sum(max(0, min(b0, b1) - a1) for (_, b0), (a1, b1) in zip(ext[:-1], ext[1:]))
    s = column_profile(img)
    cols = np.flatnonzero(s > 0.5)
    gaps = int(np.sum(s[cols[0]: cols[-1] + 1] <= BLANK_STROKES * stroke_width(img))) if cols.size else 0
    return int(overlap), -gaps


def deslant_for_segmentation(img: np.ndarray) -> tuple[np.ndarray, float]:
    """The word image recognition segments, and the slant removed from it (0.0: none).

    The word's slant (hwr.pens.estimate_slant) is removed only when the deslanted image separates
    better under vertical cuts (column_separation: less x-overlap of the ink components, then more
    gap columns). Letters written slanted meet along slanted lines, which deslanting makes vertical;
    upright letters set side by side already meet along vertical lines, and shearing them would
    slide each letter's top over its neighbour (a shear keeps every row's gaps, not the columns').
    """
    from hwr import pens

    img = np.asarray(img, dtype=np.float32)
    s = pens.estimate_slant(img)
    if abs(s) < pens.MIN_SLANT:
        return img, 0.0
    sheared = pens.shear(img, -s)
    if column_separation(sheared) < column_separation(img):
        return sheared, s
    return img, 0.0


def _contour_extremes(contour: np.ndarray, depth: float) -> list[int]:
    """Interior maxima of a (3-tap smoothed) contour at least `depth` above both neighbouring minima."""
    smooth = np.convolve(np.pad(contour, 1, mode="edge"), np.ones(3) / 3, mode="valid")
    peaks, _ = _peaks_valleys(smooth, depth)
    return [p for p in peaks if 0 < p < smooth.size - 1]


def touching_cuts(img: np.ndarray, char_width_px: float, width: float | None = None,
                  depth: float | None = None) -> np.ndarray:
    """Cuts inside ink components wide enough to hold touching letters, (K,) sorted columns.

    An 8-connected component (ink > COMPONENT_LEVEL) wider than width x T_w (default TOUCH_WIDTH)
    holds letters that touch; where two of them join, the component's own upper contour (its
    top-most ink row, column by column) dips and its lower contour rises. Every such dip or rise
    at least depth px (default CONTOUR_DEPTH) below / above both neighbouring extremes is a cut.
    Narrower components (single letters) give none: a letter's inner valleys (the arches of m, n,
    u) would only add wrong splits.
    """
    width = TOUCH_WIDTH if width is None else width
    depth = CONTOUR_DEPTH if depth is None else depth
    lab, _ = ndimage.label(np.asarray(img) > COMPONENT_LEVEL, structure=np.ones((3, 3), bool))
    out: list[int] = []
    for k, box in enumerate(ndimage.find_objects(lab), 1):
        a, b = box[1].start, box[1].stop
        if b - a <= width * char_width_px:
            continue
        own = lab[:, a:b] == k
        h = own.shape[0]
        top = np.where(own.any(axis=0), own.argmax(axis=0), h).astype(np.float64)  # row index: down = larger
        bottom = np.where(own.any(axis=0), h - 1 - own[::-1].argmax(axis=0), -1).astype(np.float64)
        out += [a + p for p in _contour_extremes(top, depth)] + [a + p for p in _contour_extremes(-bottom, depth)]
    return np.unique(np.asarray(out, np.int64))


def candidate_cuts(img: np.ndarray, char_width_px: float, delta_ratio: float = OVERSEG_DELTA,
                   max_piece: float = MAX_PIECE, blank_threshold: float | None = None,
                   components: bool = True, touching: bool | None = None) -> np.ndarray:
    """Algorithm 1 tuned to over-segment: every cut a letter boundary may lie at, (C,) columns.

    Candidate cuts: the ends of the ink; the middle of every run of gap columns (profile <= T,
    as in local_peak_cuts: a single stroke crossing a column counts as a gap) and both ends of
    a blank run wider than 4 px; every valley of the smoothed profile at least delta_ratio * Delta
    below both neighbouring peaks; then, between consecutive cuts farther apart than
    max_piece * T_w, evenly spaced extra cuts (touching letters without a valley); with
    components, the cuts of component_cuts (letters overlapping in x) that lie more than
    COMPONENT_MERGE_PX from every other candidate cut; with touching (default TOUCHING_CUTS), the
    cuts of touching_cuts (letters joined inside one component) more than 1 px from every other.
    """
    img = np.asarray(img, dtype=np.float64)
    s = column_profile(img)
    cols = np.flatnonzero(s > 0.5)
    if cols.size == 0:
        raise InputError("image is blank (no ink found)")
    x0, x1 = int(cols[0]), int(cols[-1]) + 1
    if blank_threshold is None:
        blank_threshold = BLANK_STROKES * stroke_width(img)
    cuts = {x0, x1}
    low = s[x0:x1] <= blank_threshold
    edges = np.flatnonzero(np.diff(np.concatenate([[0], low.astype(np.int8), [0]])))
    blank = s[x0:x1] <= 0.5
    for a, b in zip(edges[::2], edges[1::2]):
        cuts.add(x0 + int((a + b) // 2))
        if b - a > 4 and blank[a:b].all():
            cuts.update((x0 + int(a), x0 + int(b)))
    smooth = np.convolve(np.pad(s, 1, mode="edge"), np.ones(3) / 3, mode="valid")[x0:x1]
    cuts.update(x0 + v for v in valley_cuts(smooth, delta_ratio))
    cuts = np.array(sorted(c for c in cuts if x0 <= c <= x1), dtype=np.int64)
    step = max(2.0, max_piece * char_width_px)
    out = [int(cuts[0])]
    for a, b in zip(cuts[:-1], cuts[1:]):
        n = int(np.ceil((b - a) / step))
        out += [int(round(a + (b - a) * k / n)) for k in range(1, n)] + [int(b)]
    out = np.unique(np.asarray(out, dtype=np.int64))
    if components:
        comp = component_cuts(img)
        comp = comp[(comp > x0) & (comp < x1)]
        near = np.abs(comp[:, None] - out[None, :]).min(axis=1) <= COMPONENT_MERGE_PX if comp.size else comp
        out = np.unique(np.concatenate([out, comp[~near]]))
    if TOUCHING_CUTS if touching is None else touching:
        touch = touching_cuts(img, char_width_px)
        touch = touch[(touch > out[0]) & (touch < out[-1])]
        if touch.size:
            near = np.abs(touch[:, None] - out[None, :]).min(axis=1) <= 1
            out = np.unique(np.concatenate([out, touch[~near]]))
    return out


def build_lattice(img: np.ndarray, char_width_px: float, span_min: float = SPAN_MIN, span_max: float = SPAN_MAX,
                  max_pieces: int = MAX_PIECES, **cut_kw) -> Lattice:
    """The over-segmentation lattice of a word image: candidate_cuts and every span of 1 ..
    max_pieces consecutive pieces whose width is span_min .. span_max x T_w and that holds ink
    (a span of one piece is always kept, so every column is covered)."""
    return lattice_from_cuts(img, candidate_cuts(img, char_width_px, **cut_kw), char_width_px,
                             span_min, span_max, max_pieces)


def lattice_from_cuts(img: np.ndarray, cuts: np.ndarray, char_width_px: float, span_min: float = SPAN_MIN,
                      span_max: float = SPAN_MAX, max_pieces: int = MAX_PIECES) -> Lattice:
    """The lattice over given cut columns (increasing): build_lattice's span rules."""
    cuts = np.asarray(cuts, dtype=np.int64)
    ink = np.concatenate([[0.0], np.cumsum(column_profile(img))])
    # every (i, j) with 1 <= j - i <= max_pieces, by end cut j, then start cut i (one array op per rule)
    j = np.repeat(np.arange(1, cuts.size), max_pieces)
    i = j - np.tile(np.arange(max_pieces, 0, -1), max(cuts.size - 1, 0))
    ok = i >= 0
    i, j = i[ok], j[ok]
    w = cuts[j] - cuts[i]
    single = j - i == 1  # a span of one piece is always kept
    ok = single | ((w <= span_max * char_width_px) & (w >= span_min * char_width_px)
                   & (ink[cuts[j]] - ink[cuts[i]] > 0.5))
    return Lattice(cuts, np.stack([i[ok], j[ok]], axis=1).astype(np.int64).reshape(-1, 2))


# --- Masking neighbours' ink in a span's crop ---

MASK_LEVEL = 0.3  # ink above this level forms the components whose share inside a span decides
MASK_INSIDE = 0.5  # a component with less than this share of its ink inside a span is masked out of it
MASK_COMPONENTS = True  # span_glyphs masks by default (WordRecognizer itself crops spans unmasked)


def ink_components(img: np.ndarray, level: float = MASK_LEVEL, everywhere: bool = False) -> tuple[np.ndarray, int]:
    """Every inked pixel (> 0.05) labelled with its 8-connected component of ink > level (the
    nearest one for faint fringe pixels; with everywhere, every pixel gets its nearest
    component); returns (labels (H, W) int, 0 = no ink; count)."""
    img = np.asarray(img, dtype=np.float32)
    lab, n = ndimage.label(img > level, structure=np.ones((3, 3), bool))
    if n == 0:
        return lab, 0
    idx = ndimage.distance_transform_edt(lab == 0, return_distances=False, return_indices=True)
    near = lab[idx[0], idx[1]]
    return (near if everywhere else np.where(img > 0.05, near, 0)), n


def span_masks(img: np.ndarray, x0: np.ndarray, x1: np.ndarray,
               inside: float = MASK_INSIDE) -> tuple[np.ndarray, np.ndarray]:
    """Which ink components each column range x0[k] .. x1[k]-1 keeps: those with at least
    `inside` of their ink (summed pixel values) in the range, and always the one with the most
    ink in the range (letters touching their neighbours form one component: it stays). Returns
    (labels (H, W) of ink_components, keep (K, n + 1) bool; column 0, the background, False)."""
    img = np.asarray(img, dtype=np.float32)
    lab, n = ink_components(img)
    x0, x1 = np.asarray(x0, np.int64), np.asarray(x1, np.int64)
    keep = np.zeros((x0.size, n + 1), bool)
    if n == 0 or x0.size == 0:
        return lab, keep
    h, w = img.shape
    per_col = np.bincount((lab * w + np.arange(w)[None, :]).ravel(), weights=img.ravel().astype(np.float64),
                          minlength=(n + 1) * w).reshape(n + 1, w)
    per_col[0] = 0.0
    cum = np.concatenate([np.zeros((n + 1, 1)), np.cumsum(per_col, axis=1)], axis=1)
    total = np.maximum(cum[:, -1], 1e-9)
    inside_ink = (cum[:, np.clip(x1, 0, w)] - cum[:, np.clip(x0, 0, w)]).T  # (K, n + 1)
    keep[:] = inside_ink / total[None, :] >= inside
    keep[np.arange(x0.size), inside_ink.argmax(axis=1)] = True
    keep[:, 0] = False
    return lab, keep


def span_glyphs(img: np.ndarray, lattice: Lattice, mask: bool | None = None) -> tuple[np.ndarray, np.ndarray,
                                                                                      np.ndarray]:
    """The 28 x 28 recognizer inputs of a lattice's spans, as recognition and training crop them.

    With mask (default MASK_COMPONENTS), a span's crop holds only the ink components
    (ink_components) kept by span_masks: a stroke of a neighbour reaching into the span (letters
    overlapping in x, a cut a few px off) is left out, the span's own letter is kept whole.
    Spans that give the same crop (same kept components, same ink columns) are normalized once,
    all in one hwr.data.normalize_spans call. Returns (glyphs (G, 28, 28): the distinct crops,
    inverse (K,): the crop of each kept span, kept (S,) bool: the spans that hold ink, in
    lattice order); without mask, the crops of hwr.data.normalize_spans over the image itself.
    """
    from hwr.data import ink_columns

    img = np.asarray(img, dtype=np.float32)
    mask = MASK_COMPONENTS if mask is None else mask
    x0, x1 = lattice.cuts[lattice.spans[:, 0]], lattice.cuts[lattice.spans[:, 1]]
    if mask and x0.size:
        lab, keep = span_masks(img, x0, x1)
        groups, gid = np.unique(keep, axis=0, return_inverse=True)
        gid = gid.ravel()
        pieces, offset = [], np.zeros(x0.size, np.int64)
        at = 0
        for g in range(len(groups)):  # each group's masked columns side by side on one canvas
            rows = np.flatnonzero(gid == g)
            lo, hi = int(x0[rows].min()), int(x1[rows].max())
            pieces.append(np.where(groups[g][lab[:, lo:hi]], img[:, lo:hi], 0.0).astype(np.float32))
            offset[rows] = at - lo
            at += hi - lo
        canvas, x0, x1 = np.concatenate(pieces, axis=1), x0 + offset, x1 + offset
    else:
        canvas = img
    c0, c1, kept = ink_columns(canvas, x0, x1)
    boxes, inverse = np.unique(np.stack([c0[kept], c1[kept]], axis=1).reshape(-1, 2), axis=0,
                               return_inverse=True)
    glyphs, _ = normalize_spans(canvas, boxes[:, 0], boxes[:, 1] + 1)
    return glyphs, inverse.ravel(), kept
