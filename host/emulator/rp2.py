"""Facts of the rp2 port of MicroPython that the emulated board reproduces.

Constants only, so the board (``board.py``) and its stand-in modules (``stubs/``)
share them without importing each other.

    from host.emulator import rp2
    rp2.TICKS_PERIOD      # 2**30: where ticks_ms/ticks_us wrap
"""

from __future__ import annotations

MP_VERSION = (1, 24, 1, "")
MP_VERSION_STR = "1.24.1"
MP_BUILD = "v1.24.1 on 2024-11-29"
MACHINE_NAME = "Raspberry Pi Pico (emulated) with RP2040"

# The .mpy files this build loads (py/persistentcode.h): format version 6, sub-version 3
# (v1.23 on), native code for armv6m (the RP2040's Cortex-M0+: index 4 of the arch
# names), small ints of 31 bits; sys.implementation._mpy packs the first three.
MPY_VERSION = 6
MPY_SUB_VERSION = 3
MPY_ARCH_ARMV6M = 4
MPY_ARCH_NAMES = (None, "x86", "x64", "armv6", "armv6m", "armv7m", "armv7em", "armv7emsp")
SMALL_INT_BITS = 31
SYS_MPY = MPY_VERSION | MPY_SUB_VERSION << 8 | MPY_ARCH_ARMV6M << 10

TICKS_PERIOD = 1 << 30
TICKS_MAX = TICKS_PERIOD - 1
TICKS_HALF = TICKS_PERIOD >> 1

# machine.reset_cause() values.
PWRON_RESET = 1
WDT_RESET = 3

# The watchdog limit (the counter is 24 bits of microseconds / 2).
WDT_MAX_TIMEOUT_MS = 8388

# The watchdog's 8 scratch registers (WATCHDOG_BASE 0x40058000 + 0x0c): they survive a
# watchdog reset and machine.reset() (the SDK's reboot writes 4..7), not power-on.
WDT_SCRATCH0_ADDR = 0x4005800C
WDT_SCRATCH_COUNT = 8

# USB CDC of the rp2 port (TinyUSB, full speed): MicroPython's shared/tinyusb/tusb_config.h
# gives 256-byte RX and TX FIFOs and 64-byte endpoint packets; the port adds a 512-byte
# stdin ringbuffer (MICROPY_HW_STDIN_BUFFER_LEN). A write waits up to
# MICROPY_HW_USB_CDC_TX_TIMEOUT for room per 64-byte chunk, then writes what fits.
CDC_RX_FIFO = 256
CDC_TX_FIFO = 256
CDC_EP_SIZE = 64
STDIN_RINGBUF = 512
CDC_TX_TIMEOUT_MS = 500

# machine.Pin modes and pulls.
PIN_IN = 0
PIN_OUT = 1
PIN_OPEN_DRAIN = 2
PIN_ALT = 3
PULL_UP = 1
PULL_DOWN = 2
