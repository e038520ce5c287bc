"""``python -m host run``: drive the wrist to a target on a real or emulated board.

Connect, check the protocol, configure from the rig, arm, then stream the
measured angles and the quintic setpoints at the rig's stream rate: a settle
phase holding the start pose, the trajectory, and a hold at the target. Every
tick is logged; the run ends with DISARM, confirmed by the board. Ctrl-C or
SIGTERM disarm at once (a second Ctrl-C exits immediately); a lost port, a
rebooted or silent board end the run with one clear line. The board's own
timeout keeps it safe whatever happens here.

    result = run(RunOptions(port="/dev/ttyACM0", target="P5", imu="sim:127.0.0.1:7000"))
"""

from __future__ import annotations

import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from host import __version__
from host.board.link import Link, Received, describe_error
from host.board.session import Session
from host.errors import BoardError, LinkLost, UserError
from host.experiment.runlog import RunLog, git_commit
from host.geometry.trajectory import QuinticTrajectory, plan
from host.imu.source import AngleSource
from host.rig import Rig, load_rig
from protocol import codec

REPO = Path(__file__).resolve().parents[2]


@dataclass
class RunOptions:
    port: str
    target: str | tuple[float, float, float]
    imu: str
    rig: str | None = None
    log_dir: str = "runs"
    duration: str | float = "auto"
    settle_s: float = 1.0
    hold_s: float = 2.0
    baudrate: int = 115200
    status_line: bool = True
    capture: str | None = None


@dataclass
class RunResult:
    exit_code: int
    exit_reason: str
    log_folder: Path | None
    summary: dict[str, Any] = field(default_factory=dict)


class _Stop:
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


def _check_stop(stop: _Stop) -> None:
    if stop.reason:
        raise _Stopped()


class _Telemetry:
    """Round-trip times and the freshest TELEMETRY, fed from the link's reader thread."""

    def __init__(self, session: Session) -> None:
        self.session = session
        self.last: Received | None = None
        self.rtt_ms: list[float] = []
        self._acked = -1

    def __call__(self, rec: Received) -> None:
        self.last = rec
        seq = rec.frame.fields["last_seq"]
        if seq != self._acked:
            self._acked = seq
            sent = self.session.send_times.get(seq)
            if sent is not None:
                self.rtt_ms.append((rec.t_s - sent) * 1000.0)


