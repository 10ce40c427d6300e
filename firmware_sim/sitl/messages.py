"""Incoming MAVLink messages of the simulated vehicle: one table, one dispatch.

Owns `MESSAGES` (message type -> handler) and `dispatch`: a message addressed to another
system (or, for commands, another component) is counted in `not_for_us`, one without a
handler in `messages_ignored`. A handler is `handler(s, link, addr, msg)` (link and peer
address it came from; `s` is the vehicle, `SitlServer`). Handled here: HEARTBEAT (a GCS
heartbeat feeds the data-link-loss failsafe), PING, TIMESYNC, the parameter protocol
(a PARAM_SET of a bad value is answered with the unchanged value; one whose param_type
is not the parameter's, INT32 or REAL32, is refused as PX4 refuses it: not applied, no
PARAM_VALUE, a "[pm] param types mismatch" STATUSTEXT), the mission protocol (passed
to `MissionServer`) and MISSION_SET_CURRENT, COMMAND_LONG / COMMAND_INT (to the command
table of `commands.py`), the legacy SET_MODE (answered with a COMMAND_ACK, as PX4 does),
MAVLink FTP (FILE_TRANSFER_PROTOCOL, to `ftp.FtpServer`), and the offboard setpoints:
each first offers its stamp to the lockstep frame, then is
validated (`setpoints.py`) and either applied and counted in `setpoints`, or dropped and
counted in `setpoints_rejected` with a throttled STATUSTEXT.
Must not: step the vehicle or build telemetry itself (that is `telemetry.py`).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as M

from firmware_sim.sitl.commands import run as run_command
from firmware_sim.sitl.commands import set_mode
from firmware_sim.sitl.params import decode_param_value
from firmware_sim.sitl.setpoints import stamp_us, validate
from firmware_sim.sitl.telemetry import build, param_value
from uav.px4 import decode_custom_mode

__all__ = ["MESSAGES", "dispatch"]

_GLOBAL_FRAMES = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                  M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)


def dispatch(s, link, addr, msg) -> None:
    """Handle one received message."""
    kind = msg.get_type()
    target = getattr(msg, "target_system", 0)
    if target not in (0, s.system_id) and kind != "HEARTBEAT":
        s.counters["not_for_us"] += 1
        return
    handler = MESSAGES.get(kind)
    if handler is None:
        s.counters["messages_ignored"] += 1
        return
    handler(s, link, addr, msg)


# ---------------------------------------------------------------------- link
def _heartbeat(s, link, addr, msg) -> None:
    if msg.type == M.MAV_TYPE_GCS:
        s.autopilot.note_gcs_heartbeat(s.vehicle.t)


def _ping(s, link, addr, msg) -> None:
    if msg.target_system == 0:
        s.send(link, addr, M.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                  msg.get_srcComponent()))


def _timesync(s, link, addr, msg) -> None:
    if msg.tc1 == 0:
        s.send(link, addr, M.MAVLink_timesync_message(int(s.vehicle.t * 1e9), msg.ts1))


# ---------------------------------------------------------------------- parameters
def _param_name(raw) -> str:
    name = raw if isinstance(raw, str) else raw.decode(errors="replace")
    return name.rstrip("\x00")


def _param_request_list(s, link, addr, msg) -> None:
    for spec in s.params.specs:
        s.send(link, addr, param_value(s, spec.name))


def _param_request_read(s, link, addr, msg) -> None:
    if msg.param_index >= 0:
        if msg.param_index >= len(s.params):
            s.counters["param_unknown"] += 1
            return
        name = s.params.specs[msg.param_index].name
    else:
        name = _param_name(msg.param_id)
        if name not in s.params.values:
            s.counters["param_unknown"] += 1
            return
    s.send(link, addr, param_value(s, name))


def _param_set(s, link, addr, msg) -> None:
    name = _param_name(msg.param_id)
    if name not in s.params.values:
        s.counters["param_unknown"] += 1
        return
    if msg.param_type != s.params.spec(name).mav_type:
        # PX4 (mavlink_parameters): an INT32 parameter is set only with MAV_PARAM_TYPE_INT32, a
        # float one only with REAL32; otherwise "param types mismatch", nothing set, no PARAM_VALUE
        s.counters["params_rejected"] += 1
        s.text(M.MAV_SEVERITY_INFO, f"[pm] param types mismatch param: {name}"[:50], key="param_type")
        return
    try:
        s.params.set(name, decode_param_value(msg.param_value, msg.param_type))
    except (ValueError, OverflowError) as exc:
        s.counters["params_rejected"] += 1
        s.text(M.MAV_SEVERITY_WARNING, f"Param {name} rejected: {exc}"[:50], key="param")
        s.send(link, addr, param_value(s, name))  # the unchanged value, as MAVLink asks
        return
    s.counters["params_set"] += 1
    s.broadcast(param_value(s, name))


# ---------------------------------------------------------------------- missions
def _mission(s, link, addr, msg) -> None:
    s.missions.handle(msg, (link, addr))


def _mission_set_current(s, link, addr, msg) -> None:
    s.autopilot.set_mission_current(int(msg.seq))
    s.drain_events()
    s.send(link, addr, build("MISSION_CURRENT", s))


# ---------------------------------------------------------------------- commands
def _command_long(s, link, addr, msg) -> None:
    if msg.target_component not in (0, s.component_id):
        s.counters["not_for_us"] += 1
        return
    params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
    run_command(s, link, addr, msg, msg.command, params, M.MAV_FRAME_GLOBAL)


def _command_int(s, link, addr, msg) -> None:
    if msg.target_component not in (0, s.component_id):
        s.counters["not_for_us"] += 1
        return
    scale = 1e-7 if msg.frame in _GLOBAL_FRAMES else 1e-4
    x = msg.x * scale if msg.x != 0x7FFFFFFF else math.nan
    y = msg.y * scale if msg.y != 0x7FFFFFFF else math.nan
    params = (msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z)
    run_command(s, link, addr, msg, msg.command, params, msg.frame)


def _set_mode(s, link, addr, msg) -> None:
    """Legacy SET_MODE message (no ack in the protocol; answered with COMMAND_ACK as PX4 does)."""
    main, sub = decode_custom_mode(msg.custom_mode)
    result, text = set_mode(s, float(msg.base_mode), float(main), float(sub))
    s.ack(link, addr, msg, M.MAV_CMD_DO_SET_MODE, result, text)


# ---------------------------------------------------------------------- offboard setpoints
def _setpoint(s, link, addr, msg) -> None:
    s.frame.answer(stamp_us(msg))
    sp = validate(msg, s.vehicle.sensors.estimate, s.vehicle.t)
    if isinstance(sp, str):
        s.counters["setpoints_rejected"] += 1
        s.text(M.MAV_SEVERITY_WARNING, f"Offboard setpoint rejected: {sp}"[:50], key="setpoint")
        return
    s.counters["setpoints"] += 1
    s.autopilot.offboard_setpoint(sp)


# ---------------------------------------------------------------------- MAVLink FTP
def _ftp(s, link, addr, msg) -> None:
    """FILE_TRANSFER_PROTOCOL request -> the FTP server's reply (one, or several for a burst)."""
    if msg.target_component not in (0, s.component_id):
        s.counters["not_for_us"] += 1
        return
    for reply in s.ftp.handle(bytes(msg.payload)):
        s.send(link, addr, M.MAVLink_file_transfer_protocol_message(0, msg.get_srcSystem(), msg.get_srcComponent(),
                                                                    list(reply)))


MESSAGES = {
    "HEARTBEAT": _heartbeat,
    "PING": _ping,
    "TIMESYNC": _timesync,
    "PARAM_REQUEST_LIST": _param_request_list,
    "PARAM_REQUEST_READ": _param_request_read,
    "PARAM_SET": _param_set,
    "MISSION_COUNT": _mission,
    "MISSION_ITEM_INT": _mission,
    "MISSION_ITEM": _mission,
    "MISSION_REQUEST_LIST": _mission,
    "MISSION_REQUEST_INT": _mission,
    "MISSION_REQUEST": _mission,
    "MISSION_CLEAR_ALL": _mission,
    "MISSION_ACK": _mission,
    "MISSION_SET_CURRENT": _mission_set_current,
    "COMMAND_LONG": _command_long,
    "COMMAND_INT": _command_int,
    "SET_MODE": _set_mode,
    "SET_POSITION_TARGET_LOCAL_NED": _setpoint,
    "SET_ATTITUDE_TARGET": _setpoint,
    "SET_ACTUATOR_CONTROL_TARGET": _setpoint,
    "FILE_TRANSFER_PROTOCOL": _ftp,
}
