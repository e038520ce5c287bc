"""The verdict on one repetition, from the board's trace and the host's log: a judge per kind."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from host.faultsuite.outputs import OutputTrace
from host.faultsuite.processes import log_rows
from host.faultsuite.records import HELLO_BOUND_MS, SCHED_ALLOWANCE_MS, Fault, Kind, Rep
from host.rig import Rig


def _reason(meta: dict[str, Any], folder: Path) -> str:
    if meta.get("exit_reason"):
        return str(meta["exit_reason"])
    try:
        lines = (folder.parent.parent / "host.err").read_text(errors="replace").splitlines()
    except OSError:
        return ""
    runs = [ln for ln in lines if ln.startswith("run:")]
    return runs[-1][5:] if runs else (lines[-1] if lines else "")


def _loss_time(fault: Fault, trace: OutputTrace, t_fault: float, streams: list[float]) -> float:
    """When valid data stopped reaching the board (trace time)."""
    if fault.imu_hold or fault.sample_loss:
        return t_fault  # the proxy passed the last valid sample then
    if fault.refused:
        errors = [
            float(r["t_s"]) for r in trace.frames("tx", "ERROR") if float(r["t_s"]) >= t_fault
        ]
        before = [t for t in streams if t < errors[0]] if errors else []
        return before[-2] if len(before) >= 2 else t_fault  # the last is the first refused one
    # frames already on their way when the fault struck still arrive, then a gap
    after = [t for t in streams if t >= t_fault - 0.02]
    for a, b in zip(after, after[1:] + [math.inf], strict=False):
        if b - a > 0.05:
            return a
    return t_fault


# What a killed host's run.json must hold from the start, to line it up with the trace.
_IDENTITY = ("t0_monotonic", "trajectory_start_s", "board", "rig", "software_version")


@dataclass
class Evidence:
    """What one repetition left, as every judge reads it (times on the trace's clock, s)."""

    fault: Fault
    trace: OutputTrace
    rig: Rig
    t_fault: float  # when the fault was injected
    bound_ms: float  # the fault's bound (Fault.bound_ms)
    streams: list[float]  # each STREAM the board received
    t_loss: float  # when the data was lost (the safe bound counts from here)
    faulted: bool  # the board faulted while the host still streamed
    rows: list[dict[str, str]]  # the host's log
    meta: dict[str, Any]  # its run.json
    seqs: set[int]  # the STREAM seqs the log holds


@dataclass
class Verdict:
    """A judge's findings: pass unless a note says why not; the fault's figure."""

    figure_ms: float | None = None
    ok: bool = True
    notes: list[str] = field(default_factory=list)

    def fail(self, note: str) -> None:
        self.ok = False
        self.notes.append(note)


def _judge_safe(e: Evidence, v: Verdict, limit_ms: float | None = None) -> None:
    """Safe within the bound (``limit_ms``: a tighter one) from the loss, and safe after."""
    t_safe = e.trace.first_safe_after(e.t_loss)
    if t_safe is None:
        v.fail("never safe")
    else:
        v.figure_ms = 1000 * (t_safe - e.t_loss)
        limit = e.bound_ms if limit_ms is None else limit_ms
        if v.figure_ms > limit + SCHED_ALLOWANCE_MS:
            v.fail("safe %.1f ms after the loss" % v.figure_ms)
    late = e.trace.closed_pump_after(e.t_loss + e.bound_ms / 1000)
    if late is not None:
        v.fail("a pump on with its vent closed %.0f ms past the bound" % (1000 * late))


def _judge_reset(e: Evidence, v: Verdict) -> None:
    """Safe at once from the reset itself (the emulator's fault hook marks it)."""
    resets = [float(r["t_s"]) for r in e.trace.events("fault_hook") if "reset" in r["detail"]]
    e.t_loss = resets[0] if resets else e.t_fault
    _judge_safe(e, v, limit_ms=0.0)


def _stream_gap_ms(e: Evidence) -> float | None:
    """The longest gap between STREAMs from the fault to the host's DISARM, ms."""
    host_end = [float(r["t_s"]) for r in e.trace.frames("rx", "DISARM")]
    t_end = host_end[0] if host_end else e.trace.end
    after = [t for t in e.streams if e.t_fault - 0.05 <= t <= t_end]
    gaps = [b - a for a, b in zip(after, after[1:], strict=False)]
    return 1000 * max(gaps) if gaps else None


def _judge_ride(e: Evidence, v: Verdict) -> None:
    """STREAMING throughout, the STREAMs never further apart than the bound allows."""
    v.figure_ms = _stream_gap_ms(e)
    tick_ms = 1000 / e.rig.control.loop_hz
    if e.faulted or v.figure_ms is None or v.figure_ms >= e.bound_ms - tick_ms:
        v.fail("left STREAMING" if e.faulted else "gap %.0f ms" % (v.figure_ms or 0))


def _judge_refuse(e: Evidence, v: Verdict) -> None:
    """Riding through, with an ERROR reply: its delay is the figure."""
    _judge_ride(e, v)
    errors = [r for r in e.trace.frames("tx", "ERROR") if float(r["t_s"]) >= e.t_fault]
    if not errors:
        v.fail("no ERROR reply")
    else:
        v.figure_ms = 1000 * (float(errors[0]["t_s"]) - e.t_fault)


def _judge_fresh(e: Evidence, v: Verdict) -> None:
    """The oldest data the board acted on after the fault (the log's round trips), ms."""
    streaming = [r for r in e.rows if r.get("rtt_ms") and r.get("state") == "STREAMING"]
    rtts = [float(r["rtt_ms"]) for r in streaming if float(r["t_host_s"]) > 0]
    t_run0 = float(e.meta.get("t0_monotonic", 0.0)) - e.trace.t0
    late_rows = [
        float(r["rtt_ms"]) for r in streaming if t_run0 + float(r["t_host_s"]) >= e.t_fault
    ]
    v.figure_ms = max(late_rows) if late_rows else (max(rtts) if rtts else None)
    if v.figure_ms is not None and v.figure_ms > e.bound_ms - 1000 / e.rig.control.loop_hz:
        v.fail("acted on data %.0f ms old" % v.figure_ms)


JUDGES: dict[Kind, Callable[[Evidence, Verdict], None]] = {
    Kind.SAFE: _judge_safe,
    Kind.RESET: _judge_reset,
    Kind.RIDE: _judge_ride,
    Kind.REFUSE: _judge_refuse,
    Kind.FRESH: _judge_fresh,
}


def _judge_host(e: Evidence, v: Verdict, host_exit: int | None, folder: Path) -> tuple[str, int]:
    """What every run's host must have done: no row lost, its sidecar, its exit.

    Returns why the host ended and how many of the board's STREAMs its log lacks."""
    board_seqs = {int(r["seq"]) for r in e.trace.frames("rx", "STREAM") if r["seq"]}
    lost = len(board_seqs - e.seqs)
    if lost:
        v.fail("%d rows lost" % lost)
    if host_exit is not None and host_exit < 0:  # killed by a signal: no sidecar to finish;
        missing = [k for k in _IDENTITY if k not in e.meta]  # what names the run is there
        if missing:
            v.fail("run.json of the killed host lacks %s" % ", ".join(missing))
    elif e.meta.get("exit_reason") in (None, "running") or "rows" not in e.meta:
        v.fail("run.json incomplete (exit_reason %r)" % e.meta.get("exit_reason"))
    reason = _reason(e.meta, folder)
    err = (folder.parent.parent / "host.err").read_text(errors="replace")
    if "Traceback" in err:
        reason = err.strip().splitlines()[-1][:120]
        v.fail("the host crashed: %s" % reason)
    if e.faulted and host_exit == 0:
        v.fail("the board went safe but the host exited 0 (%s)" % reason)
    if not e.faulted and e.fault.kind in (Kind.RIDE, Kind.REFUSE) and host_exit != 0:
        v.fail("the board rode through but the host exited %s" % host_exit)
    if e.fault.kind is Kind.RESET and host_exit == 0:
        v.fail("host exited 0 after a board reset")
    return reason, lost


def judge(
    fault: Fault,
    trace: OutputTrace,
    t_fault_mono: float,
    host_exit: int | None,
    folder: Path,
    hello_ms: float | None,
    rig: Rig,
) -> Rep:
    """The verdict of one repetition, from the trace first and the host's log second."""
    t_fault = trace.at(t_fault_mono)
    streams = [float(r["t_s"]) for r in trace.frames("rx", "STREAM")]
    disarms = [float(r["t_s"]) for r in trace.frames("rx", "DISARM") if float(r["t_s"]) > t_fault]
    t_disarm = disarms[0] if disarms else math.inf
    # control must go on while the host streams; a fault after its last STREAM (a late
    # DISARM) is the run's end, noted but not the fault's doing
    last_stream = max(streams, default=t_fault)
    faulted = "FAULT" in trace.states_between(t_fault, min(t_disarm, last_stream + 0.05))
    seqs, meta, rows = log_rows(folder)
    e = Evidence(
        fault=fault,
        trace=trace,
        rig=rig,
        t_fault=t_fault,
        bound_ms=fault.bound_ms(rig),
        streams=streams,
        t_loss=_loss_time(fault, trace, t_fault, streams),
        faulted=faulted,
        rows=rows,
        meta=meta,
        seqs=seqs,
    )
    v = Verdict()
    if not faulted and "FAULT" in trace.states_between(t_fault, t_disarm):
        v.notes.append(
            "the board faulted STALE after the last STREAM, before a DISARM %.0f ms later"
            % (1000 * (t_disarm - last_stream) if disarms else -1)
        )
    JUDGES[fault.kind](e, v)
    reason, lost = _judge_host(e, v, host_exit, folder)
    if hello_ms is None or hello_ms > HELLO_BOUND_MS:
        v.fail("HELLO %s" % ("unanswered" if hello_ms is None else "%.0f ms" % hello_ms))
    ticks = sorted(float(r["t_host_s"]) for r in rows if r.get("t_host_s"))
    stall = 1000 * max((b - a for a, b in zip(ticks, ticks[1:], strict=False)), default=0.0)
    return Rep(
        figure_ms=v.figure_ms,
        ok=v.ok,
        notes=v.notes,
        host_exit=host_exit,
        host_reason=reason,
        rows_lost=lost,
        hello_ms=hello_ms,
        hello_checked=True,
        host_stall_ms=stall,
        both_chambers=trace.both_chambers(),
    )
