"""Evaluation: metric definitions, and a CI-sized end-to-end run with an accuracy floor."""

import numpy as np
import pytest

from hwr.evaluate import evaluate, metrics

# Stated floors for the CI-sized run below (12 test-writer words, seed 0). The 200-word
# benchmarks (benchmarks/results/hwr_real.md) measure real handwriting; these floors only
# catch a broken pipeline (a random guess over 58k words scores ~0).
FLOOR_TOP20 = 0.9  # eq. 2.1 over the lattice (the default) measured 1.0 (12 of 12; 0.917 at geometry 0.5)
FLOOR_TOP1 = 0.65  # measured 0.750 (9 of 12; 0.917 with the lattice before the touching cuts and geometry 0.5)
FLOOR_GRAMMAR_TOP20 = 0.55  # the grammar graph measured 0.583 (7 of 12; 0.667 before the deslant became
# conditional on separating the letters: one word; on 60 words of seed 1 it rose 0.717 -> 0.783)
FLOOR_TOP20_40_WORDS = 0.6  # the slow 40-word run (other words): a guard against a broken pipeline


def test_metrics_definitions():
    m = metrics([1, 3, None, 25], [5, 10, 0, 40], [0.01, 0.02, 0.03, 0.04])
    assert m["top1"] == 0.25 and m["top5"] == 0.5 and m["top20"] == 0.5
    assert m["expected_rank"] == 2.0  # ranks within the top 20: 1 and 3
    assert np.isclose(m["mrr"], (1 + 1 / 3 + 0 + 1 / 25) / 4)
    assert m["mean_candidates"] == 13.75 and np.isclose(m["ms_per_word"], 25.0)


def test_end_to_end_accuracy_floor():
    res = evaluate(12, 1, seed=0, ablation=False, systems=("rbp", "grammar_graph"))
    full = res["systems"]["rbp"]
    assert full["n_images"] == 12
    assert full["top20"] >= FLOOR_TOP20 and full["top1"] >= FLOOR_TOP1
    assert full["top1"] <= full["top5"] <= full["top10"] <= full["top20"]
    assert 0 < full["mean_candidates"] <= 100
    assert res["systems"]["grammar_graph"]["top20"] >= FLOOR_GRAMMAR_TOP20
    assert "gain_over_grammar_graph" in res


def test_unknown_system_is_rejected():
    with pytest.raises(ValueError, match="unknown systems"):
        evaluate(1, 1, 0, systems=("oracle",))


@pytest.mark.slow
def test_full_eval_with_ablation_and_lexicon_search():
    res = evaluate(40, 1, seed=1, ablation=True)
    assert set(res["ablation"]) == {"no_constraints", "+preprocessing", "+segmentation", "+gmm"}
    # the last ablation stage is the full system: same ranks, same candidates
    for k in ("top1", "top20", "mean_candidates", "mrr"):
        assert res["ablation"]["+gmm"][k] == res["systems"]["rbp"][k]
    assert res["systems"]["rbp"]["top20"] >= FLOOR_TOP20_40_WORDS
    assert res["systems"]["lexicon_search"]["n_images"] == 40
