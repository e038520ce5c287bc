"""host.link.fastcodec gives protocol.codec's bytes and frames, and its errors, on any input.

The reference is protocol.codec itself (which the golden vectors pin); every comparison is
outcome against outcome: the same bytes, or the same ProtocolError code and message.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from host.link import fastcodec
from protocol import codec

GOLDEN = json.loads((Path(__file__).parents[1] / "golden" / "frames.json").read_text())["frames"]
NAMES = sorted(codec.BY_NAME)
_TYPE_RANGE = {"B": (0, 255), "b": (-128, 127), "H": (0, 65535), "h": (-32768, 32767)}
_TYPE_RANGE["I"] = (0, 0xFFFFFFFF)


def _outcome(fn: Any, *args: Any, **kw: Any) -> tuple[str, Any]:
    """('ok', value) or ('error', (code, message)) for a codec call."""
    try:
        return "ok", fn(*args, **kw)
    except codec.ProtocolError as exc:
        return "error", (exc.code, str(exc), exc.seq, exc.value)
    except Exception as exc:  # a TypeError etc. must match too
        return "raise", type(exc).__name__


def _frame_key(out: tuple[str, Any]) -> tuple[Any, ...]:
    kind, v = out
    if kind != "ok":
        return out
    # repr: NaN equals NaN, and an int differs from a float of the same value
    return kind, v.msg, v.type_id, v.seq, v.t_ms, v.raw, repr(v.fields)


@pytest.mark.parametrize("vector", GOLDEN, ids=[v["msg"] for v in GOLDEN])
def test_golden_vectors_encode_and_decode_alike(vector: dict[str, Any]) -> None:
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in vector["fields"].items()}
    wire = fastcodec.encode_frame(vector["msg"], vector["seq"], vector["t_ms"], fields, raw=True)
    assert wire.hex() == vector["wire_hex"]
    for raw in (False, True):
        fast = _frame_key(_outcome(fastcodec.decode_frame, wire[:-1], raw=raw))
        ref = _frame_key(_outcome(codec.decode_frame, wire[:-1], raw=raw))
        assert fast == ref and fast[0] == "ok"
        # and what decodes physically encodes back to the same bytes
    phys = codec.decode_frame(wire[:-1]).fields
    assert fastcodec.encode_frame(
        vector["msg"], vector["seq"], vector["t_ms"], phys
    ) == codec.encode_frame(vector["msg"], vector["seq"], vector["t_ms"], phys)


def _raw_element(code: str) -> st.SearchStrategy[Any]:
    if code == "f":
        return st.floats(width=32) | st.integers(-5, 5)
    lo, hi = _TYPE_RANGE[code]
    odd = st.floats(lo - 2, hi + 2) | st.booleans() | st.just(float("nan"))
    return st.integers(lo, hi) | st.integers(lo - 3, hi + 3) | odd


def _phys_element(f: codec.Field) -> st.SearchStrategy[Any]:
    lo = -1e6 if f.lo is None else f.lo
    hi = 1e6 if f.hi is None else f.hi
    near = st.floats(min_value=lo - abs(lo) * 0.01 - 1, max_value=hi + abs(hi) * 0.01 + 1)
    anything = st.floats(allow_nan=True, allow_infinity=True)
    ints = st.integers(int(lo) - 2, int(hi) + 2)
    return near | ints | anything | st.booleans()


@st.composite
def _fields(draw: Any, raw: bool) -> tuple[str, dict[str, Any]]:
    name = draw(st.sampled_from(NAMES))
    out: dict[str, Any] = {}
    for f in codec.BY_NAME[name].fields:
        elem = _raw_element(f.code) if raw else _phys_element(f)
        count = f.count if draw(st.integers(0, 30)) else draw(st.integers(0, f.count + 1))
        vals = tuple(draw(elem) for _ in range(count))
        if f.count == 1 and count == 1:
            out[f.name] = vals[0]
        elif count or f.count > 1:
            out[f.name] = vals if draw(st.booleans()) else list(vals)
    if draw(st.integers(0, 20)) == 0:
        out["not_a_field"] = 1
    return name, out


_SETTINGS = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@_SETTINGS
@given(_fields(raw=True), st.booleans(), st.integers(0, 2**32 + 5), st.integers(0, 2**33))
def test_raw_encoding_matches_the_shared_codec(
    msg: tuple[str, dict[str, Any]], check: bool, seq: int, t_ms: int
) -> None:
    name, fields = msg
    fast = _outcome(fastcodec.encode_frame, name, seq, t_ms, fields, raw=True, check=check)
    assert fast == _outcome(codec.encode_frame, name, seq, t_ms, fields, raw=True, check=check)


@_SETTINGS
@given(_fields(raw=False), st.booleans(), st.integers(0, 65535))
def test_physical_encoding_matches_the_shared_codec(
    msg: tuple[str, dict[str, Any]], check: bool, seq: int
) -> None:
    name, fields = msg
    fast = _outcome(fastcodec.encode_frame, name, seq, 7, fields, check=check)
    assert fast == _outcome(codec.encode_frame, name, seq, 7, fields, check=check)
    fast_p = _outcome(fastcodec.encode_payload, name, seq, 7, fields, check=check)
    assert fast_p == _outcome(codec.encode_payload, name, seq, 7, fields, check=check)


@st.composite
def _damaged(draw: Any) -> bytes:
    vector = draw(st.sampled_from(GOLDEN))
    wire = bytearray(bytes.fromhex(vector["wire_hex"])[:-1])
    payload = bytearray(codec._cobs.decode(bytes(wire)))
    how = draw(st.integers(0, 5))
    if how == 0:  # a flipped byte in the decoded frame, checksum fixed or not
        i = draw(st.integers(0, len(payload) - 1))
        payload[i] ^= draw(st.integers(1, 255))
        if draw(st.booleans()):
            codec.seal(payload, len(payload))
        return bytes(codec._cobs.encode(bytes(payload)))
    if how == 1:  # truncated or extended, resealed
        n = draw(st.integers(0, len(payload) + 4))
        payload = (payload + bytearray(4))[:n]
        if n >= 2:
            codec.seal(payload, n)
        return bytes(codec._cobs.encode(bytes(payload)))
    if how == 2:  # raw bytes on the line
        return draw(st.binary(max_size=codec.MAX_ENCODED + 3).filter(lambda b: 0 not in b))
    if how == 3:  # a wrong version or type with a good checksum
        payload[draw(st.integers(0, 1))] = draw(st.integers(0, 255))
        codec.seal(payload, len(payload))
        return bytes(codec._cobs.encode(bytes(payload)))
    return bytes(wire)


@_SETTINGS
@given(_damaged(), st.booleans())
def test_decoding_matches_the_shared_codec(data: bytes, raw: bool) -> None:
    fast = _frame_key(_outcome(fastcodec.decode_frame, data, raw=raw))
    assert fast == _frame_key(_outcome(codec.decode_frame, data, raw=raw))


def test_the_frame_decoder_takes_the_fast_decoder() -> None:
    wires = [bytes.fromhex(v["wire_hex"]) for v in GOLDEN]
    stream = b"junk\x00" + b"".join(wires) + b"\x01\x02"
    fast = codec.FrameDecoder(decode=fastcodec.decode_frame).feed(stream)
    ref = codec.FrameDecoder().feed(stream)
    assert len(fast) == len(ref) == len(wires) + 1
    for a, b in zip(fast, ref, strict=True):
        if isinstance(b, codec.ProtocolError):
            assert isinstance(a, codec.ProtocolError) and (a.code, str(a)) == (b.code, str(b))
        else:
            assert _frame_key(("ok", a)) == _frame_key(("ok", b))


def test_a_stream_frame_round_trips_at_wire_resolution() -> None:
    fields = {
        "session": 0xBEEF,
        "meas_age": (3, 255),
        "meas": (1.2345, -0.6789),
        "valid": 3,
        "setpoint": (math.pi / 2, 0.0),
        "ff": (0.0, 0.0),
    }
    wire = fastcodec.encode_frame("STREAM", 9, 1000, fields)
    assert wire == codec.encode_frame("STREAM", 9, 1000, fields)
    back = fastcodec.decode_frame(wire[:-1]).fields
    assert back["meas"] == pytest.approx((1.2345, -0.6789), abs=0.5e-4)
    assert back["setpoint"][0] == pytest.approx(math.pi / 2, abs=0.5e-4)
