"""Frame codec derived from ``protocol.table``; runs unchanged under CPython and MicroPython.

A frame on the wire is ``COBS(header + payload + crc16) + b"\\x00"``. The
header is version, type, seq, sender time; the payload is the message's
fields packed little-endian in table order; the checksum is CRC-16/CCITT-FALSE
over header and payload, little-endian.

    >>> wire = encode_frame("PING", seq=1, t_ms=0, fields={"token": 7})
    >>> decode_frame(wire[:-1]).fields
    {'token': 7}

On the host, values are physical (rad, %, ms: ``wire * scale``); ``raw=True``
gives and takes wire integers, which is what the board works in. The board's
allocation-free path uses ``frame_error``, ``offset`` and the ``get_*``/
``put_*`` helpers on its own preallocated buffers.
"""

import struct
from collections import namedtuple

from protocol import table

try:  # the C extension on the host, our pure-Python copy on the board
    from cobs import cobs as _cobs
except ImportError:
    from protocol import cobs as _cobs

VERSION = table.PROTOCOL_VERSION
HEADER_FMT = "<" + "".join(h[1] for h in table.HEADER)
HEADER_SIZE = struct.calcsize(HEADER_FMT)
CRC_SIZE = 2
OVERHEAD = HEADER_SIZE + CRC_SIZE
MAX_FRAME = table.MAX_FRAME
MAX_ENCODED = MAX_FRAME + 1  # COBS adds exactly one byte below 254

ERROR_NAMES = {}
ERROR_CODES = {}
for _code, _name, _doc in table.ERRORS:
    ERROR_NAMES[_code] = _name
    ERROR_CODES[_name] = _code
STATE_NAMES = {}
STATE_CODES = {}
for _code, _name, _doc in table.STATES:
    STATE_NAMES[_code] = _name
    STATE_CODES[_name] = _code
FAULT_BITS = {}
for _bit, _name, _doc in table.FAULTS:
    FAULT_BITS[_name] = _bit
# Fault classes (table.FAULT_CLASSES): the class of each fault, and each class's mask.
FAULT_CLASS = {}
CLASS_MASKS = {}
for _code, _cname, _members, _doc in table.FAULT_CLASSES:
    CLASS_MASKS[_cname] = 0
    for _name in _members:
        FAULT_CLASS[_name] = _cname
        CLASS_MASKS[_cname] |= FAULT_BITS[_name]
HARDWARE_FAULTS = CLASS_MASKS["HARDWARE"]
CAPABILITY_BITS = {}
for _bit, _name, _doc in table.CAPABILITIES:
    CAPABILITY_BITS[_name] = _bit
ACTUATOR_KINDS = {}
ACTUATOR_NAMES = {}
for _code, _name, _doc in table.ACTUATORS:
    ACTUATOR_KINDS[_name] = _code
    ACTUATOR_NAMES[_code] = _name
CONTROLLER_KINDS = {}
for _code, _name, _doc in table.CONTROLLERS:
    CONTROLLER_KINDS[_name] = _code
SENTINELS = {}
for _value, _name, _doc in table.SENTINELS:
    SENTINELS[_name] = _value
NO_CHANNEL = SENTINELS["NO_CHANNEL"]
NO_FIELD = SENTINELS["NO_FIELD"]
NO_PRESSURE = SENTINELS["NO_PRESSURE"]

# The codes frame_error returns, as names once (it runs for every received frame).
_E_TOO_SHORT = ERROR_CODES["TOO_SHORT"]
_E_BAD_CHECKSUM = ERROR_CODES["BAD_CHECKSUM"]
_E_BAD_VERSION = ERROR_CODES["BAD_VERSION"]
_E_UNKNOWN_TYPE = ERROR_CODES["UNKNOWN_TYPE"]
_E_BAD_LENGTH = ERROR_CODES["BAD_LENGTH"]


def fault_names(mask):
    """Names of the fault bits set in ``mask``."""
    return [name for bit, name, _doc in table.FAULTS if mask & bit]


class ProtocolError(ValueError):
    """A frame that cannot be used; ``code`` is an ERRORS name, the message says why."""

    def __init__(self, code, message, msg=None, seq=None, field=NO_FIELD, element=0, value=0.0):
        ValueError.__init__(self, message)
        self.code = code
        self.msg = msg
        self.seq = seq
        self.field = field
        self.element = element
        self.value = value


# --- checksum ---------------------------------------------------------------


