"""Cost of the board's control tick under a genuine MicroPython interpreter.

Runs the firmware (device/) under MicroPython's WebAssembly port: per
iteration, one STREAM frame fed byte by byte plus one control tick with
TELEMETRY, against an empty loop of the same shape. Prints the medians of
several runs, in microseconds on this machine and as a ratio to the empty
loop (the ratio carries over to a board better than the absolute figure),
for both joints on the paper's PD and both on the IMPROVED law. Then whether
this port's ``gc.collect()`` can time a GC pause at all: it frees garbage
only once the script returns to JavaScript, so its figure is no Pico's, and
the watchdog window (device/board_config.py) is derived from the slowest
loop period instead, with the bound printed here.

    python bench/bench_tick.py [--iterations 3000] [--runs 5]
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.golden.make_frames import SAMPLES  # noqa: E402
from tests.support.mpy_runner import ensure_micropython, run_micropython  # noqa: E402

SCRIPT = r"""
import time
from device.firmware import Firmware
from protocol import codec

class Hw:
    def write(self, pump, vent):
        pass
    def pressure(self, ch):
        return -1

class Out:
    def __init__(self):
        self.n = 0
    def send(self, b):
        self.n += 1

CONFIG = %(config)r
N = %(n)d
hw = Hw()
out = Out()
fw = Firmware(hw, out.send, b"ABCDEFGH", 1)
now = 1000
CONFIG["session"] = 0
def feed(data, now):
    for i in range(len(data)):
        fw.rx_byte(data[i], now)
def stream(t):
    # stamped with the host's clock (here the board's: the data is fresh when it arrives)
    return codec.encode_frame("STREAM", 4, t, {"session": fw.session, "meas_age": (0, 0), "meas": (15000, 3000), "valid": 3, "setpoint": (15500, 3500), "ff": (0, 0)}, raw=True)
feed(codec.encode_frame("HELLO", 1, now, {"proto_hash": codec.protocol_hash(), "proto_version": codec.VERSION}), now)
CONFIG["session"] = fw.session  # HELLO_REPLY's
feed(codec.encode_frame("CONFIG", 2, now, CONFIG, raw=True), now)
feed(codec.encode_frame("ARM", 3, now, {"session": fw.session, "joint_mask": 3}), now)
frame = stream(now)
feed(frame, now)
fw.tick(now)
assert fw.state == 3, fw.state

def empty(data, now):
    for i in range(len(data)):
        pass

t0 = time.ticks_us()
for k in range(N):
    now += 10
    empty(frame, now)
t_empty = time.ticks_diff(time.ticks_us(), t0)

frames = [stream(now + 10 * (k + 1)) for k in range(N)]
t0 = time.ticks_us()
for k in range(N):
    now += 10
    feed(frames[k], now)
t_rx = time.ticks_diff(time.ticks_us(), t0)

frames = [stream(now + 10 * (k + 1)) for k in range(N)]
out.n = 0
t0 = time.ticks_us()
for k in range(N):
    now += 10
    feed(frames[k], now)
    fw.tick(now)
t_both = time.ticks_diff(time.ticks_us(), t0)
assert fw.state == 3, fw.state
print(t_empty, t_rx, t_both - t_rx, out.n)
"""

# the golden vector's CONFIG (wire units), with both joints on the paper's PD or on IMPROVED
CONFIGS = {
    "paper PD": dict(SAMPLES["CONFIG"], ctl_kind=(0, 0)),
    "improved": dict(
        SAMPLES["CONFIG"],
        ctl_kind=(1, 1),
        ki=(229.18, 229.18),
        i_max=(3000, 3000),
        e_max=(349, 349),
        p_band=(200, 200),
        delay_ms=(20, 20),
    ),
}

GC_SCRIPT = r"""
import gc, time
gc.collect()
a = gc.mem_alloc()
junk = [bytearray(64) for i in range(1500)]
b = gc.mem_alloc()
junk = None
gc.collect()
c = gc.mem_alloc()
live = [[i] for i in range(12000)]  # about a Pico heap (192 KB) of small live objects
t0 = time.ticks_us()
for k in range(100):
    gc.collect()
t = time.ticks_diff(time.ticks_us(), t0)
print(b - a, b - c, t // 100)
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=3000)
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    ensure_micropython()
    n = args.iterations
    print(f"MicroPython (webassembly port) firmware cost, median of {args.runs} x {n} iterations")
    for name, config in CONFIGS.items():
        results = []
        for _ in range(args.runs):
            out = run_micropython(SCRIPT % {"config": config, "n": n}, timeout=300)
            t_empty, t_rx, t_tick, sent = (int(x) for x in out.split())
            assert sent == n  # one TELEMETRY per tick: the firmware stayed STREAMING
            results.append((t_empty, t_rx, t_tick))
        empty = statistics.median(r[0] for r in results) / n
        rx = statistics.median(r[1] for r in results) / n
        tick = statistics.median(r[2] for r in results) / n
        print(f"{name}:")
        print(f"  empty loop over a STREAM frame's bytes : {empty:8.1f} us")
        print(
            f"  receive one STREAM frame (byte by byte): {rx:8.1f} us  ({rx / empty:5.1f} x empty)"
        )
        print(
            f"  control tick incl. TELEMETRY           : {tick:8.1f} us  ({tick / empty:5.1f} x empty)"
        )
        print(f"  receive + tick per 10 ms period        : {rx + tick:8.1f} us")
    made, freed, gc_us = (int(x) for x in run_micropython(GC_SCRIPT, dirs=()).split())
    print(f"  gc.collect() over 12000 live objects   : {gc_us:8d} us per call")
    print(
        f"    it freed {freed} of {made} bytes of garbage: "
        + ("a real pause" if freed > made // 2 else "this port defers collection, no pause timed")
    )
    import importlib.util

    spec = importlib.util.spec_from_file_location("board_config", ROOT / "device/board_config.py")
    assert spec is not None and spec.loader is not None
    cfg = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cfg)
    slowest_period_ms = 1000 // 10  # CONFIG's lowest loop_hz: the watchdog is fed every tick
    print(
        f"  watchdog window {cfg.WDT_TIMEOUT_MS} ms = slowest period {slowest_period_ms} ms"
        f" + {cfg.WDT_TIMEOUT_MS - slowest_period_ms} ms for one tick, its GC pause and the link"
    )


if __name__ == "__main__":
    main()
