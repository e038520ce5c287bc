"""Getting a board from the firmware back to the MicroPython REPL.

The firmware disables Ctrl-C (frames contain 0x03); it leaves for the REPL on
the REPL command, or on ``\\r\\x03`` (what mpremote sends first) at a frame start.

    how = escape_to_repl("/dev/ttyACM0")   # 'firmware', 'repl' or 'none'
"""

from __future__ import annotations

import time

import serial

from host.errors import LinkLost
from host.link.framing import Link, open_serial
from protocol import codec, table

ESCAPE = b"\r\x03"  # what mpremote sends first; the firmware's escape at a frame start


def escape_to_repl(port: str, baud: int = 115200, timeout: float = 3.0) -> str:
    """Ask running firmware for the REPL; return what answered: 'firmware', 'repl' or 'none'."""
    with Link(port, baud) as link:
        # the REPL command needs a session (a second writer must not stop a board)
        hello = {"proto_hash": codec.protocol_hash(), "proto_version": table.PROTOCOL_VERSION}
        seq = link.send("HELLO", hello)
        rec = link.wait_for(lambda f: f.msg == "HELLO_REPLY", 1.0)
        if rec is not None:
            link.session = rec.frame.fields["session"]
        seq = link.send("REPL", {"magic": table.REPL_MAGIC})
        rec = link.wait_for(lambda f: f.msg == "ACK" and f.fields["ack_seq"] == seq, 1.0)
        if rec is None:
            # Not our firmware, or at the REPL already, where the frame's leading 0x04 is
            # Ctrl-D: a soft reset that starts main.py. The escape takes a freshly started
            # firmware back to the REPL and is a harmless Ctrl-C at the REPL itself.
            link.tail.clear()
            try:
                link.write_raw(ESCAPE)
            except LinkLost:
                return "firmware"  # an armed board whose ACK was lost: it is resetting
            deadline = time.monotonic() + 1.0
            while time.monotonic() < deadline:
                if b">>> " in link.tail:  # the REPL's prompt after Ctrl-C
                    return "repl"
                time.sleep(0.02)
            return "none"
    return "firmware"


SOFT_REBOOT = b"MPY: soft reboot"
# Ctrl-C twice (stop whatever runs), Ctrl-B (raw REPL -> friendly; a banner at the friendly
# one), then Ctrl-D on an empty line: a soft reset that runs main.py.
START_MAIN = b"\r\x03\x03\x02\r\x04"


def at_repl(tail: bytes | bytearray) -> bool:
    """Whether what a board sent looks like MicroPython's REPL, friendly or raw."""
    return b">>> " in tail or b"raw REPL" in tail or b"\x04>" in tail


def start_main(link: Link) -> None:
    """From either REPL, soft-reset into ``main.py`` (the firmware) on an open link."""
    link.tail.clear()
    link.write_raw(START_MAIN)


def boot_output(port: str, baud: int = 115200, timeout: float = 4.0) -> str | None:
    """What ``main.py`` prints on a soft reset at the REPL (a traceback, say); None if no
    REPL answered. For a board that should run the firmware and does not."""
    ser = open_serial(port, baud)
    try:
        # Ctrl-C, and wait for a quiet line: frames the host sent before (each 0x04 in
        # them a soft reset at the REPL) may still be restarting main.py
        ser.write(ESCAPE + b"\x03")
        give_up = time.monotonic() + timeout
        heard = time.monotonic()
        while time.monotonic() - heard < 0.3 and time.monotonic() < give_up:
            if ser.read(4096):
                heard = time.monotonic()
        ser.write(b"\r\x04")  # a clean line at the REPL, then Ctrl-D
        got = b""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            got += ser.read(4096)
            start = got.rfind(SOFT_REBOOT)
            if start >= 0 and b">>> " in got[start:]:
                text = got[start + len(SOFT_REBOOT) :].decode("utf-8", "replace")
                # the boot's own output ends where the REPL's banner starts
                return text.split("MicroPython v", 1)[0].replace("\r", "").strip()
    except (serial.SerialException, OSError):
        return None
    finally:
        ser.close()
    return None
