"""The serial link to a board: framing, a reader thread, request/response.

Any port pyserial can open works the same way: a device path, a
pseudo-terminal, or a URL (``loop://``, ``socket://``) through
``serial.serial_for_url``. The reader thread splits the byte stream on 0x00,
decodes with ``host.link.fastcodec`` (``protocol.codec``'s bytes, precompiled), counts bad
frames and resynchronises at the next delimiter. A lone 0x00 is sent first,
so whatever a REPL session left in the board's buffer ends there (the board
drops what came before its first delimiter uncounted, and sends one at boot,
so its REPL's text never swallows its first frame). In the same way, one
chunk that is not a frame before the first frame since the port opened (or
since :meth:`Link.resync`) is the tail of the board's REPL or boot, not a bad
frame: it is counted in ``sync_dropped``.
The bytes travel over a :mod:`host.link.transport`; a polled one (an
in-process board on a virtual clock) has no reader thread, and what arrived
is handed over by :meth:`Link.pump`, which every wait calls.

    with Link("/dev/ttyACM0") as link:
        reply = link.request("PING", {"token": 1}, "PONG")
"""

from __future__ import annotations

import collections
import errno
import os
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import serial

from host.errors import BoardError, LinkLost, UserError, command_hint
from host.link import fastcodec
from host.link.clock import REAL_CLOCK, Clock
from host.link.transport import SerialTransport, Transport, exclusive_tty, port_holder
from protocol import codec, table
from protocol.dump import error_target

# Messages whose first field is the session (all the host's commands but HELLO, PING
# and DISARM): Link.send fills it in from the last HELLO_REPLY.
_HAS_SESSION = {m.name: any(f.name == "session" for f in m.fields) for m in codec.BY_NAME.values()}


@dataclass(frozen=True)
class Received:
    """A decoded frame and the host clock's time of its arrival."""

    t_s: float
    frame: codec.Frame


def open_serial(port: str, baudrate: int = 115200) -> serial.SerialBase:
    """Open a port by path or pyserial URL, exclusively (a flock and, on a tty, TIOCEXCL);
    UserError naming the port (and who holds it) if that fails. Two hosts on one port would
    steal each other's frames."""
    try:
        ser = serial.serial_for_url(
            port, baudrate=baudrate, timeout=0.02, write_timeout=1.0, exclusive=True
        )
        exclusive_tty(ser)
        return ser
    except (serial.SerialException, OSError, ValueError) as exc:
        # the flock refused, or the tty is another's TIOCEXCL (EBUSY)
        if "exclusively lock" in str(exc) or getattr(exc, "errno", None) == errno.EBUSY:
            holder = port_holder(port)
            who = f"by {holder}" if holder else "by another process"
            raise UserError(
                f"the port {port} is in use {who}; stop it first (one program per port)"
            ) from None
        raise UserError(f"cannot open port {port}: {_why(exc)}; {_ports()}") from None


def _ports() -> str:
    return f"{command_hint('ports')} lists the serial ports"


def _why(exc: Exception) -> str:
    """The reason once: pyserial repeats the port and the errno inside its own message."""
    code = getattr(exc, "errno", None)
    if isinstance(code, int):
        if code == errno.ENOENT:
            return "no such device"
        return os.strerror(code)
    return str(exc)


def describe_error(frame: codec.Frame) -> str:
    """'OUT_OF_RANGE on STREAM.setpoint[1] (value 1.7)': an ERROR frame in words."""
    f = frame.fields
    code = codec.ERROR_NAMES.get(f["code"], f"code {f['code']}")
    text = f"{code} on {error_target(f)} seq {f['ref_seq']}"
    if f["field"] != codec.NO_FIELD:
        text += f" (value {f['value']:.6g})"
    return text


