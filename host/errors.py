"""The host's exception hierarchy.

Every error a user can cause (a bad rig file, a wrong port, a board that
speaks another protocol) is a :class:`UserError` subclass; the command line
prints its message on one line and exits non-zero, without a traceback.
"""

from __future__ import annotations


class UserError(Exception):
    """A problem the user can fix; ``str(exc)`` says what and how."""

    exit_code = 2


class BoardError(UserError):
    """The board refused, went silent, rebooted or speaks another protocol."""

    exit_code = 3


class LinkLost(BoardError):
    """The serial port went away (cable unplugged, emulator stopped)."""
