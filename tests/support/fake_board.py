"""The board's main loop under CPython on a virtual clock: fake machine, fake USB CDC, fake host.

``device/main.py`` runs unchanged (its ``loop``, the real ``hal._Link`` and the real
``Firmware``); only what touches the chip is faked, and time passes only when the
board waits or works:

- :class:`Clock`: ``ticks_us``/``ticks_ms`` with MicroPython's 2**30 wrap; raises
  :class:`End` (a BaseException, which the loop cannot swallow) at the end of a run.
- :class:`FakeCdc`: the rp2 USB CDC line (``shared/tinyusb/mp_usbd_cdc.c``): a 256-byte
  TX FIFO drained by the host only while it reads; a write waits up to 500 ms per
  64-byte chunk for room, then writes what fits; POLLOUT while one byte fits; bytes
  from the host arrive at scheduled times.
- :class:`FakeBoard`: the loop's clock, a watchdog that records a reset when it is fed
  late, and the register kept across a reset.

    env = LoopEnv(monkeypatch)
    env.host_sends(0, frame_bytes)
    env.run(until_ms=2000)
    env.hw.writes   # [(t_us, pump, vent)]
"""

from __future__ import annotations

import importlib
import sys
import types
from collections import defaultdict, deque
from typing import Any

from protocol import codec
from tests.support.firmware_harness import FakeHardware
from tests.support.sessions import fill

MASK = (1 << 30) - 1


SESSION = 0x5E55  # the session every HELLO gives on a FakeLoop board


class End(BaseException):
    """The end of a run on the virtual clock."""


