"""device/main.py's loop under a genuine MicroPython, its heap locked by the loop itself, fed
every kind of host frame.

Run by tests/device/test_micropython_device.py. The loop locks the heap for its work and
each path that allocates must unlock it first (``Firmware.lock``); a path that does not
raises MemoryError, which the loop turns into the INTERNAL fault. A scripted host sends,
among STREAMs every 10 ms: PING, STATUS, junk, a STREAM with a setpoint out of range, one
stamped 10 s ahead, CONFIG while streaming, HELLO while armed, a frame with a bad CRC,
then nothing for 0.5 s (the stale-data fault), CLEAR_FAULTS, ARM, DISARM, OPEN_LOOP with
its keep-alive PINGs, and STATUS. Prints how often the loop made the INTERNAL fault, the
final state and faults, and the board's bytes as hex, for the host to decode.
"""

import sys

import micropython


class _Machine:
    WDT_RESET = 3


sys.modules["machine"] = _Machine  # type: ignore[assignment]

from device import firmware as _fwm  # noqa: E402
from device import main  # noqa: E402
from protocol import codec  # noqa: E402

SESSION = 0x5E55
_fwm._rand16 = lambda: SESSION  # one known session: frames are made before the HELLO
_CFG = dict(main._PROBE_CONFIG)
_CFG["session"] = SESSION
_HELLO = {"proto_hash": codec.protocol_hash(), "proto_version": codec.VERSION}


def _stream(seq, t_ms, setpoint=(7500, 3500)):
    fields = {
        "session": SESSION,
        "meas_age": (0, 0),
        "meas": (7000, 3000),
        "valid": 3,
        "setpoint": setpoint,
        "ff": (0, 0),
    }
    return codec.encode_frame("STREAM", seq, t_ms, fields, raw=True)


def _bad_crc(frame):
    b = bytearray(frame)
    b[3] ^= 0x55  # inside the COBS data, never the trailing 0x00
    if b[3] == 0:
        b[3] = 0x55
    return bytes(b)


# What the host sends at each 10 ms slot of the board's clock, besides a STREAM (slots
# 150..209 and 270..319 have none). Made before the run: the loop locks the heap.
EXTRA = {
    0: codec.encode_frame("HELLO", 1, 0, _HELLO)
    + codec.encode_frame("CONFIG", 2, 0, _CFG, raw=True)
    + codec.encode_frame("ARM", 3, 0, {"session": SESSION, "joint_mask": 3}),
    50: codec.encode_frame("PING", 4, 500, {"token": 77}),
    60: codec.encode_frame("STATUS", 5, 600, {"session": SESSION}),
    70: b"\x01\x02\x03\x00",
    80: _stream(6, 800, setpoint=(30000, 3500)),
    90: _stream(7, 10900),
    100: codec.encode_frame("CONFIG", 8, 1000, _CFG, raw=True),
    110: codec.encode_frame("HELLO", 9, 1100, _HELLO),
    120: _bad_crc(_stream(10, 1200)),
    210: codec.encode_frame("CLEAR_FAULTS", 11, 2100, {"session": SESSION, "mask": 0xFFFF}),
    215: codec.encode_frame("ARM", 12, 2150, {"session": SESSION, "joint_mask": 3}),
    270: codec.encode_frame("DISARM", 13, 2700, {}),
    280: codec.encode_frame(
        "OPEN_LOOP",
        14,
        2800,
        {"session": SESSION, "pump": (50, 0, 0, 0), "vent": (0, 100, 0, 0), "duration_ms": 150},
    ),
    285: codec.encode_frame("PING", 15, 2850, {"token": 78}),
    290: codec.encode_frame("PING", 16, 2900, {"token": 79}),
    300: codec.encode_frame("STATUS", 17, 3000, {"session": SESSION}),
}
END_SLOT = 320
SCRIPT = []
for _k in range(END_SLOT):
    _b = EXTRA.get(_k, b"")
    if 1 <= _k < 150 or 216 <= _k < 270:
        _b += _stream(100 + _k, 10 * _k)
    SCRIPT.append(_b)


class Line:
    """The host's bytes, each slot's due once the board's clock reaches it; a TX sink."""

    def __init__(self):
        self.slot = 0
        self.buf = b""
        self.i = 0
        self.out = bytearray(32768)
        self.n_out = 0
        self.ready = [(self, 1)]
        self.none = []

    def _due(self):
        while self.slot < END_SLOT and self.slot * 10000 <= board.us:
            self.buf = self.buf[self.i :] + SCRIPT[self.slot]  # (allocates: the harness's)
            self.i = 0
            self.slot += 1

    def readinto(self, buf):
        if self.i >= len(self.buf):
            return 0
        buf[0] = self.buf[self.i]
        self.i += 1
        return 1

    def write(self, buf):
        n = len(buf)
        if self.n_out + n <= len(self.out):
            self.out[self.n_out : self.n_out + n] = buf
            self.n_out += n
        return n

    def ipoll(self, timeout_ms):
        return self.ready if self.i < len(self.buf) else self.none


class TxReady:
    """The transmit side's poll: always room (the host reads everything)."""

    def __init__(self):
        self.ready = [(self, 4)]

    def ipoll(self, timeout_ms):
        return self.ready


class Board:
    def __init__(self):
        self.us = 0

    def ticks_us(self):
        self.us = (self.us + 300) & 0x3FFFFFFF
        if self.us >= END_SLOT * 10000:
            fw.exit_requested = True
        locked = fw.locked
        if locked:
            micropython.heap_unlock()  # the harness's own allocations, not the loop's
        line._due()
        if locked:
            micropython.heap_lock()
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


internal = [0]
_real_internal = main._internal


def _counting_internal(f, b):
    internal[0] += 1
    _real_internal(f, b)


main._internal = _counting_internal
line = Line()
link = main.hal._Link(line, line, line, TxReady())
fw = main.Firmware(Hw(), link.write, b"ABCDEFGH", 1)
link.bulk = fw.tel_wire
board = Board()
main.loop(fw, link, board)
while link.pump(128):
    pass
print("internal", internal[0], "state", fw.state, "faults", fw.faults, "locked", fw.locked)
print(bytes(line.out[: line.n_out]).hex())
