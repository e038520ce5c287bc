"""What carries the link's bytes: a serial port (a reader thread waits on it) or an in-process pipe.

A transport moves bytes and stamps their arrival; :class:`~host.link.framing.Link`
does the framing on top. A *blocking* transport's ``receive`` waits a little
for bytes (the link runs it on a reader thread); a polled one returns at once
with what has arrived by the clock's present, each chunk stamped with its own
arrival time, and the link hands it over in ``Link.pump()`` on the caller's
thread. A thread cannot be deterministic; a pump can.

    link = Link("/dev/ttyACM0")                               # SerialTransport, reader thread
    pipe = PipeTransport(clock, board.rx, latency_s=0.001)    # in-process, on a VirtualClock
    link = Link("lockstep", transport=pipe, clock=clock)
    board_send = pipe.from_board                               # the board's bytes to the host
"""

from __future__ import annotations

import collections
import os
import select
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

import serial

try:  # POSIX only: a port on Windows is exclusive by itself
    import fcntl
    import termios
except ImportError:  # pragma: no cover - Windows
    fcntl = termios = None  # type: ignore[assignment]

from host.link.clock import Clock, VirtualClock


class Transport(Protocol):
    blocking: bool  # True: receive() waits for bytes, run it on a reader thread

    def write(self, data: bytes) -> None: ...

    def receive(self, clock: Clock) -> list[tuple[float, bytes]]:
        """Bytes that arrived, as (arrival time on ``clock``, bytes) chunks in order."""

    def close(self) -> None: ...


class SerialTransport:
    """A pyserial port; ``receive`` waits up to the port's read timeout."""

    blocking = True

    def __init__(self, ser: serial.SerialBase) -> None:
        self.ser = ser
        try:
            self._fd: int | None = ser.fileno()  # a tty pyserial opened non-blocking
        except (AttributeError, OSError, ValueError, serial.SerialException):
            self._fd = None  # a URL port (loop://, socket://): pyserial's own write

    def write(self, data: bytes) -> None:
        """All of ``data``, or SerialTimeoutException when the port took nothing for the
        port's write timeout while this process waited on it.

        pyserial's own write measures its timeout on the wall clock, so a host stopped
        (SIGSTOP, a suspended machine) in the middle of a write that had gone through
        reads as a write timeout; a stall of this host must be named as such, not as a
        board that stopped reading."""
        fd = self._fd
        if fd is None or self.ser.write_timeout is None:
            self.ser.write(data)
            return
        view = memoryview(data)
        while view:
            try:
                view = view[os.write(fd, view) :]
            except BlockingIOError:
                pass
            if view:
                _r, ready, _x = select.select([], [fd], [], self.ser.write_timeout)
                if not ready:
                    raise serial.SerialTimeoutException("Write timeout")

    def receive(self, clock: Clock) -> list[tuple[float, bytes]]:
        data = self.ser.read(max(1, self.ser.in_waiting))
        return [(clock.now(), data)] if data else []

    def close(self) -> None:
        self.ser.close()


class Arrivals:
    """Bytes on their way to the host, each chunk with the virtual time (us) it arrives."""

    def __init__(self) -> None:
        self._rx: collections.deque[tuple[int, bytes]] = collections.deque()

    def put(self, arrival_us: int, data: bytes) -> None:
        self._rx.append((arrival_us, data))

    def due(self, now_us: int) -> list[tuple[float, bytes]]:
        """The chunks arrived by ``now_us``, oldest first, as (seconds, bytes)."""
        out = []
        rx = self._rx
        while rx and rx[0][0] <= now_us:
            t_us, data = rx.popleft()
            out.append((t_us * 1e-6, data))
        return out


