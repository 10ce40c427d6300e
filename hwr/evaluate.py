"""Word-level evaluation: the full system, the baselines and the ablation (§2.3.3, Fig. 2.10-2.13).

Owns: drawing the evaluation words (uniformly from the dictionary, seeded) and their images
from the test writers, running every system on the same images and the same recognizer
outputs, and the metrics: top-1/5/10/20 accuracy, mean_candidates (size of the candidate
set), expected_rank (mean rank of the correct word when it is within the top 20), mrr
(mean reciprocal rank, 0 when absent), ms_per_word (median wall time per image, recognizer
included; one torch thread), ms_per_word_mean, and cpu_ms_per_word (median process CPU time
per image, which other load on a shared machine does not inflate).

Eq. 2.1 (the default network) reads the over-segmentation lattice (WordRecognizer.observe_lattice);
the recursion variant, the grammar graph and the lexicon search read Algorithm 1's segments and
the sliding window (WordRecognizer.observe, the grammar graph adding spans of 2-3 segments);
each system's time includes its own observations.

Ablation (each row adds one stage): no constraints (window over the whole word, no length
or position constraint, no GMM) -> + pre-processing -> + segmentation (the lattice) -> + GMM (= full).

Must not: import any UAV package; use training or validation writers for test images.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from hwr import synth
from hwr.baselines import grammar_graph_decode, lexicon_search, with_merged_arcs
from hwr.errors import InputError
from hwr.recognize import Stages, WordRecognizer

ABLATION = {
    "no_constraints": Stages(constraints=False, segmentation=False, gmm=False),
    "+preprocessing": Stages(constraints=True, segmentation=False, gmm=False),
    "+segmentation": Stages(constraints=True, segmentation=True, gmm=False),
    "+gmm": Stages(constraints=True, segmentation=True, gmm=True),
}
TOPS = (1, 5, 10, 20)


def metrics(ranks: list[int | None], n_candidates: list[int], seconds: list[float],
            cpu_seconds: list[float] | None = None) -> dict:
    """Summary metrics from per-image ranks (1-based, None = not a candidate).

    seconds: wall time per image; cpu_seconds: process CPU time per image (insensitive to
    other load on a shared machine; equal to the wall time of this single-threaded work on
    an idle one).
    """
    r = np.array([x if x is not None else np.inf for x in ranks], dtype=np.float64)
    out = {f"top{k}": float(np.mean(r <= k)) for k in TOPS}
    within = r[r <= 20]
    out["mean_candidates"] = float(np.mean(n_candidates))
    out["expected_rank"] = float(within.mean()) if within.size else None
    out["mrr"] = float(np.mean(np.where(np.isfinite(r), 1.0 / r, 0.0)))
    out["ms_per_word"] = float(np.median(seconds) * 1e3)
    out["ms_per_word_mean"] = float(np.mean(seconds) * 1e3)
    if cpu_seconds is not None:
        out["cpu_ms_per_word"] = float(np.median(cpu_seconds) * 1e3)
    out["n_images"] = int(r.size)
    return out


SYSTEMS = ("rbp", "rbp_recursion", "grammar_graph", "lexicon_search")


def composed_words(source: str, split: str, n_words: int, seed: int, words: list[str]) -> list[tuple]:
    """n_words (image (28, W), word) of a letter source's writers of a split: 'chars74k' (hwr synth)
    or a letter set of hwr.letters (composed as `hwr compose` does)."""
    rng = np.random.default_rng(seed)
    if source == "chars74k":
        return [(synth.synth_word(w, rng, split).image, w) for w in synth.pick_words(words, n_words, rng)]
    return [(img, w) for img, w, _, _ in composed_with_letters(source, split, n_words, seed, words)]


def composed_with_letters(source: str, split: str, n_words: int, seed: int, words: list[str]) -> list[tuple]:
    """composed_words of a letter set with what each was made of: (image, word, boxes, files)."""
    from hwr import letters

    rng = np.random.default_rng(seed)
    pool = letters.split_files(source, split)
    usable = [w for w in words if set(w) <= set(pool)]
    out = []
    for _ in range(n_words):
        w = usable[int(rng.integers(len(usable)))]
        img, boxes, files = letters.compose_word(w, pool, rng)
        out.append((img, w, boxes, files))
    return out


def evaluate(n_words: int, images_per_word: int, seed: int, recognizer: WordRecognizer | None = None,
             ablation: bool = True, split: str = "test", progress=None,
             systems: tuple[str, ...] = SYSTEMS) -> dict:
    """Run the systems on n_words x images_per_word synthetic test images; returns a JSON-able dict.

    systems: a subset of SYSTEMS ('rbp' is always run); the ablation rows are added with ablation.
    """
    if n_words <= 0 or images_per_word <= 0:
        raise InputError("--words and --images-per-word must be positive")
    wr = recognizer or WordRecognizer.load()
    rng = np.random.default_rng(seed)
    words = synth.pick_words(wr.trie.words, n_words, rng)
    items = [(synth.synth_word(w, rng, split).image, w) for w in words for _ in range(images_per_word)]
    out = evaluate_images(items, wr, ablation, progress, systems)
    out["config"].update({"words": n_words, "images_per_word": images_per_word, "seed": seed, "split": split})
    return out


def evaluate_images(items: list[tuple], recognizer: WordRecognizer, ablation: bool = False, progress=None,
                    systems: tuple[str, ...] = SYSTEMS, mask: bool | None = None) -> dict:
    """Run the systems on (ink image, true word) pairs; returns a JSON-able dict (see the module docstring).

    'rbp' is the recognizer's default belief network (eq. 2.1), 'rbp_recursion' the recursion variant.
    mask: None, eq. 2.1 reads WordRecognizer.observe_lattice; True / False, it reads observe_lattice
    of this module with the spans cropped with / without the neighbours' components masked.
    """
    unknown = set(systems) - set(SYSTEMS)
    if unknown:
        raise InputError(f"unknown systems {sorted(unknown)}; expected a subset of {list(SYSTEMS)}")
    torch.set_num_threads(1)
    wr = recognizer
    systems = ["rbp"] + [s for s in SYSTEMS if s in systems and s != "rbp"]
    if ablation:
        systems += list(ABLATION)
    ranks = {s: [] for s in systems}
    cands = {s: [] for s in systems}
    secs = {s: [] for s in systems}
    cpu = {s: [] for s in systems}
    sequence = any(s in systems for s in ("rbp_recursion", "grammar_graph", "lexicon_search"))
    for image, word in items:
        t0, c0 = time.perf_counter(), time.process_time()
        # eq. 2.1's observations: the over-segmentation lattice
        lat = wr.observe_lattice(image) if mask is None else observe_lattice(wr, image, mask)
        t_lat, c_lat = time.perf_counter() - t0, time.process_time() - c0
        seg, t_seg, c_seg = None, 0.0, 0.0
        if sequence:  # the recursion variant's and the baselines' observations: segments and windows
            t0, c0 = time.perf_counter(), time.process_time()
            seg = wr.observe(image, segmentation=True)
            t_seg, c_seg = time.perf_counter() - t0, time.process_time() - c0
        noseg, t_noseg, c_noseg = None, 0.0, 0.0
        if ablation:
            t0, c0 = time.perf_counter(), time.process_time()
            noseg = wr.observe(image, segmentation=False)
            t_noseg, c_noseg = time.perf_counter() - t0, time.process_time() - c0
        for s in systems:
            t0, c0 = time.perf_counter(), time.process_time()
            cbase = c_seg
            if s == "rbp":
                c, base, cbase = wr.recognize(observed=lat), t_lat, c_lat
            elif s == "rbp_recursion":
                c, base = wr.recognize(observed=seg, network="recursion"), t_seg
            elif s == "grammar_graph":
                graph = with_merged_arcs(image, seg, wr.recognizer, wr.char_width)
                c, base = grammar_graph_decode(graph, wr.trie, wr.char_width), t_seg
            elif s == "lexicon_search":
                c, base = lexicon_search(seg, wr.trie), t_seg
            else:
                st = ABLATION[s]
                obs = lat if st.segmentation else noseg
                c = wr.recognize(observed=obs, stages=st)
                base = t_lat if st.segmentation else t_noseg
                cbase = c_lat if st.segmentation else c_noseg
            secs[s].append(time.perf_counter() - t0 + base)
            cpu[s].append(time.process_time() - c0 + cbase)
            ranks[s].append(c.rank_of(word))
            cands[s].append(len(c.words))
        if progress is not None:
            progress()
    res = {s: metrics(ranks[s], cands[s], secs[s], cpu[s]) for s in systems}
    out = {
        "config": {"images": len(items), "network": wr.network,
                   "dictionary_words": len(wr.trie.words), "trie_nodes": wr.trie.n_nodes,
                   "char_width_px": wr.char_width, "torch_threads": 1},
        "systems": {s: res[s] for s in systems if s in SYSTEMS},
    }
    if "grammar_graph" in res:
        full, gg = res["rbp"], res["grammar_graph"]
        out["gain_over_grammar_graph"] = {
            "top20_accuracy_points": 100 * (full["top20"] - gg["top20"]),
            "top1_accuracy_points": 100 * (full["top1"] - gg["top1"]),
            "candidate_reduction_percent": (100 * (1 - full["mean_candidates"] / gg["mean_candidates"])
                                            if gg["mean_candidates"] else None),
        }
    if ablation:
        out["ablation"] = {s: res[s] for s in ABLATION}
    return out


def observe_lattice(wr: WordRecognizer, img: np.ndarray, mask: bool | None = None):
    """WordRecognizer.observe_lattice with the spans cropped by hwr.segment.span_glyphs (mask:
    neighbours' ink components masked out of each span; None: span_glyphs' default). Unmasked,
    the same observations as WordRecognizer.observe_lattice."""
    from hwr.segment import build_lattice

    lp = wr.lattice_params
    img = wr.normalized(wr._checked(img))
    lat = build_lattice(img, wr.char_width, span_min=lp.span_min, span_max=lp.span_max,
                        max_pieces=lp.max_pieces, delta_ratio=lp.delta_ratio, max_piece=lp.max_piece)
    return observed_on(wr, img, lat, mask)


def observed_on(wr: WordRecognizer, img: np.ndarray, lat, mask: bool | None):
    """The recognizer's outputs on every span of a lattice of a normalized image (hwr.segment.span_glyphs)."""
    from hwr.recognize import Observed
    from hwr.segment import Lattice, column_profile, span_glyphs

    glyphs, inverse, kept = span_glyphs(img, lat, mask)
    if not kept.any():
        raise InputError("image is blank (no ink found)")
    lat = Lattice(lat.cuts, lat.spans[kept])
    probs = wr.recognizer.probabilities(glyphs)[inverse]
    return Observed(lat.observations(), probs, column_profile(img), lattice=lat)


