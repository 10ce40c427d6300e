"""Decoding whole UDP datagrams of unsigned MAVLink 2 frames without pymavlink's byte-by-byte parser.

Owns `decode_datagram(data)`: the pymavlink message objects of a datagram that consists only
of well-formed, unsigned MAVLink 2 frames of known message ids (each frame's header, length,
CRC with the message's CRC extra, zero-truncated payload), built as pymavlink's own
`MAVLink.decode` builds them (the same field order, arrays, strings, header, buffer), so
everything downstream (the tlog, `get_srcSystem`, the vehicle state) sees the same objects.
pymavlink's `parse_buffer` walks the buffer one byte at a time through its state machine,
which costs more than the rest of a lockstep frame's handling; a datagram is the natural unit
on UDP, and a vehicle's frame comes as one datagram.

Anything else (MAVLink 1, a signed frame, garbage, a bad CRC or length, an unknown id) returns
None and the caller hands the datagram to pymavlink unchanged, so malformed input is counted
and reported exactly as before. Used by both ends: the flight loop (`controller.link`) and the
simulated vehicle (`sitl.mavlink_link`). tests/firmware_sim/test_fly_fastpaths.py compares the two.
Must not: accept anything pymavlink would not.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["decode_datagram"]

_STX_V2 = 0xFD
_HEADER = 10


def _decoder(msgtype):
    """(unpacker, size, crc extra, field order, array plan, has strings) of one message class,
    as MAVLink.decode reads it."""
    lengths, orders = msgtype.lengths, msgtype.orders
    plan = None
    if sum(lengths) != len(lengths):  # arrays: (start index in the unpacked tuple, length) per field
        plan = [(sum(lengths[:o]), lengths[o]) for o in orders]
    strings = any(c in msgtype.unpacker.format for c in "sc")
    return msgtype.unpacker, msgtype.unpacker.size, msgtype.crc_extra, tuple(orders), plan, strings


_DECODERS = {msg_id: _decoder(cls) for msg_id, cls in mavlink.mavlink_map.items()}


_MCRF4XX = getattr(mavlink, "mcrf4xx", None)  # pymavlink's own CRC-16/MCRF4XX (fastcrc) when installed


def _crc(buf: bytes, extra: int) -> int:
    if _MCRF4XX is not None:
        return _MCRF4XX(bytes((extra,)), _MCRF4XX(buf, 0xFFFF))
    crc = mavlink.x25crc(buf)
    crc.accumulate(bytes((extra,)))
    return crc.crc


def decode_datagram(data: bytes):
    """The messages of `data` (list), or None if pymavlink must parse it (module docstring)."""
    out = []
    i, n = 0, len(data)
    while i < n:
        if n - i < _HEADER + 2 or data[i] != _STX_V2 or data[i + 2] != 0:  # not v2, or signed / unknown flags
            return None
        mlen = data[i + 1]
        end = i + _HEADER + mlen + 2
        if end > n:
            return None
        msg_id = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        dec = _DECODERS.get(msg_id)
        if dec is None:
            return None
        unpacker, size, extra, orders, plan, strings = dec
        crc = data[end - 2] | (data[end - 1] << 8)
        if crc != _crc(data[i + 1:end - 2], extra):
            return None
        payload = data[i + _HEADER:end - 2]
        if len(payload) < size:
            payload = payload + bytes(size - len(payload))
        t = unpacker.unpack(payload[:size])
        if plan is None:
            fields = [t[o] for o in orders]
        else:
            fields = [t[tip] if (size_ == 1 or isinstance(t[tip], bytes)) else list(t[tip:tip + size_])
                      for tip, size_ in plan]
        if strings:
            fields = [f.rstrip(b"\x00") if isinstance(f, bytes) else f for f in fields]
        try:
            m = mavlink.mavlink_map[msg_id](*fields)
        except Exception:  # as MAVLink.decode: pymavlink decides
            return None
        msgbuf = bytearray(data[i:end])
        m._signed = False
        m._msgbuf = msgbuf
        m._payload = msgbuf[6:-2]
        m._crc = crc
        m._header = mavlink.MAVLink_header(msg_id, 0, data[i + 3], mlen, data[i + 4], data[i + 5], data[i + 6])
        out.append(m)
        i = end
    return out
