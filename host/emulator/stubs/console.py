"""The console: sys.stdin/stdout as the rp2 port's USB CDC streams behave."""

from __future__ import annotations

from typing import Any

from host.emulator.services import BoardServices


class StdoutBuffer:
    """``sys.stdout.buffer``: raw bytes to the serial line."""

    def __init__(self, board: BoardServices) -> None:
        self._board = board

    def write(self, buf: Any, n: int | None = None) -> int:
        data = bytes(memoryview(buf).cast("B"))
        if n is not None:
            data = data[:n]
        self._board.console_write(data)
        return len(data)

    def flush(self) -> None:
        pass


class StdoutText:
    """``sys.stdout``: text, with MicroPython's ``\\n`` -> ``\\r\\n``."""

    def __init__(self, board: BoardServices) -> None:
        self._board = board
        self.buffer = StdoutBuffer(board)

    def write(self, s: Any) -> int:
        if isinstance(s, bytes | bytearray | memoryview):
            data = bytes(s)
        else:
            data = str(s).encode("utf-8", "surrogateescape")
        self._board.console_write(data.replace(b"\n", b"\r\n"))
        return len(s)

    def flush(self) -> None:
        pass


class StdinBuffer:
    """``sys.stdin.buffer``: blocking reads of raw bytes from the serial line."""

    def __init__(self, board: BoardServices) -> None:
        self._board = board

    def read(self, n: int = -1) -> bytes:
        if n is None or n < 0:
            # No EOF on a serial line: return what has arrived, at least one byte.
            first = self._board.stdin.read_byte()
            return bytes([first]) + self._board.stdin.read_available()
        return self._board.stdin.read_exactly(n)

    def readinto(self, buf: Any, n: int | None = None) -> int:
        view = memoryview(buf).cast("B")
        count = len(view) if n is None else min(n, len(view))
        view[:count] = self._board.stdin.read_exactly(count)
        return count

    def readline(self) -> bytes:
        out = bytearray()
        while True:
            c = self._board.stdin.read_byte()
            out.append(c)
            if c == 0x0A:
                return bytes(out)


class StdinText:
    """``sys.stdin``: text reads; MicroPython turns a received ``\\r`` into ``\\n``."""

    def __init__(self, board: BoardServices) -> None:
        self._board = board
        self.buffer = StdinBuffer(board)

    def read(self, n: int = -1) -> str:
        data = self.buffer.read(n)
        # Latin-1 keeps one character per received byte, as MicroPython's str does.
        return data.replace(b"\r", b"\n").decode("latin-1")

    def readinto(self, buf: Any, n: int | None = None) -> int:
        return self.buffer.readinto(buf, n)

    def readline(self) -> str:
        out = []
        while True:
            c = self._board.stdin.read_byte()
            ch = "\n" if c == 0x0D else chr(c)
            out.append(ch)
            if ch == "\n":
                return "".join(out)


def _is_stdin(obj: Any) -> bool:
    return isinstance(obj, StdinText | StdinBuffer)
