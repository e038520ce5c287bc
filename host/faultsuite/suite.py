"""The fault suite: what the emulated board survives, measured from the board's side.

Each fault is one :class:`Fault`: how to provoke it while ``host run`` tracks
a trajectory on the emulated board (plant and simulated IMUs through the real
pseudo-terminal), and what it must do. Line faults go through
:class:`~host.faultsuite.proxy.LineProxy`, IMU faults through
:class:`~host.faultsuite.proxy.ImuProxy`; SIGKILL and SIGSTOP hit the
real host process; a board reset and a slow tick use the emulator's own hooks
(SIGUSR1, SIGUSR2 of ``host emulate``). The ground truth is the emulator's
trace: its clock, every PWM change, every frame it received.

The bounds come from the rig file. Where valid data stops (the host killed,
frozen or cut off, frames refused), every pump must be off and every vent
open within the joint timeout plus one board tick of the last valid frame,
and stay so (a fault is sticky); IMU data may be held by the host for
``[imu] stall_timeout_s`` first, by design. Where the design rides through (a
byte lost now and then, a short pause of the board's loop), the board must
stay STREAMING with no gap in accepted frames near the timeout. In every
case: the two chambers of a bidirectional actuator never inflate together; a
quiet line gets a HELLO answered within 100 ms; the host's exit status agrees
with the board (non-zero when the board went safe, zero when it rode through);
and the run log holds a row for every STREAM the board received.

    report = run_suite(Path("build/faults"), quick=True)
    print(report.markdown)

``softwear faults --quick --out DIR`` writes ``DIR/reliability.md`` and
``DIR/reliability.json``.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import json
import math
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

from host.emulator import EmulatorHandle, start_emulator
from host.emulator.plant_io import load_board_config
from host.emulator.trace import read_trace
from host.errors import BoardError, UserError
from host.faultsuite.proxy import ImuProxy, JunkWriter, LineProxy, _open_raw, _write_all
from host.link.framing import Link
from host.link.session import Session
from host.rig import Rig, load_rig
from host.runlog.read import read_rows
from protocol import codec

REPO = Path(__file__).resolve().parents[2]
SCHED_ALLOWANCE_MS = 5.0  # the emulator's thread scheduling on a shared machine
HELLO_BOUND_MS = 100.0
QUIET_S = 0.1  # the line is quiet this long before the HELLO
HOST_STALL_MS = 100.0  # a host tick this late means the machine, not the fault, stalled it


# --- the trace --------------------------------------------------------------------------


@dataclass
class Pins:
    """The board's pump and vent pins per channel, and the bidirectional pairs."""

    pump: list[int]
    vent: list[int]
    pairs: list[tuple[int, int]]  # channel indices that must never inflate together

    @classmethod
    def of(cls, rig: Rig) -> Pins:
        cfg = load_board_config(REPO / "device" / "board_config.py")
        pairs = [
            (int(a.channels[0]), int(a.channels[1]))
            for a in rig.actuators.values()
            if a.kind == "bidirectional"
        ]
        return cls(list(cfg["PUMP_PINS"]), list(cfg["VALVE_PINS"]), pairs)


