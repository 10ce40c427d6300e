"""The .ef16 bundle: round trip, byte layout of docs/bundle-format.md, and every corruption
rejected with a one-line InputError."""

import json
import struct
import zlib

import numpy as np
import pytest

from export.bundle import MAGIC, PREAMBLE, decode, encode, read_bundle, write_bundle
from export.golden import GoldenModel
from uav.errors import InputError

from export_testnets import planner_inputs


def _parts(data: bytes):
    magic, version, h_n, h_crc, p_crc, p_n = PREAMBLE.unpack_from(data)
    header = json.loads(data[32:32 + h_n])
    offset = header["payload_offset"]
    return header, data[offset:]


def _rebuild(header: dict, payload: bytes, version: int = 1, magic: bytes = MAGIC, fix_offset: bool = True) -> bytes:
    """Write a file from a (modified) header and payload with correct checksums."""
    for _ in range(3):
        text = json.dumps(header).encode()
        offset = -(-(32 + len(text)) // 64) * 64
        if not fix_offset or header["payload_offset"] == offset:
            break
        header["payload_offset"] = offset
    pre = struct.pack("<8sIIIIQ", magic, version, len(text), zlib.crc32(text), zlib.crc32(payload), len(payload))
    return pre + text + b"\0" * (offset - 32 - len(text)) + payload


def test_round_trip_is_exact(planner_bundle, tmp_path):
    path = write_bundle(planner_bundle, tmp_path / "p.ef16")
    back = read_bundle(path)
    assert back.layers == planner_bundle.layers and back.values == planner_bundle.values
    assert back.inputs == planner_bundle.inputs and back.outputs == planner_bundle.outputs
    for k, t in planner_bundle.tensors.items():
        assert back.tensors[k].dtype == t.dtype and np.array_equal(back.tensors[k], t)
        assert back.tensor_frac[k] == planner_bundle.tensor_frac[k]
    feeds = planner_inputs(20, seed=3)
    a = GoldenModel(planner_bundle).predict(feeds)["q"]
    assert np.array_equal(GoldenModel(back).predict(feeds)["q"], a)
    assert encode(back) == path.read_bytes()  # deterministic bytes


def test_byte_layout_matches_the_spec(tracker_bundle):
    data = encode(tracker_bundle)
    magic, version, h_n, h_crc, p_crc, p_n = PREAMBLE.unpack_from(data)
    assert data[:8] == b"EF16BNDL" and version == 1
    assert zlib.crc32(data[32:32 + h_n]) == h_crc
    header = json.loads(data[32:32 + h_n].decode("utf-8"))
    off = header["payload_offset"]
    assert off % 64 == 0 and off == -(-(32 + h_n) // 64) * 64 and len(data) == off + p_n
    assert zlib.crc32(data[off:]) == p_crc
    for t in header["tensors"]:
        raw = data[off + t["offset"]: off + t["offset"] + t["nbytes"]]
        assert t["offset"] % 16 == 0 and zlib.crc32(raw) == t["crc32"]
        arr = np.frombuffer(raw, dtype="<i2" if t["dtype"] == "int16" else "<i4").reshape(t["shape"])
        assert np.array_equal(arr, tracker_bundle.tensors[t["name"]])
    assert zlib.crc32(b"123456789") == 0xCBF43926  # the CRC the spec names


def _mutations(data: bytes):
    header, payload = _parts(data)
    yield "truncated", data[:20], "truncated"
    yield "truncated payload", data[:-1], "truncated"
    yield "truncated header", data[:40], "truncated"
    yield "empty", b"", "truncated"
    yield "extra bytes", data + b"\0", "unexpected bytes"
    yield "bad magic", b"EF16BNDX" + data[8:], "bad magic"
    yield "version", data[:8] + struct.pack("<I", 2) + data[12:], "version"
    flip = bytearray(data)
    flip[40] ^= 0x01
    yield "header bit flip", bytes(flip), "header checksum"
    flip = bytearray(data)
    flip[-3] ^= 0x80
    yield "payload bit flip", bytes(flip), "payload checksum"
    t0 = header["tensors"][0]
    bad = bytearray(payload)
    bad[t0["offset"]] ^= 0x01  # with the payload CRC recomputed, the tensor CRC must catch it
    yield "tensor bit flip", _rebuild(json.loads(json.dumps(header)), bytes(bad)), "checksum mismatch"

    def edited(fn):
        h = json.loads(json.dumps(header))
        fn(h)
        return _rebuild(h, payload)

    yield "format", edited(lambda h: h.update(format="other")), "format"
    yield "header version", edited(lambda h: h.update(version=3)), "version"
    yield "rounding", edited(lambda h: h["arithmetic"].update(rounding="half_even")), "arithmetic"
    yield "missing field", edited(lambda h: h.pop("layers")), "lacks required field"
    yield "tensor shape", edited(lambda h: h["tensors"][0].update(shape=[1, 2])), "nbytes"
    yield "tensor past end", edited(lambda h: h["tensors"][-1].update(offset=h["tensors"][-1]["offset"] + 16)), \
        "past the end"
    yield "overlap", edited(lambda h: h["tensors"][1].update(offset=h["tensors"][0]["offset"])), \
        "checksum mismatch|overlap"
    yield "dtype", edited(lambda h: h["tensors"][0].update(dtype="float32")), "dtype"
    yield "unknown op", edited(lambda h: h["layers"][0].update(op="softmax")), "unknown op"
    yield "shift range", edited(lambda h: h["layers"][0].update(shift=99)), "shift"
    yield "frac mismatch", edited(lambda h: h["values"][h["layers"][0]["output"]].update(frac_bits=3)), "frac_bits"
    yield "value shape", edited(lambda h: h["values"][h["layers"][0]["output"]].update(shape=[7])), "does not map"
    yield "dangling input", edited(lambda h: h["layers"][1].update(inputs=["nowhere"])), "reads"
    yield "activation", edited(lambda h: h["layers"][0].update(activation="tanh")), "activation"
    yield "leaky shift", edited(lambda h: h["layers"][-1].update(leaky_shift=0)), "leaky_shift"
    yield "scale length", edited(lambda h: h["outputs"][0].update(scale=[1.0])), "scale"
    text_bad = _rebuild(json.loads(json.dumps(header)), payload)
    h_n = PREAMBLE.unpack_from(text_bad)[2]
    garbled = bytearray(text_bad)
    garbled[32] = ord("[")  # not an object any more; fix the header CRC so only JSON parsing can fail
    garbled[16:20] = struct.pack("<I", zlib.crc32(bytes(garbled[32:32 + h_n])))
    yield "not json", bytes(garbled), "JSON"
    pad = bytearray(data)
    h_n = PREAMBLE.unpack_from(data)[2]
    if 32 + h_n < header["payload_offset"]:
        pad[32 + h_n] = 1
        yield "padding", bytes(pad), "padding"


def test_every_corruption_is_rejected_with_one_line(tracker_bundle, tmp_path):
    data = encode(tracker_bundle)
    seen = 0
    for label, bad, match in _mutations(data):
        with pytest.raises(InputError, match=match) as info:
            decode(bad, source="x.ef16")
        msg = str(info.value)
        assert "\n" not in msg and msg.startswith("x.ef16: "), (label, msg)
        seen += 1
    assert seen >= 25
    p = tmp_path / "t.ef16"
    p.write_bytes(data[:100])
    with pytest.raises(InputError, match="truncated"):
        read_bundle(p)
    with pytest.raises(InputError, match="does not exist"):
        read_bundle(tmp_path / "missing.ef16")


def test_writer_refuses_an_invalid_program(tracker_bundle):
    import copy

    b = copy.deepcopy(tracker_bundle)
    b.layers[0]["shift"] = b.layers[0]["shift"] + 1  # frac_bits no longer adds up
    with pytest.raises(InputError, match="frac_bits"):
        encode(b)


def test_non_zero_alignment_padding_is_rejected(planner_bundle):
    data = encode(planner_bundle)
    header, payload = _parts(data)
    t0 = min(header["tensors"], key=lambda t: t["offset"])
    end = t0["offset"] + t0["nbytes"]
    assert end % 16, "the first planner tensor should need alignment padding"
    bad = bytearray(payload)
    bad[end] = 7
    with pytest.raises(InputError, match="non-zero bytes between tensors"):
        decode(_rebuild(json.loads(json.dumps(header)), bytes(bad)))
