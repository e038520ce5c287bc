"""Flashing a board: the files of ``device/manifest.py``, copied with ``mpremote``.

pairs = flash_files(mpy=False, build=Path("build/flash"))
copy_with_mpremote("/dev/ttyACM0", pairs)       # then resets the board
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from device import manifest
from host.errors import UserError

REPO = Path(__file__).resolve().parents[2]


def flash_files(mpy: bool, build: Path, repo: Path = REPO) -> list[tuple[Path, str]]:
    """(local file, board path) pairs that make up a flashed board, from the manifest.

    With ``mpy`` every module but ``main.py`` is compiled with ``mpy-cross`` into
    ``build`` first (MicroPython runs ``main.py`` only as source).
    """
    if mpy and importlib.util.find_spec("mpy_cross") is None:
        raise UserError(
            "flash --mpy compiles with mpy-cross, which is not installed: "
            "pip install mpy-cross (or make setup), or flash without --mpy"
        )
    pairs: list[tuple[Path, str]] = []
    for rel, remote in manifest.board_files():
        src = repo / rel
        if mpy and Path(remote).name != "main.py":
            out = build / Path(rel).with_suffix(".mpy")
            out.parent.mkdir(parents=True, exist_ok=True)
            subprocess.run(
                [sys.executable, "-m", "mpy_cross", "-march=armv6m", "-o", str(out), str(src)],
                check=True,
            )
            pairs.append((out, ":" + str(Path(remote).with_suffix(".mpy"))))
        else:
            pairs.append((src, ":" + remote))
    return pairs


def wait_for_port(port: str, timeout: float) -> None:
    """Wait for a device path to reappear after a reset (a USB board re-enumerates)."""
    if "://" in port:
        return
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if Path(port).exists():
            return
        time.sleep(0.1)
    raise UserError(f"the port {port} did not come back after the reset")


def copy_with_mpremote(port: str, pairs: Sequence[tuple[Path, str]]) -> None:
    """Make the manifest's folders, copy every pair in one mpremote session, reset."""
    base = [sys.executable, "-m", "mpremote", "connect", port]
    for folder in manifest.FOLDERS:
        # fails harmlessly (EEXIST) when the folder is there already
        subprocess.run(base + ["fs", "mkdir", ":" + folder], capture_output=True, timeout=60)
    copy = list(base)
    for local, remote in pairs:
        copy += ["fs", "cp", str(local), remote, "+"]
    copy += ["reset"]
    res = subprocess.run(copy, timeout=180)
    if res.returncode != 0:
        raise UserError(
            f"mpremote could not flash {port} (exit {res.returncode}); if the firmware "
            "is running, press Ctrl-C twice in a terminal on the port, or hold the REPL pin "
            "low while resetting, then try again"
        )
