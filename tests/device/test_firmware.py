"""device.firmware under CPython: state machine, safety rules, refusals, counters."""

import math

import pytest
from cobs import cobs as _cobs
from hypothesis import given, settings
from hypothesis import strategies as st

from device import firmware as fwm
from protocol import codec
from tests.support.firmware_harness import SAFE, Bench


def _one(frames, msg):
    found = [f for f in frames if isinstance(f, codec.Frame) and f.msg == msg]
    assert found, "no %s in %r" % (msg, frames)
    return found[-1]


def test_boots_safe_and_idle():
    b = Bench()
    assert b.hw.writes == [SAFE]
    assert b.fw.state == fwm.IDLE
    b.advance(100)
    assert set(b.hw.writes) == {SAFE}
    assert b.frames() == []  # silent until spoken to


def test_hello_reply_identifies_board_and_protocol():
    b = Bench()
    r = _one(b.hello(), "HELLO_REPLY")
    assert r.fields["proto_hash"] == codec.protocol_hash() and r.fields["hash_ok"] == 1
    assert r.fields["board_id"] == (1, 2, 3, 4, 5, 6, 7, 8) and r.fields["boot_id"] == 42
    assert (r.fields["n_joints"], r.fields["n_channels"]) == (2, 4)


def test_mismatched_hash_is_reported_and_config_refused():
    b = Bench()
    r = _one(b.send("HELLO", {"proto_hash": 0x1234, "proto_version": codec.VERSION}), "HELLO_REPLY")
    assert r.fields["hash_ok"] == 0
    err = _one(b.configure(), "ERROR")
    assert codec.ERROR_NAMES[err.fields["code"]] == "NO_SESSION"  # no session for that host
    assert r.fields["session"] == 0 and b.fw.state == fwm.IDLE


def test_config_read_back_equals_what_was_sent():
    b = Bench()
    b.hello()
    reply = _one(b.configure(), "CONFIG_REPLY")
    from host.link.configure import check_readback, config_fields
    from host.rig import load_rig

    check_readback(
        config_fields(load_rig()),
        codec.decode_frame(
            codec.encode_frame("CONFIG_REPLY", 0, 0, reply.fields)[:-1], raw=True
        ).fields,
    )
    assert b.fw.state == fwm.CONFIGURED


@pytest.mark.parametrize(
    "over, code, field, element",
    [
        ({"kp": (float("nan"), 1.0)}, "NOT_FINITE", "kp", 0),
        ({"kd": (1.0, float("inf"))}, "NOT_FINITE", "kd", 1),
        ({"kp": (1.0, 2e5)}, "OUT_OF_RANGE", "kp", 1),
        ({"timeout_ms": (200, 5)}, "OUT_OF_RANGE", "timeout_ms", 1),
        ({"angle_min": (1.0, 0.0), "angle_max": (0.5, 1.0)}, "BAD_CONFIG", "angle_min", 0),
        ({"act_a": (0, 1)}, "BAD_CONFIG", "act_a", 1),  # elbow on the shoulder's second channel
    ],
)
def test_bad_config_is_refused_naming_the_field_and_the_last_good_stays(over, code, field, element):
    b = Bench()
    b.hello()
    b.configure()
    before = dict(b.fw.config)
    err = _one(
        b.configure(**over)
        if code != "NOT_FINITE" and code != "OUT_OF_RANGE"
        else _bad_config(b, over),
        "ERROR",
    )
    assert codec.ERROR_NAMES[err.fields["code"]] == code
    names = [f[0] for f in codec.BY_NAME["CONFIG"].fields]
    assert names[err.fields["field"]] == field and err.fields["element"] == element
    assert b.fw.config == before and b.fw.state == fwm.CONFIGURED


@pytest.mark.parametrize(
    "over, field",
    [
        ({"kp": (12000.0, 0.04)}, "kp"),
        ({"loop_hz": 1000, "d_filter_ms": (0, 10000)}, "d_filter_ms"),
        ({"loop_hz": 1000, "rate_limit": (0.5, 0.0)}, "rate_limit"),
    ],
)
def test_config_the_controller_cannot_hold_as_given_is_refused(over, field):
    b = Bench()
    b.hello()
    err = _one(b.configure(**over), "ERROR")
    names = [f[0] for f in codec.BY_NAME["CONFIG"].fields]
    assert codec.ERROR_NAMES[err.fields["code"]] == "BAD_CONFIG" and b.fw.state == fwm.IDLE
    assert names[err.fields["field"]] == field


