"""Decoding whole UDP datagrams of unsigned MAVLink 2 frames without pymavlink's byte-by-byte parser,
and packing unsigned MAVLink 2 frames without pymavlink's per-message header and CRC objects.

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
`encode_message(mav, msg)` gives the bytes `msg.pack(mav)` gives for an unsigned MAVLink 2
frame (zero-truncated payload, header with mav's sequence and ids, CRC with the CRC extra)
and leaves the message's buffer, header and CRC as pymavlink's pack leaves them; pymavlink
builds a header object, a bytearray and a CRC object per message, which costs more than the
payload itself. Signed links keep pymavlink's pack (the caller decides).
Must not: accept anything pymavlink would not.
"""

from __future__ import annotations

import operator
import struct

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["decode_datagram", "encode_message"]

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
    pick = operator.itemgetter(*orders) if len(orders) > 1 else (lambda t, o=orders[0]: [t[o]])
    return msgtype.unpacker, msgtype.unpacker.size, bytes((msgtype.crc_extra,)), pick, plan, strings


_DECODERS = {msg_id: _decoder(cls) for msg_id, cls in mavlink.mavlink_map.items()}


_MCRF4XX = getattr(mavlink, "mcrf4xx", None)  # pymavlink's own CRC-16/MCRF4XX (fastcrc) when installed


def _crc(buf: bytes, extra: bytes) -> int:
    """CRC-16/MCRF4XX of buf, then the message's CRC extra byte."""
    if _MCRF4XX is not None:
        return _MCRF4XX(extra, _MCRF4XX(buf, 0xFFFF))
    crc = mavlink.x25crc(buf)
    crc.accumulate(extra)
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
        unpacker, size, extra, pick, plan, strings = dec
        crc = data[end - 2] | (data[end - 1] << 8)
        if crc != (_MCRF4XX(extra, _MCRF4XX(data[i + 1:end - 2], 0xFFFF)) if _MCRF4XX is not None
                   else _crc(data[i + 1:end - 2], extra)):
            return None
        payload = data[i + _HEADER:end - 2]
        if len(payload) < size:
            payload = payload + bytes(size - len(payload))
        t = unpacker.unpack(payload if len(payload) == size else payload[:size])
        if plan is None:
            fields = pick(t)  # the unpacked tuple in field order (a C call, not a comprehension)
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


_HEADER_V2 = struct.Struct("<BBBBBBBHB")
_CRC_BYTES = struct.Struct("<H")


def _encoder(msgtype):
    """(payload packer, getter of the wire-order values (strings: pymavlink's raw bytes; None:
    the message has arrays, see `_values`), wire-order attribute names, array lengths, crc extra)."""
    types = dict(zip(msgtype.fieldnames, msgtype.fieldtypes))
    names = tuple(f"_{n}_raw" if types[n] == "char" else n for n in msgtype.ordered_fieldnames)
    lengths = tuple(msgtype.lengths)
    getter = operator.attrgetter(*names) if len(names) > 1 else None
    arrays = tuple((k, size) for k, size in reversed(tuple(enumerate(lengths))) if size != 1)  # last first
    return msgtype.unpacker.pack, getter, names, lengths, bytes((msgtype.crc_extra,)), arrays


_ENCODERS = {msg_id: _encoder(cls) for msg_id, cls in mavlink.mavlink_map.items()}


def _values(msg, names, lengths) -> list:
    values = []
    for name, size in zip(names, lengths):
        if size == 1:
            values.append(getattr(msg, name))
        else:
            values.extend(getattr(msg, name)[:size])
    return values


def _wire_values(msg, getter, names, lengths, arrays):
    """The values in wire order, arrays spliced in (`_values`, with one C call for the attributes)."""
    if getter is None:
        return _values(msg, names, lengths)
    values = getter(msg)
    if not arrays:
        return values
    values = list(values)
    for k, size in arrays:  # from the last array back, so that earlier indices stay valid
        values[k:k + 1] = values[k][:size]
    return values


def encode_message(mav, msg, keep: bool = True) -> bytes:
    """`msg.pack(mav)` for an unsigned MAVLink 2 link (module docstring): the frame's bytes;
    the caller advances `mav.seq` as after pymavlink's pack. Messages pymavlink would pack
    differently (no CRC module, signing on) go through `msg.pack(mav)`. keep False: the
    message's buffer, header and CRC are left as they were (a sender that drops the message
    right after, as the simulated vehicle's telemetry: the same bytes, less work)."""
    if _MCRF4XX is None or mav.signing.sign_outgoing:
        return msg.pack(mav)
    msg_id = msg._header.msgId
    pack, getter, names, lengths, extra, arrays = _ENCODERS[msg_id]
    payload = pack(*_wire_values(msg, getter, names, lengths, arrays))
    payload = payload.rstrip(b"\x00") or payload[:1]  # MAVLink 2 drops trailing zeros, keeps one byte
    seq, mlen = mav.seq, len(payload)
    head = _HEADER_V2.pack(_STX_V2, mlen, 0, 0, seq, mav.srcSystem, mav.srcComponent, msg_id & 0xFFFF, msg_id >> 16)
    crc = _MCRF4XX(extra, _MCRF4XX(head[1:] + payload, 0xFFFF))
    buf = head + payload + _CRC_BYTES.pack(crc)
    if not keep:
        return buf
    msg._header = mavlink.MAVLink_header(msg_id, 0, 0, mlen, seq, mav.srcSystem, mav.srcComponent)
    msg._payload, msg._crc, msg._msgbuf = payload, crc, bytearray(buf)
    return buf
