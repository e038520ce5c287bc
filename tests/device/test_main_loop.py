"""device/main.py's loop under CPython on a virtual clock (tests/support/fake_board.py).

The real loop, link and firmware; only the chip is faked. Each test names the
failure it guards against: a write that blocks the outputs, a raising tick that
skips the schedule and the watchdog, a slow tick that starves the link, a reset
whose cause is lost.
"""

from __future__ import annotations

import pytest

from device import firmware as fwm
from host.link.configure import config_fields
from host.rig import load_rig
from protocol import codec
from tests.support.fake_board import LoopEnv, TxPoller

pytestmark = pytest.mark.realtime  # against the wall clock: tests/conftest.py

PERIOD_MS = 10
STREAM = {"meas": (0.5, 0.2), "valid": 3, "setpoint": (0.6, 0.4), "ff": (0, 0)}


def _start_streaming(env: LoopEnv, until_ms: float, every_ms: float = PERIOD_MS) -> None:
    env.host_frame(
        0, "HELLO", {"proto_hash": codec.protocol_hash(), "proto_version": codec.VERSION}
    )
    env.host_frame(1, "CONFIG", config_fields(load_rig()))
    env.host_frame(2, "ARM", {"joint_mask": 3})
    t = 5.0
    while t < until_ms:
        env.host_frame(t, "STREAM", STREAM)
        t += every_ms


def _gaps_ms(env: LoopEnv, from_ms: float, to_ms: float) -> float:
    """The longest time between two output writes in [from_ms, to_ms]."""
    ts = [t for t, _ in env.hw.stamped if env.at_us(from_ms) <= t <= env.at_us(to_ms)]
    assert len(ts) > 2
    return max(b - a for a, b in zip(ts, ts[1:], strict=False)) / 1000


def test_a_host_that_holds_the_port_but_does_not_read_never_stalls_the_outputs(monkeypatch):
    env = LoopEnv(monkeypatch)
    _start_streaming(env, until_ms=3000)
    env.cdc.host_reading = True
    env.run(until_ms=500)
    assert env.fw.state == fwm.STREAMING
    assert env.frames(), "TELEMETRY reached the host while it read"
    env.cdc.host_reading = False  # the host still writes STREAM, but reads nothing
    env.run(until_ms=2500)
    # rp2 would have held the last duties 500 ms inside a write; here every period ran
    assert env.cdc.blocked_us == 0
    assert _gaps_ms(env, 500, 2500) <= 2 * PERIOD_MS
    assert env.fw.state == fwm.STREAMING and env.fw.faults == 0  # no spurious STALE
    assert env.link.tx_dropped > 100  # TELEMETRY that did not fit, dropped whole and counted
    assert env.fw.tx_dropped == env.link.tx_dropped  # where the firmware can report it
    env.cdc.host_reading = True
    env.host_frame(2600, "STATUS")
    env.run(until_ms=2700)
    got = env.frames()
    assert not [f for f in got if isinstance(f, codec.ProtocolError)], "a frame was cut"
    assert [f for f in got if f.msg == "TELEMETRY"], "the line recovers when the host reads"


def test_a_reply_still_fits_when_telemetry_has_filled_the_queue(monkeypatch):
    env = LoopEnv(monkeypatch)
    _start_streaming(env, until_ms=1000)
    env.cdc.host_reading = False
    env.host_frame(600, "PING", {"token": 77})
    env.run(until_ms=700)
    env.cdc.host_reading = True
    env.run(until_ms=800)
    pongs = [f for f in env.frames() if not isinstance(f, Exception) and f.msg == "PONG"]
    assert [p.fields["token"] for p in pongs] == [77]


class _BrokenTick(fwm.Firmware):
    """A firmware whose tick raises on every call once it has streamed (a bug in the tick)."""

    raised = False
    calls: list[int]

    def tick(self, now):
        self.calls.append(now)
        if self.raised or self.state == fwm.STREAMING:
            self.raised = True
            raise ValueError("a bug in the tick")
        super().tick(now)


