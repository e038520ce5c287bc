"""The host's clock, injected: real monotonic time, or a virtual time that moves only when slept.

Everything on the host that waits or stamps a time (the run loop, the link's
request/response, the session's round-trip times) asks a :class:`Clock`, so
the same code runs against a board on a serial port in real time and against
an in-process board in lockstep, where a sleep runs the simulated world up to
the moment it wakes.

    clock = MonotonicClock()            # time.monotonic / time.sleep
    clock = VirtualClock()              # starts at 0 s
    clock.call_at(0.010, tick)          # the engine's events: board ticks, IMU samples, bytes
    clock.sleep_until(0.050)            # runs every event due by 50 ms, in time order

Virtual time is kept in integer microseconds, so a run repeats exactly
whatever order the floats of the loop's schedule would round in; events due
at the same microsecond run in the order they were scheduled.
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Callable
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Seconds on this clock (monotonic; the origin means nothing)."""

    def sleep_until(self, t_s: float) -> None:
        """Return at (or just after) time ``t_s``; at once if it has passed."""


class MonotonicClock:
    """Real time: ``time.monotonic`` and ``time.sleep``."""

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, t_s: float) -> None:
        delay = t_s - time.monotonic()
        if delay > 0:
            time.sleep(delay)


REAL_CLOCK = MonotonicClock()


class VirtualClock:
    """Simulated time, advanced only by :meth:`sleep_until`, which runs the events due."""

    def __init__(self) -> None:
        self.t_us = 0
        self._events: list[tuple[int, int, Callable[[], None]]] = []
        self._order = 0

    def now(self) -> float:
        return self.t_us * 1e-6

    def call_at(self, t_s: float, event: Callable[[], None]) -> None:
        """Run ``event`` when the clock reaches ``t_s`` (now, at the next sleep, if past)."""
        self.call_at_us(_to_us(t_s), event)

    def call_at_us(self, t_us: int, event: Callable[[], None]) -> None:
        heapq.heappush(self._events, (max(t_us, self.t_us), self._order, event))
        self._order += 1

    def sleep_until(self, t_s: float) -> None:
        self.run_until_us(_to_us(t_s))

    def run_until_us(self, t_us: int) -> None:
        """Run every event due at or before ``t_us`` (each sees the clock at its time)."""
        events = self._events
        while events and events[0][0] <= t_us:
            when, _order, event = heapq.heappop(events)
            self.t_us = when
            event()
        if t_us > self.t_us:
            self.t_us = t_us


def _to_us(t_s: float) -> int:
    """The first whole microsecond at or after ``t_s``: a sleep never wakes before its time."""
    us = math.ceil(t_s * 1e6)
    while us * 1e-6 < t_s:  # float rounding of the product
        us += 1
    return us
