"""MicroPython's wrapping tick counters, with a CPython fallback of the same semantics.

On the board (and in the emulator) these are ``time.ticks_*``. Tick values
wrap at 2**30 and must only be compared with ``ticks_diff``; they are never
stored in a float.
"""

try:
    from time import ticks_add, ticks_diff, ticks_ms, ticks_us
except ImportError:  # CPython without the emulator's stand-ins
    import time as _time

    _PERIOD = 1 << 30
    _HALF = 1 << 29

    # The stubs type MicroPython's time module; these are CPython's stand-ins.
    _ns = getattr(_time, "monotonic_ns")

    def ticks_diff(a, b):  # type: ignore[no-redef]
        return ((a - b + _HALF) & (_PERIOD - 1)) - _HALF

    def ticks_add(a, delta):  # type: ignore[misc]
        return (a + delta) & (_PERIOD - 1)

    def ticks_ms():
        return _ns() // 1000000 & (_PERIOD - 1)

    def ticks_us():  # type: ignore[misc]
        return _ns() // 1000 & (_PERIOD - 1)


__all__ = ["ticks_add", "ticks_diff", "ticks_ms", "ticks_us"]