def test_a_config_that_fails_midway_leaves_the_old_one_whole_and_internal_needs_a_new_one(
    monkeypatch,
):
    b = Bench()
    b.hello()
    b.configure()
    before = (list(b.fw.amin), list(b.fw.timeout), [p.kp_q for p in b.fw.pd], b.fw.config)
    calls = []
    real = fwm.PD.configure

    def configure(pd, *args):
        calls.append(1)
        if len(calls) == 2:  # the heap runs out while configuring the second joint
            raise MemoryError
        return real(pd, *args)

    monkeypatch.setattr(fwm.PD, "configure", configure)
    with pytest.raises(MemoryError):
        b.configure(kp=(1000.0, 2000.0), angle_min=(0.1, 0.1), timeout_ms=(300, 300))
    b.fw.fault(fwm.F_INTERNAL, b.now)  # what the main loop does with a stray exception
    assert (list(b.fw.amin), list(b.fw.timeout), [p.kp_q for p in b.fw.pd], b.fw.config) == (
        before[:3] + (None,)
    )
    # INTERNAL is a HARDWARE fault: no CLEAR_FAULTS undoes it, only a reset
    err = _one(b.send("CLEAR_FAULTS", {"mask": 0xFFFF}), "ERROR")
    assert codec.ERROR_NAMES[err.fields["code"]] == "NEEDS_RESET"
    assert int(err.fields["value"]) == fwm.F_INTERNAL and b.fw.state == fwm.FAULT
    err = _one(b.send("ARM", {"joint_mask": 3}), "ERROR")
    assert codec.ERROR_NAMES[err.fields["code"]] == "BAD_STATE"


def _bad_config(b, over):
    from host.link.configure import config_fields
    from host.rig import load_rig

    fields = config_fields(load_rig())
    fields.update(over)
    return b.send("CONFIG", fields, check=False)


def test_armed_outputs_stay_safe_until_fresh_data_then_pd_drives():
    b = Bench()
    b.ready()
    assert b.fw.state == fwm.ARMED
    b.advance(50)
    assert b.hw.last == SAFE
    b.stream(meas=(math.pi / 2, 0.0), setpoint=(math.pi / 2, 0.3))
    b.tick()
    assert b.fw.state == fwm.STREAMING
    pump, vent = b.hw.last
    assert pump[2] == 10000 and vent[2] == 0  # elbow far below setpoint: full inflation
    assert pump[0] == pump[1] == 0  # shoulder on target: holds
    tel = _one(b.frames(), "TELEMETRY")
    assert tel.fields["state"] == fwm.STREAMING and tel.fields["pump"][2] == pytest.approx(100.0)


def test_stale_stream_faults_safe_within_timeout_plus_one_tick():
    b = Bench()
    b.ready()
    b.stream(meas=(1.0, 0.2), setpoint=(1.2, 0.4))
    t_last = b.now
    for _ in range(40):
        b.tick()
        if b.fw.state == fwm.FAULT:
            break
    waited = (b.now - t_last) & ((1 << 30) - 1)
    assert b.fw.state == fwm.FAULT and b.hw.last == SAFE
    # safe on the tick before the age would pass the timeout: never later than it
    assert 200 - b.fw.period_us // 1000 < waited <= 200
    assert b.fw.faults & codec.FAULT_BITS["STALE_MEASUREMENT"]
    # sticky: more data does not clear it; only CLEAR_FAULTS does
    b.stream(meas=(1.0, 0.2), setpoint=(1.2, 0.4))
    b.tick()
    assert b.fw.state == fwm.FAULT and b.hw.last == SAFE
    _one(b.send("CLEAR_FAULTS", {"mask": 0xFFFF}), "ACK")
    assert b.fw.state == fwm.CONFIGURED and b.fw.faults == 0


def _host_t(b, delay_ms=0):
    """The host's t_ms of data sent ``delay_ms`` before now, on its own 2**32 clock."""
    return (b.now + b.host_offset - delay_ms) & 0xFFFFFFFF


@pytest.mark.parametrize("host_offset", [0, 0xFFFFFFFF - 300, 123456789])
def test_delayed_stream_data_is_aged_by_when_it_was_sent(host_offset):
    # A backlog (line noise, a slow reader) delivers frames late and ever later: the
    # board must never drive from data older than the timeout, whatever the bytes did.
    b = Bench()
    b.host_offset = host_offset  # any host clock, across its 2**32 wrap
    b.ready()
    for _ in range(50):
        b.stream(meas=(1.0, 0.2), setpoint=(1.2, 0.4))
        b.tick()
    assert b.fw.state == fwm.STREAMING
    t_fresh = b.now  # the last data sent on time
    for k in range(1, 60):  # from now on each frame waits 6 ms more than the one before
        frames = b.stream(meas=(1.0, 0.2), setpoint=(1.2, 0.4), t_ms=_host_t(b, 6 * k))
        b.tick()
        sent = (t_fresh + 10 * k - 6 * k) & ((1 << 30) - 1)  # when this frame's data was sent
        if b.fw.state == fwm.STREAMING:
            assert ((b.now - sent) & ((1 << 30) - 1)) < 200
            assert max(_one(frames + b.frames(), "TELEMETRY").fields["meas_age_ms"]) < 200
        else:
            break
    assert b.fw.state == fwm.FAULT and b.hw.last == SAFE
    assert b.fw.faults & codec.FAULT_BITS["STALE_MEASUREMENT"]


