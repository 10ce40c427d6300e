"""Benchmark of the handwriting recognizer (hwr) on real handwriting of writers outside training.

Three parts, each writing a JSON file and a markdown table with benchmarks/_results.py:

- `--tune` (hwr_tuning): eq. 2.1's parameters on validation writers only (omniglot_latin
  writers 13-16, emnist_sample's validation files, Chars74K samples 32-41), composed into
  words in memory: eq. 2.1 as written, the gated reading and the log-domain reading over a
  grid of (B, alpha, iterations, p0, theta); the chosen setting maximizes top-20 among those with
  at most 39 mean candidates; then its candidate set (theta x cap), per letter set, against the
  grammar graph as the benchmark runs it: the highest top-20 with no more candidates.
- the benchmark (hwr_real): `hwr compose` writes N dictionary words (default 300) from the
  held-out test writers of each letter set (omniglot_latin writers 17-20: `--writers 17-20`;
  emnist_sample: the last 20 % of each letter's files: `--tail 0.2`), 28 px high, neighbours
  touching possible; the PNGs are read back as a user's files would be, and eq. 2.1 (the
  default network), the recursion variant, the grammar graph and the lexicon search run on the
  same observations: top-1/5/10/20, expected rank, mean candidates, ms/word (median, one torch
  thread, model loading excluded); then one `hwr recognize` call on each set's 300 PNGs
  (wall time, model loading included); hwr_real.json keeps each set's stage profile too.
- `--profile` (hwr_profile): the same held-out words one at a time, stage by stage
  (normalize_ink, lattice, glyphs, LeNet, eq. 2.1) with the sizes that drive them, one
  `hwr recognize` call on them, and the same profile on validation-writer words.
- `--frames` (hwr_frames): on validation-writer words only, the frame recognition segments in:
  always deslanted, deslanted only when that separates the letters better under vertical cuts
  (hwr.segment.deslant_for_segmentation, the default) and never deslanted, on the words as
  composed and on the same words slanted (a slanted writer): eq. 2.1's top-1 / top-20; then, on
  the words as composed, the candidate cuts before the touching cuts and eq. 2.1's letter-width
  weight (LatticeParams.geometry) over FRAME_GEOMETRIES.

Usage: python benchmarks/bench_hwr.py [--tune | --profile | --frames] [--words 300] [--seed 0] [--quick]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hwr.data import data_dir  # noqa: E402
from hwr.eq21 import EqParams, LatticeParams  # noqa: E402
from hwr.evaluate import evaluate_images, metrics  # noqa: E402
from hwr.recognize import WordRecognizer  # noqa: E402
from hwr.synth import read_word_image  # noqa: E402

import _results  # noqa: E402

TARGETS = {"top20": 0.80, "top1": 0.50, "expected_rank": 5.91, "mean_candidates": 39, "ms_per_word": 50,
           "recognize_300_seconds": 25.0, "top20_gain_points": 5.8}
CANDIDATE_THETAS = (1.5, 2.0, 2.5, 3.0, 4.0)  # candidate-set grid of --tune (chosen network)
CANDIDATE_CAPS = (100, 40, 30, 20)
TEST_SETS = {"omniglot_latin": ["--writers", "17-20"], "emnist_sample": ["--tail", "0.2"]}
SYSTEM_NAMES = {"rbp": "eq. 2.1 (default)", "rbp_recursion": "recursion variant",
                "grammar_graph": "grammar graph", "lexicon_search": "lexicon search"}


def hwr_cmd() -> list[str]:
    return [sys.executable, "-c", "from hwr.cli import main; main()"]


def _diagnose(items: list[tuple], wr: WordRecognizer) -> dict:
    """Where words are lost, per stage, on composed words with known letter boxes."""
    from hwr import ALPHABET
    from hwr.segment import local_peak_cuts

    near_lat = near_seg = n_bnd = in1 = in5 = n_let = 0
    for img, w, boxes, lat in items:
        cuts = lat.lattice.cuts
        norm = wr.normalized(img)
        seg_cuts = np.array(sorted({c for ab in local_peak_cuts(norm) for c in ab}))
        bnd = [(boxes[i][1] + boxes[i + 1][0]) / 2 for i in range(len(boxes) - 1)]
        near_lat += sum(np.min(np.abs(cuts - x)) <= 2 for x in bnd)
        near_seg += sum(np.min(np.abs(seg_cuts - x)) <= 2 for x in bnd)
        n_bnd += len(bnd)
        x0 = np.array([o.x0 for o in lat.observations])
        x1 = np.array([o.x1 for o in lat.observations])
        for (a, b), c in zip(boxes, w):
            order = np.argsort(-lat.probs[int(np.argmin(np.abs(x0 - a) + np.abs(x1 - b)))])
            in1 += order[0] == ALPHABET.index(c)
            in5 += ALPHABET.index(c) in order[:5]
            n_let += 1
    return {"boundaries": n_bnd, "boundary_near_lattice_cut": near_lat / n_bnd,
            "boundary_near_algorithm1_cut": near_seg / n_bnd, "letters": n_let,
            "closest_span_top1": in1 / n_let, "closest_span_top5": in5 / n_let}


def tune(n_words: int, seed: int) -> None:
    from hwr import letters
    from hwr.baselines import grammar_graph_decode, with_merged_arcs

    wr = WordRecognizer.load()
    items, item_sets, diag = [], [], {}
    for k, src in enumerate(("omniglot_latin", "emnist_sample")):
        pool = letters.split_files(src, "val")
        usable = [w for w in wr.trie.words if set(w) <= set(pool)]
        rng = np.random.default_rng(seed + k)
        part = []
        for _ in range(n_words):
            w = usable[int(rng.integers(len(usable)))]
            img, boxes, _ = letters.compose_word(w, pool, rng)
            part.append((img, w, boxes, wr.observe_lattice(img)))
        diag[src] = _diagnose(part, wr)
        items += part
        item_sets += [src] * len(part)
    print(json.dumps({"diagnostics": diag}), file=sys.stderr)
    thetas = (2.0, 3.0, 4.0, 1e9)
    rows = []

    def summarize(ranked: list[tuple], label: dict) -> list[dict]:
        out = []
        for th in thetas:
            ranks, cands = [], []
            for c, w in ranked:
                keep = int(min(np.sum(c.scores >= c.scores[0] - th), 100)) if len(c.scores) else 0
                r = c.rank_of(w)
                ranks.append(r if r is not None and r <= keep else None)
                cands.append(keep)
            m = metrics(ranks, cands, [0.0] * len(ranks))
            out.append({**label, "theta": "none" if th >= 1e9 else th, "max_candidates": 100, "images": len(ranks),
                        **{k: m[k] for k in ("top1", "top20", "expected_rank", "mean_candidates")}})
        return out

    wide = replace(wr.eq_post, theta=1e9, max_candidates=100)
    wr.eq_post = wide
    # eq. 2.1 as written and the gated reading, on the sequence of segments and windows (a few words:
    # the dense readings cost about 1 s per word), and the previous log-domain default on the sequence
    seq = [(wr.observe(img), w) for img, w, _, _ in items]
    for variant in ("as_written", "gated"):
        for b, p0 in ((0.0, 0.1), (3.0, 0.1), (3.0, 0.01)):
            wr.eq21.params = EqParams(bandgap=b, p0=p0, alpha=0.5, variant=variant)
            sel = seq[:: max(1, len(seq) // 6)][:6]
            rows += summarize([(wr.recognize(observed=o), w) for o, w in sel],
                              {"network": f"eq. 2.1 {variant}, sequence", "bandgap": b, "alpha": 0.5, "p0": p0})[-1:]
    wr.eq21.params = EqParams()
    rows += summarize([(wr.recognize(observed=o), w) for o, w in seq],
                      {"network": "eq. 2.1 log-domain, sequence", "bandgap": EqParams().bandgap,
                       "alpha": EqParams().alpha})
    # eq. 2.1 log-domain over the over-segmentation lattice: the grid
    base = LatticeParams()
    grid = [dict(bandgap=b, alpha=a, geometry=g) for b in (0.75, 1.0, 1.25) for a in (0.9, 1.0) for g in (0.5, 1.0)]
    grid += [dict(max_active=1000), dict(evidence_power=1.3), dict(evidence_power=0.8)]
    for kw in grid:
        prm = replace(base, **kw)
        wr.lattice_params = prm
        rows += summarize([(wr.recognize(observed=lat), w) for _, w, _, lat in items],
                          {"network": "eq. 2.1 log-domain, lattice", **{k: getattr(prm, k) for k in (
                              "bandgap", "alpha", "geometry", "evidence_power", "max_active")}})
    wr.lattice_params = base
    rows += summarize([(grammar_graph_decode(lat, wr.trie, wr.char_width), w) for _, w, _, lat in items],
                      {"network": "grammar graph, lattice"})
    ok = [r for r in rows if r["network"].endswith("lattice") and r["network"].startswith("eq")
          and r["mean_candidates"] <= TARGETS["mean_candidates"]]
    best = max(ok, key=lambda r: (r["top20"], r["top1"]))
    # the candidate set of the chosen network, per letter set, against the grammar graph as the
    # benchmark runs it (Algorithm 1's segments + merged arcs, its own theta and cap)
    chosen = replace(base, **{k: best[k] for k in ("bandgap", "alpha", "geometry", "evidence_power", "max_active")})
    wr.lattice_params = chosen
    per_set = {}
    for src in ("omniglot_latin", "emnist_sample"):
        mine = [(img, w, lat) for (img, w, _, lat), s in zip(items, item_sets) if s == src]
        gg = []
        for img, w, _ in mine:
            graph = with_merged_arcs(img, wr.observe(img, segmentation=True), wr.recognizer, wr.char_width)
            gg.append((grammar_graph_decode(graph, wr.trie, wr.char_width), w))
        m = metrics([c.rank_of(w) for c, w in gg], [len(c.words) for c, _ in gg], [0.0] * len(gg))
        per_set[src] = {"grammar_graph": m, "ranked": [(wr.recognize(observed=lat), w) for _, w, lat in mine]}
        rows.append({"network": "grammar graph (benchmark setting)", "letters": src, "images": len(gg),
                     **{k: m[k] for k in ("top1", "top20", "expected_rank", "mean_candidates")}})
    cand_rows = []
    for th in CANDIDATE_THETAS:
        for cap in CANDIDATE_CAPS:
            row = {"network": "eq. 2.1 log-domain, lattice, chosen", "theta": th, "max_candidates": cap}
            for src, d in per_set.items():
                ranks, cands = [], []
                for c, w in d["ranked"]:
                    keep = int(min(np.sum(c.scores >= c.scores[0] - th), cap)) if len(c.scores) else 0
                    r = c.rank_of(w)
                    ranks.append(r if r is not None and r <= keep else None)
                    cands.append(keep)
                m = metrics(ranks, cands, [0.0] * len(ranks))
                sub = {"letters": src, "images": len(ranks),
                       **{k: m[k] for k in ("top1", "top20", "expected_rank", "mean_candidates")}}
                rows.append({**{k: v for k, v in row.items() if k != "by_set"}, **sub})
                row.setdefault("by_set", {})[src] = sub
            cand_rows.append(row)
    gg_cands = {src: d["grammar_graph"]["mean_candidates"] for src, d in per_set.items()}
    fits = [r for r in cand_rows if all(r["by_set"][src]["mean_candidates"] <= gg_cands[src] for src in per_set)]
    pick = max(fits or cand_rows, key=lambda r: (np.mean([v["top20"] for v in r["by_set"].values()]),
                                                 np.mean([v["top1"] for v in r["by_set"].values()]),
                                                 -np.mean([v["mean_candidates"] for v in r["by_set"].values()])))
    best = {**{k: best[k] for k in ("bandgap", "alpha", "geometry", "evidence_power", "max_active")},
            "candidates_theta": pick["theta"], "max_candidates": pick["max_candidates"],
            "by_set": pick["by_set"], "grammar_graph_candidates": gg_cands}
    cols = [("network", "network"), ("letters", "letters"), ("bandgap", "B"), ("alpha", "alpha"), ("p0", "p0"),
            ("geometry", "geometry"), ("evidence_power", "power"), ("max_active", "max active"), ("theta", "theta"),
            ("max_candidates", "max cand."), ("images", "words"),
            ("top1", "top-1"), ("top20", "top-20"), ("expected_rank", "E[rank]"), ("mean_candidates", "candidates")]
    for r in rows:
        for k, _ in cols:
            r.setdefault(k, "-")
    diag_lines = ["| letters | letter boundaries | within 2 px of a lattice cut | within 2 px of an Algorithm 1 "
                  "cut (0.6 Delta) | true letter top-1 on the closest span | top-5 |", "|---|---|---|---|---|---|",
                  *[f"| {n} | {d['boundaries']} | {d['boundary_near_lattice_cut']:.3f} | "
                    f"{d['boundary_near_algorithm1_cut']:.3f} | {d['closest_span_top1']:.3f} | "
                    f"{d['closest_span_top5']:.3f} |" for n, d in diag.items()]]
    _results.write("hwr_tuning", "hwr: eq. 2.1 parameters on validation writers", rows, cols,
                   notes="\n".join([
                       f"Validation writers only ({len(items)} composed words: {n_words} from omniglot_latin "
                       "writers 13-16, {n_words} from emnist_sample's validation files (60-80 % of each letter's "
                       "files)); theta 'none' = the 100 best, so top-20 there says whether the network keeps the "
                       "word at all. Chosen (highest top-20 with at most 39 candidates, lattice rows, both letter "
                       "sets): " + ", ".join(f"{k}={best[k]}" for k in ("bandgap", "alpha", "geometry",
                                                                          "evidence_power", "max_active")) + ".",
                       "",
                       "Candidate set of the chosen network ('chosen' rows, per letter set): the theta and cap with "
                       "the highest mean top-20 (then top-1, then fewer candidates) among those giving no more "
                       "candidates than the grammar graph as the benchmark runs it on the same words, on each "
                       f"letter set: theta={best['candidates_theta']}, max_candidates={best['max_candidates']}.",
                       "", "Per-stage diagnostics on the same words:", "", *diag_lines]).replace("{n_words}",
                                                                                                   str(n_words)),
                   extra={"chosen": {k: v for k, v in best.items()}, "validation_words": len(items),
                          "diagnostics": diag})
    print(json.dumps({"chosen": best}))


PROFILE_STAGES = ("normalize_ink", "lattice", "glyphs", "lenet", "eq21")
PROFILE_SIZES = ("columns", "cuts", "spans", "glyphs_scored")


def profile_words(items: list[tuple], wr: WordRecognizer) -> dict:
    """Where eq. 2.1's CPU time per word goes, stage by stage (WordRecognizer.observe_lattices timings, then
    the network over the lattice), and the sizes that drive it: mean CPU ms per word and mean sizes."""
    import torch

    torch.set_num_threads(1)
    per = []
    for img, _ in items:
        t: dict = {}
        o = wr.observe_lattices([img], timings=t)[0]
        c0 = time.process_time()
        wr.recognize(observed=o)
        t["eq21"] = time.process_time() - c0
        per.append(t)
    out = {f"{s}_cpu_ms": 1000 * float(np.mean([t[s] for t in per])) for s in PROFILE_STAGES}
    out["total_cpu_ms_mean"] = float(sum(out[f"{s}_cpu_ms"] for s in PROFILE_STAGES))
    out["total_cpu_ms_median"] = 1000 * float(np.median([sum(t[s] for s in PROFILE_STAGES) for t in per]))
    out.update({s: float(np.mean([t[s] for t in per])) for s in PROFILE_SIZES})
    return out


def compose_set(name: str, flags: list[str], n_words: int, seed: int, tmp: Path) -> tuple[list[dict], list[tuple]]:
    """`hwr compose` n_words held-out words of a letter set into tmp/name; (label rows, (image, word) items)."""
    folder = tmp / name
    subprocess.run(hwr_cmd() + ["compose", str(data_dir() / "letters" / name), "--out", str(folder), "--words",
                                str(n_words), "--seed", str(seed), "--height", "28", *flags],
                   check=True, capture_output=True, text=True)
    rows = list(csv.DictReader(open(folder / "labels.csv")))
    for r in rows:
        r["path"] = str(folder / r["file"])
    return rows, [(read_word_image(r["path"]), r["word"]) for r in rows]


def recognize_call(rows: list[dict]) -> dict:
    """One `hwr recognize` call on all the PNGs (model loading included): wall and CPU seconds, its top-1."""
    t0, c0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    res = subprocess.run(hwr_cmd() + ["recognize", *[r["path"] for r in rows], "--json", "--top", "20"],
                         capture_output=True, text=True)
    wall = time.perf_counter() - t0
    c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (c1.ru_utime + c1.ru_stime) - (c0.ru_utime + c0.ru_stime)
    ok = res.returncode == 0
    top1 = None
    if ok:
        got = json.loads(res.stdout)["results"]
        top1 = float(np.mean([bool(g["candidates"]) and g["candidates"][0]["word"] == r["word"]
                              for g, r in zip(got, rows)]))
    return {"recognize_seconds": wall, "recognize_cpu_seconds": cpu, "recognize_ok": ok, "recognize_top1": top1}


def run_set(name: str, flags: list[str], n_words: int, seed: int, wr: WordRecognizer, tmp: Path) -> dict:
    rows, items = compose_set(name, flags, n_words, seed, tmp)
    ev = evaluate_images(items, wr, systems=tuple(SYSTEM_NAMES))
    prof = profile_words(items, wr)
    return {"eval": ev, "profile": prof, **recognize_call(rows), "compose_flags": " ".join(flags), "words": len(rows)}


PROFILE_COLUMNS = [("letters", "letters"), ("split", "words of"), ("words", "words"), ("columns", "width px"),
                   ("cuts", "cuts"), ("spans", "spans"), ("glyphs_scored", "glyphs"),
                   *[(f"{s}_cpu_ms", f"{s} ms") for s in PROFILE_STAGES],
                   ("total_cpu_ms_mean", "total ms (mean)"), ("total_cpu_ms_median", "total ms (median)"),
                   ("recognize_seconds", "one call: wall s"), ("recognize_cpu_seconds", "one call: CPU s")]
PROFILE_NOTES = ("Composed words of each letter set, one at a time as hwr_real's CPU ms/word column measures them (one "
                 "torch thread, model loading excluded): mean process CPU ms per word in each stage (normalize_ink: "
                 "slant and pen normalization; lattice: candidate cuts and spans; glyphs: the 28 x 28 glyph of every "
                 "distinct span; lenet: the character recognizer on them; eq21: eq. 2.1 over the lattice and the "
                 "candidate set), the median of the per-word totals and the mean sizes per word (image width, "
                 "candidate cuts, spans, distinct glyphs). Held-out words: the words hwr_real measures (`hwr compose`, "
                 "seed as given); one call: `hwr recognize` on all of them at once (model loading included). "
                 "Validation words: composed in memory from the validation writers, the words "
                 "the speed work was profiled on. Targets: median CPU per word <= 50 ms; one call on 300 words "
                 "<= 25 s wall.")


def profile(n_words: int, seed: int, n_val: int) -> None:
    """--profile: where the CPU time per word goes (held-out words with the one-call timing, then validation words)."""
    from hwr.evaluate import composed_words

    load_start = round(os.getloadavg()[0], 2)
    wr = WordRecognizer.load()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, flags in TEST_SETS.items():
            labels, items = compose_set(name, flags, n_words, seed, Path(tmp))
            rows.append({"letters": name, "split": "held-out", "words": len(items), **profile_words(items, wr),
                         **recognize_call(labels)})
            print(f"{name}: held-out done", file=sys.stderr)
    for k, name in enumerate(TEST_SETS):
        items = composed_words(name, "val", n_val, seed + 11 + k, wr.trie.words)
        rows.append({"letters": name, "split": "validation", "words": len(items), **profile_words(items, wr)})
    checks = {f"{r['letters']} {r['split']}": {
        "cpu_ms_per_word_met": r["total_cpu_ms_median"] <= TARGETS["ms_per_word"],
        **({"recognize_met": r["recognize_ok"] and r["recognize_seconds"] <= TARGETS["recognize_300_seconds"]}
           if "recognize_seconds" in r else {})} for r in rows}
    _results.write("hwr_profile", "hwr: where the CPU time of one word goes (eq. 2.1, the default)", rows,
                   PROFILE_COLUMNS, notes=PROFILE_NOTES + f" 1-min load average at the start: {load_start}.",
                   extra={"targets": TARGETS, "checks": checks, "load_avg_1min_start": load_start,
                          "seed": seed, "torch_threads": 1})
    print(json.dumps({"checks": checks}))


FRAME_SLANT = 0.35  # the shear of the 'slanted' words of --frames (dx per unit of height)
FRAME_GEOMETRIES = (0.0, 0.25, 0.5)  # eq. 2.1's letter-width weights --frames compares (LatticeParams.geometry)


def frames(n_words: int) -> None:
    """--frames: eq. 2.1 on validation-writer words with the word deslanted always, when it separates, never."""
    from hwr import pens
    from hwr import segment as hs
    from hwr.evaluate import composed_words
    from hwr.segment import deslant_for_segmentation

    load_start = round(os.getloadavg()[0], 2)
    wr = WordRecognizer.load()
    modes = {"always deslanted (before)": lambda img: pens.normalize_ink(img, deslant=True),
             "deslanted when that separates the letters (default)": wr.normalized,
             "never deslanted": lambda img: pens.normalize_ink(img, deslant=False)}
    rows = []
    for name in TEST_SETS:
        words = composed_words(name, "val", n_words, 11, wr.trie.words)
        for kind, items in (("as composed", words),
                            (f"slanted by {FRAME_SLANT}", [(pens.shear(img, FRAME_SLANT), w) for img, w in words])):
            deslanted = float(np.mean([deslant_for_segmentation(img)[1] != 0.0 for img, _ in items]))
            for mode, fn in modes.items():
                wr.normalized = fn  # the instance's normalization for this mode
                m = evaluate_images(items, wr, systems=("rbp",))["systems"]["rbp"]
                rows.append({"letters": name, "words": kind, "frame": mode, "n": m["n_images"],
                             "deslanted_share": deslanted if "default" in mode else None,
                             **{k: m[k] for k in ("top1", "top5", "top20", "expected_rank", "mean_candidates")}})
            print(f"{name} {kind}: done", file=sys.stderr)
        del wr.normalized
        # the candidate cuts before this change (no touching cuts, extra cuts every 0.45 T_w), default frame
        default = wr.lattice_params
        wr.lattice_params = replace(default, max_piece=0.45)
        hs.TOUCHING_CUTS = False
        try:
            m = evaluate_images(words, wr, systems=("rbp",))["systems"]["rbp"]
        finally:
            hs.TOUCHING_CUTS, wr.lattice_params = True, default
        rows.append({"letters": name, "words": "as composed", "frame": "default; cuts as before (no touching "
                     "cuts, max_piece 0.45)", "n": m["n_images"], "deslanted_share": None,
                     **{k: m[k] for k in ("top1", "top5", "top20", "expected_rank", "mean_candidates")}})
        for g in FRAME_GEOMETRIES:  # eq. 2.1's letter-width weight, the rest as the default
            if g == default.geometry:
                continue
            wr.lattice_params = replace(default, geometry=g)
            try:
                m = evaluate_images(words, wr, systems=("rbp",))["systems"]["rbp"]
            finally:
                wr.lattice_params = default
            rows.append({"letters": name, "words": "as composed", "frame": f"default; geometry {g} (default "
                         f"{default.geometry})", "n": m["n_images"], "deslanted_share": None,
                         **{k: m[k] for k in ("top1", "top5", "top20", "expected_rank", "mean_candidates")}})
    cols = [("letters", "letters"), ("words", "words"), ("frame", "frame"), ("n", "n"),
            ("deslanted_share", "share deslanted"), ("top1", "top-1"), ("top5", "top-5"), ("top20", "top-20"),
            ("expected_rank", "E[rank]"), ("mean_candidates", "candidates")]
    _results.write("hwr_frames", "hwr: the frame recognition segments in, on validation writers", rows, cols,
                   notes=f"Validation-writer words only ({n_words} per letter set, composed in memory as `hwr compose` "
                   "composes: omniglot_latin writers 13-16, emnist_sample's validation files; seed 11, the words of "
                   "the model selection), eq. 2.1 (the default network). 'slanted': the same images sheared by "
                   f"{FRAME_SLANT} (a writer's slant: the letters meet along slanted lines). share deslanted: the "
                   "words the default deslants. 1-min load average at the start: "
                   f"{load_start}.",
                   extra={"slant": FRAME_SLANT, "validation_seed": 11, "load_avg_1min_start": load_start})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--words", type=int, default=300, help="composed words per letter set")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tune", action="store_true", help="tune eq. 2.1 on validation writers (hwr_tuning)")
    ap.add_argument("--quick", action="store_true", help="20 words per set, into results/quick/")
    ap.add_argument("--profile", action="store_true",
                    help="the profile part (hwr_profile): held-out words, one recognize call, validation words")
    ap.add_argument("--frames", action="store_true",
                    help="the frame recognition segments in, on validation writers (hwr_frames)")
    args = ap.parse_args()
    if args.frames:
        if args.quick:
            _results.use_quick()
        frames(20 if args.quick else 300)
        return
    if args.quick:
        _results.use_quick()
        args.words = 20
    if args.profile:
        profile(args.words, args.seed, 20 if args.quick else 100)
        return
    if args.tune:
        tune(10 if args.quick else 40, args.seed + 100)
        return
    wr = WordRecognizer.load()
    rows, sets = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, flags in TEST_SETS.items():
            r = run_set(name, flags, args.words, args.seed, wr, Path(tmp))
            sets[name] = r
            for s, m in r["eval"]["systems"].items():
                rows.append({"letters": name, "system": SYSTEM_NAMES[s], **m})
            print(f"{name}: done", file=sys.stderr)
    checks = {}
    for name, r in sets.items():
        m, gg = r["eval"]["systems"]["rbp"], r["eval"]["systems"]["grammar_graph"]
        checks[name] = {
            "top20": m["top20"] >= TARGETS["top20"], "top1": m["top1"] >= TARGETS["top1"],
            "expected_rank": m["expected_rank"] is not None and m["expected_rank"] <= TARGETS["expected_rank"],
            "mean_candidates": m["mean_candidates"] <= TARGETS["mean_candidates"],
            "ms_per_word": m["ms_per_word"] <= TARGETS["ms_per_word"],
            "cpu_ms_per_word": m["cpu_ms_per_word"] <= TARGETS["ms_per_word"],
            "top20_gain_points": 100 * (m["top20"] - gg["top20"]),
            "gain_met": 100 * (m["top20"] - gg["top20"]) >= TARGETS["top20_gain_points"]
            and m["mean_candidates"] <= gg["mean_candidates"],
            "recognize_300_seconds": r["recognize_seconds"],
            "recognize_met": r["recognize_ok"] and r["recognize_seconds"] <= TARGETS["recognize_300_seconds"],
            "recognize_cpu_met": r["recognize_ok"] and r["recognize_cpu_seconds"] <= TARGETS["recognize_300_seconds"],
        }
    meta = wr.recognizer.meta
    notes = "\n".join([
        f"{args.words} dictionary words per letter set composed by `hwr compose` from held-out writers "
        "(omniglot_latin writers 17-20; emnist_sample: the last 20 % of each letter's files), 28 px high, gaps "
        "-3..+3 px; one torch thread; ms/word = median wall time per word, model loading excluded.",
        "",
        "| letters | `hwr recognize` on all words, one call: wall s | CPU s | its top-1 | 25 s wall |",
        "|---|---|---|---|---|",
        *[f"| {n} | {r['recognize_seconds']:.1f} | {r['recognize_cpu_seconds']:.1f} | {r['recognize_top1']} | "
          f"{'met' if checks[n]['recognize_met'] else 'not met'} |" for n, r in sets.items()],
        "",
        "Wall times count other work on the shared machine (see the load average); CPU times do not.",
        "",
        "eq. 2.1 minus grammar graph, top-20 points: " + ", ".join(
            f"{n} {c['top20_gain_points']:+.1f}" for n, c in checks.items()),
        "",
        f"LeNet alone, top-1 on the test writers' letters: {meta.get('test_top1_by_source')}",
    ])
    _results.write("hwr_real", "hwr on real handwriting of held-out writers", rows,
                   [("letters", "letters"), ("system", "system"), ("top1", "top-1"), ("top5", "top-5"),
                    ("top20", "top-20"), ("expected_rank", "E[rank]"), ("mean_candidates", "candidates"),
                    ("ms_per_word", "ms/word"), ("cpu_ms_per_word", "CPU ms/word")],
                   notes=notes,
                   extra={"targets": TARGETS, "checks": checks, "eq21_params": asdict(wr.eq21.params),
                          "sets": {n: {k: v for k, v in r.items() if k != "eval"} | {"config": r["eval"]["config"]}
                                   for n, r in sets.items()},
                          "model": {k: meta.get(k) for k in ("test_top1_by_source", "val_top1", "train_seconds",
                                                             "n_train_letters", "train_config")}})
    print(json.dumps({"checks": checks}))


if __name__ == "__main__":
    main()
