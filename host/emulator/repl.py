"""MicroPython's REPL as the emulated board speaks it: friendly, paste, raw and raw-paste.

This follows ``shared/runtime/pyexec.c`` and ``readline.c`` byte for byte
where tools depend on it: ``mpremote`` enters the raw REPL with ``\\r\\x01``,
soft-resets with ``\\x04``, negotiates raw-paste with ``\\x05A\\x01`` and a
flow-control window, and reads each result as ``stdout \\x04 stderr \\x04``.
Errors are printed as MicroPython prints them (``OSError: [Errno 2] ENOENT``,
``KeyboardInterrupt: ``) because ``mpremote`` parses that text.

    repl = Repl(board)
    ret = repl.run()          # returns FORCED_EXIT when the board should soft-reset
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Protocol

from host.emulator.vfs import MP_ERRNO_NAMES

CTRL_A = 0x01
CTRL_B = 0x02
CTRL_C = 0x03
CTRL_D = 0x04
CTRL_E = 0x05

FORCED_EXIT = 0x100  # PYEXEC_FORCED_EXIT: leave the REPL and soft-reset

# MICROPY_REPL_STDIN_BUFFER_MAX is 256 on rp2; raw-paste uses half as window.
RAW_PASTE_WINDOW = 128

RAW_BANNER = b"raw REPL; CTRL-B to exit\r\n"
PASTE_BANNER = b"\r\npaste mode; Ctrl-C to cancel, Ctrl-D to finish\r\n=== "

_COMPOUND = re.compile(r"(if|while|for|try|with|def|class|async)\b")


class Console(Protocol):
    """What the REPL needs from the board."""

    repl_mode: str  # "friendly" or "raw"

    def read_char(self) -> int: ...

    def write(self, data: bytes) -> None: ...

    def banner(self) -> bytes: ...

    def execute(self, source: bytes, filename: str, mode: str, print_eof: bool) -> int: ...


# --- error text ---------------------------------------------------------------


def exception_line(exc: BaseException) -> str:
    """The last traceback line, as MicroPython's ``mp_obj_print_exception`` writes it."""
    cls = type(exc)
    name = cls.__name__
    builtin = cls.__module__ == "builtins"
    if isinstance(exc, OSError) and builtin:
        name = "OSError"  # MicroPython has no FileNotFoundError & co.
    args = exc.args
    if isinstance(exc, SyntaxError) and builtin:
        if isinstance(exc, IndentationError):
            return "%s: %s" % (name, exc.msg)
        return "SyntaxError: invalid syntax"
    if not args:
        return name + ": "
    if (
        isinstance(exc, OSError)
        and len(args) < 3
        and isinstance(args[0], int)
        and args[0] in MP_ERRNO_NAMES
    ):
        return "%s: [Errno %d] %s" % (name, args[0], MP_ERRNO_NAMES[args[0]])
    if len(args) == 1:
        text = str(args[0])
        if builtin:
            text = _mp_message(exc, text)
        return "%s: %s" % (name, text)
    return "%s: %r" % (name, tuple(args))


_CANT_IMPORT = re.compile(r"cannot import name '([^']+)'.*")


def _mp_message(exc: BaseException, text: str) -> str:
    # The few CPython messages whose MicroPython wording people grep for.
    if isinstance(exc, NameError):
        return text.replace(" is not defined", " isn't defined")
    if isinstance(exc, ZeroDivisionError):
        return "divide by zero"
    if isinstance(exc, ImportError):
        m = _CANT_IMPORT.match(text)
        if m:
            return "can't import name %s" % m.group(1)
    return text


def format_exception(exc: BaseException, is_emulated_file: Callable[[str], bool]) -> str:
    """MicroPython's traceback text (``\\n`` line ends) for an exception in emulated code.

    Only frames of code the board runs are listed: the emulator's own frames
    stand for MicroPython's C functions, which its tracebacks do not show.
    """
    frames = []
    tb = exc.__traceback__
    while tb is not None:
        code = tb.tb_frame.f_code
        if is_emulated_file(code.co_filename):
            frames.append((code.co_filename, tb.tb_lineno, code.co_name))
        tb = tb.tb_next
    lines = []
    syntax = isinstance(exc, SyntaxError) and exc.filename is not None
    if frames or syntax:
        lines.append("Traceback (most recent call last):")
    for filename, lineno, func in frames:
        lines.append('  File "%s", line %d, in %s' % (filename, lineno, func))
    if isinstance(exc, SyntaxError) and exc.filename is not None:
        lines.append('  File "%s", line %d' % (exc.filename, exc.lineno or 1))
    lines.append(exception_line(exc))
    return "\n".join(lines) + "\n"