def validation_words(model_paths: list[str], n_words: int = 150, seed: int = 11,
                     masks: tuple[bool | None, ...] = (None,)) -> dict:
    """Word-level eq. 2.1 metrics of checkpoints on composed words of the VALIDATION writers of both
    real letter sets (hwr.evaluate.composed_words, split 'val'): the model-selection check of
    docs/hwr-training.md. masks: how the spans are cropped (evaluate_images; None: as
    WordRecognizer recognizes). Returns {path: {letter set: metrics}}, the key of a mask other
    than None being 'path (masked)' or 'path (unmasked)'."""
    from hwr import data as hd
    from hwr.trainset import SOURCES

    torch.set_num_threads(1)
    words = hd.load_words()
    items = {src: composed_words(src, "val", n_words, seed, words) for src in SOURCES[1:]}
    out = {}
    for path in model_paths:
        wr = WordRecognizer.load(path)
        for mask in masks:
            key = path if mask is None else f"{path} ({'masked' if mask else 'unmasked'})"
            out[key] = {}
            for src, its in items.items():
                m = evaluate_images(its, wr, ablation=False, systems=("rbp",), mask=mask)["systems"]["rbp"]
                out[key][src] = {k: m[k] for k in ("top1", "top5", "top20", "expected_rank", "mean_candidates",
                                                   "cpu_ms_per_word", "n_images")}
    return out


