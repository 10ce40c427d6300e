"""Telemetry stream scheduling (`firmware_sim.sitl.streams`): every stream goes out at its
rate on the sim clock, a changed interval takes effect at once, a stream switched off stays
off, and in lockstep the offboard link's frame messages never go out as streams. The
schedule's shortcut (nothing is looked at before the earliest due time) must not change
what is sent: the test compares it with the rule applied to every stream at every step."""

from __future__ import annotations

import math
from collections import Counter

import pytest
from test_sitl_common import offline_server

from firmware_sim.sitl.telemetry import FRAME_MESSAGES, STREAMS


def _record(server):
    """Per physics step, the names sent on each link (by link name)."""
    sent = []
    for link in server.links:
        def send_many(msgs, to=None, link=link):
            sent.append((server.vehicle.steps, link.name, tuple(m.get_type() for m in msgs)))
        link.send_many = send_many
    return sent


def _naive(rates_hz, steps, dt):
    """The rule for one stream: due when t >= next_due, then next_due = max(next_due + interval, t)."""
    out = {}
    for name, rate in rates_hz.items():
        if rate <= 0:
            continue
        interval, due, n = 1.0 / rate, 0.0, 0
        for k in range(1, steps + 1):
            t = k * dt
            if t >= due:
                due = max(due + interval, t)
                n += 1
        out[name] = n
    return out


@pytest.mark.parametrize("lockstep", [False, True])
def test_streams_go_out_at_their_rates(lockstep):
    server = offline_server(lockstep=lockstep)
    try:
        sent = _record(server)
        steps = 500  # 2 sim s at 250 Hz
        for _ in range(steps):
            server.step()
            server.streams.send_due(server)
        got = Counter(name for _, link, names in sent if link == "offboard" for name in names)
        expected = _naive({name: rates[0] for name, rates in STREAMS.items()}, steps, server.vehicle.dt)
        if lockstep:
            expected = {k: v for k, v in expected.items() if k not in FRAME_MESSAGES}
        assert dict(got) == expected
        assert got["ATTITUDE"] == 100  # 50 Hz for 2 s
    finally:
        server.close()


def test_a_changed_interval_takes_effect_at_once_and_off_stays_off():
    server = offline_server()
    try:
        sent = _record(server)
        link = server.offboard_link
        for _ in range(50):
            server.step()
            server.streams.send_due(server)
        server.streams.set_interval(link, "ATTITUDE", -1, server.vehicle.t, server.vehicle.dt)
        server.streams.set_interval(link, "HIL_STATE_QUATERNION", 1e6 / 25, server.vehicle.t, server.vehicle.dt)
        start = len(sent)
        for _ in range(250):
            server.step()
            server.streams.send_due(server)
        later = Counter(name for _, name_, names in sent[start:] if name_ == "offboard" for name in names)
        assert later["ATTITUDE"] == 0
        assert later["HIL_STATE_QUATERNION"] == pytest.approx(25, abs=1)
        assert later["LOCAL_POSITION_NED"] == pytest.approx(50, abs=1)  # 50 Hz for 1 s
        assert math.isfinite(server.streams._earliest)
    finally:
        server.close()
