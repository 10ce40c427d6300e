"""MAVSDK-Python 4.x (the native C++ binding, a real client) flies the simulated vehicle:
connect, health, telemetry, parameters, arm, takeoff, offboard position control, mission
upload and start with progress, land. The unmarked test runs at 2x real time (~15 s);
the slow one repeats the job through the asyncio API in real time, with a mission
download and a return to launch. MAVSDK's telemetry is polled until it shows what is
expected (its state lives in MAVSDK's threads); the vehicle's own state is waited for with
`SitlServer.wait_for` and read under its lock. Timeouts only bound how long a failure
takes to show, so they are generous (a busy machine runs the vehicle late)."""

from __future__ import annotations

import asyncio
import math
import time

import pytest
from test_sitl_common import running_sitl

mavsdk = pytest.importorskip("mavsdk")
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan  # noqa: E402
from mavsdk.plugins.offboard import Offboard, PositionNedYaw  # noqa: E402
from mavsdk.plugins.param import Param  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, Telemetry  # noqa: E402

NAN = float("nan")


def _until(predicate, timeout: float, poll: float = 0.05) -> bool:
    """Poll MAVSDK's view until `predicate()` (timeout x 4: see the module docstring)."""
    deadline = time.monotonic() + 4 * timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll)
    return predicate()


def _item(lat, lon, alt, speed=3.0):
    return MissionItem(lat, lon, alt, speed, True, NAN, NAN, MissionItem.CameraAction.NONE, NAN, NAN, 1.0, NAN,
                       NAN, MissionItem.VehicleAction.NONE)


def _metres_north(home, north, east):
    return home.to_geodetic(north, east, 0.0)[:2]


def test_mavsdk_connect_telemetry_arm_takeoff_offboard_mission_land():
    with running_sitl(speed=2.0) as (server, port):
        mavsdk_scenario(server, port)


def mavsdk_scenario(server, port: int):
    """MAVSDK (sync API) connects to the vehicle that sends to `port` and flies the whole job:
    telemetry, parameters, arm, takeoff, offboard position, a mission, land."""
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = sdk.first_autopilot(60.0)
        assert system is not None and system.is_connected()
        telemetry, action, offboard, mission, param = (Telemetry(system), Action(system), Offboard(system),
                                                       Mission(system), Param(system))
        assert _until(telemetry.health_all_ok, 10.0), telemetry.health()
        pos = telemetry.position()
        assert pos.latitude_deg == pytest.approx(server.home.latitude_deg, abs=1e-5)
        assert abs(pos.relative_altitude_m) < 0.3
        assert telemetry.flight_mode() == FlightMode.HOLD and not telemetry.armed() and not telemetry.in_air()
        assert telemetry.home().absolute_altitude_m == pytest.approx(server.home.altitude_m, abs=0.01)
        # parameters (PX4 names, bytewise ints)
        assert param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(2.5)
        param.set_param_float("MIS_TAKEOFF_ALT", 3.0)  # returns on the vehicle's PARAM_VALUE echo
        assert server.params["MIS_TAKEOFF_ALT"] == pytest.approx(3.0)
        assert param.get_param_int("COM_OBL_RC_ACT") == 0
        assert action.get_takeoff_altitude() == pytest.approx(3.0)
        # arm + takeoff
        action.arm()
        assert _until(telemetry.armed, 3.0)
        action.takeoff()
        assert _until(lambda: telemetry.position().relative_altitude_m > 2.7, 15.0)
        assert _until(telemetry.in_air, 2.0)
        # offboard position control
        offboard.set_position_ned(PositionNedYaw(3.0, -2.0, -4.0, 0.0))
        offboard.start()
        assert _until(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, 3.0) and offboard.is_active()

        def at_target():
            p = telemetry.position_velocity_ned().position
            return math.dist((p.north_m, p.east_m, p.down_m), (3.0, -2.0, -4.0)) < 0.3

        assert _until(at_target, 15.0)
        offboard.stop()
        assert _until(lambda: telemetry.flight_mode() == FlightMode.HOLD, 3.0)
        # mission: two waypoints, then done
        lat1, lon1 = _metres_north(server.home, 8.0, -2.0)
        lat2, lon2 = _metres_north(server.home, 8.0, 4.0)
        mission.upload_mission(MissionPlan([_item(lat1, lon1, 4.0), _item(lat2, lon2, 5.0)]))
        assert server.missions.counters["uploads"] == 1
        seen = []
        mission.subscribe_mission_progress(lambda progress, _ud: seen.append((progress.current, progress.total)))
        mission.start_mission()
        assert _until(lambda: telemetry.flight_mode() == FlightMode.MISSION, 3.0)
        assert _until(mission.is_mission_finished, 30.0)
        assert mission.mission_progress().current == mission.mission_progress().total == 2
        assert _until(lambda: (2, 2) in seen, 2.0), seen
        with server.lock:
            p = server.vehicle.position
        assert math.dist(p, (8.0, 4.0, -5.0)) < 2.5
        # land
        action.land()
        assert _until(lambda: not telemetry.in_air(), 25.0)
        assert _until(lambda: not telemetry.armed(), 10.0)
        with server.lock:
            assert server.counters["setpoints_rejected"] == 0 and not server.autopilot.crashed
    finally:
        sdk.destroy()


