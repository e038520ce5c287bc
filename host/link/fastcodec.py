"""The host's codec: ``protocol.codec`` precompiled per message, the same bytes in a few µs.

``protocol.codec`` is shared with the board, so it stays in the Python subset
MicroPython runs and walks the table field by field for every frame. The host
sends and receives a STREAM and a TELEMETRY every tick, so here each message
gets, once at import, one ``struct.Struct`` for its whole frame (header,
payload, checksum) and a generated function per direction that converts and
range-checks every element inline; the checksum is ``binascii.crc_hqx``
(CRC-16/CCITT-FALSE with init 0xFFFF) and COBS the C extension.

Only the accepting path is fast. Anything the fast path does not accept
outright (a missing field, a value out of range, a bad checksum, an unusual
type) is handed to ``protocol.codec``, which gives the answer, error or not,
so both codecs agree on every input; ``tests/protocol/test_fastcodec.py`` checks that
against the golden vectors and random frames.

    wire = encode_frame("STREAM", seq, t_ms, {"meas": (0.1, 0.2), "valid": 3, ...})
    frame = decode_frame(wire[:-1])       # a protocol.codec.Frame
    decoder = codec.FrameDecoder(decode=decode_frame)
"""

from __future__ import annotations

import binascii
import struct
from collections.abc import Callable, Mapping
from typing import Any

from protocol import codec

try:  # the same choice protocol.codec makes
    from cobs import cobs as _cobs
except ImportError:  # pragma: no cover - the C extension is a host dependency
    from protocol import cobs as _cobs  # type: ignore[no-redef]

_TYPE_RANGE = {
    "B": (0, 0xFF),
    "b": (-0x80, 0x7F),
    "H": (0, 0xFFFF),
    "h": (-0x8000, 0x7FFF),
    "I": (0, 0xFFFFFFFF),
}

Encoder = Callable[[Mapping[str, Any], int, int], bytes | None]
Decoder = Callable[[tuple[Any, ...]], codec.Frame]


def _bounds(f: codec.Field, check: bool) -> tuple[Any, Any]:
    """(lo, hi) a wire value must lie in to be accepted here, None where open."""
    lo, hi = codec.wire_limits(f) if check else (None, None)
    if f.code == "f":
        return lo, hi
    t_lo, t_hi = _TYPE_RANGE[f.code]
    return (t_lo if lo is None else max(lo, t_lo)), (t_hi if hi is None else min(hi, t_hi))


def _element(f: codec.Field, src: str, dst: str, raw: bool, check: bool) -> list[str]:
    """Source lines that set ``dst`` to the wire value of ``src``, or return None."""
    lines = []
    if f.code == "f":
        # a float field: protocol.codec packs float(v) (raw: v as given)
        lines.append("%s = %s" % (dst, src) if raw else "%s = float(%s)" % (dst, src))
    elif raw or f.scale == 1:
        # as given: struct packs an int (or a bool) as protocol.codec does, and refuses a
        # float, which then goes the slow way (protocol.codec takes 3.0, refuses 2.5)
        lines.append("%s = %s" % (dst, src))
    else:
        # protocol.codec's int(round(v / scale)); NaN and inf raise and go the slow way,
        # and so does a round() that gives no int (struct refuses to pack it)
        lines.append("%s = round(%s / %r)" % (dst, src, f.scale))
    lo, hi = _bounds(f, check)
    if lo is not None and hi is not None:
        lines.append("if not (%r <= %s <= %r): return None" % (lo, dst, hi))
    elif lo is not None:
        lines.append("if not (%r <= %s): return None" % (lo, dst))
    elif hi is not None:
        lines.append("if not (%s <= %r): return None" % (dst, hi))
    # NaN fails every comparison and inf every finite bound: both go the slow way
    return lines


def _make_encoder(m: codec.Message, raw: bool, check: bool) -> Encoder:
    st = struct.Struct(codec.HEADER_FMT + m.fmt[1:])
    body = ["def encode(fields, seq, t_ms):"]
    body.append("    if len(fields) != %d: return None" % len(m.fields))
    wires = []
    for fi, f in enumerate(m.fields):
        body.append("    v%d = fields[%r]" % (fi, f.name))
        if f.count > 1:
            body.append("    if len(v%d) != %d: return None" % (fi, f.count))
            srcs = ["v%d[%d]" % (fi, e) for e in range(f.count)]
        else:
            srcs = ["v%d" % fi]
        for e, src in enumerate(srcs):
            dst = "w%d_%d" % (fi, e)
            body += ["    " + line for line in _element(f, src, dst, raw, check)]
            wires.append(dst)
    body.append(
        "    b = pack(%d, %d, seq & 0xFFFF, t_ms & 0xFFFFFFFF%s)"
        % (codec.VERSION, m.type_id, "".join(", " + w for w in wires))
    )
    body.append("    return b + crc(b, 0xFFFF).to_bytes(2, 'little')")
    env: dict[str, Any] = {"pack": st.pack, "crc": binascii.crc_hqx}
    exec("\n".join(body), env)
    fn: Encoder = env["encode"]
    return fn


