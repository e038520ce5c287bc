"""The fault table: a row per fault over its repetitions, the rows every run adds; MD and JSON."""

from __future__ import annotations

import statistics
from dataclasses import dataclass
from typing import Any

from host.faultsuite.records import HELLO_BOUND_MS, QUIET_S, SCHED_ALLOWANCE_MS, Rep


@dataclass(kw_only=True)
class Row:
    key: str
    what: str
    bound: str
    reps: list[Rep]

    @property
    def ok(self) -> bool:
        return all(r.ok for r in self.reps)

    def figures(self) -> list[float]:
        return [r.figure_ms for r in self.reps if r.figure_ms is not None]

    def as_dict(self) -> dict[str, Any]:
        figs = self.figures()
        return {
            "key": self.key,
            "fault": self.what,
            "figure_median_ms": statistics.median(figs) if figs else None,
            "figure_worst_ms": max(figs) if figs else None,
            "bound": self.bound,
            "verdict": "pass" if self.ok else "fail",
            "repetitions": [
                {
                    "figure_ms": r.figure_ms,
                    "pass": r.ok,
                    "host_exit": r.host_exit,
                    "host_reason": r.host_reason,
                    "rows_lost": r.rows_lost,
                    "hello_ms": r.hello_ms,
                    "notes": r.notes,
                }
                for r in self.reps
            ],
        }


@dataclass
class Report:
    rows: list[Row]
    quick: bool
    elapsed_s: float
    reps: int = 1  # repetitions of each fault (the every-run rows have one per run)

    @property
    def ok(self) -> bool:
        return all(r.ok for r in self.rows)

    def as_dict(self) -> dict[str, Any]:
        return {
            "quick": self.quick,
            "reps": self.reps,
            "elapsed_s": round(self.elapsed_s, 1),
            "passed": sum(r.ok for r in self.rows),
            "failed": sum(not r.ok for r in self.rows),
            "rows": [r.as_dict() for r in self.rows],
        }

    @property
    def markdown(self) -> str:
        out = [
            "# Fault table",
            "",
            "Measured on the emulated board from its own trace (`softwear faults%s`); "
            "figures in ms, median / worst over %d repetition(s); %.0f s."
            % (
                " --quick" if self.quick else "",
                self.reps,
                self.elapsed_s,
            ),
            "",
            "| fault | figure (median / worst) | bound | verdict | host exit | detail |",
            "|---|---|---|---|---|---|",
        ]
        for row in self.rows:
            d = row.as_dict()
            fig = (
                "%.1f / %.1f" % (d["figure_median_ms"], d["figure_worst_ms"])
                if d["figure_median_ms"] is not None
                else "-"
            )
            exits = ",".join(
                sorted({str(r.host_exit) for r in row.reps if r.host_exit is not None})
            )
            notes = "; ".join(sorted({n for r in row.reps for n in r.notes}))[:200]
            out.append(
                "| %s | %s | %s | %s | %s | %s |"
                % (row.what, fig, row.bound, d["verdict"], exits or "-", notes.replace("|", "/"))
            )
        out += [
            "",
            "Figures: time from the last valid frame (IMU faults: the last valid sample) to "
            "every pump off and vent open; for ride-through rows the longest gap between "
            "accepted STREAMs; for refusals the time to the ERROR; for junk the oldest data "
            "the board acted on (the host's round trip while STREAMING); offline rows: HELLO "
            "time or decode time. Every row also requires: both chambers never inflating, "
            "HELLO answered within %.0f ms of a quiet line, the host's exit status agreeing "
            "with the board, no row lost. Safe bounds include %.0f ms for the emulator's "
            "scheduling." % (HELLO_BOUND_MS, SCHED_ALLOWANCE_MS),
            "",
        ]
        return "\n".join(out)


def across_runs(reps: list[Rep]) -> list[Row]:
    """The rules every run must keep, as rows of their own: one repetition per run."""
    both = []
    hello = []
    for r in reps:
        spans = r.both_chambers
        note = ["%d overlap(s), longest %.3f ms" % (len(spans), 1000 * max(spans))] if spans else []
        both.append(Rep(figure_ms=1000 * max(spans, default=0.0), ok=not spans, notes=note))
        if r.hello_checked:
            ms = r.hello_ms
            ok = ms is not None and ms <= HELLO_BOUND_MS
            hello.append(
                Rep(
                    figure_ms=ms,
                    ok=ok,
                    notes=[]
                    if ok
                    else ["HELLO %s" % ("unanswered" if ms is None else "%.0f ms" % ms)],
                )
            )
    return [
        Row(
            key="both_chambers",
            what="both chambers of a bidirectional actuator inflating (every run)",
            bound="never",
            reps=both,
        ),
        Row(
            key="hello_after_quiet",
            what="HELLO %.0f ms after the line goes quiet (every run)" % (1000 * QUIET_S),
            bound="reply <= %.0f ms" % HELLO_BOUND_MS,
            reps=hello,
        ),
    ]
