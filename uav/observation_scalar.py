"""The neural tracker's observation for one vehicle, in plain floats.

Owns `ScalarTrackerObservation`: the vector `uav.controllers.TrackerObservation.build`
gives for a batch of one (the same layout, heading frame and formulas; tested equal to
1e-12 on random states, tests/firmware_sim/test_observation_scalar.py), computed with Python floats
instead of a dozen numpy calls on (1, 3) arrays, which at batch 1 cost far more in call
overhead than the arithmetic. For a flight loop that builds one observation per control
step (`edgeflight fly`). Batches of vehicles use TrackerObservation.
Must not: define the layout (that is `uav.controllers`'; the slots here follow it).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["ScalarTrackerObservation", "observation_values"]


def _rows(m) -> tuple:
    """A 3x3 rotation as 9 row-major floats (from (3, 3), (1, 3, 3), (9,) or nested rows)."""
    a = np.asarray(m, dtype=float).reshape(9)
    return tuple(a.tolist())


def observation_values(pos, vel, rot, body_rate, ref_pos, ref_vel, ref_acc, ref_rot, ref_body_rate,
                       acceleration, extended: bool) -> list[float]:
    """The observation (36 or 42 floats) of one vehicle: its position, velocity (3,) world,
    rotation (9 row-major floats), body rate (3,); the reference's position, velocity,
    acceleration (3,), rotation (9 row-major), body rate (3,); the acceleration estimate (3,)."""
    r00, r10 = rot[0], rot[3]
    n = max(math.hypot(r00, r10), 1e-12)  # heading frame H = Rz(psi), psi = atan2(R_10, R_00)
    c, s = r00 / n, r10 / n

    def h(x0, x1, x2):
        return [c * x0 + s * x1, -s * x0 + c * x1, x2]

    def hr(m):  # H^T M, row-major
        return [c * m[0] + s * m[3], c * m[1] + s * m[4], c * m[2] + s * m[5],
                -s * m[0] + c * m[3], -s * m[1] + c * m[4], -s * m[2] + c * m[5],
                m[6], m[7], m[8]]

    out = h(ref_pos[0] - pos[0], ref_pos[1] - pos[1], ref_pos[2] - pos[2])
    out += h(*ref_vel)
    out += h(*ref_acc)
    out += hr(ref_rot)
    out += [0.0, 0.0, 0.0]  # the vehicle's own position in its centred frame
    out += h(*vel)
    out += h(*acceleration)
    out += hr(rot)
    if extended:
        out += list(ref_body_rate)
        out += list(body_rate)
    return out


class ScalarTrackerObservation:
    """`TrackerObservation(extended).build` for batch 1: `build(state, ref, acceleration)`
    takes a batch-1 `QuadState` and `ReferenceSample` and the acceleration (3,) and gives the
    (1, 36) or (1, 42) float64 observation."""

    def __init__(self, extended: bool = False):
        self.extended = bool(extended)
        self.size = 42 if self.extended else 36

    def build(self, state, ref, acceleration) -> np.ndarray:
        vals = observation_values(
            state.position.reshape(3).tolist(), state.velocity.reshape(3).tolist(), _rows(state.rotation),
            state.body_rate.reshape(3).tolist(), ref.pos.reshape(3).tolist(), ref.vel.reshape(3).tolist(),
            ref.acc.reshape(3).tolist(), _rows(ref.rotation), ref.body_rate.reshape(3).tolist(),
            np.asarray(acceleration, dtype=float).reshape(3).tolist(), self.extended)
        return np.array([vals])
