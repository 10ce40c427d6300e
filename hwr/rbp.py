"""Recurrent belief propagation over the dictionary trie (§2.2.4, eq. 2.1).

Owns: the three neuron populations and their update, evaluated once per observation
(segment or window), left to right:

- input neurons (26): the recognizer's 6 most likely letters of the observation, their
  probabilities renormalized to sum 1 (x_t);
- interpretation neurons (26): u_t(b) = sum_a x_t(a) C[a, b], C the recognizer's confusion
  statistics from training (C[a, b] = P(output a | true letter b)), normalized to sum 1;
- dictionary neurons (one per trie prefix): excitation levels el_t(n), the update below,
  normalized over the population after every input.

The excitation update (eq. 2.1, in the linear domain E = exp(el)) sums three kinds of links
into every dictionary neuron n with last letter c_n, parent p and grandparent g:

    E_t(n) = alpha * E_{t-1}(n) * [(1 - eta) u_t(c_n) + eta / 26]                 memory
           + e^B * u_t(c_n) * P(c_n | p) * E_{t-1}(p)                             prediction
           + delta * e^{2B} * u_t(c_n) * P(c_n | p) * P(c_p | g) * E_{t-1}(g)      feedback
    E_t <- E_t / sum(E_t)

(plus the optional merge link described below). alpha is the memory decay (a neuron keeps
part of its excitation when an observation is a repeat of its own letter or a spurious
insertion), B is the bandgap (each link of the word
that is supported by an input adds B to the log excitation, so an interpretation that
explains more inputs with letters beats one that explains fewer), and the feedback term
lets an active prefix complete one letter the recognizer missed (a deletion) through its
feedback link to that letter's interpretation neuron. When the segmentation split one letter
into two consecutive segments, an optional merge link adds
mu * e^B * u^m_t(c_n) * P(c_n | p) * E_{t-2}(p) / Z_{t-1}, with u^m_t the interpretation of
the recognizer's output for the two segments taken as one glyph and Z_{t-1} the normalizer of
the previous input (so that states of different inputs are combined consistently). Replacement errors are absorbed by
the top-6 inputs and the confusion links. A word's final excitation adds its end link
ln P(end | n). The update runs on the active neurons only (a relative beam), gathering
rows of the CSR link matrices with array operations: no Python loop over neurons.

Pre-processing constraints (§2.2.5) are options of `run`: the word length bound (depth <=
max_len, length >= min_len) and the start-end position constraint (with it, a word starts
at the first input and ends at the last; without it, the root stays excited so a word may
start at any input, and a word's score is its best excitation at any input).

Must not: import any UAV package or torch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hwr.errors import InputError
from hwr.trie import Trie


@dataclass(frozen=True)
class RBPParams:
    """Parameters of the belief network (defaults tuned on validation-writer words)."""

    alpha: float = 0.8
    """memory decay: weight of a neuron's own excitation carried to the next input"""
    bandgap: float = -0.5
    """B, ln-excitation added for every input-supported link along a word"""
    deletion: float = 0.04
    """delta, weight of the feedback completion of one missed letter"""
    junk: float = 0.5
    """eta, probability that a repeated input is unrelated to the neuron's letter"""
    merge: float = 0.5
    """mu, weight of the merge link (two consecutive segments read as one letter)"""
    merge3: float = 0.0
    """weight of the three-segment merge link (measured no better on validation words: off)"""
    top_k: int = 6
    """letters per observation passed to the input neurons"""
    evidence_power: float = 1.0
    """exponent on the interpretation excitation (< 1 flattens an over-confident recognizer)"""
    beam: float = 1e-4
    """neurons below beam * max excitation are set to zero after normalization"""
    max_active: int = 5000
    """at most this many dictionary neurons stay active after each input"""


def input_excitation(probs: np.ndarray, top_k: int) -> np.ndarray:
    """Input neurons: the top_k letter probabilities per row, renormalized; (T, 26)."""
    probs = np.asarray(probs, dtype=np.float64)
    keep = np.argsort(-probs, axis=1)[:, :top_k]
    x = np.zeros_like(probs)
    np.put_along_axis(x, keep, np.take_along_axis(probs, keep, axis=1), axis=1)
    return x / np.maximum(x.sum(axis=1, keepdims=True), 1e-300)


def interpretation_excitation(x: np.ndarray, confusion: np.ndarray, power: float = 1.0) -> np.ndarray:
    """Interpretation neurons u_t(b) = sum_a x_t(a) C[a, b], normalized per input; (T, 26)."""
    u = (x @ confusion) ** power
    return u / u.sum(axis=1, keepdims=True)


def _gather_children(trie_csr, lin_data: np.ndarray, idx: np.ndarray, val: np.ndarray):
    """Children of active nodes idx: (child ids, val[parent] * P(child | parent), parent position)."""
    indptr = trie_csr.indptr
    starts, ends = indptr[idx], indptr[idx + 1]
    counts = ends - starts
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int64)
    owner = np.repeat(np.arange(idx.size), counts)
    pos = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts) + np.repeat(starts, counts)
    return trie_csr.indices[pos].astype(np.int64), val[owner] * lin_data[pos], owner


