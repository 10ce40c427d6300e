"""Validation of tracker training: the held-out references, the validation flights of any
controller, and the scores that select the shipped actor.

Owns: `split_references` (the validation references held out of the training set),
`ROBUST` (the robust evaluation conditions), `validate_controller` (evaluation-protocol
flights on the validation references), `baseline_scores` (the better of PID and geometric
per condition) and the selection score (`_score`). Must not: import torch (train.td3 flies
the actor through these).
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
