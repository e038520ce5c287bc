"""``softwear faults``: the fault suite on the emulated board, and its table.

softwear faults --quick --out build/faults
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from host.errors import UserError


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "faults",
        help="provoke every fault on the emulated board and write the reliability table",
        description=(
            "Run the fault suite while a trajectory is tracked on the emulated board; writes "
            "DIR/reliability.md and DIR/reliability.json and exits 1 if any row fails."
        ),
    )
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the table and the runs")
    p.add_argument("--quick", action="store_true", help="one repetition, short fuzz (make test)")
    p.add_argument("--reps", type=int, help="repetitions per fault (default 1 quick, 5 long)")
    p.add_argument("--only", action="append", metavar="KEY", help="run only this fault; repeatable")
    p.add_argument("--jobs", type=int, default=2, help="faults run in parallel (default 2)")
    p.add_argument("--rig", help="rig TOML file (default: the paper's rig)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from host.faultsuite.catalogue import ALL_FAULTS
    from host.faultsuite.suite import run_suite
    from host.rig import load_rig

    keys = {f.key for f in ALL_FAULTS}
    for key in args.only or []:
        if key not in keys:
            raise UserError("--only %s: expected one of %s" % (key, ", ".join(sorted(keys))))
    if args.reps is not None and not 1 <= args.reps <= 1000:
        raise UserError("--reps %d: expected 1..1000" % args.reps)
    if not 1 <= args.jobs <= 16:
        raise UserError("--jobs %d: expected 1..16" % args.jobs)
    report = run_suite(
        Path(args.out),
        quick=args.quick,
        reps=args.reps,
        only=args.only,
        jobs=args.jobs,
        rig=load_rig(args.rig),
        progress=lambda line: print(line, file=sys.stderr, flush=True),
    )
    print(report.markdown)
    print("table: %s" % (Path(args.out) / "reliability.md"), file=sys.stderr)
    return 0 if report.ok else 1
