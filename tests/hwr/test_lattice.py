"""The over-segmentation lattice and eq. 2.1 over it: cuts, spans, and the merge of split letters."""

import numpy as np
import pytest

from hwr import ALPHABET
from hwr.eq21 import LatticeNetwork, LatticeParams
from hwr.errors import InputError
from hwr.segment import build_lattice, candidate_cuts
from hwr.trie import build_trie


def blocks(*spans, h=28, w=None):
    img = np.zeros((h, w or max(b for _, b in spans) + 2), np.float32)
    for a, b in spans:
        img[4:24, a:b] = 1.0
    return img


def test_blank_gap_and_ink_ends_are_cuts():
    # solid blocks: every ink column holds 20 px, so gaps are the blank columns only (T = 0.5)
    cuts = candidate_cuts(blocks((2, 12), (20, 30)), char_width_px=20.0, blank_threshold=0.5)
    assert cuts[0] == 2 and cuts[-1] == 30
    assert 16 in cuts  # the middle of the blank run
    assert {12, 20} <= set(cuts)  # a blank run wider than 4 px: both ends too


def test_touching_letters_without_a_valley_get_evenly_spaced_cuts():
    cuts = candidate_cuts(blocks((2, 42)), char_width_px=20.0, max_piece=0.45, blank_threshold=0.5)
    assert cuts[0] == 2 and cuts[-1] == 42
    assert np.max(np.diff(cuts)) <= 9  # pieces of at most 0.45 T_w


def test_spans_respect_width_limits_and_cover_the_word():
    lat = build_lattice(blocks((2, 42)), 20.0, span_min=0.3, span_max=1.6, max_pieces=6, blank_threshold=0.5)
    i, j = lat.spans[:, 0], lat.spans[:, 1]
    w = lat.cuts[j] - lat.cuts[i]
    assert np.all(i < j) and np.all(np.diff(j) >= 0)
    multi = j - i > 1
    assert np.all(w[multi] <= 1.6 * 20 + 1e-9) and np.all(w[multi] >= 0.3 * 20 - 1e-9)
    assert {(k, k + 1) for k in range(lat.cuts.size - 1)} <= set(map(tuple, lat.spans))  # every piece
    assert len(lat.observations()) == lat.spans.shape[0]


def one_hot(c, p=0.9):
    v = np.full(26, (1 - p) / 25)
    v[ALPHABET.index(c)] = p
    return v


def lattice_for(pieces, merged=None):
    """Cuts 0, 10, 20, ...; pieces = the letter each one-piece span shows; merged = {(i, j): letter}."""
    n = len(pieces)
    cuts = np.arange(n + 1) * 10
    spans, probs = [], []
    for j in range(1, n + 1):
        for i in range(max(0, j - 3), j):
            spans.append((i, j))
            c = pieces[i] if j - i == 1 else (merged or {}).get((i, j))
            probs.append(one_hot(c) if c else np.full(26, 1 / 26))
    return cuts, np.array(spans), np.array(probs)


def net(words, **kw):
    prm = LatticeParams(geometry=0.0, **kw)
    return LatticeNetwork(build_trie(words), np.eye(26) + 0.01, prm), build_trie(words)


def test_clean_lattice_ranks_the_written_word_first():
    nw, trie = net(["cat", "car", "cart", "dog", "at", "coat"])
    for w in ("cat", "cart", "dog"):
        ids, el = nw.run(*lattice_for(list(w)))
        assert trie.words[ids[0]] == w and np.all(np.diff(el) <= 0)


def test_a_letter_split_in_two_pieces_is_merged():
    # "dog" with its 'o' cut in two pieces that each look like 'c'; only the two pieces together look like 'o'
    nw, trie = net(["dog", "dig", "dug"], bandgap=1.0)
    ids, el = nw.run(*lattice_for(["d", "c", "c", "g"], merged={(1, 3): "o"}))
    assert trie.words[ids[0]] == "dog" and el[0] > el[1] + 1.0
    ids, el = nw.run(*lattice_for(["d", "c", "c", "g"]))  # the merged span says nothing: no preference
    assert np.allclose(el, el[0])


def test_length_bounds_and_bad_input():
    nw, trie = net(["cat", "cart"])
    cuts, spans, probs = lattice_for(list("cart"))
    ids, _ = nw.run(cuts, spans, probs, max_len=3)
    assert all(len(trie.words[i]) <= 3 for i in ids)
    with pytest.raises(InputError):
        nw.run(cuts, spans, probs[:-1])
    with pytest.raises(InputError):
        nw.run(cuts, spans, np.full_like(probs, np.nan))
