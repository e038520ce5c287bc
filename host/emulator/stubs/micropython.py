"""``micropython``: const, native/viper decorators, heap locks, kbd_intr, schedule."""

from __future__ import annotations

import types
from collections.abc import Callable
from typing import Any

from host.emulator.services import BoardServices
from host.emulator.stubs.common import _int_arg, _module


def _micropython(board: BoardServices) -> types.ModuleType:
    state = {"heap_lock": 0}

    def kbd_intr(chr: int) -> None:
        board.set_interrupt_char(_int_arg(chr, "kbd_intr"))

    def heap_lock() -> None:
        state["heap_lock"] += 1

    def heap_unlock() -> int:
        state["heap_lock"] = max(0, state["heap_lock"] - 1)
        return state["heap_lock"]

    def heap_locked() -> int:
        return state["heap_lock"]

    def schedule(func: Callable[[Any], Any], arg: Any) -> None:
        board.schedule(func, arg)

    def mem_info(verbose: Any = None) -> None:
        free = board.gc_mem_free()
        board.stdout_text("stack: 532 out of 7936\n")
        board.stdout_text(
            "GC: total: %d, used: %d, free: %d\n"
            % (board.HEAP_BYTES, board.HEAP_BYTES - free, free)
        )

    def identity(f: Any) -> Any:
        return f

    return _module(
        "micropython",
        "MicroPython internals (emulated)",
        const=lambda x: x,
        kbd_intr=kbd_intr,
        heap_lock=heap_lock,
        heap_unlock=heap_unlock,
        heap_locked=heap_locked,
        schedule=schedule,
        alloc_emergency_exception_buf=lambda n: None,
        mem_info=mem_info,
        qstr_info=lambda verbose=None: None,
        stack_use=lambda: 532,
        opt_level=lambda level=None: 0 if level is None else None,
        native=identity,
        viper=identity,
    )
