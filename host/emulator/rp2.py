"""Facts of the rp2 port of MicroPython that the emulated board reproduces.

Constants only, so the board (``board.py``) and its stand-in modules (``stubs.py``)
share them without importing each other.

    from host.emulator import rp2
    rp2.TICKS_PERIOD      # 2**30: where ticks_ms/ticks_us wrap
"""

from __future__ import annotations

MP_VERSION = (1, 24, 1, "")
MP_VERSION_STR = "1.24.1"
MP_BUILD = "v1.24.1 on 2024-11-29"
MACHINE_NAME = "Raspberry Pi Pico (emulated) with RP2040"

TICKS_PERIOD = 1 << 30
TICKS_MAX = TICKS_PERIOD - 1
TICKS_HALF = TICKS_PERIOD >> 1

# machine.reset_cause() values.
PWRON_RESET = 1
WDT_RESET = 3

# The watchdog limit (the counter is 24 bits of microseconds / 2).
WDT_MAX_TIMEOUT_MS = 8388

# machine.Pin modes and pulls.
PIN_IN = 0
PIN_OUT = 1
PIN_OPEN_DRAIN = 2
PIN_ALT = 3
PULL_UP = 1
PULL_DOWN = 2
