"""One folder per run: a CSV row per control tick and a JSON sidecar describing the run.

Columns: host time since the run started, the board's time (ticks_ms) and
the seq of the freshest TELEMETRY, setpoints and measured angles (rad) with
their validity, applied duties per channel (%), controller outputs (%),
board state and fault bits, and ``rtt_ms``: from sending a STREAM to the
first TELEMETRY that echoes its seq (it includes the wait for the board's
next control tick).

Every row goes to the operating system as it is written (a killed host
loses none: the run loop logs a tick's row before it sends its STREAM, so
every STREAM the board saw has its row) and is synced to disk at least every
half second (a power cut loses at most that). A write that fails (a full
disk: ENOSPC) cuts the file back to the end of the last row written whole, so
the log keeps every row written before it, and the error says how many rows it
keeps and how many it lost (the rows that were to be written but are not in
the file; the run loop sends no STREAM for them). The sidecar is written at the
start (exit reason "running") with what identifies the run, again when the
loop starts (:meth:`RunLog.started`: its clock origin ``t0_monotonic``, to lay
the log over the emulator's trace), and replaced atomically at the end.

    with RunLog.create(Path("runs"), "P5", meta) as log:
        log.tick(Tick(t_host_s, seq, setpoint_rad, sample, rtt_ms, telemetry_frame))
        log.row({"t_host_s": 0.01, "seq": 1})   # by column name; the others stay empty
        log.finish("completed", summary)
"""

from __future__ import annotations

import csv
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from host.errors import UserError
from host.imu.source import AngleSample
from protocol import codec, table


@dataclass(frozen=True)
class Tick:
    """What one control tick knows: the host's side and the freshest TELEMETRY (if any yet)."""

    t_host_s: float  # since the run started
    seq: int  # of the STREAM sent this tick
    setpoint_rad: tuple[float, float]
    sample: AngleSample
    rtt_ms: float | None
    telemetry: codec.Frame | None


def _tel(name: str, i: int | None = None) -> Callable[[Tick], Any]:
    def get(k: Tick) -> Any:
        if k.telemetry is None:
            return None
        v = k.telemetry.fields[name]
        return v if i is None else v[i]

    return get


def _measured(j: int) -> Callable[[Tick], Any]:
    return lambda k: k.sample.theta_rad[j] if k.sample.valid[j] else None


def _state(k: Tick) -> str | None:
    return codec.STATE_NAMES.get(k.telemetry.fields["state"]) if k.telemetry else None


# The columns, in file order, each with how a tick fills it: the only list of them.
_COLUMNS: tuple[tuple[str, Callable[[Tick], Any]], ...] = (
    ("t_host_s", lambda k: k.t_host_s),
    ("t_board_ms", lambda k: k.telemetry.t_ms if k.telemetry else None),
    ("seq", lambda k: k.seq),
    ("setpoint_s_rad", lambda k: k.setpoint_rad[0]),
    ("setpoint_e_rad", lambda k: k.setpoint_rad[1]),
    ("measured_s_rad", _measured(0)),
    ("measured_e_rad", _measured(1)),
    ("valid_s", lambda k: k.sample.valid[0]),
    ("valid_e", lambda k: k.sample.valid[1]),
    ("telemetry_seq", lambda k: k.telemetry.seq if k.telemetry else None),
    ("last_seq", _tel("last_seq")),
    *((f"pump{ch}_pct", _tel("pump", ch)) for ch in range(table.N_CHANNELS)),
    *((f"vent{ch}_pct", _tel("vent", ch)) for ch in range(table.N_CHANNELS)),
    ("u_s_pct", _tel("u", 0)),
    ("u_e_pct", _tel("u", 1)),
    ("state", _state),
    ("faults", _tel("faults")),
    ("rtt_ms", lambda k: k.rtt_ms),
)
COLUMNS = [name for name, _get in _COLUMNS]


