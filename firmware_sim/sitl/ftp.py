"""MAVLink FTP server of the simulated vehicle (FILE_TRANSFER_PROTOCOL, PX4's mavlink_ftp).

Owns `FtpServer`: a read-only virtual file system answered over the MAVLink FTP protocol
(https://mavlink.io/en/services/ftp.html), so ground stations that probe it (MAVProxy's
ftp module, QGroundControl) get an answer at once instead of waiting for a time-out.
Served: ListDirectory, OpenFileRO, ReadFile, BurstReadFile, CalcFileCRC32,
TerminateSession, ResetSessions. Every other opcode is answered with a NAK: the write
operations (CreateFile, WriteFile, RemoveFile, CreateDirectory, RemoveDirectory,
OpenFileWO, TruncateFile, Rename) with FileProtected (the file system is read-only),
unknown opcodes with UnknownCommand; bad sessions, paths and offsets with InvalidSession,
FileNotFound and EOF, as PX4 does. A session's id is the one the opening request carries
(so MAVProxy, which checks it, and PX4-style clients, which take the reply's, both work);
a request repeated byte for byte (a client's retry) gets the same reply again.

The tree (contents built when a file is opened, so they are current):
  /                  the root: `etc/`, `fs/`
  /etc/version.txt   the flight software version this vehicle emulates
  /fs/params.txt     every parameter, "NAME<TAB>value" per line

Payload layout (251 bytes): seq_number u16, session u8, opcode u8, size u8, req_opcode u8,
burst_complete u8, padding u8, offset u32, data[239]. A reply carries seq + 1, the
request's session, ACK (128) or NAK (129), the request's opcode in req_opcode; a NAK's
data is the error code (and errno for FailErrno).
Must not: touch the real file system, step the vehicle, or send anything but replies.
"""

from __future__ import annotations

import struct
import zlib

__all__ = ["FtpServer", "OP", "ERR", "DATA_MAX"]

DATA_MAX = 239  # bytes of data per FTP payload
_HEADER = struct.Struct("<HBBBBBxI")  # seq, session, opcode, size, req_opcode, burst_complete, (pad), offset
_MAX_SESSIONS = 4

OP = {"None": 0, "TerminateSession": 1, "ResetSessions": 2, "ListDirectory": 3, "OpenFileRO": 4, "ReadFile": 5,
      "CreateFile": 6, "WriteFile": 7, "RemoveFile": 8, "CreateDirectory": 9, "RemoveDirectory": 10,
      "OpenFileWO": 11, "TruncateFile": 12, "Rename": 13, "CalcFileCRC32": 14, "BurstReadFile": 15,
      "ACK": 128, "NAK": 129}
ERR = {"None": 0, "Fail": 1, "FailErrno": 2, "InvalidDataSize": 3, "InvalidSession": 4, "NoSessionsAvailable": 5,
       "EOF": 6, "UnknownCommand": 7, "FileExists": 8, "FileProtected": 9, "FileNotFound": 10}
_WRITES = (OP["CreateFile"], OP["WriteFile"], OP["RemoveFile"], OP["CreateDirectory"], OP["RemoveDirectory"],
           OP["OpenFileWO"], OP["TruncateFile"], OP["Rename"])


