"""Model error between the controller's vehicle and the flown one, and the flight conditions.

Owns:
- `Conditions`: the evaluation conditions of a batch of flights (model mismatch fraction F,
  estimator noise on/off, gust) as plain data, shared by `uav.rollout` (evaluation),
  `train/tracker_env.py` (domain randomization) and the benchmarks.
- `Plant`: the flown vehicle of B flights. Each flight gets a seeded mass factor and an
  inertia factor, each uniform in [1 - F, 1 + F], a first-order motor lag with a time
  constant uniform in [LAG_RANGE] (20-50 ms) and a control delay of DELAY_STEPS (1)
  control period: the command computed from the state at step n acts from step n + 1.
  With F = 0 (`Conditions()`), the plant is the nominal `uav.dynamics.Quadrotor` with no lag
  and no delay, bit for bit.

How the factors act (exact, not an approximation): a mass m' = k_m m makes
v' = g e3 - f R e3 / m' + F_ext / m', i.e. the nominal model driven by f / k_m and
F_ext / k_m; an inertia J' = k_J J (all axes) leaves the gyroscopic term Omega x J Omega / J
unchanged and makes Omega' = J^-1 tau / k_J, i.e. the nominal model driven by tau / k_J.
The rotors' limits stay those of the nominal vehicle: the command is saturated to them
before it is scaled. The motor lag acts on the collective thrust and the three torques
(the mixer is linear, so a common first-order lag of the four rotors is exactly a lag of the
wrench); over a control period of dt the applied wrench is the exact period mean of the lag
state (a zero-order-hold command through e^{-t/tau}).
Input checks raise `uav.errors.InputError`. Must not: import anything beyond numpy and `uav`;
change `uav.dynamics` (its default behaviour is what the scalar physics elsewhere matches).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, replace

import numpy as np

from uav.dynamics import Quadrotor, QuadrotorParams, QuadState
from uav.errors import InputError

__all__ = ["Conditions", "Plant", "LAG_RANGE", "DELAY_STEPS", "GUSTS"]

LAG_RANGE = (0.020, 0.050)  # s, motor time constant drawn per flight under mismatch
DELAY_STEPS = 1  # control periods between the state a command is computed from and its action
GUSTS = ("small", "large")


@dataclass(frozen=True)
class Conditions:
    """Conditions of a batch of flights: the same for every controller flown with one seed."""

    mismatch: float = 0.0
    """F: mass and inertia factors uniform in [1 - F, 1 + F]; F > 0 also adds the motor lag and
    the one-step control delay."""
    noise: bool = False
    """The controller sees the state estimate with the errors of `uav.sensor_noise`."""
    gust: str | None = None
    """None, 'small' (10 N) or 'large' (40 N): one 5-step horizontal gust after 3 s."""

    def __post_init__(self):
        if not (isinstance(self.mismatch, (int, float)) and math.isfinite(self.mismatch)
                and 0.0 <= self.mismatch < 0.9):
            raise InputError(f"mismatch must be a fraction in [0, 0.9), got {self.mismatch!r}")
        if self.gust is not None and self.gust not in GUSTS:
            raise InputError(f"gust must be one of {GUSTS} or none, got {self.gust!r}")

    @property
    def nominal(self) -> bool:
        """True when nothing differs from the nominal protocol."""
        return self.mismatch == 0.0 and not self.noise and self.gust is None

    def label(self) -> str:
        """Short text for tables: 'nominal' or e.g. 'mismatch 0.2, noise, large gust'."""
        parts = ([f"mismatch {self.mismatch:g}"] if self.mismatch else []) + (["noise"] if self.noise else []) + (
            [f"{self.gust} gust"] if self.gust else [])
        return ", ".join(parts) or "nominal"

    def as_dict(self) -> dict:
        return {"mismatch": self.mismatch, "noise": self.noise, "gust": self.gust,
                "motor_lag_s": list(LAG_RANGE) if self.mismatch else None,
                "delay_steps": DELAY_STEPS if self.mismatch else 0}


class Plant:
    """The flown vehicle of B flights under `mismatch` F (see the module docstring).

    `step(state, thrust, torque, dt, force)` takes the controller's command (any values:
    it is saturated to the nominal limits here) and returns (next state, applied thrust (B,),
    applied torque (B, 3)): what the rotors produced over the period. `restart(rows, rng)`
    draws new factors for the vehicles in the boolean mask `rows` and resets their lag and
    delay memories to hover (a new flight starts from hover-like rotor speeds); those of them
    also in the mask `nominal` fly the nominal vehicle instead (factors 1, no lag, no delay:
    training mixes such episodes in, evaluation never does).
    """

    def __init__(self, batch: int, params: QuadrotorParams | None = None, mismatch: float = 0.0,
                 rng: np.random.Generator | int | None = 0, integrator: str = "rkmk4"):
        self.params = params or QuadrotorParams()
        self.batch = int(batch)
        Conditions(mismatch=mismatch)  # range check
        self.mismatch = float(mismatch)
        self.active = self.mismatch > 0  # lag, delay and factors in the loop (F may later shrink to 0)
        self.nominal = Quadrotor(self.params, integrator=integrator)
        # the scaled command may exceed the nominal limits (k < 1): saturation happens before scaling
        loose = replace(self.params, thrust_max=1e9, torque_max=(1e9, 1e9, 1e9))
        self._free = Quadrotor(loose, integrator=integrator)
        self.mass_factor = np.ones(self.batch)
        self.inertia_factor = np.ones(self.batch)
        self.motor_tau = np.zeros(self.batch)
        self._lag = np.zeros((self.batch, 4))
        self._pending = np.zeros((self.batch, 4))
        self.direct = np.zeros(self.batch, dtype=bool)  # vehicles flying the nominal model (restart's mask)
        if self.active:
            self.restart(np.ones(self.batch, dtype=bool), rng)

    def restart(self, rows: np.ndarray, rng: np.random.Generator | int | None,
                nominal: np.ndarray | None = None) -> None:
        """New flights for the vehicles in the mask `rows`: factors drawn, memories at hover;
        rows also in the mask `nominal` (B,) fly the nominal vehicle (the draws are made anyway,
        so the random stream does not depend on the mask)."""
        idx = np.flatnonzero(rows)
        if idx.size == 0 or not self.active:
            return
        gen = np.random.default_rng(rng) if not isinstance(rng, np.random.Generator) else rng
        f = self.mismatch
        draws = gen.uniform(0.0, 1.0, (idx.size, 3))
        self.mass_factor[idx] = 1.0 - f + 2.0 * f * draws[:, 0]
        self.inertia_factor[idx] = 1.0 - f + 2.0 * f * draws[:, 1]
        self.motor_tau[idx] = LAG_RANGE[0] + (LAG_RANGE[1] - LAG_RANGE[0]) * draws[:, 2]
        hover = np.zeros(4)
        hover[0] = self.params.hover_thrust
        self._lag[idx] = hover
        self._pending[idx] = hover
        self.direct[idx] = False if nominal is None else np.asarray(nominal, dtype=bool)[idx]
        plain = idx[self.direct[idx]]
        self.mass_factor[plain] = 1.0
        self.inertia_factor[plain] = 1.0

    def rows(self, first: int, count: int) -> Plant:
        """Vehicles first .. first + count - 1 of this batch as a Plant of their own (factors,
        memories and nominal mask copied): a shard of a batched evaluation flies exactly the
        vehicles that the whole batch would fly in those rows."""
        if not (0 <= first and count >= 1 and first + count <= self.batch):
            raise InputError(f"rows {first}..{first + count - 1} are outside the batch of {self.batch}")
        sub = copy.copy(self)
        sub.batch = int(count)
        for name in ("mass_factor", "inertia_factor", "motor_tau", "_lag", "_pending", "direct"):
            setattr(sub, name, getattr(self, name)[first:first + count].copy())
        return sub

    def step(self, state: QuadState, thrust, torque, dt: float, force=None) -> tuple[QuadState, np.ndarray, np.ndarray]:
        thrust, torque, _ = self.nominal.saturate(thrust, torque)
        if not self.active:
            return self.nominal.step(state, thrust, torque, dt, force=force), thrust, torque
        cmd = np.concatenate([np.broadcast_to(thrust, (self.batch,))[:, None],
                              np.broadcast_to(torque, (self.batch, 3))], axis=1)
        now = cmd
        cmd, self._pending = self._pending, cmd  # DELAY_STEPS = 1: last period's command acts now
        a = np.exp(-dt / self.motor_tau)[:, None]
        frac = (self.motor_tau / dt)[:, None] * (1.0 - a)  # mean of e^{-t/tau} over the period
        applied = cmd + (self._lag - cmd) * frac
        self._lag = cmd + (self._lag - cmd) * a
        if self.direct.any():  # nominal vehicles: this period's command, no lag
            applied = np.where(self.direct[:, None], now, applied)
            self._lag = np.where(self.direct[:, None], now, self._lag)
        km, kj = self.mass_factor, self.inertia_factor
        f_ext = None if force is None else np.asarray(force, dtype=float) / km[:, None]
        nxt = self._free.step(state, applied[:, 0] / km, applied[:, 1:] / kj[:, None], dt, force=f_ext)
        return nxt, applied[:, 0].copy(), applied[:, 1:].copy()
