"""MAVLink 2 transports of the simulated vehicle: UDP on loopback and a serial pseudo-terminal.

Owns `UdpLink` and `PtyLink`, each with its own pymavlink `MAVLink` instance (sequence
numbers, parser, optional message signing) and its own counters. Every received datagram
(UDP) or read chunk (pty) is parsed on its own with pymavlink's robust parser, so garbage,
bad CRCs, truncated packets and unknown message ids are counted and skipped and can never
swallow the next packet. With a signing key, outgoing messages are signed and incoming
ones must be signed with the same key (RADIO_STATUS excepted, as the MAVLink signing
guide allows); unsigned and wrongly signed messages are dropped and counted.

Network rule: UDP links bind to and send to 127.0.0.1 only (PX4 SITL convention: the
vehicle sends to port 14540 for an offboard API and 14550 for a ground station, and
learns the address of whoever talks to it). Any other address raises InputError
(so do a bad port, a busy port, a bad baud rate or signing key).
Must not: interpret messages (that is `server.py`).
"""

from __future__ import annotations

import errno
import os
import socket
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from firmware_sim.mavlink_datagram import decode_datagram, encode_message
from firmware_sim.signing import signing_key_from_text
from uav.errors import InputError

__all__ = ["UdpLink", "PtyLink", "LinkCounters", "signing_key_from_text", "LOOPBACK"]

LOOPBACK = "127.0.0.1"
_MAX_PEERS = 8
_DATAGRAM_BYTES = 1400  # batch several messages per UDP datagram up to this size
_SIGNING_EPOCH = 1420070400  # 2015-01-01, MAVLink signing timestamps count 10 us from here
_ALWAYS_UNSIGNED_OK = {mavlink.MAVLINK_MSG_ID_RADIO_STATUS}


@dataclass
class LinkCounters:
    """What a link saw. rx_* count messages/packets, not bytes, except rx_bytes/tx_bytes."""

    rx_bytes: int = 0
    rx_datagrams: int = 0
    rx_messages: int = 0
    rx_bad_crc: int = 0
    rx_bad_data: int = 0
    rx_unknown_id: int = 0
    rx_unsigned_rejected: int = 0
    rx_bad_signature: int = 0
    rx_foreign_address: int = 0
    tx_messages: int = 0
    tx_bytes: int = 0
    tx_dropped: int = 0
    tx_errors: int = 0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


class _Link:
    """Common part: a pymavlink MAVLink object used as packer and per-packet parser."""

    kind = "link"

    def __init__(self, name: str, system_id: int, component_id: int, signing_key: bytes | None = None,
                 link_id: int = 0):
        self.name = name
        self.mav = mavlink.MAVLink(None, system_id, component_id)
        self.mav.robust_parsing = True
        self.counters = LinkCounters()
        self.signing = signing_key is not None
        if signing_key is not None:
            if len(signing_key) != 32:
                raise InputError("signing key must be 32 bytes")
            sg = self.mav.signing
            sg.secret_key = signing_key
            sg.sign_outgoing = True
            sg.link_id = link_id & 0xFF
            sg.timestamp = int((max(time.time(), _SIGNING_EPOCH) - _SIGNING_EPOCH) * 100_000)
            sg.allow_unsigned_callback = lambda _mav, msg_id: msg_id in _ALWAYS_UNSIGNED_OK

    def pack(self, msg) -> bytes:
        buf = encode_message(self.mav, msg, keep=False)  # msg.pack's bytes (pymavlink's own pack when signing)
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def _parse(self, data: bytes) -> list:
        """Parse one chunk on a fresh parser state; count and drop everything bad."""
        c = self.counters
        c.rx_bytes += len(data)
        if not self.signing:  # well-formed unsigned MAVLink 2 datagrams: decoded whole, same messages
            fast = decode_datagram(data)
            if fast is not None:
                c.rx_messages += len(fast)
                return fast
        mav = self.mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False
        try:
            parsed = mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises on a few malformed inputs even when robust
            c.rx_bad_data += 1
            return []
        good = []
        for msg in parsed:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                reason = getattr(msg, "reason", "")
                if "signature" in reason:
                    raw = bytes(msg.get_msgbuf() if hasattr(msg, "get_msgbuf") else b"")
                    signed = len(raw) > 2 and raw[0] == mavlink.PROTOCOL_MARKER_V2 and raw[2] & 0x01
                    if signed:
                        c.rx_bad_signature += 1
                    else:
                        c.rx_unsigned_rejected += 1
                elif "CRC" in reason:
                    c.rx_bad_crc += 1
                else:
                    c.rx_bad_data += 1
            elif kind == "UNKNOWN" or kind.startswith("UNKNOWN_"):
                c.rx_unknown_id += 1
            else:
                good.append(msg)
        if mav.buf_len() > 0:  # a truncated packet at the end of the chunk
            c.rx_bad_data += 1
        c.rx_messages += len(good)
        return good


