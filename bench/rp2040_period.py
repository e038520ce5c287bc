"""The board's side of bench/bench_rp2040.py: the firmware's control period, timed part by part.

Runs under MicroPython on the emulated RP2040, put on its filesystem as
``bench_period.py`` beside the manifest's files (the firmware is the board's own:
``device/main.py``'s receive, ``device/firmware.py``'s tick, ``device/hal.py``'s
link and PWM outputs). The host drives it over the USB CDC with frames from
``protocol/codec.py``: HELLO, CONFIG, ARM, then one STREAM per period. Each period
here waits for the STREAM to arrive, then times what ``device/main.py``'s loop does
with it: the receive (``main._receive``: the link's reads and the frame's decode),
the tick (the control law, the PWM writes, TELEMETRY's encode and its queueing) and
the pump (the queued TELEMETRY written to the USB line as whole packets). Every
``window`` periods, outside the timed spans, ``gc.mem_alloc()`` counts what was
allocated. Results go out as text after the frames: ``@@RESULT`` and JSON, then a
line per array of samples, then ``@@END``.

    import bench_period
    bench_period.run(300, 300, 100)    # @@READY, the host's setup frames, 300 periods
"""

import micropython

micropython.kbd_intr(-1)  # the host's frames carry 0x03: no KeyboardInterrupt from them

import gc  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from array import array  # noqa: E402

from device import board_config as cfg  # noqa: E402
from device import hal, wire  # noqa: E402
from device import main as board_main  # noqa: E402
from protocol import codec  # noqa: E402

gc.collect()
FREE_AFTER_IMPORT = gc.mem_free()  # the heap with the firmware imported, nothing built

# main's loop budgets (defaults for a main.py that no longer names them)
RX_BUDGET = getattr(board_main, "RX_BUDGET", 64)
RX_CHUNK = getattr(board_main, "RX_CHUNK", 32)
TX_BUDGET = getattr(board_main, "TX_BUDGET", 128)
ARMED = codec.STATE_CODES["ARMED"]
FAULT = codec.STATE_CODES["FAULT"]

_hw = None
_link = None


def _parts():
    """The firmware's hardware and link, made once per boot (as main makes them)."""
    global _hw, _link
    if _hw is None:
        _hw = hal.Hardware(cfg)
        _link = hal.open_link(cfg)
    return _hw, _link


def _receiver(fw, link, board, chunk):
    """main's receive of what has arrived (RX_BUDGET bytes at most), as its loop calls it."""
    receive = getattr(board_main, "_receive", None)
    if receive is not None:
        return lambda: receive(fw, link, board, chunk, RX_BUDGET)

    def fallback():  # a main without _receive: the link's reads into the firmware's
        budget = RX_BUDGET
        while budget > 0:
            k = link.read_into(chunk, RX_CHUNK if budget > RX_CHUNK else budget)
            if k == 0:
                return
            budget -= k
            fw.rx_bytes(chunk, k, board.ticks_ms())

    return fallback


def run(n, keep, window, setup_ms=5000, wait_ms=1000):
    """Serve the host's setup until ARMED, then ``n`` periods; print ``@@RESULT {...}``.

    ``keep`` periods' part costs are sent back (the host takes their medians);
    allocation is counted over windows of ``window`` periods.
    """
    micropython.kbd_intr(-1)  # again: the raw REPL turns Ctrl-C back on for every run
    hw, link = _parts()
    board = board_main.Board(cfg)
    caps = codec.CAPABILITY_BITS["WATCHDOG"]
    fw = board_main.make_firmware(hw, link.write, hal.unique_id(), 1, False, caps)
    link.bulk = getattr(fw, "tel_wire", None)
    chunk = bytearray(RX_CHUNK)
    receive = _receiver(fw, link, board, chunk)
    result = {"error": None}
    t_us = time.ticks_us
    t_ms = time.ticks_ms
    diff = time.ticks_diff
    print("@@READY")
    link.write(b"\x00")  # the text ends here: the first frame is whole
    t0 = t_ms()
    while fw.state != ARMED and diff(t_ms(), t0) < setup_ms:
        if link.wait(2):
            receive()
        link.pump(TX_BUDGET)
    while link.pump(TX_BUDGET) and diff(t_ms(), t0) < setup_ms:
        pass
    if fw.state != ARMED:
        result["error"] = "not ARMED after setup: state %d, faults 0x%x" % (fw.state, fw.faults)
        _report(result)
        return
    rx = array("I", [0] * keep)
    tk = array("I", [0] * keep)
    tx = array("I", [0] * keep)
    total = array("I", [0] * keep)
    alloc = 0
    counted = 0
    collections = 0
    worst = 0
    left = 0
    done = 0
    gc.collect()
    a0 = gc.mem_alloc()
    # the loop's heap lock (device/main.py): its calls' frames stay off the heap
    lock = getattr(fw, "lock", None)
    for k in range(n):
        if lock is not None and not fw.locked:
            lock()
        if k and k % window == 0:
            a1 = gc.mem_alloc()
            if a1 >= a0:
                alloc += a1 - a0
                counted += window
            else:
                collections += 1  # a collection ran in this window: its count is lost
            a0 = gc.mem_alloc()
        waited = 0
        while not link.wait(10):
            waited += 10
            if waited >= wait_ms:
                break
        if waited >= wait_ms:
            result["error"] = "no STREAM within %d ms at period %d" % (wait_ms, k)
            break
        s0 = t_us()
        receive()
        s1 = t_us()
        fw.tick(t_ms())
        s2 = t_us()
        left = link.pump(TX_BUDGET)
        s3 = t_us()
        fw.rx_idle(t_ms())
        d = diff(s3, s0)
        if d > worst:
            worst = d
        if k < keep:
            rx[k] = diff(s1, s0)
            tk[k] = diff(s2, s1)
            tx[k] = diff(s3, s2)
            total[k] = d
        done = k + 1
    if lock is not None:
        fw.unlock()
    a1 = gc.mem_alloc()
    if a1 >= a0 and done % window == 0 and done:
        alloc += a1 - a0
        counted += window
    m = keep if done > keep else done
    state, faults = fw.state, fw.faults
    # a collection with the firmware live (configured, armed, its buffers and the link's)
    pauses = array("I", [0] * 5)
    for i in range(5):
        g0 = t_us()
        gc.collect()
        pauses[i] = diff(t_us(), g0)
    result.update(
        {
            "periods": done,
            "state": state,
            "faults": faults,
            "tx_left": left,
            "worst_us": worst,
            "alloc_bytes": alloc,
            "alloc_periods": counted,
            "collections": collections,
            "free_after_import": FREE_AFTER_IMPORT,
            "free_live": gc.mem_free(),
            "fast_wire": getattr(wire, "FAST", None),
        }
    )
    _report(
        result,
        (
            ("gc_collect_us", pauses, 5),
            ("receive_us", rx, m),
            ("tick_us", tk, m),
            ("pump_us", tx, m),
            ("period_us", total, m),
        ),
    )


def _report(result, samples=()):
    """``@@RESULT`` and the JSON of ``result``, a line per sample array, ``@@END``.

    Written a number at a time: one long string might not find room in the heap."""
    print("\x00@@RESULT " + json.dumps(result))
    for name, a, n in samples:
        print("@@" + name, end="")
        for i in range(n):
            print(" %d" % a[i], end="")
        print()
    print("@@END")
