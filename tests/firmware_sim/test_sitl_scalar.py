"""The scalar single-vehicle paths the simulated vehicle runs on (uav.quad_scalar) against
the batched reference (uav.dynamics.Quadrotor.step, default behaviour): same results to 1e-9."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_sim import compiled as jit
from uav.dynamics import INTEGRATORS, Quadrotor, QuadrotorParams, QuadState
from uav.errors import InputError
from uav.quad_scalar import ScalarQuadrotor, ScalarState

# the integrator as Python (the reference) and compiled by numba (where numba is installed)
PATHS = [False, pytest.param(True, marks=pytest.mark.skipif(not jit.available(), reason="no numba"))]


def _tumbling_state(rng) -> QuadState:
    q = rng.standard_normal(4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    pos, vel = rng.standard_normal((1, 3)), rng.standard_normal((1, 3))
    return QuadState(pos, vel, rot[None], 3 * rng.standard_normal((1, 3)))


@pytest.mark.parametrize("compiled", PATHS)
@pytest.mark.parametrize("integrator", INTEGRATORS)
@pytest.mark.parametrize("dt", [1 / 250, 1 / 50])  # 1/50 with fast rates exercises the trig branch
def test_scalar_step_matches_batched(integrator, dt, compiled):
    rng = np.random.default_rng(7)
    params = QuadrotorParams()
    kernel = jit.compiled_integrate() if compiled else None
    batched, scalar = Quadrotor(params, integrator), ScalarQuadrotor(params, integrator, kernel=kernel)
    assert scalar.compiled == compiled
    state = _tumbling_state(rng)
    s = ScalarState.from_quad_state(state)
    worst = 0.0
    for k in range(400):
        thrust = float(rng.uniform(-10, 100))  # beyond both limits at times: saturation
        torque = rng.uniform(-8, 8, 3)
        force = rng.standard_normal(3) * 5 if k % 3 else None
        tau_ext = rng.standard_normal(3) * 0.1 if k % 5 == 0 else None
        state = batched.step(state, thrust, torque, dt, force=force, torque_ext=tau_ext)
        scalar.step(s, thrust, torque, dt, force=force, torque_ext=tau_ext)
        assert scalar.last_saturated == bool(batched.last_saturated[0])
        worst = max(worst, float(np.abs(np.array(s.to_vector()) - state.to_vector()[0]).max()))
    assert worst < 1e-9
    assert np.isfinite(state.to_vector()).all()


def test_scalar_state_round_trip_and_checks():
    state = _tumbling_state(np.random.default_rng(1))
    s = ScalarState.from_quad_state(state)
    np.testing.assert_array_equal(s.to_quad_state().to_vector(), state.to_vector())
    quad = ScalarQuadrotor()
    with pytest.raises(InputError):
        quad.step(s, float("nan"), (0, 0, 0), 0.004)
    with pytest.raises(InputError):
        quad.step(s, 40.0, (0, 0, 0), 0.0)
    with pytest.raises(InputError):
        ScalarQuadrotor(integrator="euler")


def _flight(batched: bool, integrator: str, compiled: bool | None = None) -> np.ndarray:
    """A whole flight of the simulated vehicle (autopilot, sensors, drag, gusts, ground contact):
    takeoff, hold, an offboard move, landing; the true state after every step."""
    from test_sitl_common import offline_server

    from firmware_sim.sitl import FlightMode, WindConfig
    from firmware_sim.sitl.control import Controller, OffboardSetpoint
    from firmware_sim.sitl.vehicle import Vehicle

    server = offline_server(seed=5, integrator=integrator, wind=WindConfig(mean_wind=(2.0, -1.0, 0.0), gusts="small",
                                                                         gust_period_s=2.0))
    try:
        cfg = server.config
        server.vehicle = Vehicle(cfg.quad, server.params, cfg.rate_hz, integrator, cfg.seed, cfg.wind, cfg.noise,
                                 server.home.altitude_m, batched=batched)
        ap = server.autopilot
        if compiled is not None:  # the integrator and the autopilot's cascade compiled or as Python
            server.vehicle.dynamics = ScalarQuadrotor(cfg.quad, integrator,
                                                      kernel=jit.compiled_integrate() if compiled else None)
            ap.control = Controller(cfg.quad, ap.control.params, compiled=compiled)
            assert ap.control.compiled == compiled
        ap.observe(server.vehicle.sensors.estimate)
        trace = []
        for k in range(2500):
            if k == 10:
                ap.arm()
            elif k == 20:
                ap.takeoff()
            elif k >= 900 and k % 5 == 0:
                ap.offboard_setpoint(OffboardSetpoint("position", server.vehicle.t, position=(3.0, 1.0, -3.0)))
                if k == 900:
                    ap.set_mode(FlightMode.OFFBOARD)
            if k == 1800:
                ap.land()
            server.step()
            trace.append(server.vehicle.physics.to_vector())
        return np.array(trace)
    finally:
        server.close()


@pytest.mark.parametrize("compiled", PATHS)
@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_vehicle_scalar_physics_flies_as_the_batched_physics(integrator, compiled):
    scalar, batched = _flight(False, integrator, compiled), _flight(True, integrator, False)
    assert scalar[1500, 2] < -2.0 and np.hypot(*(scalar[1790, :2] - (3.0, 1.0))) < 1.0  # it flew the plan (10 N gusts)
    assert np.abs(scalar - batched).max() < 1e-9



def test_compiled_integrator_off_falls_back_to_python(monkeypatch):
    from firmware_sim.sitl.vehicle import Vehicle

    monkeypatch.setenv("EDGEFLIGHT_JIT", "0")
    monkeypatch.setattr(jit, "_KERNELS", {})
    assert jit.compiled_integrate() is None and "EDGEFLIGHT_JIT" in jit.unavailable_reason()
    assert Vehicle().dynamics.compiled is False
    with pytest.raises(InputError, match="not available"):
        Vehicle(compiled=True)


@pytest.mark.skipif(not jit.available(), reason="no numba")
def test_compiled_kernel_is_built_in_memory_when_no_cache_folder_is_writable(monkeypatch):
    import numba

    from uav.quad_scalar import integrate

    real = numba.njit

    def njit(*args, cache=False, **kw):  # what numba raises when no cache locator can write
        if cache:
            raise RuntimeError("cannot cache function 'integrate': no locator available for file 'quad_scalar.py'")
        return real(*args, cache=cache, **kw)

    monkeypatch.setattr(numba, "njit", njit)
    monkeypatch.setattr(jit, "_KERNELS", {})
    kernel = jit.compiled_integrate()
    assert kernel is not None and jit.unavailable_reason() == ""
    rng = np.random.default_rng(2)
    eye = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    for rk4 in (True, False):
        z = [tuple(rng.normal(size=3)) for _ in range(4)]
        args = (rk4, z[0], z[1], eye, z[2], 9.0, z[3], (0.0, 0.0, 9.81), 0.004, (0.1, -0.2, 0.05))
        np.testing.assert_allclose(kernel(*args), integrate(*args), rtol=0, atol=1e-12)


def test_sensor_noise_drawn_ahead_is_the_generator_s_stream():
    """Sensors draws its normal variates in blocks; every sample equals the one drawn per step
    (standard_normal(16) per step, 6 more at each GPS fix), across several block refills."""
    from firmware_sim.sitl.sensors import Sensors

    class PerStep(Sensors):
        def _draw(self, n):
            return self._rng.standard_normal(n).tolist()

    ahead, per_step = Sensors(0.004, seed=7), PerStep(0.004, seed=7)
    rot = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    for k in range(700):  # 700 x 16 + 70 x 6 variates: three refills of 4096
        args = ((0.01 * k, 0.0, -1.0), (0.1, 0.0, 0.0), rot, (0.0, 0.01, 0.0), (0.0, 0.0, 0.0))
        ahead.update(*args)
        per_step.update(*args)
        assert ahead.imu == per_step.imu and ahead.estimate == per_step.estimate and ahead.gps == per_step.gps
