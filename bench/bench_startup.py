"""How long a command takes to start: the emulated board until it serves, and a few commands.

    python bench/bench_startup.py [--runs 5]

Prints the median of several runs (the machine is shared: medians, not single runs).
A command line imports only its own command's module (``host/cli/__init__.py``), so
``emulate`` and ``status`` start without matplotlib or scipy.optimize.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time

from host.emulator import start_emulator


def _median_s(runs: int, fn) -> float:
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _emulator() -> None:
    with tempfile.TemporaryDirectory() as d, start_emulator(d):
        pass


def _command(*argv: str):
    def run() -> None:
        subprocess.run([sys.executable, "-m", "host", *argv], capture_output=True, check=False)

    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    print(f"emulated board, start to READY: {_median_s(args.runs, _emulator):.2f} s")
    for argv in (("emulate", "--help"), ("status", "--help"), ("points", "--json"), ("--help",)):
        print(f"python -m host {' '.join(argv)}: {_median_s(args.runs, _command(*argv)):.2f} s")


if __name__ == "__main__":
    main()
