"""Flight metrics of trajectory trackers (§4.3): what a batch of closed-loop flights scored.

Owns `Flight` (the per-step traces of K flights that `uav.rollout.fly` records), the
per-flight metrics (`flight_metrics`), their per-shape and overall means (`summarize`),
`finite_mean` and `relative_change`, and the thresholds that define the metrics.
Must not: fly a vehicle (that is `uav.rollout`), import torch or anything beyond numpy and
`uav`.

Metrics per flight (means over flights that did not crash):
- pos_err_l1 [m], vel_err_l1 [m/s]: time means of |p - p_d|_1 and |v - v_d|_1 (the
  dissertation's L1 errors), over the whole flight including the joining transient;
  steady_pos_err_l1, steady_vel_err_l1: the same from STEADY_FROM (3 s) on (tracking once
  joined).
- track_time [s]: the first time after which the distance |p - p_d|_2 stays below
  TRACK_THRESHOLD = 0.1 m for the rest of the flight (the flight length if never). The
  dissertation's 1e-4 m is far below what any onboard position estimate resolves; a
  decimetre is the accuracy class of a good outdoor estimate (RTK-GNSS/VIO fusion), so
  "tracking" means the error is no longer distinguishable from estimation error.
  `tracked` is the fraction of flights that reached it.
- power [W]: time mean of `uav.power.rotor_power` of the applied (saturated) command.
- yaw_err [rad]: time mean of |psi - psi_d| (ZYX yaw, wrapped to [0, pi]): the heading, which
  the position metrics do not see, when the flight recorded it.
- crashed: the fraction of flights that crashed (crash rules: `uav.rollout`).
- With gusts: peak_deviation [m] = the largest distance to the reference within
  PEAK_WINDOW (3 s) of the onset; recovery_time [s] = time from the onset until the
  distance is back within e_pre + RECOVERY_MARGIN (e_pre: the largest distance in the
  0.5 s before the onset) and stays there for RECOVERY_HOLD (1 s); `recovered` = fraction
  that did within the flight (recovery_time means are over those).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uav.references import SHAPES

__all__ = ["TRACK_THRESHOLD", "STEADY_FROM", "RECOVERY_MARGIN", "RECOVERY_HOLD", "PEAK_WINDOW", "METRICS",
           "GUST_METRICS", "Flight", "flight_metrics", "finite_mean", "summarize", "relative_change"]

TRACK_THRESHOLD = 0.1  # m, "tracking" distance for track_time
STEADY_FROM = 300  # step (3 s): steady_* errors average from here on (joining is over)
RECOVERY_MARGIN = 0.01  # m, recovery band above the pre-gust error
RECOVERY_HOLD = 100  # steps (1 s) the error must stay in the band
PEAK_WINDOW = 300  # steps (3 s) after the onset searched for the peak deviation
METRICS = ("pos_err_l1", "vel_err_l1", "track_time", "power", "crashed")
GUST_METRICS = ("peak_deviation", "recovery_time", "recovered")


@dataclass
class Flight:
    """Traces of K flights of T steps (arrays over (K, T[, 3])) and per-flight facts."""

    pos_err_l1: np.ndarray  # (K, T) m
    vel_err_l1: np.ndarray  # (K, T) m/s
    distance: np.ndarray  # (K, T) m, |p - p_d|_2
    power: np.ndarray  # (K, T) W
    crashed: np.ndarray  # (K,) bool
    crash_step: np.ndarray  # (K,) int, T if never
    dt: float
    positions: np.ndarray | None = None  # (K, T, 3) m, when record=True
    gust_onset: np.ndarray | None = None  # (K,) int step
    gust_force: np.ndarray | None = None  # (K, 3) N
    yaw_err: np.ndarray | None = None  # (K, T) rad, |psi - psi_d| wrapped to [0, pi]


def flight_metrics(flight: Flight) -> dict[str, np.ndarray]:
    """Per-flight metrics (K,) (see the module docstring); NaN for crashed flights."""
    k, t_len = flight.distance.shape
    ok = ~flight.crashed
    res = {name: np.where(ok, getattr(flight, name).mean(axis=1), np.nan)
           for name in ("pos_err_l1", "vel_err_l1", "power")}
    above = flight.distance >= TRACK_THRESHOLD
    # last step at or above the threshold; tracking starts one step later
    last_above = np.where(above.any(axis=1), t_len - 1 - np.argmax(above[:, ::-1], axis=1), -1)
    tracked = last_above < t_len - 1
    late = slice(min(STEADY_FROM, t_len - 1), None)
    res["steady_pos_err_l1"] = np.where(ok, flight.pos_err_l1[:, late].mean(axis=1), np.nan)
    res["steady_vel_err_l1"] = np.where(ok, flight.vel_err_l1[:, late].mean(axis=1), np.nan)
    res["track_time"] = np.where(ok, np.where(tracked, (last_above + 1) * flight.dt, t_len * flight.dt), np.nan)
    res["tracked"] = np.where(ok, tracked.astype(float), np.nan)
    res["crashed"] = flight.crashed.astype(float)
    if flight.yaw_err is not None:
        res["yaw_err"] = np.where(ok, flight.yaw_err.mean(axis=1), np.nan)
    if flight.gust_onset is not None:
        peak = np.full(k, np.nan)
        recovery = np.full(k, np.nan)
        for i in range(k):  # per-flight windows of different onsets; K x a few ops, not a hot path
            if not ok[i]:
                continue
            n0 = int(flight.gust_onset[i])
            d = flight.distance[i]
            pre = d[max(0, n0 - 50):n0].max() if n0 > 0 else 0.0
            peak[i] = d[n0:n0 + PEAK_WINDOW].max()
            inside = d[n0:] <= pre + RECOVERY_MARGIN
            # first index j from which `inside` holds for RECOVERY_HOLD steps (or to the end)
            run = np.zeros(inside.size + 1, dtype=int)
            for j in range(inside.size - 1, -1, -1):
                run[j] = run[j + 1] + 1 if inside[j] else 0
            hold = np.minimum(RECOVERY_HOLD, inside.size - np.arange(inside.size))
            good = np.flatnonzero((run[:-1] >= hold) & (np.arange(inside.size) >= 5))
            if good.size:
                recovery[i] = good[0] * flight.dt
        res["peak_deviation"] = peak
        res["recovery_time"] = recovery
        res["recovered"] = np.where(ok, np.isfinite(recovery).astype(float), np.nan)
    return res


def finite_mean(x: np.ndarray) -> float:
    """Mean of the finite entries of x (NaN when there are none): crashed flights left out."""
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else float("nan")


def summarize(per_flight: dict[str, np.ndarray], shapes: np.ndarray) -> dict:
    """Per-shape and overall means: {"line": {...}, ..., "mean": {...}} (crashed is a fraction)."""
    groups = [s for s in SHAPES if s in set(shapes)] + sorted(set(shapes) - set(SHAPES))
    out = {}
    for name in groups + ["mean"]:
        sel = np.ones(shapes.size, dtype=bool) if name == "mean" else shapes == name
        row = {key: finite_mean(v[sel]) for key, v in per_flight.items() if key != "crashed"}
        row["crashed"] = float(per_flight["crashed"][sel].mean())
        row["flights"] = int(sel.sum())
        out[name] = row
    return out


def relative_change(new: float, base: float) -> float:
    """(base - new) / base: the fraction by which `new` is lower than `base` (0.58 = 58 % less)."""
    return float((base - new) / base) if base and np.isfinite(base) and np.isfinite(new) else float("nan")
