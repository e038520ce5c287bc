"""The emulator's event trace: the ground truth for safety measurements, written and read.

One CSV row per event, stamped with the emulator's own clock (monotonic
seconds since start, 6 decimals): frames in both directions (sniffed from the
serial byte streams with ``protocol.codec``), PWM duty changes per pin, digital
output changes, resets and boots, board state changes and faults. The first
event is ``start``, whose ``detail`` is a JSON object: ``t0_monotonic`` (the
emulator's clock origin on this machine's monotonic clock, so that other
processes can lay their clocks on the trace's), ``port`` and ``flash``.

    trace = TraceWriter(Path("run.csv"))
    trace.start(port="/dev/pts/3", flash="/tmp/flash")
    trace.event("pwm", pin=2, value="0.500000")
    sniff = FrameSniffer(trace, "rx")          # host -> board
    sniff.feed(b"...")                         # frames become rows
    trace.close()

    rec = read_trace(Path("run.csv"))          # rows, rec.t0 (its t0_monotonic)

Columns: ``t_s,event,dir,pin,value,msg,seq,detail``. The reader takes a trace
that is still being written: its last row may be cut (the writer flushes once a
second), and is left out; a cut or garbled row before the last is an error.
"""

from __future__ import annotations

import csv
import json
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

COLUMNS = ("t_s", "event", "dir", "pin", "value", "msg", "seq", "detail")

# TELEMETRY field names that carry the board's state and its fault flags.
STATE_FIELDS = ("state",)
FAULT_FIELDS = ("faults", "fault_flags", "fault")


class TraceWriter:
    """A thread-safe CSV event log; a ``TraceWriter(None)`` records nothing."""

    def __init__(self, path: Path | None, t0: float | None = None) -> None:
        self.t0 = time.monotonic() if t0 is None else t0
        self._lock = threading.Lock()
        self._file = open(path, "w", newline="") if path is not None else None
        self._writer = csv.writer(self._file) if self._file is not None else None
        self._last_flush = time.monotonic()
        if self._writer is not None:
            self._writer.writerow(COLUMNS)

    @property
    def enabled(self) -> bool:
        return self._writer is not None

    def start(self, **fields: Any) -> None:
        """The ``start`` event: ``fields`` and ``t0_monotonic`` as its JSON ``detail``."""
        self.event("start", detail=json.dumps({**fields, "t0_monotonic": self.t0}, sort_keys=True))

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

    def __init__(self, trace: TraceWriter, direction: str) -> None:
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


class TraceError(ValueError):
    """A file that is not a readable emulator trace; the message says where and why."""


@dataclass
class TraceRecord:
    """A trace as read: its rows (dicts by column, strings), the start event's fields."""

    path: Path
    rows: list[dict[str, str]]
    start: dict[str, Any]

    @property
    def t0(self) -> float:
        """The emulator's clock origin (monotonic s): a row at t_s is at t0 + t_s."""
        return float(self.start["t0_monotonic"])

    def events(self, name: str) -> list[dict[str, str]]:
        return [r for r in self.rows if r["event"] == name]


def _start_fields(detail: str) -> dict[str, Any]:
    if detail.startswith("{"):
        fields = json.loads(detail)
        if not isinstance(fields, dict):
            raise ValueError("not a JSON object")
        return fields
    # a trace from before the JSON start record: "port=... flash=... t0_monotonic=..."
    return dict(part.split("=", 1) for part in detail.split() if "=" in part)


def read_trace(path: Path) -> TraceRecord:
    """The trace at ``path`` (see the module doc); TraceError if it is not one."""
    try:
        with open(path, newline="") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if header is None or tuple(header) != COLUMNS:
                raise TraceError(f"{path}: not an emulator trace (its header is {header!r})")
            raw = list(reader)
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise TraceError(f"{path}: cannot be read as a trace ({exc})") from None
    rows = []
    for i, cells in enumerate(raw):
        if len(cells) != len(COLUMNS):
            if i == len(raw) - 1:
                break  # the last row, cut by a writer that had not flushed it whole
            raise TraceError(f"{path}: row {i + 2} has {len(cells)} cells, not {len(COLUMNS)}")
        rows.append(dict(zip(COLUMNS, cells, strict=True)))
    start = next((r for r in rows if r["event"] == "start"), None)
    if start is None:
        raise TraceError(f"{path}: no start event (not an emulator trace, or an empty one)")
    try:
        fields = _start_fields(start["detail"])
        float(fields["t0_monotonic"])
    except (ValueError, KeyError, TypeError):
        detail = start["detail"]
        raise TraceError(f"{path}: its start event has no clock origin ({detail!r})") from None
    return TraceRecord(Path(path), rows, fields)
