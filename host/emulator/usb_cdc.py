"""The rp2 port's USB CDC serial line, both directions, as bounded FIFOs.

A real board is never kinder than this model (sizes in :mod:`host.emulator.rp2`):

- **Receive.** TinyUSB's 256-byte RX FIFO plus MicroPython's 512-byte stdin
  ringbuffer: :class:`CdcRx` holds at most 768 bytes. When it is full the
  pty reader stops reading, so the host's writes block in the kernel, as
  USB NAKs block a real host. O(1) per byte (a ring, never ``del buf[0]``).
- **Transmit.** A 256-byte TX FIFO drained to the pty as the client reads, one
  USB packet (at most 64 bytes, freed once the client has taken all of it) at a time.
  :meth:`CdcTx.write` is ``mp_usbd_cdc_tx_strn``: per 64-byte chunk it waits
  up to 500 ms for room, then writes what fits, and drops the rest once
  nothing fits. :meth:`CdcTx.writable` is what ``select.poll`` reports for
  POLLOUT: at least one byte of room. The port counts as connected (DTR
  set) whenever the emulator runs: the stricter case, where writes wait.

    rx = CdcRx()
    rx.put(b"abc")               # from the pty reader; never more than rx.room()
    rx.read_byte()               # 97
    tx = CdcTx(port.try_write, port.wait_writable)
    tx.write(b"hello")           # may wait up to 0.5 s per chunk when the host does not read
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from host.emulator import rp2


class CdcRx:
    """Received bytes waiting for the firmware: a bounded ring with one consumer.

    Every wait is sliced into 20 ms steps, so an interrupt raised into the
    firmware thread is seen within one slice.
    """

    def __init__(self, capacity: int = rp2.CDC_RX_FIFO + rp2.STDIN_RINGBUF) -> None:
        self.capacity = capacity
        self._buf = bytearray(capacity)
        self._head = 0
        self._n = 0
        self._cond = threading.Condition()

    def room(self) -> int:
        return self.capacity - self._n

    def wait_room(self, timeout_s: float) -> bool:
        """Wait until a USB packet (64 bytes) fits, as the host may only then send one."""
        with self._cond:
            if self.capacity - self._n < rp2.CDC_EP_SIZE:
                self._cond.wait(timeout_s)
            return self._n < self.capacity

    def put(self, data: bytes) -> None:
        """Store ``data``; the caller never offers more than :meth:`room` (excess is lost)."""
        with self._cond:
            take = min(len(data), self.capacity - self._n)
            tail = (self._head + self._n) % self.capacity
            first = min(take, self.capacity - tail)
            self._buf[tail : tail + first] = data[:first]
            self._buf[: take - first] = data[first:take]
            self._n += take
            self._cond.notify_all()

    def _took(self, n: int) -> None:
        # with the lock held: wake the pty reader only when a packet's room has opened
        before = self.capacity - self._n
        self._n -= n
        if before < rp2.CDC_EP_SIZE <= self.capacity - self._n:
            self._cond.notify_all()

    def _take(self, n: int) -> bytes:
        # with the lock held, n <= self._n
        first = min(n, self.capacity - self._head)
        out = bytes(self._buf[self._head : self._head + first]) + bytes(self._buf[: n - first])
        self._head = (self._head + n) % self.capacity
        self._took(n)
        return out

    def available(self) -> int:
        return self._n

    def wait_readable(self, timeout_s: float) -> bool:
        with self._cond:
            if not self._n:
                self._cond.wait(max(0.0, timeout_s))
            return self._n > 0

    def read_byte(self) -> int:
        while True:
            with self._cond:
                if self._n:
                    b = self._buf[self._head]
                    self._head = (self._head + 1) % self.capacity
                    self._took(1)
                    return b
                self._cond.wait(0.02)

    def read_exactly(self, n: int) -> bytes:
        out = bytearray()
        while len(out) < n:
            with self._cond:
                if not self._n:
                    self._cond.wait(0.02)
                    continue
                out += self._take(min(n - len(out), self._n))
        return bytes(out)

    def read_available(self) -> bytes:
        with self._cond:
            return self._take(self._n)


class CdcTx:
    """The TX FIFO between the firmware's writes and the pty (the USB host)."""

    def __init__(
        self,
        try_write: Callable[[bytes], int],
        wait_writable: Callable[[float], None],
        *,
        capacity: int = rp2.CDC_TX_FIFO,
        timeout_s: float = rp2.CDC_TX_TIMEOUT_MS / 1000,
    ) -> None:
        self.capacity = capacity
        self.timeout_s = timeout_s
        self.dropped_bytes = 0
        self._try_write = try_write
        self._wait_writable = wait_writable
        self._fifo = bytearray()
        self._cond = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=self._drain, name="cdc-tx", daemon=True)
        self._thread.start()

    def writable(self) -> bool:
        """POLLOUT: at least one byte of room (``tud_cdc_write_available() > 0``)."""
        return len(self._fifo) < self.capacity

    def write(self, data: bytes) -> int:
        """``mp_usbd_cdc_tx_strn``: returns how many bytes went into the FIFO."""
        i = 0
        while i < len(data) and not self._closed:
            n = min(len(data) - i, rp2.CDC_EP_SIZE)
            deadline = time.monotonic() + self.timeout_s
            with self._cond:
                while n > self.capacity - len(self._fifo) and not self._closed:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    self._cond.wait(min(left, 0.02))
                n = min(n, self.capacity - len(self._fifo))
                if n == 0:
                    break
                if not self._fifo:
                    self._cond.notify_all()  # the drain thread sleeps only on an empty FIFO
                self._fifo += data[i : i + n]
            i += n
        self.dropped_bytes += len(data) - i
        return i

    def _drain(self) -> None:
        # TinyUSB sends min(64, held) bytes per transfer and the host takes a packet whole;
        # the packet's room is freed here only once the pty has taken all of it (a real
        # board frees it as the transfer starts: this is the stricter case). USB full
        # speed runs transfers in 1 ms frames: a short packet waits for the next frame.
        while not self._closed:
            with self._cond:
                while not self._fifo and not self._closed:
                    self._cond.wait(0.1)
                short = len(self._fifo) < rp2.CDC_EP_SIZE
            if short:
                time.sleep(0.001)
            with self._cond:
                packet = bytes(self._fifo[: rp2.CDC_EP_SIZE])
            sent = 0
            while sent < len(packet) and not self._closed:
                n = self._try_write(packet[sent:])
                if n:
                    sent += n
                else:
                    self._wait_writable(0.02)
            with self._cond:
                del self._fifo[:sent]
                self._cond.notify_all()  # a writer waiting for room

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
