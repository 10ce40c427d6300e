"""The joining geometric controllers: Lee's law with an attitude gain that is stiffer while the
vehicle is far from its reference (joining the trajectory) and the usual one near it, and the
shaped variant that also stiffens and shapes the position loop far away and softens yaw.

Owns `JoiningGeometric`, `ShapedJoining` and `joining_teacher` (a controller from the gain vector
that a tracker training config stores as `expert_gains`). Why (docs/tracker.md): a stiff attitude loop joins a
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

__all__ = ["JoiningGeometric", "ShapedJoining", "joining_teacher"]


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

    def _ramp(self, distance: np.ndarray) -> np.ndarray:
        """s(d) (B,): 0 up to `near` metres from the reference, 1 from `far`, linear between."""
        return np.clip((distance - self.near) / (self.far - self.near), 0.0, 1.0)

    def _attitude_gain(self, state: QuadState, ref: ReferenceSample) -> np.ndarray:
        s = self._ramp(np.linalg.norm(state.position - ref.pos, axis=1))
        return (self.kr + (self.kr_far - self.kr) * s)[:, None]


class ShapedJoining(JoiningGeometric):
    """`JoiningGeometric` with a shaped position loop and a soft yaw axis (docs/tracker.md).

    Position loop, per unit mass, with e = p - p_d, d = |e|, s = s(d) the joining ramp:
        k_p = k_x / k_v and k_vv = k_v, each ramped from the near to the far value by s,
        phi(d) = k_p d up to l = a / k_p^2, sqrt(2 a (d - l / 2)) beyond (a square-root
        speed profile: the vehicle approaches at the braking speed of acceleration a instead
        of slowing exponentially, as in ArduPilot's sqrt_controller),
        fb = k_vv (e_v + phi(d) e / d),
    limited by one common factor to |fb_xy| <= `max_feedback_acc` and |fb_z| <= `max_vertical_fb`
    (vertical feedback costs power twice: climbing needs thrust beyond hover). Near the
    reference (d <= min(near, l)) it is Lee's law with (k_x, k_v). Attitude: k_R ramped as in
    `JoiningGeometric`, k_W as given, but the yaw axis has its own gains (kr_yaw, kw_yaw) and no
    angular-acceleration feed-forward: with this vehicle's rotor drag ratio a yaw torque is made
    by large opposite changes of the rotor pairs, so tracking the heading tightly costs more
    power (`uav.power`) than anything else once the vehicle is on its trajectory, while the
    position does not depend on the heading. Every gain is a function of the observed state.
    """

    name = "geometric-joining-shaped"

    def __init__(self, params: QuadrotorParams | None = None, dt: float = DEFAULT_DT, *, kx_far: float, kv_far: float,
                 sqrt_acc: float, max_vertical_fb: float, kr_yaw: float, kw_yaw: float, **gains):
        super().__init__(params, dt, **gains)
        self.kx_far, self.kv_far, self.sqrt_acc = float(kx_far), float(kv_far), float(sqrt_acc)
        self.max_vertical_fb, self.kr_yaw, self.kw_yaw = float(max_vertical_fb), float(kr_yaw), float(kw_yaw)
        for name in ("kx_far", "kv_far", "sqrt_acc", "max_vertical_fb", "kr_yaw", "kw_yaw"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise InputError(f"{name} must be a positive finite number, got {getattr(self, name)}")

    def _position_feedback(self, ex: np.ndarray, ev: np.ndarray):
        m = self.params.mass
        d = np.linalg.norm(ex, axis=1)
        s = self._ramp(d)
        kvv = (self.kv + (self.kv_far - self.kv) * s) / m  # 1/s
        kp = (self.kx / self.kv) + (self.kx_far / self.kv_far - self.kx / self.kv) * s  # 1/s
        lin = d <= self.sqrt_acc / kp**2
        safe_d = np.maximum(d, 1e-12)
        phi = np.where(lin, kp * d, np.sqrt(2 * self.sqrt_acc * np.maximum(d - 0.5 * self.sqrt_acc / kp**2, 1e-12)))
        dphi = np.where(lin, kp, self.sqrt_acc / np.maximum(phi, 1e-12))  # d phi / d d
        ratio = np.where(lin, kp, phi / safe_d)  # phi / d
        e_hat = ex / safe_d[:, None]
        fb = kvv[:, None] * (ev + ratio[:, None] * ex)
        h = np.linalg.norm(fb[:, :2], axis=1)
        lim = np.minimum(1.0, np.minimum(self.max_feedback_acc / np.maximum(h, 1e-12),
                                         self.max_vertical_fb / np.maximum(np.abs(fb[:, 2]), 1e-12)))[:, None]

        def jac(v):  # d(phi(d) e / d)/de applied to v; the ramp's own derivative is left out
            along = np.einsum("bi,bi->b", e_hat, v)[:, None] * e_hat
            return dphi[:, None] * along + ratio[:, None] * (v - along)

        k = m * lim * kvv[:, None]  # the base law divides the rates by m
        return lim * fb, lambda ev_, ea: (k * (ea + jac(ev_)), k * jac(ea))

    def _control(self, t, state, ref):
        thrust, er, ew, w, jw, ff, _ = self._terms(state, ref)
        kr = np.concatenate([np.broadcast_to(self._attitude_gain(state, ref), (len(er), 2)),
                             np.full((len(er), 1), self.kr_yaw)], axis=1)
        kw = np.array([self.kw, self.kw, self.kw_yaw])
        ff = ff * np.array([1.0, 1.0, 0.0])
        return thrust, -kr * er - kw * ew + np.cross(w, jw) - self._j * ff


def joining_teacher(params: QuadrotorParams, gains) -> GeometricController:
    """The geometric controller of a gain vector KX KV KR KW FB [KR_FAR NEAR FAR [KX_FAR KV_FAR
    SQRT_ACC FB_V KR_YAW KW_YAW]]: k_x/m, k_v/m [1/s^2, 1/s], k_R [N m/rad], k_W [N m s/rad],
    feedback limit [g], optionally the joining schedule (k_R far from the reference, ramp from
    NEAR to FAR metres) and then the shaped law's far position gains (per unit mass), square-root
    acceleration [m/s^2], vertical feedback limit [g] and yaw gains; empty: Lee's gains."""
    g = [float(v) for v in gains]
    if not g:
        return GeometricController(params)
    if len(g) not in (5, 8, 14):
        raise InputError(f"teacher gains are 5 (KX KV KR KW FB), 8 (+ KR_FAR NEAR FAR) or 14 (+ KX_FAR KV_FAR "
                         f"SQRT_ACC FB_V KR_YAW KW_YAW) numbers, got {len(g)}")
    m = params.mass
    base = dict(kx=g[0] * m, kv=g[1] * m, kr=g[2], kw=g[3], max_feedback_acc=g[4] * GRAVITY)
    if len(g) == 5:
        return GeometricController(params, **base)
    if len(g) == 8:
        return JoiningGeometric(params, kr_far=g[5], near=g[6], far=g[7], **base)
    return ShapedJoining(params, kr_far=g[5], near=g[6], far=g[7], kx_far=g[8] * m, kv_far=g[9] * m, sqrt_acc=g[10],
                         max_vertical_fb=g[11] * GRAVITY, kr_yaw=g[12], kw_yaw=g[13], **base)
