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
RESCALE_LN = 300.0  # eq. 2.1 over a lattice: a cut's incoming weights stay within e^RESCALE_LN of 1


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


@dataclass(frozen=True)
class LatticeParams:
    """Eq. 2.1 over the over-segmentation lattice (log-domain reading; tuned on validation writers)."""

    bandgap: float = 1.0
    """B: every link that an input supports adds B (prediction + input link: 2B per letter)"""
    alpha: float = 0.9
    """decay of the memory link: a prefix that stays on its letter over one more span keeps (1 - alpha)"""
    evidence_power: float = 1.0
    """exponent on the interpretation neurons (calibrates the CNN's scores)"""
    geometry: float = 0.25
    """weight of the letter-width term: -geometry * (w - width_c)^2 / (2 var_c) on each input link
    (0.5 before the deslant became conditional; benchmarks/results/hwr_frames.md)"""
    top_k: int = 6
    """CNN candidates per span fed to the input neurons"""
    max_active: int = 400
    """at most this many prefixes stay active at each cut"""
    beam: float = 12.0
    """prefixes more than this (ln units) below the best at a cut are dropped"""
    delta_ratio: float = 0.15
    """over-segmentation: a profile valley this deep (x Delta) is a candidate cut (hwr.segment.candidate_cuts)"""
    max_piece: float = 0.5
    """over-segmentation: extra cuts keep pieces at most this wide (x T_w; 0.45 before the touching cuts)"""
    span_min: float = 0.3
    """narrowest letter hypothesis (x T_w)"""
    span_max: float = 1.6
    """widest letter hypothesis (x T_w)"""
    max_pieces: int = 6
    """a letter hypothesis joins at most this many pieces"""


