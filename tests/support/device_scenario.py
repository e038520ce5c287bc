"""A firmware scenario that runs unchanged under CPython and MicroPython, printing what it sees.

tests/device/test_micropython_device.py runs it under both and compares the output
line by line; under MicroPython it also wraps the STREAM path and the control
tick in ``micropython.heap_lock()`` to prove they allocate nothing.
"""

import sys

import device.firmware as _fwm
from device.firmware import Firmware
from device.ticks import ticks_add
from protocol import codec

try:
    import micropython

    heap_lock = micropython.heap_lock
    heap_unlock = micropython.heap_unlock
except (ImportError, AttributeError):  # CPython

    def heap_lock():
        pass

    def heap_unlock():
        return 0


MICROPYTHON = sys.implementation.name == "micropython"


class Hw:
    def __init__(self):
        self.pump = [0, 0, 0, 0]
        self.vent = [0, 0, 0, 0]

    def write(self, pump, vent):
        for i in range(4):
            self.pump[i] = pump[i]
            self.vent[i] = vent[i]

    def pressure(self, ch):
        return -1


class Out:
    def __init__(self):
        self.buf = bytearray(512)
        self.n = 0

    def send(self, b):
        # copy into a preallocated buffer (no allocation while the heap is locked)
        n = self.n
        for i in range(len(b)):
            if n < 512:
                self.buf[n] = b[i]
                n += 1
        self.n = n


CONFIG = {
    "loop_hz": 100,
    "telemetry_div": 1,
    "kp": (12089.4, 12204.0),
    "kd": (859.44, 1546.99),
    "angle_min": (0, 0),
    "angle_max": (15708, 15708),
    "meas_margin": (3500, 3500),
    "timeout_ms": (200, 200),
    "d_filter_ms": (0, 30),
    "rate_limit": (0.0, 5000.0),
    "d_on_meas": (0, 1),
    "act_kind": (2, 1),
    "act_a": (0, 2),
    "act_b": (1, 255),
    "max_duty": (10000, 10000, 8000, 0),
    "pressure_cap": (0, 0, 0, 0),
    "open_loop_max_ms": 10000,
    "ctl_kind": (0, 0),
    "ki": (0.0, 0.0),
    "i_max": (0, 0),
    "e_band": (0, 0),
    "e_max": (0, 0),
    "p_band": (0, 0),
    "fill_ms": (50, 50),
    "vent_ms": (50, 50),
    "delay_ms": (0, 0),
}
CONFIG["session"] = 0x5E55


_fwm._rand16 = lambda: 0x5E55  # one known session: frames are made before the HELLO


def _host_t(k):
    # the host's clock: 10 ms per frame, just before its 2**32 wrap, and 2 ms of jitter
    return (0xFFFFFF00 + 10 * k + (k % 3) * 2) & 0xFFFFFFFF


def clock_estimate(fw, now):
    """The host clock estimate across its buckets and a jump, under the heap lock."""
    buf = bytearray(codec.encode_frame("PING", 1, 0, {"token": 0}))  # only bytes 4..7 matter
    got = [0] * 40
    heap_lock()
    try:
        for k in range(40):
            t = ticks_add(now, 2000 * k)
            h = 0x3FF00000 + 2000 * k + (k % 5) * 7 - (300 if k == 20 else 0)  # a small int
            buf[4] = h & 0xFF
            buf[5] = (h >> 8) & 0xFF
            buf[6] = (h >> 16) & 0xFF
            buf[7] = (h >> 24) & 0xFF
            got[k] = fw._host_delay(buf, t)
    finally:
        heap_unlock()
    print("clock", *got)


class SensorHw(Hw):
    def __init__(self):
        Hw.__init__(self)
        self.p = [0, 0, 0, -1]

    def pressure(self, ch):
        return self.p[ch]


