"""Dictionary trie: neuron counts (Fig. 2.4), links, vectorized construction."""

import numpy as np
import pytest

from hwr import data as hd
from hwr.trie import build_trie

# A 15-word dictionary in the spirit of Fig. 2.4 (shared prefixes, words that are prefixes).
FIFTEEN = ["a", "ad", "add", "admin", "admit", "adman", "bat", "bath", "bathe", "bats",
           "cat", "cater", "catch", "do", "dog"]


def brute_prefixes(words):
    return {w[:d] for w in words for d in range(1, len(w) + 1)}


def test_fifteen_word_neuron_counts_match_brute_force():
    t = build_trie(FIFTEEN)
    pref = brute_prefixes(FIFTEEN)
    assert t.n_nodes == len(pref) + 1  # + root
    assert sorted(t.prefix(n) for n in range(1, t.n_nodes)) == sorted(pref)
    assert int((t.word_id >= 0).sum()) == 15
    # per depth: number of distinct prefixes of that length
    for d in range(1, 6):
        assert int((t.depth == d).sum()) == len({p for p in pref if len(p) == d})
    # words through a node
    assert t.count[t.find("ad")] == 5 and t.count[t.find("bat")] == 4 and t.count[0] == 15
    assert t.find("adx") == -1 and t.prefix(t.find("cater")) == "cater"


def test_children_are_contiguous_and_links_are_conditional_probabilities():
    t = build_trie(FIFTEEN)
    for n in range(t.n_nodes):
        kids = np.flatnonzero(t.parent == n)
        assert list(kids) == list(range(t.child_start[n], t.child_end[n]))
    pred = t.prediction
    assert pred.nnz == t.n_nodes - 1  # ln 1 = 0 links (only children) are stored explicitly
    rows = np.repeat(np.arange(t.n_nodes), np.diff(pred.indptr))
    p_next = np.bincount(rows, weights=np.exp(pred.data), minlength=t.n_nodes)
    p_end = np.where(t.word_id >= 0, 1.0 / t.count, 0.0)
    has_kids = t.child_end > t.child_start
    assert np.allclose((p_next + p_end)[has_kids | (t.word_id >= 0)], 1.0)
    # feedback links carry the same log probabilities, indexed by letter
    fb = t.feedback.toarray()
    n = t.find("ad")
    assert np.isclose(np.exp(fb[n, ord("m") - 97]), 3 / 5)


def test_word_prior_is_uniform():
    t = build_trie(FIFTEEN)
    pred = t.prediction.tocsc()
    for k in range(len(t.words)):
        node, total = t.word_node[k], t.log_end[t.word_node[k]]
        while node > 0:
            total += pred[t.parent[node], node]
            node = t.parent[node]
        assert np.isclose(total, -np.log(15))


def test_full_dictionary_trie():
    words = hd.load_words()
    t = build_trie(words)
    assert t.n_nodes == len(brute_prefixes(words)) + 1 == 143638
    assert sum(len(w) for w in words) == 484569  # prefix occurrences before sharing
    assert all(t.prefix(t.word_node[i]) == words[i] for i in range(0, len(words), 613))


def test_bad_dictionaries():
    with pytest.raises(ValueError):
        build_trie([])
    with pytest.raises(ValueError, match="outside a-z"):
        build_trie(["cross-bun", "bun"])