def letter_layers(img: np.ndarray, boxes, files) -> list[np.ndarray]:
    """Each letter's own ink of a composed word (hwr.letters.compose_word), one image per letter."""
    from hwr import letters

    own = []
    for (a, b), p in zip(boxes, files):
        layer = np.zeros_like(img)
        layer[:, a:b] = letters.fit_height(letters.letter_ink(p), img.shape[0])
        own.append(layer)
    return own


def deslanted_layers(img: np.ndarray, layers: list[np.ndarray], deslant: bool = True) -> list[np.ndarray]:
    """The letters' own ink in the columns of the image recognition segments: sheared as
    hwr.segment.deslant_for_segmentation deslants the word, if it does (shear is linear, so a letter's part is
    (shear(word + e letter) - shear(word)) / e when both keep the same columns; [] when they do not)."""
    from hwr import pens
    from hwr.segment import deslant_for_segmentation

    s = deslant_for_segmentation(img)[1] if deslant else 0.0
    if s == 0.0:
        return layers
    ref = pens.shear(img, -s)
    out = [pens.shear(img + 1e-3 * layer, -s) for layer in layers]
    return [(o - ref) * 1e3 for o in out] if all(o.shape == ref.shape for o in out) else []


def letter_components(img: np.ndarray, layers: list[np.ndarray]) -> list[set]:
    """The ink components (hwr.segment.ink_components of the normalized word) each letter's own
    ink lies in: those holding at least 10 % of the letter's inked pixels. Two neighbours
    sharing a component touch: no column cut and no mask separates them."""
    from hwr.segment import ink_components

    lab, _ = ink_components(img, everywhere=True)
    out = []
    for layer in layers:
        ids, cnt = np.unique(lab[(layer > 0.3) & (img > 0.3)], return_counts=True)
        out.append(set(ids[cnt >= 0.1 * max(int(cnt.sum()), 1)].tolist()))
    return out