def _crc_table():
    t = [0] * 256
    for i in range(256):
        c = i << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) if c & 0x8000 else (c << 1)
        t[i] = c & 0xFFFF
    return tuple(t)


_CRC = _crc_table()


def crc16(buf, n, start=0):
    """CRC-16/CCITT-FALSE of ``buf[start:n]``; allocation-free (small ints only)."""
    crc = 0xFFFF
    t = _CRC
    for i in range(start, n):
        crc = ((crc << 8) & 0xFF00) ^ t[((crc >> 8) ^ buf[i]) & 0xFF]
    return crc


# --- layouts derived from the table ------------------------------------------

# A table field by name: ``f.hi`` instead of ``f[6]`` (a tuple still, in table order).
Field = namedtuple("Field", ("name", "code", "count", "unit", "scale", "lo", "hi", "doc"))


class Message:
    """One message type: id, name, direction, fields and the derived layout.

    ``fields`` are ``Field``s; ``index[name]`` is a field's position (what ERROR.field
    carries) and ``offsets[name]`` its byte offset in a decoded frame.
    """

    def __init__(self, type_id, name, direction, fields, doc):
        self.type_id = type_id
        self.name = name
        self.direction = direction
        self.fields = tuple(Field(*f) for f in fields)
        self.doc = doc
        fmt = "<"
        offsets = {}
        index = {}
        off = HEADER_SIZE
        for i, f in enumerate(self.fields):
            index[f.name] = i
            offsets[f.name] = off
            fmt += ("%d%s" % (f.count, f.code)) if f.count > 1 else f.code
            off += struct.calcsize("<" + f.code) * f.count
        self.fmt = fmt
        self.offsets = offsets
        self.index = index
        self.payload_size = off - HEADER_SIZE
        self.size = off + CRC_SIZE
        if self.size > MAX_FRAME:
            raise ValueError("message %s is %d bytes, above MAX_FRAME" % (name, self.size))


MESSAGES = {}
BY_NAME = {}
for _m in table.MESSAGES:
    _msg = Message(*_m)
    MESSAGES[_msg.type_id] = _msg
    BY_NAME[_msg.name] = _msg


def message(name_or_id):
    """The Message for a name or type id; ProtocolError UNKNOWN_TYPE otherwise."""
    m = BY_NAME.get(name_or_id) if isinstance(name_or_id, str) else MESSAGES.get(name_or_id)
    if m is None:
        raise ProtocolError("UNKNOWN_TYPE", "unknown message %r" % (name_or_id,))
    return m


def offset(name, field):
    """Byte offset of a field in a decoded frame (header included)."""
    return BY_NAME[name].offsets[field]


def field(name, field_name):
    """The ``Field`` of a message by names: ``field("STREAM", "meas").scale``."""
    m = BY_NAME[name]
    return m.fields[m.index[field_name]]


def field_index(name, field_name):
    """A field's position in its message: the ERROR.field value that names it."""
    return BY_NAME[name].index[field_name]


def header_trusted(code):
    """True if a frame refused with this frame_error code still has a checked header."""
    return code != _E_TOO_SHORT and code != _E_BAD_CHECKSUM


# --- the protocol hash ----------------------------------------------------------


def _num(v):
    # Canonical text for a table number, identical under single- and double-precision floats.
    if v is None:
        return "-"
    return str(int(round(v * 10000)))


def _layout_lines():
    # canonical_layout()'s lines: hashed one by one, so that the board never needs the
    # whole text (4.5 KB) in one free block of a fragmented heap
    parts = [
        "v%d j%d c%d max%d %s"
        % (VERSION, table.N_JOINTS, table.N_CHANNELS, MAX_FRAME, table.CHECKSUM),
        "hdr " + ",".join(h[0] + ":" + h[1] for h in table.HEADER),
    ]
    for group in (
        table.STATES,
        table.FAULTS,
        table.ERRORS,
        table.CAPABILITIES,
        table.ACTUATORS,
        table.CONTROLLERS,
        table.SENTINELS,
    ):
        parts.append(",".join("%d=%s" % (g[0], g[1]) for g in group))
    parts.append(
        "classes "
        + ";".join("%d=%s:%s" % (c[0], c[1], ",".join(c[2])) for c in table.FAULT_CLASSES)
    )
    parts.append("repl %d" % table.REPL_MAGIC)
    for t_id, name, direction, fields, _doc in table.MESSAGES:  # the table as it is now
        text = ";".join(
            "%s:%s:%d:%s:%s:%s:%s"
            % (f.name, f.code, f.count, f.unit, _num(f.scale), _num(f.lo), _num(f.hi))
            for f in (Field(*g) for g in fields)
        )
        parts.append("%d %s %s [%s]" % (t_id, name, direction, text))
    return parts


