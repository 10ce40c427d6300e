"""The belief network of eq. 2.1 (§2.2.3), over the dictionary trie, observation by observation.

Eq. 2.1, for a neuron t of layer l:

    I(t) = sum_{k in F_l} [ sum_{s in S_k} I(s) ln(p(t|s)/p0) - ln(p(s|t)/p0) + B ] + (1 - alpha) I(t)

Layers and links (one neuron per trie prefix, 26 input neurons):
- input neurons: I(a) = the interpretation u_t(a) of the CNN's candidates for the current
  observation (hwr.rbp.input_excitation / interpretation_excitation); an input link joins
  input neuron a to every prefix ending in a, with p(t|s) = p(s|t) = 1 (the prefix's last
  letter is certain given the prefix);
- prediction links: prefix s -> its one-longer extension t, p(t|s) = P(t | s) from the
  dictionary (words through t / words through s), p(s|t) = 1 on the way back;
- feedback links: extension s -> prefix t, p(t|s) = 1 (a prefix is certain given its
  extension), p(s|t) = P(s | t) from the dictionary.

Per observation the update runs `iterations` times on the levels of the previous iteration;
the root (the empty prefix) is held at I = 1. A word's score is the level of its last
prefix after the last observation.

`EqParams.variant` says which form runs:
- "as_written": the equation exactly: every link of every neuron counts, whether its source
  is active or not, and levels are not bounded;
- "gated" (the smallest change measured to work, see docs/hwr.md): a link counts only when
  its source is active (I(s) > 0), a prefix is updated only while its parent is active (the
  prediction link carries the word forward, as in the dictionary's left-to-right order),
  and levels below 0 are 0 (a silent neuron sends nothing), and the population is scaled to
  a highest level of 1 after every observation;
- "log_domain" (the default: the smallest change measured to work): the levels are ln
  excitations, so a link's term I(s) ln(p(t|s)/p0) is read as I(s) + ln(p(t|s)/p0) (the log of
  a product of probabilities), the terms of one link add, and the alternatives of one neuron
  (stay: the (1 - alpha) memory link; advance: the prediction link from the parent plus the
  input link of its letter) combine in the linear domain. On the prediction and input links
  p0 then cancels (ln(p/p0) - ln(1/p0) = ln p): a prefix advanced by an observation gains
  I(parent) + ln P(t | parent) + ln u(letter) + 2B. Feedback links are left out (in a left-to-
  right pass an extension is never active before its prefix). `iterations` repeats each
  observation that many times.

Must not: import any UAV package or torch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hwr.errors import InputError
from hwr.rbp import BeliefNetwork, RBPParams, input_excitation, interpretation_excitation
from hwr.trie import Trie

VARIANTS = ("as_written", "gated", "log_domain")


@dataclass(frozen=True)
class EqParams:
    """Parameters of eq. 2.1 (defaults tuned on validation-writer words)."""

    bandgap: float = 2.0
    """B, added once per counted link"""
    alpha: float = 0.2
    """decay: a neuron keeps (1 - alpha) of its level"""
    p0: float = 0.05
    """normalizing base of the link probabilities"""
    iterations: int = 1
    """updates per observation"""
    variant: str = "log_domain"
    """'as_written', 'gated' or 'log_domain' (see the module docstring)"""
    top_k: int = 6
    """CNN candidates per observation fed to the input neurons"""
    max_active: int = 2000
    """at most this many prefixes stay active (highest levels) after each observation"""
    beam: float = 1e-4
    """log_domain: prefixes below beam x the highest excitation are dropped after each observation"""


class Eq21Network:
    """Eq. 2.1 over a trie; `run` has the interface of hwr.rbp.BeliefNetwork.run."""

    def __init__(self, trie: Trie, confusion: np.ndarray, params: EqParams = EqParams()):
        if params.variant not in VARIANTS:
            raise InputError(f"unknown eq. 2.1 variant {params.variant!r}; expected one of {list(VARIANTS)}")
        if not 0 < params.p0 < 1 or params.iterations < 1:
            raise InputError("p0 must be in (0, 1) and iterations >= 1")
        confusion = np.asarray(confusion, dtype=np.float64)
        self.trie = trie
        self.confusion = confusion / confusion.sum(axis=0, keepdims=True)
        self.params = params
        self._sparse = None
        n = trie.n_nodes
        self.parent = np.maximum(trie.parent.astype(np.int64), 0)
        self.letter = np.maximum(trie.letter.astype(np.int64), 0)
        self.depth = trie.depth.astype(np.int64)
        with np.errstate(divide="ignore"):
            self.ln_pred = np.where(np.arange(n) > 0, np.log(trie.count / np.maximum(trie.count[self.parent], 1)), 0.0)
        kids = np.arange(1, n)
        self.kids = kids
        self.n_children = np.bincount(self.parent[kids], minlength=n).astype(np.float64)
        self.sum_neg_ln_child = np.bincount(self.parent[kids], weights=-self.ln_pred[kids], minlength=n)

    def _step(self, level: np.ndarray, u: np.ndarray) -> np.ndarray:
        p = self.params
        lp0 = np.log(p.p0)
        par = level[self.parent]
        # prediction link from the parent: I(s) ln(P(t|s)/p0) - ln(1/p0) + B
        pred = par * (self.ln_pred - lp0) + lp0 + p.bandgap
        # input link from the letter's input neuron: I(s) ln(1/p0) - ln(1/p0) + B
        inp = u[self.letter] * (-lp0) + lp0 + p.bandgap
        if p.variant == "as_written":
            # feedback links from every extension c: I(c) ln(1/p0) - ln(P(c|t)/p0) + B
            fb = -lp0 * np.bincount(self.parent[self.kids], weights=level[self.kids], minlength=level.size) \
                + self.sum_neg_ln_child + self.n_children * (lp0 + p.bandgap)
            new = pred + inp + fb + (1 - p.alpha) * level
        else:
            act = level > 0
            kid_on = act[self.kids]
            w = np.where(kid_on, -lp0 * level[self.kids] - self.ln_pred[self.kids] + lp0 + p.bandgap, 0.0)
            fb = np.bincount(self.parent[self.kids], weights=w, minlength=level.size)
            new = np.where(par > 0, pred + inp, 0.0) + fb + (1 - p.alpha) * level
            new = np.maximum(new, 0.0)
            new[0] = 0.0
            top = new.max()
            if top > 0:
                new /= top  # population normalization: the most excited prefix has level 1
            if p.max_active and np.count_nonzero(new) > p.max_active:
                new[new < np.partition(new, -p.max_active)[-p.max_active]] = 0.0
        new[0] = 1.0
        return new

    def _log_domain(self) -> BeliefNetwork:
        """Eq. 2.1 with levels read as ln excitations (see the module docstring), as a sparse network.

        Per observation, in the linear domain E = exp(I): E_t(n) = (1 - alpha) E_{t-1}(n)
        + e^{2B} u_t(c_n) P(c_n | p) E_{t-1}(p), normalized over the population: the memory
        link and the prediction + input links of eq. 2.1, p0 cancelled. hwr.rbp.BeliefNetwork
        with its extra links off (junk = 1, no deletion completion, no merge link) computes it.
        """
        p = self.params
        if self._sparse is None or self._sparse[0] != p:
            self._sparse = p, BeliefNetwork(self.trie, self.confusion, RBPParams(
                alpha=26.0 * (1.0 - p.alpha), bandgap=2.0 * p.bandgap, deletion=0.0, junk=1.0, merge=0.0,
                merge3=0.0, top_k=p.top_k, beam=p.beam, max_active=p.max_active))
        return self._sparse[1]

    def run(self, probs: np.ndarray, start_end: bool = True, max_len: int | None = None,
            min_len: int = 1, merged_probs: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Feed T observations (T, 26); return ranked (word ids, final levels) of the words.

        merged_probs is accepted for interface compatibility and not used (eq. 2.1 has no merge link).
        """
        if self.params.variant == "log_domain":
            probs = np.repeat(np.asarray(probs, dtype=np.float64), self.params.iterations, axis=0)
            return self._log_domain().run(probs, start_end, max_len, min_len)
        probs = np.asarray(probs, dtype=np.float64)
        if probs.ndim != 2 or probs.shape[1] != 26 or probs.shape[0] == 0:
            raise InputError(f"observations must have shape (T>0, 26), got {probs.shape}")
        if not np.all(np.isfinite(probs)) or np.any(probs < 0):
            raise InputError("observation probabilities must be finite and non-negative")
        u_all = interpretation_excitation(input_excitation(probs, self.params.top_k), self.confusion)
        level = np.zeros(self.trie.n_nodes)
        level[0] = 1.0
        for u in u_all:
            for _ in range(self.params.iterations):
                level = self._step(level, u)
        ok = self.trie.word_id >= 0
        ok &= self.depth >= min_len
        if max_len is not None:
            ok &= self.depth <= max_len
        if self.params.variant == "gated":
            ok &= level > 0
        nodes = np.flatnonzero(ok)
        el = level[nodes]
        order = np.argsort(-el, kind="stable")
        return self.trie.word_id[nodes[order]].astype(np.int64), el[order]