# --- friendly REPL line input ---------------------------------------------------


def continue_with_input(text: str) -> bool:
    """``mp_repl_continue_with_input``: does the REPL need another line?"""
    if not text:
        return False
    starts_compound = text[0] == "@" or _COMPOUND.match(text) is not None
    n_paren = n_brack = n_brace = 0
    quote = ""
    i = 0
    while i < len(text):
        c = text[i]
        if c in "'\"":
            if text.startswith(c * 3, i):
                if not quote:
                    quote = c * 3
                elif quote == c * 3:
                    quote = ""
                i += 3
                continue
            if not quote:
                quote = c
            elif quote == c:
                quote = ""
        elif c == "\\" and i + 1 < len(text) and text[i + 1] in "'\"\\":
            if quote:
                i += 1
        elif not quote:
            if c == "(":
                n_paren += 1
            elif c == ")":
                n_paren -= 1
            elif c == "[":
                n_brack += 1
            elif c == "]":
                n_brack -= 1
            elif c == "{":
                n_brace += 1
            elif c == "}":
                n_brace -= 1
        i += 1
    if quote in ("'''", '"""'):
        return True
    if (n_paren > 0 or n_brack > 0 or n_brace > 0) and not quote:
        return True
    if text.endswith("\\"):
        return True
    return starts_compound and not text.endswith("\n")


def auto_indent(text: str) -> str:
    """``readline_auto_indent``: the spaces the REPL pre-types on a continuation line."""
    if len(text) < 2 or not text.endswith("\n"):
        return ""
    lines = text[:-1].split("\n")
    prev = lines[-1]
    if len(lines) > 1 and prev.strip(" ") == "":
        # Two all-space lines in a row end the auto-indent.
        if lines[-2].strip(" ") == "" and len(lines) > 2:
            return ""
    n = (len(prev) - len(prev.lstrip(" "))) // 4
    if prev.endswith(":"):
        n += 1
    return "    " * n


class ReadLine:
    """The friendly REPL's line editor: echo, backspace, control keys on an empty line."""

    def __init__(self, console: Console) -> None:
        self._c = console

    def read(self, prompt: bytes, previous: str = "") -> tuple[int, str]:
        """Read one line; returns (control char or 0, the line's text)."""
        self._c.write(prompt)
        indent = auto_indent(previous) if previous else ""
        buf = bytearray(indent.encode())
        self._c.write(bytes(buf))
        typed = 0  # chars typed by the user, beyond the auto-indent
        while True:
            c = self._c.read_char()
            if CTRL_A <= c <= CTRL_E and typed == 0:
                return c, ""
            if c == CTRL_C:
                return c, ""
            if c == 0x0D:
                self._c.write(b"\r\n")
                return 0, buf.decode("utf-8", "surrogateescape")
            if c == 0x0A:
                continue  # the \n of a \r\n pair
            if c in (0x08, 0x7F):
                if buf:
                    del buf[-1]
                    typed = max(0, typed - 1)
                    self._c.write(b"\x08\x1b[K")
                continue
            if c == 0x1B:
                self._skip_escape()
                continue
            if c == 0x09 or c < 0x20:
                continue
            buf.append(c)
            typed += 1
            self._c.write(bytes([c]))

    def _skip_escape(self) -> None:
        # Cursor keys and history are not emulated; swallow the sequence.
        c = self._c.read_char()
        if c not in (ord("["), ord("O")):
            return
        while True:
            c = self._c.read_char()
            if 0x40 <= c <= 0x7E:
                return


# --- the REPLs ------------------------------------------------------------------


