"""``python -m host campaign`` and ``demo``: the paper's experiments and their report.

python -m host campaign --engine lockstep --out runs/campaign
python -m host campaign --engine rp2040 --reps 1 --controller improved --out runs/chip
python -m host campaign --engine board --port /dev/ttyACM0 --imu metawear: --out runs/rig
python -m host demo          # 64 lockstep runs, then P1..P8 through the emulator
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from host.campaign.controllers import CONTROLLERS, parse_controllers
from host.campaign.runner import (
    ENGINES,
    CampaignOptions,
    rebuild_report,
    run_campaign,
    summary_lines,
)
from host.cli.argtypes import integer, seconds
from host.errors import UserError
from host.geometry.targets import get_target
from host.rig import load_rig

ALL_TARGETS = "P1,P2,P3,P4,P5,P6,P7,P8"


def _targets(text: str) -> tuple[str, ...]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise UserError(f"--targets {text!r}: name at least one target, e.g. P1,P4")
    return tuple(get_target(n).name for n in names)


def _plant_error(text: str) -> tuple[float, float]:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) not in (1, 2) or not all(-0.9 <= v <= 2.0 for v in vals):
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected G or G,D, fractions from -0.9 to 2 (e.g. 0.3 or 0.3,-0.3)"
        )
    return (vals[0], vals[-1])


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--targets", default=ALL_TARGETS, help=f"comma-separated (default {ALL_TARGETS})"
    )
    p.add_argument("--reps", type=integer(1, 100), default=8, help="repetitions (default 8)")
    p.add_argument(
        "--controller",
        default="paper",
        help=f"comma-separated, compared side by side: {', '.join(CONTROLLERS)} (default paper)",
    )
    p.add_argument("--rig", help="rig TOML file (default: the paper's rig)")
    p.add_argument(
        "--seed", type=integer(0, 2**20), default=1, help="lockstep and rp2040 seed (default 1)"
    )
    p.add_argument(
        "--jobs",
        type=integer(0, 64),
        default=0,
        help="lockstep or rp2040 processes (default one per core)",
    )
    p.add_argument("--settle", type=seconds, default=1.0, help="settle at P0 before each run (s)")
    p.add_argument("--hold", type=seconds, default=2.0, help="hold each target (s)")


def register(sub: Any) -> None:
    p = sub.add_parser(
        "campaign",
        help="the paper's 64 experiments (controllers x targets x reps), metrics and a report",
        description="Every controller x target x repetition: back to P0, settle, the quintic to "
        "the target, hold; writes metrics.json, report.md and report.html in --out.",
    )
    p.add_argument(
        "--engine",
        choices=ENGINES,
        default="lockstep",
        help="lockstep: the firmware in process on a virtual clock (default); rp2040: on the "
        "emulated RP2040, its clock virtual; emulator: the emulated board in real time; "
        "board: a real board (--port, --imu)",
    )
    _common(p)
    p.add_argument("--port", help="the board's serial port (--engine board)")
    p.add_argument("--imu", help="IMU source, e.g. metawear: (--engine board)")
    p.add_argument(
        "--plant-error",
        type=_plant_error,
        default=(0.0, 0.0),
        metavar="G[,D]",
        help="lockstep, rp2040: the simulated arm's gain and damping off by these fractions "
        "from the rig's model, which the controllers keep (0.3 = 30 %% more; one value for both)",
    )
    p.add_argument("--out", required=True, help="campaign folder (new or empty)")
    p.add_argument("--json", action="store_true", help="print metrics.json to stdout")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_campaign)

    d = sub.add_parser(
        "demo",
        help="the paper's campaign in lockstep, then P1..P8 once on the emulated board",
    )
    _common(d)
    d.add_argument("--log", default="runs", help="folder for the demo's campaigns (default runs)")
    d.add_argument("--no-emulator", action="store_true", help="the lockstep campaign only")
    d.add_argument(
        "--json",
        action="store_true",
        help="print both campaigns (folders, reports, metrics.json) as one JSON document; "
        "the tables go to stderr",
    )
    d.set_defaults(func=cmd_demo)

    r = sub.add_parser(
        "report",
        help="a campaign's report.md, report.html and figures again, from its folder",
        description="Rebuild report.md, report.html and figures/ from a campaign folder's "
        "metrics.json and run folders (after a Ctrl-C while the figures were drawn, or "
        "with another rig file's drawing of the arm).",
    )
    r.add_argument("folder", metavar="CAMPAIGN_DIR", help="a campaign folder (campaign --out)")
    r.add_argument("--rig", help="rig TOML file (default: the one the campaign ran with)")
    r.set_defaults(func=cmd_report)


def _options(args: argparse.Namespace, engine: str, out: Path, reps: int) -> CampaignOptions:
    return CampaignOptions(
        out=str(out),
        engine=engine,
        targets=_targets(args.targets),
        reps=reps,
        controllers=tuple(parse_controllers(args.controller)),
        rig=args.rig,
        seed=args.seed,
        jobs=args.jobs,
        port=getattr(args, "port", None),
        imu=getattr(args, "imu", None),
        settle_s=args.settle,
        hold_s=args.hold,
        plant_error=getattr(args, "plant_error", (0.0, 0.0)),
        progress=not getattr(args, "no_progress", False),
    )


def _stopped(m: dict[str, Any]) -> str:
    if m["complete"]:
        return ""
    why = m.get("stopped") or "interrupted"
    return " (interrupted)" if why == "interrupted" else f" (stopped: {why})"


def _report(result: Any, out: Any = None) -> None:
    out = out or sys.stdout
    for line in summary_lines(result.metrics):
        print(line, file=out)
    m = result.metrics
    print(
        f"{m['runs_done']} of {m['runs_planned']} runs in {m['wall_s']:.1f} s"
        + _stopped(m)
        + (f"; {len(m['runs_failed'])} failed" if m["runs_failed"] else ""),
        file=out,
    )
    if result.report_html:
        print(f"report: {result.report_md} and {result.report_html}", file=out)


def cmd_report(args: argparse.Namespace) -> int:
    md, page = rebuild_report(Path(args.folder), args.rig)
    print(f"report: {md} and {page}")
    return 0


def cmd_campaign(args: argparse.Namespace) -> int:
    result = run_campaign(_options(args, args.engine, Path(args.out), args.reps))
    if args.json:
        print(json.dumps(result.metrics, indent=1))
    else:
        _report(result)
    return result.exit_code


def _demo_part(result: Any) -> dict[str, Any]:
    """One campaign of the demo as ``--json`` prints it: what its text report says."""
    return {
        "folder": str(result.out),
        "report_md": None if result.report_md is None else str(result.report_md),
        "report_html": None if result.report_html is None else str(result.report_html),
        "exit_code": result.exit_code,
        "metrics": result.metrics,
    }


def cmd_demo(args: argparse.Namespace) -> int:
    root = Path(args.log) / time.strftime("demo-%Y%m%dT%H%M%S")
    if Path(args.log).exists() and not Path(args.log).is_dir():
        raise UserError(f"--log {args.log}: is a file, not a folder")
    # every option checked before a folder is made: a mistake leaves nothing behind
    lock_opts = _options(args, "lockstep", root / "lockstep", args.reps)
    emu_opts = _options(args, "emulator", root / "emulator", 1)
    load_rig(args.rig)
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--log {args.log}: cannot create {root} ({exc.strerror})") from None
    # with --json, stdout holds the JSON document only; the narration goes to stderr
    say = sys.stderr if args.json else sys.stdout
    print(
        f"lockstep campaign: the firmware, plant and IMUs on a virtual clock ({root}/lockstep)",
        file=say,
    )
    lock = run_campaign(lock_opts)
    _report(lock, say)
    emu = None
    if not (lock.exit_code == 130 or args.no_emulator):
        print(file=say)
        print(
            f"emulator: the same targets once, in real time on the emulated board "
            f"({root}/emulator)",
            file=say,
        )
        emu = run_campaign(emu_opts)
        _report(emu, say)
    code = lock.exit_code if emu is None else max(lock.exit_code, emu.exit_code)
    if args.json:
        doc = {
            "folder": str(root),
            "lockstep": _demo_part(lock),
            "emulator": None if emu is None else _demo_part(emu),
            "exit_code": code,
        }
        print(json.dumps(doc, indent=1))
    return code