def canonical_layout():
    """The text that identifies the protocol: every layout fact, no doc string."""
    return "\n".join(_layout_lines())


def fnv1a32(data, h=0x811C9DC5):
    """32-bit FNV-1a of ``data`` (bytes), continued from ``h`` (a hash of what came before)."""
    for b in data:
        h = ((h ^ b) * 0x01000193) & 0xFFFFFFFF
    return h


_HASH = None


def protocol_hash():
    """The 32-bit hash of ``canonical_layout()``, exchanged in HELLO."""
    global _HASH
    if _HASH is None:
        h = 0x811C9DC5
        for i, line in enumerate(_layout_lines()):  # the hash of canonical_layout().encode()
            h = fnv1a32(line.encode(), fnv1a32(b"\n", h) if i else h)
        _HASH = h
    return _HASH


# --- frames ------------------------------------------------------------------


class Frame:
    """A decoded frame: message name, type id, seq, sender time and field values."""

    def __init__(self, msg, type_id, seq, t_ms, fields, raw=False):
        self.msg = msg
        self.type_id = type_id
        self.seq = seq
        self.t_ms = t_ms
        self.fields = fields
        self.raw = raw

    def __repr__(self):
        return "Frame(%s, seq=%d, t_ms=%d, %r)" % (self.msg, self.seq, self.t_ms, self.fields)

    def __eq__(self, other):
        return (
            isinstance(other, Frame)
            and self.type_id == other.type_id
            and self.seq == other.seq
            and self.t_ms == other.t_ms
            and self.fields == other.fields
        )


def _to_wire(f, v):
    scale = f.scale
    if f.code == "f":
        return float(v)
    if scale != 1:
        if v != v or v in (float("inf"), float("-inf")):
            raise ProtocolError("NOT_FINITE", "%s = %r: not a finite number" % (f.name, v))
        return int(round(v / scale))
    if isinstance(v, float):
        if v != v or v != int(v):
            raise ProtocolError("OUT_OF_RANGE", "%s = %r: expected an integer" % (f.name, v))
        return int(v)
    return v


def _from_wire(f, v):
    scale = f.scale
    if scale != 1 and f.code != "f":
        return v * scale
    return v


def wire_limits(f):
    """Wire-unit (lo, hi) of a field, or None where unbounded."""
    lo, hi, scale = f.lo, f.hi, f.scale
    if f.code == "f" or scale == 1:
        return lo, hi
    return (
        None if lo is None else int(round(lo / scale)),
        None if hi is None else int(round(hi / scale)),
    )


_TYPE_RANGE = {
    "B": (0, 255),
    "b": (-128, 127),
    "H": (0, 65535),
    "h": (-32768, 32767),
    "I": (0, 0xFFFFFFFF),
}


def check_fields(m, values, raw=True, seq=None):
    """Raise ProtocolError OUT_OF_RANGE / NOT_FINITE for the first bad element.

    ``values`` is a flat list of wire values (``raw``) in layout order.
    """
    i = 0
    for fi in range(len(m.fields)):
        f = m.fields[fi]
        lo, hi = wire_limits(f) if raw else (f.lo, f.hi)
        for e in range(f.count):
            v = values[i]
            i += 1
            # A float with a range must be finite; one without (ERROR.value) may carry NaN.
            if f.code == "f" and lo is not None and (v != v or v in (float("inf"), float("-inf"))):
                raise ProtocolError(
                    "NOT_FINITE",
                    "%s %s%s = %r: not a finite number" % (m.name, f.name, _idx(f, e), v),
                    m.name,
                    seq,
                    fi,
                    e,
                    v,
                )
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                pv = _from_wire(f, v) if raw else v
                plo = _from_wire(f, lo) if (raw and lo is not None) else lo
                phi = _from_wire(f, hi) if (raw and hi is not None) else hi
                raise ProtocolError(
                    "OUT_OF_RANGE",
                    (
                        "%s %s%s = %s: out of range, allowed %s to %s %s"
                        % (m.name, f.name, _idx(f, e), _fmt(pv), _fmt(plo), _fmt(phi), f.unit)
                    ).rstrip(),
                    m.name,
                    seq,
                    fi,
                    e,
                    pv,
                )


def _idx(f, e):
    return "[%d]" % e if f.count > 1 else ""


