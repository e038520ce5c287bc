"""Round-trip time and loop jitter of the emulated board at 100 Hz over the pseudo-terminal.

Starts ``python -m host emulate``, configures and arms it, and streams STREAM
frames at the rig's rate for ``--seconds`` (default 60) with the measured
angle equal to the setpoint (so the board keeps streaming). Prints:

- STREAM to the first TELEMETRY that echoes its seq (p50, p99, max): what the
  run log's rtt_ms holds; it includes the wait for the board's next tick;
- PING/PONG round trip host -> board -> host (the board answers at once);
- the host's CPU time per tick (process time, encode + send + bookkeeping);
- the emulated board's control-loop period (from the trace's TELEMETRY
  send times): median and p99 of |period - 10 ms|, and its overrun count.

    python bench/bench_emulator.py [--seconds 60]
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from host.emulator import start_emulator  # noqa: E402
from host.link.framing import Link  # noqa: E402
from host.link.session import Session  # noqa: E402
from host.rig import load_rig  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    args = ap.parse_args()
    rig = load_rig()
    period = 1.0 / rig.control.stream_hz
    with tempfile.TemporaryDirectory() as tmp:
        trace = Path(tmp) / "trace.csv"
        with start_emulator(tmp, trace=trace, extra_args=["--no-imu"]) as emu:
            rtts: list[float] = []
            acked = -1

            link = Link(emu.port)
            s = Session(link, rig)

            def on_tel(rec) -> None:
                nonlocal acked
                seq = rec.frame.fields["last_seq"]
                if seq != acked:
                    acked = seq
                    sent = s.send_times.get(seq)
                    if sent is not None:
                        rtts.append((rec.t_s - sent) * 1000)

            link.on_telemetry = on_tel
            s.hello()
            s.configure()
            s.arm()
            cpu0 = time.process_time()
            ticks = 0
            t_next = time.monotonic()
            t_end = t_next + args.seconds
            sp = (1.0, 0.5)
            while time.monotonic() < t_end:
                s.stream(sp, (True, True), sp)
                ticks += 1
                t_next += period
                delay = t_next - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            cpu = time.process_time() - cpu0
            tel = s.status().fields
            # PING/PONG: the board answers as soon as the frame's 0x00 arrives
            pings = []
            for k in range(500):
                t0 = time.monotonic()
                link.request("PING", {"token": k}, "PONG", timeout=1.0)
                pings.append((time.monotonic() - t0) * 1000)
            s.disarm()
            link.close()
        with open(trace, newline="") as f:
            sends = [
                float(r["t_s"])
                for r in csv.DictReader(f)
                if r["event"] == "frame" and r["dir"] == "tx" and r["msg"] == "TELEMETRY"
            ]
    periods = np.diff(np.asarray(sends)) * 1000
    jitter = np.abs(periods - 10.0)
    r = np.asarray(rtts)
    print(
        f"emulated board at {rig.control.stream_hz} Hz for {args.seconds:.0f} s ({ticks} STREAM frames)"
    )
    print(
        f"  STREAM -> echoing TELEMETRY (includes the wait for the next tick): p50 {np.percentile(r, 50):.2f} ms, "
        f"p99 {np.percentile(r, 99):.2f} ms, max {r.max():.2f} ms ({len(r)} samples)"
    )
    p = np.asarray(pings)
    print(
        f"  PING/PONG round trip: p50 {np.percentile(p, 50):.2f} ms, p99 {np.percentile(p, 99):.2f} ms, "
        f"max {p.max():.2f} ms ({len(p)} samples)"
    )
    print(f"  host CPU per tick: {cpu / ticks * 1e6:.0f} us (process time)")
    print(
        f"  board loop period: median {statistics.median(periods):.3f} ms; |period - 10 ms| "
        f"median {np.median(jitter):.3f} ms, p99 {np.percentile(jitter, 99):.3f} ms; "
        f"overruns {tel['overruns']}"
    )
    print(f"  board counters: rx_bad {tel['rx_bad']}, rx_refused {tel['rx_refused']}")


if __name__ == "__main__":
    main()