def _ranks_on_cuts(wr: WordRecognizer, img: np.ndarray, cuts: np.ndarray, word: str,
                   true_spans: list[tuple[int, int]] | None = None, mask: bool = False) -> tuple:
    """Rank of word by eq. 2.1 over the lattice of the given cuts of a normalized image; with
    true_spans ((x0, x1) column pairs, one per letter), also the true letter's rank on each true
    span and the word's rank when those spans are read right (0.9 on the true letter)."""
    from hwr import ALPHABET
    from hwr.recognize import Observed
    from hwr.segment import lattice_from_cuts

    lp = wr.lattice_params
    observed = observed_on(wr, img, lattice_from_cuts(img, cuts, wr.char_width, lp.span_min, lp.span_max,
                                                      lp.max_pieces), mask)
    lat, probs = observed.lattice, observed.probs
    rank = wr.recognize(observed=observed).rank_of(word)
    if true_spans is None:
        return rank, None, None
    index = {(int(lat.cuts[i]), int(lat.cuts[j])): t for t, (i, j) in enumerate(lat.spans)}
    letter_ranks, read = [], probs.copy()
    for c, key in zip(word, true_spans):
        t = index.get(key)
        k = ALPHABET.index(c)
        letter_ranks.append(None if t is None else int((probs[t] > probs[t, k]).sum()) + 1)
        if t is not None:
            read[t] = 0.1 / 26
            read[t, k] += 0.9
    rank_read = wr.recognize(observed=Observed(lat.observations(), read, observed.profile, lattice=lat)).rank_of(word)
    return rank, letter_ranks, rank_read


