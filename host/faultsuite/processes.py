"""One repetition's processes: the host's command, its run folder and reaping, a quiet HELLO."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from host.errors import UserError
from host.faultsuite.records import QUIET_S
from host.link.framing import Link
from host.link.session import Session
from host.rig import Rig
from host.runlog.read import read_rows


def wait_streaming(log_dir: Path, host: subprocess.Popen[bytes], timeout_s: float = 40.0) -> Path:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for csv_path in log_dir.glob("*/telemetry.csv"):
            if csv_path.read_text().count("STREAMING") > 20:
                return csv_path.parent
        if host.poll() is not None:
            break
        time.sleep(0.05)
    raise RuntimeError("the run never started streaming (host exit %s)" % host.poll())


def reap(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait()


BOOT_S = 5.0  # a board reset by the fault may still be booting: this long to come back


def hello_ms(port: str, rig: Rig) -> float | None:
    """After a quiet line, how long the board takes to answer HELLO (None: it did not).

    A board the fault reset is first given BOOT_S to answer at all (on a loaded machine
    the emulated boot takes longer than the HELLO's own timeout): its boot is not the
    latency measured here, which is a booted board's on a quiet line.
    """
    deadline = time.monotonic() + BOOT_S
    while True:
        try:
            with Link(port) as link:
                Session(link, rig).hello(check=False)
            break
        except Exception:
            if time.monotonic() >= deadline:
                return None
    time.sleep(QUIET_S)
    try:
        with Link(port) as link:
            t = time.monotonic()
            Session(link, rig).hello(check=False)
            return 1000 * (time.monotonic() - t)
    except Exception:
        return None


def log_rows(folder: Path | None) -> tuple[set[int], dict[str, Any], list[dict[str, str]]]:
    if folder is None:
        return set(), {}, []
    try:  # the log alone: a full disk may have cut run.json, not the rows before it
        header, body, _cut = read_rows(folder)
        rows = [dict(zip(header, r, strict=True)) for r in body]
    except UserError:  # a host killed before it wrote the header
        rows = []
    seqs = {int(r["seq"]) for r in rows if r.get("seq")}
    try:
        meta = json.loads((folder / "run.json").read_text())
    except (OSError, ValueError):
        meta = {}
    return seqs, meta, rows


def host_cmd(port: str, imu: str, log_dir: Path) -> list[str]:
    return [
        sys.executable,
        "-m",
        "host",
        "run",
        "--port",
        port,
        "--target",
        "P6",
        "--imu",
        "sim:" + imu,
        "--log",
        str(log_dir),
        "--settle",
        "0.3",
        "--duration",
        "auto",
        "--hold",
        "1.5",
    ]
