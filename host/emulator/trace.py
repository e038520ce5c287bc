"""The emulator's event trace: the ground truth for safety measurements.

One CSV row per event, stamped with the emulator's own clock (monotonic
seconds since start, 6 decimals): frames in both directions (sniffed from the
serial byte streams with ``protocol.codec``), PWM duty changes per pin, digital
output changes, resets and boots, board state changes and faults.

    trace = Trace(Path("run.csv"))
    trace.event("pwm", pin=2, value="0.500000")
    sniff = FrameSniffer(trace, "rx")          # host -> board
    sniff.feed(b"...")                         # frames become rows
    trace.close()

Columns: ``t_s,event,dir,pin,value,msg,seq,detail``.
"""

from __future__ import annotations

import csv
import threading
import time
from pathlib import Path
from typing import Any

COLUMNS = ("t_s", "event", "dir", "pin", "value", "msg", "seq", "detail")

# TELEMETRY field names that carry the board's state and its fault flags.
STATE_FIELDS = ("state",)
FAULT_FIELDS = ("faults", "fault_flags", "fault")


class Trace:
    """A thread-safe CSV event log; a ``Trace(None)`` records nothing."""

    def __init__(self, path: Path | None, t0: float | None = None) -> None:
        self.t0 = time.monotonic() if t0 is None else t0
        self._lock = threading.Lock()
        self._file = open(path, "w", newline="") if path is not None else None  # noqa: SIM115
        self._writer = csv.writer(self._file) if self._file is not None else None
        self._last_flush = time.monotonic()
        if self._writer is not None:
            self._writer.writerow(COLUMNS)

    @property
    def enabled(self) -> bool:
        return self._writer is not None

    def now_s(self) -> float:
        """Emulator time: monotonic seconds since the emulator started."""
        return time.monotonic() - self.t0

    def event(
        self,
        event: str,
        *,
        dir: str = "",
        pin: int | str = "",
        value: Any = "",
        msg: str = "",
        seq: int | str = "",
        detail: str = "",
    ) -> None:
        if self._writer is None:
            return
        row = ("%.6f" % self.now_s(), event, dir, pin, value, msg, seq, detail)
        with self._lock:
            if self._writer is None:
                return
            self._writer.writerow(row)

    def flush(self) -> None:
        with self._lock:
            if self._file is not None:
                self._file.flush()
            self._last_flush = time.monotonic()

    def flush_if_due(self, period_s: float = 1.0) -> None:
        if time.monotonic() - self._last_flush >= period_s:
            self.flush()

    def close(self) -> None:
        with self._lock:
            if self._file is not None:
                self._file.flush()
                self._file.close()
            self._file = None
            self._writer = None


def _load_codec() -> Any:
    try:
        from protocol import codec
    except ImportError:
        return None
    if not hasattr(codec, "FrameDecoder"):
        return None
    return codec


class FrameSniffer:
    """Decodes one direction of the serial stream and logs each frame.

    ``direction`` is ``"rx"`` (host -> board) or ``"tx"`` (board -> host).
    Board -> host TELEMETRY also yields ``state`` and ``fault`` rows when
    those fields change. Without ``protocol.codec`` the sniffer is inert.
    """

    def __init__(self, trace: Trace, direction: str) -> None:
        self._trace = trace
        self._dir = direction
        self._codec = _load_codec() if trace.enabled else None
        self._decoder: Any = None
        self._last_state: Any = None
        self._last_faults: Any = None
        self.reset()

    @property
    def active(self) -> bool:
        return self._codec is not None

    def reset(self) -> None:
        """Forget a partial frame and the sync (when code starts or stops running)."""
        if self._codec is not None:
            self._decoder = self._codec.FrameDecoder()
        # Until a first good frame, bad ones are REPL text, not link errors.
        self._synced = False
        self.ignored_errors = 0

    def feed(self, data: bytes) -> None:
        if self._decoder is None or not data:
            return
        try:
            items = self._decoder.feed(bytes(data))
        except Exception as exc:  # a decoder bug must not stop the board
            self._trace.event("frame_error", dir=self._dir, detail="decoder: %r" % (exc,))
            self.reset()
            return
        for item in items:
            if isinstance(item, Exception):
                if self._synced:
                    self._trace.event("frame_error", dir=self._dir, detail=str(item))
                else:
                    self.ignored_errors += 1
                continue
            self._synced = True
            self._frame(item)

    def _state_text(self, state: Any) -> str:
        names = getattr(self._codec, "STATE_NAMES", {})
        return "%s" % names.get(state, state)

    def _faults_text(self, faults: Any) -> str:
        fn = getattr(self._codec, "fault_names", None)
        if fn is None or not isinstance(faults, int):
            return "%s" % faults
        return "|".join(fn(faults)) or "none"

    def _frame(self, frame: Any) -> None:
        msg = str(getattr(frame, "msg", "?"))
        seq = getattr(frame, "seq", "")
        fields = getattr(frame, "fields", None) or {}
        detail = ""
        if self._dir == "tx":
            state = _first(fields, STATE_FIELDS)
            faults = _first(fields, FAULT_FIELDS)
            if state is not None or faults is not None:
                detail = "state=%s faults=%s" % (
                    self._state_text(state),
                    self._faults_text(faults) if faults is not None else "",
                )
        self._trace.event("frame", dir=self._dir, msg=msg, seq=seq, detail=detail)
        if self._dir != "tx":
            return
        if msg == "FAULT":
            self._trace.event("fault", dir="tx", msg=msg, seq=seq, detail=_fields_text(fields))
        state = _first(fields, STATE_FIELDS)
        if state is not None and state != self._last_state:
            self._trace.event(
                "state",
                dir="tx",
                value=state,
                msg=msg,
                seq=seq,
                detail="%s (was %s)"
                % (self._state_text(state), self._state_text(self._last_state)),
            )
            self._last_state = state
        faults = _first(fields, FAULT_FIELDS)
        if faults is not None and faults != self._last_faults:
            self._trace.event(
                "fault",
                dir="tx",
                value=faults,
                msg=msg,
                seq=seq,
                detail="%s (was %s)"
                % (self._faults_text(faults), self._faults_text(self._last_faults)),
            )
            self._last_faults = faults


def _first(fields: dict[str, Any], names: tuple[str, ...]) -> Any:
    for name in names:
        if name in fields:
            return fields[name]
    return None


def _fields_text(fields: dict[str, Any]) -> str:
    return " ".join("%s=%s" % (k, fields[k]) for k in sorted(fields))
