"""Restarting a board's firmware from the host, confirmed by a new boot id.

The firmware leaves for the REPL on the REPL command (an armed board through a
hard reset into a boot that stays at the REPL once); at the REPL, Ctrl-D on an
empty line is MicroPython's soft reset, which runs ``main.py`` afresh. The new
firmware's HELLO_REPLY carries a new random boot id: that, not an ACK, is the
proof that the board started again (its faults and configuration forgotten).

    old, info = reset_board("/dev/ttyACM0", rig)     # BoardError if no new boot came
"""

from __future__ import annotations

import time

from host.errors import BoardError, UserError, command_hint
from host.link.flash import wait_for_port
from host.link.framing import Link
from host.link.repl import boot_output
from host.link.session import BoardInfo, Session
from host.rig import Rig
from protocol import codec, table

SOFT_RESET = b"\r\x04"  # at the friendly REPL: an empty line, then Ctrl-D


def _hello_once(port: str, rig: Rig, baud: int, deadline: float, first: bytes = b"") -> BoardInfo:
    """One HELLO on a port that may be coming back from a reset; UserError if none yet."""
    wait_for_port(port, max(0.1, deadline - time.monotonic()))
    with Link(port, baud) as link:
        if first:
            link.write_raw(first)
        return Session(link, rig).hello(check=False)


def reset_board(
    port: str, rig: Rig, baud: int = 115200, timeout_s: float = 15.0
) -> tuple[int | None, BoardInfo]:
    """Reset the firmware on ``port``; (the old boot id or None, the new board's HELLO)."""
    old: int | None = None
    with Link(port, baud) as link:
        try:
            old = Session(link, rig).hello(check=False).boot_id
            link.request("REPL", {"magic": table.REPL_MAGIC}, "ACK")
        except BoardError:
            pass  # no firmware answering (at the REPL already?): the soft reset starts it
    deadline = time.monotonic() + timeout_s
    last: Exception | None = None
    while time.monotonic() < deadline:
        time.sleep(0.3)  # an armed board resets (and a USB one re-enumerates)
        try:
            # at the REPL a soft reset into main.py; to running firmware, noise it drops
            info = _hello_once(port, rig, baud, deadline, SOFT_RESET)
            if info.boot_id != old:
                return old, info
            last = BoardError("the boot id did not change")
        except UserError as exc:  # the port not back yet, no answer yet
            last = exc
    raise BoardError(
        f"the board on {port} did not come back with a new boot within {timeout_s:.0f} s "
        f"({last}); unplug it and plug it in again, then: {command_hint('status')} --port {port}"
    )


def await_firmware(port: str, rig: Rig, baud: int = 115200, timeout_s: float = 15.0) -> BoardInfo:
    """Wait for the firmware a reset started to answer HELLO with this host's protocol.

    BoardError, in one line, when it does not: the hash it speaks instead, or (no answer)
    the last line ``main.py`` printed, read back over the REPL -- a traceback's, say.
    """
    deadline = time.monotonic() + timeout_s
    last: Exception | None = None
    while time.monotonic() < deadline:
        try:
            info = _hello_once(port, rig, baud, deadline)
            break
        except UserError as exc:  # the port not back yet, no answer yet
            last = exc
            time.sleep(0.3)
    else:
        said = boot_output(port, baud)
        if said:
            lines = [line for line in said.splitlines() if line.strip()]
            why = f"at the REPL, main.py said: {lines[-1].strip()}"
        elif said is None:
            why = f"nothing answered ({last})"
        else:
            why = "at the REPL, main.py printed nothing"
        raise BoardError(
            f"the firmware on {port} did not answer HELLO within {timeout_s:.0f} s after the "
            f"reset: {why}; see it all with: mpremote connect {port} repl, then Ctrl-D"
        )
    host = codec.protocol_hash()
    if info.proto_hash != host:
        raise BoardError(
            f"the board on {port} runs protocol hash 0x{info.proto_hash:08x} (firmware "
            f"{info.fw_version}), this host 0x{host:08x}: were these files flashed from this "
            "checkout? flash again"
        )
    return info