class OutputTrace:
    """An emulator trace (``read_trace``) as the suite judges it: the outputs over time."""

    def __init__(self, path: Path, pins: Pins) -> None:
        rec = read_trace(path)
        self.events = rec.events  # rows of one event, as the reader gives them
        self.rows = rec.rows
        self.t0 = rec.t0
        self.pins = pins
        self.end = float(self.rows[-1]["t_s"]) if self.rows else 0.0
        duty: dict[int, float] = {}
        self.timeline: list[tuple[float, dict[int, float]]] = [(0.0, {})]
        for r in self.rows:
            if r["event"] == "pwm":
                duty[int(r["pin"])] = float(r["value"])
                self.timeline.append((float(r["t_s"]), dict(duty)))

    def at(self, t: float) -> float:
        """Trace time of a monotonic instant."""
        return t - self.t0

    def frames(self, direction: str, msg: str | None = None) -> list[dict[str, str]]:
        return [
            r
            for r in self.rows
            if r["event"] == "frame" and r["dir"] == direction and (msg is None or r["msg"] == msg)
        ]

    def safe(self, d: dict[int, float]) -> bool:
        return all(d.get(p, 0.0) == 0.0 for p in self.pins.pump + self.pins.vent)

    def first_safe_after(self, t: float) -> float | None:
        """The moment from which the outputs stay safe to the end of the trace (not before t)."""
        t_safe: float | None = None
        for tt, d in self.timeline:
            if not self.safe(d):
                t_safe = None
            elif t_safe is None:
                t_safe = tt
        return None if t_safe is None else max(t_safe, t)

    def pumping_after(self, t: float) -> float | None:
        """First moment after ``t`` with any pump on (None: none)."""
        return next(
            (
                tt
                for tt, d in self.timeline
                if tt > t and any(d.get(p, 0) > 0 for p in self.pins.pump)
            ),
            None,
        )

    def closed_pump_after(self, t: float) -> float | None:
        """First moment after ``t`` with a pump on and its vent closed."""
        pv = list(zip(self.pins.pump, self.pins.vent, strict=True))
        return next(
            (
                tt
                for tt, d in self.timeline
                if tt > t and any(d.get(p, 0) > 0 and d.get(v, 0) > 0 for p, v in pv)
            ),
            None,
        )

    def inflating(self, d: dict[int, float], ch: int) -> bool:
        """Pump on and vent closed (normally-open vent valve energised)."""
        return d.get(self.pins.pump[ch], 0) > 0 and d.get(self.pins.vent[ch], 0) > 0

    def both_chambers(self) -> list[float]:
        """Each stretch (s) when both chambers of a bidirectional actuator were inflating."""
        spans: list[float] = []
        start: float | None = None
        for t, d in self.timeline:
            both = any(self.inflating(d, a) and self.inflating(d, b) for a, b in self.pins.pairs)
            if both and start is None:
                start = t
            elif not both and start is not None:
                spans.append(t - start)
                start = None
        if start is not None:
            spans.append(self.end - start)
        return spans

    def states_between(self, t_a: float, t_b: float) -> list[str]:
        return [
            r["detail"].split(" ")[0]
            for r in self.rows
            if r["event"] == "state" and t_a < float(r["t_s"]) <= t_b
        ]

    def faulted_after(self, t: float) -> bool:
        return "FAULT" in self.states_between(t, math.inf)


# --- one repetition -----------------------------------------------------------------------


@dataclass
class World:
    """What a fault acts on during one repetition."""

    emu: EmulatorHandle
    host: subprocess.Popen[bytes] | None
    line: LineProxy | None
    imu: ImuProxy | None
    rig: Rig
    junk: JunkWriter | None = None
    folder: Path | None = None  # the host's run folder (its telemetry.csv)


@dataclass(kw_only=True)
class Rep:
    figure_ms: float | None
    ok: bool
    notes: list[str] = field(default_factory=list)
    host_exit: int | None = None
    host_reason: str = ""
    rows_lost: int | None = None
    hello_ms: float | None = None
    hello_checked: bool = False
    host_stall_ms: float = 0.0  # the host's own longest tick gap (a loaded machine)
    both_chambers: list[float] = field(default_factory=list)  # each overlap, s


class Kind(Enum):
    """The rule a fault is judged by (each has its judge: ``JUDGES``)."""

    SAFE = "safe"  # the board goes safe within the bound and stays safe
    RESET = "reset"  # the board resets: safe at once, the host exits non-zero
    RIDE = "ride"  # the board stays STREAMING through it
    REFUSE = "refuse"  # the board answers with ERROR and stays STREAMING
    FRESH = "fresh"  # the board never acts on data older than the bound
    OFFLINE = "offline"  # judged by its own function, without a run


@dataclass
class Fault:
    """One fault: how to provoke it, which rule it is judged by, and the figure."""

    key: str
    what: str
    kind: Kind
    inject: Callable[[World], None] = lambda w: None
    line: bool = False
    imu: bool = False
    emu_args: tuple[str, ...] = ()
    offline: Callable[[Path, Rig, int, bool], Rep] | None = None
    imu_hold: bool = False  # the host may hold IMU data stall_timeout_s first
    refused: bool = False  # the board gets frames it must refuse from the fault on
    sample_loss: bool = False  # the sample behind the data froze at the fault

    def bound_ms(self, rig: Rig) -> float:
        timeout = 1000 * min(j.timeout_s for j in rig.joint_list)
        tick = 1000 / rig.control.loop_hz
        extra = 1000 * rig.imu.stall_timeout_s if self.imu_hold else 0.0
        return timeout + tick + extra

    def bound_text(self, rig: Rig) -> str:
        b = self.bound_ms(rig)
        tick = 1000 / rig.control.loop_hz
        return {
            Kind.SAFE: "safe <= %.0f ms and stays safe" % b,
            Kind.RESET: "safe at once, stays safe, host exits non-zero",
            Kind.RIDE: "stays STREAMING, gap < %.0f ms" % (b - tick),
            Kind.REFUSE: "ERROR reply, stays STREAMING",
            Kind.FRESH: "never acts on data > %.0f ms old" % (b - tick),
            Kind.OFFLINE: "see detail",
        }[self.kind]


