"""The word recognizer: image -> observations -> LeNet -> belief network -> ranked words.

Owns: wiring the pipeline of §2.2 with switchable stages (pre-processing constraints,
segmentation, GMM post-processing) for the ablation, the candidate set (words whose final
excitation is within `theta` of the best one, at most `max_candidates`), and loading the
shipped model and dictionary once.

Must not: import any UAV package.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field

import numpy as np

from hwr import data as hd
from hwr.eq21 import Eq21Network, EqParams, LatticeNetwork, LatticeParams
from hwr.errors import InputError
from hwr.model import Recognizer, default_model_path, load_checkpoint
from hwr.pens import normalize_ink
from hwr.postprocess import LetterStats, gmm_log_ratio, length_bounds
from hwr.rbp import BeliefNetwork, RBPParams
from hwr.segment import (
    Lattice,
    Observation,
    build_lattice,
    column_profile,
    crop_glyphs,
    deslant_for_segmentation,
    observations,
)
from hwr.trie import Trie, build_trie

NETWORKS = ("eq21", "recursion")
DEFAULT_NETWORK = "eq21"
MERGE_GAP = 0.25  # x T_w: segments at most this far apart may be one split letter
MERGE_WIDTH = 1.6  # x T_w: ... if together they are at most this wide
LENET_BATCH = 512  # glyphs per LeNet call when several images are observed together (512: fastest on one thread)


@dataclass(frozen=True)
class Stages:
    """Which stages run (all on = the full system; the ablation switches them on in turn)."""

    constraints: bool = True
    """pre-processing: word length bound and start-end position constraint"""
    segmentation: bool = True
    """Algorithm 1 segments (windows only over wide ones); off = window over the whole word"""
    gmm: bool = True
    """post-processing with the GMM over letter positions"""


@dataclass(frozen=True)
class PostParams:
    """Candidate selection and post-processing (defaults tuned on validation-writer words)."""

    theta: float = 5.0
    """candidates: words with ln excitation >= best - theta"""
    max_candidates: int = 100
    """cap on the candidate set"""
    gmm_weight: float = 1.0
    """lambda of the GMM adjustment"""
    pre_gmm: int = 300
    """candidates handed to the GMM (best by excitation)"""


EQ21_POST = PostParams(theta=3.0, max_candidates=20, gmm_weight=0.0, pre_gmm=300)
"""Candidate selection for eq. 2.1's levels (tuned on validation-writer words: the highest top-20
with no more candidates than the grammar graph on each validation letter set)."""


@dataclass
class Observed:
    """The recognizer outputs for one image: observations and their letter probabilities."""

    observations: list[Observation]
    probs: np.ndarray  # (T, 26)
    profile: np.ndarray  # (W,)
    merged_probs: dict | None = None  # {k: (T, 26)}: inputs t-k+1..t as one glyph, NaN rows if not
    lattice: Lattice | None = None  # set by observe_lattice: observations are its spans, in its order


@dataclass
class Candidates:
    """Ranked candidate words with their scores (final ln excitation levels)."""

    words: list[str]
    scores: np.ndarray
    n_observations: int = 0
    extra: dict = field(default_factory=dict)

    def rank_of(self, word: str) -> int | None:
        """1-based rank of word among the candidates, None when absent."""
        try:
            return self.words.index(word) + 1
        except ValueError:
            return None


class _StageClock:
    """Process CPU seconds between laps, added into a dict by stage name (nothing when the dict is None)."""

    def __init__(self, into: dict | None):
        self.into = into
        self.t = time.process_time() if into is not None else 0.0

    def lap(self, stage: str) -> None:
        if self.into is not None:
            now = time.process_time()
            self.into[stage] = self.into.get(stage, 0.0) + now - self.t
            self.t = now

    def count(self, **sizes: int) -> None:
        if self.into is not None:
            for k, v in sizes.items():
                self.into[k] = self.into.get(k, 0) + int(v)


@functools.lru_cache(maxsize=2)
def default_trie(path: str | None = None) -> Trie:
    """The trie of the full corncob dictionary (cached)."""
    return build_trie(hd.load_words(path))


class WordRecognizer:
    """The full system of §2.2 around a trained recognizer and a dictionary trie."""

    def __init__(self, recognizer: Recognizer, trie: Trie, params: RBPParams | None = None,
                 post: PostParams = PostParams(), letter_stats: LetterStats | None = None,
                 network: str = DEFAULT_NETWORK, eq_params: EqParams | None = None,
                 eq_post: PostParams = EQ21_POST, lattice_params: LatticeParams | None = None):
        if network not in NETWORKS:
            raise InputError(f"unknown belief network {network!r}; expected one of {list(NETWORKS)}")
        self.recognizer = recognizer
        self.trie = trie
        self.net = BeliefNetwork(trie, recognizer.confusion, params or RBPParams())  # the recursion variant
        self.eq21 = Eq21Network(trie, recognizer.confusion, eq_params or EqParams())
        self.network = network
        self._lattice_params = lattice_params or LatticeParams()
        self.post = post
        self.eq_post = eq_post
        self.normalize = bool(recognizer.meta.get("normalized_ink", False))
        if letter_stats is None:
            ls = recognizer.meta.get("letter_stats")
            if not ls:
                from hwr.train import default_letter_stats
                letter_stats = default_letter_stats()
            else:
                letter_stats = LetterStats.from_dict(ls)
        self.letter_stats = letter_stats
        self.lattice_net = LatticeNetwork(trie, recognizer.confusion, self._lattice_params,
                                          letter_stats.width_mean, letter_stats.width_var)

    @classmethod
    def load(cls, model_path: str | None = None, words_path: str | None = None, allow_unverified: bool = False,
             **kw) -> WordRecognizer:
        """Shipped model + full dictionary (allow_unverified: see hwr.model.load_checkpoint)."""
        rec = load_checkpoint(model_path or default_model_path(), allow_unverified)
        return cls(rec, default_trie(words_path), **kw)

    @property
    def lattice_params(self) -> LatticeParams:
        """Parameters of eq. 2.1 over the lattice."""
        return self.lattice_net.params

    @lattice_params.setter
    def lattice_params(self, params: LatticeParams) -> None:
        self.lattice_net.params = params

    @property
    def char_width(self) -> float:
        """T_w in px."""
        return self.recognizer.char_width_px

    def observe(self, img: np.ndarray, segmentation: bool = True) -> Observed:
        """Normalize an ink image (28, W) (see normalized), segment (or window) it and run LeNet on
        every observation."""
        img = self.normalized(self._checked(img))
        obs = observations(img, self.char_width, segmentation)
        glyphs, kept = crop_glyphs(img, obs)
        obs = [o for o, k in zip(obs, kept) if k]
        if not obs:
            raise InputError("image is blank (no ink found)")
        probs = self.recognizer.probabilities(glyphs)
        return Observed(obs, probs, column_profile(img), self._merged(img, obs))

    def observe_lattice(self, img: np.ndarray) -> Observed:
        """Normalize an ink image (28, W) as observe does, over-segment it (hwr.segment.build_lattice)
        and run LeNet once, batched, on every letter hypothesis (span) of the lattice."""
        return self.observe_lattices([img])[0]

    def observe_lattices(self, images: list[np.ndarray], batch: int = LENET_BATCH,
                         timings: dict | None = None) -> list[Observed]:
        """observe_lattice of several images, with LeNet batched over the spans of all of them.

        Spans whose ink boxes are the same columns give the same glyph; each distinct glyph is
        normalized (hwr.data.normalize_spans) and scored once. timings, when given, gains the
        process CPU seconds of each stage ('normalize_ink', 'lattice', 'glyphs', 'lenet') and the
        sizes ('columns', 'cuts', 'spans', 'glyphs_scored'), added over the images.
        """
        lp = self.lattice_net.params
        clock = _StageClock(timings)
        pending = []
        for img in images:
            img = self.normalized(self._checked(img))
            clock.lap("normalize_ink")
            lat = build_lattice(img, self.char_width, span_min=lp.span_min, span_max=lp.span_max,
                                max_pieces=lp.max_pieces, delta_ratio=lp.delta_ratio, max_piece=lp.max_piece)
            clock.lap("lattice")
            x0, x1 = lat.cuts[lat.spans[:, 0]], lat.cuts[lat.spans[:, 1]]
            c0, c1, kept = hd.ink_columns(img, x0, x1)
            if not kept.any():
                raise InputError("image is blank (no ink found)")
            lat = Lattice(lat.cuts, lat.spans[kept])
            # distinct ink boxes in (first, last column) order: one key per box, c1 < width
            keys, inverse = np.unique(c0[kept] * img.shape[1] + c1[kept], return_inverse=True)
            glyphs, _ = hd.normalize_spans(img, keys // img.shape[1], keys % img.shape[1] + 1)
            clock.lap("glyphs")
            clock.count(columns=img.shape[1], cuts=lat.cuts.size, spans=len(lat.spans), glyphs_scored=len(glyphs))
            pending.append((img, lat, glyphs, inverse.ravel()))
        allg = np.concatenate([g for _, _, g, _ in pending]) if pending else np.zeros((0, 28, 28), np.float32)
        probs = np.concatenate([self.recognizer.probabilities(allg[k: k + batch])
                                for k in range(0, max(len(allg), 1), batch)])
        clock.lap("lenet")
        out, at = [], 0
        for img, lat, glyphs, inverse in pending:
            p = probs[at: at + len(glyphs)][inverse]
            at += len(glyphs)
            out.append(Observed(lat.observations(), p, column_profile(img), lattice=lat))
        return out

    def normalized(self, img: np.ndarray) -> np.ndarray:
        """The image recognition segments, when the model was trained on normalized ink: the slant
        removed where that separates the letters better (hwr.segment.deslant_for_segmentation), then
        the pen redrawn (hwr.pens.normalize_ink); else the image itself."""
        if not self.normalize:
            return img
        return normalize_ink(deslant_for_segmentation(img)[0], deslant=False)

    @staticmethod
    def _checked(img: np.ndarray) -> np.ndarray:
        img = np.asarray(img, dtype=np.float32)
        if img.ndim != 2 or img.shape[0] < 2 or img.shape[1] < 2:
            raise InputError(f"word image must be 2-D (H, W) with H, W >= 2, got {img.shape}")
        if not np.all(np.isfinite(img)):
            raise InputError("word image has non-finite pixels")
        return img

    def _merged(self, img: np.ndarray, obs: list[Observation]) -> dict[int, np.ndarray]:
        """Recognizer outputs for runs of k = 2, 3 consecutive segments that may be one letter.

        {k: (T, 26)}, row t for the run ending at observation t; NaN rows where the run is not
        k segments close together (gaps <= MERGE_GAP T_w) and at most MERGE_WIDTH T_w wide.
        """
        out = {}
        for k in (2, 3):
            if (self.net.params.merge if k == 2 else self.net.params.merge3) <= 0:
                continue
            rows = [t for t in range(k - 1, len(obs))
                    if all(o.kind == "segment" for o in obs[t - k + 1: t + 1])
                    and all(obs[i].x0 - obs[i - 1].x1 <= MERGE_GAP * self.char_width
                            for i in range(t - k + 2, t + 1))
                    and obs[t].x1 - obs[t - k + 1].x0 <= MERGE_WIDTH * self.char_width]
            arr = np.full((len(obs), 26), np.nan)
            if rows:
                spans = [Observation(obs[t - k + 1].x0, obs[t].x1, "merge", obs[t].segment) for t in rows]
                glyphs, kept = crop_glyphs(img, spans)
                arr[np.asarray(rows)[kept]] = self.recognizer.probabilities(glyphs)
            out[k] = arr
        return out

    def recognize_many(self, images: list[np.ndarray], chunk: int = 64, progress=None) -> list[Candidates]:
        """recognize of several images with the default network and stages, LeNet batched over
        the spans of `chunk` images at a time; progress(n) is called after every n images."""
        if self.network != "eq21" or self.eq21.params.variant != "log_domain":
            return [self.recognize(img) for img in images]
        out = []
        for k in range(0, len(images), chunk):
            part = self.observe_lattices(images[k: k + chunk])
            out += [self.recognize(observed=o) for o in part]
            if progress is not None:
                progress(len(part))
        return out

    def recognize(self, img: np.ndarray | None = None, stages: Stages = Stages(),
                  observed: Observed | None = None, network: str | None = None) -> Candidates:
        """Ranked candidates for an ink image (or for precomputed recognizer outputs).

        network: 'eq21' (eq. 2.1, hwr.eq21) or 'recursion' (hwr.rbp); default: self.network.
        Eq. 2.1 runs over the over-segmentation lattice (observe_lattice; the default when no
        observations are given) and, given sequence observations (observe), over the sequence.
        """
        network = network or self.network
        if network not in NETWORKS:
            raise InputError(f"unknown belief network {network!r}; expected one of {list(NETWORKS)}")
        net, post = (self.eq21, self.eq_post) if network == "eq21" else (self.net, self.post)
        if observed is None:
            lattice = network == "eq21" and stages.segmentation and self.eq21.params.variant == "log_domain"
            observed = self.observe_lattice(img) if lattice else self.observe(img, stages.segmentation)
        ink_cols = np.flatnonzero(observed.profile > 0.5)
        ink_width = float(ink_cols[-1] - ink_cols[0] + 1) if ink_cols.size else 1.0
        if stages.constraints:
            min_len, max_len = length_bounds(ink_width, self.char_width)
        else:
            min_len, max_len = 1, None
        if observed.lattice is not None:
            if network != "eq21":
                raise InputError("lattice observations are for eq. 2.1; the recursion variant reads observe()")
            ids, el = self.lattice_net.run(observed.lattice.cuts, observed.lattice.spans, observed.probs,
                                           max_len=max_len, min_len=min_len)
        else:
            ids, el = net.run(observed.probs, start_end=stages.constraints,
                              max_len=max_len, min_len=min_len, merged_probs=observed.merged_probs)
        if not (stages.gmm and post.gmm_weight) and len(el):  # only the candidates need their words
            n_keep = int(min(np.sum(el >= el[0] - post.theta), post.max_candidates))
            ids, el = ids[:n_keep], el[:n_keep]
        words = [self.trie.words[i] for i in ids]
        if stages.gmm and words and post.gmm_weight:
            m = min(len(words), post.pre_gmm)
            words, el = words[:m], el[:m]
            nc = ink_width / self.char_width
            el = el + post.gmm_weight * nc * gmm_log_ratio(observed.profile, words, self.letter_stats)
            order = np.argsort(-el, kind="stable")
            words, el = [words[i] for i in order], el[order]
        if len(el):
            keep = int(min(np.sum(el >= el[0] - post.theta), post.max_candidates))
            words, el = words[:keep], el[:keep]
        return Candidates(words, np.asarray(el), len(observed.observations))
