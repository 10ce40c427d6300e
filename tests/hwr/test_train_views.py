"""The lattice-span training views: labels and weights from the composed word's letters."""

import numpy as np
import pytest

from hwr import ALPHABET
from hwr import letters as hl
from hwr import trainset as ts


def test_span_labels_majority_share_and_coverage():
    boxes = ((0, 10), (8, 20))  # the two letters overlap in columns 8-9
    ink = [np.ones(10), np.ones(12)]  # column sums of each letter's own ink
    cuts = np.array([0, 5, 9, 20])
    spans = np.array([[0, 2], [0, 1], [1, 3], [2, 3], [0, 3]])
    lab, wt = ts.span_labels(spans, cuts, ink, boxes)
    assert lab.tolist() == [0, 0, 1, 1, 1]
    # [0, 9): letter 0 has 9 of its 10 columns, letter 1 one column -> share 0.9, coverage 0.9
    assert wt[0] == pytest.approx(0.9 * 1.0)
    # [0, 5): letter 0 alone, half of it -> share 1, coverage 0.5 -> 0.5 / 0.7
    assert wt[1] == pytest.approx(0.5 / 0.7)
    # [5, 20): letter 0 has 5 columns, letter 1 all 12 -> share 12/17, full coverage
    assert wt[2] == pytest.approx(12 / 17)
    # [9, 20): letter 0 column 9, letter 1 11 of 12 -> share 11/12, coverage 11/12
    assert wt[3] == pytest.approx(11 / 12)
    # the whole word: letter 1 has the most ink, but shares the span with all of letter 0
    assert wt[4] == pytest.approx(12 / 22)
    assert np.all((wt > 0) & (wt <= 1))


def _small_pool():
    files = hl.split_files("omniglot_latin", "train")
    pool = {k: [] for k in range(26)}
    for c in "abno":
        pool[ALPHABET.index(c)] = [hl.letter_ink(p) for p in files[c][:3]]
    return pool


def test_lattice_views_are_recognizer_inputs_of_the_words_letters():
    pool = _small_pool()
    words = ["banana", "noon", "bob", "zebra"]  # zebra has no letters in the pool: never drawn
    x, y, w = ts.lattice_views(pool, 6, 10.0, np.random.default_rng(3), words, spans_per_word=20)
    assert x.shape[1:] == (28, 28) and x.dtype == np.float32
    assert len(x) == len(y) == len(w) and 0 < len(x) <= 6 * 20
    assert set(y.tolist()) <= {ALPHABET.index(c) for c in "abno"}
    assert np.all((w >= 0.15) & (w <= 1.0))
    assert x.min() >= 0.0 and x.max() <= 1.0 and np.all(x.reshape(len(x), -1).max(axis=1) > 0.05)
    x2, y2, w2 = ts.lattice_views(pool, 6, 10.0, np.random.default_rng(3), words, spans_per_word=20)
    assert np.array_equal(x, x2) and np.array_equal(y, y2) and np.array_equal(w, w2)


def test_lattice_views_take_each_word_from_one_source():
    pool = _small_pool()
    other = {k: [] for k in range(26)}
    other[ALPHABET.index("o")] = pool[ALPHABET.index("o")]  # this source can spell no word but "oo"
    x, y, w = ts.lattice_views([pool, other], 8, 10.0, np.random.default_rng(4), ["banana", "oo"],
                               spans_per_word=10)
    assert len(x) > 0 and set(y.tolist()) <= {ALPHABET.index(c) for c in "abno"}
    x1, _, _ = ts.lattice_views([other], 3, 10.0, np.random.default_rng(4), ["banana"])
    assert len(x1) == 0  # no word can be composed from that source alone


def test_masked_span_ink_counts_only_the_kept_components():
    from hwr.segment import Lattice

    img = np.zeros((28, 26), np.float32)
    left = np.zeros_like(img)
    left[6:24, 2:4] = 1.0
    left[6:8, 2:12] = 1.0  # reaches over the right letter's start
    right = np.zeros_like(img)
    right[14:24, 19:21] = 1.0
    right[2:4, 9:21] = 1.0  # its top stroke over the left letter's end, not touching it
    right[2:16, 19:21] = 1.0
    img = np.maximum(left, right)
    lat = Lattice(np.array([2, 13, 21]), np.array([[0, 1], [1, 2], [0, 2]]))
    ink = ts.masked_span_ink(img, lat, [left, right])
    # span [2, 13): only the left letter's component is kept (the right one lies mostly outside)
    assert ink[0, 0] == pytest.approx(left.sum()) and ink[0, 1] == 0.0
    # span [13, 21): the left letter has no ink there; the right keeps its part inside the columns
    assert ink[1, 0] == 0.0 and ink[1, 1] == pytest.approx(right[:, 13:21].sum())
    assert ink[2].tolist() == pytest.approx([left.sum(), right.sum()])
    lab, wt = ts.ink_labels(ink, np.array([left.sum(), right.sum()]))
    assert lab.tolist() == [0, 1, 1] and wt[0] == pytest.approx(1.0)


def test_masked_lattice_views_are_seeded_and_labelled():
    pool = _small_pool()
    words = ["banana", "noon", "bob"]
    x, y, w = ts.lattice_views(pool, 5, 10.0, np.random.default_rng(5), words, spans_per_word=20, mask_p=1.0)
    assert x.shape[1:] == (28, 28) and len(x) == len(y) == len(w) > 0
    assert set(y.tolist()) <= {ALPHABET.index(c) for c in "abno"}
    assert np.all((w >= 0.15) & (w <= 1.0 + 1e-6)) and np.all(x.reshape(len(x), -1).max(axis=1) > 0.05)
    x2, y2, w2 = ts.lattice_views(pool, 5, 10.0, np.random.default_rng(5), words, spans_per_word=20, mask_p=1.0)
    assert np.array_equal(x, x2) and np.array_equal(y, y2) and np.array_equal(w, w2)
