"""The controller's MAVLink link to a vehicle (pymavlink), and its telemetry log.

Owns `parse_connection` (MAVSDK-style URLs such as `udpin://127.0.0.1:14540`,
`udpout://127.0.0.1:14580`, `tcp://host:5760`, `serial:///dev/ttyUSB0:57600`, and pymavlink's
own `udpin:host:port` / device paths), `VehicleLink` (receive without blocking the control
loop, send, write every message in both directions to a `.tlog`) and `TlogWriter`.
Must not: decide anything about the flight (that is `fly` and `phase_machine`), import torch.

The .tlog is the format QGroundControl and MAVProxy write and `pymavlink.mavutil` reads back:
for each message a big-endian uint64 of the wall-clock time in microseconds since the Unix
epoch, followed by the message's bytes exactly as on the wire.
"""

from __future__ import annotations

import errno
import os
import re
import select
import struct
import time

os.environ.setdefault("MAVLINK20", "1")  # pymavlink speaks MAVLink 2 only with this set before its first use

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from firmware_sim.mavlink_datagram import decode_datagram, encode_message  # noqa: E402
from uav.errors import InputError  # noqa: E402

__all__ = ["parse_connection", "VehicleLink", "TlogWriter", "mavlink"]

MAV_COMP_ID_ONBOARD_COMPUTER = 191
_LOCAL = "127.0.0.1"  # a URL without a host listens on (or sends to) loopback only
_URL = re.compile(r"^(udpin|udpout|udp|tcp|tcpin|serial)://(.*)$")


def parse_connection(url: str) -> tuple[str, int]:
    """A connection URL -> (pymavlink device string, baud rate). InputError on anything else.

    udpin://host:port (listen; MAVSDK's udp:// and udpin:// mean the same; no host: 127.0.0.1,
    only loopback peers reach it; 0.0.0.0 listens on every interface), udpout://host:port
    (send to), tcp://host:port, tcpin://host:port, serial:///dev/X[:baud] (default 57600),
    a device path /dev/X[:baud], or pymavlink's forms udpin:/udpout:/tcp:host:port.
    """
    text = str(url).strip()
    if not text:
        raise InputError("--connect needs a connection URL, e.g. udpin://127.0.0.1:14540")
    m = _URL.match(text)
    if m:
        scheme, rest = m.group(1), m.group(2)
        if scheme == "serial":
            return _serial(rest, text)
        host, port = _host_port(rest, text)
        if scheme == "udp":
            scheme = "udpin"
        return f"{scheme}:{host or _LOCAL}:{port}", 57600
    for prefix in ("udpin:", "udpout:", "tcp:", "tcpin:", "udp:"):
        if text.startswith(prefix):
            host, port = _host_port(text[len(prefix):], text)
            return f"{'udpin' if prefix == 'udp:' else prefix[:-1]}:{host or _LOCAL}:{port}", 57600
    if text.startswith("/dev/") or text.startswith("COM"):
        return _serial(text, text)
    raise InputError(f"cannot read connection {text!r}: use udpin://HOST:PORT, udpout://HOST:PORT, tcp://HOST:PORT "
                     f"or serial:///dev/DEVICE:BAUD")


def _host_port(rest: str, text: str) -> tuple[str, int]:
    host, sep, port = rest.rpartition(":")
    if not sep:
        raise InputError(f"connection {text!r} needs HOST:PORT")
    try:
        p = int(port)
    except ValueError:
        raise InputError(f"connection {text!r}: port {port!r} is not a number") from None
    if not 1 <= p <= 65535:
        raise InputError(f"connection {text!r}: port {p} outside 1..65535")
    return host, p


def _serial(rest: str, text: str) -> tuple[str, int]:
    device, baud = rest, 57600
    head, sep, tail = rest.rpartition(":")
    if sep and tail.isdigit():
        device, baud = head, int(tail)
    if not device or baud <= 0:
        raise InputError(f"serial connection {text!r} needs a device (and a positive baud rate)")
    return device, baud


class TlogWriter:
    """Append MAVLink messages with a wall-clock stamp to a .tlog file (module docstring)."""

    def __init__(self, path):
        self.path = str(path)
        self._f = open(self.path, "wb")
        self.messages = 0

    def write(self, msg, wall_time: float | None = None) -> None:
        buf = msg.get_msgbuf()
        if not buf:
            return
        usec = int((time.time() if wall_time is None else wall_time) * 1e6)
        self._f.write(struct.pack(">Q", usec) + bytes(buf))
        self.messages += 1

    def write_many(self, msgs, wall_time: float) -> None:
        """`write` of each message, all with the same stamp, as one file write."""
        stamp = struct.pack(">Q", int(wall_time * 1e6))
        chunks = [stamp + bytes(buf) for buf in (m.get_msgbuf() for m in msgs) if buf]
        self._f.write(b"".join(chunks))
        self.messages += len(chunks)

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