def test_a_raising_tick_keeps_the_schedule_the_link_and_the_watchdog(monkeypatch):
    _BrokenTick.calls = []
    env = LoopEnv(monkeypatch, firmware_cls=_BrokenTick)
    _start_streaming(env, until_ms=300)
    env.host_frame(
        1500, "HELLO", {"proto_hash": codec.protocol_hash(), "proto_version": codec.VERSION}
    )
    env.run(until_ms=2000)
    assert env.fw.raised and env.fw.faults & fwm.F_INTERNAL and env.fw.state == fwm.FAULT
    # ticks stay on the period (the old loop ran 1999 back to back in a second)
    late = [t for t in env.fw.calls if t >= env.clock.ticks_ms() - 1000]
    assert 95 <= len(late) <= 101
    assert env.board.wdt is not None and not env.board.watchdog_would_reset
    # bytes are still read: the HELLO at 1.5 s is answered
    replies = [f for f in env.frames() if not isinstance(f, Exception)]
    assert [f for f in replies if f.msg == "HELLO_REPLY" and f.fields["faults"] & fwm.F_INTERNAL]
    # and the cause is kept where a watchdog reset cannot erase it
    main = env.main
    unexpected, faults, repl, ended = main.boot_faults(True, 0, env.board.carried[-1])
    assert unexpected and not repl and faults == fwm.F_INTERNAL | fwm.F_WDT == ended


def test_a_tick_slower_than_the_period_still_serves_the_link_and_faults(monkeypatch):
    env = LoopEnv(monkeypatch, tick_cost_us=14_000)  # 14 ms of work in a 10 ms period
    _start_streaming(env, until_ms=2000)
    env.host_frame(1000, "PING", {"token": 5})
    env.run(until_ms=1200)
    assert env.fw.faults & env.main.F_OVERRUN and env.fw.state == fwm.FAULT  # cannot hold it
    pongs = [f for f in env.frames() if not isinstance(f, Exception) and f.msg == "PONG"]
    assert [p.fields["token"] for p in pongs] == [5]
    assert env.fw.rx_bad == 0  # no frame was dropped half-read while ticks ran late


def test_a_tick_that_keeps_up_is_not_an_overrun_fault(monkeypatch):
    env = LoopEnv(monkeypatch, tick_cost_us=6_000)
    _start_streaming(env, until_ms=1500)
    env.run(until_ms=1400)
    assert env.fw.state == fwm.STREAMING and env.fw.faults == 0


def test_capacity_is_measured_on_a_streaming_probe_and_handed_to_the_firmware(monkeypatch):
    env = LoopEnv(monkeypatch)
    main = env.main
    got: list = []

    def link_for(line):
        link = env.hal._Link(line, env.cdc, line, TxPoller(env.cdc))
        got.append(link)
        return link

    before = len(env.cdc.pending) + len(env.cdc.received)
    hz, why = main.measure_capacity_hz(env.board, link_for)
    assert why == "" and 0 < hz
    # the probe ran the loop: its TELEMETRY went to the line as zero bytes (empty frames),
    # one whole packet a period, and nothing else of its reached the host
    sent = bytes(env.cdc.pending + env.cdc.received)[before:]
    assert len(sent) % 64 == 0 and len(sent) >= 64 * main.PROBE_PERIODS and not any(sent)
    # each read of the clock costing 1 ms more: the work per period grows, the rate falls

    class Slow:
        def __init__(self, clock, cost):
            self.clock, self.cost = clock, cost

        def ticks_us(self):
            self.clock.advance(self.cost)
            return self.clock.us & ((1 << 30) - 1)

        def ticks_ms(self):
            return self.clock.ticks_ms()

    slow, why = main.measure_capacity_hz(Slow(env.clock, 1000), link_for, period_us=50_000)
    assert why == "" and 0 < slow < hz
    # between the tick's start and the idle moment the loop reads the clock twice at least
    assert slow <= 1_000_000 // (main.CAPACITY_MARGIN * 2000)
    main.tell_capacity(env.fw, 321)
    assert env.fw.tick_capacity_hz == 321


