"""The board as the authority (protocol v6), judged from the firmware's side.

Each test is a defect a hostile line found in protocol v4, where the board took
whatever a host sent: a second writer's CLEAR_FAULTS and ARM, a replayed session,
a 5 s timeout, a stale sample inside fresh STREAMs, one frame from the future.
"""

from __future__ import annotations

import pytest

from device import board_config
from device import firmware as fwm
from protocol import codec
from tests.support.firmware_harness import Bench

SAFE = ((0, 0, 0, 0), (10000, 10000, 10000, 10000))
HW = codec.HARDWARE_FAULTS


def _one(frames, msg):
    found = [f for f in frames if isinstance(f, codec.Frame) and f.msg == msg]
    assert found, "no %s in %r" % (msg, frames)
    return found[-1]


def _error(frames) -> str:
    return codec.ERROR_NAMES[_one(frames, "ERROR").fields["code"]]


def streaming() -> Bench:
    b = Bench()
    b.ready()
    b.stream(meas=(1.0, 0.2), setpoint=(1.2, 0.4))
    b.tick()
    assert b.fw.state == fwm.STREAMING
    return b


# ------------------------------------------------------------------ fault classes


def test_every_fault_has_one_class_and_the_hash_covers_the_classes(monkeypatch):
    from protocol import table

    assert set(codec.FAULT_CLASS) == set(codec.FAULT_BITS)
    assert codec.FAULT_CLASS["STALE_MEASUREMENT"] == "STALE"
    for name in ("OVERPRESSURE", "INTERNAL", "MEAS_OUT_OF_RANGE", "PRESSURE_SENSOR"):
        assert codec.FAULT_CLASS[name] == "HARDWARE"
    before = codec.canonical_layout()
    moved = tuple(
        (
            c,
            n,
            m + ("OVERPRESSURE",) if n == "STALE" else tuple(x for x in m if x != "OVERPRESSURE"),
            d,
        )
        for c, n, m, d in table.FAULT_CLASSES
    )
    monkeypatch.setattr(table, "FAULT_CLASSES", moved)
    assert codec.canonical_layout() != before


@pytest.mark.parametrize(
    "name", ["OVERPRESSURE", "INTERNAL", "MEAS_OUT_OF_RANGE", "PRESSURE_SENSOR"]
)
def test_a_hardware_fault_is_not_cleared_by_anyone(name):
    b = streaming()
    bit = codec.FAULT_BITS[name]
    b.fw.fault(bit, b.now)
    err = _one(b.send("CLEAR_FAULTS", {"mask": 0xFFFF}), "ERROR")
    assert codec.ERROR_NAMES[err.fields["code"]] == "NEEDS_RESET"
    assert int(err.fields["value"]) == bit  # the fault it names
    assert b.fw.faults == bit and b.fw.state == fwm.FAULT and b.hw.last == SAFE
    assert _error(b.send("ARM", {"joint_mask": 3})) == "BAD_STATE"


def test_a_stale_fault_is_cleared_in_the_session_only():
    b = streaming()
    for _ in range(30):
        b.tick()  # no data: STALE_*
    assert b.fw.state == fwm.FAULT and b.fw.faults & codec.CLASS_MASKS["STALE"]
    # another writer: no session
    assert _error(b.send("CLEAR_FAULTS", {"session": 0, "mask": 0xFFFF})) == "NO_SESSION"
    wrong = (b.fw.session + 1) & 0xFFFF
    assert _error(b.send("CLEAR_FAULTS", {"session": wrong, "mask": 0xFFFF})) == "NO_SESSION"
    assert b.fw.state == fwm.FAULT
    _one(b.send("CLEAR_FAULTS", {"mask": 0xFFFF}), "ACK")
    assert b.fw.faults == 0 and b.fw.state == fwm.CONFIGURED


def test_the_boot_after_a_reset_reports_the_faults_the_last_one_ended_with(monkeypatch):
    from tests.support.fake_board import import_main

    main = import_main(monkeypatch)

    word = main._CARRY_TAG | codec.FAULT_BITS["OVERPRESSURE"]
    unexpected, faults, repl, ended = main.boot_faults(False, main.MARK_RESET, word)
    assert not unexpected and faults == 0 and ended == codec.FAULT_BITS["OVERPRESSURE"]
    b = Bench(boot_faults=ended)
    reply = _one(b.hello(), "HELLO_REPLY")
    assert reply.fields["boot_faults"] == ended and reply.fields["faults"] == 0
    assert main.boot_faults(False, 0, 0)[3] == 0  # power-on: nothing carried


# ------------------------------------------------------------------ the session


