"""`edgeflight fly --offboard rates`: collective thrust + body rates (CTBR) over
SET_ATTITUDE_TARGET with the attitude ignored, as PX4 v1.14+ offboard takes them; the
vehicle's PX4-like rate loop (uav.rate_control) turns the rates into torques."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from test_fly_common import SHIPPED_PLANNER, column_world, heading_planner_bundle, lockstep_vehicle, vehicle_drained

from firmware_sim.controller import FlightConfig, WorldFrame, fly
from uav.errors import InputError

SHIPPED_RATES = Path(__file__).resolve().parents[2] / "artifacts" / "tracker_rates.ef16"


def _attitude_targets(tlog):
    log = mavutil.mavlink_connection(str(tlog), dialect="common")
    out = []
    while (msg := log.recv_match(type="SET_ATTITUDE_TARGET")) is not None:
        out.append(msg)
    return out


def test_geometric_ctbr_flight_is_flown_by_the_vehicle_rate_loop(tmp_path):
    world = WorldFrame(np.zeros((10, 10, 10), dtype=bool), np.array([3, 3, 9]), np.array([5, 4, 9]))
    with lockstep_vehicle() as (server, port):
        m = fly(FlightConfig(world=world, connect=f"udpin:127.0.0.1:{port}", lockstep=True, backend="geometric",
                             offboard="rates", settle_s=0.5, out_dir=str(tmp_path), plots=False))
        status = vehicle_drained(server)
    assert m["mode"] == "rates" and m["reached"] and m["landed"] and not m["collided"], m["outcome"]
    assert 0.0 < m["pos_err_l1_mean"] < 0.3
    assert status["counters"]["setpoints"] == m["commands_sent"] and status["counters"]["setpoints_rejected"] == 0
    msgs = _attitude_targets(tmp_path / "flight.tlog")
    assert len(msgs) == m["commands_sent"]
    assert all(msg.type_mask == mavutil.mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE for msg in msgs)
    flying = [msg for msg in msgs if msg.thrust > 0.3]
    assert len(flying) > 100 and max(abs(msg.body_roll_rate) + abs(msg.body_pitch_rate) for msg in flying) > 0.01


def test_a_torque_tracker_cannot_fly_rates():
    from firmware_sim.controller.backends import make_backend
    from uav.controllers import ReferenceSample
    from uav.dynamics import QuadState

    pid = make_backend("pid")
    with pytest.raises(InputError):
        pid.rates_command(0.0, QuadState.hover(1), ReferenceSample.hover(1), np.zeros(3))
    with pytest.raises(InputError):
        FlightConfig(world=column_world(), offboard="attitude")


@pytest.mark.skipif(not SHIPPED_RATES.is_file(), reason="artifacts/tracker_rates.ef16 does not exist yet")
def test_shipped_rates_actor_flies_the_obstacle_mission(tmp_path):
    planner = SHIPPED_PLANNER if SHIPPED_PLANNER.is_file() else heading_planner_bundle(tmp_path / "planner.ef16")
    with lockstep_vehicle() as (server, port):
        m = fly(FlightConfig(world=column_world(), connect=f"udpin:127.0.0.1:{port}", lockstep=True, backend="golden",
                             tracker=str(SHIPPED_RATES), planner=str(planner), offboard="rates", out_dir=str(tmp_path),
                             plots=False))
    assert m["backend_info"]["action"] == "rates" and m["landed"]
    assert m["reached"] and not m["collided"], m["outcome"]
