"""Generate the tables of ``protocol/README.md`` from ``protocol.table``, so the spec cannot drift.

The README holds hand-written prose and generated blocks between marker
comments ``<!-- BEGIN GENERATED: name -->`` and ``<!-- END GENERATED: name -->``;
this module rebuilds every block from the table and the codec.

    python -m protocol.spec --check     # exit 1 naming the stale blocks
    python -m protocol.spec --write     # rewrite them in protocol/README.md
    python -m protocol.spec             # print the regenerated README

It runs on the host only, but stays in the Python subset mpy-cross compiles
(no argparse, no pathlib) like the rest of ``protocol/``.
"""

import sys

from protocol import cobs, codec, table

BEGIN = "<!-- BEGIN GENERATED: %s -->"
END = "<!-- END GENERATED: %s -->"
_BEGIN_PREFIX = "<!-- BEGIN GENERATED: "

# The worked example: the STREAM vector of tests/golden/frames.json (wire units).
EXAMPLE_SEQ = 105
EXAMPLE_T_MS = 0x3FFFFFF5  # 11 ms before the board's ticks_ms wraps at 2**30
EXAMPLE_FIELDS: dict = {
    "session": 0xA5C3,
    "meas": (15708, -3),
    "valid": 2,
    "setpoint": (7854, 0),
    "ff": (2500, 0),
    "meas_age": (12, 255),
}

_TYPES = {
    "B": "uint8",
    "b": "int8",
    "H": "uint16",
    "h": "int16",
    "I": "uint32",
    "f": "float32",
}
_SIZES = {"B": 1, "b": 1, "H": 2, "h": 2, "I": 4, "f": 4}
_DIRECTIONS = {"HB": "host → board", "BH": "board → host"}


def _n(v: float) -> str:
    """A table number as people write it: 100000, 3.1416, 0.0001, -3."""
    if isinstance(v, int):
        return str(v)
    text = "%.10g" % v
    if "e" in text:
        text = "%.10f" % v
        text = text.rstrip("0").rstrip(".")
    return text


def _cell(text: str) -> str:
    # A table cell: no column break, and no stray emphasis from "%*s/rad" or "2**30".
    return text.replace("|", "\\|").replace("*", "\\*")


