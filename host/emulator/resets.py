"""The resets an emulated board raises into its firmware thread (hard, soft, stop)."""

from __future__ import annotations

import ctypes


class HardReset(BaseException):
    """Raised in the firmware thread to reset it; a BaseException, so firmware cannot eat it."""


class BoardStop(BaseException):
    """Raised in the firmware thread when the emulator shuts down."""


class SoftReset(SystemExit):
    """``machine.soft_reset()``: a SystemExit that forces a soft reboot."""


def _async_raise(thread_id: int, exc: type[BaseException] | None) -> None:
    # PyThreadState_SetAsyncExc: the only way to interrupt a CPython thread
    # running a tight `while True: pass` -- what 0x03 does on a real board.
    ctypes.pythonapi.PyThreadState_SetAsyncExc(
        ctypes.c_ulong(thread_id), ctypes.py_object(exc) if exc is not None else None
    )
