"""Golden byte vectors for every message, checked against independent references.

The CRC is checked with ``binascii.crc_hqx`` (CRC-CCITT, init 0xFFFF) and the
framing with the PyPI ``cobs`` package, neither of which the codec uses for
that purpose.
"""

import binascii
import json
import math
import struct
from pathlib import Path

import pytest
from cobs import cobs as ref_cobs

from protocol import codec, table

GOLDEN = json.loads((Path(__file__).parents[1] / "golden" / "frames.json").read_text())
VECTORS = GOLDEN["frames"]


def _fields(v):
    return {k: tuple(x) if isinstance(x, list) else x for k, x in v["fields"].items()}


def test_every_message_type_has_a_golden_vector():
    assert {v["msg"] for v in VECTORS} == {m[1] for m in table.MESSAGES}
    assert {v["direction"] for v in VECTORS} == {"HB", "BH"}


@pytest.mark.parametrize("v", VECTORS, ids=lambda v: v["msg"])
def test_encode_gives_exactly_the_golden_bytes(v):
    wire = codec.encode_frame(v["msg"], v["seq"], v["t_ms"], _fields(v), raw=True)
    assert wire.hex() == v["wire_hex"]


@pytest.mark.parametrize("v", VECTORS, ids=lambda v: v["msg"])
def test_golden_bytes_decode_to_exactly_the_fields(v):
    wire = bytes.fromhex(v["wire_hex"])
    assert wire[-1] == 0 and 0 not in wire[:-1]
    frame = codec.decode_frame(wire[:-1], raw=True)
    assert (frame.msg, frame.seq, frame.t_ms) == (v["msg"], v["seq"], v["t_ms"])
    expected = _fields(v)
    for k, x in frame.fields.items():
        if isinstance(x, float) or (isinstance(x, tuple) and x and isinstance(x[0], float)):
            assert x == pytest.approx(expected[k], rel=1e-6)  # float32 rounding
        else:
            assert x == expected[k]


@pytest.mark.parametrize("v", VECTORS, ids=lambda v: v["msg"])
def test_golden_bytes_against_independent_references(v):
    payload = ref_cobs.decode(bytes.fromhex(v["wire_hex"])[:-1])
    body, crc = payload[:-2], struct.unpack("<H", payload[-2:])[0]
    assert binascii.crc_hqx(body, 0xFFFF) == crc
    version, type_id, seq, t_ms = struct.unpack_from("<BBHI", body)
    m = codec.BY_NAME[v["msg"]]
    assert (version, type_id, seq, t_ms) == (table.PROTOCOL_VERSION, m.type_id, v["seq"], v["t_ms"])
    assert len(payload) == m.size <= table.MAX_FRAME


def test_crc16_published_check_value():
    # CRC-16/CCITT-FALSE check value from the CRC catalogue (Williams/Cook): 0x29B1.
    assert codec.crc16(b"123456789", 9) == 0x29B1


def test_fnv1a_published_vectors():
    # From the FNV reference (isthe.com/chongo/tech/comp/fnv): "" and "a", "foobar".
    assert codec.fnv1a32(b"") == 0x811C9DC5
    assert codec.fnv1a32(b"a") == 0xE40C292C
    assert codec.fnv1a32(b"foobar") == 0xBF9CF968


def test_physical_units_round_trip_at_wire_resolution():
    fields = {
        "session": 7,
        "meas_age": (0, 0),
        "meas": (1.0, -0.5),
        "valid": 3,
        "setpoint": (math.pi / 2, math.pi / 4),
        "ff": (0, 0),
    }
    frame = codec.decode_frame(codec.encode_frame("STREAM", 1, 2, fields)[:-1])
    for got, want in zip(frame.fields["setpoint"], fields["setpoint"], strict=True):
        assert abs(got - want) <= 0.5e-4
    raw = codec.decode_frame(codec.encode_frame("STREAM", 1, 2, fields)[:-1], raw=True)
    assert raw.fields["setpoint"] == (15708, 7854)


def test_encoder_refuses_out_of_range_and_non_finite_by_field_name():
    with pytest.raises(codec.ProtocolError, match=r"STREAM setpoint\[1\] = 4: out of range"):
        codec.encode_frame(
            "STREAM",
            1,
            0,
            {
                "session": 7,
                "meas_age": (0, 0),
                "meas": (0, 0),
                "valid": 0,
                "setpoint": (0, 4.0),
                "ff": (0, 0),
            },
        )
    cfg = dict(_fields(next(v for v in VECTORS if v["msg"] == "CONFIG")))
    cfg["kp"] = (float("nan"), 1.0)
    with pytest.raises(codec.ProtocolError, match=r"kp\[0\] = nan: not a finite number") as exc:
        codec.encode_frame("CONFIG", 1, 0, cfg, raw=True)
    assert exc.value.code == "NOT_FINITE" and exc.value.field == codec.field_index("CONFIG", "kp")
    # but the wire can carry them, for testing the board's own refusal
    wire = codec.encode_frame("CONFIG", 1, 0, cfg, raw=True, check=False)
    assert math.isnan(codec.decode_frame(wire[:-1], raw=True).fields["kp"][0])


def test_missing_and_unknown_fields_are_named():
    with pytest.raises(codec.ProtocolError, match="field token missing"):
        codec.encode_frame("PING", 1, 0, {})
    with pytest.raises(codec.ProtocolError, match="PING has no field tokn"):
        codec.encode_frame("PING", 1, 0, {"token": 1, "tokn": 2})
    with pytest.raises(codec.ProtocolError, match="unknown message 'PONGG'"):
        codec.encode_frame("PONGG", 1, 0, {})


@pytest.mark.parametrize(
    "mutate, code",
    [
        (lambda p: p[:-1], "BAD_CHECKSUM"),
        (lambda p: p[:5], "TOO_SHORT"),
        (lambda p: bytes([3]) + p[1:], "BAD_VERSION"),
        (lambda p: p[:1] + bytes([0x7E]) + p[2:], "UNKNOWN_TYPE"),
        (lambda p: p + b"\x01\x02", "BAD_LENGTH"),
    ],
)
def test_malformed_frames_raise_the_named_protocol_error(mutate, code):
    payload = bytearray(mutate(codec.encode_payload("PING", 9, 0, {"token": 5})))
    if code != "BAD_CHECKSUM" and len(payload) >= codec.OVERHEAD:
        codec.seal(payload, len(payload))  # a valid checksum, so the next check is reached
    with pytest.raises(codec.ProtocolError) as exc:
        codec.decode_frame(ref_cobs.encode(bytes(payload)))
    assert exc.value.code == code
    assert isinstance(exc.value, ValueError)


def test_frame_error_matches_decode_payload():
    good = codec.encode_payload("STATUS", 1, 2, {"session": 9})
    assert codec.frame_error(good, len(good)) == 0
    bad = bytearray(good)
    bad[4] ^= 1
    assert codec.ERROR_NAMES[codec.frame_error(bad, len(bad))] == "BAD_CHECKSUM"


def test_all_frames_fit_the_fixed_cobs_overhead():
    # Below 254 decoded bytes COBS adds exactly one byte, so the board can
    # preallocate exact-size buffers.
    for m in codec.MESSAGES.values():
        assert m.size < 254
        assert len(ref_cobs.encode(b"\x00" * m.size)) == m.size + 1
