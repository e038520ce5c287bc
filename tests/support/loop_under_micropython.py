"""device/main.py's loop under a genuine MicroPython, streaming, with the heap locked.

Run by tests/device/test_micropython_device.py: fake ``machine`` (the WebAssembly port has
none), an rp2-like USB line (the TX FIFO fills and POLLOUT goes away), and a clock
that locks the heap once the loop is warm, so any allocation in an iteration -- the
receive budget, the tick, the TELEMETRY queueing, the byte pump -- raises MemoryError.
Prints one line: iterations under the lock, frames dropped, state.
"""

import sys

import micropython


class _Machine:
    WDT_RESET = 3


sys.modules["machine"] = _Machine  # type: ignore[assignment]

from device import firmware as _fwm  # noqa: E402
from device import main  # noqa: E402
from protocol import codec  # noqa: E402

_fwm._rand16 = lambda: 0x5E55  # one known session: frames are made before the HELLO
_CFG = dict(main._PROBE_CONFIG)
_CFG["session"] = 0x5E55

# One STREAM per 10 ms of the run (6.3 s), made before the heap lock, each stamped with
# the host time it is sent at: the board ages data from the host's clock.
FRAMES = [
    codec.encode_frame(
        "STREAM",
        9 + k,
        10 * k,
        {
            "session": 0x5E55,
            "meas_age": (0, 0),
            "meas": (7000, 3000),
            "valid": 3,
            "setpoint": (7500, 3500),
            "ff": (0, 0),
        },
        raw=True,
    )
    for k in range(700)
]
SETUP = (
    codec.encode_frame(
        "HELLO", 1, 0, {"proto_hash": codec.protocol_hash(), "proto_version": codec.VERSION}
    )
    + codec.encode_frame("CONFIG", 2, 0, _CFG, raw=True)
    + codec.encode_frame("ARM", 3, 0, {"session": 0x5E55, "joint_mask": 3})
)


class Line:
    """Bytes from the host (SETUP, then STREAM frames forever); a 256-byte TX FIFO."""

    def __init__(self):
        self.setup = SETUP
        self.i = 0
        self.j = 0
        self.fifo = 0
        self.ready = [(self, 1)]
        self.none = []
        self.frame = FRAMES[0]

    def readinto(self, buf):
        if self.i < len(self.setup):
            buf[0] = self.setup[self.i]
            self.i += 1
        else:
            if self.j == 0:  # a new frame: the one stamped with the board's present
                k = board.us // 10000
                self.frame = FRAMES[k if k < len(FRAMES) else len(FRAMES) - 1]
            buf[0] = self.frame[self.j]
            self.j = self.j + 1 if self.j + 1 < len(self.frame) else 0
        return 1

    def write(self, buf):
        self.fifo += 1
        return 1

    def ipoll(self, timeout_ms):
        return self.ready


class TxPoll:
    def __init__(self, line):
        self.line = line
        self.ready = [(line, 4)]
        self.none = []

    def ipoll(self, timeout_ms):
        return self.ready if self.line.fifo < 256 else self.none  # the host reads nothing


class Board:
    def __init__(self):
        self.us = 0
        self.calls = 0
        self.locked_at = -1
        self.fw = None

    def ticks_us(self):
        self.us = (self.us + 700) & 0x3FFFFFFF
        self.calls += 1
        if self.calls == 3000:
            self.locked_at = self.calls
            micropython.heap_lock()
        if self.calls >= 9000:
            self.fw.exit_requested = True
        return self.us

    def ticks_ms(self):
        return self.us // 1000

    def start_watchdog(self):
        return self

    def feed(self):
        pass

    def carry(self, word):
        pass


class Hw:
    def write(self, pump, vent):
        pass

    def pressure(self, ch):
        return -1


line = Line()
link = main.hal._Link(line, line, line, TxPoll(line))
fw = main.Firmware(Hw(), link.write, b"ABCDEFGH", 1)
link.bulk = fw.tel_wire
board = Board()
board.fw = fw
main.loop(fw, link, board)
micropython.heap_unlock()
print("locked", board.calls - board.locked_at, "dropped", link.tx_dropped > 0, "state", fw.state)
