"""The simulated airframe: rigid-body physics (`uav.quad_scalar`, the scalar twin of
`uav.dynamics`), ground contact, wind,
gusts and turbulence from `uav.disturbances`, sensors, battery.

Owns `Vehicle` (one quadrotor stepped at a fixed rate, >= 250 Hz) and `WindConfig`.
A step applies the commanded collective thrust [N] and body torque [N m] (saturated to the
airframe's limits as `Quadrotor.step` does), the world-frame drag + gust force, integrates,
then resolves ground contact: the ground is the plane z = 0 (home), a vehicle resting on
it (thrust below its weight) has zero velocity and rate and is levelled to its heading;
an impact faster than `crash_speed` (or more than 60 deg tilted) is reported as a crash.
The IMU sees the acceleration over the step, so contact and impacts show up in it.
Must not: contain autopilot logic, MAVLink or I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from firmware_sim.compiled import compiled_integrate, unavailable_reason
from firmware_sim.sitl.params import ParamStore
from firmware_sim.sitl.sensors import SensorNoise, Sensors
from uav.constants import GRAVITY
from uav.disturbances import GUST_MAGNITUDES, TURBULENCE_W20, DrydenTurbulence, GustSchedule, LinearDrag
from uav.dynamics import INTEGRATORS, Quadrotor, QuadrotorParams, QuadState
from uav.errors import InputError
from uav.power import rotor_power
from uav.quad_scalar import ScalarQuadrotor, ScalarState
from uav.so3 import yaw_from_rotation_rows

__all__ = ["Vehicle", "WindConfig", "Battery", "MIN_RATE_HZ"]

MIN_RATE_HZ = 250.0
_AVIONICS_W = 10.0  # W drawn besides the rotors


@dataclass(frozen=True)
class WindConfig:
    """Wind options. mean_wind (3,) [m/s] world frame (NED, z down; the direction the air
    moves to); turbulence: None or a Dryden intensity ("light", "moderate", "severe" or a
    W20 speed in m/s); gusts: None or a gust force ("small" 10 N, "large" 40 N, or N),
    one gust of `gust_duration_s` in a random direction every `gust_period_s`; drag: linear
    rotor/body drag on (also without wind: it damps the motion like real air)."""

    mean_wind: tuple = (0.0, 0.0, 0.0)
    turbulence: str | float | None = None
    gusts: str | float | None = None
    gust_period_s: float = 8.0
    gust_duration_s: float = 0.5
    drag: bool = True

    def __post_init__(self):
        w = np.asarray(self.mean_wind, dtype=float)
        if w.shape != (3,) or not np.isfinite(w).all() or np.abs(w).max() > 30.0:
            raise InputError(f"mean wind must be three finite components within 30 m/s, got {self.mean_wind!r}")
        if isinstance(self.turbulence, str) and self.turbulence not in TURBULENCE_W20:
            raise InputError(f"unknown turbulence {self.turbulence!r}; choose {sorted(TURBULENCE_W20)} or m/s")
        if isinstance(self.gusts, str) and self.gusts not in GUST_MAGNITUDES:
            raise InputError(f"unknown gust size {self.gusts!r}; choose {sorted(GUST_MAGNITUDES)} or newtons")
        for name in ("turbulence", "gusts"):
            v = getattr(self, name)
            if v is not None and not isinstance(v, str) and not (math.isfinite(float(v)) and float(v) >= 0):
                raise InputError(f"{name} must be a name or a finite number >= 0, got {v!r}")
        if not (self.gust_period_s > 0 and 0 < self.gust_duration_s <= self.gust_period_s):
            raise InputError("need 0 < gust_duration_s <= gust_period_s")


class Battery:
    """Battery model: charge drawn from the rotor power (uav.power) plus avionics, or a
    linear drain (SIM_BAT_DRAIN), floored at SIM_BAT_MIN_PCT as in PX4 SITL."""

    def __init__(self, params: ParamStore):
        self.params = params
        self.consumed_mah = 0.0
        self.energy_j = 0.0  # energy drawn [J]
        self.current_a = 0.0
        self.remaining = 1.0
        self.voltage = self._voltage()

    def _voltage(self) -> float:
        p = self.params
        cells = p["BAT1_N_CELLS"]
        ocv = cells * (p["BAT1_V_EMPTY"] + (p["BAT1_V_CHARGED"] - p["BAT1_V_EMPTY"]) * self.remaining)
        return max(0.0, ocv - 0.01 * cells * self.current_a)

    def update(self, power_w: float, dt: float, armed: bool) -> None:
        p = self.params
        capacity = max(p["BAT1_CAPACITY"], 1.0)
        floor = p["SIM_BAT_MIN_PCT"] / 100.0
        self.current_a = power_w / max(self.voltage, 1.0)
        self.energy_j += power_w * dt
        if p["SIM_BAT_DRAIN"] > 0:
            if armed:
                self.consumed_mah += capacity * dt / p["SIM_BAT_DRAIN"]
        else:
            self.consumed_mah += self.current_a * dt * 1000.0 / 3600.0
        self.remaining = max(floor, 1.0 - self.consumed_mah / capacity)
        self.voltage = self._voltage()


class Vehicle:
    """One simulated quadrotor. `step(thrust, torque)` advances it by dt = 1 / rate_hz.

    quad: airframe parameters; rate_hz >= 250; integrator "rkmk4" (order 4) or
    "lie_euler" (order 1, about twice as fast, fine with the controller in the loop);
    seed: everything random (sensor noise, turbulence, gusts) derives from it.
    batched: step the physics with the batched `uav.dynamics.Quadrotor` (B = 1) instead of
    its scalar twin `uav.quad_scalar.ScalarQuadrotor` (the default: same results to
    rounding, ~10x less CPU per step); kept so the two can be compared.
    compiled: run the scalar integrator compiled by numba (`firmware_sim.compiled`, the same
    results); None (default) where numba is installed, else as Python; False: as Python.
    """

    def __init__(self, quad: QuadrotorParams | None = None, params: ParamStore | None = None, rate_hz: float = 250.0,
                 integrator: str = "rkmk4", seed: int = 0, wind: WindConfig | None = None,
                 noise: SensorNoise | None = None, home_altitude: float = 488.0, crash_speed: float = 3.0,
                 batched: bool = False, start_position=(0.0, 0.0, 0.0), compiled: bool | None = None):
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz >= MIN_RATE_HZ):
            raise InputError(f"physics rate must be >= {MIN_RATE_HZ:g} Hz, got {rate_hz!r}")
        if rate_hz > 5000:
            raise InputError(f"physics rate must be <= 5000 Hz, got {rate_hz!r}")
        if integrator not in INTEGRATORS:
            raise InputError(f"unknown integrator {integrator!r}; choose one of {INTEGRATORS}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise InputError(f"seed must be an integer >= 0, got {seed!r}")
        self.quad = quad or QuadrotorParams()
        self.params = params or ParamStore()
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / self.rate_hz
        self.seed = int(seed)
        self.wind_config = wind or WindConfig()
        self.crash_speed = float(crash_speed)
        self.batched = bool(batched)
        kernel = None if compiled is False else compiled_integrate()
        if compiled and kernel is None:
            raise InputError(f"compiled physics not available: {unavailable_reason()}")
        self.dynamics = ScalarQuadrotor(self.quad, integrator, kernel=kernel)
        self._batched_dynamics = Quadrotor(self.quad, integrator) if self.batched else None
        self.physics = ScalarState(position=start_position)
        self.physics.position[2] = 0.0  # on the ground
        self.steps = 0
        self.contact = True
        self.crash_speed_seen: float | None = None
        self.sensors = Sensors(self.dt, seed=self.seed * 4 + 1, noise=noise, home_altitude=home_altitude)
        self.battery = Battery(self.params)
        self._weight = self.quad.mass * GRAVITY
        self._drag = tuple(float(d) for d in LinearDrag().coefficients) if self.wind_config.drag else None
        self._wind = np.asarray(self.wind_config.mean_wind, dtype=float)
        self._turbulence = None
        if self.wind_config.turbulence is not None:
            mean = self._wind
            speed = float(np.hypot(mean[0], mean[1]))
            self._turbulence = DrydenTurbulence(1, self.dt, self.seed * 4 + 2, self.wind_config.turbulence,
                                                altitude=10.0, airspeed=max(speed, 5.0),
                                                heading=math.atan2(mean[1], mean[0]) if speed > 0 else 0.0,
                                                mean_wind=mean)
        self._gust_rng = np.random.default_rng(self.seed * 4 + 3)
        self._gusts: GustSchedule | None = None
        self._gust_period = max(1, round(self.wind_config.gust_period_s * self.rate_hz))
        self._gust_steps = max(1, min(self._gust_period, round(self.wind_config.gust_duration_s * self.rate_hz)))
        self._power_every = max(1, round(0.1 * self.rate_hz))
        self.wind_now = tuple(self._wind.tolist())
        self.last_thrust = 0.0
        self.last_torque = (0.0, 0.0, 0.0)
        self.armed = False  # the battery's linear drain runs only while armed
        self._v_before = (0.0, 0.0, 0.0)
        self._sense((0.0, 0.0, 0.0))

    # ------------------------------------------------------------------ accessors (floats)
    @property
    def t(self) -> float:
        """Sim time since start [s] (an exact multiple of dt)."""
        return self.steps * self.dt

    @property
    def position(self) -> tuple:
        return tuple(self.physics.position)

    @property
    def velocity(self) -> tuple:
        return tuple(self.physics.velocity)

    @property
    def rotation(self) -> tuple:
        r = self.physics.rotation
        return (tuple(r[0:3]), tuple(r[3:6]), tuple(r[6:9]))

    @property
    def body_rate(self) -> tuple:
        return tuple(self.physics.body_rate)

    @property
    def state(self) -> QuadState:
        """The true state as a new batch-1 `uav.dynamics.QuadState` (a copy)."""
        return self.physics.to_quad_state()

    # ------------------------------------------------------------------ stepping
    def _external_force(self):
        """World-frame drag + gust force (3-tuple) [N], or None."""
        force = None
        if self._turbulence is not None:
            self.wind_now = tuple(self._turbulence.step()[0].tolist())
        if self._drag is not None:
            # uav.disturbances.LinearDrag on floats: F = -R D R^T (v - w_air)
            s = self.physics
            r, v, w = s.rotation, s.velocity, self.wind_now
            e0, e1, e2 = v[0] - w[0], v[1] - w[1], v[2] - w[2]
            d = self._drag
            b0 = d[0] * (r[0] * e0 + r[3] * e1 + r[6] * e2)
            b1 = d[1] * (r[1] * e0 + r[4] * e1 + r[7] * e2)
            b2 = d[2] * (r[2] * e0 + r[5] * e1 + r[8] * e2)
            force = (-(r[0] * b0 + r[1] * b1 + r[2] * b2), -(r[3] * b0 + r[4] * b1 + r[5] * b2),
                     -(r[6] * b0 + r[7] * b1 + r[8] * b2))
        if self.wind_config.gusts is not None:
            k = self.steps % self._gust_period
            if k == 0:
                self._gusts = GustSchedule.sample(1, self._gust_period, self.wind_config.gusts, self._gust_rng,
                                                  duration=self._gust_steps)
            gust = self._gusts.force_at(k)[0].tolist()
            force = tuple(gust) if force is None else (force[0] + gust[0], force[1] + gust[1], force[2] + gust[2])
        return force

    def step(self, thrust: float, torque) -> None:
        """Advance by dt with collective thrust [N] and body torque (3,) [N m] held constant."""
        force = self.begin_step()
        s = self.physics
        dyn = self.dynamics
        if self._batched_dynamics is None:
            dyn.step(s, thrust, torque, self.dt, force=force)
        else:
            qs = s.to_quad_state()
            self._batched_dynamics.step(qs, thrust, torque, self.dt, force=force, out=qs)
            self.set_integrated(qs, 0, thrust, torque, bool(self._batched_dynamics.last_saturated[0]))
        self.finish_step()

    def begin_step(self):
        """First part of a step: remember the velocity (for the IMU), return the external
        force (3,) [N] or None. The rigid body is then integrated (by `step`, or by a fleet
        for many vehicles at once: `set_integrated`), then `finish_step`."""
        self._v_before = tuple(self.physics.velocity)
        return self._external_force()

    def set_integrated(self, state, index: int, thrust: float, torque, saturated: bool) -> None:
        """Take vehicle `index` of a batched `QuadState` integrated by `uav.dynamics` as this
        vehicle's new state, with the command it was given (saturated as Quadrotor.step does)."""
        dyn, q = self.dynamics, self.quad
        dyn.last_saturated = saturated
        dyn.last_thrust = min(max(float(thrust), q.thrust_min), q.thrust_max)
        dyn.last_torque = tuple(min(max(float(torque[i]), -q.torque_max[i]), q.torque_max[i]) for i in range(3))
        self.physics = ScalarState.from_quad_state(state, index)

    def finish_step(self) -> None:
        """Last part of a step: ground contact, clock, sensors, battery."""
        dyn = self.dynamics
        self.last_thrust = sat_f = dyn.last_thrust
        self.last_torque = dyn.last_torque
        self._ground(sat_f)
        self.steps += 1
        rate = self.rate_hz
        vel, (v0, v1, v2) = self.physics.velocity, self._v_before
        self._sense(((vel[0] - v0) * rate, (vel[1] - v1) * rate, (vel[2] - v2) * rate))
        if self.steps % self._power_every == 0:  # battery from the rotor power model, every 0.1 s
            power = float(rotor_power(np.array([sat_f]), np.array([self.last_torque]), self.quad)[0])
            self.battery.update(power + _AVIONICS_W, self._power_every * self.dt, self.armed)

    def _ground(self, thrust: float) -> None:
        s = self.physics
        p, v, r = s.position, s.velocity, s.rotation
        if p[2] < 0.0:
            self.contact = False
            return
        vz = v[2]
        if not self.contact:
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, r[8]))))
            speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
            if vz > self.crash_speed or (tilt > 60.0 and speed > 0.5):
                self.crash_speed_seen = speed
        self.contact = True
        p[2] = 0.0
        if vz > 0.0:
            v[2] = 0.0
        if thrust < self._weight:
            # Resting on the landing gear: static friction holds it, the gear levels it.
            v[0] = v[1] = v[2] = 0.0
            w = s.body_rate
            w[0] = w[1] = w[2] = 0.0
            yaw = yaw_from_rotation_rows((r[0:3], r[3:6]))
            c, sn = math.cos(yaw), math.sin(yaw)
            r[:] = (c, -sn, 0.0, sn, c, 0.0, 0.0, 0.0, 1.0)

    def _sense(self, accel) -> None:
        s = self.physics
        r = s.rotation
        self.sensors.update(s.position, s.velocity, (r[0:3], r[3:6], r[6:9]), s.body_rate, accel)