def test_a_frame_older_than_the_timeout_on_arrival_is_refused():
    b = Bench()
    b.ready()
    b.stream(meas=(1.0, 0.2), setpoint=(1.2, 0.4))
    b.tick()
    err = _one(b.stream(meas=(1.1, 0.3), setpoint=(1.3, 0.5), t_ms=_host_t(b, 250)), "ERROR")
    assert codec.ERROR_NAMES[err.fields["code"]] == "TOO_OLD" and err.fields["value"] == 250
    assert list(b.fw.meas) == [10000, 2000] and list(b.fw.sp) == [12000, 4000]


@pytest.mark.parametrize("ppm", [-500, 500])
def test_a_drifting_host_clock_streams_for_minutes_and_a_new_hello_resets_the_estimate(ppm):
    b = Bench()
    b.ready()
    host = float(b.now + b.host_offset)  # the clock the HELLO was stamped by
    for _ in range(30000):  # 5 minutes at 100 Hz, the host's clock off by ppm
        host += 10 * (1 + ppm * 1e-6)
        b.stream(meas=(1.0, 0.2), setpoint=(1.2, 0.4), t_ms=int(host) & 0xFFFFFFFF)
        b.tick()
        assert b.fw.state == fwm.STREAMING
    # a host's restart: another clock, a new HELLO, the same board
    _one(b.send("DISARM"), "ACK")
    b.host_offset = 777
    b.hello()
    b.send("ARM", {"joint_mask": 3})
    b.stream(meas=(1.0, 0.2), setpoint=(1.2, 0.4))
    b.tick()
    assert b.fw.state == fwm.STREAMING and b.fw.rx_refused == 0


@pytest.mark.parametrize("loop_hz, timeout_ms", [(100, 200), (1000, 20), (10, 200), (333, 37)])
@pytest.mark.parametrize("phase_ms", [0, 1, 3, 7])
def test_safe_by_the_timeout_whatever_the_phase_of_the_last_data(loop_hz, timeout_ms, phase_ms):
    b = Bench()
    b.hello()
    _one(b.configure(loop_hz=loop_hz, timeout_ms=(timeout_ms, timeout_ms)), "CONFIG_REPLY")
    b.send("ARM", {"joint_mask": 3})
    b.stream(meas=(1.0, 0.2), setpoint=(1.2, 0.4))
    b.tick()
    b.now = (b.now + phase_ms) & ((1 << 30) - 1)  # the last data lands between two ticks
    b.stream(meas=(1.0, 0.2), setpoint=(1.2, 0.4))
    t_last = b.now
    period = b.fw.period_us / 1000
    while b.fw.state == fwm.STREAMING:
        b.tick()
    waited = (b.now - t_last) & ((1 << 30) - 1)
    assert b.fw.state == fwm.FAULT and timeout_ms - period < waited <= timeout_ms


def test_a_timeout_shorter_than_two_ticks_is_refused():
    b = Bench()
    b.hello()
    err = _one(b.configure(loop_hz=10, timeout_ms=(200, 150)), "ERROR")
    names = [f[0] for f in codec.BY_NAME["CONFIG"].fields]
    assert codec.ERROR_NAMES[err.fields["code"]] == "BAD_CONFIG"
    assert (names[err.fields["field"]], err.fields["element"]) == ("timeout_ms", 1)


def test_invalid_measurements_do_not_refresh_the_timeout():
    b = Bench()
    b.ready()
    b.stream(meas=(1.0, 0.2), setpoint=(1.2, 0.4))
    for _ in range(30):  # setpoints keep coming, but the elbow's measurement is invalid
        b.stream(meas=(1.0, 0.2), setpoint=(1.2, 0.4), valid=0b01)
        b.tick()
    assert b.fw.state == fwm.FAULT
    assert b.fw.faults == codec.FAULT_BITS["STALE_MEASUREMENT"]


def test_out_of_range_setpoint_is_refused_and_last_good_stays():
    b = Bench()
    b.ready()
    b.stream(meas=(1.0, 0.2), setpoint=(1.2, 0.4))
    err = _one(b.stream(meas=(1.0, 0.2), setpoint=(1.2, 1.7)), "ERROR")
    assert codec.ERROR_NAMES[err.fields["code"]] == "OUT_OF_RANGE"
    assert codec.BY_NAME["STREAM"].fields[err.fields["field"]].name == "setpoint"
    assert err.fields["element"] == 1
    assert err.fields["value"] == pytest.approx(1.7, abs=1e-4)
    assert list(b.fw.sp) == [12000, 4000]
    assert b.fw.rx_refused == 1


