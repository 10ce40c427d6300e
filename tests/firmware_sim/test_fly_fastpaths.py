"""The flight loop's batch-1 fast paths give the reference results: the estimator's Kalman
steps equal filterpy's, the datagram decoder builds pymavlink's own message objects (and
leaves anything unusual to pymavlink), the frame encoder gives pymavlink's bytes for every
message of the dialect, the lockstep reference table equals the trajectory's own samples, and
the golden backend's command (scalar observation + the golden
fast path) equals the one built from uav.controllers.TrackerObservation and export.golden."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from filterpy.kalman import predict as filterpy_predict  # noqa: E402
from filterpy.kalman import update as filterpy_update  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

from firmware_sim import compiled as jit  # noqa: E402
from firmware_sim.controller.backends import load_tracker_model, make_backend  # noqa: E402
from firmware_sim.controller.estimation import NavigationFilter, compiled_steps, kf_predict, kf_update  # noqa: E402
from firmware_sim.mavlink_datagram import decode_datagram, encode_message  # noqa: E402
from uav.controllers import ReferenceSample, TrackerObservation, command_from_output  # noqa: E402
from uav.dynamics import QuadState  # noqa: E402
from uav.so3 import rotation_from_euler  # noqa: E402

SHIPPED_TRACKER = Path(__file__).resolve().parents[2] / "artifacts" / "tracker.ef16"


def test_kalman_steps_equal_filterpy():
    rng = np.random.default_rng(3)
    x, P = rng.normal(size=6), np.eye(6) * 0.3
    h_pos = np.eye(6)[:3].copy()
    r = np.diag([0.05**2] * 3 + [0.05**2] * 3)
    for i in range(300):
        dt = rng.uniform(0.002, 0.02)
        f = np.eye(6)
        f[0:3, 3:6] = dt * np.eye(3)
        b = np.vstack([0.5 * dt * dt * np.eye(3), dt * np.eye(3)])
        q = b @ b.T * 0.09
        u = rng.normal(size=3)
        want = filterpy_predict(x, P, F=f, Q=q, u=u, B=b)
        got = kf_predict(x, P, f, q, u, b)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
        x, P = got
        if i % 3 == 0:
            z = x[:3] + rng.normal(0, 0.05, 3)
            want = filterpy_update(x, P, z, r[:3, :3], h_pos)
            got = kf_update(x, P, z, r[:3, :3], h_pos)
        else:
            z = x + rng.normal(0, 0.05, 6)
            want = filterpy_update(x, P, z, r, np.eye(6))
            got = kf_update(x, P, z, r, np.eye(6))
        np.testing.assert_allclose(got[0], want[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(got[1], want[1], rtol=0, atol=1e-12)
        x, P = got


@pytest.mark.skipif(not jit.available(), reason="no numba")
def test_compiled_kalman_filter_equals_the_numpy_one():
    steps = compiled_steps()
    assert steps is not None
    rng = np.random.default_rng(4)
    fast, ref = NavigationFilter(), NavigationFilter(compiled=False)
    assert fast.compiled and not ref.compiled
    pos_only = NavigationFilter(fuse_velocity=False), NavigationFilter(fuse_velocity=False, compiled=False)
    rot = np.eye(3)
    for k in range(600):
        t = 0.008 * k
        for f in (fast, ref, *pos_only):
            f.predict_imu(t, rot, (0.1 * np.sin(t), 0.0, -9.81 + 0.2 * np.cos(t)))
        if k % 2 == 0:
            p, v = rng.normal(0, 0.05, 3) + [t, 0, -1], rng.normal(0, 0.05, 3) + [1, 0, 0]
            for f in (fast, ref, *pos_only):
                f.update_position(t + 0.004, p, v)
        for a, b in ((fast, ref), pos_only):
            np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-9)
            np.testing.assert_allclose(a.P, b.P, rtol=0, atol=1e-12)
    assert fast.updates == 299 and fast.predictions > 600  # the first report initializes the filter


@pytest.mark.skipif(not SHIPPED_TRACKER.is_file(), reason="no shipped tracker bundle")
def test_golden_backend_command_equals_the_reference_path():
    backend = make_backend("golden", SHIPPED_TRACKER)
    assert backend.info()["golden_path"] == "export.golden_fast"
    model = load_tracker_model(SHIPPED_TRACKER)
    obs = TrackerObservation(extended=model.shapes[model.input_names[0]] == (42,))
    rng = np.random.default_rng(11)
    z = np.zeros(1)
    for _ in range(200):
        rot = rotation_from_euler(*(rng.uniform(-0.4, 0.4, 3) * [1, 1, 8]))[None]
        state = QuadState(rng.normal(0, 3, (1, 3)), rng.normal(0, 1, (1, 3)), rot, rng.normal(0, 0.5, (1, 3)))
        ref = ReferenceSample(state.position + rng.normal(0, 0.3, (1, 3)), rng.normal(0, 1, (1, 3)),
                              rng.normal(0, 2, (1, 3)), np.zeros((1, 3)), np.zeros((1, 3)), z, z, z,
                              rotation_from_euler(*rng.uniform(-0.3, 0.3, 3))[None], rng.normal(0, 0.3, (1, 3)),
                              np.zeros((1, 3)), np.full(1, 42.0))
        acc = rng.normal(0, 2, 3)
        thrust, torque = backend.command(0.0, state, ref, acc)
        y = model.predict_raw({model.input_names[0]: obs.build(state, ref, acc[None])})[model.output_names[0]]
        want_thrust, want_torque = command_from_output(y, backend.params)
        assert thrust == float(want_thrust[0])
        np.testing.assert_array_equal(torque, want_torque[0])


def _telemetry(seed: int):
    rng = np.random.default_rng(seed)
    f = [float(v) for v in rng.normal(0, 10, 20)]
    return [
        M.MAVLink_attitude_quaternion_message(int(rng.integers(0, 2**31)), 1.0, f[0], f[1], f[2], f[3], f[4], f[5],
                                              [0.0] * 4),
        M.MAVLink_local_position_ned_message(int(rng.integers(0, 2**31)), *f[6:12]),
        M.MAVLink_highres_imu_message(int(rng.integers(0, 2**60)), *f[0:13], 0xFFFF, 0),
        M.MAVLink_hil_state_quaternion_message(7, [1.0, 0.0, 0.0, 0.0], *f[0:3], 473977000, 85456000, 488000,
                                               1, -2, 3, 100, 120, 4, 5, 6),
        M.MAVLink_local_position_ned_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),  # all zero: truncated payload
        M.MAVLink_statustext_message(4, b"Arming denied", 0, 0),
        M.MAVLink_heartbeat_message(2, 12, 81, 6 << 16, 4, 3),
    ]


def _parse_with_pymavlink(data: bytes):
    mav = M.MAVLink(None, 245, 191)
    mav.robust_parsing = True
    return mav.parse_buffer(data) or []


def test_datagram_decoder_builds_pymavlink_s_messages():
    mav = M.MAVLink(None, 1, 1)
    for seed in range(30):
        data = b"".join(m.pack(mav) for m in _telemetry(seed))
        got, want = decode_datagram(data), _parse_with_pymavlink(data)
        assert got is not None and len(got) == len(want) == 7
        for a, b in zip(got, want):
            assert type(a) is type(b) and a.to_dict() == b.to_dict()
            assert a.get_msgbuf() == b.get_msgbuf() and a._payload == b._payload and a._crc == b._crc
            assert vars(a._header) == vars(b._header) and a.get_signed() == b.get_signed() is False


def test_datagram_decoder_leaves_everything_else_to_pymavlink():
    mav = M.MAVLink(None, 1, 1)
    data = b"".join(m.pack(mav) for m in _telemetry(0))
    broken = bytearray(data)
    broken[30] ^= 0x40  # a bit flip: bad CRC
    signed = M.MAVLink(None, 1, 1)
    signed.signing.secret_key = bytes(range(32))
    signed.signing.sign_outgoing = True
    v1 = M.MAVLink(None, 1, 1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    for bad in (bytes(broken), data[:-1], data + b"\x00", b"garbage", _telemetry(1)[0].pack(signed),
                bytes(M.MAVLink_heartbeat_message(2, 12, 81, 0, 4, 3).pack(v1, force_mavlink1=True))):
        assert decode_datagram(bad) is None


def _example_message(cls, rng):
    """An instance of the MAVLink message class `cls` with random field values of the right types."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))  # array_lengths is in wire order
    args = []
    for name, kind in zip(cls.fieldnames, cls.fieldtypes):
        n = lengths[name]
        if kind == "char":
            value = bytes(rng.integers(97, 123, size=int(rng.integers(0, max(n, 1) + 1))).tolist())
            args.append(value[:n] if n else value[:1])
            continue
        if kind in ("float", "double"):
            draw = lambda: float(rng.normal()) if rng.random() < 0.8 else 0.0  # noqa: E731
        else:
            bits = min(int("".join(c for c in kind if c.isdigit()) or 8), 62)  # numpy draws int64 at most
            lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if kind.startswith("int") else (0, (1 << bits) - 1)
            draw = lambda lo=lo, hi=hi: int(rng.integers(lo, hi, endpoint=True)) if rng.random() < 0.8 else 0  # noqa: E731
        args.append([draw() for _ in range(n)] if n else draw())
    return cls(*args)