class VehicleLink:
    """One MAVLink connection to a vehicle.

    url: see `parse_connection`; source_system / source_component: our identity (an onboard
    computer, 191, by default); tlog: path of the telemetry log or None; signing_key: 32 bytes
    to sign everything sent and accept only messages signed with it (unsigned or wrongly
    signed ones are dropped and counted in `rx_bad`), or None. The vehicle is the
    first peer whose HEARTBEAT names a real autopilot (not a GCS, not MAV_AUTOPILOT_INVALID);
    `target_system` / `target_component` are then set.
    """

    def __init__(self, url: str, source_system: int = 245, source_component: int = MAV_COMP_ID_ONBOARD_COMPUTER,
                 tlog=None, signing_key: bytes | None = None):
        device, baud = parse_connection(url)
        self.url, self.device = url, device
        try:
            self.conn = mavutil.mavlink_connection(device, baud=baud, source_system=source_system,
                                                   source_component=source_component, dialect="common",
                                                   autoreconnect=device.startswith("tcp:"), udp_timeout=5)
        except OSError as exc:
            raise InputError(f"cannot open {url}: {exc.strerror or exc}") from None
        except Exception as exc:  # pymavlink raises assorted errors for bad devices
            raise InputError(f"cannot open {url}: {exc}") from None
        self.mav = self.conn.mav
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True)
        self.tlog = TlogWriter(tlog) if tlog else None
        self.target_system: int | None = None
        self.target_component: int | None = None
        self.rx_messages = 0
        self.tx_messages = 0
        self.rx_bad = 0
        self.last_rx_wall: float | None = None
        self.sent_at = 0.0

    # ------------------------------------------------------------------ receiving
    def wait_readable(self, timeout: float) -> None:
        fd = getattr(self.conn, "fd", None)
        if fd is None or timeout <= 0:
            if timeout > 0:
                time.sleep(min(timeout, 0.001))
            return
        try:
            select.select([fd], [], [], timeout)
        except (OSError, ValueError):
            pass

    def receive(self, limit: int = 512) -> list:
        """Every message waiting now (at most about `limit`), from any peer; bad data is counted."""
        out = []
        if isinstance(self.conn, mavutil.mavudp):
            parsed = self._receive_udp(limit)
        else:
            parsed = []
            for _ in range(limit):
                try:
                    msg = self.conn.recv_msg()
                except (OSError, ConnectionError):
                    break
                if msg is None:
                    break
                parsed.append(msg)
        if not parsed:
            return out
        out = [msg for msg in parsed if msg.get_type() != "BAD_DATA"]
        self.rx_bad += len(parsed) - len(out)
        if self.tlog is not None and out:
            self.tlog.write_many(out, time.time())  # what came in together is stamped together (one read)
        if out:
            self.rx_messages += len(out)
            self.last_rx_wall = time.monotonic()
        return out

    def _receive_udp(self, limit: int) -> list:
        """UDP: one recvfrom per datagram and all its messages parsed at once, instead of
        mavutil's recv_msg (a recvfrom per message, and its bookkeeping, which nothing here
        reads). The peer is remembered as mavutil.mavudp.recv does, so replies still go to it. A
        datagram of unsigned MAVLink 2 frames is decoded whole (`firmware_sim.mavlink_datagram`),
        anything else by pymavlink's parser."""
        conn, parsed = self.conn, []
        while len(parsed) < limit:
            try:
                data, addr = conn.port.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # ICMP port unreachable from an earlier send
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue
                break
            if conn.udp_server:
                conn.clients.add(addr)
                conn.clients_last_alive[addr] = time.time()
            elif conn.broadcast:
                conn.last_address = addr
            if conn.first_byte and data:
                conn.auto_mavlink_version(data)  # as recv_msg: answer a MAVLink 1 vehicle in MAVLink 1
            fast = None
            if conn.mav.signing.secret_key is None and conn.mav.buf_len() == 0:
                fast = decode_datagram(data)  # None: pymavlink parses it (firmware_sim.mavlink_datagram)
            if fast is not None:
                parsed.extend(fast)
                continue
            try:
                parsed.extend(conn.mav.parse_buffer(data) or ())
            except Exception:  # pymavlink raises on a few malformed inputs even when robust
                self.rx_bad += 1
        return parsed

    def is_vehicle(self, msg) -> bool:
        """A HEARTBEAT from an autopilot (the first one fixes the target ids)."""
        if msg.get_type() != "HEARTBEAT":
            return False
        if msg.type == mavlink.MAV_TYPE_GCS or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
            return False
        sys_id, comp_id = msg.get_srcSystem(), msg.get_srcComponent()
        if self.target_system is None:
            self.target_system, self.target_component = sys_id, comp_id
        return sys_id == self.target_system

    def from_vehicle(self, msg) -> bool:
        return self.target_system is not None and msg.get_srcSystem() == self.target_system

    # ------------------------------------------------------------------ sending
    def send(self, msg) -> None:
        """Send a message object (built with `mavlink.MAVLink_*_message`) and log it."""
        mav = self.mav
        try:
            if mav.send_callback is None:  # msg.pack's bytes (pymavlink's own pack when signing), as MAVLink.send
                buf = encode_message(mav, msg)
                self.conn.write(buf)
                mav.seq = (mav.seq + 1) % 256
                mav.total_packets_sent += 1
                mav.total_bytes_sent += len(buf)
            else:
                mav.send(msg)
        except OSError:
            return
        self.sent_at = time.perf_counter()  # the moment the datagram left (loop latency ends here)
        self.tx_messages += 1
        if self.tlog is not None:
            self.tlog.write(msg)

    def command_long(self, command: int, *params) -> None:
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        self.send(mavlink.MAVLink_command_long_message(self.target_system or 1, self.target_component or 1,
                                                       command, 0, *p))

    def close(self) -> None:
        try:
            self.conn.close()
        finally:
            if self.tlog is not None:
                self.tlog.close()