class UdpLink(_Link):
    """A UDP MAVLink endpoint on 127.0.0.1:local_port that sends to 127.0.0.1:remote_port
    and to every loopback peer that sent it a valid message (up to 8)."""

    kind = "udp"

    def __init__(self, name: str, local_port: int, remote_port: int, system_id: int, component_id: int,
                 signing_key: bytes | None = None, link_id: int = 0, host: str = LOOPBACK):
        if host != LOOPBACK:
            raise InputError(f"the simulated vehicle only uses loopback ({LOOPBACK}), not {host!r}")
        for label, port in (("local", local_port), ("remote", remote_port)):
            if not (isinstance(port, int) and 0 <= port <= 65535):
                raise InputError(f"{label} UDP port must be in 0..65535, got {port!r}")
        super().__init__(name, system_id, component_id, signing_key, link_id)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            self.sock.bind((LOOPBACK, local_port))
        except OSError as exc:
            self.sock.close()
            raise InputError(f"cannot bind UDP {LOOPBACK}:{local_port} for the {name} link: {exc.strerror}") from None
        self.sock.setblocking(False)
        self.local_port = self.sock.getsockname()[1]
        self.remote = (LOOPBACK, remote_port) if remote_port else None
        self.peers: list[tuple] = []

    def fileno(self) -> int:
        return self.sock.fileno()

    def targets(self) -> list[tuple]:
        out = [self.remote] if self.remote is not None else []
        out += [p for p in self.peers if p != self.remote]
        return out

    def receive(self, max_datagrams: int = 256) -> list[tuple]:
        """Read what is waiting (non-blocking): [(message, peer address), ...]."""
        out = []
        for _ in range(max_datagrams):
            try:
                data, addr = self.sock.recvfrom(65535)
            except BlockingIOError:
                break
            except OSError as exc:  # ICMP port unreachable from a previous send, etc.
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue
                break
            self.counters.rx_datagrams += 1
            if addr[0] != LOOPBACK:
                self.counters.rx_foreign_address += 1
                continue
            msgs = self._parse(data)
            if msgs and addr not in self.peers and addr != self.remote:
                self.peers.append(addr)
                del self.peers[:-_MAX_PEERS]
            out.extend((m, addr) for m in msgs)
        return out

    def send(self, msg, to: tuple | None = None) -> None:
        """Send to one peer, or (to=None) to the remote port and every known peer."""
        buf = self.pack(msg)
        for addr in ([to] if to is not None else self.targets()):
            try:
                self.sock.sendto(buf, addr)
                self.counters.tx_messages += 1
                self.counters.tx_bytes += len(buf)
            except BlockingIOError:
                self.counters.tx_dropped += 1
            except OSError:
                self.counters.tx_errors += 1

    def send_many(self, msgs, to: tuple | None = None) -> None:
        """Send several messages packed into as few datagrams as fit in 1400 bytes (as PX4
        does): one wake-up of the receiver instead of one per message."""
        chunks, current = [], b""
        for msg in msgs:
            buf = self.pack(msg)
            if current and len(current) + len(buf) > _DATAGRAM_BYTES:
                chunks.append(current)
                current = b""
            current += buf
        if current:
            chunks.append(current)
        n = len(msgs)
        for addr in ([to] if to is not None else self.targets()):
            for chunk in chunks:
                try:
                    self.sock.sendto(chunk, addr)
                    self.counters.tx_bytes += len(chunk)
                except BlockingIOError:
                    self.counters.tx_dropped += 1
                except OSError:
                    self.counters.tx_errors += 1
            self.counters.tx_messages += n

    def close(self) -> None:
        self.sock.close()


