"""PX4 flight modes and their MAVLink encoding (HEARTBEAT.custom_mode, MAV_CMD_DO_SET_MODE).

PX4 packs its mode into the 32-bit custom_mode as (main_mode << 16) | (sub_mode << 24);
MAVSDK and QGroundControl decode it that way when HEARTBEAT.autopilot is
MAV_AUTOPILOT_PX4. Owns `FlightMode` (the modes the simulated vehicle flies) and the
encoders: the one definition that the simulated vehicle (`firmware_sim.sitl`) and the
controller loop (`edgeflight fly`) both import to set and recognise modes.
Must not: hold any vehicle state, or import anything beyond the standard library.
"""

from __future__ import annotations

import enum

__all__ = ["FlightMode", "custom_mode", "decode_custom_mode", "mode_from_px4", "MAIN", "SUB"]


class MAIN(enum.IntEnum):
    """PX4_CUSTOM_MAIN_MODE_*."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class SUB(enum.IntEnum):
    """PX4_CUSTOM_SUB_MODE_AUTO_*."""

    NONE = 0
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


class FlightMode(enum.Enum):
    """Modes the simulated autopilot flies, with their PX4 (main, sub) codes.

    HOLD is PX4's AUTO.LOITER ("Hold" in MAVSDK/QGC); POSCTL without an RC behaves like HOLD.
    Manual-input modes (MANUAL, ALTCTL, STABILIZED, ACRO) need an RC and are refused.
    """

    HOLD = (MAIN.AUTO, SUB.LOITER)
    TAKEOFF = (MAIN.AUTO, SUB.TAKEOFF)
    LAND = (MAIN.AUTO, SUB.LAND)
    RTL = (MAIN.AUTO, SUB.RTL)
    MISSION = (MAIN.AUTO, SUB.MISSION)
    OFFBOARD = (MAIN.OFFBOARD, SUB.NONE)
    POSCTL = (MAIN.POSCTL, SUB.NONE)

    @property
    def custom_mode(self) -> int:
        return custom_mode(*self.value)

    @property
    def is_auto(self) -> bool:
        return self.value[0] == MAIN.AUTO


def custom_mode(main: int, sub: int = 0) -> int:
    """PX4 custom_mode word for (main, sub)."""
    return (int(main) << 16) | (int(sub) << 24)


def decode_custom_mode(word: int) -> tuple[int, int]:
    """custom_mode word -> (main, sub)."""
    return (int(word) >> 16) & 0xFF, (int(word) >> 24) & 0xFF


def mode_from_px4(main: int, sub: int) -> FlightMode | None:
    """The FlightMode for PX4 (main, sub) codes, or None if this vehicle does not fly it.
    AUTO with sub-mode 0 or READY means HOLD (as PX4)."""
    if main == MAIN.AUTO and sub in (SUB.NONE, SUB.READY):
        return FlightMode.HOLD
    for mode in FlightMode:
        if mode.value[0] == main and (mode.value[0] != MAIN.AUTO or mode.value[1] == sub):
            return mode
    return None