class BeliefNetwork:
    """The recurrent belief propagation network over a trie, with recognizer statistics."""

    def __init__(self, trie: Trie, confusion: np.ndarray, params: RBPParams = RBPParams()):
        confusion = np.asarray(confusion, dtype=np.float64)
        if confusion.shape != (26, 26) or not np.all(np.isfinite(confusion)) or np.any(confusion < 0):
            raise InputError("confusion must be a finite non-negative (26, 26) matrix")
        self.trie = trie
        self.confusion = confusion / confusion.sum(axis=0, keepdims=True)
        self.params = params
        self.pred = trie.prediction
        self.pred_lin = np.exp(trie.prediction.data)  # P(child | parent) on the same sparsity
        self.log_end = trie.log_end
        self.letter = trie.letter.astype(np.int64)
        self.depth = trie.depth.astype(np.int64)

    def run(self, probs: np.ndarray, start_end: bool = True, max_len: int | None = None,
            min_len: int = 1, merged_probs: dict[int, np.ndarray] | None = None
            ) -> tuple[np.ndarray, np.ndarray]:
        """Feed T observations' letter probabilities (T, 26); return ranked (word ids, el).

        merged_probs, optional: {k: (T, 26)} for k = 2, 3; row t holds the recognizer's
        letter probabilities for observations t-k+1 .. t taken together as one glyph (NaN
        where they may not be merged); it feeds the merge links from the state before input
        t-k+1 (see the module docstring). el are the final ln excitation levels of the word neurons (incl. the end
        link), sorted descending, for every word neuron still active (not yet thresholded).
        """
        p = self.params
        probs = np.asarray(probs, dtype=np.float64)
        if probs.ndim != 2 or probs.shape[1] != 26 or probs.shape[0] == 0:
            raise InputError(f"observations must have shape (T>0, 26), got {probs.shape}")
        if not np.all(np.isfinite(probs)) or np.any(probs < 0):
            raise InputError("observation probabilities must be finite and non-negative")
        u_all = interpretation_excitation(input_excitation(probs, p.top_k), self.confusion,
                                          p.evidence_power)
        u_merge = {}
        for k, mp in (merged_probs or {}).items():
            mp = np.asarray(mp, dtype=np.float64)
            if mp.shape != probs.shape or k not in (2, 3):
                raise InputError(f"merged_probs[{k}] must have shape {probs.shape} and k in (2, 3)")
            has = np.all(np.isfinite(mp), axis=1)
            u_merge[k] = np.full_like(mp, np.nan)
            if has.any():
                u_merge[k][has] = interpretation_excitation(input_excitation(mp[has], p.top_k),
                                                            self.confusion, p.evidence_power)
        max_len = int(max_len) if max_len is not None else int(self.depth.max())
        eb = np.exp(p.bandgap)
        idx, val = np.array([0]), np.array([1.0])
        history = []  # [(idx, val, Z)] of the states before the last inputs, newest first
        best = np.full(self.depth.size, -np.inf)  # best ln score per node (no end constraint)
        for t, u in enumerate(u_all):
            # memory (self) links; the root stays only without the start constraint
            stay_w = p.alpha * ((1 - p.junk) * u[np.maximum(self.letter[idx], 0)] + p.junk / 26)
            stay_w = np.where(idx == 0, 0.0 if start_end else p.alpha / 26, stay_w)
            # prediction links: parent -> child, supported by the child's interpretation neuron
            c1, v1, _ = _gather_children(self.pred, self.pred_lin, idx, val)
            # feedback completion of a missed letter: grandparent -> grandchild
            c2, v2, _ = _gather_children(self.pred, self.pred_lin, c1, v1 * p.deletion * eb)
            tgt = np.concatenate([idx, c1, c2])
            contrib = np.concatenate([val * stay_w, v1, v2])
            contrib[idx.size:] *= eb * u[self.letter[tgt[idx.size:]]]
            scale = 1.0
            for k in (2, 3):
                if len(history) < k - 1:
                    break
                h_idx, h_val, h_z = history[k - 2]
                scale /= h_z
                um = u_merge.get(k)
                if um is None or not np.isfinite(um[t, 0]) or (p.merge if k == 2 else p.merge3) <= 0:
                    continue
                # merge link: inputs t-k+1 .. t read as one letter, from the state before them
                c3, v3, _ = _gather_children(self.pred, self.pred_lin, h_idx, h_val)
                v3 = v3 * ((p.merge if k == 2 else p.merge3) * eb * scale) * um[t][self.letter[c3]]
                tgt, contrib = np.concatenate([tgt, c3]), np.concatenate([contrib, v3])
            cur_idx, cur_val = idx, val
            ok = (self.depth[tgt] <= max_len) & (contrib > 0)
            tgt, contrib = tgt[ok], contrib[ok]
            idx, inv = np.unique(tgt, return_inverse=True)
            val = np.bincount(inv, weights=contrib, minlength=idx.size)
            total = val.sum()
            if total <= 0:
                return np.zeros(0, np.int64), np.zeros(0)
            val /= total  # normalization of the dictionary population after every input
            history = [(cur_idx, cur_val, total)] + history[:1]
            keep = val >= p.beam * val.max()
            if keep.sum() > p.max_active:
                keep &= val >= np.partition(val, -p.max_active)[-p.max_active]
            idx, val = idx[keep], val[keep]
            if not start_end:
                best[idx] = np.maximum(best[idx], np.log(val) + self.log_end[idx])
        if start_end:
            w = (self.trie.word_id[idx] >= 0) & (self.depth[idx] >= min_len)
            nodes, el = idx[w], np.log(val[w]) + self.log_end[idx[w]]
        else:
            nodes = np.flatnonzero(np.isfinite(best))
            el = best[nodes]
            ok = self.depth[nodes] >= min_len
            nodes, el = nodes[ok], el[ok]
        order = np.argsort(-el, kind="stable")
        return self.trie.word_id[nodes[order]].astype(np.int64), el[order]