@pytest.mark.slow
def test_mavsdk_asyncio_full_job_in_real_time():
    from mavsdk.asyncio import ComponentType as AComponentType
    from mavsdk.asyncio import Configuration as AConfiguration
    from mavsdk.asyncio import Mavsdk as AMavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    async def until(coro_fn, timeout):
        deadline = time.monotonic() + 4 * timeout
        while time.monotonic() < deadline:
            if await coro_fn():
                return True
            await asyncio.sleep(0.1)
        return False

    async def job(server, port):
        async with AMavsdk(AConfiguration.create_with_component_type(AComponentType.GROUND_STATION)) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await sdk.first_autopilot(timeout_s=60.0)
            assert system is not None
            telemetry, action, mission = TelemetryAsync(system), ActionAsync(system), MissionAsync(system)
            assert await until(telemetry.health_all_ok, 10)
            lat1, lon1 = _metres_north(server.home, 12.0, 0.0)
            lat2, lon2 = _metres_north(server.home, 12.0, 12.0)
            plan = MissionPlan([_item(lat1, lon1, 6.0, 4.0), _item(lat2, lon2, 6.0, 4.0)])
            await mission.upload_mission(plan)
            downloaded = await mission.download_mission()
            assert len(downloaded.mission_items) == 2
            assert downloaded.mission_items[1].latitude_deg == pytest.approx(lat2, abs=1e-7)
            await action.arm()
            await mission.start_mission()
            assert await until(mission.is_mission_finished, 60)
            await action.return_to_launch()

            async def landed():
                return not await telemetry.in_air()

            assert await until(landed, 60)
            assert await until(lambda: _not(telemetry.armed), 10)

    async def _not(fn):
        return not await fn()

    with running_sitl(params={"RTL_RETURN_ALT": 8.0, "RTL_DESCEND_ALT": 5.0}) as (server, port):
        asyncio.run(asyncio.wait_for(job(server, port), 600))
        with server.lock:
            p = server.vehicle.position
            assert math.hypot(p[0], p[1]) < 2.0 and not server.autopilot.crashed


def test_mavsdk_offboard_velocity_attitude_and_actuator_control():
    from mavsdk.plugins.offboard import ActuatorControl, ActuatorControlGroup, Attitude, VelocityNedYaw

    with running_sitl(speed=2.0) as (server, port):
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = sdk.first_autopilot(60.0)
            telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)
            assert _until(telemetry.health_all_ok, 10.0)
            action.arm()
            action.takeoff()
            assert _until(lambda: telemetry.position().relative_altitude_m > 2.2, 15.0)
            offboard.set_velocity_ned(VelocityNedYaw(1.0, -0.5, -0.3, 0.0))
            offboard.start()

            def moving():
                v = telemetry.velocity_ned()
                return abs(v.north_m_s - 1.0) < 0.15 and abs(v.east_m_s + 0.5) < 0.15

            assert _until(moving, 8.0)
            offboard.set_attitude(Attitude(6.0, 0.0, 0.0, 0.52))  # roll 6 deg, thrust 52 % (hover 50 %)
            assert _until(lambda: abs(telemetry.attitude_euler().roll_deg - 6.0) < 1.0, 5.0)
            assert server.autopilot.offboard.kind == "attitude"  # MAVSDK keeps streaming it
            # the tracker actor's interface: normalized torques + thrust in group 0
            offboard.set_actuator_control(ActuatorControl([ActuatorControlGroup([0.0, 0.0, 0.0, 0.5, 0, 0, 0, 0])]))
            assert server.wait_for(lambda: server.autopilot.offboard.kind == "actuator")
            with server.lock:
                assert server.autopilot.offboard.controls == (0.0, 0.0, 0.0, 0.5)
            offboard.stop()
            action.land()
            assert _until(lambda: not telemetry.in_air(), 25.0)
            with server.lock:
                assert server.counters["setpoints_rejected"] == 0 and not server.autopilot.crashed
        finally:
            sdk.destroy()