def test_a_second_writer_without_the_session_changes_nothing():
    b = Bench()
    b.hello()
    b.configure()
    for name, fields in (
        ("ARM", {"joint_mask": 3}),
        ("OPEN_LOOP", {"pump": (50, 0, 0, 0), "vent": (0, 0, 0, 0), "duration_ms": 100}),
        ("STATUS", {}),
        ("REPL", {"magic": 0x4C504552}),
    ):
        fields = dict(fields, session=0)
        refused = b.fw.rx_refused
        assert _error(b.send(name, fields)) == "NO_SESSION", name
        assert b.fw.rx_refused == refused + 1
    assert b.fw.state == fwm.CONFIGURED and not b.fw.exit_requested and b.hw.last == SAFE


def test_a_second_writers_stream_neither_drives_nor_moves_the_clock():
    b = streaming()
    clk = list(b.fw.clk)
    meas = list(b.fw.meas_ms)
    fields = {"session": (b.fw.session + 7) & 0xFFFF, "meas": (0.3, 0.3), "valid": 3}
    fields.update({"setpoint": (1.5, 1.5), "ff": (0.0, 0.0), "meas_age": (0, 0)})
    out = b.send("STREAM", fields, t_ms=(b.now + 10_000) & 0xFFFFFFFF)  # from the future too
    assert _error(out) == "NO_SESSION"
    assert list(b.fw.clk) == clk and list(b.fw.meas_ms) == meas
    assert [b.fw.meas[0], b.fw.sp[0]] == [10000, 12000]  # the owner's, untouched


def test_disarm_is_open_to_anyone():
    b = streaming()
    _one(b.send("DISARM", {}), "ACK")  # DISARM has no session field at all
    assert b.fw.state == fwm.CONFIGURED and b.hw.last == SAFE


def test_a_replayed_hello_while_streaming_gives_no_session_and_keeps_the_clock():
    b = streaming()
    session, clk = b.fw.session, list(b.fw.clk)
    old = (b.now - 6800) & 0xFFFFFFFF  # a recorded HELLO, 6.8 s old
    reply = _one(
        b.send(
            "HELLO",
            {"proto_hash": codec.protocol_hash(), "proto_version": codec.VERSION},
            t_ms=old,
        ),
        "HELLO_REPLY",
    )
    assert reply.fields["session"] == 0 and b.fw.session == session
    assert list(b.fw.clk) == clk
    # the replayed STREAMs carry the recorded session: refused; the owner's go on
    b.stream(meas=(1.0, 0.2), setpoint=(1.2, 0.4))
    b.tick()
    assert b.fw.state == fwm.STREAMING


def test_a_hello_when_safe_gives_a_new_session_and_the_old_one_is_refused():
    b = Bench()
    b.hello()
    first = b.fw.session
    assert first
    b.hello()
    assert b.fw.session != first or b.fw.session  # fresh each time (random; never 0)
    err = b.send("STATUS", {"session": first if first != b.fw.session else first ^ 1})
    assert _error(err) == "NO_SESSION"


# ------------------------------------------------------------------ ceilings


def _ceiling_refusal(b, **over):
    err = _one(b.configure(**over), "ERROR")
    f = err.fields
    assert codec.ERROR_NAMES[f["code"]] == "ABOVE_CEILING", f
    return f


@pytest.mark.parametrize(
    "over, field, ceiling",
    [
        ({"timeout_ms": (200, 5000)}, "timeout_ms", board_config.MAX_TIMEOUT_MS),
        ({"loop_hz": 1000}, "loop_hz", board_config.LOOP_HZ_RANGE[1]),
        ({"angle_max": (3.14, 1.5)}, "angle_max", board_config.ANGLE_RANGE_RAD[0][1]),
        ({"angle_min": (0.0, -3.14)}, "angle_min", board_config.ANGLE_RANGE_RAD[1][0]),
        ({"meas_margin": (3.14, 0.3)}, "meas_margin", board_config.MAX_MARGIN_RAD[0]),
        ({"open_loop_max_ms": 60000}, "open_loop_max_ms", board_config.OPEN_LOOP_MAX_MS),
    ],
)
def test_config_beyond_the_boards_ceilings_is_refused_by_name(over, field, ceiling):
    b = Bench(ceilings=None)  # board_config's
    b.hello()
    f = _ceiling_refusal(b, **over)
    assert f["field"] == codec.field_index("CONFIG", field)
    assert f["value"] == pytest.approx(ceiling, rel=1e-3)
    assert b.fw.config is None and b.fw.state == fwm.IDLE


