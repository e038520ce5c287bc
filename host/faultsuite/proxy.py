"""Men in the middle for the fault suite: a serial line and an IMU feed that misbehave on cue.

:class:`LineProxy` sits between the host and the (emulated) board: it opens
the board's port itself and offers the host a pseudo-terminal of its own, so
line faults need no change to either side. Each direction passes through a
:class:`LineFault`, which may drop, duplicate or bit-flip bytes at a rate,
discard everything (a cut cable), hold the host's bytes back and release them
later (a stalled link), or rewrite the host's frames (values the host would
never send, with a valid checksum). :class:`JunkWriter` is a second writer on
the board's port. :class:`ImuProxy` relays the simulated IMU server's TCP
records (:mod:`host.sim.imu_server` framing) and can stall one sensor, send
garbage or non-finite quaternions, drop both, or delay the stream by a step.

    proxy = LineProxy(emu.port).start()
    run_host(port=proxy.path)
    proxy.host_to_board.drop = 0.001     # from now on, one byte in a thousand is lost
    proxy.close()
"""

from __future__ import annotations

import contextlib
import os
import random
import select
import socket
import struct
import threading
import time
import tty
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from host.sim.imu_server import RecordDecoder, encode_record
from protocol import codec

FrameRewrite = Callable[[codec.Frame], bytes | None]


@dataclass
class LineFault:
    """What one direction of the line does to its bytes; change the fields at any time."""

    drop: float = 0.0  # per byte
    duplicate: float = 0.0  # per byte
    flip: float = 0.0  # per byte: one random bit inverted
    cut: bool = False  # every byte discarded
    hold: bool = False  # bytes kept back until hold is cleared, then sent at once
    rewrite: FrameRewrite | None = None  # host -> board only: decoded frames, re-encoded
    rng: random.Random = field(default_factory=lambda: random.Random(1))
    dropped: int = 0
    duplicated: int = 0
    flipped: int = 0

    def apply(self, data: bytes) -> bytes:
        if self.cut:
            self.dropped += len(data)
            return b""
        if not (self.drop or self.duplicate or self.flip):
            return data
        out = bytearray()
        rnd = self.rng.random
        for b in data:
            if self.drop and rnd() < self.drop:
                self.dropped += 1
                continue
            if self.flip and rnd() < self.flip:
                b ^= 1 << self.rng.randrange(8)
                self.flipped += 1
            out.append(b)
            if self.duplicate and rnd() < self.duplicate:
                out.append(b)
                self.duplicated += 1
        return bytes(out)


def open_raw(path: str) -> int:
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fd)
    return fd


def write_all(fd: int, data: bytes, timeout_s: float = 0.5) -> int:
    """Write what the far side takes within ``timeout_s``; the bytes it would not take are lost."""
    view = memoryview(data)
    deadline = time.monotonic() + timeout_s
    while view:
        try:
            view = view[os.write(fd, view) :]
            continue
        except BlockingIOError:
            pass
        except OSError:
            break
        left = deadline - time.monotonic()
        if left <= 0:
            break
        with contextlib.suppress(OSError, ValueError):
            select.select([], [fd], [], min(left, 0.02))
    return len(view)


class LineProxy:
    """A pty for the host, relayed to the board's port through two :class:`LineFault`."""

    def __init__(self, board_port: str, seed: int = 1) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line discipline: a USB CDC port is raw
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        self._board = open_raw(board_port)
        self.host_to_board = LineFault(rng=random.Random(seed))
        self.board_to_host = LineFault(rng=random.Random(seed + 1))
        self._held = bytearray()
        self._partial = bytearray()
        self._sniffed = bytearray()
        self.session = 0  # the host's session, read off its frames (for injected ones)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="line-proxy", daemon=True)
        self.lost_to_host = 0

    def start(self) -> LineProxy:
        self._thread.start()
        return self

    def inject(self, data: bytes) -> None:
        """Bytes to the board as if the host had sent them (a frame the host would never send)."""
        write_all(self._board, data)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master, self._board], [], [], 0.02)
            except (OSError, ValueError):
                return
            if self._held and not self.host_to_board.hold:
                data, self._held = bytes(self._held), bytearray()
                write_all(self._board, data)
            for fd in ready:
                try:
                    data = os.read(fd, 65536)
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError:
                    data = b""
                if not data:
                    continue
                if fd == self._master:
                    self._to_board(data)
                else:
                    out = self.board_to_host.apply(data)
                    # a host that does not read (stopped) loses what overflows, as on USB
                    self.lost_to_host += write_all(self._master, out, 0.0) if out else 0

    def _sniff(self, data: bytes) -> None:
        self._sniffed += data
        end = self._sniffed.rfind(b"\x00")
        if end < 0:
            del self._sniffed[:-512]  # no delimiter in sight: keep a frame's worth
            return
        start = self._sniffed.rfind(b"\x00", 0, end) + 1
        last, self._sniffed = bytes(self._sniffed[start:end]), self._sniffed[end + 1 :]
        with contextlib.suppress(codec.ProtocolError):
            session = codec.decode_frame(last).fields.get("session")
            if session:
                self.session = session

    def _to_board(self, data: bytes) -> None:
        self._sniff(data)
        fault = self.host_to_board
        if fault.rewrite is not None:
            data = self._rewrite(data, fault.rewrite)
        data = fault.apply(data)
        if fault.hold:
            self._held += data
        elif data:
            write_all(self._board, data)

    def _rewrite(self, data: bytes, rewrite: FrameRewrite) -> bytes:
        self._partial += data
        out = bytearray()
        while True:
            end = self._partial.find(b"\x00")
            if end < 0:
                return bytes(out)
            raw = bytes(self._partial[: end + 1])
            del self._partial[: end + 1]
            try:
                frame = codec.decode_frame(raw[:-1])
            except codec.ProtocolError:
                out += raw
                continue
            new = rewrite(frame)
            out += raw if new is None else new

    def close(self) -> None:
        """Stop relaying and close the descriptors, once (a number closed twice may be reused)."""
        if self._stop.is_set():
            return
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)
        for fd in (self._master, self._slave, self._board):
            with contextlib.suppress(OSError):
                os.close(fd)