class Repl:
    """Runs the board's REPL until a soft reset is asked for."""

    def __init__(self, console: Console) -> None:
        self._c = console
        self._readline = ReadLine(console)

    def run(self) -> int:
        while True:
            if self._c.repl_mode == "raw":
                ret = self.raw_repl()
            else:
                ret = self.friendly_repl()
            if ret & FORCED_EXIT:
                return ret

    # friendly ----------------------------------------------------------
    def friendly_repl(self) -> int:
        c = self._c
        c.write(c.banner())
        while True:
            code, line = self._readline.read(b">>> ")
            if code == CTRL_A:
                c.write(b"\r\n")
                c.repl_mode = "raw"
                return 0
            if code == CTRL_B:
                c.write(b"\r\n")
                c.write(c.banner())
                continue
            if code == CTRL_C:
                c.write(b"\r\n")
                continue
            if code == CTRL_D:
                c.write(b"\r\n")
                return FORCED_EXIT
            if code == CTRL_E:
                ret = self.paste_mode()
                if ret & FORCED_EXIT:
                    return ret
                continue
            if not line.strip():
                continue
            cancelled = False
            while continue_with_input(line):
                line += "\n"
                code, more = self._readline.read(b"... ", line)
                if code == CTRL_C:
                    c.write(b"\r\n")
                    cancelled = True
                    break
                if code == CTRL_D:
                    break
                line += more  # includes the auto-indent
            if cancelled:
                continue
            ret = c.execute(line.encode("utf-8", "surrogateescape"), "<stdin>", "single", False)
            if ret & FORCED_EXIT:
                return ret

    def paste_mode(self) -> int:
        c = self._c
        c.write(PASTE_BANNER)
        buf = bytearray()
        while True:
            ch = c.read_char()
            if ch == CTRL_C:
                c.write(b"\r\n")
                return 0
            if ch == CTRL_D:
                c.write(b"\r\n")
                break
            buf.append(ch)
            if ch == 0x0D:
                c.write(b"\r\n=== ")
            else:
                c.write(bytes([ch]))
        source = bytes(buf).replace(b"\r\n", b"\n").replace(b"\r", b"\n")
        return c.execute(source, "<stdin>", "exec", False)

    # raw ---------------------------------------------------------------
    def raw_repl(self) -> int:
        c = self._c
        c.write(RAW_BANNER)
        line = bytearray()
        c.write(b">")
        while True:
            ch = c.read_char()
            if ch == CTRL_A:
                if len(line) == 2 and line[0] == CTRL_E:
                    ret = self.raw_paste(line[1])
                    if ret & FORCED_EXIT:
                        return ret
                    line.clear()
                    c.write(b">")
                    continue
                # Ctrl-A again: restart the raw REPL.
                line.clear()
                c.write(RAW_BANNER + b">")
                continue
            if ch == CTRL_B:
                c.write(b"\r\n")
                c.repl_mode = "friendly"
                return 0
            if ch == CTRL_C:
                line.clear()
                continue
            if ch != CTRL_D:
                line.append(ch)
                continue
            c.write(b"OK")
            if not line:
                c.write(b"\r\n")
                return FORCED_EXIT
            ret = c.execute(bytes(line), "<stdin>", "exec", True)
            if ret & FORCED_EXIT:
                return ret
            line.clear()
            c.write(b">")

    def raw_paste(self, command: int) -> int:
        c = self._c
        if command != ord("A"):
            c.write(b"R\x00")
            return 0
        c.write(b"R\x01")
        window = RAW_PASTE_WINDOW
        # The window size, then 0x01: two windows are free to start with.
        c.write(bytes([window & 0xFF, window >> 8, 0x01]))
        remain = window
        source = bytearray()
        while True:
            ch = c.read_char()
            if ch in (CTRL_C, CTRL_D):
                c.write(b"\x04")  # end of data, acknowledged to the host
                if ch == CTRL_C:
                    # Interrupted while receiving: MicroPython reports it with no traceback.
                    c.write(b"\x04KeyboardInterrupt: \r\n\x04")
                    return 0
                break
            source.append(ch)
            remain -= 1
            if remain == 0:
                c.write(b"\x01")
                remain = window
        return c.execute(bytes(source), "<stdin>", "exec", True)
