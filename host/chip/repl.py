"""MicroPython's raw REPL over the emulated chip's USB CDC, on chip time.

The protocol is ``pyboard.py``'s: ``\\r\\x03\\x03`` stops a running program,
``\\x01`` enters the raw REPL (``raw REPL; CTRL-B to exit\\r\\n>``), then code and
``\\x04`` run it and the board answers ``OK``, the output, ``\\x04``, the error
output, ``\\x04>``. Every wait is bounded in chip microseconds, never wall time.

    with Chip(fs_image=image) as chip:
        repl = RawRepl(chip)
        repl.enter()
        assert repl.exec("print(1 + 1)") == "2\\r\\n"
"""

from __future__ import annotations

from host.chip.driver import Chip, ChipError


class ReplError(ChipError):
    """The raw REPL did not answer as expected, or the code raised (``stderr`` holds it)."""

    def __init__(self, message: str, stderr: str = "") -> None:
        super().__init__(message)
        self.stderr = stderr


class RawRepl:
    """The raw REPL of a chip; ``step_us`` is the chip time run between looks at the output."""

    def __init__(self, chip: Chip, step_us: int = 2_000) -> None:
        self.chip = chip
        self.step_us = step_us
        self._buf = bytearray()

    def read_until(self, marker: bytes, timeout_us: int) -> bytes:
        """Run the chip until its output holds ``marker``; everything up to and with it.

        Bytes after the marker stay for the next read. ReplError after ``timeout_us``.
        """
        start = self.chip.now_us()
        while True:
            at = self._buf.find(marker)
            if at >= 0:
                out = bytes(self._buf[: at + len(marker)])
                del self._buf[: at + len(marker)]
                return out
            if self.chip.now_us() - start >= timeout_us:
                raise ReplError(
                    f"no {marker!r} from the chip within {timeout_us} us of chip time; "
                    f"it sent {bytes(self._buf[-200:])!r}"
                )
            self.chip.run_us(self.step_us)
            self._buf += self.chip.read()

    def enter(self, timeout_us: int = 2_000_000) -> None:
        """Interrupt whatever runs and enter the raw REPL."""
        self.chip.write(b"\r\x03\x03")
        self.chip.run_us(50_000)
        self._buf += self.chip.read()
        self._buf.clear()
        self.chip.write(b"\x01")
        self.read_until(b"raw REPL; CTRL-B to exit\r\n>", timeout_us)

    def exec_raw(self, code: str, timeout_us: int = 5_000_000) -> tuple[str, str]:
        """Run ``code``; (stdout, stderr) as the board printed them (``\\r\\n`` line ends)."""
        self.chip.write(code.encode() + b"\x04")
        self.read_until(b"OK", timeout_us)
        out = self.read_until(b"\x04", timeout_us)[:-1]
        err = self.read_until(b"\x04>", timeout_us)[:-2]
        return out.decode(errors="replace"), err.decode(errors="replace")

    def exec(self, code: str, timeout_us: int = 5_000_000) -> str:
        """Run ``code``; its output, or ReplError with the board's traceback."""
        out, err = self.exec_raw(code, timeout_us)
        if err:
            raise ReplError(f"the chip raised: {err.strip().splitlines()[-1]}", err)
        return out

    def exit(self) -> None:
        """Back to the friendly REPL (Ctrl-B)."""
        self.chip.write(b"\x02")