class RunLog:
    def __init__(self, folder: Path, meta: dict[str, Any]) -> None:
        self.folder = folder
        self.meta = dict(meta)
        self.csv_path = folder / "telemetry.csv"
        self.json_path = folder / "run.json"
        self._fh = open(self.csv_path, "w", newline="", encoding="utf-8")
        self._csv = csv.writer(self._fh)
        self._csv.writerow(COLUMNS)
        self._last_sync = time.monotonic()
        self.rows = 0  # in the file, whole
        self._tried = 0  # handed to the file, written or not
        self._closed = False  # the CSV (closed early when a write failed)
        self._finished = False
        self._good = (0, 0)  # (bytes, rows) after the last write that succeeded: whole rows
        self.sync()
        self._write_json(dict(self.meta, exit_reason="running"))

    @classmethod
    def create(cls, root: Path, label: str, meta: dict[str, Any]) -> RunLog:
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
        if root.exists() and not root.is_dir():
            raise UserError(f"the log folder {root} is a file, not a folder")
        try:
            root.mkdir(parents=True, exist_ok=True)
            for i in range(100):
                folder = root / (f"{stamp}-{label}" + (f"-{i}" if i else ""))
                try:
                    folder.mkdir()
                    break
                except FileExistsError:
                    continue
            return cls(folder, meta)
        except OSError as exc:
            raise UserError(f"cannot create the log folder in {root}: {exc.strerror}") from None

    @classmethod
    def at(cls, folder: Path, meta: dict[str, Any]) -> RunLog:
        """A log in exactly ``folder`` (made, with its parents), which must hold no run yet."""
        if (folder / "run.json").exists():
            raise UserError(f"{folder} already holds a run log; choose another folder")
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"cannot create the log folder {folder}: {exc.strerror}") from None
        return cls(folder, meta)

    def tick(self, k: Tick) -> None:
        """One control tick's row."""
        self._write_row([_fmt(get(k)) for _name, get in _COLUMNS])

    def row(self, values: dict[str, Any]) -> None:
        """A row by column name; a column not named stays empty."""
        self._write_row([_fmt(values.get(c)) for c in COLUMNS])

    def _write_row(self, cells: list[str]) -> None:
        if self._closed:
            raise UserError(f"the log {self.csv_path} is closed")
        self._tried += 1
        try:
            self._csv.writerow(cells)
            self._fh.flush()  # to the OS now: about 6 us a row (bench/bench_runlog.py)
            self.rows += 1
            self._good = (os.fstat(self._fh.fileno()).st_size, self.rows)
            now = time.monotonic()
            if now - self._last_sync >= 0.5:
                self.sync()
                self._last_sync = now
        except OSError as exc:
            self._fail(exc)

    def started(self, **fields: Any) -> None:
        """Add identifying fields (the loop's clock origin...) to the sidecar, on disk now."""
        self.meta.update(fields)
        self._write_json(dict(self.meta, exit_reason="running"))

    def sync(self) -> None:
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self._good = (os.fstat(self._fh.fileno()).st_size, self.rows)

    def _cut_back(self) -> None:
        """After a failed write: close the CSV and cut it back to the last row written whole
        (a full disk may have taken part of the next one, or the buffer may write it on close)."""
        self._closed = True
        try:
            self._fh.close()
        except OSError:
            pass  # the buffered rest is what could not be written
        try:
            os.truncate(self.csv_path, self._good[0])
        except OSError:
            pass
        self.rows = self._good[1]

    def _kept(self) -> str:
        lost = self._tried - self.rows
        return f"it keeps its first {_n_rows(self.rows)}, {_n_rows(lost)} not written"

    def _fail(self, exc: OSError) -> None:
        self._cut_back()
        raise UserError(
            f"cannot write the log {self.csv_path}: {exc.strerror or exc}; {self._kept()}"
        ) from None

    def _write_json(self, data: dict[str, Any]) -> None:
        tmp = self.json_path.with_suffix(".json.tmp")
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(data, fh, indent=1, default=str)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.json_path)

    def finish(self, exit_reason: str, summary: dict[str, Any]) -> None:
        """Close the CSV and write the final sidecar (also after a failed row)."""
        if self._finished:
            return
        self._finished = True
        if not self._closed:
            try:
                self.sync()
                self._fh.close()
                self._closed = True
            except OSError as exc:
                self._cut_back()
                exit_reason += (
                    f"; the log's last rows could not be written ({exc.strerror or exc}), "
                    f"{self._kept()}"
                )
        self._write_json(
            dict(
                self.meta,
                exit_reason=exit_reason,
                end_time=datetime.now(UTC).isoformat(),
                rows=self.rows,
                summary=summary,
            )
        )

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.finish("aborted", {})


def _n_rows(n: int) -> str:
    return f"{n} row" if n == 1 else f"{n} rows"


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float):
        return f"{v:.6f}"
    return str(v)
