"""Cost of a lockstep run: wall time per simulated second, the whole host and board in process.

Runs one target in lockstep (host/run/lockstep.py: the firmware, the
host's run loop and codec, the plant and the simulated IMUs on a virtual
clock) several times and prints the median wall time per simulated second,
and what a campaign of the paper's 64 runs would take on one core. Each run
includes its fixed costs (rig, calibration, handshake, log files).

    python bench/bench_lockstep.py [--target P4] [--runs 5] [--hold 2.0]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from host.run.lockstep import run_lockstep


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--target", default="P4")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--hold", type=float, default=2.0, help="hold at the target, s")
    args = ap.parse_args()
    walls, sims = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.runs):
            r = run_lockstep(args.target, seed=i, log_dir=Path(tmp), hold_s=args.hold)
            if r.run.exit_code != 0:
                raise SystemExit(f"run {i}: {r.run.exit_reason}")
            walls.append(r.wall_s)
            sims.append(r.simulated_s)
    per_s = statistics.median(w / s for w, s in zip(walls, sims, strict=True))
    sim = statistics.median(sims)
    print(f"lockstep {args.target}, median of {args.runs} runs of {sim:.2f} s simulated")
    print(f"  wall per run                : {statistics.median(walls) * 1000:8.1f} ms")
    print(f"  wall per simulated second   : {per_s * 1000:8.1f} ms  ({1 / per_s:5.1f} x real time)")
    print(f"  64 such runs on one core    : {64 * statistics.median(walls):8.1f} s")


if __name__ == "__main__":
    main()
