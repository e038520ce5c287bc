"""Results a person reads: ``plot`` (a run as a figure) and ``export`` (runs to MATLAB).

softwear plot runs/20261216T190039-P4                 # writes runs/.../run.png
softwear plot runs/compare/runs/paper/P4/rep0 --out p4.png
softwear export runs/compare --mat compare.mat         # a campaign: a struct per run + metrics
softwear export runs/20261216T190039-P4 --mat p4.mat   # one run
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

from host.cli.argtypes import check_output
from host.errors import UserError


def _with_trace(rec: Any, trace: str | None) -> Any:
    """The run with the true arm from an emulator trace (``softwear emulate --trace``)."""
    if not trace:
        return rec
    from host.campaign.runner import truth_from_trace

    t0 = rec.meta.get("t0_monotonic")
    if not isinstance(t0, int | float):
        raise UserError(f"{rec.folder}: run.json has no t0_monotonic to lay the trace over")
    if not Path(trace).is_file():
        raise UserError(f"--trace {trace}: no such file")
    try:
        times, angles = truth_from_trace(Path(trace))
    except (KeyError, ValueError, OSError) as exc:
        raise UserError(f"--trace {trace}: not an emulator trace ({exc})") from None
    t = times - t0
    t_log = rec.t_s
    if not ((t >= t_log[0]) & (t <= t_log[-1])).any():
        raise UserError(f"--trace {trace}: holds no sample of this run's time (another session?)")
    return dataclasses.replace(rec, truth=(t, angles))


def cmd_plot(args: argparse.Namespace) -> int:
    from host.runlog.plot import exit_faults, fault_summary, save_run_plot
    from host.runlog.read import read_run

    rec = _with_trace(read_run(args.run_dir), args.trace)
    out = Path(args.out) if args.out else Path(args.run_dir) / "run.png"
    check_output(out, "--out", suffix=(".png", ".svg", ".pdf"))  # SVG, PDF: for a paper
    save_run_plot(rec, out)
    t = rec.t_s
    source = args.trace or "truth.csv"
    truth = f", true arm from {source}" if rec.truth is not None else ""
    print(
        f"wrote {out}: {len(rec)} rows, {t[0]:.2f} to {t[-1]:.2f} s{truth}; "
        f"exit: {rec.meta.get('exit_reason', 'running')}"
    )
    for line in fault_summary(rec):
        print(f"  fault {line}")
    late = exit_faults(rec)
    if late:
        print(f"  faults at exit (after the last row): {', '.join(late)}")
    if rec.cut_rows:
        print("  note: the log's last row was cut short (the writer was stopped); left out")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from host.runlog.matlab import export, export_record
    from host.runlog.read import read_run

    if args.trace:
        res = export_record(_with_trace(read_run(args.folder), args.trace), Path(args.mat))
    else:
        res = export(args.folder, args.mat)
    if "campaign" in res.variables:
        runs = [v for v in res.variables if v not in ("metrics", "campaign")]
        shown = ", ".join(runs[:4]) + (", ..." if len(runs) > 4 else "")
        print(
            f"wrote {res.path}: {res.runs} runs as structs ({shown}), "
            f"metrics ({res.metrics_rows} rows; struct2table(metrics) in MATLAB), campaign"
        )
    else:
        print(f"wrote {res.path}: one run, {len(res.variables)} variables (see description)")
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser(
        "plot",
        help="a run's figure: tracking, duties, board state and faults over time (PNG)",
        description="Draw one run folder (telemetry.csv, run.json and, in simulation, "
        "truth.csv): per joint the setpoint, the IMU estimate and the true angle where known; "
        "the pump and vent duties of each joint's channels; the board's state and faults.",
    )
    p.add_argument("run_dir", metavar="RUN_DIR", help="a run folder (softwear run, campaign)")
    p.add_argument(
        "--out",
        metavar="FILE.png|.svg|.pdf",
        help="the figure; .svg and .pdf are vector, for a paper (default RUN_DIR/run.png)",
    )
    p.add_argument(
        "--trace",
        metavar="TRACE.csv",
        help="the emulator's trace (softwear emulate --trace) for the true arm of a run on the "
        "emulated board; a campaign's runs have theirs in truth.csv",
    )
    p.set_defaults(func=cmd_plot)

    e = sub.add_parser(
        "export",
        help="a run or a campaign as a MATLAB .mat file (units in the variable names)",
        description="Write a run folder's log (t_s, elbow_estimate_deg, pump2_duty_pct...) or "
        "a campaign folder (a struct per run, the metrics table, the settings) with "
        "scipy.io.savemat.",
    )
    e.add_argument("folder", metavar="RUN_DIR|CAMPAIGN_DIR", help="a run or campaign folder")
    e.add_argument("--mat", required=True, metavar="FILE.mat", help="the file to write")
    e.add_argument(
        "--trace",
        metavar="TRACE.csv",
        help="a run on the emulated board: its true arm from the emulator's trace",
    )
    e.set_defaults(func=cmd_export)
