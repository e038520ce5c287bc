"""Helpers for tests that drive the emulated board through its pseudo-terminal.

``run_mpremote`` runs the real ``mpremote`` against a port; ``start_host_run`` starts
``host run`` against it (P6, simulated IMUs, a 10 s hold); ``RawRepl`` speaks
MicroPython's raw REPL with pyserial, byte by byte, so tests can check the
exact bytes the board sends; ``read_csv`` reads an emulator trace.

    with start_emulator(tmp, extra_args=["--blank"]) as emu:
        repl = RawRepl(emu.port)
        out, err = repl.exec("print(1)")
"""

from __future__ import annotations

import csv
import subprocess
import sys
import time
from pathlib import Path

import serial

MPREMOTE = Path(sys.executable).with_name("mpremote")


def run_mpremote(port: str, *args: str, timeout_s: float = 20.0) -> subprocess.CompletedProcess:
    """``mpremote connect PORT args...``; output as text, never raises on exit status."""
    return subprocess.run(
        [str(MPREMOTE), "connect", port, *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )


class RawRepl:
    """A raw-REPL client over pyserial, in the style of mpremote's transport."""

    def __init__(self, port: str, timeout_s: float = 5.0) -> None:
        self.s = serial.Serial(port, timeout=0.05)
        self.timeout_s = timeout_s

    def close(self) -> None:
        self.s.close()

    def read_until(self, ending: bytes, timeout_s: float | None = None) -> bytes:
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        data = b""
        while not data.endswith(ending):
            if time.monotonic() > deadline:
                raise TimeoutError("waited for %r, got %r" % (ending, data[-200:]))
            data += self.s.read(1)
        return data

    def drain(self, quiet_s: float = 0.1) -> bytes:
        data = b""
        last = time.monotonic()
        while time.monotonic() - last < quiet_s:
            chunk = self.s.read(4096)
            if chunk:
                data += chunk
                last = time.monotonic()
        return data

    def enter(self, soft_reset: bool = False) -> None:
        self.s.write(b"\r\x03")
        time.sleep(0.05)
        self.s.reset_input_buffer()
        self.s.write(b"\r\x01")
        self.read_until(b"raw REPL; CTRL-B to exit\r\n>")
        if soft_reset:
            self.s.write(b"\x04")
            self.read_until(b"soft reboot\r\n")
            self.read_until(b"raw REPL; CTRL-B to exit\r\n>")

    def send(self, code: str | bytes) -> None:
        """Send code in plain raw mode and wait for OK (the code may still be running)."""
        data = code.encode() if isinstance(code, str) else code
        self.s.write(data + b"\x04")
        self.read_until(b"OK")

    def follow(self, timeout_s: float | None = None) -> tuple[str, str]:
        out = self.read_until(b"\x04", timeout_s)[:-1]
        err = self.read_until(b"\x04", timeout_s)[:-1]
        self.read_until(b">", timeout_s)
        return out.decode(errors="replace"), err.decode(errors="replace")

    def exec(self, code: str | bytes, timeout_s: float | None = None) -> tuple[str, str]:
        self.send(code)
        return self.follow(timeout_s)


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def wait_for_rows(path: Path, pred, timeout_s: float = 3.0) -> list[dict[str, str]]:
    """Trace rows matching ``pred``, waiting for the once-a-second flush."""
    deadline = time.monotonic() + timeout_s
    while True:
        rows = [r for r in read_csv(path) if pred(r)]
        if rows or time.monotonic() > deadline:
            return rows
        time.sleep(0.1)


def start_host_run(emu, log_dir: Path) -> subprocess.Popen:
    """``python -m host run`` to P6 on the emulated board with its simulated IMUs, holding
    10 s (long enough to be interrupted), logging into ``log_dir``; stdout and stderr piped."""
    cmd = [
        sys.executable,
        "-m",
        "host",
        "run",
        "--port",
        emu.port,
        "--target",
        "P6",
        "--imu",
        f"sim:{emu.imu}",
        "--log",
        str(log_dir),
        "--hold",
        "10",
    ]
    root = Path(__file__).resolve().parents[2]
    return subprocess.Popen(cmd, cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