def _percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def run(opts: RunOptions, source: AngleSource | None = None, out: Any = None) -> RunResult:
    """Run one trajectory; never raises for a user or board problem (see RunResult).

    A ``source`` passed in is used as it is (already started and calibrated)
    and left open; otherwise one is opened from ``opts.imu`` and closed.
    """
    own_source = source is None
    out = out or sys.stderr
    stop = _Stop()
    rig = load_rig(opts.rig)
    trajectory = plan(opts.target, rig, opts.duration)
    label = opts.target if isinstance(opts.target, str) else "xyz"
    if source is None:
        from host.experiment.sources import open_source

        source = open_source(opts.imu, rig)
    link: Link | None = None
    tele: _Telemetry | None = None
    log: RunLog | None = None
    exit_reason = "completed"
    code = 0
    summary: dict[str, Any] = {}
    stop.install()
    try:
        link = Link(opts.port, opts.baudrate, capture=opts.capture)
        session = Session(link, rig)
        tele = _Telemetry(session)
        link.on_telemetry = tele
        info = session.hello()
        _check_stop(stop)
        if info.faults:
            print(f"note: the board reports {', '.join(info.faults)}; clearing", file=out)
            session.clear_faults()
        session.configure()
        _check_stop(stop)
        meta = {
            "target": label,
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
        if own_source:
            source.start()
        _check_stop(stop)
        schedule = Schedule(rig, trajectory, _first_valid(source, opts.imu), opts)
        meta["return_to_start_s"] = schedule.return_s
        log = RunLog.create(Path(opts.log_dir), str(label), meta)
        _check_stop(stop)
        session.arm()
        exit_reason, code = _loop(opts, rig, session, link, tele, source, schedule, log, stop, out)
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
        if link is not None and link.lost is None:
            try:
                confirmed = Session(link, rig).disarm(timeout=0.5)  # also when hello failed
            except (BoardError, LinkLost, UserError):
                confirmed = False
        if link is not None:
            summary = _summary(link, tele, confirmed)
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


def _first_valid(source: AngleSource, what: str, timeout_s: float = 2.0) -> tuple[float, float]:
    """The first sample with both joints valid (the arm's pose before the run)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        sample = source.read()
        if all(sample.valid):
            return sample.theta_rad
        time.sleep(0.01)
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

    def setpoint(self, t: float) -> tuple[float, float]:
        if self.back is not None and t < self.return_s:
            q = self.back.sample(t)[0]
        elif t < self.t_traj:
            q = self.start
        else:
            q = self.trajectory.sample(min(t - self.t_traj, self.trajectory.duration_s))[0]
        return (float(q[0]), float(q[1]))


def _return_duration(rig: Rig, q0: np.ndarray, q1: np.ndarray) -> float:
    # quintic peaks: velocity 15/8 * d / T, acceleration 10/sqrt(3) * d / T^2
    t = 0.2
    for j, d in zip(rig.joint_list, np.abs(q1 - q0), strict=True):
        t = max(
            t, 1.875 * d / j.max_velocity_rad_s, math.sqrt(5.7735 * d / j.max_acceleration_rad_s2)
        )
    return t


def _summary(link: Link, tele: _Telemetry | None, confirmed: bool) -> dict[str, Any]:
    rtts = tele.rtt_ms if tele else []
    last = tele.last.frame.fields if tele and tele.last else {}
    return {
        "frames_sent": link.sent,
        "frames_received": link.received,
        "frames_bad": link.bad,
        "frames_bad_by_kind": dict(link.bad_kinds),
        "board_errors": [describe_error(r.frame) for r in list(link.errors)[-5:]],
        "rtt_p50_ms": _percentile(rtts, 50),
        "rtt_p99_ms": _percentile(rtts, 99),
        "rtt_max_ms": max(rtts) if rtts else None,
        "faults": codec.fault_names(last.get("faults", 0)),
        "final_error_rad": list(last.get("error", ())),
        "disarm_confirmed": confirmed,
    }


def _loop(
    opts: RunOptions,
    rig: Rig,
    session: Session,
    link: Link,
    tele: _Telemetry,
    source: AngleSource,
    schedule: Schedule,
    log: RunLog,
    stop: _Stop,
    out: Any,
) -> tuple[str, int]:
    period = 1.0 / rig.control.stream_hz
    end_t = schedule.end_s
    silence = rig.control.board_silence_s
    boot_id = session.info.boot_id if session.info else None
    t0 = time.monotonic()
    # so a run can be laid over other processes' records (the emulator's trace)
    log.meta["t0_monotonic"] = t0
    log.meta["trajectory_start_s"] = schedule.t_traj
    next_t = t0
    last_status = 0.0
    while True:
        now = time.monotonic()
        t = now - t0
        if stop.reason:
            return stop.reason, stop.code
        if t >= end_t:
            return "completed", 0
        sp_t = schedule.setpoint(t)
        sample = source.read()
        seq = session.stream(sample.theta_rad, sample.valid, sp_t)
        last = tele.last
        # the board's health: silence, reboot, faults
        quiet = now - (last.t_s if last else t0)
        if quiet > silence:
            probe = _probe(session)
            if probe is None:
                raise BoardError(f"the board went silent: no TELEMETRY for {quiet:.2f} s")
            if boot_id is not None and probe != boot_id:
                raise BoardError("the board rebooted during the run (boot id changed)")
            raise BoardError(f"the board stopped sending TELEMETRY for {quiet:.2f} s")
        fields = last.frame.fields if last else {}
        if fields and fields["state"] == codec.STATE_CODES["FAULT"]:
            names = ", ".join(codec.fault_names(fields["faults"]))
            why = (
                f"; its last refusal: {describe_error(link.errors[-1].frame)}"
                if link.errors
                else ""
            )
            raise BoardError(f"the board faulted: {names} (outputs safe){why}")
        row: dict[str, Any] = {
            "t_host_s": t,
            "seq": seq,
            "setpoint_s_rad": sp_t[0],
            "setpoint_e_rad": sp_t[1],
            "measured_s_rad": sample.theta_rad[0] if sample.valid[0] else None,
            "measured_e_rad": sample.theta_rad[1] if sample.valid[1] else None,
            "valid_s": sample.valid[0],
            "valid_e": sample.valid[1],
            "rtt_ms": tele.rtt_ms[-1] if tele.rtt_ms else None,
        }
        if fields:
            row.update(
                {
                    "t_board_ms": last.frame.t_ms if last else None,
                    "telemetry_seq": last.frame.seq if last else None,
                    "last_seq": fields["last_seq"],
                    "state": codec.STATE_NAMES.get(fields["state"]),
                    "faults": fields["faults"],
                    "u_s_pct": fields["u"][0],
                    "u_e_pct": fields["u"][1],
                }
            )
            for ch in range(4):
                row[f"pump{ch}_pct"] = fields["pump"][ch]
                row[f"vent{ch}_pct"] = fields["vent"][ch]
        log.row(row)
        if opts.status_line and now - last_status >= 0.1:
            last_status = now
            _status_line(out, t, opts, sp_t, sample, fields, tele, link)
        next_t += period
        delay = next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            next_t = time.monotonic()  # late: do not try to catch up


def _probe(session: Session) -> int | None:
    try:
        return session.hello(check=False).boot_id
    except BoardError:
        return None


def _status_line(
    out: Any, t: float, opts: RunOptions, sp: tuple[float, float], sample: Any, fields: dict,
    tele: _Telemetry, link: Link,
) -> None:  # fmt: skip
    if not getattr(out, "isatty", lambda: False)():
        return
    errs = []
    for j in range(2):
        if sample.valid[j]:
            errs.append(f"{math.degrees(sp[j] - sample.theta_rad[j]):+6.1f}")
        else:
            errs.append("  --  ")
    duty = " ".join(f"{d:5.1f}" for d in fields.get("pump", ())[:3]) if fields else "-"
    rtt = f"{tele.rtt_ms[-1]:5.1f}" if tele.rtt_ms else "  -  "
    line = (
        f"t={t:5.2f}s {opts.target} err_s={errs[0]} err_e={errs[1]} deg "
        f"pump%={duty} rtt={rtt} ms bad={link.bad}"
    )
    out.write("\r" + line[:120].ljust(120))
    out.flush()


def _kinds(kinds: dict[str, int] | None) -> str:
    return f" ({', '.join(f'{k} {n}' for k, n in sorted(kinds.items()))})" if kinds else ""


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
        err = ", ".join(f"{math.degrees(e):+.2f}" for e in s.get("final_error_rad", []))
        print(
            f"frames sent {s['frames_sent']}, received {s['frames_received']}, bad "
            f"{s['frames_bad']}{_kinds(s.get('frames_bad_by_kind'))}; "
            f"stream-to-telemetry p50/p99 {rtt}; faults "
            f"{', '.join(s['faults']) or 'none'}; final error [{err}] deg; "
            f"disarm {'confirmed' if s.get('disarm_confirmed') else 'NOT confirmed'}",
            file=out,
        )
    if result.log_folder:
        print(f"log: {result.log_folder}", file=out)