def _make_decoder(m: codec.Message, raw: bool) -> Decoder:
    items = []
    i = 4  # after version, type, seq, t_ms
    for f in m.fields:
        scaled = not raw and f.scale != 1 and f.code != "f"
        elems = [
            "v[%d] * %r" % (i + e, f.scale) if scaled else "v[%d]" % (i + e) for e in range(f.count)
        ]
        i += f.count
        value = "(%s,)" % ", ".join(elems) if f.count > 1 else elems[0]
        items.append("%r: %s" % (f.name, value))
    src = "def decode(v):\n    return Frame(%r, %d, v[2], v[3], {%s}, %r)" % (
        m.name,
        m.type_id,
        ", ".join(items),
        raw,
    )
    env: dict[str, Any] = {"Frame": codec.Frame}
    exec(src, env)
    fn: Decoder = env["decode"]
    return fn


class _Plan:
    """One message, precompiled."""

    def __init__(self, m: codec.Message) -> None:
        self.msg = m
        self.size = m.size
        self.frame = struct.Struct(codec.HEADER_FMT + m.fmt[1:] + "H")  # checksum included
        self.encoders = {
            (raw, check): _make_encoder(m, raw, check)
            for raw in (False, True)
            for check in (False, True)
        }
        self.encode = self.encoders[(False, True)]  # the usual call: physical, checked
        self.decode = _make_decoder(m, False)
        self.decode_raw = _make_decoder(m, True)


# by name and by type id (str and int keys never collide)
_PLANS: dict[str | int, _Plan] = {}
for _m in codec.BY_NAME.values():
    _PLANS[_m.name] = _PLANS[_m.type_id] = _Plan(_m)
_OVERHEAD = codec.OVERHEAD
_MAX_ENCODED = codec.MAX_ENCODED
_VERSION = codec.VERSION
_crc = binascii.crc_hqx
_cobs_encode = _cobs.encode
_cobs_decode = _cobs.decode


def _fast_payload(
    name_or_id: str | int, seq: int, t_ms: int, fields: Any, raw: bool, check: bool
) -> bytes | None:
    plan = _PLANS.get(name_or_id)
    if plan is None or fields is None:
        return None
    enc = plan.encode if (not raw and check) else plan.encoders[(bool(raw), bool(check))]
    try:
        return enc(fields, seq, t_ms)
    except (KeyError, TypeError, ValueError, OverflowError, struct.error):
        return None


def encode_payload(
    name_or_id: str | int,
    seq: int,
    t_ms: int,
    fields: Mapping[str, Any] | None = None,
    raw: bool = False,
    check: bool = True,
) -> bytes:
    """``protocol.codec.encode_payload``, precompiled: the same bytes or the same error."""
    out = _fast_payload(name_or_id, seq, t_ms, fields, raw, check)
    if out is None:  # protocol.codec says what is wrong (or packs what it accepts)
        out = codec.encode_payload(name_or_id, seq, t_ms, fields, raw, check)
    return out


def encode_frame(
    name_or_id: str | int,
    seq: int,
    t_ms: int,
    fields: Mapping[str, Any] | None = None,
    raw: bool = False,
    check: bool = True,
) -> bytes:
    """``protocol.codec.encode_frame``, precompiled: COBS-encoded, with the 0x00 delimiter."""
    plan = _PLANS.get(name_or_id)
    out = None
    if plan is not None and fields is not None:  # _fast_payload inline: this is the hot path
        enc = plan.encode if (not raw and check) else plan.encoders[(bool(raw), bool(check))]
        try:
            out = enc(fields, seq, t_ms)
        except (KeyError, TypeError, ValueError, OverflowError, struct.error):
            out = None
    if out is None:
        out = codec.encode_payload(name_or_id, seq, t_ms, fields, raw, check)
    return _cobs_encode(out) + b"\x00"


def decode_payload(data: bytes, raw: bool = False) -> codec.Frame:
    """``protocol.codec.decode_payload``, precompiled: the same Frame or the same error."""
    n = len(data)
    if n >= _OVERHEAD and data[0] == _VERSION:
        plan = _PLANS.get(data[1])
        if plan is not None and plan.size == n:
            v = plan.frame.unpack(data)
            if v[-1] == _crc(data[: n - 2], 0xFFFF):
                return plan.decode_raw(v) if raw else plan.decode(v)
    return codec.decode_payload(data, raw)  # says what is wrong with it


def decode_frame(data: bytes, raw: bool = False) -> codec.Frame:
    """``protocol.codec.decode_frame``, precompiled: one COBS frame without its 0x00."""
    if len(data) <= _MAX_ENCODED:
        try:
            p = _cobs_decode(data)
        except Exception:  # the C and pure COBS raise their own DecodeError
            return codec.decode_frame(data, raw)  # BAD_COBS, worded as the codec words it
        n = len(p)
        if n >= _OVERHEAD and p[0] == _VERSION:
            plan = _PLANS.get(p[1])
            if plan is not None and plan.size == n:
                v = plan.frame.unpack(p)
                if v[-1] == _crc(p[: n - 2], 0xFFFF):
                    return plan.decode_raw(v) if raw else plan.decode(v)
        return codec.decode_payload(p, raw)
    return codec.decode_frame(data, raw)  # TOO_LONG
