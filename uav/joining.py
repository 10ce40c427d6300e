"""The joining geometric controller: Lee's law with an attitude gain that is stiffer while the
vehicle is far from its reference (joining the trajectory) and the usual one near it.

Owns `JoiningGeometric` and `joining_teacher` (a controller from the gain vector that a tracker
training config stores as `expert_gains`). Why (docs/tracker.md): a stiff attitude loop joins a
trajectory as fast as the cascaded PID, but under a lagged, delayed vehicle (`uav.mismatch`) it
loses stability near the reference; scheduling k_R on the position error keeps the soft loop
wherever gusts and estimation errors put the vehicle (below `near` metres) and the stiff one only
for large errors. The gain is a function of the observed state alone, so a policy can imitate it.
Must not: import torch or any stage package.
"""

from __future__ import annotations

import numpy as np

from uav.constants import GRAVITY
from uav.controllers import DEFAULT_DT, GeometricController, ReferenceSample
from uav.dynamics import QuadrotorParams, QuadState
from uav.errors import InputError

__all__ = ["JoiningGeometric", "joining_teacher"]


class JoiningGeometric(GeometricController):
    """`GeometricController` with k_R = kr + (kr_far - kr) s(d), d = |p - p_d| [m] and s the
    linear ramp from 0 at `near` to 1 at `far` (clipped to [0, 1]); every other gain as given."""

    name = "geometric-joining"

    def __init__(self, params: QuadrotorParams | None = None, dt: float = DEFAULT_DT, *, kr_far: float,
                 near: float, far: float, **gains):
        super().__init__(params, dt, **gains)
        self.kr_far, self.near, self.far = float(kr_far), float(near), float(far)
        if not (np.isfinite(self.kr_far) and self.kr_far > 0):
            raise InputError(f"kr_far must be a positive finite number, got {kr_far}")
        if not (np.isfinite(self.near) and np.isfinite(self.far) and 0 <= self.near < self.far):
            raise InputError(f"the joining ramp needs 0 <= near < far [m], got near {near}, far {far}")

    def _attitude_gain(self, state: QuadState, ref: ReferenceSample) -> np.ndarray:
        d = np.linalg.norm(state.position - ref.pos, axis=1)
        s = np.clip((d - self.near) / (self.far - self.near), 0.0, 1.0)
        return (self.kr + (self.kr_far - self.kr) * s)[:, None]


def joining_teacher(params: QuadrotorParams, gains) -> GeometricController:
    """The geometric controller of a gain vector KX KV KR KW FB [KR_FAR NEAR FAR]: k_x/m, k_v/m
    [1/s^2, 1/s], k_R [N m/rad], k_W [N m s/rad], feedback limit [g], and optionally the joining
    schedule (k_R far from the reference, ramp from NEAR to FAR metres); empty: Lee's gains."""
    g = [float(v) for v in gains]
    if not g:
        return GeometricController(params)
    if len(g) not in (5, 8):
        raise InputError(f"teacher gains are 5 (KX KV KR KW FB) or 8 (+ KR_FAR NEAR FAR) numbers, got {len(g)}")
    m = params.mass
    base = dict(kx=g[0] * m, kv=g[1] * m, kr=g[2], kw=g[3], max_feedback_acc=g[4] * GRAVITY)
    if len(g) == 5:
        return GeometricController(params, **base)
    return JoiningGeometric(params, kr_far=g[5], near=g[6], far=g[7], **base)