def _fmt(v):
    if v is None:
        return "-"
    if isinstance(v, float):
        return "%.6g" % v
    return str(v)


def _flatten(m, fields, raw):
    flat = []
    for f in m.fields:
        if f.name not in fields:
            raise ProtocolError("BAD_LENGTH", "%s: field %s missing" % (m.name, f.name), m.name)
        v = fields[f.name]
        vals = v if f.count > 1 else (v,)
        if len(vals) != f.count:
            raise ProtocolError(
                "BAD_LENGTH",
                "%s %s: expected %d values, got %d" % (m.name, f.name, f.count, len(vals)),
                m.name,
            )
        for x in vals:
            flat.append(x if raw else _to_wire(f, x))
    for k in fields:
        if k not in m.offsets:
            raise ProtocolError("BAD_LENGTH", "%s has no field %s" % (m.name, k), m.name)
    return flat


def encode_payload(name_or_id, seq, t_ms, fields=None, raw=False, check=True):
    """The decoded frame bytes (header + payload + checksum), not COBS-encoded."""
    m = message(name_or_id)
    flat = _flatten(m, fields or {}, raw)
    if check:
        check_fields(m, flat, raw=True, seq=seq)
    for f_i in range(len(flat)):
        code = _field_code(m, f_i)
        if code != "f":
            v = flat[f_i]
            lo, hi = _TYPE_RANGE[code]
            if v < lo or v > hi:
                raise ProtocolError(
                    "OUT_OF_RANGE", "%s: value %r does not fit type %s" % (m.name, v, code), m.name
                )
    buf = bytearray(m.size)
    struct.pack_into(HEADER_FMT, buf, 0, VERSION, m.type_id, seq & 0xFFFF, t_ms & 0xFFFFFFFF)
    struct.pack_into(m.fmt, buf, HEADER_SIZE, *flat)
    c = crc16(buf, m.size - CRC_SIZE)
    buf[m.size - 2] = c & 0xFF
    buf[m.size - 1] = c >> 8
    return bytes(buf)


def _field_code(m, flat_index):
    i = 0
    for f in m.fields:
        i += f.count
        if flat_index < i:
            return f.code
    return "B"


def encode_frame(name_or_id, seq, t_ms, fields=None, raw=False, check=True):
    """A complete wire frame: COBS-encoded, with the trailing 0x00 delimiter."""
    return _cobs.encode(encode_payload(name_or_id, seq, t_ms, fields, raw, check)) + b"\x00"


def frame_error(buf, n, crc=crc16):
    """0 if ``buf[:n]`` (decoded) is a well-formed frame, else an ERRORS code. Allocates nothing.

    ``crc`` computes the checksum: the board passes its viper twin (``device.wire``).
    """
    if n < OVERHEAD:
        return _E_TOO_SHORT
    c = buf[n - 2] | (buf[n - 1] << 8)
    if crc(buf, n - 2) != c:
        return _E_BAD_CHECKSUM
    if buf[0] != VERSION:
        return _E_BAD_VERSION
    m = MESSAGES.get(buf[1])
    if m is None:
        return _E_UNKNOWN_TYPE
    if m.size != n:
        return _E_BAD_LENGTH
    return 0


def _describe_error(code, buf, n):
    name = ERROR_NAMES[code]
    if code == _E_TOO_SHORT:
        return name, "frame of %d bytes is shorter than header + checksum (%d)" % (n, OVERHEAD)
    if code == _E_BAD_CHECKSUM:
        c = buf[n - 2] | (buf[n - 1] << 8)
        return name, "checksum mismatch: frame says 0x%04x, computed 0x%04x" % (
            c,
            crc16(buf, n - 2),
        )
    if code == _E_BAD_VERSION:
        return name, "protocol version %d, expected %d" % (buf[0], VERSION)
    if code == _E_UNKNOWN_TYPE:
        return name, "unknown message type 0x%02x" % buf[1]
    m = MESSAGES[buf[1]]
    return name, "%s frame of %d bytes, expected %d" % (m.name, n, m.size)