def pressure_window(now):
    """A capped sensor unplugged mid-run: the tick faults it, under the heap lock."""
    hw = SensorHw()
    out = Out()
    rng = (-20, 654)
    fw = Firmware(hw, out.send, b"ABCDEFGH", 1, pressure_range=(rng, rng, rng, None))
    cfg = dict(CONFIG)
    cfg["pressure_cap"] = (500, 500, 500, 0)
    feed(
        fw,
        codec.encode_frame(
            "HELLO", 1, now, {"proto_hash": codec.protocol_hash(), "proto_version": codec.VERSION}
        ),
        now,
    )
    feed(fw, codec.encode_frame("CONFIG", 2, now, cfg, raw=True), now)
    feed(fw, codec.encode_frame("ARM", 3, now, {"session": 0x5E55, "joint_mask": 3}), now)
    frames = []
    for k in range(6):
        t = ticks_add(now, 10 * (k + 1))
        frames.append(
            codec.encode_frame(
                "STREAM",
                4 + k,
                t,
                {
                    "session": 0x5E55,
                    "meas_age": (0, 0),
                    "meas": (15000, 3000),
                    "valid": 3,
                    "setpoint": (15500, 3500),
                    "ff": (0, 0),
                },
                raw=True,
            )
        )
    states = [0] * 6
    heap_lock()
    try:
        for k in range(6):
            now = ticks_add(now, 10)
            if k == 2:
                hw.p[1] = -400  # unplugged: below the sensor's zero output
            if fw.state != 5:  # a STREAM in FAULT is refused: an ERROR, which allocates
                feed(fw, frames[k], now)
            fw.tick(now)
            states[k] = fw.state
    finally:
        heap_unlock()
    print("pressure window", *states, fw.faults)


def feed(fw, data, now):
    for i in range(len(data)):
        fw.rx_byte(data[i], now)


def main():
    hw = Hw()
    out = Out()
    fw = Firmware(hw, out.send, b"ABCDEFGH", 1234)
    now = (1 << 30) - 300  # cross the tick wrap during the run
    print("hash %08x" % codec.protocol_hash())
    feed(
        fw,
        codec.encode_frame(
            "HELLO",
            1,
            _host_t(-3),
            {"proto_hash": codec.protocol_hash(), "proto_version": codec.VERSION},
        ),
        now,
    )
    feed(fw, codec.encode_frame("CONFIG", 2, _host_t(-2), CONFIG, raw=True), now)
    feed(fw, codec.encode_frame("ARM", 3, _host_t(-1), {"session": 0x5E55, "joint_mask": 3}), now)
    print("state", fw.state, "sent", out.n)
    # preencode the STREAM frames so the locked section only feeds bytes
    frames = []
    for k in range(60):
        meas = (15000 - 40 * k, 50 * k)
        sp = (15708 - 60 * k, 80 * k + (k % 7) * 13)
        frames.append(
            codec.encode_frame(
                "STREAM",
                10 + k,
                _host_t(k),
                {
                    "session": 0x5E55,
                    "meas_age": (0, 0),
                    "meas": meas,
                    "valid": 3,
                    "setpoint": sp,
                    "ff": (0, 0),
                },
                raw=True,
            )
        )
    # a fast move against a large error: P and D both far beyond full scale, opposed
    for k in range(6):
        meas = (12708 + 500 * (k % 2), 4000 + 1000 * (k % 2))
        frames.append(
            codec.encode_frame(
                "STREAM",
                70 + k,
                _host_t(60 + k),
                {
                    "session": 0x5E55,
                    "meas_age": (0, 0),
                    "meas": meas,
                    "valid": 3,
                    "setpoint": (15708, 8000),
                    "ff": (0, 0),
                },
                raw=True,
            )
        )
    locked_ok = 0
    for k in range(len(frames)):
        data = frames[k]
        now = (now + 10) & ((1 << 30) - 1)
        out.n = 0
        heap_lock()
        try:
            feed(fw, data, now)
            fw.tick(now)
        finally:
            heap_unlock()
        locked_ok += 1
        duties = (hw.pump[0], hw.pump[1], hw.pump[2], hw.vent[0], hw.vent[1], hw.vent[2])
        print("t", k, fw.state, fw.u[0], fw.u[1], *duties, bytes(out.buf[: out.n]).hex())
    # stop streaming: the board must fault safe after the timeout
    for _ in range(25):
        now = (now + 10) & ((1 << 30) - 1)
        heap_lock()
        try:
            fw.tick(now)
        finally:
            heap_unlock()
    print(
        "after silence",
        fw.state,
        fw.faults,
        hw.pump[0],
        hw.pump[1],
        hw.pump[2],
        hw.vent[0],
        hw.vent[2],
    )
    clock_estimate(Firmware(Hw(), out.send), (1 << 30) - 30000)  # across the tick wrap
    pressure_window((1 << 30) - 30)
    print("locked ticks", locked_ok, "micropython", MICROPYTHON)


main()
