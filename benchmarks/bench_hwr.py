"""Benchmark of the handwriting recognizer (hwr): speed, accuracy, baselines, ablation.

Measures, on this machine with one torch thread:
- trie construction time for the full 58k-word dictionary (median of 5 builds),
- the word-level evaluation of `hwr eval` (full system, grammar graph, lexicon search,
  ablation) on synthetic words from the 13 unseen test writers,
- the shipped recognizer's per-class top-i character accuracy (from its checkpoint).

Writes benchmarks/results/hwr_bench.json, hwr_bench.md and plots hwr_ablation.png,
hwr_topk.png, hwr_char_topi.png; with --quick (20 words, one trie build) the same files in
benchmarks/results/quick/. Usage: python benchmarks/bench_hwr.py [--words 200] [--seed 0] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hwr import ALPHABET  # noqa: E402
from hwr import data as hd  # noqa: E402
from hwr.evaluate import ABLATION, evaluate  # noqa: E402
from hwr.recognize import WordRecognizer  # noqa: E402
from hwr.trie import build_trie  # noqa: E402

import _results  # noqa: E402

TARGETS = {"expected_rank": 5.91, "mean_candidates": 39, "ms_per_word": 50, "trie_seconds": 5}


def trie_seconds(repeats: int = 5) -> tuple[float, int]:
    words = hd.load_words()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        t = build_trie(words)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), t.n_nodes


def markdown(res: dict) -> str:
    cfg = res["eval"]["config"]
    lines = [
        "# hwr benchmark",
        "",
        f"{cfg['words']} words x {cfg['images_per_word']} image(s), seed {cfg['seed']}, test writers "
        f"(13 per letter, unseen in training), dictionary {cfg['dictionary_words']} words, "
        f"trie {cfg['trie_nodes']} neurons; {res['machine']}, 1 torch thread, "
        f"1-min load average {res['load_average']:.1f} on 2 shared cores (wall times are inflated "
        "by other work; CPU times are not).",
        "",
        "| system | top-1 | top-5 | top-10 | top-20 | mean candidates | expected rank | MRR "
        "| ms/word wall | ms/word CPU |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    rows = dict(res["eval"]["systems"]) | {f"ablation: {k}": v for k, v in res["eval"].get("ablation", {}).items()}
    for name, m in rows.items():
        er = "-" if m["expected_rank"] is None else f"{m['expected_rank']:.2f}"
        lines.append(f"| {name} | {m['top1']:.3f} | {m['top5']:.3f} | {m['top10']:.3f} | {m['top20']:.3f} | "
                     f"{m['mean_candidates']:.1f} | {er} | {m['mrr']:.3f} | {m['ms_per_word']:.1f} | "
                     f"{m['cpu_ms_per_word']:.1f} |")
    g = res["eval"].get("gain_over_grammar_graph", {})
    full = res["eval"]["systems"]["rbp"]
    red = g.get("candidate_reduction_percent")
    cand = ("n/a" if red is None else f"{red:.1f} % fewer candidates" if red >= 0
            else f"{-red:.1f} % more candidates")
    lines += [
        "",
        "Gain of the full system over the grammar graph: "
        f"{g.get('top20_accuracy_points', float('nan')):+.1f} points top-20, "
        f"{g.get('top1_accuracy_points', float('nan')):+.1f} points top-1, {cand} "
        "(dissertation: +5.8 % accuracy, 15.2 % fewer candidates).",
        "",
        "| target (dissertation) | value | measured | met |",
        "|---|---|---|---|",
        f"| expected rank (Fig. 2.11) | <= {TARGETS['expected_rank']} | {full['expected_rank'] or float('nan'):.2f} | "
        f"{'yes' if (full['expected_rank'] or np.inf) <= TARGETS['expected_rank'] else 'no'} |",
        f"| mean candidates (Fig. 2.12) | <= {TARGETS['mean_candidates']} | {full['mean_candidates']:.1f} | "
        f"{'yes' if full['mean_candidates'] <= TARGETS['mean_candidates'] else 'no'} |",
        f"| ms per word, median (CPU time; wall {full['ms_per_word']:.1f} at load {res['load_average']:.1f}) "
        f"| <= {TARGETS['ms_per_word']} | {full['cpu_ms_per_word']:.1f} | "
        f"{'yes' if full['cpu_ms_per_word'] <= TARGETS['ms_per_word'] else 'no'} |",
        f"| trie construction, s | <= {TARGETS['trie_seconds']} | {res['trie_seconds']:.3f} | "
        f"{'yes' if res['trie_seconds'] <= TARGETS['trie_seconds'] else 'no'} |",
        "",
        "Character recognizer (artifacts/hwr_lenet.pt), test writers, true letter within the i highest scores:",
        "",
        "| i | 1 | 2 | 3 | 4 | 5 | 6 |",
        "|---|---|---|---|---|---|---|",
        "| mean over letters | " + " | ".join(f"{v:.3f}" for v in res["char_topi_mean"]) + " |",
        "",
        f"Training time of the shipped model: {res['train_seconds']:.0f} s (1 thread, shared 2-core machine).",
        "",
    ]
    return "\n".join(lines)


def plots(res: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    abl = res["eval"]["ablation"]
    names = list(abl)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4))
    for ax, key, title in zip(axes, ("top20", "expected_rank", "mean_candidates"),
                              ("top-20 accuracy", "expected rank (within top 20)", "mean candidates")):
        vals = [abl[n][key] if abl[n][key] is not None else np.nan for n in names]
        ax.bar(range(len(names)), vals, color="#4477aa")
        ax.set_xticks(range(len(names)), names, rotation=20, fontsize=8)
        ax.set_title(title, fontsize=10)
    fig.suptitle("hwr ablation (cf. Fig. 2.10-2.12)", fontsize=11)
    fig.tight_layout()
    fig.savefig(out / "hwr_ablation.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5, 3.4))
    for name, m in res["eval"]["systems"].items():
        ax.plot([1, 5, 10, 20], [m[f"top{k}"] for k in (1, 5, 10, 20)], marker="o", label=name)
    ax.set_xlabel("k")
    ax.set_ylabel("top-k word accuracy")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8)
    ax.set_title("full system vs baselines (cf. Fig. 2.13)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "hwr_topk.png", dpi=110)
    plt.close(fig)

    per = res["char_topi_per_class"]
    arr = np.array([per[c] for c in ALPHABET])
    fig, ax = plt.subplots(figsize=(10, 3.2))
    for i in range(arr.shape[1] - 1, -1, -1):
        ax.bar(range(26), arr[:, i], label=f"top-{i + 1}", color=plt.cm.viridis(i / arr.shape[1]))
    ax.set_xticks(range(26), list(ALPHABET))
    ax.set_ylim(0, 1.02)
    ax.set_ylabel("test accuracy")
    ax.legend(fontsize=7, ncol=6, loc="lower right")
    ax.set_title("LeNet per-class test accuracy: true letter within the i highest scores (cf. Fig. 2.9)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "hwr_char_topi.png", dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--words", type=int, default=200)
    ap.add_argument("--images-per-word", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="20 words and one trie build, into results/quick/")
    args = ap.parse_args()
    if args.quick:
        _results.use_quick()
        args.words = 20
    out = _results.results_dir()
    t_trie, nodes = trie_seconds(1 if args.quick else 5)
    wr = WordRecognizer.load()
    t0 = time.perf_counter()
    ev = evaluate(args.words, args.images_per_word, args.seed, wr, ablation=True)
    res = {
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip()
        + f", Python {platform.python_version()}",
        "trie_seconds": t_trie,
        "load_average": float(os.getloadavg()[0]),
        "trie_nodes": nodes,
        "eval_seconds": time.perf_counter() - t0,
        "eval": ev,
        "char_topi_mean": wr.recognizer.meta["test_topi_mean"],
        "char_topi_per_class": wr.recognizer.meta["test_topi_per_class"],
        "train_seconds": wr.recognizer.meta["train_seconds"],
        "ablation_stages": {k: v.__dict__ for k, v in ABLATION.items()},
    }
    (out / "hwr_bench.json").write_text(json.dumps(res, indent=1))
    (out / "hwr_bench.md").write_text(markdown(res))
    plots(res, out)
    print(json.dumps({"trie_seconds": t_trie, "rbp": ev["systems"]["rbp"]}))


if __name__ == "__main__":
    main()