def test_frame_encoder_gives_pymavlink_s_bytes_for_every_message():
    rng = np.random.default_rng(11)
    ours, theirs = M.MAVLink(None, 7, 191), M.MAVLink(None, 7, 191)
    for _ in range(3):
        for cls in M.mavlink_map.values():
            msg = _example_message(cls, rng)
            want = msg.pack(theirs)
            theirs.seq = (theirs.seq + 1) % 256
            state = (bytes(msg.get_msgbuf()), msg._payload, msg._crc, vars(msg.get_header()).copy())
            assert encode_message(ours, msg, keep=False) == want, cls.msgname  # the same bytes, msg untouched
            assert (bytes(msg.get_msgbuf()), msg._payload, msg._crc, vars(msg.get_header())) == state
            got = encode_message(ours, msg)
            ours.seq = (ours.seq + 1) % 256
            assert got == want, cls.msgname
            assert (bytes(msg.get_msgbuf()), msg._payload, msg._crc, vars(msg.get_header())) == state
    signed = M.MAVLink(None, 1, 1)
    signed.signing.secret_key, signed.signing.sign_outgoing = bytes(range(32)), True
    hb = M.MAVLink_heartbeat_message(2, 12, 81, 0, 4, 3)
    assert encode_message(signed, hb)[2] & 0x01  # a signing link keeps pymavlink's signed pack


