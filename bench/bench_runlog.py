"""Cost of the run log: one CSV row per tick, each handed to the operating system as written.

Writes rows like a 100 Hz run's (a full Tick with a TELEMETRY frame) into a
fresh log and prints the median time per row, with the per-row flush that
keeps a killed host from losing its tail and without it, and what that is of
a 10 ms stream period.

    python bench/bench_runlog.py [--rows 3000]
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from host.imu.source import AngleSample
from host.runlog.write import _COLUMNS, RunLog, Tick, _fmt
from protocol import codec

TELEMETRY = {
    "last_seq": 7,
    "state": 3,
    "faults": 0,
    "armed_mask": 3,
    "pump": (12.5, 0.0, 80.0, 0.0),
    "vent": (0.0, 100.0, 0.0, 100.0),
    "u": (12.5, 80.0),
    "error": (0.01, 0.2),
    "meas_age_ms": (12, 12),
    "sp_age_ms": 4,
    "pressure": (0.0,) * 4,
    "rx_bad": 0,
    "rx_refused": 0,
    "overruns": 0,
    "tick_us": 300,
}


def per_row_us(rows: int, flush: bool) -> float:
    frame = codec.decode_frame(codec.encode_frame("TELEMETRY", 1, 2, TELEMETRY)[:-1])
    sample = AngleSample(0.0, (0.7, 0.3), (True, True))
    with tempfile.TemporaryDirectory() as tmp:
        log = RunLog(Path(tmp), {})
        if not flush:  # the same rows into a buffered file, as before
            fh = open(Path(tmp) / "buffered.csv", "w", newline="", encoding="utf-8")
            writer = csv.writer(fh)
        t0 = time.perf_counter()
        for i in range(rows):
            k = Tick(i * 0.01, i, (0.7, 0.3), sample, 12.0, frame)
            if flush:
                log.tick(k)
            else:
                writer.writerow([_fmt(get(k)) for _name, get in _COLUMNS])
        dt = time.perf_counter() - t0
        if not flush:
            fh.close()
        log.finish("completed", {})
    return dt / rows * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=3000)
    args = ap.parse_args()
    for flush in (True, False):
        us = statistics.median(per_row_us(args.rows, flush) for _ in range(5))
        what = "flushed every row" if flush else "buffered (old)  "
        print(f"run log, {what}: {us:6.1f} us per row = {us / 100:.2f} % of a 10 ms period")


if __name__ == "__main__":
    main()
