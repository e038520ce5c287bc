"""Which ``.mpy`` files the emulated board runs: the ones a real rp2 would, built from
this checkout's source.

The emulator cannot execute MicroPython bytecode, so a module found only as
``X.mpy`` runs as the source it was compiled from, and only when that is
provable: the manifest names the source for that board path, and compiling it
with ``host.mpy`` (the command ``flash --mpy`` uses) gives exactly the bytes on
the flash. Anything else raises ``ImportError`` saying why. The header is checked
first as ``py/persistentcode.c`` does on the board (``ValueError: incompatible
.mpy file``), so the emulator is never kinder than the chip.

    source, filename = mpy_source("device/pd.mpy", data)   # then run source
"""

from __future__ import annotations

import hashlib
import tempfile
import threading
from pathlib import Path

from device import manifest
from host import mpy
from host.emulator import rp2

REPO = Path(__file__).resolve().parents[2]

_cache: dict[tuple[str, str], bytes] = {}  # (board path, source sha256) -> mpy-cross output
_lock = threading.Lock()


def check_header(data: bytes) -> None:
    """ValueError as the rp2 port raises it for a .mpy it cannot load."""
    if (
        len(data) < 4
        or data[0] != ord("M")
        or data[1] != rp2.MPY_VERSION
        or data[3] > rp2.SMALL_INT_BITS
    ):
        raise ValueError("incompatible .mpy file")
    arch = data[2] >> 2
    if arch and (arch != rp2.MPY_ARCH_ARMV6M or data[2] & 3 != rp2.MPY_SUB_VERSION):
        raise ValueError("incompatible .mpy arch")


def _compiled(board_py: str, src: Path) -> bytes:
    source = src.read_bytes()
    key = (board_py, hashlib.sha256(source).hexdigest())
    with _lock:
        if key not in _cache:
            with tempfile.TemporaryDirectory() as tmp:
                out = Path(tmp) / "out.mpy"
                mpy.compile_mpy(src, out, board_py)
                _cache[key] = out.read_bytes()
        return _cache[key]


def mpy_source(path: str, data: bytes, repo: Path = REPO) -> tuple[bytes, str]:
    """(source, traceback filename) to run for the .mpy at board ``path`` holding ``data``."""
    check_header(data)
    board_py = path.lstrip("/")[: -len(".mpy")] + ".py"
    sources = {remote: rel for rel, remote in manifest.board_files()}
    rel = sources.get(board_py)
    if rel is None:
        raise ImportError(
            "%s: the emulator runs a .mpy only when built from a module of "
            "device/manifest.py, and %s is not one" % (path, board_py)
        )
    if not mpy.available():
        raise ImportError("%s: mpy-cross is not installed, so it cannot be checked" % path)
    if _compiled(board_py, repo / rel) != data:
        raise ImportError("%s was not built from this tree's source (%s)" % (path, rel))
    return (repo / rel).read_bytes(), board_py