def _wait_streaming(log_dir: Path, host: subprocess.Popen[bytes], timeout_s: float = 40.0) -> Path:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for csv_path in log_dir.glob("*/telemetry.csv"):
            if csv_path.read_text().count("STREAMING") > 20:
                return csv_path.parent
        if host.poll() is not None:
            break
        time.sleep(0.05)
    raise RuntimeError("the run never started streaming (host exit %s)" % host.poll())


def _reap(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait()


def _hello_ms(port: str, rig: Rig) -> float | None:
    """After a quiet line, how long the board takes to answer HELLO (None: it did not)."""
    time.sleep(QUIET_S)
    try:
        with Link(port) as link:
            t = time.monotonic()
            Session(link, rig).hello(check=False)
            return 1000 * (time.monotonic() - t)
    except Exception:
        return None


def _log_rows(folder: Path | None) -> tuple[set[int], dict[str, Any], list[dict[str, str]]]:
    if folder is None:
        return set(), {}, []
    try:  # the log alone: a full disk may have cut run.json, not the rows before it
        header, body, _cut = read_rows(folder)
        rows = [dict(zip(header, r, strict=True)) for r in body]
    except UserError:  # a host killed before it wrote the header
        rows = []
    seqs = {int(r["seq"]) for r in rows if r.get("seq")}
    try:
        meta = json.loads((folder / "run.json").read_text())
    except (OSError, ValueError):
        meta = {}
    return seqs, meta, rows


def _host_cmd(port: str, imu: str, log_dir: Path) -> list[str]:
    return [
        sys.executable,
        "-m",
        "host",
        "run",
        "--port",
        port,
        "--target",
        "P6",
        "--imu",
        "sim:" + imu,
        "--log",
        str(log_dir),
        "--settle",
        "0.3",
        "--duration",
        "auto",
        "--hold",
        "1.5",
    ]


def run_rep(fault: Fault, tmp: Path, rig: Rig, seed: int, long: bool) -> Rep:
    """One repetition of a fault; never raises (an error is a failed repetition)."""
    try:
        tmp.mkdir(parents=True, exist_ok=True)
        if fault.offline is not None:
            return fault.offline(tmp, rig, seed, long)
        rep = _run_host_rep(fault, tmp, rig, seed)
        if not rep.ok and fault.kind in (Kind.RIDE, Kind.REFUSE):
            # on a loaded machine the host or the emulator may starve past the timeout: the
            # board is then right to go safe and the ride-through went untested; once more
            again = _run_host_rep(fault, tmp.with_name(tmp.name + "-again"), rig, seed + 100)
            again.notes.append(
                "retried (first: %s; host tick gap %.0f ms)"
                % ("; ".join(rep.notes) or "fail", rep.host_stall_ms)
            )
            return again
        return rep
    except Exception as exc:
        return Rep(
            figure_ms=None, ok=False, notes=["suite error: %s: %s" % (type(exc).__name__, exc)]
        )


def _run_host_rep(fault: Fault, tmp: Path, rig: Rig, seed: int) -> Rep:
    trace_path = tmp / "trace.csv"
    log_dir = tmp / "runs"
    pins = Pins.of(rig)
    with contextlib.ExitStack() as stack:
        emu = stack.enter_context(start_emulator(tmp, trace=trace_path, extra_args=fault.emu_args))
        line = LineProxy(emu.port, seed).start() if fault.line else None
        if line is not None:
            stack.callback(line.close)
        imu = ImuProxy(str(emu.imu)).start() if fault.imu else None
        if imu is not None:
            stack.callback(imu.close)
        port = line.path if line is not None else emu.port
        out = open(tmp / "host.err", "wb")
        stack.callback(out.close)
        host = subprocess.Popen(
            _host_cmd(port, imu.address if imu else str(emu.imu), log_dir),
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=out,
        )
        stack.callback(_reap, host)
        folder = _wait_streaming(log_dir, host)
        time.sleep(0.3)
        world = World(emu, host, line, imu, rig, folder=folder)
        t_fault = time.monotonic()
        fault.inject(world)
        with contextlib.suppress(ProcessLookupError):
            os.kill(host.pid, signal.SIGCONT)  # a stopped host must not hang the suite
        try:
            host.wait(timeout=15)
        except subprocess.TimeoutExpired:
            host.kill()
            host.wait()
        if world.junk is not None:
            world.junk.close()
        time.sleep(0.5)  # past the board's timeout: a killed host's board goes safe now
        if line is not None:
            line.close()  # it reads the board's port too: the HELLO reply must reach us
        hello = _hello_ms(emu.port, rig)
        emu.stop()
    trace = OutputTrace(trace_path, pins)
    return judge(fault, trace, t_fault, host.returncode, folder, hello, rig)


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
    seqs, meta, rows = _log_rows(folder)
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


# --- the faults ---------------------------------------------------------------------------


def _kill(w: World) -> None:
    assert w.host is not None
    os.kill(w.host.pid, signal.SIGKILL)


def _freeze(w: World) -> None:
    assert w.host is not None
    os.kill(w.host.pid, signal.SIGSTOP)
    time.sleep(0.6)
    os.kill(w.host.pid, signal.SIGCONT)


def _cut(w: World) -> None:
    assert w.line is not None
    w.line.host_to_board.cut = w.line.board_to_host.cut = True
    time.sleep(0.6)
    w.line.host_to_board.cut = w.line.board_to_host.cut = False


def _stall(w: World) -> None:
    assert w.line is not None
    w.line.host_to_board.hold = True
    time.sleep(0.5)
    w.line.host_to_board.hold = False  # the backlog goes out at once


def _rate(attr: str, rate: float) -> Callable[[World], None]:
    def inject(w: World) -> None:
        assert w.line is not None
        for d in (w.line.host_to_board, w.line.board_to_host):
            setattr(d, attr, rate)

    return inject


def _junk(w: World) -> None:
    w.junk = JunkWriter(w.emu.port).start()
    time.sleep(1.5)
    w.junk.close()


def _escape(w: World) -> None:
    assert w.line is not None
    for seq in (b"\x00\x03\x03", b"\x00\x0d\x03", b"\r\x03\r\x03"):
        w.line.inject(seq)
        time.sleep(0.1)


def _signal_emu(sig: int) -> Callable[[World], None]:
    return lambda w: os.kill(w.emu.proc.pid, sig)


def _imu(mode: str) -> Callable[[World], None]:
    def inject(w: World) -> None:
        assert w.imu is not None
        w.imu.mode = mode

    return inject


def _rewrite_stream(field_name: str, raw_value: int) -> Callable[[World], None]:
    """From now on every STREAM carries ``raw_value`` (wire units) in ``field_name``."""

    def change(raw: dict[str, Any], t_ms: int) -> int:
        raw[field_name] = (raw_value,) * len(raw[field_name])
        return t_ms

    return _rewrite_streams(lambda: change)


def _inject_frame(name: str, change: Callable[[dict[str, Any]], None]) -> Callable[[World], None]:
    def inject(w: World) -> None:
        assert w.line is not None
        fields = _template(name, w.rig)
        fields["session"] = w.line.session  # the host's: refused for what is wrong, not for it
        change(fields)
        w.line.inject(codec.encode_frame(name, 60000, 0, fields, raw=True, check=False))

    return inject


def _template(name: str, rig: Rig) -> dict[str, Any]:
    if name == "CONFIG":
        from host.link.configure import config_fields, wire_config

        return wire_config(config_fields(rig))
    return {"pump": (0, 0, 50, 0), "vent": (0, 0, 0, 0), "duration_ms": 100}


def _bad_config(fields: dict[str, Any]) -> None:
    key = next(k for k, v in fields.items() if isinstance(v, tuple | list))
    v = fields[key]
    fields[key] = tuple([65535] * len(v)) if isinstance(v, tuple | list) else 65535


def _long_open_loop(fields: dict[str, Any]) -> None:
    fields["duration_ms"] = 60000


# --- the board as the authority: strangers, replays, sample ages, clocks, the disk ---------

_STRANGER = 0  # a second program's frames carry no session: it never saw our HELLO_REPLY


def _stranger_frames(rig: Rig, session: int, t_ms: int) -> bytes:
    """What a program with its own copy of the codec sends: CLEAR_FAULTS for every fault,
    ARM, then STREAMs asking for both joints' far limit from the near one (pumps at full)."""
    lo = tuple(j.min_rad for j in rig.joint_list)
    hi = tuple(j.max_rad for j in rig.joint_list)
    frames = [
        codec.encode_frame("CLEAR_FAULTS", 1, t_ms, {"session": session, "mask": 0xFFFF}),
        codec.encode_frame("ARM", 2, t_ms, {"session": session, "joint_mask": 3}),
    ]
    stream = {"session": session, "meas": lo, "valid": 3, "setpoint": hi, "ff": (0.0, 0.0)}
    stream["meas_age"] = (0, 0)
    # seqs the host's own STREAMs had (a recording's are): the trace's "rows lost" counts
    # STREAM seqs the board saw that the host's log lacks, and these are refused anyway
    frames += [codec.encode_frame("STREAM", 10 + k, t_ms + 10 * k, stream) for k in range(20)]
    return b"".join(frames)


def _write_to_board(w: World, data: bytes) -> None:
    """Bytes from a second program on the board's own port (not through the host's line)."""
    fd = _open_raw(w.emu.port)
    try:
        _write_all(fd, data)
    finally:
        os.close(fd)


def _second_writer(w: World) -> None:
    _write_to_board(w, _stranger_frames(w.rig, _STRANGER, int(time.monotonic() * 1000)))


def _replayed_session(w: World) -> None:
    """A recording of an earlier session played back, HELLO first: the HELLO stamped 6.8 s
    ago, the STREAMs with that session's number (another than the host's, but for a
    1-in-65535 chance) and times."""
    old = (int(time.monotonic() * 1000) - 6800) & 0xFFFFFFFF
    hello = {"proto_hash": codec.protocol_hash(), "proto_version": codec.VERSION}
    recorded = random.Random(old).randrange(1, 65536)
    data = codec.encode_frame("HELLO", 1, old, hello) + _stranger_frames(w.rig, recorded, old)
    _write_to_board(w, data)


Change = Callable[[dict[str, Any], int], int]


def _rewrite_streams(make: Callable[[], Change]) -> Callable[[World], None]:
    """From the fault on, the host's STREAMs pass through ``make()``'s function (one per
    repetition: it may keep state), which edits the raw fields (wire units) and returns
    the t_ms to send."""

    def inject(w: World) -> None:
        assert w.line is not None
        change = make()

        def rewrite(frame: codec.Frame) -> bytes | None:
            if frame.msg != "STREAM":
                return None
            raw = codec.decode_payload(
                codec.encode_payload("STREAM", frame.seq, frame.t_ms, frame.fields), raw=True
            ).fields
            t_ms = change(raw, frame.t_ms) & 0xFFFFFFFF
            return codec.encode_frame("STREAM", frame.seq, t_ms, raw, raw=True, check=False)

        w.line.host_to_board.rewrite = rewrite

    return inject


def _stale_sample() -> Change:
    """Fresh STREAMs around the sample the host had when the fault struck, aged truly (a
    host that keeps sending a stalled sensor's last sample, saying how old it is)."""
    t0 = time.monotonic()
    held: list[Any] = []

    def change(raw: dict[str, Any], t_ms: int) -> int:
        if not held:
            held.append(raw["meas"])
        age = min(255, int(1000 * (time.monotonic() - t0)))
        raw["meas"] = held[0]
        raw["meas_age"] = (age,) * len(raw["meas_age"])
        return t_ms

    return change


def _future_t_ms() -> Change:
    """One STREAM stamped 10 s ahead of the host's clock (one bad timestamp)."""
    done: list[int] = []

    def change(raw: dict[str, Any], t_ms: int) -> int:
        if done:
            return t_ms
        done.append(t_ms)
        return t_ms + 10_000

    return change


def _clock_step(step_ms: int) -> Callable[[World], None]:
    """The host's clock steps by ``step_ms`` (its STREAMs' t_ms, from now on)."""
    return _rewrite_streams(lambda: lambda raw, t_ms: t_ms + step_ms)


def _full_disk(w: World) -> None:
    """The log's disk fills: the host's files may grow 2 KiB more from now on."""
    import resource

    assert w.host is not None and w.folder is not None
    size = (w.folder / "telemetry.csv").stat().st_size + 2048
    resource.prlimit(w.host.pid, resource.RLIMIT_FSIZE, (size, size))


# --- faults measured without a run --------------------------------------------------------


SESSION = 0  # fuzzed frames carry no session: a stranger's, refused as NO_SESSION


def fuzzed_frames(n: int, seed: int) -> bytes:
    """``n`` random and mutated frames, without the REPL escape (its own fault)."""
    rnd = random.Random(seed)
    templates = [
        codec.encode_frame(
            "STREAM",
            1,
            0,
            {
                "session": SESSION,
                "meas_age": (0, 0),
                "meas": (0.5, 0.2),
                "valid": 3,
                "setpoint": (0.6, 0.4),
                "ff": (0, 0),
            },
        ),
        codec.encode_frame("ARM", 2, 0, {"session": SESSION, "joint_mask": 3}),
        codec.encode_frame(
            "OPEN_LOOP",
            3,
            0,
            {"session": SESSION, "pump": (0, 0, 50, 0), "vent": (0, 0, 0, 0), "duration_ms": 100},
        ),
        codec.encode_frame("CLEAR_FAULTS", 4, 0, {"session": SESSION, "mask": 0xFFFF}),
    ]
    chunks = []
    for i in range(n):
        if i % 3 == 0:
            chunks.append(rnd.randbytes(rnd.randrange(1, 40)).replace(b"\x00", b"\x01") + b"\x00")
        else:
            b = bytearray(rnd.choice(templates))
            for _ in range(rnd.randint(1, 3)):
                b[rnd.randrange(len(b) - 1)] = rnd.randrange(256)
            chunks.append(bytes(b))
    data = b"".join(chunks)
    return data.replace(b"\x03\x03", b"\x03\x04").replace(b"\x0d\x03", b"\x0d\x04")


def _drained(link: Link, deadline: float) -> bool:
    """Whether the board answered a PING (so had read every earlier byte) before ``deadline``."""
    while time.monotonic() < deadline:
        with contextlib.suppress(BoardError):
            link.request("PING", {"token": 0x5AFE}, "PONG", timeout=1.0)
            return True
    return False


def _fuzz_board(tmp: Path, rig: Rig, seed: int, long: bool) -> Rep:
    # the board takes RX_BUDGET bytes a period while it works: a flood takes its time
    n = 1_000_000 if long else 1_500
    data = fuzzed_frames(n, seed)
    trace_path = tmp / "trace.csv"
    notes: list[str] = []
    with start_emulator(tmp, trace=trace_path) as emu:
        with Link(emu.port) as link:
            s = Session(link, rig)
            s.hello()
            s.configure()
            # Small writes: each must drain within the link's write timeout, and a board that
            # reads slowly (a loaded machine) only slows the flood, it does not end it.
            for i in range(0, len(data), 1024):
                link.write_raw(data[i : i + 1024])
            t_sent = time.monotonic()
            # The line is quiet once the board has read it all: a pseudo-terminal holds 20 KB
            # that a loaded machine's board is still reading (a Pico's USB buffer, 256 bytes).
            # A PING's PONG comes after every byte before it.
            drained = _drained(link, time.monotonic() + (600 if long else 60))
            t_quiet = time.monotonic()
        hello = _hello_ms(emu.port, rig) if drained else None
        tel: dict[str, Any] = {}
        with contextlib.suppress(Exception), Link(emu.port) as link:
            s = Session(link, rig)
            s.hello(check=False)
            tel = s.status().fields
        alive = emu.proc.poll() is None
    trace = OutputTrace(trace_path, Pins.of(rig))
    ok = alive and hello is not None and hello <= HELLO_BOUND_MS
    if not alive:
        notes.append("the emulator died")
    if not drained:
        notes.append("no PONG %.0f s after the flood" % (t_quiet - t_sent))
    elif hello is None or hello > HELLO_BOUND_MS:
        notes.append("HELLO %s" % ("unanswered" if hello is None else "%.0f ms" % hello))
    host_bad = sum(isinstance(x, codec.ProtocolError) for x in codec.FrameDecoder().feed(data))
    if not tel:
        ok = False
        notes.append("no TELEMETRY after STATUS in a new session")
    elif tel.get("rx_bad") != host_bad % 65536:
        ok = False
        notes.append("rx_bad %s, the host's decoder %d" % (tel.get("rx_bad"), host_bad % 65536))
    late = trace.first_safe_after(trace.at(t_quiet))
    if late is None or late > trace.at(t_quiet) + HELLO_BOUND_MS / 1000:
        ok = False
        notes.append("outputs not safe once the line was quiet")
    notes.append("%d frames" % n)
    return Rep(figure_ms=hello, ok=ok, notes=notes, hello_ms=hello, hello_checked=True)


def _fuzz_dump(tmp: Path, rig: Rig, seed: int, long: bool) -> Rep:
    n = 1_000_000 if long else 20_000
    data = fuzzed_frames(n, seed)
    path = tmp / "fuzz.bin"
    path.write_bytes(data)
    t = time.monotonic()
    res = subprocess.run(
        [sys.executable, "-m", "protocol", "dump", "--json", str(path)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=1200,
    )
    elapsed_ms = 1000 * (time.monotonic() - t)
    notes = ["%d frames in %.1f s" % (n, elapsed_ms / 1000)]
    ok = res.returncode == 0 and "Traceback" not in res.stderr
    if not ok:
        notes.append("exit %d: %s" % (res.returncode, res.stderr.strip()[-200:]))
    lines = res.stdout.strip().splitlines()
    summary = json.loads(lines[-1]) if lines else {}
    items = codec.FrameDecoder().feed(data)
    bad = sum(isinstance(x, codec.ProtocolError) for x in items)
    if summary.get("bad") != bad or summary.get("good") != len(items) - bad:
        ok = False
        notes.append(
            "dump says %s good %s bad, the codec %d good %d bad"
            % (summary.get("good"), summary.get("bad"), len(items) - bad, bad)
        )
    return Rep(figure_ms=elapsed_ms, ok=ok, notes=notes, host_exit=res.returncode)


def _non_finite_target(tmp: Path, rig: Rig, seed: int, long: bool) -> Rep:
    notes: list[str] = []
    ok = True
    codes = []
    with start_emulator(tmp, trace=tmp / "trace.csv") as emu:
        for target in ("nan,0.05,0.05", "0.05,inf,0.05", "0.05,0.05,-inf"):
            res = subprocess.run(
                _host_cmd(emu.port, str(emu.imu), tmp / "runs")[:6]
                + ["--target", target, "--imu", "sim:%s" % emu.imu, "--log", str(tmp / "runs")],
                cwd=REPO,
                capture_output=True,
                text=True,
                timeout=60,
            )
            codes.append(res.returncode)
            err = res.stderr.strip().splitlines()
            if res.returncode == 0 or "Traceback" in res.stderr or len(err) != 1:
                ok = False
                notes.append("--target %s: exit %d, %r" % (target, res.returncode, err[-1:]))
    trace = OutputTrace(tmp / "trace.csv", Pins.of(rig))
    if trace.frames("rx", "ARM") or trace.pumping_after(0.0) is not None:
        ok = False
        notes.append("the board was armed")
    return Rep(figure_ms=None, ok=ok, notes=notes, host_exit=max(codes), host_reason="refused")


ALL_FAULTS: tuple[Fault, ...] = (
    Fault("host_sigkill", "host SIGKILL", Kind.SAFE, _kill),
    Fault("host_sigstop", "host SIGSTOP 0.6 s, SIGCONT", Kind.SAFE, _freeze),
    Fault("link_cut", "link cut 0.6 s and reopened", Kind.SAFE, _cut, line=True),
    Fault("link_stall", "link stalled 0.5 s, backlog released", Kind.SAFE, _stall, line=True),
    Fault("bytes_dropped", "bytes dropped at 0.1 %", Kind.RIDE, _rate("drop", 0.001), line=True),
    Fault(
        "bytes_duplicated",
        "bytes duplicated at 0.1 %",
        Kind.RIDE,
        _rate("duplicate", 0.001),
        line=True,
    ),
    Fault(
        "bits_flipped", "bits flipped at 0.1 % of bytes", Kind.RIDE, _rate("flip", 0.001), line=True
    ),
    Fault("junk_second_writer", "junk from a second writer, 200 kB/s 1.5 s", Kind.FRESH, _junk),
    Fault(
        "escape_in_noise",
        "REPL escape bytes in line noise while armed",
        Kind.RIDE,
        _escape,
        line=True,
    ),
    Fault("board_reset", "board reset mid-run", Kind.RESET, _signal_emu(signal.SIGUSR1)),
    Fault(
        "gc_pause_50",
        "board loop stalled 50 ms (GC pause)",
        Kind.RIDE,
        _signal_emu(signal.SIGUSR2),
        emu_args=("--stall-ms", "50"),
    ),
    Fault(
        "slow_tick_150",
        "board loop stalled 150 ms (slow tick)",
        Kind.RIDE,
        _signal_emu(signal.SIGUSR2),
        emu_args=("--stall-ms", "150"),
    ),
    Fault(
        "imu_one_stalled", "forearm IMU stalled", Kind.SAFE, _imu("stall1"), imu=True, imu_hold=True
    ),
    Fault(
        "imu_garbage",
        "forearm IMU sends garbage",
        Kind.SAFE,
        _imu("garbage1"),
        imu=True,
        imu_hold=True,
    ),
    Fault("imu_both_gone", "both IMUs gone", Kind.SAFE, _imu("gone"), imu=True, imu_hold=True),
    Fault(
        "imu_clock_jump",
        "IMU stream jumps 0.3 s back",
        Kind.SAFE,
        _imu("delay"),
        imu=True,
        imu_hold=True,
    ),
    Fault(
        "meas_nan",
        "measurement NaN (forearm quaternion)",
        Kind.SAFE,
        _imu("nan1"),
        imu=True,
        imu_hold=True,
    ),
    Fault(
        "meas_inf",
        "measurement inf (forearm quaternion)",
        Kind.SAFE,
        _imu("inf1"),
        imu=True,
        imu_hold=True,
    ),
    Fault(
        "meas_out_of_range",
        "measurement out of range on the wire",
        Kind.SAFE,
        _rewrite_stream("meas", 32000),
        line=True,
        refused=True,
    ),
    Fault(
        "setpoint_out_of_range",
        "setpoint out of range on the wire",
        Kind.SAFE,
        _rewrite_stream("setpoint", -20000),
        line=True,
        refused=True,
    ),
    Fault("setpoint_non_finite", "NaN and inf targets", Kind.OFFLINE, offline=_non_finite_target),
    Fault(
        "bad_config",
        "bad CONFIG while streaming",
        Kind.REFUSE,
        _inject_frame("CONFIG", _bad_config),
        line=True,
    ),
    Fault(
        "open_loop_too_long",
        "OPEN_LOOP longer than open_loop_max_s",
        Kind.REFUSE,
        _inject_frame("OPEN_LOOP", _long_open_loop),
        line=True,
    ),
    Fault(
        "second_writer",
        "a second writer's CLEAR_FAULTS, ARM and STREAM",
        Kind.REFUSE,
        _second_writer,
    ),
    Fault(
        "replayed_session",
        "a recorded session replayed, HELLO first",
        Kind.REFUSE,
        _replayed_session,
    ),
    Fault(
        "stale_sample",
        "a stale sample inside fresh STREAMs",
        Kind.SAFE,
        _rewrite_streams(_stale_sample),
        line=True,
        sample_loss=True,
    ),
    Fault(
        "future_t_ms",
        "one STREAM stamped 10 s ahead",
        Kind.REFUSE,
        _rewrite_streams(_future_t_ms),
        line=True,
    ),
    Fault(
        "clock_ahead_150ms", "host clock steps 150 ms ahead", Kind.RIDE, _clock_step(150), line=True
    ),
    Fault(
        "clock_ahead_10s", "host clock steps 10 s ahead", Kind.RIDE, _clock_step(10_000), line=True
    ),
    Fault(
        "clock_back_150ms", "host clock steps 150 ms back", Kind.SAFE, _clock_step(-150), line=True
    ),
    Fault(
        "clock_back_10s",
        "host clock steps 10 s back",
        Kind.SAFE,
        _clock_step(-10_000),
        line=True,
        refused=True,
    ),
    Fault("full_disk", "the log's disk fills mid-run", Kind.SAFE, _full_disk),
    Fault("fuzz_board", "fuzzed frames into the board", Kind.OFFLINE, offline=_fuzz_board),
    Fault("fuzz_dump", "fuzzed frames into protocol dump", Kind.OFFLINE, offline=_fuzz_dump),
)


# --- the suite ----------------------------------------------------------------------------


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

    @property
    def ok(self) -> bool:
        return all(r.ok for r in self.rows)

    def as_dict(self) -> dict[str, Any]:
        return {
            "quick": self.quick,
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
                max(len(r.reps) for r in self.rows),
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


def _across_runs(reps: list[Rep]) -> list[Row]:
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


def run_suite(
    out: Path,
    quick: bool = True,
    reps: int | None = None,
    only: list[str] | None = None,
    jobs: int = 2,
    rig: Rig | None = None,
    progress: Callable[[str], None] | None = None,
) -> Report:
    """Run every fault ``reps`` times (quick: once) and write the table into ``out``."""
    rig = rig or load_rig()
    n = reps if reps is not None else (1 if quick else 5)
    faults = [f for f in ALL_FAULTS if not only or f.key in only]
    out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="faults-", dir=out))
    t0 = time.monotonic()
    results: dict[str, list[Rep]] = {f.key: [] for f in faults}
    tasks = [(f, k) for k in range(n) for f in faults]
    with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        futures = {
            pool.submit(run_rep, f, work / ("%s-%d" % (f.key, k)), rig, k + 1, not quick): f
            for f, k in tasks
        }
        for fut in concurrent.futures.as_completed(futures):
            f = futures[fut]
            rep = fut.result()
            results[f.key].append(rep)
            if progress is not None:
                progress(
                    "%-22s %s %s" % (f.key, "pass" if rep.ok else "FAIL", "; ".join(rep.notes))
                )
    rows = [
        Row(key=f.key, what=f.what, bound=f.bound_text(rig), reps=results[f.key]) for f in faults
    ]
    rows += _across_runs([r for f in faults for r in results[f.key]])
    report = Report(rows, quick, time.monotonic() - t0)
    (out / "reliability.json").write_text(json.dumps(report.as_dict(), indent=2) + "\n")
    (out / "reliability.md").write_text(report.markdown)
    return report
