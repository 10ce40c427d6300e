"""MAVLink 2 message signing (--signing-key): the vehicle signs what it sends and obeys only
correctly signed messages; unsigned and wrongly signed ones are ignored and counted. The
tests wait until the vehicle has read (and counted) what was sent before asserting that
nothing came of it."""

from __future__ import annotations

import hashlib

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M
from test_sitl_common import Gcs, gcs_for, running_sitl

from firmware_sim.sitl.mavlink_link import signing_key_from_text

KEY = signing_key_from_text("edgeflight test key")


def test_key_from_hex_or_passphrase():
    assert signing_key_from_text("ab" * 32) == bytes([0xAB] * 32)
    assert signing_key_from_text("secret passphrase") == hashlib.sha256(b"secret passphrase").digest()


def _intruder(vehicle_port: int, key: bytes | None):
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{vehicle_port}", source_system=66, dialect="common")
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True)
    return conn


def test_signed_commands_work_unsigned_and_wrongly_signed_are_ignored_and_counted():
    with running_sitl(signing_key=KEY) as (server, port), gcs_for(port) as gcs:
        gcs.conn.setup_signing(KEY, sign_outgoing=True)
        hb = gcs.heartbeat()
        assert hb is not None and hb.get_signed()  # the vehicle signs, and the signature checks out
        vport = server.offboard_link.local_port
        counters = server.offboard_link.counters
        for key, counter in ((None, "rx_unsigned_rejected"), (hashlib.sha256(b"wrong").digest(), "rx_bad_signature")):
            intruder = _intruder(vport, key)
            try:
                for _ in range(3):
                    intruder.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
                    intruder.mav.set_actuator_control_target_send(0, 0, 1, 1, [0, 0, 0, 1.0, 0, 0, 0, 0])
                # all six read and dropped by the vehicle ...
                assert server.wait_for(lambda counter=counter: getattr(counters, counter) >= 6)
                with server.lock:  # ... and not one handled: no ack was ever sent (not even a refusal)
                    assert server.counters["commands"] == 0 and server.counters["setpoints"] == 0
                ack = intruder.recv_match(type="COMMAND_ACK", blocking=False)
                assert ack is None
            finally:
                intruder.close()
        with server.lock:
            assert not server.autopilot.armed and server.autopilot.offboard is None
            assert server.counters["commands"] == 0 and server.counters["setpoints"] == 0
        # the owner of the key is obeyed
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == M.MAV_RESULT_ACCEPTED
        assert server.autopilot.armed


def test_without_signing_everything_is_accepted_and_nothing_is_signed():
    with running_sitl() as (server, port), gcs_for(port) as gcs:
        hb = gcs.heartbeat()
        assert hb is not None and not hb.get_signed()
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == M.MAV_RESULT_ACCEPTED


def test_an_unsigned_ground_station_cannot_even_read_commands_through():
    with running_sitl(signing_key=KEY) as (server, port):
        gcs = Gcs(port)
        try:
            assert gcs.heartbeat() is not None  # it hears the (signed) telemetry
            gcs.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1.0, 0, 0, 0, 0, 0, 0)
            assert server.wait_for(lambda: server.offboard_link.counters.rx_unsigned_rejected >= 1)
            with server.lock:  # read, dropped, never handled: no ack will come
                assert server.counters["commands"] == 0 and not server.autopilot.armed
        finally:
            gcs.close()
