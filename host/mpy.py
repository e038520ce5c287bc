"""Compiling a board module to ``.mpy`` with ``mpy-cross``: one command for ``flash --mpy``
and for the emulated board, which runs a ``.mpy`` only if it is these bytes.

The output is deterministic: the same source, board path and flags give the same
bytes, so a ``.mpy`` on a board can be checked against the source it claims to
come from. The board path (``device/pd.py``) is what the ``.mpy`` names in a
traceback, not the host's checkout path.

    compile_mpy(Path("device/pd.py"), Path("build/flash/device/pd.mpy"), "device/pd.py")
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

# The Raspberry Pi Pico's RP2040 is a Cortex-M0+: native code, if any, would be armv6m.
ARCH = "armv6m"


def available() -> bool:
    """Whether the ``mpy-cross`` package is installed."""
    return importlib.util.find_spec("mpy_cross") is not None


def command(src: Path, out: Path, board_path: str) -> list[str]:
    """The mpy-cross command line that compiles ``src`` into ``out``."""
    return [
        sys.executable,
        "-m",
        "mpy_cross",
        "-march=" + ARCH,
        "-s",
        board_path,
        "-o",
        str(out),
        str(src),
    ]


def compile_mpy(src: Path, out: Path, board_path: str) -> None:
    """Compile ``src`` to ``out``; CalledProcessError (with mpy-cross's stderr) on failure."""
    out.parent.mkdir(parents=True, exist_ok=True)
    subprocess.run(command(src, out, board_path), check=True, capture_output=True, text=True)
