"""Stand-ins for MicroPython's built-in modules, bound to one emulated board.

``make_modules(board)`` builds fresh ``machine``, ``micropython``, ``time``,
``select``, ``sys``, ``os`` and ``gc`` modules (plus their ``u``-prefixed
aliases) for one soft-reset lifetime of the board; code run by the emulator
imports these instead of CPython's. They follow the rp2 port's behaviour,
including the places where it differs from CPython: ticks wrap at 2**30,
``OSError`` text is ``[Errno 2] ENOENT``, ``sys.stdin.buffer.readinto`` blocks
until the buffer is full, ``print`` turns ``\\n`` into ``\\r\\n``.

    mods = make_modules(board)
    mods["time"].ticks_diff(mods["time"].ticks_add(5, -10), 5)    # -10
"""

from __future__ import annotations

import types
from typing import Any

from host.emulator.rp2 import TICKS_PERIOD
from host.emulator.services import BoardServices
from host.emulator.stubs.common import PASS_THROUGH, POLLERR, POLLHUP, POLLIN, POLLOUT, _module
from host.emulator.stubs.machine import ADC, PWM, UART, WDT, Pin, Timer, _machine
from host.emulator.stubs.micropython import _micropython
from host.emulator.stubs.select import Poll, _select
from host.emulator.stubs.system import _gc, _os, _sys, _vfs
from host.emulator.stubs.time import _time_module, ticks_add, ticks_diff


def make_modules(board: BoardServices, modules: dict[str, Any]) -> dict[str, types.ModuleType]:
    """Fresh stand-in modules for one soft-reset lifetime, by import name."""
    select_mod = _module(
        "select",
        "MicroPython select module (emulated)",
        poll=lambda: Poll(board),
        select=_select(board),
        POLLIN=POLLIN,
        POLLOUT=POLLOUT,
        POLLERR=POLLERR,
        POLLHUP=POLLHUP,
    )
    mods = {
        "machine": _machine(board),
        "micropython": _micropython(board),
        "time": _time_module(board),
        "select": select_mod,
        "sys": _sys(board, modules),
        "os": _os(board),
        "gc": _gc(board),
        "vfs": _vfs(board),
    }
    for name in ("time", "select", "sys", "os"):
        mods["u" + name] = mods[name]
    return mods


__all__ = [
    "ADC",
    "TICKS_PERIOD",
    "PASS_THROUGH",
    "PWM",
    "Pin",
    "Poll",
    "Timer",
    "UART",
    "WDT",
    "make_modules",
    "ticks_add",
    "ticks_diff",
]