def lattice_diagnosis(model_path: str | None = None, n_words: int = 150, seed: int = 11, tol: int = 2,
                      mask: bool = False) -> dict:
    """Where eq. 2.1 over the lattice loses VALIDATION-writer words (the words of validation_words).

    For each composed word the letters' own columns are known. A letter boundary is the column
    range between two neighbours' ink ends (their overlap when they overlap in x); it is found
    when a candidate cut lies within tol px of it. Besides the shipped lattice, the word is
    recognized over the lattice without the component cuts (hwr.segment.candidate_cuts with
    components=False), over the lattice with the true boundaries (the middle of each range) added
    as cuts (oracle cuts), and over the oracle lattice with the true spans read right (oracle
    reading). A top-20 miss is put down to the segmentation when the oracle cuts find the word,
    else to the letter reading when the oracle reading does, else to the scoring. mask: every span
    cropped with the neighbours' components masked out (hwr.segment.span_glyphs); False: as
    WordRecognizer crops them.
    """
    from hwr import data as hd
    from hwr.segment import candidate_cuts

    torch.set_num_threads(1)
    wr = WordRecognizer.load(model_path)
    lp = wr.lattice_params
    words = hd.load_words()
    out = {}
    for src in ("omniglot_latin", "emnist_sample"):
        rows, skipped = [], 0
        for img, w, boxes, files in composed_with_letters(src, "val", n_words, seed, words):
            own = deslanted_layers(img, letter_layers(img, boxes, files), wr.normalize)
            norm = wr.normalized(img)
            if not own:
                skipped += 1
                continue
            ends = []
            for layer in own:
                c = np.flatnonzero(layer.max(axis=0) > 0.05)
                ends.append((int(c[0]), int(c[-1]) + 1))
            bounds = [tuple(sorted((ends[i][1], ends[i + 1][0]))) for i in range(len(w) - 1)]
            comps = letter_components(norm, own)
            ideal = [(lo + hi) // 2 for lo, hi in bounds]
            kw = dict(delta_ratio=lp.delta_ratio, max_piece=lp.max_piece)
            new = candidate_cuts(norm, wr.char_width, **kw)
            old = candidate_cuts(norm, wr.char_width, components=False, **kw)
            found = {k: sum(bool(np.any((c >= lo - tol) & (c <= hi + tol))) for lo, hi in bounds)
                     for k, c in (("new", new), ("old", old))}
            oracle = np.unique(np.concatenate([new, np.clip(ideal, new[0], new[-1])]))
            edges = [int(new[0])] + ideal + [int(new[-1])]
            rank_o, letter_ranks, rank_r = _ranks_on_cuts(wr, norm, oracle, w, list(zip(edges[:-1], edges[1:])),
                                                          mask)
            rows.append({"word": w, "rank": wr.recognize(observed=observe_lattice(wr, img, mask)).rank_of(w),
                         "rank_without_components": _ranks_on_cuts(wr, norm, old, w, mask=mask)[0],
                         "rank_oracle_cuts": rank_o, "rank_oracle_reading": rank_r, "letter_ranks": letter_ranks,
                         "boundaries": len(bounds), "found": found["new"], "found_without_components": found["old"],
                         "overlapping": sum(ends[i + 1][0] < ends[i][1] for i in range(len(bounds))),
                         "touching_overlaps": sum(ends[i + 1][0] < ends[i][1] and bool(comps[i] & comps[i + 1])
                                                  for i in range(len(bounds))),
                         "cuts": int(new.size), "cuts_without_components": int(old.size)})
        out[src] = _diagnosis_summary(rows, skipped)
        out[src]["words_detail"] = rows
    return out


def _diagnosis_summary(rows: list[dict], skipped: int) -> dict:
    def top(key, k):
        return float(np.mean([r[key] is not None and r[key] <= k for r in rows]))
    nb = max(sum(r["boundaries"] for r in rows), 1)
    lr = [x for r in rows for x in r["letter_ranks"]]
    causes = {"segmentation": 0, "letter reading": 0, "scoring": 0}
    seg_miss = []
    for r in rows:
        if r["rank"] is not None and r["rank"] <= 20:
            continue
        if r["rank_oracle_cuts"] is not None and r["rank_oracle_cuts"] <= 20:
            causes["segmentation"] += 1
            seg_miss.append(r)
        elif r["rank_oracle_reading"] is not None and r["rank_oracle_reading"] <= 20:
            causes["letter reading"] += 1
        else:
            causes["scoring"] += 1
    return {
        "words": len(rows), "skipped": skipped,
        "top1": top("rank", 1), "top20": top("rank", 20),
        "top1_without_components": top("rank_without_components", 1),
        "top20_without_components": top("rank_without_components", 20),
        "top1_oracle_cuts": top("rank_oracle_cuts", 1), "top20_oracle_cuts": top("rank_oracle_cuts", 20),
        "top1_oracle_reading": top("rank_oracle_reading", 1), "top20_oracle_reading": top("rank_oracle_reading", 20),
        "boundaries": nb, "overlapping_boundaries": sum(r["overlapping"] for r in rows) / nb,
        "touching_overlapping_boundaries": sum(r["touching_overlaps"] for r in rows) / nb,
        "segmentation_misses_touching_overlaps": float(np.mean([r["touching_overlaps"] for r in seg_miss]))
        if seg_miss else None,
        "segmentation_misses_overlaps": float(np.mean([r["overlapping"] for r in seg_miss])) if seg_miss else None,
        "boundaries_found": sum(r["found"] for r in rows) / nb,
        "boundaries_found_without_components": sum(r["found_without_components"] for r in rows) / nb,
        "true_span_in_lattice": float(np.mean([x is not None for x in lr])),
        "true_span_letter_top1": float(np.mean([x == 1 for x in lr if x is not None])),
        "true_span_letter_top6": float(np.mean([x <= 6 for x in lr if x is not None])),
        "mean_cuts": float(np.mean([r["cuts"] for r in rows])),
        "mean_cuts_without_components": float(np.mean([r["cuts_without_components"] for r in rows])),
        "top20_misses_by_cause": causes,
    }


def component_sweep(model_path: str | None, grid: list[tuple[float, int] | None], n_words: int = 150,
                    seed: int = 11) -> list[dict]:
    """Eq. 2.1's top-1 / top-20 and lattice size on the validation words of validation_words for
    settings of the component cuts (hwr.segment.candidate_cuts): (COMPONENT_MIN_HEIGHT,
    COMPONENT_MERGE_PX) pairs, None = without component cuts. The module settings are restored."""
    from hwr import data as hd
    from hwr import segment as hs

    torch.set_num_threads(1)
    wr = WordRecognizer.load(model_path)
    words = hd.load_words()
    items = {src: composed_words(src, "val", n_words, seed, words) for src in ("omniglot_latin", "emnist_sample")}
    saved = (hs.COMPONENT_MIN_HEIGHT, hs.COMPONENT_MERGE_PX)
    out = []
    try:
        for setting in grid:
            hs.COMPONENT_MIN_HEIGHT, hs.COMPONENT_MERGE_PX = setting if setting else (np.inf, 0)
            row = {"min_height": setting and setting[0], "merge_px": setting and setting[1]}
            for src, its in items.items():
                ranks, spans = [], []
                for img, w in its:
                    observed = wr.observe_lattice(img)
                    spans.append(len(observed.lattice.spans))
                    ranks.append(wr.recognize(observed=observed).rank_of(w))
                r = np.array([x if x is not None else np.inf for x in ranks])
                row[src] = {"top1": float(np.mean(r <= 1)), "top20": float(np.mean(r <= 20)),
                            "mean_spans": float(np.mean(spans)), "words": len(r)}
            out.append(row)
    finally:
        hs.COMPONENT_MIN_HEIGHT, hs.COMPONENT_MERGE_PX = saved
    return out


SWEEP = [None, (0.25, 1), (0.4, 1), (0.25, 2), (0.4, 2), (0.4, 3)]


if __name__ == "__main__":  # pragma: no cover - the model-selection check of docs/hwr-training.md
    import argparse
    import json
    import platform

    ap = argparse.ArgumentParser(description="eq. 2.1 word metrics of checkpoints on validation-writer words")
    ap.add_argument("models", nargs="+")
    ap.add_argument("--words", type=int, default=150)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--out", default="")
    ap.add_argument("--diagnose", action="store_true", help="lattice_diagnosis of the first model")
    ap.add_argument("--sweep", action="store_true", help="component_sweep of the first model over SWEEP")
    ap.add_argument("--mask", choices=["no", "yes", "both"], default="no",
                    help="spans cropped with the neighbours' ink components masked out (hwr.segment.span_glyphs)")
    a = ap.parse_args()
    if a.diagnose:
        results = lattice_diagnosis(a.models[0], a.words, a.seed, mask=a.mask == "yes")
    elif a.sweep:
        results = component_sweep(a.models[0], SWEEP, a.words, a.seed)
    else:
        results = validation_words(a.models, a.words, a.seed,
                                   {"no": (None,), "yes": (True,), "both": (None, True)}[a.mask])
    res = {"measured": time.strftime("%Y-%m-%dT%H:%MZ", time.gmtime()), "python": platform.python_version(),
           "words_per_letter_set": a.words, "seed": a.seed, "split": "val", "results": results}
    text = json.dumps(res, indent=1)
    if a.out:
        with open(a.out, "w") as fh:
            fh.write(text + "\n")
    print(text)
