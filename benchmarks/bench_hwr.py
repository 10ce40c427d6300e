"""Benchmark of the handwriting recognizer (hwr) on real handwriting of writers outside training.

Two parts, each writing a JSON file and a markdown table with benchmarks/_results.py:

- `--tune` (hwr_tuning): eq. 2.1's parameters on validation writers only (omniglot_latin
  writers 13-16, emnist_sample's validation files, Chars74K samples 32-41), composed into
  words in memory: eq. 2.1 as written, the gated reading and the log-domain reading over a
  grid of (B, alpha, iterations, p0, theta); the chosen setting maximizes top-20 among those with
  at most 39 mean candidates.
- the benchmark (hwr_real): `hwr compose` writes N dictionary words (default 300) from the
  held-out test writers of each letter set (omniglot_latin writers 17-20: `--writers 17-20`;
  emnist_sample: the last 20 % of each letter's files: `--tail 0.2`), 28 px high, neighbours
  touching possible; the PNGs are read back as a user's files would be, and eq. 2.1 (the
  default network), the recursion variant, the grammar graph and the lexicon search run on the
  same observations: top-1/5/10/20, expected rank, mean candidates, ms/word (median, one torch
  thread, model loading excluded); then one `hwr recognize` call on each set's 300 PNGs
  (wall time, model loading included).

Usage: python benchmarks/bench_hwr.py [--tune] [--words 300] [--seed 0] [--quick]
"""

from __future__ import annotations

import argparse
import csv
import json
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
from hwr.eq21 import EqParams  # noqa: E402
from hwr.evaluate import composed_words, evaluate_images, metrics  # noqa: E402
from hwr.recognize import WordRecognizer  # noqa: E402
from hwr.synth import read_word_image  # noqa: E402

import _results  # noqa: E402

TARGETS = {"top20": 0.80, "top1": 0.50, "expected_rank": 5.91, "mean_candidates": 39, "ms_per_word": 50,
           "recognize_300_seconds": 25.0, "top20_gain_points": 5.8}
TEST_SETS = {"omniglot_latin": ["--writers", "17-20"], "emnist_sample": ["--tail", "0.2"]}
SYSTEM_NAMES = {"rbp": "eq. 2.1 (default)", "rbp_recursion": "recursion variant",
                "grammar_graph": "grammar graph", "lexicon_search": "lexicon search"}


def hwr_cmd() -> list[str]:
    return [sys.executable, "-c", "from hwr.cli import main; main()"]


def tune(n_words: int, seed: int) -> None:
    wr = WordRecognizer.load()
    items = []
    for k, src in enumerate(("omniglot_latin", "emnist_sample", "chars74k")):
        items += composed_words(src, "val", n_words, seed + k, wr.trie.words)
    observed = [(wr.observe(img), w) for img, w in items]
    rows = []
    wide = replace(wr.eq_post, theta=1e9, max_candidates=100)

    def score(params: EqParams, n_items: int | None = None, thetas=(3.0, 5.0, 8.0, 12.0)) -> list[dict]:
        wr.eq21.params = params
        wr.eq_post = wide
        sel = observed if n_items is None else observed[:: max(1, len(observed) // n_items)][:n_items]
        ranked = [(wr.recognize(observed=o), w) for o, w in sel]
        out = []
        for th in thetas:
            ranks, cands = [], []
            for c, w in ranked:
                keep = int(min(np.sum(c.scores >= c.scores[0] - th), 100)) if len(c.scores) else 0
                r = c.rank_of(w)
                ranks.append(r if r is not None and r <= keep else None)
                cands.append(keep)
            m = metrics(ranks, cands, [0.0] * len(ranks))
            out.append({**asdict(params), "theta": th, "images": len(ranks),
                        **{k: m[k] for k in ("top1", "top20", "expected_rank", "mean_candidates")}})
        return out

    n_dense = 6  # the dense readings cost ~1 s per word: a few words show them
    for variant in ("as_written", "gated"):
        for b, p0 in ((0.0, 0.1), (3.0, 0.1), (3.0, 0.01)):
            rows += score(EqParams(bandgap=b, p0=p0, alpha=0.5, variant=variant), n_dense, (5.0,))
    for b in (0.5, 1.0, 1.5, 2.0):
        for alpha in (0.2, 0.5, 0.8):
            rows += score(EqParams(bandgap=b, alpha=alpha, variant="log_domain"))
    rows += score(EqParams(bandgap=1.0, alpha=0.5, iterations=2, variant="log_domain"))
    for p0 in (0.01, 0.3):  # p0 cancels in the log-domain reading: the same numbers
        rows += score(EqParams(bandgap=1.0, alpha=0.5, p0=p0, variant="log_domain"), None, (5.0,))
    ok = [r for r in rows if r["variant"] == "log_domain" and r["mean_candidates"] <= TARGETS["mean_candidates"]]
    best = max(ok, key=lambda r: (r["top20"], r["top1"]))
    _results.write("hwr_tuning", "hwr: eq. 2.1 parameters on validation writers", rows,
                   [("variant", "variant"), ("bandgap", "B"), ("alpha", "alpha"), ("p0", "p0"),
                    ("iterations", "iterations"), ("theta", "theta"), ("images", "words"), ("top1", "top-1"),
                    ("top20", "top-20"), ("expected_rank", "E[rank]"), ("mean_candidates", "candidates")],
                   notes=f"Validation writers only ({len(observed)} composed words: omniglot_latin writers 13-16, "
                         "emnist_sample validation files, Chars74K samples 32-41). Chosen (highest top-20 with "
                         f"at most 39 candidates): B={best['bandgap']}, alpha={best['alpha']}, "
                         f"iterations={best['iterations']}, theta={best['theta']}.",
                   extra={"chosen": best, "validation_words": len(observed)})
    print(json.dumps({"chosen": best}))


def run_set(name: str, flags: list[str], n_words: int, seed: int, wr: WordRecognizer, tmp: Path) -> dict:
    folder = tmp / name
    subprocess.run(hwr_cmd() + ["compose", str(data_dir() / "letters" / name), "--out", str(folder), "--words",
                                str(n_words), "--seed", str(seed), "--height", "28", *flags],
                   check=True, capture_output=True, text=True)
    rows = list(csv.DictReader(open(folder / "labels.csv")))
    items = [(read_word_image(folder / r["file"]), r["word"]) for r in rows]
    ev = evaluate_images(items, wr, systems=tuple(SYSTEM_NAMES))
    files = [str(folder / r["file"]) for r in rows]
    t0, c0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    res = subprocess.run(hwr_cmd() + ["recognize", *files, "--json", "--top", "20"], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (c1.ru_utime + c1.ru_stime) - (c0.ru_utime + c0.ru_stime)
    ok = res.returncode == 0
    top1 = None
    if ok:
        got = json.loads(res.stdout)["results"]
        top1 = float(np.mean([bool(g["candidates"]) and g["candidates"][0]["word"] == r["word"]
                              for g, r in zip(got, rows)]))
    return {"eval": ev, "recognize_seconds": wall, "recognize_cpu_seconds": cpu, "recognize_ok": ok,
            "recognize_top1": top1, "compose_flags": " ".join(flags), "words": len(rows)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--words", type=int, default=300, help="composed words per letter set")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tune", action="store_true", help="tune eq. 2.1 on validation writers (hwr_tuning)")
    ap.add_argument("--quick", action="store_true", help="20 words per set, into results/quick/")
    args = ap.parse_args()
    if args.quick:
        _results.use_quick()
        args.words = 20
    if args.tune:
        tune(10 if args.quick else 30, args.seed + 100)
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
