"""The phases of a flight of `edgeflight fly` and the groups the loop tests them by.

Owns `Phase` (one member per phase; its value is the name written to the events, the CSV's
`phase` column and the metrics' `final_phase`) and the phase groups below.
Must not: hold any flight state or decide a transition (that is
`firmware_sim.controller.phase_machine`); import anything beyond the standard library.

    connecting -> waiting_estimate -> offboard -> arming -> takeoff -> mission -> settle
    -> landing -> landed;  hold (estimate stale), link_lost (nothing from the vehicle) and
    aborted branch off it (the phase machine's docstring says when).
"""

from __future__ import annotations

import enum

__all__ = ["Phase", "TERMINAL", "OFFLINE", "TRACKING", "TRACKED", "HOLDING"]


class Phase(enum.Enum):
    """A phase of the flight; the value is its name in the outputs."""

    CONNECTING = "connecting"
    WAITING_ESTIMATE = "waiting_estimate"
    OFFBOARD = "offboard"
    ARMING = "arming"
    TAKEOFF = "takeoff"
    MISSION = "mission"
    SETTLE = "settle"
    HOLD = "hold"
    LANDING = "landing"
    LANDED = "landed"
    ABORTED = "aborted"
    LINK_LOST = "link_lost"


TERMINAL = frozenset({Phase.LANDED, Phase.ABORTED})
"""The flight is over: the loop stops."""
OFFLINE = frozenset({Phase.CONNECTING, Phase.LINK_LOST})
"""No vehicle to talk to: no control step, no phase machine."""
TRACKING = (Phase.TAKEOFF, Phase.MISSION, Phase.SETTLE, Phase.HOLD)
"""In the air under the tracker (or the setpoint stream): the phases the tracking metrics cover."""
TRACKED = frozenset({Phase.TAKEOFF, Phase.MISSION, Phase.SETTLE})
"""Tracking phases that a stale estimate turns into hold."""
HOLDING = frozenset({Phase.HOLD, Phase.SETTLE, Phase.LANDING})
"""The desired state is the hover point `hold_at`, not the trajectory."""
