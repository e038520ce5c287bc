"""A pseudo-terminal that stands in for the board's USB serial port.

The emulator keeps the master side; clients (pyserial, ``mpremote``) open the
slave path exactly as they would open ``/dev/ttyACM0``. Bytes the client
writes arrive at ``on_data``; bytes the board writes go out with ``write``.

    port = PtyPort(on_data=print)
    port.start()
    print(port.path)            # e.g. /dev/pts/7
    port.write(b">>> ")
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

# A full pty buffer means nobody is reading; a real rp2 drops USB CDC output
# after a similar wait when no host drains it.
_WRITE_TIMEOUT_S = 0.5


class PtyPort:
    """Master side of a pty, with a reader thread feeding ``on_data``."""

    def __init__(self, on_data: Callable[[bytes], None]) -> None:
        self._on_data = on_data
        self._master, self._slave = os.openpty()
        # Raw mode on the slave before any client opens it: with the default
        # cooked mode the line discipline would echo the board's output back
        # to it as input.
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        self._closed = threading.Event()
        self._write_lock = threading.Lock()
        self._thread = threading.Thread(target=self._read_loop, name="pty-reader", daemon=True)
        self.dropped_bytes = 0
        self._stalled = False

    def start(self) -> None:
        self._thread.start()

    def _read_loop(self) -> None:
        while not self._closed.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.1)
                if not ready:
                    continue
                data = os.read(self._master, 4096)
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

    def write(self, data: bytes) -> None:
        """Send ``data`` to the client; drop what a silent client leaves unread.

        The first write into a full buffer waits up to 0.5 s; after that,
        writes are dropped at once until the client reads again, so a board
        nobody listens to keeps running at full speed.
        """
        view = memoryview(data)
        deadline = time.monotonic() + (0.0 if self._stalled else _WRITE_TIMEOUT_S)
        with self._write_lock:
            while view and not self._closed.is_set():
                try:
                    n = os.write(self._master, view)
                    view = view[n:]
                    self._stalled = False
                    continue
                except BlockingIOError:
                    pass
                except OSError:
                    break
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    self._stalled = True
                    break
                with contextlib.suppress(OSError, ValueError):
                    select.select([], [self._master], [], min(remaining, 0.02))
            self.dropped_bytes += len(view)

    def close(self) -> None:
        self._closed.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
