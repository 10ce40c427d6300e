"""Eq. 2.1: the as-written update on a tiny trie by hand, and the log-domain reading ranks the right word."""

import numpy as np
import pytest

from hwr import ALPHABET
from hwr.eq21 import Eq21Network, EqParams
from hwr.errors import InputError
from hwr.trie import build_trie


def one_hot(word, p=0.9):
    out = np.full((len(word), 26), (1 - p) / 25)
    for t, c in enumerate(word):
        out[t, ALPHABET.index(c)] = p
    return out


def test_as_written_matches_the_equation_by_hand():
    trie = build_trie(["ab", "ac"])
    prm = EqParams(bandgap=0.5, alpha=0.3, p0=0.1, iterations=1, variant="as_written", top_k=26)
    net = Eq21Network(trie, np.eye(26), prm)
    u = np.zeros(26)
    u[0] = 1.0  # the observation is certainly an 'a'
    level = np.zeros(trie.n_nodes)
    level[0] = 1.0
    new = net._step(level, u)
    a, ab = trie.find("a"), trie.find("ab")
    lp0 = np.log(0.1)
    # node 'a': prediction from the root (I = 1, P = 1), input link (u = 1), feedback from 'ab' and 'ac'
    # (both at 0, P = 1/2 each), no memory yet
    want_a = (1 * (np.log(1.0) - lp0) + lp0 + 0.5) + (1 * -lp0 + lp0 + 0.5) \
        + 2 * (0 * -lp0 - np.log(0.5) + lp0 + 0.5)
    assert new[a] == pytest.approx(want_a)
    # node 'ab': parent 'a' at 0, input u('b') = 0, no children
    want_ab = (0 * (np.log(0.5) - lp0) + lp0 + 0.5) + (0 * -lp0 + lp0 + 0.5)
    assert new[ab] == pytest.approx(want_ab)
    assert new[0] == 1.0


def test_log_domain_ranks_the_observed_word_first():
    words = ["cat", "car", "cart", "dog", "cut", "at"]
    trie = build_trie(words)
    net = Eq21Network(trie, np.eye(26) + 0.01, EqParams(bandgap=1.0, alpha=0.5))
    for w in ("cat", "cart", "dog"):
        ids, el = net.run(one_hot(w))
        assert trie.words[ids[0]] == w
        assert np.all(np.diff(el) <= 0)


def test_p0_cancels_in_the_log_domain_reading():
    trie = build_trie(["cat", "car", "cut", "dog"])
    a = Eq21Network(trie, np.eye(26) + 0.01, EqParams(p0=0.01)).run(one_hot("cat", 0.6))
    b = Eq21Network(trie, np.eye(26) + 0.01, EqParams(p0=0.3)).run(one_hot("cat", 0.6))
    assert np.array_equal(a[0], b[0]) and np.allclose(a[1], b[1])


def test_bad_parameters_and_inputs():
    trie = build_trie(["cat"])
    with pytest.raises(InputError):
        Eq21Network(trie, np.eye(26), EqParams(variant="nope"))
    with pytest.raises(InputError):
        Eq21Network(trie, np.eye(26), EqParams(p0=1.5))
    with pytest.raises(InputError):
        Eq21Network(trie, np.eye(26)).run(np.full((2, 26), np.nan))
