"""The train-side layer of tracker evaluation: controllers by name or checkpoint, PID tuning.

Owns `make_controller` (a `uav.controllers.Controller` by CLI name, or a tracker checkpoint
flown through `train.td3.load_actor_controller`) and the PID tuning procedure on training
trajectories (`tune_pid`). The flights and their metrics are `uav.rollout` and
`uav.metrics` (numpy only); callers import them from there.
Must not: train networks, fly or score flights itself. Importing it needs numpy only; torch
is imported lazily, only to load a neural actor from a checkpoint.
"""

from __future__ import annotations

import numpy as np

from uav.controllers import CascadedPID, Controller, PIDGains
from uav.ctbr import ALL_CONTROLLERS as CONTROLLERS
from uav.dynamics import QuadrotorParams
from uav.errors import InputError
from uav.metrics import finite_mean, flight_metrics
from uav.references import SHAPES, training_set
from uav.rollout import fly


def make_controller(name: str | None = None, model: str | None = None, params: QuadrotorParams | None = None,
                    dt: float = 0.01) -> Controller:
    """A controller by CLI name ('pid', 'geometric', 'geometric-rates') or a tracker checkpoint path."""
    if (name is None) == (model is None):
        raise InputError("give exactly one of --controller or --model")
    if model is not None:
        from train.td3 import load_actor_controller  # torch, lazily

        return load_actor_controller(model, params=params)
    if name not in CONTROLLERS:
        raise InputError(f"unknown controller {name!r}; choose one of {sorted(CONTROLLERS)}")
    return CONTROLLERS[name](params=params, dt=dt)


def tune_pid(seed: int = 0, n_per_shape: int = 24, n_samples: int = 1000, max_evals: int = 300,
             start=None) -> tuple[PIDGains, list[dict]]:
    """Tune `CascadedPID` gains on training trajectories (never the test set).

    Objective: mean |p - p_d|_1 + 0.3 |v - v_d|_1 (m, m/s) over n_per_shape members of
    each shape of `training_set(seed)` under the evaluation protocol of `uav.rollout`
    (initial offset, same dynamics), plus 10 per crashed flight. Nelder-Mead (scipy) on the
    logarithms of the 12 gains in PIDGains.TUNED. Returns (best gains, history of evaluations).
    """
    from scipy.optimize import minimize

    full = training_set(seed, n_samples=n_samples)
    idx = np.concatenate([np.flatnonzero(full.shape == s)[:n_per_shape] for s in SHAPES])
    refs = full[idx]
    base = PIDGains() if start is None else start
    history = []

    def objective(x):
        gains = PIDGains.from_vector(x, base)
        flight = fly(CascadedPID(gains=gains), refs, seed=seed + 1)
        m = flight_metrics(flight)
        crashed = float(m["crashed"].sum())
        value = finite_mean(m["pos_err_l1"]) + 0.3 * finite_mean(m["vel_err_l1"]) + 10.0 * crashed / len(refs)
        if not np.isfinite(value):
            value = 1e3
        history.append({"value": value, "gains": gains.as_dict()})
        return value

    res = minimize(objective, base.to_vector(), method="Nelder-Mead",
                   options={"maxfev": max_evals, "xatol": 1e-3, "fatol": 1e-5, "initial_simplex": None})
    return PIDGains.from_vector(res.x, base), history