def test_a_bad_setpoint_keeps_the_fresh_measurements_beside_it():
    b = Bench()
    b.ready()
    b.stream(meas=(1.0, 0.2), setpoint=(1.2, 0.4))
    b.tick()
    b.stream(meas=(1.1, 0.3), setpoint=(1.2 + 1e-4, 1.5708 + 1e-4))  # elbow one count over
    assert list(b.fw.sp) == [
        12001,
        4000,
    ]  # the shoulder's setpoint counts, the elbow's old one stays
    assert list(b.fw.meas) == [11000, 3000]  # both fresh measurements are taken
    t0 = b.now
    for _ in range(40):  # the elbow's setpoint stays bad: it goes stale, measurements do not
        b.stream(meas=(1.1, 0.3), setpoint=(1.2, 1.6))
        b.tick()
        if b.fw.state == fwm.FAULT:
            break
    assert b.fw.faults == codec.FAULT_BITS["STALE_SETPOINT"] and b.hw.last == SAFE
    assert ((b.now - t0) & ((1 << 30) - 1)) <= 200


def test_measurement_beyond_range_and_margin_faults_safe_at_once():
    b = Bench()
    b.ready()
    b.stream(meas=(1.0, 1.0), setpoint=(1.0, 1.5))
    b.tick()
    assert b.hw.last[0][2] == 10000 and b.hw.last[1][2] == 0  # elbow pumping, vent closed
    n = len(b.hw.writes)
    err = _one(b.stream(meas=(1.0, 2.0), setpoint=(1.0, 1.5)), "ERROR")  # past max + margin
    assert codec.BY_NAME["STREAM"].fields[err.fields["field"]].name == "meas"
    assert err.fields["element"] == 1
    # safe before the next tick, with a fault of its own
    assert len(b.hw.writes) > n and b.hw.last == SAFE
    assert b.fw.state == fwm.FAULT and b.fw.faults == codec.FAULT_BITS["MEAS_OUT_OF_RANGE"]


def test_measurement_beyond_margin_of_an_unarmed_joint_is_refused_only():
    b = Bench()
    b.hello()
    b.configure()
    b.send("ARM", {"joint_mask": 1})
    err = _one(b.stream(meas=(1.0, -0.5), setpoint=(1.2, 0.4)), "ERROR")
    assert codec.BY_NAME["STREAM"].fields[err.fields["field"]].name == "meas"
    assert err.fields["element"] == 1
    assert b.fw.state == fwm.ARMED and b.fw.meas[0] == 10000


@pytest.mark.parametrize(
    "data, code",
    [
        (b"\x05\x01\x02\x00", "BAD_COBS"),
        (b"\x01" * 400 + b"\x00", "TOO_LONG"),
        (
            _cobs.encode(codec.encode_payload("PING", 1, 0, {"token": 1})[:-1] + b"\x99") + b"\x00",
            "BAD_CHECKSUM",
        ),
        (_cobs.encode(codec.encode_payload("PING", 1, 0, {"token": 1})[:8]) + b"\x00", "TOO_SHORT"),
    ],
)
def test_corrupt_frames_get_error_replies_and_count(data, code):
    b = Bench()
    b.feed(data)
    err = _one(b.frames(), "ERROR")
    assert codec.ERROR_NAMES[err.fields["code"]] == code
    assert b.fw.rx_bad == 1 and b.hw.last == SAFE


def test_unknown_type_and_wrong_direction():
    b = Bench()
    payload = bytearray(codec.encode_payload("PING", 3, 0, {"token": 1}))
    payload[1] = 0x7E
    codec.seal(payload, len(payload))
    b.feed(_cobs.encode(bytes(payload)) + b"\x00")
    assert codec.ERROR_NAMES[_one(b.frames(), "ERROR").fields["code"]] == "UNKNOWN_TYPE"
    assert (
        codec.ERROR_NAMES[_one(b.send("PONG", {"token": 5}), "ERROR").fields["code"]]
        == "WRONG_DIRECTION"
    )


def test_partial_frame_times_out():
    b = Bench()
    b.feed(b"\x07\x01\x02")
    b.advance(50)
    b.fw.rx_idle(b.now)
    assert b.fw.rx_bad == 0
    b.advance(100)
    b.fw.rx_idle(b.now)
    assert codec.ERROR_NAMES[_one(b.frames(), "ERROR").fields["code"]] == "INCOMPLETE"


