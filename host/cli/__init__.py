"""The ``python -m host`` command line.

Each group of commands lives in its own ``host.cli.*`` module exposing
``register(subparsers)``; a command's function takes the parsed arguments and
returns an exit status. User errors (:class:`host.errors.UserError`,
:class:`host.rig.RigError`) print one line and exit non-zero.

    python -m host points --json
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from host import __version__
from host.errors import UserError
from host.rig import RigError
from protocol.codec import ProtocolError

COMMAND_MODULES = (
    "host.cli.geometry",
    "host.cli.imu",
    "host.cli.emulate",
    "host.cli.board",
    "host.cli.campaign",
    "host.cli.rig",
    "host.cli.faults",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m host",
        description="Closed-loop control of a pneumatic soft wearable: host supervisor and tools.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        parser = build_parser()  # imports numpy, scipy...: Ctrl-C may come already
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return 2
        return int(args.func(args) or 0)
    except (UserError, RigError, ProtocolError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return getattr(exc, "exit_code", 2)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