class Link:
    """A board on a port. Thread-safe ``send``; frames arrive on the reader thread (or pump)."""

    def __init__(
        self,
        port: str,
        baudrate: int = 115200,
        capture: str | None = None,
        on_telemetry: Callable[[Received], None] | None = None,
        transport: Transport | None = None,
        clock: Clock = REAL_CLOCK,
    ) -> None:
        self.port = port
        self.clock = clock
        self.transport = transport or SerialTransport(open_serial(port, baudrate))
        self._lock = threading.Lock()
        self._cond = threading.Condition()
        self._queue: collections.deque[Received] = collections.deque(maxlen=256)
        self.telemetry: collections.deque[Received] = collections.deque(maxlen=4096)
        self.telemetry_count = 0
        self.on_telemetry = on_telemetry
        self.seq = 0
        self.session = 0  # HELLO_REPLY's: every command that needs one carries it
        self.sent = 0
        self.received = 0
        self.bad = 0
        self.sync_dropped = 0  # chunks before the first frame: a REPL's or boot's text
        self._sync_pending = True
        self.peer_version: int | None = None  # the version of frames refused as BAD_VERSION
        self.bad_kinds: dict[str, int] = {}
        self.errors: collections.deque[Received] = collections.deque(maxlen=64)
        self.lost: BaseException | None = None
        self.tail = bytearray()  # the last bytes received, as they came (a REPL prompt...)
        self._stop = threading.Event()
        try:
            self._capture = open(capture, "ab") if capture else None
        except OSError as exc:
            self.transport.close()
            raise UserError(f"cannot write the capture file {capture}: {exc.strerror}") from None
        self._decoder = codec.FrameDecoder(decode=fastcodec.decode_frame)
        self._write(b"\x00")  # resync: end whatever is in the board's receive buffer
        self._thread: threading.Thread | None = None
        if self.transport.blocking:
            self._thread = threading.Thread(target=self._reader, name=f"link {port}", daemon=True)
            self._thread.start()

    # --- lifecycle -------------------------------------------------------------

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        try:
            self.transport.close()
        except (serial.SerialException, OSError):
            pass
        if self._capture:
            try:
                self._capture.close()
            except OSError:
                pass  # already reported by the reader
            self._capture = None

    def __enter__(self) -> Link:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def check(self) -> None:
        """Raise LinkLost if the port went away."""
        if self.lost is not None:
            raise LinkLost(f"lost the serial port {self.port}: {self.lost}")

    # --- sending ---------------------------------------------------------------

    def _write(self, data: bytes) -> None:
        try:
            with self._lock:
                self.transport.write(data)
        except (serial.SerialException, OSError) as exc:
            self.lost = exc
            raise LinkLost(f"lost the serial port {self.port}: {exc}") from None

    def send(
        self,
        name: str,
        fields: dict[str, Any] | None = None,
        before_write: Callable[[int], None] | None = None,
        **options: Any,
    ) -> int:
        """Encode and send one frame; returns its sequence number.

        ``before_write(seq)`` runs between encoding and writing (a log row that
        must exist for every frame the board may have seen)."""
        self.check()
        with self._lock:
            self.seq = (self.seq + 1) & 0xFFFF
            seq = self.seq
        fields = fields or {}
        if "session" not in fields and _HAS_SESSION.get(name):
            fields = {"session": self.session, **fields}
        try:
            wire = fastcodec.encode_frame(name, seq, self._host_ms(), fields, **options)
        except codec.ProtocolError as exc:
            raise UserError(f"cannot send {name}: {exc}") from None
        if before_write is not None:
            before_write(seq)
        self._write(wire)
        self.sent += 1
        return seq

    def write_raw(self, data: bytes) -> None:
        """Bytes as they are (tests, REPL escape)."""
        self._write(data)

    def resync(self) -> None:
        """The board is about to restart: its boot text before its first frame is not bad."""
        self._sync_pending = True

    # --- receiving -------------------------------------------------------------

    def _reader(self) -> None:
        while not self._stop.is_set():
            try:
                chunks = self.transport.receive(self.clock)
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                if not self._stop.is_set():
                    self._lose(exc if isinstance(exc, Exception) else RuntimeError(str(exc)))
                return
            for t_s, data in chunks:
                if not self._feed(data, t_s):
                    return

    def pump(self) -> None:
        """Hand over what a polled transport has received (a no-op with a reader thread)."""
        if self._thread is not None or self.lost is not None:
            return
        try:
            chunks = self.transport.receive(self.clock)
        except OSError as exc:
            self._lose(exc)
            return
        for t_s, data in chunks:
            if not self._feed(data, t_s):
                return

    def _lose(self, exc: BaseException) -> None:
        self.lost = exc
        with self._cond:
            self._cond.notify_all()

    def _feed(self, data: bytes, now: float) -> bool:
        """Decode bytes that arrived at ``now``; False once the link is lost."""
        self.tail += data
        del self.tail[:-256]
        if self._capture:
            try:
                self._capture.write(data)
            except OSError as exc:  # e.g. disk full: stop the run, say why
                self._lose(OSError(f"cannot write the capture file: {exc.strerror}"))
                return False
        for item in self._decoder.feed(data):
            if isinstance(item, codec.ProtocolError):
                if item.code == "BAD_VERSION":  # good checksum, another protocol version
                    self.peer_version = int(item.value)
                elif self._sync_pending:
                    self._sync_pending = False
                    self.sync_dropped += 1
                    continue
                self.bad += 1
                self.bad_kinds[item.code] = self.bad_kinds.get(item.code, 0) + 1
                continue
            self.peer_version = None  # a frame of our version: whatever came before was noise
            self._sync_pending = False
            try:
                codec.validate(item)  # the host rejects out-of-range board->host fields
            except codec.ProtocolError as exc:
                self.bad += 1
                self.bad_kinds[exc.code] = self.bad_kinds.get(exc.code, 0) + 1
                continue
            self.received += 1
            rec = Received(now, item)
            if item.msg == "TELEMETRY":
                self.telemetry.append(rec)
                self.telemetry_count += 1
                if self.on_telemetry is not None:
                    try:
                        self.on_telemetry(rec)
                    except Exception:  # a callback bug must not kill the reader
                        pass
                continue
            if item.msg == "ERROR":
                self.errors.append(rec)
            with self._cond:
                self._queue.append(rec)
                self._cond.notify_all()
        return True

    def wait_for(self, predicate: Callable[[codec.Frame], bool], timeout: float) -> Received | None:
        """Remove and return the oldest queued frame matching ``predicate``; None on timeout."""
        if self._thread is None:
            return self._poll_for(predicate, timeout)
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for rec in list(self._queue):
                    if predicate(rec.frame):
                        self._queue.remove(rec)
                        return rec
                if self.lost is not None:
                    break
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)
        self.check()
        return None

    def _poll_for(
        self, predicate: Callable[[codec.Frame], bool], timeout: float
    ) -> Received | None:
        # No reader thread: pump, look, sleep a millisecond on the link's clock (a
        # virtual clock runs the board meanwhile), until the deadline.
        deadline = self.clock.now() + timeout
        while True:
            self.pump()
            for rec in list(self._queue):
                if predicate(rec.frame):
                    self._queue.remove(rec)
                    return rec
            if self.lost is not None:
                break
            now = self.clock.now()
            if now >= deadline:
                return None
            self.clock.sleep_until(min(deadline, now + _POLL_S))
        self.check()
        return None

    def drain(self) -> None:
        with self._cond:
            self._queue.clear()

    def request(
        self,
        name: str,
        fields: dict[str, Any] | None,
        expect: str | Iterable[str],
        timeout: float = 1.0,
        retries: int = 0,
    ) -> codec.Frame:
        """Send a command and wait for its reply (or an ERROR naming its seq)."""
        want = {expect} if isinstance(expect, str) else set(expect)
        ref_type = codec.BY_NAME[name].type_id
        for _attempt in range(retries + 1):
            seq = self.send(name, fields)

            def match(f: codec.Frame, seq: int = seq) -> bool:
                if f.msg == "ERROR":
                    return f.fields["ref_type"] == ref_type and f.fields["ref_seq"] == seq
                if f.msg == "ACK":
                    return "ACK" in want and f.fields["ack_seq"] == seq
                return f.msg in want

            rec = self.wait_for(match, timeout)
            if rec is None:
                continue
            if rec.frame.msg == "ERROR":
                raise BoardError(f"the board refused {name}: {describe_error(rec.frame)}")
            return rec.frame
        self.check()
        if self.peer_version is not None:
            raise BoardError(
                f"protocol mismatch: the board on {self.port} speaks protocol version "
                f"{self.peer_version}, this host speaks version {table.PROTOCOL_VERSION}; "
                f"re-flash the board with this checkout: {command_hint('flash')} --port {self.port}"
            )
        raise BoardError(
            f"no answer to {name} from the board on {self.port} within {timeout:.1f} s "
            f"(is the firmware on it? {command_hint('ports')} lists the boards, "
            f"{command_hint('flash')} --port {self.port} installs it)"
        )

    def _host_ms(self) -> int:
        return int(self.clock.now() * 1000) & 0xFFFFFFFF


_POLL_S = 0.001  # how often a wait without a reader thread looks for its reply
