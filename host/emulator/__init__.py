"""The emulated board: MicroPython's REPL on a pseudo-terminal, driving a simulated plant.

``python -m host emulate`` runs it as a process; :func:`start_emulator` does
the same from Python (tests, benchmarks) and hands back the port to open.

    with start_emulator(tmp_path) as emu:
        subprocess.run(["mpremote", "connect", emu.port, "fs", "ls"], check=True)
"""

from __future__ import annotations

import contextlib
import os
import select
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

REPO = Path(__file__).resolve().parent.parent.parent


class EmulatorStartError(RuntimeError):
    """The emulator process did not report its port in time."""


@dataclass
class EmulatorHandle:
    """A running ``python -m host emulate`` process."""

    proc: subprocess.Popen[bytes]
    port: str
    imu: str | None
    flash: Path | None
    log_path: Path
    _log: IO[bytes] | None = field(default=None, repr=False)

    def log(self) -> str:
        """What the emulator wrote on stderr so far."""
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def stop(self, timeout_s: float = 5.0) -> int:
        """SIGTERM (outputs safe, trace flushed), then SIGKILL if it hangs; the exit status."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=timeout_s)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        if self._log is not None:
            self._log.close()
            self._log = None
        return self.proc.returncode

    def __enter__(self) -> EmulatorHandle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def start_emulator(
    tmpdir: Path | str,
    trace: Path | str | None = None,
    extra_args: Sequence[str] = (),
    timeout_s: float = 20.0,
) -> EmulatorHandle:
    """Spawn ``python -m host emulate`` and wait for its ``PORT`` (and ``IMU``) lines.

    ``tmpdir`` receives the emulator's stderr as ``emulator.log``. Pass
    ``--flash DIR`` or ``--blank`` in ``extra_args`` to choose the flash.
    """
    tmp = Path(tmpdir)
    tmp.mkdir(parents=True, exist_ok=True)
    log_path = tmp / "emulator.log"
    cmd = [sys.executable, "-m", "host", "emulate"]
    if trace is not None:
        cmd += ["--trace", str(trace)]
    cmd += list(extra_args)
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env["PYTHONUNBUFFERED"] = "1"
    log = open(log_path, "wb")
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=log, env=env)
    assert proc.stdout is not None
    info: dict[str, str] = {}
    buf = b""
    deadline = time.monotonic() + timeout_s
    fd = proc.stdout.fileno()
    try:
        while "READY" not in info:
            left = deadline - time.monotonic()
            if left <= 0:
                raise EmulatorStartError("no READY from the emulator within %.0f s" % timeout_s)
            ready, _, _ = select.select([fd], [], [], left)
            if not ready:
                continue
            chunk = os.read(fd, 4096)
            if not chunk:
                raise EmulatorStartError(
                    "emulator exited (status %s): %s"
                    % (proc.wait(), log_path.read_text(errors="replace")[-2000:])
                )
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                key, _, value = line.decode().strip().partition(" ")
                info[key] = value
    except BaseException:
        with contextlib.suppress(Exception):
            proc.kill()
            proc.wait(timeout=5)
        log.close()
        raise
    return EmulatorHandle(
        proc=proc,
        port=info["PORT"],
        imu=info.get("IMU"),
        flash=Path(info["FLASH"]) if "FLASH" in info else None,
        log_path=log_path,
        _log=log,
    )


__all__ = ["EmulatorHandle", "EmulatorStartError", "start_emulator"]
