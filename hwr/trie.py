"""The dictionary trie: one dictionary neuron per prefix, built vectorized (§2.2.4, Fig. 2.4).

Owns: the prefix tree of a word list as flat arrays (node 0 is the root, the empty prefix;
nodes are numbered breadth first, so the children of every node are one contiguous range),
the per-node statistics (depth, last letter, parent, number of dictionary words through the
node, whether a word ends there) and the link matrices of the belief network as
scipy.sparse CSR arrays:

- prediction links  P[p, n] = ln P(c_n | prefix p), parent p -> child n (one per non-root node),
- feedback links    F[p, b] = ln P(next letter b | prefix p), dictionary neuron -> letter b,
- letter links      L[n, b] = 1 when node n ends in letter b (interpretation -> dictionary),
- end links         ln P(end | n) = ln(1[word ends at n] / count(n)).

With all words equally likely, sum of a word's prediction links plus its end link is
-ln(len(words)): the trie prior is uniform over words. No Python loop runs over nodes or
words of the dictionary (only over the <= 22 depths).

Must not: import any UAV package or torch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse

from hwr import ALPHABET
from hwr.errors import InputError


@dataclass
class Trie:
    """Prefix tree of `words` (sorted, unique, a-z). Arrays are indexed by node id."""

    words: list[str]
    depth: np.ndarray  # (N,) int16, 0 for the root
    letter: np.ndarray  # (N,) int8, 0..25, -1 for the root
    parent: np.ndarray  # (N,) int32, -1 for the root
    count: np.ndarray  # (N,) int32, dictionary words whose prefix is this node
    word_id: np.ndarray  # (N,) int32, index into words of the word ending here, else -1
    child_start: np.ndarray  # (N,) int32, children are child_start[n] .. child_end[n]-1
    child_end: np.ndarray  # (N,) int32
    word_node: np.ndarray  # (len(words),) int32, node where each word ends
    prediction: sparse.csr_array  # (N, N) ln P(child | parent)
    feedback: sparse.csr_array  # (N, 26) ln P(next letter | prefix)
    letter_links: sparse.csr_array  # (N, 26) 1 where the node ends in that letter

    @property
    def n_nodes(self) -> int:
        """Number of dictionary neurons, the root (empty prefix) included."""
        return int(self.depth.size)

    @property
    def log_end(self) -> np.ndarray:
        """(N,) ln P(word ends here | prefix); -inf where no word ends."""
        with np.errstate(divide="ignore"):
            return np.where(self.word_id >= 0, -np.log(np.maximum(self.count, 1)), -np.inf)

    def prefix(self, node: int) -> str:
        """The prefix a node stands for (walks up the parents; for tests and display)."""
        out = []
        while node > 0:
            out.append(ALPHABET[self.letter[node]])
            node = int(self.parent[node])
        return "".join(reversed(out))

    def find(self, prefix: str) -> int:
        """Node id of a prefix, or -1 when no dictionary word starts with it."""
        node = 0
        for ch in prefix:
            k = ALPHABET.find(ch)
            lo, hi = self.child_start[node], self.child_end[node]
            kids = np.flatnonzero(self.letter[lo:hi] == k)
            if k < 0 or kids.size == 0:
                return -1
            node = int(lo + kids[0])
        return node


def build_trie(words: list[str]) -> Trie:
    """Build the trie of a word list (duplicates dropped; a-z only, else InputError)."""
    words = sorted(set(words))
    if not words:
        raise InputError("dictionary is empty")
    if "" in words:
        raise InputError("dictionary contains an empty word")
    lens = np.fromiter((len(w) for w in words), np.int64, len(words))
    max_len = int(lens.max())
    blob = "".join(w.ljust(max_len, "{") for w in words).encode("ascii", errors="replace")
    codes = np.frombuffer(blob, np.uint8).reshape(len(words), max_len).astype(np.int16) - ord("a")
    valid = np.arange(max_len)[None, :] < lens[:, None]
    outside = ((codes < 0) | (codes > 25)) & valid
    if outside.any():
        bad = words[int(np.flatnonzero(outside.any(axis=1))[0])]
        raise InputError(f"dictionary word {bad!r} has a character outside a-z")
    # lcp[i]: length of the common prefix of words i-1 and i (sorted order).
    same = np.cumprod((codes[1:] == codes[:-1]) & valid[1:] & valid[:-1], axis=1)
    lcp = np.concatenate([[0], same.sum(axis=1)])
    # A prefix (word i, depth d) is a new node iff d > lcp[i]; ids breadth first by depth.
    is_new = valid & (np.arange(1, max_len + 1)[None, :] > lcp[:, None])
    per_depth = is_new.sum(axis=0)
    offsets = 1 + np.concatenate([[0], np.cumsum(per_depth)[:-1]])
    ids = np.where(is_new, np.cumsum(is_new, axis=0) - 1 + offsets[None, :], -1)
    node_of = np.maximum.accumulate(ids, axis=0)  # forward fill: shared prefixes inherit
    node_of = np.where(valid, node_of, -1).astype(np.int64)
    n = 1 + int(per_depth.sum())
    depth = np.zeros(n, np.int16)
    letter = np.full(n, -1, np.int8)
    parent = np.full(n, -1, np.int32)
    r, d = np.nonzero(is_new)
    nid = ids[r, d]
    depth[nid] = d + 1
    letter[nid] = codes[r, d]
    parent[nid] = np.where(d > 0, node_of[r, np.maximum(d - 1, 0)], 0)
    count = np.bincount(node_of[valid], minlength=n).astype(np.int32)
    count[0] = len(words)
    word_node = node_of[np.arange(len(words)), lens - 1].astype(np.int32)
    word_id = np.full(n, -1, np.int32)
    word_id[word_node] = np.arange(len(words), dtype=np.int32)
    # Breadth-first numbering keeps every node's children contiguous and parent-ordered.
    kids = np.arange(1, n)
    child_start = np.searchsorted(parent[kids], np.arange(n), side="left").astype(np.int32) + 1
    child_end = np.searchsorted(parent[kids], np.arange(n), side="right").astype(np.int32) + 1
    logp = np.log(count[kids] / count[parent[kids]])
    prediction = sparse.csr_array((logp, (parent[kids], kids)), shape=(n, n))
    feedback = sparse.csr_array((logp, (parent[kids], letter[kids].astype(np.int64))), shape=(n, 26))
    letter_links = sparse.csr_array((np.ones(n - 1), (kids, letter[kids].astype(np.int64))),
                                    shape=(n, 26))
    return Trie(words=words, depth=depth, letter=letter, parent=parent, count=count,
                word_id=word_id, child_start=child_start, child_end=child_end,
                word_node=word_node, prediction=prediction, feedback=feedback,
                letter_links=letter_links)
