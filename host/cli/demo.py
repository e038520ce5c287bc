"""``python -m host demo``: the paper's targets on the emulated board (``host.experiment.demo``)."""

from __future__ import annotations

from typing import Any

from host.cli.argtypes import seconds
from host.experiment.demo import cmd_demo


def register(sub: Any) -> None:
    p = sub.add_parser("demo", help="track the paper's targets P1..P8 on the emulated board")
    p.add_argument("--targets", default="P1,P2,P3,P4,P5,P6,P7,P8", help="comma-separated names")
    p.add_argument("--log", default="runs", help="folder for the demo's logs (default: runs)")
    p.add_argument("--rig", help="rig TOML file (default: the paper's rig)")
    p.add_argument("--hold", type=seconds, default=2.0, help="hold each target for this long (s)")
    p.add_argument(
        "--settle-before", type=seconds, default=1.5, help="let the arm come to rest first (s)"
    )
    p.set_defaults(func=cmd_demo)
