"""The firmware on the emulated board, through the real pseudo-terminal with pyserial.

These are the board's safety rules measured end to end: the emulator's trace
(its own clock, every PWM change) is the ground truth.
"""

from __future__ import annotations

import csv
import subprocess
import sys
import time
from pathlib import Path

import pytest
import serial
from cobs import cobs as ref_cobs

from host.emulator import start_emulator
from host.faultsuite.catalogue import fuzzed_frames
from host.link.framing import Link
from host.link.reset import reset_board
from host.link.session import Session
from host.rig import load_rig
from protocol import codec

pytestmark = pytest.mark.realtime  # against the wall clock: tests/conftest.py

PUMPS = (2, 3, 4, 5)
VENTS = (6, 7, 8, 9)  # normally-open: duty 0 = vent open


SESSION = 0  # the session raw frames carry (a test sets its link's)


def read_trace(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def duties_over_time(rows):
    """[(t, {pin: duty})] after every PWM change."""
    state: dict[int, float] = {}
    out = []
    for r in rows:
        if r["event"] == "pwm":
            state[int(r["pin"])] = float(r["value"])
            out.append((float(r["t_s"]), dict(state)))
    return out


def is_safe(duties: dict[int, float]) -> bool:
    return all(duties.get(p, 0.0) == 0.0 for p in PUMPS + VENTS)


def ready_session(port: str) -> tuple[Link, Session]:
    link = Link(port)
    s = Session(link, load_rig())
    s.hello()
    s.configure()
    return link, s


def test_mpremote_flashes_a_blank_board_and_the_firmware_answers_hello(tmp_path):
    with start_emulator(tmp_path, extra_args=["--blank"]) as emu:
        res = subprocess.run(
            [sys.executable, "-m", "host", "flash", "--port", emu.port],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert res.returncode == 0, res.stdout + res.stderr
        assert (emu.flash / "main.py").is_file() and (
            emu.flash / "protocol" / "codec.mpy"
        ).is_file()
        assert not (emu.flash / "protocol" / "dump.py").exists()  # host-only tools stay home
        time.sleep(0.5)  # the reset boots the flashed main.py
        with Link(emu.port) as link:
            info = Session(link, load_rig()).hello()
        assert info.proto_hash == codec.protocol_hash() and info.state == "IDLE"


def test_flash_reaches_the_repl_of_a_board_running_the_firmware(tmp_path):
    with start_emulator(tmp_path) as emu:  # default flash: the firmware is running
        with Link(emu.port) as link:
            Session(link, load_rig()).hello()
        res = subprocess.run(
            [sys.executable, "-m", "host", "flash", "--port", emu.port],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert res.returncode == 0, res.stdout + res.stderr
        assert "firmware stopped" in res.stdout
        time.sleep(0.5)
        with Link(emu.port) as link:
            assert Session(link, load_rig()).hello().state == "IDLE"


def test_after_arming_the_repl_command_resets_into_a_repl_without_watchdog(tmp_path):
    from tests.support.emulator_fixtures import RawRepl

    trace = tmp_path / "trace.csv"
    with start_emulator(tmp_path, trace=trace) as emu:
        link, s = ready_session(emu.port)
        with link:
            s.arm()  # starts the hardware watchdog
            s.stream((1.0, 0.1), (True, True), (1.0, 0.1))
            time.sleep(0.1)
            link.request("REPL", {"magic": 0x4C504552}, "ACK")
        time.sleep(2.5)  # more than WDT_TIMEOUT_MS
        repl = RawRepl(emu.port)
        try:
            repl.enter(soft_reset=True)  # as mpremote may: a soft reset must not matter
            time.sleep(1.5)
            out, err = repl.exec("print('at the REPL')")
        finally:
            repl.close()
        assert err == "" and out.strip() == "at the REPL"
        assert not (emu.flash / "repl_next_boot").exists()  # one boot only
    events = [(r["event"], r["detail"]) for r in read_trace(trace)]
    assert ("wdt_timeout", "") not in events
    hard = [d for e, d in events if e == "reset" and d != "soft"]
    assert hard == ["power_on", "machine.reset"]  # then no watchdog reset, even after a soft reset


def test_plain_mpremote_reaches_the_repl_of_a_board_that_was_armed_first_time(tmp_path):
    # The escape is never taken while armed: the stream stops, the board faults safe on stale
    # data, then mpremote's own \r\x03 is the escape; the firmware (its watchdog running)
    # resets into the REPL, and the emulated line, open across the reset, carries
    # mpremote's Ctrl-A to the new boot.
    with start_emulator(tmp_path) as emu:
        link, s = ready_session(emu.port)
        with link:
            s.arm()
            s.stream((1.0, 0.1), (True, True), (1.0, 0.1))
            time.sleep(0.3)
        res = subprocess.run(
            [sys.executable, "-m", "mpremote", "connect", emu.port, "exec", "print(6 * 7)"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert res.returncode == 0 and res.stdout.strip() == "42", res.stdout + res.stderr


def test_outputs_go_safe_within_timeout_plus_one_tick_after_the_stream_stops(tmp_path):
    trace = tmp_path / "trace.csv"
    with start_emulator(tmp_path, trace=trace) as emu:
        link, s = ready_session(emu.port)
        with link:
            s.arm()
            for _ in range(50):  # elbow far from its setpoint: its pump runs
                s.stream((1.2, 0.1), (True, True), (1.2, 0.9))
                time.sleep(0.01)
            time.sleep(0.6)
            tel = s.status().fields
        assert codec.fault_names(tel["faults"]) == ["STALE_MEASUREMENT", "STALE_SETPOINT"]
    rows = read_trace(trace)
    last = max(float(r["t_s"]) for r in rows if r["event"] == "frame" and r["msg"] == "STREAM")
    timeline = duties_over_time(rows)
    assert any(d.get(4, 0) > 0.5 for t, d in timeline if t < last)  # it was driving
    t_safe = min(t for t, d in timeline if t > last and is_safe(d))
    delay_ms = (t_safe - last) * 1000
    print("safe %.1f ms after the last STREAM (timeout 200 ms, tick 10 ms)" % delay_ms)
    # the board goes safe on the tick before the age would pass the timeout, so even a
    # tick started late by most of a period keeps within timeout + one tick
    assert 190.0 - 5.0 < delay_ms <= 210.0


@pytest.mark.parametrize(
    "make, code",
    [
        (lambda: b"\x05\x01\x02\x00", "BAD_COBS"),
        (
            lambda: (
                ref_cobs.encode(codec.encode_payload("PING", 1, 0, {"token": 1})[:-1] + b"\x00")
                + b"\x00"
            ),
            "BAD_CHECKSUM",
        ),
        (lambda: codec.encode_frame("PING", 1, 0, {"token": 1})[:6] + b"\x00", "TOO_SHORT"),
        (lambda: b"\x11" * 300 + b"\x00", "TOO_LONG"),
        (lambda: _unknown_type(), "UNKNOWN_TYPE"),
        (
            lambda: codec.encode_frame(  # stamped now on the host's clock, as the link does
                "STREAM",
                9,
                int(time.monotonic() * 1000) & 0xFFFFFFFF,
                {
                    "session": SESSION,
                    "meas_age": (0, 0),
                    "meas": (1.0, 0.1),
                    "valid": 3,
                    "setpoint": (1.0, 2.0),
                    "ff": (0, 0),
                },
            ),
            "OUT_OF_RANGE",
        ),
        (
            lambda: codec.encode_frame(
                "ARM", 9, 0, {"session": SESSION, "joint_mask": 7}, check=False
            ),
            "OUT_OF_RANGE",
        ),
    ],
)
def test_bad_frames_get_error_replies_and_counts_while_outputs_stay_safe(tmp_path, make, code):
    with start_emulator(tmp_path) as emu:
        link, s = ready_session(emu.port)
        with link:
            global SESSION
            SESSION = link.session  # the frames' own session: refused for what is tested
            s.arm()
            s.stream((1.0, 0.1), (True, True), (1.0, 0.1))
            before = s.status().fields
            link.write_raw(make())
            err = link.wait_for(lambda f: f.msg == "ERROR", 2.0)
            after = s.status().fields
    assert err is not None and codec.ERROR_NAMES[err.frame.fields["code"]] == code
    bumped = after["rx_bad"] - before["rx_bad"] + after["rx_refused"] - before["rx_refused"]
    assert bumped == 1
    assert all(p == 0.0 for p in after["pump"])  # on target: no pump runs


def _unknown_type() -> bytes:
    payload = bytearray(codec.encode_payload("PING", 3, 0, {"token": 1}))
    payload[1] = 0x7E
    codec.seal(payload, len(payload))
    return ref_cobs.encode(bytes(payload)) + b"\x00"


def test_30000_random_and_mutated_frames_do_not_crash_the_firmware(tmp_path):
    # (make soak floods 1,000,000 through the fault suite's fuzz_board)
    data = fuzzed_frames(30_000, 20261213)  # the fault suite's: random and mutated frames
    with start_emulator(tmp_path) as emu:
        link, s = ready_session(emu.port)
        with link:
            # The board's receive FIFO is bounded: the flood's writes block while it works
            # through them (USB back-pressure), so they go through a port without a timeout.
            t0 = time.monotonic()
            with serial.Serial(emu.port, write_timeout=None) as flood:
                flood.write(data)
                flood.flush()
            print("flood of %d bytes taken in %.1f s" % (len(data), time.monotonic() - t0))
            deadline = time.monotonic() + 90
            info = None
            while info is None and time.monotonic() < deadline:
                try:
                    info = s.hello()
                except Exception:
                    time.sleep(0.5)
            assert info is not None, "no HELLO_REPLY after the flood"
            tel = s.status().fields
        assert emu.proc.poll() is None
    # the board dropped exactly the frames the host's own decoder calls bad (counters wrap)
    host_bad = sum(isinstance(x, codec.ProtocolError) for x in codec.FrameDecoder().feed(data))
    assert host_bad > 15_000
    assert tel["rx_bad"] == host_bad % 65536
    assert info.state in ("CONFIGURED", "FAULT", "IDLE")


_HANG_AFTER_A_FAULT = """\
import device.firmware as F
_tick = F.Firmware.tick
def tick(self, now):
    if self.boot_id == 0:  # main's capacity probe: leave it alone
        return _tick(self, now)
    if self.faults & F.F_OVERPRESSURE:
        while True:  # a hung interpreter, after a fault that must survive it
            pass
    if self.state == F.STREAMING:
        self.fault(F.F_OVERPRESSURE, now)
        return
    _tick(self, now)
F.Firmware.tick = tick
exec(open('main.py').read())
"""


def test_an_unfed_watchdog_boots_into_fault_with_the_faults_it_had_and_arm_waits(tmp_path):
    from tests.support.emulator_fixtures import RawRepl

    trace = tmp_path / "trace.csv"
    with start_emulator(tmp_path, trace=trace) as emu:
        with Link(emu.port) as link:
            Session(link, load_rig()).hello()  # the REPL command needs a session
            link.request("REPL", {"magic": 0x4C504552}, "ACK")  # idle: straight to the REPL
        time.sleep(0.3)
        repl = RawRepl(emu.port)
        try:
            repl.enter()
            repl.send(_HANG_AFTER_A_FAULT)  # the firmware, with a tick that hangs
        finally:
            repl.close()
        link, s = ready_session(emu.port)
        with link:
            s.arm()
            s.stream((1.0, 0.1), (True, True), (1.0, 0.1))
            time.sleep(1.0)  # the watchdog fires 200 ms into the hang; the board reboots
            info = s.hello()
            assert info.state == "FAULT"
            assert set(info.faults) == {"WATCHDOG_RESET", "OVERPRESSURE"}
            s.configure()
            with pytest.raises(Exception, match="BAD_STATE"):
                s.arm()  # refused: HARDWARE faults
            with pytest.raises(Exception, match="NEEDS_RESET"):
                s.clear_faults(
                    codec.FAULT_BITS["WATCHDOG_RESET"] | codec.FAULT_BITS["OVERPRESSURE"]
                )
        # only a reset of the firmware clears them, and the boot after it reports them
        _old, info = reset_board(emu.port, load_rig())
        assert info.state == "IDLE" and info.faults == []
        assert set(info.boot_faults) == {"WATCHDOG_RESET", "OVERPRESSURE"}
        link, s = ready_session(emu.port)
        with link:
            s.arm()
            s.disarm()
    events = [(r["event"], r["detail"]) for r in read_trace(trace)]
    assert ("reset", "wdt") in events


def test_a_requested_reset_is_not_reported_as_a_watchdog_reset(tmp_path):
    from tests.support.emulator_fixtures import RawRepl

    with start_emulator(tmp_path) as emu:
        link, s = ready_session(emu.port)
        with link:
            s.arm()  # the watchdog runs
            s.stream((1.0, 0.1), (True, True), (1.0, 0.1))
            time.sleep(0.1)
            link.request("REPL", {"magic": 0x4C504552}, "ACK")  # resets into the REPL
        time.sleep(1.0)
        repl = RawRepl(emu.port)
        try:
            repl.enter()
            repl.send("import machine\nmachine.reset()")  # as `mpremote reset` after a flash
        finally:
            repl.close()
        time.sleep(1.0)
        with Link(emu.port) as link:
            info = Session(link, load_rig()).hello()
    assert (info.state, info.faults) == ("IDLE", [])
