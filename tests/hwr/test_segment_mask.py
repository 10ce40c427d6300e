"""Masking the neighbours' ink components out of a lattice span's crop (hwr.segment.span_glyphs)."""

import numpy as np

from hwr import data as hd
from hwr.segment import Lattice, build_lattice, span_glyphs, span_masks


def _overlapping_pair():
    """Two separate letters overlapping in x: a bar at columns 2-11 (rows 6-23) and a hook whose
    top stroke reaches back over the bar's right end (columns 9-20, rows 2-3, not touching it)."""
    img = np.zeros((28, 26), np.float32)
    img[6:24, 2:4] = 1.0
    img[6:8, 2:12] = 1.0  # the bar's top reaches column 11
    img[14:24, 19:21] = 1.0
    img[14:16, 13:21] = 1.0  # the hook, apart from the bar, starting at column 13
    img[2:4, 9:21] = 1.0  # ... and its top stroke over the bar's end
    img[2:16, 19:21] = 1.0
    return img


def test_a_neighbours_stroke_reaching_into_the_span_is_masked():
    img = _overlapping_pair()
    lab, keep = span_masks(img, np.array([2]), np.array([13]))  # the bar's columns, hook stroke inside
    bar, hook = lab[10, 2], lab[20, 19]
    assert bar != hook and bar > 0 and hook > 0
    assert keep[0, bar] and not keep[0, hook] and not keep[0, 0]
    lat = Lattice(np.array([2, 13, 21]), np.array([[0, 1], [1, 2], [0, 2]]))
    glyphs, inverse, kept = span_glyphs(img, lat, mask=True)
    assert kept.all() and glyphs.shape[1:] == (28, 28)
    only_bar = np.where(lab == bar, img, 0.0)
    want, _ = hd.normalize_spans(only_bar, np.array([2]), np.array([13]))
    assert np.array_equal(glyphs[inverse[0]], want[0])
    plain, _ = hd.normalize_spans(img, np.array([2]), np.array([13]))
    assert not np.array_equal(glyphs[inverse[0]], plain[0])  # unmasked, the hook's stroke is in the crop
    # the whole pair keeps both letters: the same crop as without masking
    both, _ = hd.normalize_spans(img, np.array([2]), np.array([21]))
    assert np.array_equal(glyphs[inverse[2]], both[0])


def test_a_component_mostly_outside_is_kept_when_it_is_the_spans_main_ink():
    img = np.zeros((28, 30), np.float32)
    img[5:25, 2:28] = 0.0
    img[14:16, 2:28] = 1.0  # one long connected stroke (touching letters)
    img[5:25, 2:4] = 1.0
    lat = Lattice(np.array([2, 8, 28]), np.array([[0, 1], [1, 2]]))
    glyphs, inverse, kept = span_glyphs(img, lat, mask=True)
    assert kept.all()
    plain, pinv, _ = span_glyphs(img, lat, mask=False)
    assert np.array_equal(glyphs[inverse], plain[pinv])


def test_unmasked_span_glyphs_are_the_recognition_crops():
    rng = np.random.default_rng(0)
    img = np.zeros((28, 60), np.float32)
    for x in (3, 17, 31, 45):
        img[6:22, x: x + 2] = rng.uniform(0.5, 1.0)
        img[6:8, x: x + 10] = 1.0
    lat = build_lattice(img, 12.0)
    glyphs, inverse, kept = span_glyphs(img, lat, mask=False)
    x0, x1 = lat.cuts[lat.spans[:, 0]], lat.cuts[lat.spans[:, 1]]
    want, wkept = hd.normalize_spans(img, x0, x1)
    assert np.array_equal(kept, wkept) and np.array_equal(glyphs[inverse], want)
    mglyphs, minv, mkept = span_glyphs(img, lat, mask=True)
    assert mkept.sum() == minv.size and mglyphs.shape[0] <= minv.size
    assert np.all(mglyphs.reshape(len(mglyphs), -1).max(axis=1) > 0.05)
