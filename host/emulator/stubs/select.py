"""``select``: poll() over the console and UARTs, as the rp2 port's."""

from __future__ import annotations

import errno
import time as _time
from collections.abc import Callable, Iterator
from typing import Any

from host.emulator.services import BoardServices
from host.emulator.stubs.common import _STREAM_POLL, POLLERR, POLLHUP, POLLIN, POLLOUT
from host.emulator.stubs.console import StdoutBuffer, StdoutText, _is_stdin
from host.emulator.vfs import mp_oserror


class Poll:
    """``select.poll()`` over the console streams and Python-level streams."""

    def __init__(self, board: BoardServices) -> None:
        self._board = board
        self._objs: dict[int, tuple[Any, int]] = {}

    def register(self, obj: Any, eventmask: int = POLLIN | POLLOUT) -> None:
        self._objs[id(obj)] = (obj, eventmask)

    def unregister(self, obj: Any) -> None:
        self._objs.pop(id(obj), None)

    def modify(self, obj: Any, eventmask: int) -> None:
        if id(obj) not in self._objs:
            raise mp_oserror(errno.ENOENT)
        self._objs[id(obj)] = (obj, eventmask)

    def _ready(self) -> list[tuple[Any, int]]:
        out = []
        for obj, mask in self._objs.values():
            ev = 0
            if _is_stdin(obj):
                if mask & POLLIN and self._board.stdin.available():
                    ev |= POLLIN
            elif isinstance(obj, StdoutText | StdoutBuffer):
                if self._board.console_writable():  # a byte of room in the USB TX FIFO
                    ev |= mask & POLLOUT
            elif hasattr(obj, "any") and callable(obj.any):
                if mask & POLLIN and obj.any():
                    ev |= POLLIN
                ev |= mask & POLLOUT
            elif hasattr(obj, "ioctl"):
                ev |= int(obj.ioctl(_STREAM_POLL, mask) or 0) & (mask | POLLERR | POLLHUP)
            if ev:
                out.append((obj, ev))
        return out

    def poll(self, timeout: int = -1) -> list[tuple[Any, int]]:
        self._board.run_pending()
        deadline = None if timeout is None or timeout < 0 else _time.monotonic() + timeout / 1000
        only_stdin = all(_is_stdin(o) for o, _ in self._objs.values())
        while True:
            ready = self._ready()
            if ready:
                return ready
            now = _time.monotonic()
            if deadline is not None and now >= deadline:
                return []
            slice_s = 0.02 if deadline is None else min(0.02, deadline - now)
            if only_stdin and self._objs:
                self._board.stdin.wait_readable(slice_s)
            else:
                _time.sleep(min(slice_s, 0.001))

    def ipoll(self, timeout: int = -1, flags: int = 0) -> Iterator[tuple[Any, int]]:
        return iter(self.poll(timeout))


def _select(board: BoardServices) -> Callable[..., tuple[list[Any], list[Any], list[Any]]]:
    def select(
        rlist: list[Any], wlist: list[Any], xlist: list[Any], timeout: float | None = None
    ) -> tuple[list[Any], list[Any], list[Any]]:
        p = Poll(board)
        for o in rlist:
            p.register(o, POLLIN)
        for o in wlist:
            p.register(o, POLLOUT)
        ready = p.poll(-1 if timeout is None else int(timeout * 1000))
        r = [o for o, ev in ready if ev & POLLIN]
        w = [o for o, ev in ready if ev & POLLOUT]
        return r, w, []

    return select