def _table(head: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append("| " + " | ".join(_cell(c) for c in r) + " |")
    return "\n".join(lines)


def _messages() -> list:
    # Built from the table now (not codec's import-time copy), so the output follows the table.
    return [codec.Message(*m) for m in table.MESSAGES]


def _range(f: codec.Field) -> str:
    code, scale, lo, hi = f.code, f.scale, f.lo, f.hi
    if lo is None and hi is None:
        return "any (NaN, ±inf allowed)" if code == "f" else "any"
    lo_t = "-" if lo is None else _n(lo)
    hi_t = "-" if hi is None else _n(hi)
    text = "%s to %s" % (lo_t, hi_t)
    if code == "f":
        return text + ", finite"
    if scale != 1:
        wlo = "-" if lo is None else str(int(round(lo / scale)))
        whi = "-" if hi is None else str(int(round(hi / scale)))
        text += " (wire %s to %s)" % (wlo, whi)
    return text


def section_constants() -> str:
    """Version, hash, sizes and magic numbers."""
    h = codec.fnv1a32(codec.canonical_layout().encode())
    magic = table.REPL_MAGIC
    magic_bytes = " ".join("%02x" % ((magic >> (8 * i)) & 0xFF) for i in range(4))
    rows = [
        ["`PROTOCOL_VERSION`", str(table.PROTOCOL_VERSION), "header byte 0 of every frame"],
        ["protocol hash", "`0x%08x`" % h, "FNV-1a 32 of the canonical layout (HELLO)"],
        ["`N_JOINTS`", str(table.N_JOINTS), "elements of a per-joint field"],
        ["`N_CHANNELS`", str(table.N_CHANNELS), "elements of a per-channel field"],
        ["header", "%d bytes" % codec.HEADER_SIZE, "version, type, seq, t_ms"],
        ["checksum", "%d bytes" % codec.CRC_SIZE, table.CHECKSUM + ", little-endian"],
        [
            "`MAX_FRAME`",
            "%d bytes" % table.MAX_FRAME,
            "longest decoded frame (header + payload + checksum)",
        ],
        [
            "`MAX_ENCODED`",
            "%d bytes" % codec.MAX_ENCODED,
            "longest COBS-encoded frame, without its 0x00",
        ],
        [
            "`REPL_MAGIC`",
            "`0x%08x`" % magic,
            "REPL.magic; bytes %s on the wire (ASCII 'REPL')" % magic_bytes,
        ],
    ]
    return _table(["name", "value", "meaning"], rows)


def section_header() -> str:
    """The frame header, field by field."""
    rows = []
    off = 0
    for name, code, doc in table.HEADER:
        size = _SIZES[code]
        where = str(off) if size == 1 else "%d–%d" % (off, off + size - 1)
        rows.append([where, "`%s`" % name, _TYPES[code], doc])
        off += size
    return _table(["offset", "field", "type", "meaning"], rows)


def section_messages() -> str:
    """A summary of every message, then each message's fields."""
    msgs = _messages()
    rows = []
    for m in msgs:
        rows.append(
            [
                "`0x%02x`" % m.type_id,
                "`%s`" % m.name,
                _DIRECTIONS[m.direction],
                str(m.payload_size),
                str(m.size),
                str(cobs.encoded_size(m.size) + 1),
                m.doc,
            ]
        )
    head = ["id", "message", "direction", "payload", "frame", "on the wire", "meaning"]
    out = [
        "Sizes in bytes: *frame* is the decoded frame (header + payload + checksum), "
        "*on the wire* adds the COBS byte and the 0x00 delimiter.",
        "",
        _table(head, rows),
    ]
    for m in msgs:
        out.append("")
        out.append("#### `0x%02x` %s (%s)" % (m.type_id, m.name, _DIRECTIONS[m.direction]))
        out.append("")
        out.append(m.doc)
        out.append("")
        if not m.fields:
            out.append("No payload: the frame is the header and the checksum (%d bytes)." % m.size)
            continue
        rows = []
        for i in range(len(m.fields)):
            f = m.fields[i]
            rows.append(
                [
                    str(i),
                    "`%s`" % f.name,
                    _TYPES[f.code],
                    str(f.count),
                    str(m.offsets[f.name]),
                    f.unit or "—",
                    _n(f.scale),
                    _range(f),
                    f.doc,
                ]
            )
        head = ["#", "field", "type", "count", "offset", "unit", "scale", "range", "meaning"]
        out.append(_table(head, rows))
    return "\n".join(out)


def _enum(head: list[str], group: tuple, hex_width: int) -> str:
    rows = []
    for g in group:
        value = ("`0x%0*x`" % (hex_width, g[0])) if hex_width else str(g[0])
        rows.append([value, "`%s`" % g[1], g[2]])
    return _table(head, rows)


def section_states() -> str:
    return _enum(["code", "state", "meaning"], table.STATES, 0)


def section_faults() -> str:
    return _enum(["bit", "fault", "meaning"], table.FAULTS, 4)


def section_errors() -> str:
    return _enum(["code", "error", "meaning"], table.ERRORS, 0)


def section_capabilities() -> str:
    return _enum(["bit", "capability", "meaning"], table.CAPABILITIES, 4)


def section_actuators() -> str:
    return _enum(["code", "kind", "meaning"], table.ACTUATORS, 0)


def section_controllers() -> str:
    return _enum(["code", "law", "meaning"], table.CONTROLLERS, 0)


def section_sentinels() -> str:
    return _enum(["value", "name", "meaning"], table.SENTINELS, 0)


def section_hash() -> str:
    """The canonical layout text and its FNV-1a hash."""
    text = codec.canonical_layout()
    data = text.encode()
    return "\n".join(
        [
            "```text",
            text,
            "```",
            "",
            "%d bytes, %d lines, no trailing newline; FNV-1a 32 = `0x%08x`."
            % (len(data), text.count("\n") + 1, codec.fnv1a32(data)),
        ]
    )


def _hex(buf) -> str:
    return " ".join("%02x" % b for b in buf)


def _physical(f: codec.Field, v: int) -> str:
    if f.scale == 1:
        return ""
    text = "%.6f" % (v * f.scale)
    text = text.rstrip("0").rstrip(".")
    if text == "-0":
        text = "0"
    return "%s %s" % (text, f.unit)


def section_example() -> str:
    """One STREAM frame byte by byte: header, payload, checksum, COBS."""
    m = codec.Message(*[x for x in table.MESSAGES if x[1] == "STREAM"][0])
    frame = codec.encode_payload("STREAM", EXAMPLE_SEQ, EXAMPLE_T_MS, EXAMPLE_FIELDS, raw=True)
    wire = codec.encode_frame("STREAM", EXAMPLE_SEQ, EXAMPLE_T_MS, EXAMPLE_FIELDS, raw=True)
    rows = []
    off = 0
    for name, code, _doc in table.HEADER:
        size = _SIZES[code]
        chunk = frame[off : off + size]
        v = 0
        for i in range(size):
            v |= chunk[i] << (8 * i)
        note = ""
        value = str(v)
        if name == "type":
            value = "0x%02x" % v
            note = m.name
        elif name == "t_ms":
            note = "2**30 - %d: just before the board's ticks_ms wraps" % ((1 << 30) - v)
        elif name == "version":
            note = "PROTOCOL_VERSION"
        rows.append([_span(off, size), "`%s`" % _hex(chunk), name, value, note])
        off += size
    for f in m.fields:
        vals = EXAMPLE_FIELDS[f.name]
        elems = vals if f.count > 1 else (vals,)
        size = _SIZES[f.code]
        for e in range(f.count):
            chunk = frame[off : off + size]
            name = "%s[%d]" % (f.name, e) if f.count > 1 else f.name
            note = _physical(f, elems[e])
            if f.name == "valid":
                used = [
                    "meas[%d] %s" % (j, "fresh" if (elems[e] >> j) & 1 else "ignored")
                    for j in range(table.N_JOINTS)
                ]
                note = "bit j = meas[j] is fresh: " + ", ".join(used)
            rows.append([_span(off, size), "`%s`" % _hex(chunk), name, str(elems[e]), note])
            off += size
    crc = frame[-2] | (frame[-1] << 8)
    rows.append(
        [
            _span(off, 2),
            "`%s`" % _hex(frame[-2:]),
            "checksum",
            "0x%04x" % crc,
            "CRC-16/CCITT-FALSE of bytes 0–%d, low byte first" % (off - 1),
        ]
    )
    # COBS by hand: each zero is replaced by the distance to the next one (a frame < 254 bytes
    # has no 254-byte block, so the blocks are exactly the runs between zeros).
    runs: list = [[]]
    for b in frame:
        if b == 0:
            runs.append([])
        else:
            runs[-1].append(b)
    blocks = []
    cobs_bytes = bytearray()
    for r in runs:
        if len(r) >= 254:
            raise ValueError("example frame too long for the hand COBS walk")
        blocks.append("`[%02x]%s`" % (len(r) + 1, (" " + _hex(r)) if r else ""))
        cobs_bytes.append(len(r) + 1)
        cobs_bytes.extend(r)
    if bytes(cobs_bytes) + b"\x00" != wire:
        raise ValueError("hand COBS of the example differs from protocol.cobs")
    zeros = [str(i) for i in range(len(frame)) if frame[i] == 0]
    out = [
        "Fields (wire units): `session = 0x%04x`, `meas = (%d, %d)`, `valid = %d`, "
        "`setpoint = (%d, %d)`, `meas_age = (%d, %d)`; `seq = %d`, `t_ms = %d`."
        % (
            EXAMPLE_FIELDS["session"],
            EXAMPLE_FIELDS["meas"][0],
            EXAMPLE_FIELDS["meas"][1],
            EXAMPLE_FIELDS["valid"],
            EXAMPLE_FIELDS["setpoint"][0],
            EXAMPLE_FIELDS["setpoint"][1],
            EXAMPLE_FIELDS["meas_age"][0],
            EXAMPLE_FIELDS["meas_age"][1],
            EXAMPLE_SEQ,
            EXAMPLE_T_MS,
        ),
        "",
        _table(["offset", "bytes", "field", "value", "meaning"], rows),
        "",
        "Decoded frame (%d bytes): `%s`" % (len(frame), _hex(frame)),
        "",
        "COBS: the zeros at offsets %s split the frame into %d runs; each run is sent "
        "after a code byte `[n]` = its length + 1 (the code byte stands for the zero "
        "that ends the run; the last run has no zero after it): %s, then the delimiter `00`."
        % (", ".join(zeros), len(runs), " ".join(blocks)),
        "",
        "On the wire (%d bytes): `%s`" % (len(wire), _hex(wire)),
    ]
    return "\n".join(out)


def _span(off: int, size: int) -> str:
    return str(off) if size == 1 else "%d–%d" % (off, off + size - 1)


SECTIONS = (
    ("constants", section_constants),
    ("header", section_header),
    ("messages", section_messages),
    ("states", section_states),
    ("faults", section_faults),
    ("errors", section_errors),
    ("capabilities", section_capabilities),
    ("actuators", section_actuators),
    ("controllers", section_controllers),
    ("sentinels", section_sentinels),
    ("hash", section_hash),
    ("example", section_example),
)


def generate() -> dict:
    """Every generated block by name, from the table as it is now."""
    out = {}
    for name, fn in SECTIONS:
        out[name] = fn()
    return out


def _parse(text: str) -> tuple:
    """Split ``text`` into (pieces, names): prose and block contents alternate.

    A marker is a whole line; a marker quoted inside prose is prose. ValueError
    names a block that is unknown, repeated, unterminated or missing.
    """
    known = [name for name, _fn in SECTIONS]
    lines = text.split("\n")
    pieces = []
    names = []
    current = []
    inside = None
    for line in lines:
        mark = line.strip()
        if inside is None and mark.startswith(_BEGIN_PREFIX) and mark.endswith(" -->"):
            name = mark[len(_BEGIN_PREFIX) : -4]
            if name not in known:
                raise ValueError(
                    "unknown generated block %r (known: %s)" % (name, ", ".join(known))
                )
            if name in names:
                raise ValueError("generated block %r appears twice" % name)
            current.append(line)
            pieces.append("\n".join(current))
            current = []
            names.append(name)
            inside = name
        elif inside is not None and mark == END % inside:
            pieces.append("\n".join(current))
            current = [line]
            inside = None
        elif inside is not None and mark.startswith("<!-- "):
            raise ValueError("generated block %r: %s before its END marker" % (inside, mark))
        else:
            current.append(line)
    if inside is not None:
        raise ValueError("generated block %r has no %s line" % (inside, END % inside))
    pieces.append("\n".join(current))
    for name in known:
        if name not in names:
            raise ValueError("generated block %r: no %s line" % (name, BEGIN % name))
    return pieces, names


def blocks(text: str) -> dict:
    """The generated blocks as they stand in ``text`` (content between the markers)."""
    pieces, names = _parse(text)
    out = {}
    for i in range(len(names)):
        out[names[i]] = pieces[2 * i + 1].strip("\n")
    return out


def render(text: str) -> str:
    """``text`` with every generated block rebuilt; ValueError for a missing or unknown block."""
    pieces, names = _parse(text)
    fresh = generate()
    for i in range(len(names)):
        pieces[2 * i + 1] = fresh[names[i]]
    return "\n".join(pieces)


def stale(text: str) -> list:
    """Names of the blocks in ``text`` that differ from what the table gives now."""
    fresh = generate()
    have = blocks(text)
    return [name for name, _fn in SECTIONS if have[name] != fresh[name]]


def readme_path() -> str:
    """protocol/README.md, next to this file."""
    here = __file__.replace("\\", "/")
    cut = here.rfind("/")
    return (here[: cut + 1] if cut >= 0 else "") + "README.md"


_USAGE = "usage: python -m protocol.spec [--check | --write] [README]"


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else list(argv)
    mode = "print"
    path = None
    for a in args:
        if a in ("-h", "--help"):
            print(_USAGE)
            print(__doc__.strip().split("\n")[0])
            return 0
        if a in ("--check", "--write"):
            mode = a[2:]
        elif a.startswith("-") or path is not None:
            print(_USAGE, file=sys.stderr)
            print("error: unexpected argument %r" % a, file=sys.stderr)
            return 2
        else:
            path = a
    if path is None:
        path = readme_path()
    try:
        with open(path, encoding="utf-8", newline="") as fh:
            text = fh.read()
    except OSError as exc:
        print("error: cannot read %s: %s" % (path, exc), file=sys.stderr)
        return 2
    try:
        if mode == "check":
            bad = stale(text)
            if bad:
                print(
                    "%s: generated blocks out of date: %s (run python -m protocol.spec --write)"
                    % (path, ", ".join(bad)),
                    file=sys.stderr,
                )
                return 1
            print("%s: generated blocks up to date" % path)
            return 0
        new = render(text)
    except ValueError as exc:
        print("error: %s: %s" % (path, exc), file=sys.stderr)
        return 2
    if mode == "print":
        sys.stdout.write(new)
        return 0
    if new == text:
        print("%s: up to date" % path)
        return 0
    with open(path, "w", encoding="utf-8", newline="") as fh:
        fh.write(new)
    print("%s: rewrote %s" % (path, ", ".join(stale(text))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
