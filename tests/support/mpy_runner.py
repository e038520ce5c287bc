"""Run code under a genuine MicroPython interpreter from CPython tests.

The interpreter is MicroPython's own WebAssembly port (npm package
``@micropython/micropython-webassembly-pyscript``) run by ``tools/micropython/run.mjs``
under Node. Repository folders are copied into its filesystem under ``/repo``, which is
on ``sys.path``, so device and protocol code imports as it does on the board::

    from tests.support.mpy_runner import run_micropython
    out = run_micropython("from protocol import cobs\\nprint(cobs.encode(b'ab'))")

A failing script raises AssertionError carrying MicroPython's traceback, so a test reads
like any other assertion. Each call is a fresh interpreter (about 0.1 s to start).
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from functools import cache
from pathlib import Path
from types import ModuleType

REPO_ROOT = Path(__file__).resolve().parents[2]
CHECK_DEVICE = REPO_ROOT / "tools" / "check_device.py"


@cache
def load_check_device() -> ModuleType:
    """tools/check_device.py as a module (it owns installing the runner and the stubs)."""
    # tools/ is not a package, so load it by path; registered first, as dataclasses require.
    name = "check_device"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, CHECK_DEVICE)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load {CHECK_DEVICE}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module


def micropython_available() -> bool:
    """True when Node is on PATH and the pinned MicroPython package is installed."""
    return shutil.which("node") is not None and bool(load_check_device().micropython_installed())


def ensure_micropython() -> Path:
    """Install the runner's npm package if needed (``npm ci``); returns run.mjs.

    Raises RuntimeError (the tools' ToolError) naming what is missing: Node, npm, the registry.
    """
    return Path(load_check_device().ensure_micropython())


def run_micropython_process(
    code: str,
    dirs: Sequence[str] = ("protocol", "device"),
    timeout: float = 60,
    *,
    root: Path | str = REPO_ROOT,
    paths: Sequence[str] = (),
    stdin: bytes = b"",
    heapsize: int | None = None,
) -> subprocess.CompletedProcess[str]:
    """Run ``code`` under MicroPython and return the finished process, whatever its status.

    ``dirs`` are folders relative to ``root`` copied to ``/repo/<dir>``; ``paths`` are extra
    ``sys.path`` entries inside MicroPython (``"/repo/device"`` for the board's flat layout);
    ``stdin`` is what ``sys.stdin.buffer`` reads. Raises AssertionError on timeout.
    """
    runner = ensure_micropython()
    node = shutil.which("node")
    assert node is not None, "node not found on PATH"
    with tempfile.TemporaryDirectory(prefix="mpy-run-") as tmp:
        script = Path(tmp) / "script.py"
        script.write_text(code)
        cmd = [node, str(runner), "--root", os.fspath(root)]
        for d in dirs:
            cmd += ["--dir", d]
        for p in paths:
            cmd += ["--path", p]
        if heapsize is not None:
            cmd += ["--heapsize", str(heapsize)]
        if stdin:
            stdin_file = Path(tmp) / "stdin.bin"
            stdin_file.write_bytes(stdin)
            cmd += ["--stdin-file", str(stdin_file)]
        cmd.append(str(script))
        try:
            return subprocess.run(
                cmd,
                capture_output=True,
                timeout=timeout,
                check=False,
                stdin=subprocess.DEVNULL,
                text=True,
                encoding="utf-8",
                errors="backslashreplace",
            )
        except subprocess.TimeoutExpired as exc:
            raise AssertionError(
                f"MicroPython did not finish within {timeout} s; output so far:\n"
                f"{_text(exc.stdout)}{_text(exc.stderr)}"
            ) from None


def _text(data: bytes | str | None) -> str:
    if data is None:
        return ""
    return data if isinstance(data, str) else data.decode("utf-8", "backslashreplace")


def run_micropython(
    code: str,
    dirs: Sequence[str] = ("protocol", "device"),
    timeout: float = 60,
    *,
    root: Path | str = REPO_ROOT,
    paths: Sequence[str] = (),
    stdin: bytes = b"",
    heapsize: int | None = None,
) -> str:
    """Run ``code`` under MicroPython and return its stdout.

    Raises AssertionError with MicroPython's traceback (and the stdout so far) if the script
    raised, called ``sys.exit`` with a non-zero status, or ran longer than ``timeout`` seconds.
    Arguments are those of :func:`run_micropython_process`.
    """
    proc = run_micropython_process(
        code, dirs, timeout, root=root, paths=paths, stdin=stdin, heapsize=heapsize
    )
    if proc.returncode != 0:
        raise AssertionError(
            f"MicroPython exited with status {proc.returncode}:\n{proc.stderr.rstrip()}"
            + (f"\n--- stdout ---\n{proc.stdout.rstrip()}" if proc.stdout.strip() else "")
        )
    return proc.stdout