class PipeTransport:
    """An in-process byte pipe to a simulated board, each way delayed by ``latency_s``.

    ``to_board(data)`` is called on the virtual clock at the moment the host's
    bytes reach the board; the board sends with :meth:`from_board`.
    """

    blocking = False

    def __init__(
        self, clock: VirtualClock, to_board: Callable[[bytes], None], latency_s: float = 0.0
    ) -> None:
        self.clock = clock
        self.to_board = to_board
        self.latency_us = round(latency_s * 1e6)
        self._rx = Arrivals()
        self.closed = False

    def write(self, data: bytes) -> None:
        if self.closed:
            raise OSError("the in-process pipe is closed")
        data = bytes(data)
        self.clock.call_at_us(self.clock.t_us + self.latency_us, lambda: self.to_board(data))

    def from_board(self, data: bytes | bytearray | memoryview) -> None:
        """Bytes the board sent, due at the host after the latency (copied: boards reuse one)."""
        if not self.closed:
            self._rx.put(self.clock.t_us + self.latency_us, bytes(data))

    def receive(self, clock: Clock) -> list[tuple[float, bytes]]:
        return self._rx.due(self.clock.t_us)

    def close(self) -> None:
        self.closed = True


def port_holder(path: str, proc: Path = Path("/proc")) -> str | None:
    """'PID n (cmdline)' of the process that holds ``path`` locked (or at least open), if any.

    The lock pyserial's ``exclusive=True`` takes is a flock, listed in /proc/locks
    by device and inode; failing that, any other process with the file open.
    """
    try:
        st = os.stat(path)
    except OSError:
        return None
    me = os.getpid()
    pids: list[int] = []
    try:
        for line in (proc / "locks").read_text().splitlines():
            parts = line.split()
            if len(parts) > 5 and parts[1] == "FLOCK" and parts[4].isdigit():
                major, minor, inode = parts[5].split(":")
                dev = os.makedev(int(major, 16), int(minor, 16))
                if int(inode) == st.st_ino and dev == st.st_dev and int(parts[4]) != me:
                    pids.append(int(parts[4]))
    except (OSError, ValueError):
        pass
    if not pids:
        real = os.path.realpath(path)
        for fd_dir in proc.glob("[0-9]*/fd"):
            if int(fd_dir.parent.name) == me:
                continue
            try:
                if any(os.readlink(fd) == real for fd in fd_dir.iterdir()):
                    pids.append(int(fd_dir.parent.name))
            except OSError:
                continue  # another user's process, or gone
    if not pids:
        return None
    pid = pids[0]
    try:
        raw = (proc / str(pid) / "cmdline").read_bytes()
        # NUL-separated arguments; one printable line, whatever they hold
        text = raw.decode(errors="replace").replace("\0", " ")
        cmdline = " ".join("".join(c if c.isprintable() else " " for c in text).split())
        if len(cmdline) > 100:
            cmdline = cmdline[:97] + "..."
    except OSError:
        cmdline = "?"
    return f"PID {pid} ({cmdline})"


def exclusive_tty(ser: serial.SerialBase) -> bool:
    """Make the port's terminal exclusive (TIOCEXCL), where the OS and the port have one.

    pyserial's ``exclusive=True`` takes a flock, which binds only programs that
    flock too (a terminal program, ``cat`` or a shell's redirection opens the
    port regardless); with TIOCEXCL the kernel refuses any further open of the
    tty (EBUSY), root's excepted. The port's ``close`` gives it back first
    (TIOCNXCL): a pseudo-terminal that another program keeps open (the
    emulator's) would otherwise stay exclusive after this host is gone. A port
    with no tty under it (``loop://``, ``socket://``, a file) or an OS without
    the call is left as it is. True if the terminal is now exclusive.
    """
    request = getattr(termios, "TIOCEXCL", None)
    release = getattr(termios, "TIOCNXCL", None)
    if fcntl is None or request is None or release is None:
        return False
    try:
        fd = ser.fileno()
    except (AttributeError, OSError, ValueError, serial.SerialException):
        return False  # a URL port without a file descriptor, or a closed one
    if not isinstance(fd, int) or fd < 0 or not os.isatty(fd):
        return False
    try:
        fcntl.ioctl(fd, request)
    except OSError:
        return False
    close = ser.close

    def close_shared() -> None:
        if ser.is_open and getattr(ser, "fd", None) == fd:
            try:
                fcntl.ioctl(fd, release)
            except OSError:
                pass  # the device is gone: so is its flag
        close()

    ser.close = close_shared  # type: ignore[method-assign]
    return True
