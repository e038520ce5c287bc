"""The emulated board's USB CDC line (host/emulator/usb_cdc.py) and the firmware on it.

The model is checked against the rp2 port's numbers (256-byte TinyUSB FIFOs, a
512-byte stdin ringbuffer, 500 ms TX timeout per 64-byte chunk), then the
firmware is driven through the real pty by a host that misbehaves: one that
holds the port without reading, one that floods it with junk.
"""

from __future__ import annotations

import csv
import random
import threading
import time
from pathlib import Path

import pytest
import serial

from host.emulator import rp2, start_emulator
from host.emulator.usb_cdc import CdcRx, CdcTx
from host.link.configure import config_fields
from host.rig import load_rig
from protocol import codec

pytestmark = pytest.mark.realtime  # against the wall clock: tests/conftest.py


def test_rx_is_bounded_by_the_usb_fifo_and_the_stdin_ringbuffer_and_keeps_order():
    rx = CdcRx()
    assert rx.capacity == rp2.CDC_RX_FIFO + rp2.STDIN_RINGBUF == 768
    data = bytes(random.Random(1).randrange(256) for _ in range(5000))
    out = bytearray()
    i = 0
    while i < len(data) or rx.available():
        take = min(rx.room(), len(data) - i, 300)
        rx.put(data[i : i + take])
        i += take
        assert rx.available() <= rx.capacity
        for _ in range(min(rx.available(), 200)):
            out.append(rx.read_byte())
    assert bytes(out) == data  # across many wraps of the ring


class _Sink:
    """The pty side of the TX FIFO: takes bytes only while ``reading``."""

    def __init__(self) -> None:
        self.reading = False
        self.got = bytearray()

    def try_write(self, data: bytes) -> int:
        if not self.reading:
            return 0
        self.got += data
        return len(data)

    def wait_writable(self, timeout_s: float) -> None:
        time.sleep(timeout_s)


def test_tx_write_waits_500_ms_every_time_the_host_does_not_read():
    sink = _Sink()
    tx = CdcTx(sink.try_write, sink.wait_writable)
    try:
        t0 = time.monotonic()
        assert tx.write(b"a" * 300) == rp2.CDC_TX_FIFO  # 4 chunks fit, the 5th waits, then drops
        first = time.monotonic() - t0
        assert not tx.writable()  # what poll reports: no POLLOUT
        t0 = time.monotonic()
        assert tx.write(b"b") == 0
        second = time.monotonic() - t0
        # a real rp2 waits the full timeout on every write, not only on the first
        assert 0.45 < first < 1.0 and 0.45 < second < 1.0
        sink.reading = True
        deadline = time.monotonic() + 2
        while not tx.writable() or len(sink.got) < rp2.CDC_TX_FIFO:
            assert time.monotonic() < deadline
            time.sleep(0.01)
        assert bytes(sink.got) == b"a" * rp2.CDC_TX_FIFO and tx.dropped_bytes == 300 - 256 + 1
    finally:
        tx.close()


def _hello() -> bytes:
    return codec.encode_frame(
        "HELLO", 1, 0, {"proto_hash": codec.protocol_hash(), "proto_version": codec.VERSION}
    )


def _read_frames(s: serial.Serial, want: str, timeout_s: float) -> list:
    dec = codec.FrameDecoder()
    deadline = time.monotonic() + timeout_s
    got: list = []
    while time.monotonic() < deadline:
        got += [f for f in dec.feed(s.read(4096)) if not isinstance(f, Exception)]
        if any(f.msg == want for f in got):
            return got
    raise AssertionError("no %s within %.1f s" % (want, timeout_s))


def _pwm_gap_s(trace: Path, pins: tuple[int, ...]) -> float:
    """The longest time between two PWM changes of ``pins`` while STREAM frames came in."""
    with open(trace, newline="") as f:
        rows = list(csv.DictReader(f))
    rx = [float(r["t_s"]) for r in rows if r["event"] == "frame" and r["msg"] == "STREAM"]
    ts = [
        float(r["t_s"])
        for r in rows
        if r["event"] == "pwm" and int(r["pin"]) in pins and rx[0] + 0.2 < float(r["t_s"]) < rx[-1]
    ]
    assert len(ts) > 100
    return max(b - a for a, b in zip(ts, ts[1:], strict=False))


