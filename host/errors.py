"""The host's exception hierarchy.

Every error a user can cause (a bad rig file, a wrong port, a board that
speaks another protocol) is a :class:`UserError` subclass; the command line
prints its message on one line and exits non-zero, without a traceback.
"""

from __future__ import annotations

import os
import sys


def program_name(argv0: str | None = None) -> str:
    """``softwear`` when run as the console script, else ``python -m host``."""
    name = os.path.basename(argv0 if argv0 is not None else sys.argv[0])
    return "softwear" if name.startswith("softwear") else "python -m host"


def command_hint(args: str) -> str:
    """A command to run, named as the user started this program (``softwear reset ...``)."""
    return f"{program_name()} {args}"


class UserError(Exception):
    """A problem the user can fix; ``str(exc)`` says what and how."""

    exit_code = 2


class BoardError(UserError):
    """The board refused, went silent, rebooted or speaks another protocol."""

    exit_code = 3


class LinkLost(BoardError):
    """The serial port went away (cable unplugged, emulator stopped)."""
