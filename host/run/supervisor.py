"""``softwear run``: drive the wrist to a target on a real or emulated board.

Connect, check the protocol, configure from the rig, arm, then stream the
measured angles and the quintic setpoints at the rig's stream rate: a settle
phase holding the start pose, the trajectory, and a hold at the target. Every
tick is logged; the run ends with DISARM, confirmed by the board. Ctrl-C or
SIGTERM disarm at once (a second Ctrl-C exits immediately); a lost port, a
rebooted or silent board end the run with one clear line. The board's own
timeout keeps it safe whatever happens here.

    result = run(RunOptions(port="/dev/ttyACM0", target="P5", imu="sim:127.0.0.1:7000"))

The seams: ``clock`` (real time by default; a :class:`~host.link.clock.VirtualClock`
runs a simulated world while the loop sleeps), ``transport`` (the port's
bytes; an in-process pipe to a board), and ``source`` (the IMUs). The lockstep
engine (:mod:`host.run.lockstep`) drives this very function through them.
Each tick of :class:`TickLoop` does five things, each owned elsewhere: the
setpoint (:class:`Schedule`), the STREAM and its round trip (the session), the
board's health (:class:`~host.link.watch.BoardWatch`), the log row
(:class:`~host.runlog.write.RunLog`) and the status line.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import threading
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from host import __version__
from host.errors import BoardError, LinkLost, UserError
from host.geometry.trajectory import QuinticTrajectory, plan
from host.imu.source import AngleSource
from host.link.clock import REAL_CLOCK, Clock
from host.link.fault_plan import face_faults
from host.link.framing import Link, describe_error
from host.link.session import Session
from host.link.transport import Transport
from host.link.watch import BoardWatch
from host.provenance import git_commit
from host.rig import LAW_NAMES, Rig, load_rig, reachable_ranges
from host.run.feedforward import Feedforward
from host.runlog.write import RunLog, Tick
from protocol import codec

REPO = Path(__file__).resolve().parents[2]


@dataclass
class RunOptions:
    port: str
    target: str | tuple[float, float, float]
    imu: str
    rig: str | Rig | None = None  # a rig file, or a rig already read (a campaign's variant)
    log_dir: str = "runs"
    log_folder: str | None = None  # the exact folder for this run's log, instead of a new one
    duration: str | float = "auto"
    settle_s: float = 1.0
    hold_s: float = 2.0
    baudrate: int = 115200
    status_line: bool = True
    capture: str | None = None
    open_loop_replay: bool = False  # let a replay stand in for the arm (the loop is open)
    clear_faults: bool = False  # the user asks to clear stale-data faults before arming


@dataclass
class RunResult:
    exit_code: int
    exit_reason: str
    log_folder: Path | None
    summary: dict[str, Any] = field(default_factory=dict)


class StopRequest:
    """Signal-driven stop request; a second SIGINT exits at once."""

    def __init__(self) -> None:
        self.reason: str | None = None
        self.code = 0
        self._old: dict[int, Any] = {}

    def install(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handle)

    def restore(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)

    def _handle(self, signum: int, _frame: Any) -> None:
        if self.reason is not None and signum == signal.SIGINT:
            os._exit(130)  # second Ctrl-C: the board's own timeout makes it safe
        name = "SIGINT" if signum == signal.SIGINT else "SIGTERM"
        self.reason = f"stopped by {name}"
        self.code = 130 if signum == signal.SIGINT else 143


class _Stopped(Exception):
    """A signal arrived while connecting: do not go on to ARM."""


def _check_stop(stop: StopRequest) -> None:
    if stop.reason:
        raise _Stopped()


def _percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def run(
    opts: RunOptions,
    source: AngleSource | None = None,
    out: Any = None,
    clock: Clock = REAL_CLOCK,
    transport: Transport | None = None,
) -> RunResult:
    """Run one trajectory; never raises for a user or board problem (see RunResult).

    A ``source`` passed in is used as it is (already started and calibrated)
    and left open; otherwise one is opened from ``opts.imu`` and closed. A
    ``transport`` replaces the serial port ``opts.port`` (which then only names it).
    """
    own_source = source is None
    out = out or sys.stderr
    stop = StopRequest()
    rig = opts.rig if isinstance(opts.rig, Rig) else load_rig(opts.rig)
    trajectory = plan(opts.target, rig, opts.duration)
    label = opts.target if isinstance(opts.target, str) else "xyz"
    if source is None:
        from host.run.sources import check_closed_loop, open_source

        check_closed_loop(opts.imu, opts.open_loop_replay)
        source = open_source(opts.imu, rig)
    link: Link | None = None
    session: Session | None = None
    log: RunLog | None = None
    exit_reason = "completed"
    code = 0
    summary: dict[str, Any] = {}
    stop.install()
    try:
        link = Link(
            opts.port, opts.baudrate, capture=opts.capture, transport=transport, clock=clock
        )
        session = Session(link, rig)
        info = session.hello()
        _check_stop(stop)
        face_faults(session, info.faults, opts.port, opts.clear_faults, out)  # never unasked
        # the IMUs answer before the board is configured: a dead source changes nothing there
        if own_source:
            source.start()
        _check_stop(stop)
        first = _first_valid(source, opts.imu, clock)
        session.configure()
        _check_stop(stop)
        meta = {
            "target": label,
            # the law that ran (the rig may be a campaign's), named as campaigns name it
            "controller": LAW_NAMES[rig.control.controller],
            "trajectory_duration_s": trajectory.duration_s,
            "port": opts.port,
            "imu": opts.imu,
            "rig": rig.raw,
            "rig_path": rig.path,
            "protocol_hash": f"0x{codec.protocol_hash():08x}",
            "board": info.as_dict(),
            "software_version": __version__,
            "git_commit": git_commit(REPO),
            "start_time": datetime.now(UTC).isoformat(),
            "stream_hz": rig.control.stream_hz,
            "settle_s": opts.settle_s,
            "hold_s": opts.hold_s,
        }
        schedule = Schedule(rig, trajectory, first, opts)
        meta["return_to_start_s"] = schedule.return_s
        if opts.log_folder is not None:
            log = RunLog.at(Path(opts.log_folder), meta)
        else:
            log = RunLog.create(Path(opts.log_dir), str(label), meta)
        _check_stop(stop)
        session.arm()
        status = StatusLine(out, opts.target) if opts.status_line else None
        loop = TickLoop(session, source, schedule, log, rig.control.stream_hz, clock, status)
        exit_reason, code = loop.run(stop)
    except _Stopped:
        exit_reason, code = stop.reason or "stopped", stop.code
    except LinkLost as exc:
        exit_reason, code = f"error: {exc}", exc.exit_code
    except (BoardError, UserError) as exc:
        exit_reason, code = f"error: {exc}", exc.exit_code
    except codec.ProtocolError as exc:  # a value the wire cannot carry
        exit_reason, code = f"error: {exc}", 2
    finally:
        confirmed = False
        if session is not None and session.link.lost is None:
            try:
                confirmed = session.disarm(timeout=0.5)  # also when hello failed
            except (BoardError, LinkLost, UserError):
                confirmed = False
        if link is not None:
            summary = _summary(link, session, confirmed)
        if stop.reason and code == 0:  # a signal during connect or configure
            exit_reason, code = stop.reason, stop.code
        if code == 0 and link is not None and not confirmed:
            exit_reason, code = "error: the board did not confirm DISARM (check it: status)", 3
        if log is not None:
            try:
                log.finish(exit_reason, summary)
            except OSError as exc:  # the log's disk went away: still release the rest
                exit_reason = f"{exit_reason}; the log could not be finished ({exc.strerror})"
                code = code or 2
        for close in ([link.close] if link is not None else []) + (
            [source.close] if own_source else []
        ):
            try:
                close()
            except Exception:  # closing must not mask the run's outcome
                pass
        stop.restore()
    return RunResult(code, exit_reason, log.folder if log else None, summary)


def _first_valid(
    source: AngleSource, what: str, clock: Clock, timeout_s: float = 2.0
) -> tuple[float, float]:
    """The first sample with both joints valid (the arm's pose before the run)."""
    deadline = clock.now() + timeout_s
    while clock.now() < deadline:
        sample = source.read()
        if all(sample.valid):
            return sample.theta_rad
        clock.sleep_until(clock.now() + 0.01)
    raise UserError(f"no valid joint angles from the IMU source {what} within {timeout_s:.0f} s")


class Schedule:
    """Setpoints over time: back to the start pose, settle there, the trajectory, hold."""

    def __init__(
        self, rig: Rig, trajectory: Any, measured: tuple[float, float], opts: RunOptions
    ) -> None:
        self.start = np.asarray(rig.start_pose(), dtype=float)
        lo = [j.min_rad for j in rig.joint_list]
        hi = [j.max_rad for j in rig.joint_list]
        here = np.clip(np.asarray(measured, dtype=float), lo, hi)
        self.back: Any = None
        self.return_s = 0.0
        if float(np.max(np.abs(here - self.start))) > math.radians(2.0):
            self.back = QuinticTrajectory(here, self.start, _return_duration(rig, here, self.start))
            self.return_s = self.back.duration_s
        self.trajectory = trajectory
        self.t_traj = self.return_s + opts.settle_s
        self.end_s = self.t_traj + trajectory.duration_s + opts.hold_s
        # the path the feedforward follows: the same, to the target clipped to the reach
        path = getattr(trajectory, "trajectory", trajectory)  # a Plan's quintic
        self.reach_paths = [path, path]
        if isinstance(path, QuinticTrajectory) and rig.control.controller == "improved":
            self.reach_paths = _reach_paths(rig, path)

    def setpoint(self, t: float) -> tuple[float, float]:
        if self.back is not None and t < self.return_s:
            q = self.back.sample(t)[0]
        elif t < self.t_traj:
            q = self.start
        else:
            q = self.trajectory.sample(min(t - self.t_traj, self.trajectory.duration_s))[0]
        return (float(q[0]), float(q[1]))

    def motion(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Angle, rate and acceleration of the path the feedforward follows at ``t``."""
        zero = np.zeros(2)
        if self.back is not None and t < self.return_s:
            q, qd, qdd = self.back.sample(t)
        elif t < self.t_traj:
            q, qd, qdd = self.start, zero, zero
        else:
            q, qd, qdd = np.zeros(2), np.zeros(2), np.zeros(2)
            for j, path in enumerate(self.reach_paths):
                s = path.sample(min(t - self.t_traj, path.duration_s))
                q[j] = s[0][j]
                if t - self.t_traj < path.duration_s:
                    qd[j], qdd[j] = s[1][j], s[2][j]
        return np.asarray(q, dtype=float), np.asarray(qd, dtype=float), np.asarray(qdd, dtype=float)


def _reach_paths(rig: Rig, path: QuinticTrajectory) -> list[QuinticTrajectory]:
    """Per joint, the path the feedforward follows: ``path``, or for a joint whose target is
    beyond its model's reach, a quintic to the reachable angle that gets there as soon as the
    setpoint does, or as the actuator's pressure range allows."""
    reach = reachable_ranges(rig)
    lo = [reach[j.name][0] for j in rig.joint_list]
    hi = [reach[j.name][1] for j in rig.joint_list]
    q1 = np.clip(path.q1, lo, hi)
    ff = Feedforward(rig)
    out = []
    for j in range(len(lo)):
        if abs(q1[j] - path.q1[j]) < 1e-9:
            out.append(path)
            continue
        clipped = QuinticTrajectory(path.q0, q1, path.duration_s)
        # when the setpoint itself passes the reachable angle
        ts = np.linspace(0.0, path.duration_s, 201)
        q = path.sample(ts)[0][:, j]
        past = np.flatnonzero((q - q1[j]) * np.sign(path.q1[j] - path.q0[j]) >= 0.0)
        first = float(ts[past[0]]) if past.size else path.duration_s
        if first > 0.8 * path.duration_s:  # only just out of reach: the setpoint's own pace
            out.append(clipped)
            continue
        out.append(QuinticTrajectory(path.q0, q1, ff.feasible_duration(j, clipped, first)))
    return out


def _return_duration(rig: Rig, q0: np.ndarray, q1: np.ndarray) -> float:
    # quintic peaks: velocity 15/8 * d / T, acceleration 10/sqrt(3) * d / T^2
    t = 0.2
    for j, d in zip(rig.joint_list, np.abs(q1 - q0), strict=True):
        t = max(
            t, 1.875 * d / j.max_velocity_rad_s, math.sqrt(5.7735 * d / j.max_acceleration_rad_s2)
        )
    return t


def _summary(link: Link, session: Session | None, confirmed: bool) -> dict[str, Any]:
    rtts = list(session.rtt_ms) if session else []
    last = session.last_telemetry if session else None
    fields = last.frame.fields if last else {}
    # The board's error is this run's only once its TELEMETRY echoes one of our STREAMs:
    # before that it is whatever the board last tracked (an earlier run's).
    ours = bool(session and fields and fields.get("last_seq") in session.send_times)
    return {
        "frames_sent": link.sent,
        "frames_received": link.received,
        "frames_bad": link.bad,
        "frames_bad_by_kind": dict(link.bad_kinds),
        "board_errors": [describe_error(r.frame) for r in list(link.errors)[-5:]],
        "rtt_p50_ms": _percentile(rtts, 50),
        "rtt_p99_ms": _percentile(rtts, 99),
        "rtt_max_ms": max(rtts) if rtts else None,
        # no TELEMETRY (a run refused at connect): the faults the board's HELLO_REPLY named
        "faults": codec.fault_names(fields["faults"])
        if fields
        else list(session.info.faults if session and session.info else []),
        "final_error_rad": list(fields["error"]) if ours else None,
        "disarm_confirmed": confirmed,
    }


class TickLoop:
    """The streaming phase: one tick per stream period until the schedule ends or a stop.

    A tick pumps what the board sent, takes the setpoint and the freshest
    angles, streams them, asks the board watch for a verdict (a bad one ends
    the run as a BoardError), logs the row and refreshes the status line;
    then it sleeps on the clock to the next period (late: it does not catch up).
    """

    def __init__(
        self,
        session: Session,
        source: AngleSource,
        schedule: Schedule,
        log: RunLog,
        stream_hz: float,
        clock: Clock,
        status: StatusLine | None = None,
    ) -> None:
        self.session = session
        self.source = source
        self.schedule = schedule
        self.log = log
        self.period_s = 1.0 / stream_hz
        self.clock = clock
        self.status = status
        self.watch = BoardWatch(session, session.rig.control.board_silence_s)
        self._last_sent: float | None = None  # when the last STREAM's write returned
        rig = session.rig
        self.feedforward = Feedforward(rig) if rig.control.controller == "improved" else None
        self.ff_lead_s = [rig.improved[j.name].feedforward_lead_s for j in rig.joint_list]

    def run(self, stop: StopRequest) -> tuple[str, int]:
        clock = self.clock
        t0 = clock.now()
        # on disk now, so a run, even a killed one, can be laid over the emulator's trace
        self.log.started(t0_monotonic=t0, trajectory_start_s=self.schedule.t_traj)
        next_t = t0
        while True:
            now = clock.now()
            if stop.reason:
                return stop.reason, stop.code
            if now - t0 >= self.schedule.end_s:
                self._check_end(now)  # a stall or a fault in the last period is no completion
                return "completed", 0
            self.tick(now, now - t0)
            next_t += self.period_s
            if next_t > clock.now():
                clock.sleep_until(next_t)
            else:
                next_t = clock.now()  # late: do not try to catch up

    def _feedforward(self, t: float) -> tuple[float, float]:
        assert self.feedforward is not None
        q, qd, qdd = np.zeros(2), np.zeros(2), np.zeros(2)
        for j, lead in enumerate(self.ff_lead_s):
            mj = self.schedule.motion(t + lead)
            q[j], qd[j], qdd[j] = mj[0][j], mj[1][j], mj[2][j]
        ff = self.feedforward.pressure_pct(q, qd, qdd)
        return (ff[0], ff[1])

    def tick(self, now: float, t: float) -> Tick:
        session = self.session
        session.link.pump()
        sp = self.schedule.setpoint(t)
        sample = self.source.read()
        last = session.last_telemetry
        rtt = session.rtt_ms[-1] if session.rtt_ms else None
        ticks: list[Tick] = []

        def log_row(seq: int) -> None:  # before the STREAM goes out: a kill loses no row
            ticks.append(Tick(t, seq, sp, sample, rtt, last.frame if last else None))
            self.log.tick(ticks[0])

        # The host's own stall: from the end of the last STREAM's write to this one (a
        # write blocked by a board that stopped reading is the board's doing, not ours).
        start = self.clock.now()
        if self._last_sent is not None and start - self._last_sent > self.watch.rtt_bound_s:
            raise BoardError(self._stalled(start - self._last_sent))  # the first cause
        ff = (0.0, 0.0)
        if self.feedforward is not None:
            ff = self._feedforward(t)
        session.stream(
            sample.theta_rad, sample.valid, sp, ff, before_send=log_row, sample_t_s=sample.t_s
        )
        self._last_sent = self.clock.now()
        tick = ticks[0]
        verdict = self.watch.check(now)
        if not verdict.ok:
            raise BoardError(verdict.message)
        if self.status is not None:
            self.status.show(now, tick, session.link.bad)
        return tick

    def _check_end(self, now: float) -> None:
        if self._last_sent is not None and now - self._last_sent > self.watch.rtt_bound_s:
            raise BoardError(self._stalled(now - self._last_sent))
        verdict = self.watch.check(now)
        if not verdict.ok:
            raise BoardError(verdict.message)

    def _stalled(self, gap_s: float) -> str:
        """This host went quiet longer than the joints' timeout: say so first, then the board."""
        what = f"this host stalled for {gap_s:.1f} s (the joints' timeout is " + (
            f"{self.watch.rtt_bound_s * 1000:.0f} ms)"
        )
        try:
            faults = codec.fault_names(self.session.status().fields["faults"])
        except BoardError:
            return f"{what}; the board did not answer STATUS after it (check it: status)"
        if faults:
            return f"{what}; the board went safe ({', '.join(faults)}) as designed"
        return f"{what}; the board reports no fault (check it: status)"


class StatusLine:
    """One line on a terminal, refreshed at most every 0.1 s; nothing on a pipe or a file."""

    def __init__(self, out: Any, target: Any) -> None:
        self.out = out
        self.target = target
        self.tty = bool(getattr(out, "isatty", lambda: False)())
        self._last = -math.inf

    def show(self, now: float, k: Tick, bad_frames: int) -> None:
        if not self.tty or now - self._last < 0.1:
            return
        self._last = now
        errs = []
        for j in range(2):
            if k.sample.valid[j]:
                errs.append(f"{math.degrees(k.setpoint_rad[j] - k.sample.theta_rad[j]):+6.1f}")
            else:
                errs.append("  --  ")
        fields = k.telemetry.fields if k.telemetry else {}
        duty = " ".join(f"{d:5.1f}" for d in fields["pump"][:3]) if fields else "-"
        rtt = f"{k.rtt_ms:5.1f}" if k.rtt_ms is not None else "  -  "
        line = (
            f"t={k.t_host_s:5.2f}s {self.target} err_s={errs[0]} err_e={errs[1]} deg "
            f"pump%={duty} rtt={rtt} ms bad={bad_frames}"
        )
        self.out.write("\r" + line[:120].ljust(120))
        self.out.flush()


def _kinds(kinds: dict[str, int] | None) -> str:
    return f" ({', '.join(f'{k} {n}' for k, n in sorted(kinds.items()))})" if kinds else ""


def summary_json(result: RunResult) -> dict[str, Any]:
    """The closing summary as ``print_summary`` gives it, as one JSON-ready object."""
    return {
        "exit_code": result.exit_code,
        "exit_reason": result.exit_reason,
        "log_folder": str(result.log_folder) if result.log_folder else None,
        **result.summary,
    }


def print_summary(result: RunResult, out: Any = None) -> None:
    out = out or sys.stderr
    s = result.summary
    if getattr(out, "isatty", lambda: False)():
        out.write("\n")
    print(f"run: {result.exit_reason}", file=out)
    if s:
        rtt = (
            f"{s['rtt_p50_ms']:.1f}/{s['rtt_p99_ms']:.1f} ms"
            if s.get("rtt_p50_ms") is not None
            else "-"
        )
        final = s.get("final_error_rad")
        err = (
            "final error [" + ", ".join(f"{math.degrees(e):+.2f}" for e in final) + "] deg"
            if final
            else "no final error (no STREAM of this run was answered)"
        )
        print(
            f"frames sent {s['frames_sent']}, received {s['frames_received']}, bad "
            f"{s['frames_bad']}{_kinds(s.get('frames_bad_by_kind'))}; "
            f"stream-to-telemetry p50/p99 {rtt}; faults "
            f"{', '.join(s['faults']) or 'none'}; {err}; "
            f"disarm {'confirmed' if s.get('disarm_confirmed') else 'NOT confirmed'}",
            file=out,
        )
    if result.log_folder:
        print(f"log: {result.log_folder}", file=out)
