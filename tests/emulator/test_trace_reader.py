"""The emulator trace's reader against its writer: the start record, a cut last row, bad rows."""

from __future__ import annotations

import pytest

from host.emulator.trace import COLUMNS, TraceError, TraceWriter, read_trace


def _written(path, t0=100.0):
    w = TraceWriter(path, t0=t0)
    w.start(port="/dev/pts/9", flash="/tmp/flash")
    w.event("pwm", pin=2, value="0.500000")
    w.event("plant", value="0.1 0.2")
    w.close()
    return path


def test_what_the_writer_writes_the_reader_reads(tmp_path):
    rec = read_trace(_written(tmp_path / "t.csv", t0=123.25))
    assert rec.t0 == 123.25
    assert rec.start == {"port": "/dev/pts/9", "flash": "/tmp/flash", "t0_monotonic": 123.25}
    assert [r["event"] for r in rec.rows] == ["start", "pwm", "plant"]
    assert rec.events("pwm")[0]["pin"] == "2"
    assert set(rec.rows[0]) == set(COLUMNS)


def test_a_cut_last_row_is_left_out_and_a_cut_middle_row_is_an_error(tmp_path):
    path = _written(tmp_path / "t.csv")
    text = path.read_text()
    cut = tmp_path / "cut.csv"
    cut.write_text(text + "1.5,pw")  # the writer had not flushed its last row whole
    assert [r["event"] for r in read_trace(cut).rows] == ["start", "pwm", "plant"]
    lines = text.splitlines()
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines[:2] + ["1.5,pw"] + lines[2:]) + "\n")
    with pytest.raises(TraceError, match="row 3 has 2 cells"):
        read_trace(bad)


def test_a_file_that_is_not_a_trace_is_named(tmp_path):
    other = tmp_path / "telemetry.csv"
    other.write_text("t_host_s,seq\n0.0,1\n")
    with pytest.raises(TraceError, match="not an emulator trace"):
        read_trace(other)
    empty = tmp_path / "empty.csv"
    empty.write_text(",".join(COLUMNS) + "\n")
    with pytest.raises(TraceError, match="no start event"):
        read_trace(empty)
    no_clock = tmp_path / "noclock.csv"
    no_clock.write_text(",".join(COLUMNS) + '\n0.0,start,,,,,,"{""port"": ""x""}"\n')
    with pytest.raises(TraceError, match="no clock origin"):
        read_trace(no_clock)


def test_a_trace_from_before_the_json_start_record_still_reads(tmp_path):
    old = tmp_path / "old.csv"
    old.write_text(
        ",".join(COLUMNS) + "\n0.000000,start,,,,,,port=/dev/pts/3 flash=/f t0_monotonic=42.5\n"
    )
    rec = read_trace(old)
    assert rec.t0 == 42.5 and rec.start["port"] == "/dev/pts/3"