class LatticeNetwork:
    """Eq. 2.1 (log-domain reading) run over a segmentation lattice instead of a sequence.

    The dictionary population is kept at every candidate cut. For a span (i, j) with
    interpretation u_ij (the CNN's top-k letters through the confusion links) and letter
    width term g_ij, a prefix t at cut j receives, in the linear domain,

        e^{2B} u_ij(c_t)^power e^{g_ij(c_t)} P(t | parent) E_i(parent)     prediction + input links
      + (1 - alpha) u_ij(c_t)^power E_i(t)                                  memory link (same letter)

    summed over all spans ending at j (the merge of over-segmented pieces: every path through
    the lattice is one segmentation, and the network sums them). The root is active at the
    first cut only (start-end constraint); a word's score is ln E of its node at the last cut
    plus its end link ln P(end | n).
    """

    def __init__(self, trie: Trie, confusion: np.ndarray, params: LatticeParams = LatticeParams(),
                 width_mean: np.ndarray | None = None, width_var: np.ndarray | None = None):
        confusion = np.asarray(confusion, dtype=np.float64)
        self.trie = trie
        self.confusion = confusion / confusion.sum(axis=0, keepdims=True)
        self.params = params
        self.pred = trie.prediction
        self.ln_pred = trie.prediction.data
        self.letter = trie.letter.astype(np.int64)
        self.depth = trie.depth.astype(np.int64)
        self.log_end = trie.log_end
        self.child_start = trie.child_start.astype(np.int64)
        self.child_end = trie.child_end.astype(np.int64)
        self.ln_pred_node = np.zeros(trie.n_nodes)  # ln P(node | parent), by node
        self.ln_pred_node[trie.prediction.indices] = trie.prediction.data
        self._slot = np.zeros(trie.n_nodes, np.int32)  # scratch: node -> one of its rows in a scatter-add
        self._row_ids = np.arange(0, dtype=np.int32)
        self._n_kids: dict[int, np.ndarray] = {}  # max_len -> extensions per node no deeper (see _counts)
        self._pred_w: tuple[float, np.ndarray] | None = None  # (B, e^{2B} P(node | parent) per node)
        self.width_mean = None if width_mean is None else np.asarray(width_mean, np.float64)
        self.width_var = None if width_var is None else np.asarray(width_var, np.float64) + 4.0

    def _rows(self, n: int) -> np.ndarray:
        """0 .. n-1 (int32), a view of one growing array."""
        if self._row_ids.size < n:
            self._row_ids = np.arange(max(n, 2 * self._row_ids.size), dtype=np.int32)
        return self._row_ids[:n]

    def evidence(self, probs: np.ndarray, widths: np.ndarray) -> np.ndarray:
        """ln input-link weights per span and letter, (S, 26)."""
        p = self.params
        u = interpretation_excitation(input_excitation(probs, p.top_k), self.confusion)
        with np.errstate(divide="ignore"):
            lu = p.evidence_power * np.log(u)
        if self.width_mean is not None and p.geometry:
            lu = lu - p.geometry * 0.5 * (widths[:, None] - self.width_mean[None, :]) ** 2 / self.width_var[None, :]
        return lu

    def _counts(self, max_len: int) -> np.ndarray:
        """Per node, how many of its extensions are no deeper than max_len (cached per max_len)."""
        c = self._n_kids.get(max_len)
        if c is None:
            c = self._n_kids[max_len] = np.where(self.depth < max_len, self.child_end - self.child_start, 0)
        return c

    def _pred_weights(self) -> np.ndarray:
        """Per node, e^{2B} P(node | parent): the prediction link's factor in the linear domain (cached per B)."""
        b = self.params.bandgap
        if self._pred_w is None or self._pred_w[0] != b:
            self._pred_w = b, np.exp(self.ln_pred_node + 2.0 * b)
        return self._pred_w[1]

    def _links(self, idx: np.ndarray, e: np.ndarray, counts: np.ndarray, memory: bool
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The links out of one cut's active prefixes idx with linear levels e, before any span's evidence.

        Returns (target nodes, linear level each link carries without its input link, target
        letters): prediction links prefix -> every extension counted in counts (e x e^{2B}
        P(t | s)), with distinct targets, then, with memory, the memory links prefix -> itself
        (e x (1 - alpha)). Computed once per cut for all spans leaving it.
        """
        c = counts.take(idx)
        ends = np.cumsum(c)
        total = int(ends[-1])
        n = total + (idx.size if memory else 0)
        tgt = np.empty(n, np.int64)
        w = np.empty(n)
        # breadth-first numbering: a node's children are one range child_start .. child_end - 1
        np.add(self._rows(total), np.repeat(self.child_start.take(idx) - (ends - c), c), out=tgt[:total])
        np.multiply(np.repeat(e, c), self._pred_weights().take(tgt[:total]), out=w[:total])
        if memory:
            tgt[total:] = idx
            np.multiply(e, 1.0 - self.params.alpha, out=w[total:])
        return tgt, w, self.letter.take(tgt)

    def run(self, cuts: np.ndarray, spans: np.ndarray, probs: np.ndarray, max_len: int | None = None,
            min_len: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Ranked (word ids, ln scores) of the words reaching the last cut.

        Cut by cut, left to right, in the linear domain: a cut's state leaves as linear levels e
        of its active prefixes on a reference m (ln E = ln e + m, the most excited at e = 1); a
        span (i, j) carries the links of cut i times its input links exp(lu_ij(letter) - g_ij),
        g_ij = max over letters, on the reference m_i + g_ij, brought on arrival to the reference
        of cut j (the first arriving span's, moved up when a later one lies more than e^RESCALE_LN
        above it: the weights stay finite); at cut j the parts are summed per target,
        ln E = ln(sum) + ref. The same sums as adding ln levels and taking exp at cut j, with one
        exp per span and one log per cut instead of one exp per link.
        """
        p = self.params
        probs = np.asarray(probs, dtype=np.float64)
        spans = np.asarray(spans, dtype=np.int64).reshape(-1, 2)
        if probs.ndim != 2 or probs.shape != (spans.shape[0], 26) or probs.shape[0] == 0:
            raise InputError(f"span probabilities must have shape (S>0, 26), got {probs.shape}")
        if not np.all(np.isfinite(probs)) or np.any(probs < 0):
            raise InputError("span probabilities must be finite and non-negative")
        n_cuts = int(cuts.size)
        if np.any(spans[:, 1] <= spans[:, 0]) or spans.min() < 0 or spans.max() >= n_cuts:
            raise InputError("spans must run forward between cuts")
        widths = (cuts[spans[:, 1]] - cuts[spans[:, 0]]).astype(np.float64)
        lu = self.evidence(probs, widths)
        g = lu.max(axis=1)  # per span: its input links relative to its best letter
        with np.errstate(invalid="ignore"):
            u = np.exp(lu - g[:, None])
        max_len = int(max_len) if max_len is not None else int(self.depth.max())
        counts = self._counts(max_len)
        memory = p.alpha < 1
        # the links into cut j are complete once every cut before it is done, so each cut's state is
        # computed once and pushed along every span leaving it (a span with no finite input link carries nothing)
        live = np.isfinite(g)
        order = np.flatnonzero(live)[np.argsort(spans[live, 0], kind="stable")]
        leave = np.searchsorted(spans[order, 0], np.arange(n_cuts + 1))
        into: list[list[tuple]] = [[] for _ in range(n_cuts)]  # per cut: (targets, linear weights)
        ref_of: list[float | None] = [None] * n_cuts  # per cut: the ln reference of its incoming weights
        min_rel = np.exp(-p.beam)
        last = None
        for j in range(n_cuts):
            if j == 0:
                idx, e, m = np.zeros(1, np.int64), np.ones(1), 0.0
            else:
                parts = into[j]
                if not parts:
                    continue
                into[j] = []
                r = ref_of[j]
                if len(parts) == 1:
                    tgt, w = parts[0]
                else:
                    tgt = np.concatenate([q[0] for q in parts])
                    w = np.concatenate([q[1] for q in parts])
                # the links into one neuron add: one compact scatter-add over the distinct targets
                # (slot maps a node to one of its rows; the other rows of a node sum to 0)
                self._slot[tgt] = self._rows(tgt.size)
                acc = np.bincount(self._slot.take(tgt), weights=w, minlength=tgt.size)
                top = acc.max()
                if not top > 0:
                    continue
                keep = np.flatnonzero(acc >= min_rel * top)  # the beam
                if keep.size > p.max_active:  # the max_active most excited
                    keep = keep.take(np.argpartition(-acc.take(keep), p.max_active - 1)[: p.max_active])
                idx, kept = tgt.take(keep), acc.take(keep)
                if j == n_cuts - 1:
                    last = idx, np.log(kept) + r
                    break
                e, m = kept / top, float(np.log(top)) + r  # the most excited prefix has e = 1
            out = order[leave[j]: leave[j + 1]]  # the spans leaving cut j
            if out.size == 0:
                continue
            tgt, w, letters = self._links(idx, e, counts, memory and j > 0)
            if tgt.size == 0:
                continue
            # each span's input links exp(lu - g) on the reference m + g, brought to its target's reference
            ends, scale = spans[out, 1].tolist(), []
            for s, gs in zip(ends, g.take(out).tolist()):
                ref = m + gs
                if ref_of[s] is None:
                    ref_of[s] = ref
                elif ref - ref_of[s] > RESCALE_LN:  # keep the weights finite: move the target's reference up
                    for q in into[s]:
                        np.multiply(q[1], np.exp(ref_of[s] - ref), out=q[1])
                    ref_of[s] = ref
                scale.append(ref - ref_of[s])
            uu = u.take(out, axis=0)
            uu *= np.exp(scale)[:, None]
            x = uu.take(letters, axis=1)
            x *= w  # x the input link of each span's evidence
            for k, s in enumerate(ends):
                into[s].append((tgt, x[k]))
        if last is None:
            return np.zeros(0, np.int64), np.zeros(0)
        idx, val = last
        w = (self.trie.word_id[idx] >= 0) & (self.depth[idx] >= min_len)
        nodes, el = idx[w], val[w] + self.log_end[idx[w]]
        order = np.argsort(-el, kind="stable")
        return self.trie.word_id[nodes[order]].astype(np.int64), el[order]
