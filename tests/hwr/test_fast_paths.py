"""The fast recognition paths against their plain forms, on validation-writer words with the shipped
model and dictionary: the glyphs of the distinct span boxes, and the candidate set."""

import numpy as np
import pytest

from hwr import letters
from hwr.data import ink_columns, normalize_glyph
from hwr.postprocess import length_bounds
from hwr.recognize import WordRecognizer


@pytest.fixture(scope="module")
def wr():
    return WordRecognizer.load()


@pytest.fixture(scope="module")
def words():
    out = []
    for k, (src, word) in enumerate((("omniglot_latin", "window"), ("emnist_sample", "garden"))):
        img, _, _ = letters.compose_word(word, letters.split_files(src, "val"), np.random.default_rng(20 + k))
        out.append(img)
    return out


def test_each_span_gets_the_letter_scores_of_its_own_glyph(wr, words):
    for img in words:
        o = wr.observe_lattice(img)
        norm = wr.normalized(wr._checked(img))  # the image recognition segments
        cuts, spans = o.lattice.cuts, o.lattice.spans
        c0, c1, kept = ink_columns(norm, cuts[spans[:, 0]], cuts[spans[:, 1]])
        assert kept.all()
        glyphs = np.stack([normalize_glyph(norm[:, a: b + 1]) for a, b in zip(c0, c1)])
        plain = wr.recognizer.probabilities(glyphs)
        assert np.allclose(o.probs, plain, rtol=0, atol=1e-5)


def test_the_candidates_are_the_head_of_the_full_ranking(wr, words):
    post = wr.eq_post
    for img in words:
        o = wr.observe_lattice(img)
        ink = np.flatnonzero(o.profile > 0.5)
        min_len, max_len = length_bounds(float(ink[-1] - ink[0] + 1), wr.char_width)
        ids, el = wr.lattice_net.run(o.lattice.cuts, o.lattice.spans, o.probs, max_len=max_len, min_len=min_len)
        keep = int(min(np.sum(el >= el[0] - post.theta), post.max_candidates))
        c = wr.recognize(observed=o)
        assert c.words == [wr.trie.words[i] for i in ids[:keep]]
        assert np.array_equal(c.scores, el[:keep])
