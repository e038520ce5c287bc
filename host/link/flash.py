"""Flashing a board: exactly the files of ``device/manifest.py``, copied with ``mpremote``.

The manifest owns the board's top-level ``.py`` and ``.mpy`` files (``main.py``,
a stray ``boot.py``) and everything inside its folders (``protocol/``,
``device/``): whatever of those it does not list is removed, so a ``.py`` left
from a ``--py`` flash cannot shadow the ``.mpy`` of a default one (MicroPython
imports ``X.py`` before ``X.mpy``) and a module that left the manifest leaves
the board. Other files and folders (a user's ``data/`` or ``lib/``) stay.

    pairs = flash_files(compiled=False, build=Path("build/flash"))
    removed = copy_with_mpremote("/dev/ttyACM0", pairs)    # then resets the board
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from device import manifest
from host import mpy
from host.errors import UserError, command_hint

REPO = Path(__file__).resolve().parents[2]

# device/main.py's REPL_FLAG: a file that makes the next boot skip the firmware once.
SKIP_FLAG = "repl_next_boot"

# Run on the board by ``mpremote exec``: make the manifest's folders, remove what it does
# not list (top-level .py/.mpy, anything in its folders) and a leftover SKIP_FLAG (the
# boot after a flash must run the firmware), print each removal.
_PREPARE = """\
import os
K = %r
F = %r
S = %r
def rm(p):
    if os.stat(p)[0] & 0x4000:
        for e in os.ilistdir(p):
            rm(p + '/' + e[0])
        if p not in F:
            os.rmdir(p)
            print('removed', p + '/')
    elif p not in K:
        os.remove(p)
        print('removed', p)
for e in os.ilistdir('/'):
    n = e[0]
    if n in F or (not e[1] & 0x4000 and (n[-3:] == '.py' or n[-4:] == '.mpy' or n == S)):
        rm(n)
for d in F:
    try:
        os.mkdir(d)
    except OSError:
        pass
"""


def flash_files(compiled: bool, build: Path, repo: Path = REPO) -> list[tuple[Path, str]]:
    """(local file, board path) pairs that make up a flashed board, from the manifest.

    With ``compiled`` every module but ``main.py`` is compiled with ``mpy-cross`` into
    ``build`` first (MicroPython runs ``main.py`` only as source).
    """
    if compiled and not mpy.available():
        raise UserError(
            "flash compiles .mpy files with mpy-cross, which is not installed: "
            "pip install mpy-cross (or make setup), or flash the sources with --py"
        )
    pairs: list[tuple[Path, str]] = []
    for rel, remote in manifest.board_files():
        src = repo / rel
        if compiled and Path(remote).name != "main.py":
            out = build / Path(rel).with_suffix(".mpy")
            try:
                mpy.compile_mpy(src, out, remote)
            except subprocess.CalledProcessError as exc:
                last = (exc.stderr or "").strip().splitlines()[-1:] or ["no output"]
                raise UserError(f"mpy-cross could not compile {rel}: {last[0]}") from None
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


def prepare_script(pairs: Sequence[tuple[Path, str]]) -> str:
    """The MicroPython script that leaves on the board only what ``pairs`` will fill."""
    keep = sorted(remote.removeprefix(":") for _local, remote in pairs)
    return _PREPARE % (keep, tuple(manifest.FOLDERS), SKIP_FLAG)


def _mpremote_failed(port: str, what: str, res: subprocess.CompletedProcess[str]) -> UserError:
    said = (res.stderr or res.stdout or "").strip().splitlines()[-1:] or ["no output"]
    return UserError(
        f"mpremote could not {what} {port} (exit {res.returncode}: {said[0]}); if the "
        "firmware is running, press Ctrl-C twice in a terminal on the port, or hold the REPL "
        "pin low while resetting, then try again"
    )


def _mpremote(port: str, argv: list[str], timeout_s: float) -> subprocess.CompletedProcess[str]:
    try:
        return subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise UserError(
            f"mpremote got no answer from a MicroPython REPL on {port} within {timeout_s:.0f} s "
            f"(is it the board? {command_hint('ports')} lists the serial ports)"
        ) from None


def copy_with_mpremote(port: str, pairs: Sequence[tuple[Path, str]]) -> list[str]:
    """Remove what the manifest does not list, copy every pair, reset; the paths removed."""
    base = [sys.executable, "-m", "mpremote", "connect", port]
    res = _mpremote(port, base + ["exec", prepare_script(pairs)], 30.0)
    if res.returncode != 0:
        raise _mpremote_failed(port, "prepare", res)
    removed = [
        line.split(" ", 1)[1] for line in res.stdout.splitlines() if line.startswith("removed ")
    ]
    copy = list(base)
    for local, remote in pairs:
        copy += ["fs", "cp", str(local), remote, "+"]
    copy += ["reset"]
    res = _mpremote(port, copy, 180.0)
    if res.returncode != 0:
        raise _mpremote_failed(port, "flash", res)
    return removed
