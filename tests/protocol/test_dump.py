"""``python -m protocol dump`` on a capture mixing good frames, garbage and truncated frames."""

import json
import subprocess
import sys

from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import codec, dump


def _capture():
    stream = codec.encode_frame(
        "STREAM",
        5,
        1234,
        {
            "session": 7,
            "meas_age": (0, 0),
            "meas": (0.1, 1.2),
            "valid": 3,
            "setpoint": (1.5, 0.7854),
            "ff": (0, 0),
        },
    )
    err = codec.encode_frame(
        "ERROR",
        6,
        1,
        {
            "code": 8,
            "ref_type": 5,
            "ref_seq": 4,
            "field": codec.field_index("STREAM", "setpoint"),
            "element": 1,
            "value": 9.0,
        },
    )
    flipped = bytearray(stream)
    flipped[6] ^= 0x10
    return (
        b"noise\x00"
        + stream
        + stream[:6]
        + b"\x00"
        + err
        + bytes(flipped)
        + b"\x01" * 400
        + b"\x00"
        + stream[:8]
    )


def _run(args, data):
    return subprocess.run(
        [sys.executable, "-m", "protocol", "dump", *args],
        input=data,
        capture_output=True,
        timeout=60,
    )


def test_dump_prints_one_line_per_frame_and_a_summary():
    res = _run(["-"], _capture())
    assert res.returncode == 0 and res.stderr == b""
    lines = res.stdout.decode().splitlines()
    assert lines[0].startswith("#1 @0 BAD BAD_COBS")
    assert (
        "STREAM seq=5 t=1234 ms session=7 meas=[0.1000, 1.2000] rad valid=3 setpoint=[1.5000, 0.7854] rad"
        in lines[1]
    )
    assert lines[2] == "#3 @35 BAD BAD_COBS: invalid COBS: not enough input bytes for length code"
    assert (
        "ERROR seq=6" in lines[3]
        and "code=8(OUT_OF_RANGE)" in lines[3]
        and "STREAM.setpoint[1]" in lines[3]
    )
    assert "BAD BAD_CHECKSUM" in lines[4]
    assert lines[5] == "#6 @93 BAD TOO_LONG: frame of 400 bytes exceeds 161"
    assert lines[6] == "#7 @494 BAD TRUNCATED: stream ends inside a frame (8 bytes, no 0x00)"
    assert (
        lines[7] == "7 frames: 2 good, 5 bad (BAD_CHECKSUM 1, BAD_COBS 2, TOO_LONG 1, TRUNCATED 1)"
    )


def test_dump_json_is_one_object_per_frame(tmp_path):
    cap = tmp_path / "cap.bin"
    cap.write_bytes(_capture())
    res = _run(["--json", str(cap)], b"")
    recs = [json.loads(line) for line in res.stdout.decode().splitlines()]
    assert res.returncode == 0
    assert recs[1]["type"] == "STREAM" and recs[1]["fields"]["valid"] == 3
    assert recs[-1] == {"summary": True, "good": 2, "bad": 5, "errors": recs[-1]["errors"]}
    assert sum(recs[-1]["errors"].values()) == 5


def test_dump_of_a_missing_file_is_one_line():
    res = _run(["/nonexistent/capture.bin"], b"")
    assert res.returncode == 2
    assert (
        res.stderr.decode().strip()
        == "error: cannot read /nonexistent/capture.bin: No such file or directory"
    )


class _Sink:
    def __init__(self):
        self.lines = []

    def write(self, s):
        self.lines.append(s)


@given(st.binary(max_size=2000))
@settings(max_examples=200)
def test_dump_never_raises_for_any_input(data):
    sink = _Sink()
    good, bad = dump.dump(data, sink)
    assert sink.lines[-1].startswith("%d frames" % (good + bad))


def _telemetry(pressure):
    m = codec.BY_NAME["TELEMETRY"]
    fields = {f.name: (0,) * f.count if f.count > 1 else 0 for f in m.fields}
    fields["pressure"] = pressure
    return codec.encode_frame("TELEMETRY", 7, 99, fields)


def test_a_channel_without_pressure_sensor_is_absent_not_6553_kpa():
    f = next(f for f in codec.BY_NAME["TELEMETRY"].fields if f.name == "pressure")
    none = codec.NO_PRESSURE * f.scale  # what the wire's sentinel decodes to
    data = _telemetry((none, 12.5) + (none,) * (f.count - 2))
    text = _run(["-"], data).stdout.decode()
    assert "pressure=[absent, 12.5000, absent" in text and "6553" not in text
    (rec, _summary) = [json.loads(x) for x in _run(["--json", "-"], data).stdout.splitlines()]
    assert rec["fields"]["pressure"][:2] == [None, 12.5]
    # every channel absent: no unit after a list of no readings
    text = _run(["-"], _telemetry((none,) * f.count)).stdout.decode()
    assert "pressure=[" + ", ".join(["absent"] * f.count) + "] " in text