class FtpServer:
    """The vehicle's MAVLink FTP server. files: {absolute path: callable -> bytes} (the
    contents, built at open); directories follow from the paths. `handle(payload)` takes a
    request payload (bytes) and returns the reply payloads (a list: one, or several for a
    burst read), each 251 bytes."""

    def __init__(self, files: dict):
        self.files = dict(files)
        self.sessions: dict[int, bytes] = {}
        self.counters = {"requests": 0, "acks": 0, "naks": 0, "repeats": 0}
        self._last: tuple[bytes, list[bytes]] | None = None

    # ------------------------------------------------------------------ tree
    def _listing(self, path: str) -> list[str] | None:
        """Entries of a directory ("F<name>\\t<size>" / "D<name>"), or None if there is none."""
        path = "/" + path.strip("/")
        prefix = path.rstrip("/") + "/"
        entries: dict[str, str] = {}
        found = path == "/"
        for name, content in self.files.items():
            if not name.startswith(prefix):
                continue
            found = True
            rest = name[len(prefix):]
            head, sep, _ = rest.partition("/")
            entries[head] = f"D{head}" if sep else f"F{head}\t{len(content())}"
        return [entries[k] for k in sorted(entries)] if found else None

    # ------------------------------------------------------------------ protocol
    def handle(self, payload: bytes) -> list[bytes]:
        payload = bytes(payload).ljust(_HEADER.size + DATA_MAX, b"\0")
        if self._last is not None and payload == self._last[0]:
            # A repeated request (the client's retry after a lost reply): the same reply
            # again, without doing it twice (an open would leak a session), as PX4 does.
            self.counters["repeats"] += 1
            return self._last[1]
        replies = self._handle(payload)
        self._last = (payload, replies)
        return replies

    def _handle(self, payload: bytes) -> list[bytes]:
        seq, session, opcode, size, _, _, offset = _HEADER.unpack_from(payload)
        data = payload[_HEADER.size:_HEADER.size + min(size, DATA_MAX)]
        self.counters["requests"] += 1

        def ack(body: bytes = b"", burst_complete: int = 0, at: int = offset) -> bytes:
            self.counters["acks"] += 1
            return _HEADER.pack((seq + 1) & 0xFFFF, session, OP["ACK"], len(body), opcode, burst_complete,
                                at) + body.ljust(DATA_MAX, b"\0")

        def nak(error: str) -> list[bytes]:
            self.counters["naks"] += 1
            return [_HEADER.pack((seq + 1) & 0xFFFF, session, OP["NAK"], 1, opcode, 0, offset)
                    + bytes([ERR[error]]).ljust(DATA_MAX, b"\0")]

        path = data.split(b"\0", 1)[0].decode(errors="replace")
        if opcode == OP["ListDirectory"]:
            entries = self._listing(path)
            if entries is None:
                return nak("FileNotFound")
            if offset >= len(entries):
                return nak("EOF")
            body = b""
            for entry in entries[offset:]:
                raw = entry.encode() + b"\0"
                if len(body) + len(raw) > DATA_MAX:
                    break
                body += raw
            return [ack(body)]
        if opcode == OP["OpenFileRO"]:
            key = "/" + path.strip("/")
            if key not in self.files:
                return nak("FileNotFound")
            if session not in self.sessions and len(self.sessions) >= _MAX_SESSIONS:
                return nak("NoSessionsAvailable")
            # The session id is the one the request carries (ArduPilot's rule, which MAVProxy
            # relies on; PX4's clients send 0 and use the id of the reply, the same one).
            self.sessions[session] = content = self.files[key]()
            return [ack(struct.pack("<I", len(content)))]
        if opcode in (OP["ReadFile"], OP["BurstReadFile"]):
            content = self.sessions.get(session)
            if content is None:
                return nak("InvalidSession")
            if offset >= len(content):
                return nak("EOF")
            if opcode == OP["ReadFile"]:
                return [ack(content[offset:offset + max(1, min(size or DATA_MAX, DATA_MAX))])]
            out = []
            for at in range(offset, len(content), DATA_MAX):
                out.append(ack(content[at:at + DATA_MAX], int(at + DATA_MAX >= len(content)), at))
            return out
        if opcode == OP["TerminateSession"]:
            if self.sessions.pop(session, None) is None:
                return nak("InvalidSession")
            return [ack()]
        if opcode == OP["ResetSessions"]:
            self.sessions.clear()
            return [ack()]
        if opcode == OP["CalcFileCRC32"]:
            key = "/" + path.strip("/")
            if key not in self.files:
                return nak("FileNotFound")
            return [ack(struct.pack("<I", zlib.crc32(self.files[key]()) & 0xFFFFFFFF))]
        if opcode in _WRITES:
            return nak("FileProtected")
        return nak("UnknownCommand")