def test_a_host_that_holds_the_port_without_reading_does_not_stall_the_board(tmp_path):
    trace = tmp_path / "trace.csv"
    with start_emulator(tmp_path, extra_args=["--trace", str(trace)]) as emu:
        s = serial.Serial(emu.port, timeout=0.02, write_timeout=None)
        s.write(_hello())
        got = _read_frames(s, "HELLO_REPLY", 5)
        session = next(f for f in got if f.msg == "HELLO_REPLY").fields["session"]
        now = int(time.monotonic() * 1000) & 0xFFFFFFFF
        config = dict(config_fields(load_rig()), session=session)
        s.write(codec.encode_frame("CONFIG", 2, now, config))
        s.write(codec.encode_frame("ARM", 3, now, {"session": session, "joint_mask": 3}))
        _read_frames(s, "ACK", 5)
        # ~6 s of STREAM at 100 Hz, reading nothing, with the shoulder's setpoint either
        # side of its measurement in turn: its two pumps swap at every tick the board
        # runs. The pty and the board's TX FIFO fill with TELEMETRY within a second or
        # two; from then on a write that waited for room would freeze the outputs.
        seq = 4
        t_end = time.monotonic() + 6
        while time.monotonic() < t_end:
            fields = {
                "session": session,
                "meas_age": (0, 0),
                "meas": (0.5, 0.4),
                "valid": 3,
                "setpoint": (0.6 - 0.2 * (seq % 2), 0.4),
                "ff": (0, 0),
            }
            host_ms = int(time.monotonic() * 1000) & 0xFFFFFFFF  # the board ages from it
            s.write(codec.encode_frame("STREAM", seq, host_ms, fields))
            seq += 1
            time.sleep(0.01)
        s.reset_input_buffer()  # the backlog; then the line from now on
        time.sleep(0.05)
        s.reset_input_buffer()
        s.write(codec.encode_frame("STATUS", seq, 0, {"session": session}))
        tel = [f for f in _read_frames(s, "TELEMETRY", 5) if f.msg == "TELEMETRY"]
        s.close()
    assert tel[-1].fields["faults"] == 0
    assert codec.STATE_NAMES[tel[-1].fields["state"]] == "STREAMING"
    gap = _pwm_gap_s(trace, (2, 3))
    print("longest time between shoulder pump changes: %.3f s" % gap)
    # about 0.04 s here (two STREAM frames in one tick leave a duty as it was); a write
    # waiting for room would hold it up to 0.5 s, or trip the 0.2 s timeouts
    assert gap < 0.2


def test_hello_is_answered_within_100_ms_of_a_junk_flood_ending(tmp_path):
    rnd = random.Random(7)
    junk = b"".join(
        bytes(rnd.randrange(1, 256) for _ in range(rnd.randrange(1, 40))).replace(b"\x03", b"\x04")
        + b"\x00"
        for _ in range(20_000)
    )
    trace = tmp_path / "trace.csv"
    with start_emulator(tmp_path, extra_args=["--trace", str(trace)]) as emu:
        s = serial.Serial(emu.port, timeout=0.005, write_timeout=None)
        drained = threading.Event()

        def discard() -> None:  # the host keeps reading the ERROR replies as it writes
            while not drained.is_set():
                s.read(4096)

        reader = threading.Thread(target=discard, daemon=True)
        reader.start()
        t0 = time.monotonic()
        s.write(junk)  # blocks while the board's FIFO is full: USB back-pressure
        s.flush()
        drained.set()
        reader.join()
        quiet = time.monotonic()
        s.write(_hello())
        got = _read_frames(s, "HELLO_REPLY", 5)
        answered = time.monotonic() - quiet
        s.close()
    assert [f for f in got if f.msg == "HELLO_REPLY"]
    print("junk taken in %.1f s, HELLO answered %.3f s after" % (quiet - t0, answered))
    # on the board's clock: from the HELLO entering its FIFO (behind at most 768 bytes
    # of junk) to its reply; the host's own measure adds the kernel's pty buffer
    with open(trace, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["event"] == "frame"]
    t_in = [float(r["t_s"]) for r in rows if r["dir"] == "rx" and r["msg"] == "HELLO"][-1]
    t_out = [float(r["t_s"]) for r in rows if r["dir"] == "tx" and r["msg"] == "HELLO_REPLY"][-1]
    assert 0 <= t_out - t_in < 0.1
    assert answered < 0.5  # before the FIFO was bounded: 3 s