class JunkWriter:
    """A second writer on the board's port: COBS frames with bad checksums at a byte rate."""

    def __init__(self, board_port: str, bytes_per_s: float = 200_000.0, seed: int = 7) -> None:
        self._fd = open_raw(board_port)
        self._rate = bytes_per_s
        self._rng = random.Random(seed)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="junk-writer", daemon=True)
        self.sent = 0

    def start(self) -> JunkWriter:
        self._thread.start()
        return self

    def _frame(self) -> bytes:
        good = codec.encode_frame("PING", self._rng.randrange(65536), 0, {"token": 1})
        body = bytearray(good[:-1])
        body[-1] ^= 0x5A  # the last COBS byte carries checksum bits: a bad CRC
        # never the escape bytes (0x03, 0x0D then 0x03): those are a separate fault
        return bytes(b if b not in (0x00, 0x03) else 0x11 for b in body) + b"\x00"

    def _run(self) -> None:
        t0 = time.monotonic()
        chunk = b"".join(self._frame() for _ in range(64))
        while not self._stop.is_set():
            due = (time.monotonic() - t0) * self._rate
            if self.sent >= due:
                time.sleep(0.002)
                continue
            self.sent += len(chunk) - write_all(self._fd, chunk, 0.05)

    def close(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)
        with contextlib.suppress(OSError):
            os.close(self._fd)


_QUAT = struct.Struct("<4f")
ImuMode = str  # "", "stall1", "garbage1", "nan1", "inf1", "gone", "delay"


class ImuProxy:
    """A TCP relay of the simulated IMU server whose ``mode`` may be changed at any time.

    Modes: ``""`` passes; ``stall1`` drops the forearm sensor's records;
    ``garbage1`` replaces its notifications with random bytes; ``nan1`` and
    ``inf1`` send it quaternions of NaN or infinity; ``gone`` drops every
    record; ``delay`` holds every record ``delay_s`` (the stream's time base
    jumps back by that much and stays there).
    """

    def __init__(self, upstream: str, delay_s: float = 0.3, seed: int = 3) -> None:
        host, _, port = upstream.rpartition(":")
        self._upstream = (host, int(port))
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.address = "127.0.0.1:%d" % self._listener.getsockname()[1]
        self.mode: ImuMode = ""
        self.delay_s = delay_s
        self._rng = random.Random(seed)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._socks: list[socket.socket] = []

    def start(self) -> ImuProxy:
        t = threading.Thread(target=self._accept, name="imu-proxy", daemon=True)
        t.start()
        self._threads.append(t)
        return self

    def _accept(self) -> None:
        self._listener.settimeout(0.1)
        while not self._stop.is_set():
            try:
                client, _ = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            up = socket.create_connection(self._upstream, timeout=2.0)
            self._socks += [client, up]
            t = threading.Thread(target=self._relay, args=(up, client), daemon=True)
            t.start()
            self._threads.append(t)

    def _record(self, index: int, note: bytes) -> bytes | None:
        mode = self.mode
        if mode == "gone" or (mode == "stall1" and index == 1):
            return None
        if index == 1 and mode == "garbage1":
            note = bytes(self._rng.randrange(256) for _ in note)
        elif index == 1 and mode in ("nan1", "inf1") and len(note) >= 2 + _QUAT.size:
            v = float("nan") if mode == "nan1" else float("inf")
            note = note[:2] + _QUAT.pack(v, v, v, v) + note[2 + _QUAT.size :]
        return encode_record(index, note)

    def _relay(self, up: socket.socket, client: socket.socket) -> None:
        decoder = RecordDecoder()
        due: deque[tuple[float, bytes]] = deque()
        up.settimeout(0.005)
        while not self._stop.is_set():
            try:
                data = up.recv(65536)
                if not data:
                    break
            except TimeoutError:
                data = b""
            except OSError:
                break
            now = time.monotonic()
            delay = self.delay_s if self.mode == "delay" else 0.0
            for index, note in decoder.feed(data):
                rec = self._record(index, note)
                if rec is not None:
                    due.append((now + delay, rec))
            out = bytearray()
            while due and due[0][0] <= now:
                out += due.popleft()[1]
            if out:
                try:
                    client.sendall(bytes(out))
                except OSError:
                    break
        for s in (up, client):
            with contextlib.suppress(OSError):
                s.close()

    def close(self) -> None:
        self._stop.set()
        with contextlib.suppress(OSError):
            self._listener.close()
        for t in self._threads:
            t.join(timeout=1.0)
        for s in self._socks:
            with contextlib.suppress(OSError):
                s.close()
