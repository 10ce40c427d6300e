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


def _reference_run(nw, cuts, spans, probs, max_len, min_len=1):
    """Eq. 2.1 over the lattice written plainly: every link summed per target, then the beam and
    max_active applied (what LatticeNetwork.run computes with its pruning before the sums)."""
    p, trie = nw.params, nw.trie
    lu = nw.evidence(probs, (cuts[spans[:, 1]] - cuts[spans[:, 0]]).astype(float))
    states = {0: {0: 0.0}}
    for j in sorted(set(spans[:, 1].tolist())):
        acc = {}
        for s in np.flatnonzero(spans[:, 1] == j):
            for node, val in states.get(int(spans[s, 0]), {}).items():
                for kid in range(trie.child_start[node], trie.child_end[node]):
                    if trie.depth[kid] <= max_len:
                        acc.setdefault(kid, []).append(val + np.log(trie.count[kid] / trie.count[node])
                                                       + 2 * p.bandgap + lu[s, trie.letter[kid]])
                if node > 0:
                    acc.setdefault(node, []).append(val + np.log(1 - p.alpha) + lu[s, trie.letter[node]])
        sums = {t: np.logaddexp.reduce(v) for t, v in acc.items() if np.isfinite(np.max(v))}
        if sums:
            best = max(sums.values())
            kept = sorted(((v, t) for t, v in sums.items() if v >= best - p.beam), reverse=True)[: p.max_active]
            states[j] = {t: v for v, t in kept}
    last = states.get(int(cuts.size - 1), {})
    scored = [(v + trie.log_end[t], trie.word_id[t]) for t, v in last.items()
              if trie.word_id[t] >= 0 and trie.depth[t] >= min_len]
    return sorted(scored, reverse=True)


def test_pruning_before_the_sums_is_exact():
    from hwr.data import load_words

    words = load_words()[::20]  # about 2,900 words
    rng = np.random.default_rng(4)
    for max_active, beam in ((25, 12.0), (400, 3.0)):
        nw = LatticeNetwork(build_trie(words), np.eye(26) + 0.05,
                            LatticeParams(geometry=0.0, max_active=max_active, beam=beam))
        cuts, spans, _ = lattice_for(list("abcdefg"))
        probs = rng.dirichlet(np.full(26, 0.3), size=len(spans))
        ids, el = nw.run(cuts, spans, probs, max_len=9)
        ref = _reference_run(nw, cuts, spans, probs, max_len=9)
        assert len(ids) == len(ref) > 0
        assert np.allclose(el, [v for v, _ in ref], rtol=0, atol=1e-9)
        assert sorted(ids[:10].tolist()) == sorted(int(i) for _, i in ref[:10])


def test_recognize_many_gives_what_recognize_gives():
    from hwr import synth
    from hwr.recognize import WordRecognizer

    wr = WordRecognizer.load()
    rng = np.random.default_rng(2)
    images = [synth.synth_word(w, rng, "val").image for w in ("house", "apple", "zebra")]
    many = wr.recognize_many(images, chunk=2)
    for img, c in zip(images, many):
        one = wr.recognize(img)
        assert one.words == c.words and np.allclose(one.scores, c.scores, rtol=0, atol=1e-9)


def test_the_shipped_recognizer_gives_the_plain_sums_on_validation_words():
    """The fast run (linear domain, one exp per active prefix) against the plain per-link sums, on
    words composed from validation writers of both letter sets, with the shipped model and dictionary."""
    from hwr import letters
    from hwr.postprocess import length_bounds
    from hwr.recognize import WordRecognizer

    wr = WordRecognizer.load()
    nw = wr.lattice_net
    for k, src in enumerate(("omniglot_latin", "emnist_sample")):
        pool = letters.split_files(src, "val")
        img, _, _ = letters.compose_word(("nothing", "weather")[k], pool, np.random.default_rng(k))
        o = wr.observe_lattice(img)
        ink = np.flatnonzero(o.profile > 0.5)
        min_len, max_len = length_bounds(float(ink[-1] - ink[0] + 1), wr.char_width)
        lat = o.lattice
        ids, el = nw.run(lat.cuts, lat.spans, o.probs, max_len=max_len, min_len=min_len)
        ref = _reference_run(nw, lat.cuts, lat.spans, o.probs, max_len=max_len, min_len=min_len)
        assert len(ids) == len(ref) > 20
        assert np.allclose(el, [v for v, _ in ref], rtol=0, atol=1e-9)
        assert ids[:20].tolist() == [int(i) for _, i in ref[:20]]


def test_observe_lattices_timings_count_the_stages_and_sizes():
    from hwr import synth
    from hwr.recognize import WordRecognizer

    wr = WordRecognizer.load()
    img = synth.synth_word("garden", np.random.default_rng(5), "val").image
    t: dict = {}
    o = wr.observe_lattices([img], timings=t)[0]
    assert {"normalize_ink", "lattice", "glyphs", "lenet"} <= set(t) and all(t[k] >= 0 for k in ("lattice", "lenet"))
    assert t["spans"] == len(o.lattice.spans) and t["cuts"] == o.lattice.cuts.size
    assert 0 < t["glyphs_scored"] <= t["spans"] and t["columns"] > 0
    plain = wr.observe_lattices([img])[0]
    assert np.array_equal(plain.probs, o.probs)


def test_moving_a_cuts_reference_up_gives_the_same_sums(monkeypatch):
    """With RESCALE_LN below 0 every later span into a cut whose reference lies above the first one's
    moves that cut's reference (the path that keeps the weights finite): the same plain sums."""
    import hwr.eq21 as eq21
    from hwr.data import load_words

    monkeypatch.setattr(eq21, "RESCALE_LN", -1.0)
    nw = LatticeNetwork(build_trie(load_words()[::20]), np.eye(26) + 0.05, LatticeParams(geometry=0.0))
    cuts, spans, _ = lattice_for(list("abcdefg"))
    probs = np.random.default_rng(5).dirichlet(np.full(26, 0.3), size=len(spans))
    ids, el = nw.run(cuts, spans, probs, max_len=9)
    ref = _reference_run(nw, cuts, spans, probs, max_len=9)
    assert len(ids) == len(ref) > 0
    assert np.allclose(el, [v for v, _ in ref], rtol=0, atol=1e-9)


def test_lattice_spans_follow_the_rules_one_by_one():
    # lattice_from_cuts builds its spans with array operations: the same spans as the rules read one pair at a time
    from hwr.segment import column_profile, lattice_from_cuts

    rng = np.random.default_rng(0)
    for _ in range(50):
        w = int(rng.integers(5, 160))
        img = (rng.random((28, w)) < 0.2).astype(np.float32)
        img[:, rng.random(w) < 0.3] = 0.0
        cuts = np.unique(rng.integers(0, w + 1, size=int(rng.integers(2, 30))))
        pieces = int(rng.integers(1, 8))
        ink = np.concatenate([[0.0], np.cumsum(column_profile(img))])
        want = [(i, j) for j in range(1, cuts.size) for i in range(max(0, j - pieces), j)
                if j - i == 1 or (6.0 <= cuts[j] - cuts[i] <= 32.0 and ink[cuts[j]] - ink[cuts[i]] > 0.5)]
        got = lattice_from_cuts(img, cuts, 20.0, span_min=0.3, span_max=1.6, max_pieces=pieces).spans
        assert [tuple(s) for s in got.tolist()] == want
