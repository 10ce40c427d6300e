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
    from hwr import letters

    rng = np.random.default_rng(seed)
    if source == "chars74k":
        return [(synth.synth_word(w, rng, split).image, w) for w in synth.pick_words(words, n_words, rng)]
    pool = letters.split_files(source, split)
    usable = [w for w in words if set(w) <= set(pool)]
    out = []
    for _ in range(n_words):
        w = usable[int(rng.integers(len(usable)))]
        out.append((letters.compose_word(w, pool, rng)[0], w))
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
                    systems: tuple[str, ...] = SYSTEMS) -> dict:
    """Run the systems on (ink image, true word) pairs; returns a JSON-able dict (see the module docstring).

    'rbp' is the recognizer's default belief network (eq. 2.1), 'rbp_recursion' the recursion variant.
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
        lat = wr.observe_lattice(image)  # eq. 2.1's observations: the over-segmentation lattice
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


def validation_words(model_paths: list[str], n_words: int = 150, seed: int = 11) -> dict:
    """Word-level eq. 2.1 metrics of checkpoints on composed words of the VALIDATION writers of both
    real letter sets (hwr.evaluate.composed_words, split 'val'): the model-selection check of
    docs/hwr-training.md. Returns {path: {letter set: metrics}}."""
    from hwr import data as hd
    from hwr.trainset import SOURCES

    torch.set_num_threads(1)
    words = hd.load_words()
    items = {src: composed_words(src, "val", n_words, seed, words) for src in SOURCES[1:]}
    out = {}
    for path in model_paths:
        wr = WordRecognizer.load(path)
        out[path] = {}
        for src, its in items.items():
            m = evaluate_images(its, wr, ablation=False, systems=("rbp",))["systems"]["rbp"]
            out[path][src] = {k: m[k] for k in ("top1", "top5", "top20", "expected_rank", "mean_candidates",
                                                "cpu_ms_per_word", "n_images")}
    return out


if __name__ == "__main__":  # pragma: no cover - the model-selection check of docs/hwr-training.md
    import argparse
    import json
    import platform

    ap = argparse.ArgumentParser(description="eq. 2.1 word metrics of checkpoints on validation-writer words")
    ap.add_argument("models", nargs="+")
    ap.add_argument("--words", type=int, default=150)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--out", default="")
    a = ap.parse_args()
    res = {"measured": time.strftime("%Y-%m-%dT%H:%MZ", time.gmtime()), "python": platform.python_version(),
           "words_per_letter_set": a.words, "seed": a.seed, "split": "val",
           "results": validation_words(a.models, a.words, a.seed)}
    text = json.dumps(res, indent=1)
    if a.out:
        with open(a.out, "w") as fh:
            fh.write(text + "\n")
    print(text)