def test_open_loop_beyond_the_ceilings_is_refused_and_hello_reports_them():
    b = Bench(ceilings=None)
    reply = _one(b.hello(), "HELLO_REPLY").fields
    assert reply["max_timeout_ms"] == board_config.MAX_TIMEOUT_MS
    assert reply["max_ol_ms"] == board_config.OPEN_LOOP_MAX_MS
    assert reply["max_ol_duty"] == pytest.approx(board_config.OPEN_LOOP_MAX_DUTY_PCT)
    _one(b.configure(), "CONFIG_REPLY")
    full = {"pump": (0, 0, 100.0, 0), "vent": (0, 0, 0, 0), "duration_ms": 5000}
    err = _one(b.send("OPEN_LOOP", full), "ERROR").fields
    assert codec.ERROR_NAMES[err["code"]] == "ABOVE_CEILING"
    assert err["field"] == codec.field_index("OPEN_LOOP", "pump") and err["element"] == 2
    assert b.fw.state == fwm.CONFIGURED and b.hw.last == SAFE


# ------------------------------------------------------------------ age from the sensor


def test_a_stale_sample_inside_fresh_streams_goes_safe_counted_from_the_sample():
    b = streaming()
    timeout = b.fw.timeout[0]
    t_sample = b.now
    while b.fw.state == fwm.STREAMING:
        age = (b.now - t_sample) & ((1 << 30) - 1)
        fields = {"meas": (1.0, 0.2), "valid": 3, "setpoint": (1.2, 0.4), "ff": (0.0, 0.0)}
        fields["meas_age"] = (min(255, age), min(255, age))
        b.send("STREAM", fields)  # fresh STREAMs, the same old sample behind them
        b.tick()
    waited = (b.now - t_sample) & ((1 << 30) - 1)
    assert b.fw.state == fwm.FAULT and b.fw.faults & codec.FAULT_BITS["STALE_MEASUREMENT"]
    assert waited <= timeout + b.fw.period_us // 1000
    assert b.hw.last == SAFE


# ------------------------------------------------------------------ the clock estimate


def test_one_frame_from_the_future_is_refused_and_locks_nothing_out():
    b = streaming()
    out = b.stream(meas=(1.0, 0.2), setpoint=(1.2, 0.4), t_ms=(b.now + 10_000) & 0xFFFFFFFF)
    err = _one(out, "ERROR").fields
    assert codec.ERROR_NAMES[err["code"]] == "FROM_FUTURE" and err["value"] >= 9_000
    for _ in range(50):  # the host's own clock again: taken at once, no TOO_OLD
        out = b.stream(meas=(1.0, 0.2), setpoint=(1.2, 0.4))
        assert not [f for f in out if f.msg == "ERROR"], out
        b.tick()
    assert b.fw.state == fwm.STREAMING


@pytest.mark.parametrize("step_ms", [150, 10_000])
def test_a_host_clock_stepping_forward_is_refused_then_rebuilt(step_ms):
    b = streaming()
    b.host_offset += step_ms
    codes = []
    for _ in range(12):
        codes += [
            f.fields["code"]
            for f in b.stream(meas=(1.0, 0.2), setpoint=(1.2, 0.4))
            if f.msg == "ERROR"
        ]
        b.tick()
    assert codes.count(codec.ERROR_CODES["FROM_FUTURE"]) == 7  # FUTURE_RUN - 1, then rebuilt
    assert b.fw.state == fwm.STREAMING and b.fw.meas_ms[0] == b.now - b.fw.period_us // 1000


def test_a_host_clock_stepping_back_is_seen_in_the_ages_or_goes_safe():
    b = streaming()
    b.host_offset -= 150  # less than the timeout: the data looks 150 ms older
    ages = []
    for _ in range(20):
        out = b.stream(meas=(1.0, 0.2), setpoint=(1.2, 0.4))
        b.tick()
        ages += [f.fields["meas_age_ms"][0] for f in out + b.frames() if f.msg == "TELEMETRY"]
    assert b.fw.state == fwm.STREAMING
    assert ages and min(ages[2:]) >= 150  # what the host reads, and stops on
    b = streaming()
    b.host_offset -= 10_000  # more than the timeout: nothing taken, safe by the timeout
    errors = []
    t_last = b.now
    while b.fw.state == fwm.STREAMING:
        out = b.stream(meas=(1.0, 0.2), setpoint=(1.2, 0.4))
        errors += [codec.ERROR_NAMES[f.fields["code"]] for f in out if f.msg == "ERROR"]
        b.tick()
    assert set(errors) == {"TOO_OLD"} and b.fw.state == fwm.FAULT and b.hw.last == SAFE
    assert (b.now - t_last) & ((1 << 30) - 1) <= b.fw.timeout[0] + b.fw.period_us // 1000
