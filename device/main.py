"""Board entry point (copied to the board as /main.py): boot safe, then run the control loop.

The loop never returns on its own and never raises out: a stray exception
becomes the sticky INTERNAL fault with outputs safe. It leaves for the
MicroPython REPL only when asked (the REPL command, or Ctrl-C Ctrl-C /
mpremote's ``\\r\\x03`` at a frame start); if the watchdog is already running
(it starts at the first ARM and cannot be stopped), the board resets into a
boot that stays in the REPL once. Holding REPL_PIN low at reset skips the
firmware.
"""

import micropython

# First of all: a host may still be streaming binary frames (full of 0x03) at a
# board that has just reset; Ctrl-C must not interrupt the boot.
micropython.kbd_intr(-1)

import os  # noqa: E402
import sys  # noqa: E402

from device import board_config as cfg  # noqa: E402
from device import hal  # noqa: E402
from device.firmware import F_INTERNAL, Firmware  # noqa: E402
from device.ticks import ticks_add, ticks_diff, ticks_ms, ticks_us  # noqa: E402
from protocol.codec import CAPABILITY_BITS  # noqa: E402

REPL_FLAG = "/repl_next_boot"


def _skip_firmware():
    try:
        os.stat(REPL_FLAG)
        os.remove(REPL_FLAG)
        return True
    except OSError:
        pass
    if cfg.REPL_PIN is not None:
        if hal.pin_is_low(cfg.REPL_PIN):
            return True
    return False


def _boot_id():
    try:
        b = os.urandom(4)
        return b[0] | (b[1] << 8) | (b[2] << 16) | (b[3] << 24)
    except (AttributeError, OSError):
        return ticks_us()


def loop(fw, link):
    """Run ticks on time and feed received bytes in between, until the REPL is asked for.

    Returns the watchdog if it was started (at the first ARM), else None.
    """
    wdt = None
    next_t = ticks_add(ticks_us(), fw.period_us)
    while not fw.exit_requested:
        try:
            now_us = ticks_us()
            wait = ticks_diff(next_t, now_us)
            if wait <= 0:
                if -wait > fw.period_us:
                    fw.overruns += 1  # late by more than a period: skip, do not catch up
                    next_t = now_us
                fw.tick(ticks_ms())
                spent = ticks_diff(ticks_us(), now_us)
                if spent > fw.tick_us:
                    fw.tick_us = spent
                next_t = ticks_add(next_t, fw.period_us)
                fw.rx_idle(ticks_ms())
                if wdt is not None:
                    wdt.feed()
                elif fw.wants_watchdog:
                    wdt = hal.start_watchdog(cfg.WDT_TIMEOUT_MS)
                continue
            b = link.read_byte(wait // 1000)
            if b >= 0:
                fw.rx_byte(b, ticks_ms())
        except Exception:  # never leave the loop on an error: fault safe, keep serving
            try:
                fw.fault(F_INTERNAL, ticks_ms())
            except Exception:
                pass
    return wdt


def main():
    hw = hal.Hardware(cfg)  # outputs safe before anything else
    if _skip_firmware():
        micropython.kbd_intr(3)
        print("firmware skipped: staying in the REPL")
        return
    wdt_reset = hal.reset_by_watchdog()
    caps = CAPABILITY_BITS["WATCHDOG"]
    if hw.has_pressure:
        caps |= CAPABILITY_BITS["PRESSURE_SENSORS"]
    link = hal.open_link(cfg)
    fw = Firmware(hw, link.write, hal.unique_id(), _boot_id(), wdt_reset, caps)
    try:
        wdt = loop(fw, link)
    finally:
        hw.safe()
        micropython.kbd_intr(3)
    if wdt is not None:
        # The watchdog cannot be stopped, and a timer feeding it would die with the
        # soft reset mpremote does on entering the raw REPL: reset instead, into a
        # boot that stays in the REPL once (a hard reset stops the watchdog).
        with open(REPL_FLAG, "w") as f:
            f.write("1")
        hal.reset()
    sys.stdout.write("\r\nfirmware stopped: MicroPython REPL\r\n")


main()