def _quiet(b, ms=60):
    """Let ``ms`` pass with no byte on the line (and the loop's rx_idle running)."""
    for _ in range(ms // 10):
        b.now = (b.now + 10) & ((1 << 30) - 1)
        b.fw.rx_idle(b.now)


@pytest.mark.parametrize("escape", [b"\x03\x03", b"\r\x03"])
def test_repl_escape_alone_on_a_quiet_line_goes_to_the_repl_when_idle(escape):
    b = Bench()
    b.hello()
    b.configure()
    _quiet(b)
    b.feed(escape)
    assert not b.fw.exit_requested  # what follows decides
    _quiet(b)
    assert b.fw.exit_requested and b.hw.last == SAFE


def test_mpremote_escape_is_taken_at_once_and_leaves_its_ctrl_a_for_the_repl():
    b = Bench()
    _quiet(b)
    results = [b.fw.rx_byte(x, b.now) for x in b"\r\x03\r"]
    assert results == [0, 0, fwm.ESCAPE] and b.fw.exit_requested  # the \x01 stays unread


@pytest.mark.parametrize("state", ["ARMED", "STREAMING", "OPEN_LOOP"])
@pytest.mark.parametrize("escape", [b"\x03\x03", b"\r\x03", b"\r\x03\r\x01"])
def test_no_escape_from_the_byte_stream_while_active(state, escape):
    b = Bench()
    b.hello()
    b.configure()
    if state == "OPEN_LOOP":
        b.send("OPEN_LOOP", {"pump": (0, 0, 10, 0), "vent": (0, 0, 0, 0), "duration_ms": 1000})
    else:
        b.send("ARM", {"joint_mask": 3})
        if state == "STREAMING":
            b.stream(meas=(1.0, 0.2), setpoint=(1.2, 0.4))
            b.tick()
    assert b.fw.state == codec.STATE_CODES[state]
    _quiet(b, 40)
    b.feed(escape)
    _quiet(b, 60)
    assert not b.fw.exit_requested


@pytest.mark.parametrize("junk", [b"\x00\x03\x03", b"\x00\r\x03", b"\x11\x00\r\x03\r\x01"])
def test_escape_bytes_inside_line_noise_are_no_escape(junk):
    b = Bench()
    _quiet(b)
    b.feed(b"\x22\x07" + junk)  # no silence before the escape bytes
    _quiet(b)
    assert not b.fw.exit_requested
    b.feed(b"\x00")
    _quiet(b)
    b.feed(b"\x03\x03x")  # after a silence, but followed at once by something else
    _quiet(b)
    assert not b.fw.exit_requested
    b.feed(b"\x00")
    assert _one(b.send("PING", {"token": 9}), "PONG").fields["token"] == 9


def test_repl_bytes_inside_a_frame_are_data():
    b = Bench()
    b.feed(b"\x05\x03\x03\x03")  # 0x03 0x03 not at a frame start
    assert not b.fw.exit_requested


def test_repl_command_needs_the_magic():
    b = Bench()
    b.hello()
    err = _one(b.send("REPL", {"magic": 1}), "ERROR")
    assert codec.ERROR_NAMES[err.fields["code"]] == "OUT_OF_RANGE" and not b.fw.exit_requested
    _one(b.send("REPL", {"magic": 0x4C504552}), "ACK")
    assert b.fw.exit_requested


def test_open_loop_runs_for_its_duration_then_goes_safe():
    b = Bench()
    b.hello()
    b.configure()
    _one(
        b.send(
            "OPEN_LOOP", {"pump": (0, 0, 60.0, 0), "vent": (0, 0, 0, 100.0), "duration_ms": 300}
        ),
        "ACK",
    )
    b.tick()
    assert b.hw.last[0] == (0, 0, 6000, 0)
    for _ in range(2):  # the host keeps talking during the run
        b.advance(140)
        b.send("PING", {"token": 1})
    assert b.fw.state == fwm.OPEN_LOOP
    b.advance(10)
    assert b.fw.state == fwm.CONFIGURED and b.hw.last == SAFE


def test_open_loop_faults_safe_when_the_host_goes_quiet():
    b = Bench()
    b.hello()
    b.configure()
    _one(
        b.send("OPEN_LOOP", {"pump": (0, 0, 60.0, 0), "vent": (0, 0, 0, 0), "duration_ms": 5000}),
        "ACK",
    )
    b.advance(190)
    assert b.fw.state == fwm.OPEN_LOOP and b.hw.last[0][2] == 6000
    b.advance(10)  # safe by the timeout, not a tick after it
    assert b.fw.state == fwm.FAULT and b.hw.last == SAFE
    assert b.fw.faults == codec.FAULT_BITS["STALE_SETPOINT"]


def test_open_loop_is_not_kept_alive_by_refused_frames_or_its_own_echo():
    b = Bench()
    b.hello()
    b.configure()
    _one(
        b.send("OPEN_LOOP", {"pump": (0, 0, 60.0, 0), "vent": (0, 0, 0, 0), "duration_ms": 5000}),
        "ACK",
    )
    for _ in range(10):  # a TX-RX loop echoes the board's TELEMETRY; a confused host is refused
        b.advance(30)
        b.feed(bytes(b.fw.tel_wire))  # the board's own last TELEMETRY, back at it
        b.send("ARM", {"joint_mask": 3})
        b.stream(meas=(1.0, 0.2), setpoint=(1.2, 0.4))
        if b.fw.state != fwm.OPEN_LOOP:
            break
    assert b.fw.state == fwm.FAULT and b.fw.faults == codec.FAULT_BITS["STALE_SETPOINT"]
    assert b.hw.last == SAFE


def test_a_pressure_cap_on_a_channel_without_sensor_is_refused():
    b = Bench()
    b.hello()
    err = _one(b.configure(pressure_cap=(0.0, 0.0, 50.0, 0.0)), "ERROR")
    names = [f[0] for f in codec.BY_NAME["CONFIG"].fields]
    assert codec.ERROR_NAMES[err.fields["code"]] == "BAD_CONFIG"
    assert (names[err.fields["field"]], err.fields["element"]) == ("pressure_cap", 2)
    assert b.fw.state == fwm.IDLE


def test_partial_frame_overflow_recovers_after_idle_and_noise_is_no_escape():
    b = Bench()
    b.feed(b"\x11" * 200)  # noise, no delimiter: overflows the receive buffer
    b.feed(b"\x03\x03")  # inside the overflowed run: data, not the REPL escape
    assert not b.fw.exit_requested
    b.advance(150)
    b.fw.rx_idle(b.now)
    assert _one(b.send("PING", {"token": 9}), "PONG").fields["token"] == 9


def test_open_loop_refuses_both_channels_of_a_bidirectional_actuator():
    b = Bench()
    b.hello()
    b.configure()
    err = _one(
        b.send("OPEN_LOOP", {"pump": (50, 50, 0, 0), "vent": (0, 0, 0, 0), "duration_ms": 100}),
        "ERROR",
    )
    assert codec.ERROR_NAMES[err.fields["code"]] == "OUT_OF_RANGE" and b.fw.state == fwm.CONFIGURED


@pytest.mark.parametrize("pumped, other", [(0, 1), (1, 0)])
def test_open_loop_refuses_pumping_a_chamber_against_its_sealed_antagonist(pumped, other):
    b = Bench()
    b.hello()
    b.configure()
    pump = [0.0] * 4
    pump[pumped] = 50.0
    vent = [0.0, 0.0, 0.0, 100.0]
    vent[other] = 40.0  # partly open is not open
    err = _one(b.send("OPEN_LOOP", {"pump": pump, "vent": vent, "duration_ms": 100}), "ERROR")
    assert codec.ERROR_NAMES[err.fields["code"]] == "OUT_OF_RANGE" and b.fw.state == fwm.CONFIGURED
    assert codec.BY_NAME["OPEN_LOOP"].fields[err.fields["field"]].name == "vent"
    assert err.fields["element"] == other
    vent[other] = 100.0  # what STREAMING does: the antagonist vents fully
    _one(b.send("OPEN_LOOP", {"pump": pump, "vent": vent, "duration_ms": 100}), "ACK")


def test_open_loop_longer_than_allowed_is_refused():
    b = Bench()
    b.hello()
    b.configure()
    err = _one(
        b.send("OPEN_LOOP", {"pump": (0, 0, 10, 0), "vent": (0, 0, 0, 0), "duration_ms": 20000}),
        "ERROR",
    )
    assert codec.BY_NAME["OPEN_LOOP"].fields[err.fields["field"]].name == "duration_ms"


# a 0..65.4 kPa sensor (the default calibration's full scale), -2 kPa below its zero output
SENSOR = (-20, 654)


def test_overpressure_faults_and_vents():
    b = Bench(pressure_range=(SENSOR, SENSOR, SENSOR, None))
    b.hw.pressures = [0, 0, 0, -1]  # sensors on the three used channels
    b.hello()
    b.configure(pressure_cap=(50.0, 50.0, 50.0, 0.0))
    b.send("ARM", {"joint_mask": 3})
    b.stream(meas=(1.0, 0.2), setpoint=(1.2, 0.4))
    b.tick()
    b.hw.pressures[2] = 510  # 51.0 kPa
    b.tick()
    assert b.fw.state == fwm.FAULT and b.fw.faults & codec.FAULT_BITS["OVERPRESSURE"]
    assert b.hw.last == SAFE


@pytest.mark.parametrize("cap_kpa, ok", [(65.3, True), (65.4, False), (500.0, False)])
def test_a_cap_at_or_above_the_sensors_full_scale_is_refused(cap_kpa, ok):
    b = Bench(pressure_range=(SENSOR, SENSOR, SENSOR, None))
    b.hw.pressures = [0, 0, 0, -1]
    r = _one(b.hello(), "HELLO_REPLY")
    assert r.fields["pressure_full_scale"] == pytest.approx((65.4, 65.4, 65.4, 0.0))
    frames = b.configure(pressure_cap=(cap_kpa, cap_kpa, cap_kpa, 0.0))
    if ok:
        _one(frames, "CONFIG_REPLY")
        return
    err = _one(frames, "ERROR")
    names = [f[0] for f in codec.BY_NAME["CONFIG"].fields]
    assert codec.ERROR_NAMES[err.fields["code"]] == "BAD_CONFIG"
    assert (names[err.fields["field"]], err.fields["element"]) == ("pressure_cap", 0)


def test_a_cap_is_refused_when_the_sensor_range_is_unknown():
    b = Bench()  # no range declared: a sensor is there, its full scale is not known
    b.hw.pressures = [0, 0, 0, -1]
    b.hello()
    assert (
        codec.ERROR_NAMES[
            _one(b.configure(pressure_cap=(50.0, 50.0, 50.0, 0.0)), "ERROR").fields["code"]
        ]
        == "BAD_CONFIG"
    )


@pytest.mark.parametrize("reading", [-400, 654, 700])
def test_an_unplugged_or_railed_sensor_faults_after_three_ticks(reading):
    b = Bench(pressure_range=(SENSOR, SENSOR, SENSOR, None))
    b.hw.pressures = [0, 0, 0, -1]
    b.hello()
    b.configure(pressure_cap=(50.0, 50.0, 50.0, 0.0))
    b.send("ARM", {"joint_mask": 3})
    b.stream(meas=(1.0, 0.2), setpoint=(1.0, 0.2))
    b.tick()
    b.hw.pressures[1] = reading
    if reading < 0:  # below the cap: only the plausibility window can see it, debounced
        b.tick()
        b.tick()
        assert b.fw.state == fwm.STREAMING
    b.tick()
    assert b.fw.state == fwm.FAULT and b.hw.last == SAFE
    want = "PRESSURE_SENSOR" if reading < 0 else "OVERPRESSURE"
    assert b.fw.faults & codec.FAULT_BITS[want]


@pytest.mark.parametrize("command", ["ARM", "OPEN_LOOP"])
def test_energised_to_vent_valves_refuse_to_drive_anything(command):
    fields = (
        {"joint_mask": 3}
        if command == "ARM"
        else {"pump": (0, 0, 10, 0), "vent": (0, 0, 0, 0), "duration_ms": 100}
    )
    b = Bench(vent_energised=True)
    b.hello()
    b.configure()
    err = _one(b.send(command, fields), "ERROR")
    assert codec.ERROR_NAMES[err.fields["code"]] == "NOT_FAIL_SAFE"
    assert b.fw.state == fwm.CONFIGURED and b.hw.last == SAFE
    b = Bench(vent_energised=True, vent_path=True)  # a declared hardware vent path
    b.hello()
    b.configure()
    _one(b.send(command, fields), "ACK")


def test_an_unexpected_watchdog_reset_blocks_arm_until_a_reset():
    b = Bench(wdt_reset=True)
    assert b.fw.state == fwm.FAULT and b.fw.faults == codec.FAULT_BITS["WATCHDOG_RESET"]
    assert b.hw.last == SAFE
    assert _one(b.hello(), "HELLO_REPLY").fields["faults"] == codec.FAULT_BITS["WATCHDOG_RESET"]
    b.configure()
    err = _one(b.send("ARM", {"joint_mask": 3}), "ERROR")
    assert codec.ERROR_NAMES[err.fields["code"]] == "BAD_STATE"
    err = _one(b.send("CLEAR_FAULTS", {"mask": 0xFFFF}), "ERROR")
    assert codec.ERROR_NAMES[err.fields["code"]] == "NEEDS_RESET"
    assert b.fw.faults == codec.FAULT_BITS["WATCHDOG_RESET"] and b.hw.last == SAFE


def test_error_replies_are_rate_limited_per_second_across_the_tick_wrap():
    b = Bench()
    garbage = b"\x05\x01\x02\x00" * 50
    b.feed(garbage)
    assert sum(f.msg == "ERROR" for f in b.frames()) == 20
    assert b.fw.rx_bad == 50  # all counted, only 20 answered
    b.advance(1010)  # past the 2**30 tick wrap
    b.feed(garbage)
    assert sum(f.msg == "ERROR" for f in b.frames()) == 20


def test_line_noise_does_not_hide_a_refused_command():
    b = Bench()
    b.hello()
    b.feed(b"\x05\x01\x02\x00" * 50)  # noise: uses up the budget for dropped frames
    assert sum(f.msg == "ERROR" for f in b.frames()) == 20
    err = _one(b.send("ARM", {"joint_mask": 3}), "ERROR")  # not configured: refused
    assert codec.ERROR_NAMES[err.fields["code"]] == "BAD_STATE"


def test_channel_used_twice_names_the_field_and_channel():
    b = Bench()
    b.hello()
    err = _one(_bad_config(b, {"act_a": (0, 1)}), "ERROR")
    names = [f[0] for f in codec.BY_NAME["CONFIG"].fields]
    assert names[err.fields["field"]] == "act_a" and err.fields["element"] == 1
    assert err.fields["value"] == 1.0


def test_disarm_is_immediate_and_telemetry_lingers():
    b = Bench()
    b.ready()
    b.stream(meas=(1.0, 0.2), setpoint=(1.2, 0.4))
    b.tick()
    _one(b.send("DISARM"), "ACK")
    assert b.hw.last == SAFE and b.fw.state == fwm.CONFIGURED
    b.advance(500)
    assert _one(b.frames(), "TELEMETRY").fields["state"] == fwm.CONFIGURED
    b.advance(600)
    b.frames()
    b.advance(200)
    assert b.frames() == []


@given(st.lists(st.binary(min_size=0, max_size=80), max_size=60))
@settings(max_examples=200, deadline=None)
def test_random_frames_never_break_the_firmware(chunks):
    b = Bench()
    b.ready()
    for c in chunks:
        b.feed(c + b"\x00")
        b.tick()
    b.fw.exit_requested = False
    r = _one(b.hello(), "HELLO_REPLY")
    assert r.fields["boot_id"] == 42


def _pins_between(writes):
    """Every state the pins pass through when each write sets pump 0, vent 0, pump 1, ..."""
    pump, vent = list(writes[0][0]), list(writes[0][1])
    for p, v in writes[1:]:
        for ch in range(len(p)):
            pump[ch] = p[ch]
            yield tuple(pump)
            vent[ch] = v[ch]
            yield tuple(pump)


@pytest.mark.parametrize("act_a, act_b", [((0, 2), (1, 255)), ((1, 2), (0, 255))])
def test_a_reversing_bidirectional_joint_never_has_both_pumps_on_between_writes(act_a, act_b):
    b = Bench()
    b.hello()
    _one(b.configure(act_a=act_a, act_b=act_b), "CONFIG_REPLY")
    b.send("ARM", {"joint_mask": 3})
    for k in range(20):  # the shoulder's error flips sign every tick
        b.stream(meas=(1.0 + (0.1 if k % 2 else -0.1), 0.2), setpoint=(1.0, 0.2))
        b.tick()
    assert b.fw.state == fwm.STREAMING
    assert any(p[0] for p, _v in b.hw.writes) and any(p[1] for p, _v in b.hw.writes)
    assert not any(p[0] and p[1] for p in _pins_between(b.hw.writes))


@given(st.lists(st.tuples(st.floats(-0.5, 2.0), st.floats(0.0, 1.5707)), min_size=1, max_size=40))
@settings(max_examples=200, deadline=None)
def test_bidirectional_channels_never_both_inflate(seq):
    b = Bench()
    b.ready()
    for meas_s, sp_s in seq:
        b.stream(meas=(meas_s, 0.3), setpoint=(sp_s, 0.3))
        b.tick()
        pump, _vent = b.hw.last
        assert not (pump[0] > 0 and pump[1] > 0)


def test_a_loop_rate_above_the_measured_capacity_is_refused_and_hello_reports_it():
    b = Bench()
    b.fw.set_tick_capacity_hz(250)
    assert _one(b.hello(), "HELLO_REPLY").fields["tick_capacity_hz"] == 250
    err = _one(b.configure(loop_hz=400), "ERROR")
    assert codec.ERROR_NAMES[err.fields["code"]] == "BAD_CONFIG"
    assert err.fields["field"] == codec.field_index("CONFIG", "loop_hz")
    assert b.fw.state == fwm.IDLE  # refused: the last good state stays
    assert _one(b.configure(loop_hz=200), "CONFIG_REPLY").fields["loop_hz"] == 200


def test_an_unmeasured_capacity_refuses_no_rate():
    b = Bench()
    b.hello()
    assert _one(b.configure(loop_hz=1000), "CONFIG_REPLY").fields["loop_hz"] == 1000