class Clock:
    def __init__(self, t0_us: int = 0) -> None:
        self.us = t0_us  # unwrapped, for the test; the board sees it wrapped
        self.end_us: int | None = None

    def advance(self, us: int) -> None:
        self.us += us
        if self.end_us is not None and self.us >= self.end_us:
            raise End()

    def ticks_us(self) -> int:
        self.advance(1)  # reading the clock is not free either
        return self.us & MASK

    def ticks_ms(self) -> int:
        return (self.us // 1000) & MASK


class FakeCdc:
    """The rp2 port's USB CDC stdio, both directions, on the virtual clock."""

    TX_FIFO = 256
    EP = 64
    TX_TIMEOUT_US = 500_000
    BYTE_US = 2  # what reading one received byte costs the board

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self.rx: deque[tuple[int, int]] = deque()  # (arrival us, byte)
        self.fifo = 0  # bytes in the TX FIFO
        self.host_reading = True
        self.received = bytearray()  # what the host has read
        self.pending = bytearray()  # in the FIFO, in order
        self.blocked_us = 0  # time spent inside write() waiting for room

    # the host's side
    def drain(self) -> None:
        if self.host_reading and self.pending:
            self.received += self.pending
            self.pending = bytearray()
            self.fifo = 0

    # the board's side: streams and pollers as hal._Link uses them
    def readinto(self, buf: Any) -> int:
        self.clock.advance(self.BYTE_US)
        if not self.rx or self.rx[0][0] > self.clock.us:
            return 0
        buf[0] = self.rx.popleft()[1]
        return 1

    def write(self, buf: Any) -> int:
        data = bytes(buf)
        i = 0
        while i < len(data):
            n = min(len(data) - i, self.EP)
            waited = 0
            self.drain()
            while n > self.TX_FIFO - self.fifo and waited < self.TX_TIMEOUT_US:
                self.clock.advance(1000)
                self.blocked_us += 1000
                waited += 1000
                self.drain()
            n = min(n, self.TX_FIFO - self.fifo)
            if n == 0:
                break
            self.pending += data[i : i + n]
            self.fifo += n
            i += n
            self.drain()
        return i


class RxPoller:
    def __init__(self, cdc: FakeCdc) -> None:
        self.cdc = cdc

    def poll(self, timeout_ms: int) -> list[tuple[object, int]]:
        cdc, clock = self.cdc, self.cdc.clock
        cdc.drain()
        deadline = clock.us + max(0, timeout_ms) * 1000
        if cdc.rx and cdc.rx[0][0] <= clock.us:
            return [(cdc, 1)]
        nxt = cdc.rx[0][0] if cdc.rx else None
        if nxt is not None and nxt <= deadline:
            clock.advance(nxt - clock.us)
            return [(cdc, 1)]
        clock.advance(max(1, deadline - clock.us))
        return []

    ipoll = poll


class TxPoller:
    def __init__(self, cdc: FakeCdc) -> None:
        self.cdc = cdc

    def poll(self, timeout_ms: int) -> list[tuple[object, int]]:
        self.cdc.drain()
        return [(self.cdc, 4)] if self.cdc.fifo < self.cdc.TX_FIFO else []

    ipoll = poll


class TimedHardware(FakeHardware):
    """FakeHardware that stamps each output write and charges the tick's cost to the clock."""

    def __init__(self, clock: Clock, tick_cost_us: int = 300) -> None:
        super().__init__()
        self.clock = clock
        self.tick_cost_us = tick_cost_us
        self.stamped: list[tuple[int, tuple[int, ...]]] = []

    def write(self, pump, vent):
        super().write(pump, vent)
        self.stamped.append((self.clock.us, tuple(pump)))
        self.clock.advance(self.tick_cost_us)


class FakeWdt:
    def __init__(self, board: FakeBoard) -> None:
        self.board = board
        self.last = board.clock.us

    def feed(self) -> None:
        gap = self.board.clock.us - self.last
        self.board.max_feed_gap_us = max(self.board.max_feed_gap_us, gap)
        self.last = self.board.clock.us


class FakeBoard:
    def __init__(self, clock: Clock, wdt_timeout_ms: int) -> None:
        self.clock = clock
        self.wdt_timeout_ms = wdt_timeout_ms
        self.wdt: FakeWdt | None = None
        self.max_feed_gap_us = 0
        self.carried: list[int] = []

    def ticks_us(self) -> int:
        return self.clock.ticks_us()

    def ticks_ms(self) -> int:
        return self.clock.ticks_ms()

    def start_watchdog(self) -> FakeWdt:
        self.wdt = FakeWdt(self)
        return self.wdt

    def carry(self, word: int) -> None:
        self.carried.append(word)

    @property
    def watchdog_would_reset(self) -> bool:
        return self.max_feed_gap_us > self.wdt_timeout_ms * 1000


def fake_machine() -> types.ModuleType:
    m = types.ModuleType("machine")
    m.WDT_RESET = 3  # type: ignore[attr-defined]
    m.mem32 = defaultdict(int)  # type: ignore[attr-defined]
    m.resets = []  # type: ignore[attr-defined]
    m.reset = lambda: m.resets.append(dict(m.mem32))  # type: ignore[attr-defined]
    return m


def fake_micropython() -> types.ModuleType:
    m = types.ModuleType("micropython")
    m.kbd_intr_calls = []  # type: ignore[attr-defined]
    m.kbd_intr = m.kbd_intr_calls.append  # type: ignore[attr-defined]
    m.const = lambda x: x  # type: ignore[attr-defined]
    return m


def import_main(monkeypatch) -> types.ModuleType:
    """``device.main`` (and ``device.hal``) imported against fake ``machine``/``micropython``."""
    monkeypatch.setitem(sys.modules, "machine", fake_machine())
    monkeypatch.setitem(sys.modules, "micropython", fake_micropython())
    import device

    for name in ("main", "hal"):
        # fresh modules against the fakes; monkeypatch puts back what was there after the test
        monkeypatch.delitem(sys.modules, "device." + name, raising=False)
        monkeypatch.delattr(device, name, raising=False)
    return importlib.import_module("device.main")


class LoopEnv:
    """One board: the real Firmware and main.loop over a FakeCdc on a virtual clock."""

    def __init__(self, monkeypatch, *, tick_cost_us: int = 300, firmware_cls: Any = None):
        self.main = import_main(monkeypatch)
        self.hal = sys.modules["device.hal"]
        self.clock = Clock(t0_us=(1 << 30) - 3_000_000)  # wrap 3 s into the run
        self.cdc = FakeCdc(self.clock)
        self.hw = TimedHardware(self.clock, tick_cost_us)
        self.link = self.hal._Link(self.cdc, self.cdc, RxPoller(self.cdc), TxPoller(self.cdc))
        # one known session: frames are queued before the board has answered the HELLO
        monkeypatch.setattr(sys.modules["device.firmware"], "_rand16", lambda: SESSION)
        cls = firmware_cls or self.main.Firmware
        self.fw = cls(self.hw, self.link.write, b"12345678", 7)
        self.link.bulk = getattr(self.fw, "tel_wire", None)
        self.board = FakeBoard(self.clock, self.main.cfg.WDT_TIMEOUT_MS)
        self.t0 = self.clock.us
        self.seq = 0
        self.decoder = codec.FrameDecoder()

    def at_us(self, ms: float) -> int:
        return self.t0 + int(ms * 1000)

    def host_sends(self, at_ms: float, data: bytes) -> None:
        t = self.at_us(at_ms)
        late = bool(self.cdc.rx) and self.cdc.rx[-1][0] > t
        for b in data:
            self.cdc.rx.append((t, b))
        if late:  # keep arrival order (a stable sort keeps each frame's bytes together)
            self.cdc.rx = deque(sorted(self.cdc.rx, key=lambda tb: tb[0]))

    def host_frame(self, at_ms: float, name: str, fields: dict | None = None, raw=False) -> None:
        self.seq = (self.seq + 1) & 0xFFFF
        # stamped with the host's send time: the board ages data from it
        t_ms = int(at_ms) & 0xFFFFFFFF
        fields = fill(name, fields, SESSION)
        self.host_sends(at_ms, codec.encode_frame(name, self.seq, t_ms, fields, raw=raw))

    def run(self, until_ms: float) -> Any:
        self.clock.end_us = self.at_us(until_ms)
        try:
            return self.main.loop(self.fw, self.link, self.board)
        except End:
            return None

    def frames(self) -> list:
        """Frames the host has read since the last call."""
        out = self.decoder.feed(bytes(self.cdc.received))
        self.cdc.received = bytearray()
        return out
