"""``time``: ticks that wrap at 2**30 and sleeps on the board's clock."""

from __future__ import annotations

import time as _time
import types

from host.emulator.rp2 import (
    TICKS_HALF,
    TICKS_MAX,
)
from host.emulator.services import BoardServices
from host.emulator.stubs.common import _int_arg, _module


def ticks_diff(a: int, b: int) -> int:
    a = _int_arg(a, "ticks_diff")
    b = _int_arg(b, "ticks_diff")
    return ((a - b + TICKS_HALF) & TICKS_MAX) - TICKS_HALF


def ticks_add(t: int, delta: int) -> int:
    t = _int_arg(t, "ticks_add")
    delta = _int_arg(delta, "ticks_add")
    if not -TICKS_HALF < delta < TICKS_HALF:
        raise OverflowError("ticks interval overflow")
    return (t + delta) & TICKS_MAX


def _time_module(board: BoardServices) -> types.ModuleType:
    def sleep_ms(ms: int) -> None:
        ms = _int_arg(ms, "sleep_ms")
        if ms > 0:
            board.sleep_s(ms / 1000)
        else:
            board.run_pending()

    def sleep_us(us: int) -> None:
        us = _int_arg(us, "sleep_us")
        if us > 0:
            board.sleep_s(us / 1_000_000)

    def sleep(s: float) -> None:
        if s > 0:
            board.sleep_s(float(s))

    def localtime(secs: int | None = None) -> tuple[int, ...]:
        t = _time.gmtime(_time.time() if secs is None else secs)
        return (t.tm_year, t.tm_mon, t.tm_mday, t.tm_hour, t.tm_min, t.tm_sec, t.tm_wday, t.tm_yday)

    def mktime(t: tuple[int, ...]) -> int:
        import calendar

        return int(calendar.timegm((t[0], t[1], t[2], t[3], t[4], t[5], 0, 0, 0)))

    return _module(
        "time",
        "MicroPython time module (emulated)",
        ticks_ms=board.ticks.ticks_ms,
        ticks_us=board.ticks.ticks_us,
        ticks_cpu=board.ticks.ticks_us,
        ticks_diff=ticks_diff,
        ticks_add=ticks_add,
        sleep_ms=sleep_ms,
        sleep_us=sleep_us,
        sleep=sleep,
        time=lambda: int(_time.time()),
        time_ns=_time.time_ns,
        localtime=localtime,
        gmtime=localtime,
        mktime=mktime,
    )
