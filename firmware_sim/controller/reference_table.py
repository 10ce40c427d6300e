"""The desired trajectory sampled once per flight at every lockstep frame time.

Owns `ReferenceTable`: for a `mission.DesiredTrajectory` and the lockstep control period,
the position, velocity, acceleration, jerk and the flat attitude (rotation, body rate, body
acceleration, thrust from `uav.references.differential_flatness`, the one home of that rule)
at t_k = k * period for the whole trajectory, computed in one batched pass when the
trajectory is built, instead of one batch-1 evaluation (and a dozen small arrays) per frame.
`row(t)` answers a trajectory time that lies on the grid (within 1 us; lockstep frames do)
with the table's row, anything else with None: the caller samples the trajectory itself.
Must not: talk MAVLink, decide anything about the flight, import torch.
"""

from __future__ import annotations

import math

import numpy as np

from uav.controllers import ReferenceSample
from uav.references import differential_flatness

__all__ = ["ReferenceTable"]

_ON_GRID_S = 1e-6  # a trajectory time this close to t_k is t_k (frame stamps are whole microseconds)


class ReferenceTable:
    """The trajectory `traj` at t_k = k * period, k = 0 .. its duration / period + 1 (module
    docstring). `row(t)` -> (pos (3,), vel (3,), acc (3,), ReferenceSample of batch 1) or None."""

    def __init__(self, traj, period: float):
        self.period = float(period)
        n = int(math.ceil(traj.duration / self.period)) + 2
        t = np.arange(n) * self.period
        m = traj.jerks.shape[0]
        # the step of t_k: a frame time on a step boundary (up to rounding) takes the later step
        i = np.minimum(np.floor(t / traj.h + 1e-9).astype(int), m - 1)
        tau = np.maximum(t - i * traj.h, 0.0)[:, None]
        s, j = traj.states[i], traj.jerks[i]
        b, v, a = s[:, 0:3], s[:, 3:6], s[:, 6:9]
        pos = b + v * tau + a * (tau * tau / 2.0) + j * (tau**3 / 6.0)
        vel = v + a * tau + j * (tau * tau / 2.0)
        acc = a + j * tau
        after = t >= traj.duration - 1e-9  # after the end: at rest at the last point (as sample())
        pos[after], vel[after], acc[after] = traj.states[-1, 0:3], 0.0, 0.0
        jerk = np.where(after[:, None], 0.0, j)
        flat = differential_flatness(acc, jerk, np.zeros_like(acc), traj.yaw, mass=traj.params.mass)
        self.pos, self.vel, self.acc, self.jerk = pos, vel, acc, jerk
        self.rotation, self.body_rate, self.body_acc = flat.rotation, flat.body_rate, flat.body_acc
        self.thrust = np.asarray(flat.thrust, dtype=float).reshape(n)
        self.yaw = np.full(1, traj.yaw)
        self._zero = np.zeros(1)
        self._zero3 = np.zeros((1, 3))
        self.size = n

    def row(self, t: float):
        """The table's (pos, vel, acc, ReferenceSample) at trajectory time t [s], or None off the grid."""
        k = int(round(t / self.period))
        if not 0 <= k < self.size or abs(t - k * self.period) > _ON_GRID_S:
            return None
        sl = slice(k, k + 1)
        ref = ReferenceSample(self.pos[sl], self.vel[sl], self.acc[sl], self.jerk[sl], self._zero3, self.yaw,
                              self._zero, self._zero, self.rotation[sl], self.body_rate[sl], self.body_acc[sl],
                              self.thrust[sl])
        return self.pos[k], self.vel[k], self.acc[k], ref
