"""The ``softwear`` command line (also ``python -m host``).

Each group of commands lives in its own ``host.cli.*`` module exposing
``register(subparsers)``; a command's function takes the parsed arguments and
returns an exit status. User errors (:class:`host.errors.UserError`,
:class:`host.rig.RigError`) print one line and exit non-zero.

    softwear points --json
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from host import __version__
from host.errors import UserError, program_name
from host.rig import RigError
from protocol.codec import ProtocolError

# Each module and the commands it registers. A command line naming one command imports
# only its module (``emulate`` starts in a fifth of the time of importing them all);
# tests/host/test_cli_errors.py checks this table against what each module registers.
COMMANDS = {
    "host.cli.geometry": ("points", "workspace", "singularities", "trajectory"),
    "host.cli.imu": ("angles",),
    "host.cli.scan": ("scan",),
    "host.cli.emulate": ("emulate",),
    "host.cli.board": (
        "run",
        "status",
        "disarm",
        "clear-faults",
        "reset",
        "ports",
        "repl",
        "flash",
    ),
    "host.cli.campaign": ("campaign", "demo", "report"),
    "host.cli.rig": ("rig-keys", "rig-init"),
    "host.cli.sysid": ("sysid", "tune"),
    "host.cli.faultsuite": ("faults",),
    "host.cli.plot": ("plot", "export"),
}
COMMAND_MODULES = tuple(COMMANDS)


def _modules_for(argv: Sequence[str] | None) -> tuple[str, ...]:
    """The one module a command line needs, or all (help, a typo: argparse lists them)."""
    words = list(sys.argv[1:] if argv is None else argv)
    first = next((w for w in words if not w.startswith("-")), None)
    for module, names in COMMANDS.items():
        if first in names:
            return (module,)
    return COMMAND_MODULES


def build_parser(argv: Sequence[str] | None = None, every: bool = True) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=program_name(),
        description="Closed-loop control of a pneumatic soft wearable: host supervisor and tools.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES if every else _modules_for(argv):
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        module.register(sub)
    for name, p in sub.choices.items():
        p.set_defaults(parser=p)  # so an unknown option is reported by its own command
        for action in p._actions:  # nested groups (sysid record|fit) report their own
            if isinstance(action, argparse._SubParsersAction):
                for q in action.choices.values():
                    q.set_defaults(parser=q)
        del name
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        parser = build_parser(argv, every=False)  # imports numpy...: Ctrl-C may come already
        args, extra = parser.parse_known_args(argv)
        if extra:  # said by the command's own parser, with its own usage
            sub = getattr(args, "parser", parser)
            sub.error(f"unrecognized arguments: {' '.join(extra)}")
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
    except ModuleNotFoundError as exc:
        if (exc.name or "").split(".")[0] in ("host", "protocol", "device"):
            raise  # our own code: a bug, not a missing install
        print(f"error: {missing_module_hint(exc.name)}", file=sys.stderr)
        return 2


def missing_module_hint(name: str | None) -> str:
    return (
        f"the Python module {name!r} is not installed here: run 'make setup' and use "
        ".venv/bin/python -m host (or: pip install -e .)"
    )