class PtyLink(_Link):
    """MAVLink over a serial pseudo-terminal, as the UART of the ARM board.

    The vehicle keeps the master side; clients open `slave_path` (e.g. pymavlink
    'serial:/dev/pts/5:57600' or MAVSDK 'serial:///dev/pts/5:57600'). A pty has no real
    baud rate, so the link enforces one: at most baud / 10 bytes per second leave the
    vehicle (8N1), the rest is dropped and counted in tx_dropped, as on a saturated radio.
    """

    kind = "pty"
    _BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600, 1000000, 1500000, 2000000, 3000000)

    def __init__(self, name: str, baud: int, system_id: int, component_id: int,
                 signing_key: bytes | None = None, link_id: int = 0, clock=time.monotonic):
        if baud not in self._BAUDS:
            raise InputError(f"unsupported baud rate {baud!r}; choose one of {self._BAUDS}")
        super().__init__(name, system_id, component_id, signing_key, link_id)
        import termios
        import tty

        self.master, self._slave_fd = os.openpty()
        self.slave_path = os.ttyname(self._slave_fd)
        tty.setraw(self._slave_fd)
        attrs = termios.tcgetattr(self._slave_fd)
        speed = getattr(termios, f"B{baud}")
        attrs[4] = attrs[5] = speed
        termios.tcsetattr(self._slave_fd, termios.TCSANOW, attrs)
        os.set_blocking(self.master, False)
        self.baud = baud
        self._bytes_per_s = baud / 10.0
        self._budget = self._bytes_per_s * 0.1
        self._clock = clock
        self._last = clock()

    def fileno(self) -> int:
        return self.master

    def receive(self, max_chunks: int = 64) -> list[tuple]:
        out = []
        for _ in range(max_chunks):
            try:
                data = os.read(self.master, 4096)
            except BlockingIOError:
                break
            except OSError:
                break
            if not data:
                break
            self.counters.rx_datagrams += 1
            # A byte stream: keep the parser state across reads (unlike UDP datagrams).
            out.extend((m, None) for m in self._parse_stream(data))
        return out

    def _parse_stream(self, data: bytes) -> list:
        mav = self.mav
        c = self.counters
        c.rx_bytes += len(data)
        good = []
        try:
            parsed = mav.parse_buffer(data) or []
        except Exception:
            c.rx_bad_data += 1
            return []
        for msg in parsed:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                reason = getattr(msg, "reason", "")
                if "signature" in reason:
                    c.rx_unsigned_rejected += 1
                elif "CRC" in reason:
                    c.rx_bad_crc += 1
                else:
                    c.rx_bad_data += 1
            elif kind == "UNKNOWN" or kind.startswith("UNKNOWN_"):
                c.rx_unknown_id += 1
            else:
                good.append(msg)
        c.rx_messages += len(good)
        return good

    def send(self, msg, to=None, essential: bool = False) -> None:
        buf = self.pack(msg)
        now = self._clock()
        self._budget = min(self._bytes_per_s * 0.1, self._budget + (now - self._last) * self._bytes_per_s)
        self._last = now
        if self._budget < len(buf) and not essential:
            self.counters.tx_dropped += 1
            return
        self._budget -= len(buf)
        try:
            os.write(self.master, buf)
            self.counters.tx_messages += 1
            self.counters.tx_bytes += len(buf)
        except BlockingIOError:
            self.counters.tx_dropped += 1
        except OSError:
            self.counters.tx_errors += 1

    def send_many(self, msgs, to=None, essential: bool = False) -> None:
        for msg in msgs:
            self.send(msg, essential=essential or msg.get_type() == "HEARTBEAT")

    def close(self) -> None:
        for fd in (self.master, self._slave_fd):
            try:
                os.close(fd)
            except OSError:
                pass
