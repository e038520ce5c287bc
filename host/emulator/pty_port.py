"""A pseudo-terminal that stands in for the board's USB serial port.

The emulator keeps the master side; clients (pyserial, ``mpremote``) open the
slave path exactly as they would open ``/dev/ttyACM0``. Bytes the client
writes arrive at ``on_data``, never more than ``room()`` allows: with no room
the port stops reading and the client's writes block in the kernel (the
board's USB FIFOs, :mod:`host.emulator.usb_cdc`). Bytes the board writes go
out with ``try_write`` (non-blocking: how many bytes the client's side took).

    port = PtyPort(on_data=print, room=lambda: 4096)
    port.start()
    print(port.path)            # e.g. /dev/pts/7
    port.try_write(b">>> ")
    port.close()
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import time
import tty
from collections.abc import Callable


class PtyPort:
    """Master side of a pty, with a reader thread feeding ``on_data``."""

    def __init__(
        self,
        on_data: Callable[[bytes], None],
        room: Callable[[], int] = lambda: 4096,
        wait_room: Callable[[float], object] = time.sleep,
    ) -> None:
        self._on_data = on_data
        self._room = room
        self._wait_room = wait_room
        self._master, self._slave = os.openpty()
        # Raw mode on the slave before any client opens it: with the default
        # cooked mode the line discipline would echo the board's output back
        # to it as input.
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._read_loop, name="pty-reader", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _read_loop(self) -> None:
        while not self._closed.is_set():
            room = min(self._room(), 4096)
            if room <= 0:
                self._wait_room(0.02)  # the board's FIFOs are full: leave it in the kernel
                continue
            try:
                ready, _, _ = select.select([self._master], [], [], 0.1)
                if not ready:
                    continue
                data = os.read(self._master, room)
            except BlockingIOError:
                continue
            except OSError:
                # EIO: no slave open any more; we hold one, so only on close.
                if self._closed.is_set():
                    return
                time.sleep(0.01)
                continue
            if data:
                self._on_data(data)

    def try_write(self, data: bytes) -> int:
        """Write what the client's side takes now; 0 when its buffer is full."""
        try:
            return os.write(self._master, data)
        except (BlockingIOError, OSError):
            return 0

    def wait_writable(self, timeout_s: float) -> None:
        with contextlib.suppress(OSError, ValueError):
            select.select([], [self._master], [], timeout_s)

    def close(self) -> None:
        self._closed.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
