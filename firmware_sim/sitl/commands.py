"""Commands of the simulated vehicle: COMMAND_LONG and COMMAND_INT, one table.

Owns `COMMANDS` (MAV_CMD -> handler), `run` (refuse infinite parameters, look up,
handle, COMMAND_ACK), the mode decoding of DO_SET_MODE / SET_MODE (`set_mode`: PX4
custom modes only, manual modes need an RC and are refused) and `global_to_local`
(command latitude/longitude/altitude -> local NED, 'here' for NaN or 0/0, refused beyond
MIS_DIST_WPS or the altitude range). A handler is `handler(s, link, addr, msg, p, frame)`
with p = (param1..param7) (COMMAND_INT's x/y scaled to degrees or metres, INT32_MAX ->
NaN) and returns (MAV_RESULT, text or None) to be acked, or None when it acked itself
(commands that answer with a message after the ack). `s` is the vehicle (`SitlServer`):
its autopilot, home, params, streams, counters, `ack`, `send`, `reboot`.
Must not: step the vehicle, or touch sockets other than through `s.send`.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as M

from firmware_sim.sitl.autopilot import ARM_FORCE_MAGIC
from firmware_sim.sitl.setpoints import MAX_VELOCITY, Z_RANGE, finite
from firmware_sim.sitl.telemetry import REQUESTABLE, STREAM_IDS, build
from uav.errors import InputError
from uav.px4 import MAIN, FlightMode, mode_from_px4

__all__ = ["COMMANDS", "run", "set_mode", "global_to_local"]

_RC_MODES = {MAIN.MANUAL, MAIN.ALTCTL, MAIN.STABILIZED, MAIN.ACRO, MAIN.RATTITUDE}


def run(s, link, addr, msg, command: int, p: tuple, frame: int) -> None:
    """Run one command (params p: param1..7, x/y already scaled; frame of x/y/z) and ack it."""
    if any(math.isinf(v) for v in p):
        s.ack(link, addr, msg, command, M.MAV_RESULT_DENIED, "Command rejected: infinite parameter")
        return
    handler = COMMANDS.get(command)
    if handler is None:
        s.ack(link, addr, msg, command, M.MAV_RESULT_UNSUPPORTED)
        return
    out = handler(s, link, addr, msg, p, frame)
    if out is None:  # the handler sent its own ack
        return
    result, text = out
    s.ack(link, addr, msg, command, result, text)
    if s.autopilot.events:
        s.drain_events()


def global_to_local(s, lat: float, lon: float, alt: float, frame: int):
    """Command lat/lon/alt (NaN or 0/0 lat/lon: 'here') -> local (n, e, d) with NaN = keep."""
    n = e = d = math.nan
    if finite(lat, lon) and not (lat == 0 and lon == 0):
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise InputError("latitude/longitude out of range")
        n, e, _ = s.home.to_local(lat, lon, s.home.altitude_m)
        if math.hypot(n, e) > s.params["MIS_DIST_WPS"]:
            raise InputError("position too far from home")
    if math.isfinite(alt):
        relative = frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        d = -alt if relative else s.home.altitude_m - alt
        if not (Z_RANGE[0] <= d <= Z_RANGE[1]):
            raise InputError("altitude out of range")
    return n, e, d


def _arm(s, link, addr, msg, p, frame):
    if p[0] not in (0.0, 1.0):
        return M.MAV_RESULT_DENIED, "Arm/disarm rejected: param1 must be 0 or 1"
    force = p[1] == ARM_FORCE_MAGIC
    return s.autopilot.arm(force) if p[0] == 1.0 else s.autopilot.disarm(force)


def _takeoff(s, link, addr, msg, p, frame):
    alt = p[6]
    if math.isfinite(alt) and not (s.home.altitude_m < alt <= s.home.altitude_m + 500.0):
        return M.MAV_RESULT_DENIED, "Takeoff rejected: altitude out of range"
    try:
        n, e, _ = global_to_local(s, p[4], p[5], math.nan, frame)
    except InputError as exc:
        return M.MAV_RESULT_DENIED, f"Takeoff rejected: {exc}"
    yaw = math.radians(p[3]) if math.isfinite(p[3]) else math.nan
    return s.autopilot.takeoff(alt, n, e, yaw)


def _land(s, link, addr, msg, p, frame):
    try:
        n, e, _ = global_to_local(s, p[4], p[5], math.nan, frame)
    except InputError as exc:
        return M.MAV_RESULT_DENIED, f"Land rejected: {exc}"
    return s.autopilot.land(n, e)


def _rtl(s, link, addr, msg, p, frame):
    return s.autopilot.return_to_launch()


def _do_set_mode(s, link, addr, msg, p, frame):
    return set_mode(s, p[0], p[1], p[2])


def set_mode(s, base, main, sub) -> tuple[int, str | None]:
    """DO_SET_MODE / SET_MODE: base mode flags, PX4 main and sub mode (floats as sent)."""
    if not finite(base, main, sub if math.isfinite(sub) else 0.0):
        return M.MAV_RESULT_DENIED, "Mode change rejected: NaN mode"
    if not (int(base) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
        return M.MAV_RESULT_UNSUPPORTED, "Mode change rejected: only PX4 custom modes"
    main_i, sub_i = int(main), int(sub) if math.isfinite(sub) else 0
    if main_i in _RC_MODES:
        return M.MAV_RESULT_DENIED, "Mode change rejected: no RC for manual modes"
    mode = mode_from_px4(main_i, sub_i)
    if mode is None:
        return M.MAV_RESULT_DENIED, f"Mode change rejected: unknown mode {main_i}/{sub_i}"
    return s.autopilot.set_mode(mode)


def _mission_start(s, link, addr, msg, p, frame):
    ap = s.autopilot
    if not ap.mission:
        return M.MAV_RESULT_DENIED, "Mission start rejected: no mission"
    if math.isfinite(p[0]) and p[0] >= 0 and int(p[0]) != ap.mission_seq:
        result = ap.set_mission_current(int(p[0]))
        if result[0] != M.MAV_RESULT_ACCEPTED:
            return result
    return ap.set_mode(FlightMode.MISSION)


def _set_mission_current(s, link, addr, msg, p, frame):
    if not (math.isfinite(p[0]) and p[0] >= 0):
        return M.MAV_RESULT_DENIED, "Set current rejected: bad item"
    return s.autopilot.set_mission_current(int(p[0]))


def _reposition(s, link, addr, msg, p, frame):
    try:
        n, e, d = global_to_local(s, p[4], p[5], p[6], frame)
    except InputError as exc:
        return M.MAV_RESULT_DENIED, f"Reposition rejected: {exc}"
    if math.isfinite(p[0]) and p[0] > 0:
        if p[0] > MAX_VELOCITY:
            return M.MAV_RESULT_DENIED, "Reposition rejected: speed out of range"
        s.autopilot.change_speed(p[0])
    return s.autopilot.reposition(n, e, d, p[3] if math.isfinite(p[3]) else math.nan)


def _change_speed(s, link, addr, msg, p, frame):
    if not (math.isfinite(p[1]) and (p[1] == -1 or 0 < p[1] <= MAX_VELOCITY)):
        return M.MAV_RESULT_DENIED, "Change speed rejected: speed out of range"
    return s.autopilot.change_speed(p[1])


def _loiter(s, link, addr, msg, p, frame):
    return s.autopilot.set_mode(FlightMode.HOLD)


def _pause_continue(s, link, addr, msg, p, frame):
    if p[0] == 0:
        return s.autopilot.set_mode(FlightMode.HOLD)
    if p[0] == 1:
        return s.autopilot.set_mode(FlightMode.MISSION)
    return M.MAV_RESULT_DENIED, "Pause/continue rejected: param1 must be 0 or 1"


def _terminate(s, link, addr, msg, p, frame):
    if not math.isfinite(p[0]):
        return M.MAV_RESULT_DENIED, None
    if p[0] > 0.5:
        return s.autopilot.disarm(force=True, reason="flight termination")
    return M.MAV_RESULT_ACCEPTED, None


def _stream_for(msg_id) -> str | None:
    if not math.isfinite(msg_id) or msg_id != int(msg_id):
        return None
    return STREAM_IDS.get(int(msg_id))


def _set_message_interval(s, link, addr, msg, p, frame):
    interval_us = p[1]
    if not (math.isfinite(p[0]) and math.isfinite(interval_us) and interval_us >= -1 and interval_us <= 1e8):
        return M.MAV_RESULT_DENIED, "Set message interval rejected: bad parameters"
    name = _stream_for(p[0])
    if name is None:
        return M.MAV_RESULT_UNSUPPORTED, None
    s.streams.set_interval(link, name, interval_us, s.vehicle.t, s.vehicle.dt)
    return M.MAV_RESULT_ACCEPTED, None


def _get_message_interval(s, link, addr, msg, p, frame):
    name = _stream_for(p[0])
    if name is None:
        return M.MAV_RESULT_UNSUPPORTED, None
    interval = s.streams[link][name].interval
    s.ack(link, addr, msg, msg.command, M.MAV_RESULT_ACCEPTED)
    interval_us = int(round(interval * 1e6)) if interval else -1
    s.send(link, addr, M.MAVLink_message_interval_message(int(p[0]), interval_us))
    return None


def _request_message(s, link, addr, msg, p, frame):
    if not (math.isfinite(p[0]) and p[0] == int(p[0])):
        return M.MAV_RESULT_DENIED, None
    name = REQUESTABLE.get(int(p[0])) or STREAM_IDS.get(int(p[0]))
    if name is None:
        return M.MAV_RESULT_UNSUPPORTED, None
    s.ack(link, addr, msg, msg.command, M.MAV_RESULT_ACCEPTED)
    s.send(link, addr, build(name, s))
    return None


def _autopilot_capabilities(s, link, addr, msg, p, frame):
    s.ack(link, addr, msg, msg.command, M.MAV_RESULT_ACCEPTED)
    s.send(link, addr, build("AUTOPILOT_VERSION", s))
    return None


def _home_position(s, link, addr, msg, p, frame):
    s.ack(link, addr, msg, msg.command, M.MAV_RESULT_ACCEPTED)
    s.send(link, addr, build("HOME_POSITION", s))
    return None


def _reboot(s, link, addr, msg, p, frame):
    if p[0] != 1.0:
        return M.MAV_RESULT_UNSUPPORTED, None
    if s.autopilot.armed:
        return M.MAV_RESULT_DENIED, "Reboot rejected: armed"
    s.ack(link, addr, msg, msg.command, M.MAV_RESULT_ACCEPTED)
    s.reboot()
    return None


COMMANDS = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: _arm,
    M.MAV_CMD_NAV_TAKEOFF: _takeoff,
    M.MAV_CMD_NAV_LAND: _land,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: _rtl,
    M.MAV_CMD_DO_SET_MODE: _do_set_mode,
    M.MAV_CMD_MISSION_START: _mission_start,
    M.MAV_CMD_DO_SET_MISSION_CURRENT: _set_mission_current,
    M.MAV_CMD_DO_REPOSITION: _reposition,
    M.MAV_CMD_DO_CHANGE_SPEED: _change_speed,
    M.MAV_CMD_NAV_LOITER_UNLIM: _loiter,
    M.MAV_CMD_DO_PAUSE_CONTINUE: _pause_continue,
    M.MAV_CMD_DO_FLIGHTTERMINATION: _terminate,
    M.MAV_CMD_SET_MESSAGE_INTERVAL: _set_message_interval,
    M.MAV_CMD_GET_MESSAGE_INTERVAL: _get_message_interval,
    M.MAV_CMD_REQUEST_MESSAGE: _request_message,
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _autopilot_capabilities,
    M.MAV_CMD_GET_HOME_POSITION: _home_position,
    M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: _reboot,
}
