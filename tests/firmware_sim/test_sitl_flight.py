"""Flight behaviour of the simulated vehicle, stepped by hand (no threads, no network):
takeoff/hold/land, limits, ground contact and crashes, failsafes, setpoint rejection,
sensors, wind, and seeded determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M
from test_sitl_common import offline_server, step_until

from firmware_sim.sitl import FlightMode, SensorNoise, WindConfig
from firmware_sim.sitl.autopilot import OffboardSetpoint
from uav.constants import GRAVITY

NAN = float("nan")


def _climb(server, altitude=None):
    ap = server.autopilot
    assert ap.arm() == (M.MAV_RESULT_ACCEPTED, None)
    alt = server.home.altitude_m + altitude if altitude else NAN
    assert ap.takeoff(alt)[0] == M.MAV_RESULT_ACCEPTED
    assert step_until(server, lambda: ap.mode is FlightMode.HOLD, 15.0)


def _setpoint_msg(**kw):
    fields = dict(time_boot_ms=0, target_system=1, target_component=1, coordinate_frame=M.MAV_FRAME_LOCAL_NED,
                  type_mask=0b0000_1111_1111_1000, x=0.0, y=0.0, z=-3.0, vx=0.0, vy=0.0, vz=0.0, afx=0.0, afy=0.0,
                  afz=0.0, yaw=0.0, yaw_rate=0.0)
    fields.update(kw)
    return M.MAVLink_set_position_target_local_ned_message(**fields)


def test_takeoff_hold_land_and_auto_disarm():
    server = offline_server()
    try:
        ap, v = server.autopilot, server.vehicle
        _climb(server)
        step_until(server, lambda: False, 3.0)
        assert v.position[2] == pytest.approx(-server.params["MIS_TAKEOFF_ALT"], abs=0.3)
        assert math.hypot(v.position[0], v.position[1]) < 0.5
        assert ap.landed_state == M.MAV_LANDED_STATE_IN_AIR
        assert ap.land()[0] == M.MAV_RESULT_ACCEPTED
        assert step_until(server, lambda: ap.landed, 15.0)
        assert v.position[2] == 0.0 and ap.armed
        assert step_until(server, lambda: not ap.armed, server.params["COM_DISARM_LAND"] + 1.0)
        assert not ap.crashed
    finally:
        server.close()


def test_ground_holds_a_disarmed_vehicle_and_takeoff_needs_arming():
    server = offline_server()
    try:
        step_until(server, lambda: False, 1.0)
        assert server.vehicle.position == (0.0, 0.0, 0.0)
        assert server.vehicle.contact and server.autopilot.landed
        assert server.autopilot.takeoff()[0] == M.MAV_RESULT_DENIED
    finally:
        server.close()


def test_thrust_and_torque_are_saturated_to_the_airframe_limits():
    server = offline_server()
    try:
        ap, v = server.autopilot, server.vehicle
        ap.offboard_setpoint(OffboardSetpoint("actuator", server.t, controls=(1.0, -1.0, 1.0, 1.0)))
        assert ap.set_mode(FlightMode.OFFBOARD)[0] == M.MAV_RESULT_ACCEPTED
        assert ap.arm()[0] == M.MAV_RESULT_ACCEPTED
        server.step()
        q = server.config.quad
        assert v.last_thrust == q.thrust_max
        assert v.last_torque == pytest.approx((q.torque_max[0], -q.torque_max[1], q.torque_max[2]))
        # a command beyond the limits is clipped by uav.dynamics, not passed through
        v.step(10 * q.thrust_max, (100.0, -100.0, 100.0))
        assert v.last_thrust == q.thrust_max and v.dynamics.last_saturated
    finally:
        server.close()


def test_free_fall_impact_is_detected_as_a_crash():
    server = offline_server()
    try:
        ap, v = server.autopilot, server.vehicle
        _climb(server, altitude=8.0)
        ap.offboard_setpoint(OffboardSetpoint("actuator", server.t, controls=(0.0, 0.0, 0.0, 0.0)))
        assert ap.set_mode(FlightMode.OFFBOARD)[0] == M.MAV_RESULT_ACCEPTED
        # thrust 0 from 8 m: impact at ~sqrt(2 g 8) = 12.5 m/s (minus drag) > 3 m/s
        assert step_until(server, lambda: ap.crashed, 3.0)
        assert not ap.armed and v.position[2] == 0.0
        assert ap.prearm_ok()[0] is False and ap.arm()[0] == M.MAV_RESULT_DENIED
    finally:
        server.close()


def test_offboard_position_setpoint_is_flown_and_loss_triggers_failsafe_after_com_of_loss_t():
    server = offline_server()
    try:
        ap, v = server.autopilot, server.vehicle
        _climb(server)
        server.handle(None, None, _setpoint_msg(x=4.0, y=-2.0, z=-5.0))
        assert ap.set_mode(FlightMode.OFFBOARD)[0] == M.MAV_RESULT_ACCEPTED
        # keep streaming at 20 Hz for 8 s
        for _ in range(160):
            server.handle(None, None, _setpoint_msg(x=4.0, y=-2.0, z=-5.0))
            step_until(server, lambda: False, 0.05)
        assert ap.mode is FlightMode.OFFBOARD
        assert v.position == pytest.approx((4.0, -2.0, -5.0), abs=0.3)
        last = ap.offboard.time
        loss = server.params["COM_OF_LOSS_T"]
        step_until(server, lambda: False, loss - 0.1 - (server.t - last))
        assert ap.mode is FlightMode.OFFBOARD  # not yet
        assert step_until(server, lambda: ap.mode is not FlightMode.OFFBOARD, 0.3)
        assert server.t - last == pytest.approx(loss, abs=2.5 * server.vehicle.dt)  # checked once per step
        assert ap.mode is FlightMode.HOLD and ap.failsafe == "offboard signal lost"
        # it holds where it was, in the air
        step_until(server, lambda: False, 2.0)
        assert v.position == pytest.approx((4.0, -2.0, -5.0), abs=0.5)
    finally:
        server.close()


@pytest.mark.parametrize("fields", [
    dict(x=NAN), dict(z=math.inf), dict(x=2e5), dict(z=-5000.0),
    dict(type_mask=0b0000_1111_1100_0111, vx=NAN), dict(type_mask=0b0000_1111_1100_0111, vx=50.0),
    dict(type_mask=0b0000_1111_1111_1111), dict(coordinate_frame=M.MAV_FRAME_GLOBAL_INT),
    dict(type_mask=0b0000_1011_1111_1000, yaw=NAN),
])
def test_bad_position_setpoints_are_rejected_and_never_applied(fields):
    server = offline_server()
    try:
        ap = server.autopilot
        good = _setpoint_msg(x=1.0, y=1.0, z=-3.0)
        server.handle(None, None, good)
        before = ap.offboard
        server.handle(None, None, _setpoint_msg(**fields))
        assert server.counters["setpoints_rejected"] == 1
        assert ap.offboard is before
    finally:
        server.close()


@pytest.mark.parametrize("controls", [[NAN, 0, 0, 0.5], [0, 0, 0, 1.5], [0, 2.0, 0, 0.5], [0, 0, 0, -0.1],
                                      [0, 0, 0, 0.5, math.inf, 0, 0, 0]])
def test_bad_actuator_controls_are_rejected(controls):
    server = offline_server()
    try:
        c = (list(controls) + [0.0] * 8)[:8]
        server.handle(None, None, M.MAVLink_set_actuator_control_target_message(
            0, 0, 1, 1, c))
        assert server.counters["setpoints_rejected"] == 1 and server.autopilot.offboard is None
        server.handle(None, None, M.MAVLink_set_actuator_control_target_message(
            0, 1, 1, 1, [0, 0, 0, 0.5, 0, 0, 0, 0]))  # group 1 is not flight control
        assert server.counters["setpoints_rejected"] == 2 and server.autopilot.offboard is None
    finally:
        server.close()


def test_attitude_setpoint_tilts_the_vehicle():
    server = offline_server()
    try:
        ap, v = server.autopilot, server.vehicle
        _climb(server, altitude=10.0)
        roll = math.radians(10.0)
        q = [math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0]
        msg = M.MAVLink_set_attitude_target_message(0, 1, 1, 0b0000_0111, q, 0.0, 0.0, 0.0, 0.53)
        server.handle(None, None, msg)
        assert ap.set_mode(FlightMode.OFFBOARD)[0] == M.MAV_RESULT_ACCEPTED
        for _ in range(20):
            server.handle(None, None, msg)
            step_until(server, lambda: False, 0.05)
        r = v.rotation
        assert math.atan2(r[2][1], r[2][2]) == pytest.approx(roll, abs=math.radians(1.5))
        assert v.velocity[1] > 0.5  # rolling right accelerates towards +east
        bad = M.MAVLink_set_attitude_target_message(0, 1, 1, 0b0000_0111, [2.0, 0, 0, 0], 0, 0, 0, 0.5)
        server.handle(None, None, bad)
        assert server.counters["setpoints_rejected"] == 1
    finally:
        server.close()


def test_imu_at_rest_reads_minus_gravity_with_the_configured_noise():
    noise = SensorNoise(accel_std=0.05, gyro_std=0.003, gyro_bias_std=0.0)
    server = offline_server(noise=noise, seed=11)
    try:
        accel, gyro = [], []
        for _ in range(2000):
            server.step()
            imu = server.vehicle.sensors.imu
            accel.append(imu.accel)
            gyro.append(imu.gyro)
        accel, gyro = np.array(accel), np.array(gyro)
        assert accel.mean(axis=0) == pytest.approx([0.0, 0.0, -GRAVITY], abs=0.01)
        assert accel.std(axis=0) == pytest.approx([0.05] * 3, rel=0.1)
        assert gyro.std(axis=0) == pytest.approx([0.003] * 3, rel=0.1)
        assert np.abs(gyro.mean(axis=0)).max() < 0.001
    finally:
        server.close()


def test_hover_in_steady_wind_leans_into_it_and_holds_position():
    server = offline_server(wind=WindConfig(mean_wind=(6.0, 0.0, 0.0)), noise=SensorNoise.none())
    try:
        v = server.vehicle
        _climb(server, altitude=5.0)
        step_until(server, lambda: False, 12.0)
        assert math.hypot(v.position[0], v.position[1]) < 0.5
        b3 = [row[2] for row in v.rotation]  # thrust pushes along -b3: it must lean towards -north
        assert b3[0] > 0.03
    finally:
        server.close()


def test_gusts_and_turbulence_push_the_vehicle_but_it_recovers():
    server = offline_server(wind=WindConfig(gusts="large", gust_period_s=4.0, gust_duration_s=0.5,
                                            turbulence="light"), seed=5)
    try:
        v = server.vehicle
        _climb(server, altitude=5.0)
        peak = 0.0
        end = server.t + 8.0
        while server.t < end:
            server.step()
            peak = max(peak, math.hypot(v.position[0], v.position[1]))
        assert peak > 0.3  # a 40 N gust is felt
        assert not server.autopilot.crashed and -7.0 < v.position[2] < -3.0
    finally:
        server.close()


def _scripted_flight(seed: int) -> np.ndarray:
    server = offline_server(seed=seed, wind=WindConfig(turbulence="light"))
    try:
        ap = server.autopilot
        trace = []
        for k in range(1500):
            if k == 10:
                ap.arm()
            if k == 20:
                ap.takeoff()
            if k >= 400 and k % 5 == 0:
                server.handle(None, None, _setpoint_msg(x=2.0, y=1.0, z=-3.0,
                                                                                   time_boot_ms=k * 4))
            if k == 400:
                ap.set_mode(FlightMode.OFFBOARD)
            server.step()
            trace.append(server.vehicle.state.to_vector()[0])
        return np.array(trace)
    finally:
        server.close()


def test_same_seed_same_flight_bit_for_bit_other_seed_differs():
    a, b, c = _scripted_flight(7), _scripted_flight(7), _scripted_flight(8)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a[-1, 2] < -2.0  # it did fly
