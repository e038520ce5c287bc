"""A run folder read back for a person: the log's columns as arrays, its sidecar, its true arm.

:mod:`host.runlog.write` writes a folder per run (``telemetry.csv``,
``run.json`` and, in simulation, the campaign's ``truth.csv``); this module
reads one back whole: the one reader of a run log, for the figure of a run
(:mod:`host.runlog.plot`), the MATLAB export (:mod:`host.runlog.matlab`),
the metrics (:func:`host.campaign.metrics.load_series`) and the fault suite.

A host killed mid-run leaves a log whose last row may be cut short (the
row reaches the operating system as one write, but a power cut or a full
disk can keep part of it): a last line without its newline or with too few
cells is dropped and said so (``cut_rows``). Anything else that is not a run
log is one :class:`~host.errors.UserError` naming the folder and the reason.

    rec = read_run(Path("runs/20261216T190039-P4"))
    rec.column("measured_e_rad")      # (N,) float, NaN where the cell is empty
    rec.state                         # (N,) board state names, "" before the first TELEMETRY
    rec.truth                         # (t_s (M,), theta_rad (M, 2)) or None
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from host.errors import UserError

# Columns that are text (the board state name), not numbers.
_TEXT_COLUMNS = ("state",)
TRUTH_COLUMNS = ("t_host_s", "theta_s_rad", "theta_e_rad")


@dataclass(frozen=True)
class RunRecord:
    """One run folder, read whole."""

    folder: Path
    meta: dict[str, Any]  # run.json
    header: tuple[str, ...]  # the CSV's own header (the columns of the version that wrote it)
    cells: tuple[tuple[str, ...], ...]  # the rows as written, cell by cell
    cut_rows: int  # a half-written last row dropped (0 or 1)
    truth: tuple[np.ndarray, np.ndarray] | None  # (t_host_s (M,), theta_rad (M, 2))

    def __len__(self) -> int:
        return len(self.cells)

    def has(self, name: str) -> bool:
        return name in self.header

    def text(self, name: str) -> list[str]:
        i = self.header.index(name)
        return [r[i] for r in self.cells]

    def column(self, name: str) -> np.ndarray:
        """A numeric column; an empty cell (no telemetry yet, an invalid sample) is NaN."""
        i = self.header.index(name)
        return np.array([_number(r[i], name, self.folder) for r in self.cells], dtype=float)

    @property
    def t_s(self) -> np.ndarray:
        return self.column("t_host_s")

    @property
    def state(self) -> list[str]:
        return self.text("state") if self.has("state") else [""] * len(self)

    @property
    def faults(self) -> np.ndarray:
        """The sticky fault bits per row (0 where no TELEMETRY had come yet)."""
        f = self.column("faults") if self.has("faults") else np.zeros(len(self))
        return np.where(np.isfinite(f), f, 0).astype(np.int64)

    @property
    def finished(self) -> bool:
        return self.meta.get("exit_reason", "running") != "running"


def _number(text: str, name: str, folder: Path) -> float:
    if text == "":
        return math.nan
    try:
        return float(text)
    except ValueError:
        raise UserError(f"{folder}: not a run log (column {name} holds {text!r})") from None


def _read_meta(folder: Path) -> dict[str, Any]:
    path = folder / "run.json"
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise UserError(f"{folder}: not a run folder (no run.json)") from None
    except OSError as exc:
        raise UserError(f"{folder}: cannot read run.json ({exc.strerror or exc})") from None
    except ValueError as exc:
        raise UserError(f"{folder}: run.json is not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise UserError(f"{folder}: run.json does not describe a run")
    return meta


def read_rows(folder: Path) -> tuple[tuple[str, ...], list[tuple[str, ...]], int]:
    """``telemetry.csv`` alone: (header, rows, cut rows); UserError if it is not a run log."""
    path = folder / "telemetry.csv"
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise UserError(f"{folder}: not a run folder (no telemetry.csv)") from None
    except OSError as exc:
        raise UserError(f"{folder}: cannot read telemetry.csv ({exc.strerror or exc})") from None
    lines = text.splitlines(keepends=True)
    cut = 0
    if len(lines) > 1 and not lines[-1].endswith("\n"):
        lines.pop()  # the writer was stopped inside this row
        cut = 1
    rows = list(csv.reader(io.StringIO("".join(lines))))
    if not rows:
        raise UserError(f"{folder}: telemetry.csv is empty (no header)")
    header = tuple(rows[0])
    missing = [c for c in ("t_host_s", "setpoint_s_rad", "setpoint_e_rad") if c not in header]
    if missing:
        raise UserError(
            f"{folder}: telemetry.csv is not a run log (no column {', '.join(missing)})"
        )
    body = [tuple(r) for r in rows[1:] if r]
    if body and len(body[-1]) < len(header):
        body.pop()  # a last row cut short at a cell boundary
        cut = 1
    for n, r in enumerate(body, start=2):
        if len(r) != len(header):
            raise UserError(
                f"{folder}: telemetry.csv line {n} has {len(r)} cells, expected {len(header)}"
            )
    return header, body, cut


def read_truth(folder: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """The campaign's ``truth.csv`` (simulation: the true arm on the log's clock), if any."""
    path = folder / "truth.csv"
    if not path.exists():
        return None
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
        if not rows or tuple(rows[0][:3]) != TRUTH_COLUMNS:
            raise ValueError(f"expected the header {','.join(TRUTH_COLUMNS)}")
        data = np.array([[float(c) for c in r[:3]] for r in rows[1:] if len(r) >= 3])
    except (OSError, ValueError) as exc:
        raise UserError(f"{folder}: truth.csv is not readable ({exc})") from None
    if data.size == 0:
        return None
    return data[:, 0], data[:, 1:3]


def read_run(folder: str | Path) -> RunRecord:
    """Read a run folder; a folder that is not a run is one clear :class:`UserError`."""
    folder = Path(folder)
    if not folder.exists():
        raise UserError(f"{folder}: no such folder")
    if not folder.is_dir():
        raise UserError(f"{folder}: is a file; give the run's folder (telemetry.csv, run.json)")
    if (folder / "metrics.json").exists() and (folder / "runs").is_dir():
        example = next(iter(sorted((folder / "runs").glob("*/*/rep*"))), None)
        hint = f", e.g. {example}" if example else ""
        raise UserError(f"{folder}: is a campaign folder; give one of its runs{hint}")
    header, body, cut = read_rows(folder)
    meta = _read_meta(folder)
    if not body:
        raise UserError(f"{folder}: the run log has no rows (the run ended before its first tick)")
    return RunRecord(folder, meta, header, tuple(body), cut, read_truth(folder))


def is_run_folder(folder: Path) -> bool:
    return (folder / "telemetry.csv").is_file() and (folder / "run.json").is_file()