def decode_payload(data, raw=False):
    """Decode frame bytes (already COBS-decoded) into a Frame; ProtocolError if malformed."""
    n = len(data)
    code = frame_error(data, n)
    if code:
        name, text = _describe_error(code, data, n)
        seq = None
        if header_trusted(code):
            seq = data[2] | (data[3] << 8)
        # BAD_VERSION carries the sender's version as its value: the host reports it
        raise ProtocolError(name, text, None, seq, value=data[0] if code == _E_BAD_VERSION else 0.0)
    m = MESSAGES[data[1]]
    _v, _t, seq, t_ms = struct.unpack_from(HEADER_FMT, data, 0)
    flat = struct.unpack_from(m.fmt, data, HEADER_SIZE)
    fields = {}
    i = 0
    for f in m.fields:
        vals = flat[i : i + f.count]
        i += f.count
        if not raw:
            vals = tuple(_from_wire(f, v) for v in vals)
        fields[f.name] = vals if f.count > 1 else vals[0]
    return Frame(m.name, m.type_id, seq, t_ms, fields, raw)


def decode_frame(data, raw=False):
    """Decode one COBS-encoded frame (without its 0x00 delimiter)."""
    if len(data) > MAX_ENCODED:
        raise ProtocolError("TOO_LONG", "frame of %d bytes exceeds %d" % (len(data), MAX_ENCODED))
    try:
        payload = _cobs.decode(data)
    except Exception as exc:  # the C and pure COBS raise their own DecodeError
        raise ProtocolError("BAD_COBS", "invalid COBS: %s" % exc) from None
    return decode_payload(payload, raw)


def validate(frame):
    """Range/finiteness check of a decoded frame's fields (ProtocolError on the first bad one)."""
    m = BY_NAME[frame.msg]
    flat = []
    for f in m.fields:
        v = frame.fields[f.name]
        for x in v if f.count > 1 else (v,):
            flat.append(x)
    check_fields(m, flat, raw=frame.raw, seq=frame.seq)


class FrameDecoder:
    """Split a byte stream on 0x00 and decode each frame.

    ``feed`` returns Frames and ProtocolErrors in stream order. The buffer is
    bounded: more than MAX_ENCODED bytes without a delimiter is one TOO_LONG
    error, and everything up to the next 0x00 is dropped (resynchronisation).
    """

    def __init__(self, raw=False, decode=None):
        self.raw = raw
        self._decode = decode or decode_frame  # the host may hand in a faster, identical one
        self._buf = bytearray()
        self._overflow = False

    def reset(self):
        self._buf = bytearray()
        self._overflow = False

    def feed(self, data):
        out = []
        start = 0
        n = len(data)
        while start < n:
            z = data.find(b"\x00", start)
            end = n if z < 0 else z
            chunk = data[start:end]
            if not self._overflow:
                if len(self._buf) + len(chunk) > MAX_ENCODED:
                    self._overflow = True
                    self._buf = bytearray()
                    out.append(
                        ProtocolError(
                            "TOO_LONG", "more than %d bytes without a 0x00 delimiter" % MAX_ENCODED
                        )
                    )
                else:
                    self._buf += chunk
            if z < 0:
                break
            if self._overflow:
                self._overflow = False
            elif self._buf:
                try:
                    out.append(self._decode(bytes(self._buf), self.raw))
                except ProtocolError as exc:
                    out.append(exc)
            self._buf = bytearray()
            start = z + 1
        return out


# --- allocation-free field access for the board --------------------------------


def get_u8(buf, off):
    return buf[off]


def get_u16(buf, off):
    return buf[off] | (buf[off + 1] << 8)


def get_i16(buf, off):
    v = buf[off] | (buf[off + 1] << 8)
    return v - 0x10000 if v & 0x8000 else v


def put_u8(buf, off, v):
    buf[off] = v & 0xFF


def put_u16(buf, off, v):
    buf[off] = v & 0xFF
    buf[off + 1] = (v >> 8) & 0xFF


def put_i16(buf, off, v):
    v &= 0xFFFF
    buf[off] = v & 0xFF
    buf[off + 1] = v >> 8


def put_u32(buf, off, v):
    # v must be a small int (< 2**30 on 32-bit MicroPython), e.g. ticks_ms().
    buf[off] = v & 0xFF
    buf[off + 1] = (v >> 8) & 0xFF
    buf[off + 2] = (v >> 16) & 0xFF
    buf[off + 3] = (v >> 24) & 0xFF


def put_header(buf, type_id, seq, t_ms):
    buf[0] = VERSION
    buf[1] = type_id
    put_u16(buf, 2, seq)
    put_u32(buf, 4, t_ms)


def seal(buf, n, crc=crc16):
    """Write the checksum into the last two bytes of ``buf[:n]``."""
    c = crc(buf, n - 2)
    buf[n - 2] = c & 0xFF
    buf[n - 1] = c >> 8
