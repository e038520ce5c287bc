"""``python -m protocol dump``: decode a captured byte stream, one line per frame.

Reads a file (or ``-`` for stdin), splits it on 0x00, and prints every frame
decoded with units, every bad frame with what was wrong, then a summary. It
never raises for any input: this is the tool to reach for when a rig
misbehaves.

    python -m protocol dump capture.bin
    python -m protocol dump --json - < capture.bin
"""

import argparse
import json
import sys

from protocol import codec, table

_ENUMS = {
    "state": codec.STATE_NAMES,
    "code": codec.ERROR_NAMES,
}

# Fields whose raw value may be a sentinel (table.SENTINELS), shown by meaning, not as
# a number: a channel without a pressure sensor is absent, not at 6553.5 kPa.
_SENTINEL_FIELDS = {
    ("TELEMETRY", "pressure"): (codec.NO_PRESSURE, "absent"),
    ("CONFIG", "act_b"): (codec.NO_CHANNEL, "none"),
    ("ERROR", "field"): (codec.NO_FIELD, "none"),
}


def _is_sentinel(msg, f, v):
    s = _SENTINEL_FIELDS.get((msg, f.name))
    return s is not None and isinstance(v, (int, float)) and round(v / f.scale) == s[0]


def _split(data):
    """Yield (offset, chunk, terminated) for each 0x00-delimited chunk."""
    start = 0
    while start < len(data):
        z = data.find(b"\x00", start)
        if z < 0:
            yield start, data[start:], False
            return
        if z > start:
            yield start, data[start:z], True
        start = z + 1


def _value_text(f, v):
    if isinstance(v, float):
        return "%.4f" % v if f.scale != 1 else "%.6g" % v
    return str(v)


def _annotate(name, v):
    if name in _ENUMS and v in _ENUMS[name]:
        return "%s(%s)" % (v, _ENUMS[name][v])
    if name == "faults":
        names = codec.fault_names(v)
        return "0x%04x(%s)" % (v, "|".join(names) if names else "none")
    if name in ("ref_type", "ack_type"):
        m = codec.MESSAGES.get(v)
        return "0x%02x(%s)" % (v, m.name if m else "?")
    return None


def frame_line(frame):
    """One human line for a decoded frame, with units."""
    m = codec.BY_NAME[frame.msg]
    parts = ["%s seq=%d t=%d ms" % (frame.msg, frame.seq, frame.t_ms)]
    for f in m.fields:
        v = frame.fields[f.name]
        values = v if f.count > 1 else (v,)
        marks = [_is_sentinel(frame.msg, f, x) for x in values]
        label = _SENTINEL_FIELDS.get((frame.msg, f.name), (None, None))[1]
        items = [label if mk else _value_text(f, x) for x, mk in zip(values, marks)]
        note = _annotate(f.name, v) if f.count == 1 and not marks[0] else None
        if note is not None:
            text = note
        elif f.count > 1:
            text = "[" + ", ".join(items) + "]"
        else:
            text = items[0]
        unit = (" " + f.unit) if f.unit and not all(marks) else ""
        parts.append("%s=%s%s" % (f.name, text, unit))
    if frame.msg == "ERROR":
        parts.append("-> " + error_target(frame.fields))
    return " ".join(parts)


def error_target(fields):
    """'STREAM.setpoint[1]': the field an ERROR frame points at."""
    m = codec.MESSAGES.get(fields["ref_type"])
    if m is None:
        return "frame"
    if fields["field"] >= len(m.fields):
        return m.name
    f = m.fields[fields["field"]]
    return "%s.%s%s" % (m.name, f.name, ("[%d]" % fields["element"]) if f.count > 1 else "")


def dump(data, out, as_json=False):
    """Decode ``data`` and write lines to ``out``; return (good, bad) counts."""
    good = 0
    bad = {}
    index = 0
    for off, chunk, terminated in _split(data):
        index += 1
        try:
            if not terminated:
                raise codec.ProtocolError(
                    "TRUNCATED", "stream ends inside a frame (%d bytes, no 0x00)" % len(chunk)
                )
            frame = codec.decode_frame(chunk)
        except codec.ProtocolError as exc:
            bad[exc.code] = bad.get(exc.code, 0) + 1
            if as_json:
                rec = {"index": index, "offset": off, "ok": False, "error": exc.code}
                rec.update({"detail": str(exc), "bytes": len(chunk)})
                out.write(json.dumps(rec) + "\n")
            else:
                out.write("#%d @%d BAD %s: %s\n" % (index, off, exc.code, exc))
            continue
        good += 1
        warning = None
        try:
            codec.validate(frame)
        except codec.ProtocolError as exc:
            warning = str(exc)
        if as_json:
            rec = {"index": index, "offset": off, "ok": True, "type": frame.msg}
            fields = _jsonable(frame.msg, frame.fields)
            rec.update({"seq": frame.seq, "t_ms": frame.t_ms, "fields": fields})
            if warning:
                rec["warning"] = warning
            out.write(json.dumps(rec) + "\n")
        else:
            line = "#%d @%d %s" % (index, off, frame_line(frame))
            if warning:
                line += "  !! " + warning
            out.write(line + "\n")
    total_bad = sum(bad.values())
    detail = ", ".join("%s %d" % (k, bad[k]) for k in sorted(bad))
    summary = "%d frames: %d good, %d bad" % (good + total_bad, good, total_bad)
    if detail:
        summary += " (" + detail + ")"
    if as_json:
        out.write(
            json.dumps({"summary": True, "good": good, "bad": total_bad, "errors": bad}) + "\n"
        )
    else:
        out.write(summary + "\n")
    return good, total_bad


def _jsonable(msg, fields):
    # a sentinel (no sensor, no channel) is null, like a non-finite number
    spec = {f.name: f for f in codec.BY_NAME[msg].fields}

    def one(name, x):
        return None if _is_sentinel(msg, spec[name], x) else _finite(x)

    res = {}
    for k, v in fields.items():
        res[k] = [one(k, x) for x in v] if isinstance(v, tuple) else one(k, v)
    return res


def _finite(x):
    # JSON has no NaN or infinity
    if isinstance(x, float) and (x != x or x in (float("inf"), float("-inf"))):
        return None
    return x


def main(argv=None):
    parser = argparse.ArgumentParser(
        prog="python -m protocol", description=__doc__.split("\n")[0].replace("``", "")
    )
    sub = parser.add_subparsers(dest="command", required=True)
    d = sub.add_parser("dump", help="decode a captured byte stream")
    d.add_argument("file", nargs="?", default="-", help="capture file, or - for stdin (default)")
    d.add_argument("--json", action="store_true", help="one JSON object per frame")
    sub.add_parser("hash", help="print the protocol hash and version")
    sp = sub.add_parser("spec", help="check (default) or rewrite protocol/README.md's tables")
    sp.add_argument("--write", action="store_true", help="rewrite the generated blocks")
    args = parser.parse_args(argv)
    if args.command == "spec":
        from protocol import spec

        return spec.main(["--write" if args.write else "--check"])
    if args.command == "hash":
        print("protocol version %d hash 0x%08x" % (table.PROTOCOL_VERSION, codec.protocol_hash()))
        return 0
    try:
        if args.file == "-":
            data = sys.stdin.buffer.read()
        else:
            with open(args.file, "rb") as fh:
                data = fh.read()
    except OSError as exc:
        print("error: cannot read %s: %s" % (args.file, exc.strerror), file=sys.stderr)
        return 2
    try:
        dump(data, sys.stdout, args.json)
    except BrokenPipeError:
        pass
    return 0
