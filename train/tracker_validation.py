"""Validation of tracker training: the held-out references, the validation flights of any
controller, and the scores that select the shipped actor.

Owns: `split_references` (the validation references held out of the training set),
`ROBUST` (the robust evaluation conditions), `validate_controller` (evaluation-protocol
flights on the validation references), `baseline_scores` (the better of PID and geometric
per condition), the selection score (`_score`) and the training-curve plot (`plot_curves`,
re-exported by train.td3). Must not: import torch (train.td3 flies the actor through these).
"""

from __future__ import annotations

import numpy as np

from uav.controllers import CascadedPID, GeometricController
from uav.dynamics import QuadrotorParams
from uav.metrics import finite_mean, flight_metrics
from uav.mismatch import Conditions
from uav.references import SHAPES, References, training_set
from uav.rollout import fly


def split_references(seed: int, val_per_shape: int, n_samples: int = 1000) -> tuple[References, References]:
    """(training references, validation references): the last `val_per_shape` members of
    each shape of training_set(seed) are held out for validation."""
    full = training_set(seed, n_samples=n_samples)
    val = np.concatenate([np.flatnonzero(full.shape == s)[-val_per_shape:] for s in SHAPES]) if val_per_shape else []
    train = np.setdiff1d(np.arange(len(full)), val)
    return full[train], full[np.asarray(val, dtype=int)]


ROBUST = Conditions(mismatch=0.2, noise=True, gust="large")
"""The robust evaluation conditions (validation flights use them on held-out references)."""


def validate_controller(ctrl, refs: References, seed: int, robust: bool = False) -> dict:
    """The validation flights of `validate` for any `uav.controllers.Controller`."""
    out = {}
    for prefix, cond in (("", None), ("robust_", ROBUST))[:2 if robust else 1]:
        m = flight_metrics(fly(ctrl, refs, seed=seed + 12345, conditions=cond))
        out |= {prefix + k: finite_mean(m[k]) for k in ("pos_err_l1", "vel_err_l1", "track_time", "power")}
        out[prefix + "crashed"] = float(m["crashed"].mean())
    return out


def baseline_scores(refs: References, seed: int, params: QuadrotorParams, robust: bool) -> dict:
    """Per condition ('' nominal, 'robust_'), the better validation score of PID and geometric."""
    rows = [validate_controller(c, refs, seed, robust) for c in (CascadedPID(params=params),
                                                                 GeometricController(params))]
    return {prefix: min(_one(v, prefix) for v in rows) for prefix in ("", "robust_")[:2 if robust else 1]}


def _one(v: dict, prefix: str) -> float:
    """One condition's validation score: position error, crashes counted as 1 m each."""
    pe = v[prefix + "pos_err_l1"] if np.isfinite(v[prefix + "pos_err_l1"]) else 1.0
    return pe * (1 - v[prefix + "crashed"]) + 1.0 * v[prefix + "crashed"]


def _score(v: dict, reference: dict | None = None) -> float:
    """Validation score: the mean over the validated conditions of `_one`, each divided by
    `reference[prefix]` when given (TrackerConfig.select 'relative')."""
    prefixes = ("", "robust_") if "robust_pos_err_l1" in v else ("",)
    return float(np.mean([_one(v, p) / (reference[p] if reference else 1.0) for p in prefixes]))


def plot_curves(curves: dict, path) -> None:
    """Training curves: pre-training loss, TD3 reward, validation position error (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    pre = curves.get("pretrain", [])
    if pre:
        ax[0].semilogy([r["pairs"] for r in pre], [r["loss"] for r in pre], "o-")
    ax[0].set(title="pre-training (DAgger)", xlabel="labelled pairs", ylabel="normalised MSE")
    td3 = curves.get("td3", [])
    if td3:
        ax[1].plot([r["td3_step"] for r in td3], [r["reward"] for r in td3], "-")
    ax[1].axhline(1 / np.sqrt(2 * np.pi), color="grey", ls=":", label="max (eq. 4.1)")
    ax[1].set(title="TD3 fine-tuning", xlabel="environment steps", ylabel="mean reward per step")
    ax[1].legend()
    val = [v for v in curves.get("validation", []) if v.get("pos_err_l1") == v.get("pos_err_l1")]
    if val:
        ax[2].semilogy([v["wall_s"] / 60 for v in val], [v["pos_err_l1"] for v in val], "o-")
    ax[2].set(title="validation flights", xlabel="wall time [min]", ylabel="pos_err_l1 [m]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
