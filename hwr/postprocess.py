"""Pre- and post-processing constraints of the word recognizer (§2.2.5).

Owns: the word length bound from N_c = ink width / T_w, the letter statistics the
post-processing needs (per letter: mean and variance of its width, the spread of its ink
along x, its ink mass; the gap between letters), and the GMM over letter positions:
for a candidate word w = c_1..c_L the ink of the image along x is modelled as a mixture of
L Gaussians, one per letter, at the positions the letters' mean widths predict from the
first ink column (component j: mean = left edge + sum_{i<j}(width(c_i) + gap) + width(c_j)/2,
variance = ink spread of c_j + accumulated width and gap variances, weight ~ ink mass of c_j).
prob(w) is the likelihood of the image's column profile under that mixture and p0 the
likelihood under a uniform density over the ink extent; the excitation becomes
el'(w) = el(w) + lambda * N_c * ln(prob(w) / p0), with ln(prob/p0) the mean per ink unit.

Must not: import any UAV package or torch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hwr import ALPHABET


@dataclass(frozen=True)
class LetterStats:
    """Per-letter geometry in 28-px-high word images (px), from the training writers."""

    width_mean: np.ndarray  # (26,) px
    width_var: np.ndarray  # (26,) px^2
    spread_var: np.ndarray  # (26,) px^2, variance of the ink's x position inside the letter
    ink_mass: np.ndarray  # (26,) ink-pixel sum
    gap_mean: float  # px
    gap_var: float  # px^2

    def to_dict(self) -> dict:
        """Plain-data form for checkpoints."""
        return {k: (v.tolist() if isinstance(v, np.ndarray) else float(v)) for k, v in self.__dict__.items()}

    @classmethod
    def from_dict(cls, d: dict) -> LetterStats:
        """Inverse of to_dict."""
        return cls(**{k: (np.asarray(v, dtype=np.float64) if isinstance(v, list) else float(v))
                      for k, v in d.items()})


def letter_statistics(images_by_letter: dict[str, list[np.ndarray]], gap_mean: float,
                      gap_var: float) -> LetterStats:
    """LetterStats from rendered letter images {letter: [(28, W) ink images]}."""
    wm, wv, sv, im = [], [], [], []
    for c in ALPHABET:
        imgs = images_by_letter[c]
        widths = np.array([g.shape[1] for g in imgs], dtype=np.float64)
        spreads, masses = [], []
        for g in imgs:
            prof = g.sum(axis=0).astype(np.float64)
            x = np.arange(prof.size)
            m = prof.sum()
            mu = (prof * x).sum() / m
            spreads.append((prof * (x - mu) ** 2).sum() / m)
            masses.append(m)
        wm.append(widths.mean())
        wv.append(widths.var())
        sv.append(np.mean(spreads))
        im.append(np.mean(masses))
    return LetterStats(np.array(wm), np.array(wv), np.array(sv), np.array(im), gap_mean, gap_var)


def length_bounds(ink_width_px: float, char_width_px: float, low: float = 0.45,
                  high: float = 1.8, extra: int = 1) -> tuple[int, int]:
    """Pre-processing length bound from N_c = ink width / T_w: (min_len, max_len) letters."""
    nc = ink_width_px / char_width_px
    return max(1, int(np.floor(low * nc))), max(2, int(np.ceil(high * nc)) + extra)


def gmm_log_ratio(profile: np.ndarray, words: list[str], stats: LetterStats) -> np.ndarray:
    """Mean per-ink-unit ln(prob(w) / p0) of the column profile, for each candidate word.

    profile: (W,) ink per column of the word image. Returns (len(words),) float.
    """
    prof = np.asarray(profile, dtype=np.float64)
    cols = np.flatnonzero(prof > 0.5)
    if cols.size == 0 or not words:
        return np.zeros(len(words))
    x0, x1 = cols[0], cols[-1] + 1
    x = np.arange(x0, x1, dtype=np.float64)
    p = prof[x0:x1] / prof[x0:x1].sum()
    lmax = max(len(w) for w in words)
    codes = np.full((len(words), lmax), -1, np.int64)
    for k, w in enumerate(words):
        codes[k, : len(w)] = [ord(c) - 97 for c in w]
    valid = codes >= 0
    cc = np.where(valid, codes, 0)
    wmean = np.where(valid, stats.width_mean[cc], 0.0)
    wvar = np.where(valid, stats.width_var[cc] + stats.gap_var, 0.0)
    left = x0 + np.cumsum(wmean + stats.gap_mean * valid, axis=1) - (wmean + stats.gap_mean * valid)
    mu = left + wmean / 2
    var = np.where(valid, stats.spread_var[cc], 1.0) + np.cumsum(wvar, axis=1) - wvar + 1.0
    pi = np.where(valid, stats.ink_mass[cc], 0.0)
    pi = pi / pi.sum(axis=1, keepdims=True)
    dens = pi[:, :, None] * np.exp(-0.5 * (x[None, None, :] - mu[:, :, None]) ** 2 / var[:, :, None]) \
        / np.sqrt(2 * np.pi * var[:, :, None])
    mix = np.maximum(dens.sum(axis=1), 1e-300)
    ll = (np.log(mix) * p[None, :]).sum(axis=1)
    return ll + np.log(x1 - x0)  # ln p0 = -ln(extent)
