"""Statistics over seeds (Agarwal et al., NeurIPS 2021, "Deep RL at the edge of the statistical
precipice"): the interquartile mean of each numeric result key and its 95 % bootstrap
confidence interval.

Owns: which result values count (numeric leaves of the command's JSON, nested keys joined with
dots; booleans, lists, strings and None left out), the IQM and its interval, and the summary
per setting.
Must not: run trials or draw.

Choices (and why)
- IQM is rliable's (`rliable.metrics.aggregate_iqm`: the mean of the middle 50 % of runs,
  scipy's trim_mean at 25 %). The interval is the percentile bootstrap over runs that
  rliable's `get_interval_estimates` computes for one task (its stratified bootstrap with one
  stratum), drawn here with `scipy.stats.bootstrap`: rliable 1.2.0's own bootstrap goes through
  the `arch` package, whose 7.x releases do not import under pandas 3 and whose 8.x releases
  reject the `random_state` argument rliable passes. The seed of the resampling is fixed, so a
  summary is the same every time it is computed.
- With one run there is no spread to resample: IQM is that value and the interval is null
  (n says why). With identical runs the interval is [v, v].
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["BOOTSTRAP_SEED", "RESAMPLES", "iqm", "iqm_ci", "numeric_leaves", "summarize"]

BOOTSTRAP_SEED = 0
RESAMPLES = 2000
CONFIDENCE = 0.95
SKIP_KEYS = {"seed"}  # the trial's own seed, echoed by the command, is not a result


def iqm(values) -> float:
    """Interquartile mean of a 1-D array of runs (rliable)."""
    from rliable import metrics

    return float(metrics.aggregate_iqm(np.asarray(values, dtype=float)))


def iqm_ci(values, confidence: float = CONFIDENCE, resamples: int = RESAMPLES,
           seed: int = BOOTSTRAP_SEED) -> tuple[float, list[float] | None]:
    """(IQM, [low, high] percentile-bootstrap interval or None when there is one run)."""
    x = np.asarray(values, dtype=float)
    if x.ndim != 1 or len(x) == 0:
        raise ValueError("iqm_ci needs a non-empty 1-D array of runs")
    point = iqm(x)
    if len(x) == 1:
        return point, None
    if np.all(x == x[0]):
        return point, [float(x[0]), float(x[0])]
    from scipy.stats import bootstrap, trim_mean

    # the statistic is rliable's aggregate_iqm (trim_mean at 25 %) along the resample axis, vectorized
    res = bootstrap((x,), lambda s, axis: trim_mean(s, 0.25, axis=axis), vectorized=True, n_resamples=resamples,
                    confidence_level=confidence, method="percentile", rng=np.random.default_rng(seed))
    return point, [float(res.confidence_interval.low), float(res.confidence_interval.high)]


def numeric_leaves(result: dict, prefix: str = "") -> dict[str, float]:
    """Numeric values of a JSON result, nested keys joined with '.' (lists and non-numbers skipped)."""
    out = {}
    for key, value in result.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(numeric_leaves(value, name + "."))
        elif isinstance(value, bool) or name in SKIP_KEYS:
            continue
        elif isinstance(value, (int, float)) and math.isfinite(value):
            out[name] = float(value)
    return out


def summarize(records: list[dict], varied: list[str]) -> list[dict]:
    """Per setting (the values of the `varied` settings): trials, ok runs, and for each numeric
    result key its runs' IQM, 95 % CI, n, and the per-seed values; failed trials count only in
    `failed`. Settings keep the spec's order."""
    groups: dict[str, dict] = {}
    for rec in records:
        setting = {k: rec["settings"].get(k) for k in varied}
        key = repr(sorted(setting.items()))
        g = groups.setdefault(key, {"settings": setting, "trials": 0, "ok": 0, "failed": 0, "runs": []})
        g["trials"] += 1
        if rec["status"] == "ok":
            g["ok"] += 1
            g["runs"].append((rec["seed"], numeric_leaves(rec["result"])))
        else:
            g["failed"] += 1
    summary = []
    for g in groups.values():
        keys = sorted({k for _, leaves in g["runs"] for k in leaves})
        metrics = {}
        for k in keys:
            pairs = [(seed, leaves[k]) for seed, leaves in g["runs"] if k in leaves]
            point, ci = iqm_ci([v for _, v in pairs])
            metrics[k] = {"iqm": point, "ci95": ci, "n": len(pairs), "seeds": [s for s, _ in pairs],
                          "values": [v for _, v in pairs]}
        summary.append({"settings": g["settings"], "trials": g["trials"], "ok": g["ok"], "failed": g["failed"],
                        "metrics": metrics})
    return summary


def method() -> dict:
    """How the summary was computed (recorded with every sweep)."""
    return {"point": "interquartile mean (rliable.metrics.aggregate_iqm)",
            "interval": f"{int(CONFIDENCE * 100)} % percentile bootstrap over seeds (scipy.stats.bootstrap)",
            "resamples": RESAMPLES, "bootstrap_seed": BOOTSTRAP_SEED, "one_seed": "ci95 is null"}