def test_decoded_messages_equal_pymavlink_s_attribute_for_attribute():
    """Every message of the dialect, decoded, has exactly the attributes pymavlink's parser gives
    (the header, buffer, payload and CRC the decoder sets included)."""
    rng = np.random.default_rng(12)
    mav = M.MAVLink(None, 3, 1)
    for cls in M.mavlink_map.values():
        data = _example_message(cls, rng).pack(mav)
        got, want = decode_datagram(data), _parse_with_pymavlink(data)
        assert got is not None and len(got) == len(want) == 1, cls.msgname
        a, b = vars(got[0]).copy(), vars(want[0]).copy()
        assert vars(a.pop("_header")) == vars(b.pop("_header")), cls.msgname
        assert a == b and type(got[0]) is type(want[0]), cls.msgname


def test_reference_table_equals_the_trajectory_s_samples():
    from firmware_sim.controller.mission import AStarPlanner, WorldFrame, mission_trajectory
    from firmware_sim.controller.reference_table import ReferenceTable
    from uav.trajectory import TrajectoryGenerator

    occupancy = np.zeros((10, 10, 10), dtype=bool)
    occupancy[4:6, 2:8, 5:] = True
    world = WorldFrame(occupancy, np.array([1, 1, 9]), np.array([8, 8, 9]))
    gen = TrajectoryGenerator()
    home = np.array([0.2, -0.1, -0.05])
    traj = mission_trajectory(world.placed(home, 0.5), AStarPlanner(generator=gen).plan(world), home, 0.4, gen)
    period = 1.0 / 125.0
    table = ReferenceTable(traj, period)
    assert table.size * period > traj.duration
    for k in range(table.size):
        # a frame time on a step boundary belongs to the later step (the sample just after it)
        pos, vel, acc, ref = table.row(k * period + 1e-13)
        want = traj.reference(k * period + 1e-12)
        for name in ("pos", "vel", "acc", "jerk", "rotation", "body_rate", "body_acc", "thrust", "yaw"):
            np.testing.assert_allclose(getattr(ref, name), getattr(want, name), rtol=0, atol=1e-9, err_msg=name)
        np.testing.assert_allclose(np.concatenate([pos, vel, acc]), np.concatenate(traj.sample(k * period + 1e-12)[:3]),
                                   rtol=0, atol=1e-9)
    assert table.row(0.5 * period) is None and table.row(-period) is None and table.row(table.size * period) is None