def test_a_probe_that_cannot_stream_says_why(monkeypatch):
    env = LoopEnv(monkeypatch)
    main = env.main
    monkeypatch.setattr(main, "_PROBE_CONFIG", {**main._PROBE_CONFIG, "angle_max": (100, 100)})
    hz, why = main.measure_capacity_hz(
        env.board, lambda line: env.hal._Link(line, env.cdc, line, TxPoller(env.cdc))
    )
    assert hz == 0 and why.startswith("the probe firmware left STREAMING (faults 0x0020)")


@pytest.mark.parametrize(
    ("by_watchdog", "marker", "carried", "expected"),
    [
        (False, 0, 0, (False, 0, False, 0)),  # power-on
        (True, "MARK_REPL", "WDT", (False, 0, True, 0)),  # the repl command after ARM
        (True, "MARK_RESET", "WDT", (False, 0, False, 0)),  # a reset the firmware asked for
        (True, 0, 0, (False, 0, False, 0)),  # machine.reset() at the REPL (mpremote reset)
        (True, 0, "WDT", (True, fwm.F_WDT, False, fwm.F_WDT)),  # an unfed watchdog
        (
            True,
            0,
            "WDT|OVERP",
            (True, fwm.F_WDT | fwm.F_OVERPRESSURE, False, fwm.F_WDT | fwm.F_OVERPRESSURE),
        ),
        # a soft reset (the REPL's Ctrl-D): the faults it ended with are reported, not kept
        (False, 0, "WDT|OVERP", (False, 0, False, fwm.F_OVERPRESSURE)),
    ],
)
def test_boot_tells_a_requested_reset_from_an_unfed_watchdog(
    monkeypatch, by_watchdog, marker, carried, expected
):
    main = LoopEnv(monkeypatch).main
    words = {
        0: 0,
        "WDT": main._CARRY_TAG | main._CARRY_WDT,
        "WDT|OVERP": main._CARRY_TAG | main._CARRY_WDT | fwm.F_OVERPRESSURE,
    }
    m = getattr(main, marker) if isinstance(marker, str) else marker
    assert main.boot_faults(by_watchdog, m, words[carried]) == expected


def test_the_carried_word_marks_the_running_watchdog_and_the_faults(monkeypatch):
    env = LoopEnv(monkeypatch)
    _start_streaming(env, until_ms=200)
    env.run(until_ms=600)  # the stream stops at 200 ms: STALE after the timeout
    main = env.main
    word = env.board.carried[-1]
    assert word & main._CARRY_WDT and word & main._CARRY_MASK == env.fw.faults != 0
    assert main.boot_faults(True, 0, word)[1] == env.fw.faults | fwm.F_WDT


def test_leaving_with_the_watchdog_resets_with_the_marker_whatever_happens(monkeypatch):
    env = LoopEnv(monkeypatch)
    main = env.main
    machine = env.hal.machine

    class Wdt:
        def feed(self):
            raise KeyboardInterrupt  # a Ctrl-C at the worst moment

    with pytest.raises(KeyboardInterrupt):
        main.leave(Wdt())
    assert len(machine.resets) == 1
    assert machine.resets[0][main.cfg.WDT_SCRATCH_ADDR] == main.MARK_REPL
    assert 3 not in main.micropython.kbd_intr_calls  # Ctrl-C never back on before the reset


def test_leaving_without_the_watchdog_gives_ctrl_c_back(monkeypatch, capsys):
    main = LoopEnv(monkeypatch).main
    main.leave(None)
    assert main.micropython.kbd_intr_calls[-1] == 3
    assert "MicroPython REPL" in capsys.readouterr().out


def test_reset_marker_registers_are_read_once(monkeypatch):
    env = LoopEnv(monkeypatch)
    hal, cfg = env.hal, env.main.cfg
    hal.carry(cfg, 0x123)
    hal.machine.mem32[cfg.WDT_SCRATCH_ADDR] = 0x456
    assert hal.take_reset_marker(cfg) == (0x456, 0x123)
    assert hal.take_reset_marker(cfg) == (0, 0)
