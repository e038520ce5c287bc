"""``softwear sysid record``: open-loop PWM steps on a board, the joint angle logged.

For each duty (and repetition): rest in the safe state, a short baseline at
rest, then one OPEN_LOOP command holding the duty on the joint's inflating
channel (vent closed) for ``hold_s``. The board bounds the step itself
(``duration_ms``, never above the rig's ``open_loop_max_s``), checks the duty
against ``max_duty_pct`` and never inflates both chambers of a bidirectional
actuator; the host PINGs it meanwhile (a silent host faults it safe), sends
DISARM at the end of every step and waits for its ACK, so every pump is off
and every vent open between steps. A joint that leaves its range ends the
step early. Ctrl-C or SIGTERM disarm at once; a second Ctrl-C exits at once
(the board then goes safe by its own timeout).

Each step is written as ``<joint>-<duty>pct-<rep>.csv`` (``time_s``,
``duty_pct``, ``angle_rad``; one row per IMU sample, with the sample's own
time, plus a row at the instant the duty took effect, its angle interpolated)
and a ``.json`` sidecar (joint, rig, sample time, board and software versions).

    result = record(RecordOptions(port=..., imu="sim:127.0.0.1:7000", joint="elbow",
                                  duties=[20, 40], out_dir="sysid"))
"""

from __future__ import annotations

import csv
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from host import __version__
from host.errors import BoardError, LinkLost, UserError
from host.imu.source import AngleSource
from host.link.fault_plan import face_faults
from host.link.framing import Link
from host.link.session import Session
from host.provenance import git_commit
from host.rig import JOINT_NAMES, N_CHANNELS, Rig, load_rig
from host.run.supervisor import StopRequest
from protocol import codec

REPO = Path(__file__).resolve().parents[2]
_PING_S = 0.05  # well inside any joint timeout


@dataclass
class RecordOptions:
    port: str
    imu: str
    joint: str
    duties: list[float]
    out_dir: str
    reps: int = 1
    hold_s: float = 8.0
    rest_s: float = 3.0
    baseline_s: float = 0.5
    rig: str | None = None
    baudrate: int = 115200
    status_line: bool = True


@dataclass
class RecordResult:
    exit_code: int
    exit_reason: str
    files: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


class _Stopped(Exception):
    pass


def step_channel(rig: Rig, joint: str) -> int:
    """The board channel whose inflation moves ``joint`` away from rest (direction +1)."""
    act = rig.actuators[joint]
    dirs = rig.plant[joint].channel_directions
    best = max(range(len(act.channels)), key=lambda i: dirs[i])
    if dirs[best] <= 0:
        raise UserError(f"[plant.{joint}] channel_directions has no raising channel")
    return act.channels[best]


def check_options(opts: RecordOptions, rig: Rig) -> None:
    if opts.joint not in JOINT_NAMES:
        raise UserError(f"--joint {opts.joint!r}: expected one of {', '.join(JOINT_NAMES)}")
    if not opts.duties:
        raise UserError("--duties: give at least one duty, e.g. 20,40,60")
    cap = rig.actuators[opts.joint].max_duty_pct
    for d in opts.duties:
        if not (math.isfinite(d) and 0.0 < d <= cap):
            raise UserError(
                f"--duties {d:g}: expected above 0 and at most the rig's "
                f"[actuators.{opts.joint}] max_duty_pct = {cap:g}"
            )
    limit = rig.control.open_loop_max_s
    if not 0.0 < opts.hold_s <= limit:
        raise UserError(
            f"--hold {opts.hold_s:g}: expected above 0 and at most the rig's "
            f"[control] open_loop_max_s = {limit:g} s"
        )
    if opts.reps < 1:
        raise UserError(f"--reps {opts.reps}: expected 1 or more")


def record(opts: RecordOptions, source: AngleSource | None = None, out: Any = None) -> RecordResult:
    """Record every step; never raises for a user or board problem (see RecordResult)."""
    out = out or sys.stderr
    rig = load_rig(opts.rig)
    check_options(opts, rig)
    j = JOINT_NAMES.index(opts.joint)
    ch = step_channel(rig, opts.joint)
    folder = Path(opts.out_dir)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create {folder}: {exc.strerror}") from None
    own_source = source is None
    if source is None:
        from host.run.sources import open_source

        source = open_source(opts.imu, rig)
    stop = StopRequest()
    result = RecordResult(0, "completed")
    link: Link | None = None
    stop.install()
    try:
        link = Link(opts.port, opts.baudrate)
        session = Session(link, rig)
        info = session.hello()
        face_faults(session, info.faults, opts.port, False, out)  # never cleared unasked
        session.configure()
        if own_source:
            source.start()
        base_meta = {
            "joint": opts.joint,
            "channel": ch,
            "port": opts.port,
            "imu": opts.imu,
            "rig": rig.raw,
            "rig_path": rig.path,
            "board": info.as_dict(),
            "protocol_hash": f"0x{codec.protocol_hash():08x}",
            "software_version": __version__,
            "git_commit": git_commit(REPO),
            "hold_s": opts.hold_s,
            "baseline_s": opts.baseline_s,
            "input_unit": "pct",
            "angle_unit": "rad",
        }
        steps = [(d, r) for r in range(1, opts.reps + 1) for d in opts.duties]
        skip_above: float | None = None
        for i, (duty, rep) in enumerate(steps, start=1):
            if skip_above is not None and duty >= skip_above:
                result.notes.append(
                    f"skipped {duty:g} % rep {rep}: {skip_above:g} % left the range"
                )
                continue
            label = f"step {i}/{len(steps)}: {opts.joint} {duty:g} % (rep {rep})"
            _wait(opts.rest_s, link, stop, out, f"{label}: resting", opts.status_line)
            rows, note = _step(opts, rig, session, link, source, stop, j, ch, duty, label, out)
            if note:
                result.notes.append(f"{label}: {note}")
                skip_above = duty
            path = folder / f"{opts.joint}-{duty:g}pct-{rep}.csv"
            _write(path, rows, {**base_meta, "duty_pct": duty, "rep": rep, "note": note})
            result.files.append(path)
            if opts.status_line:
                print(f"\r{label}: {len(rows)} samples -> {path}".ljust(100), file=out)
    except _Stopped:
        result.exit_code, result.exit_reason = stop.code, stop.reason or "stopped"
    except (BoardError, UserError) as exc:
        result.exit_code, result.exit_reason = exc.exit_code, f"error: {exc}"
    except codec.ProtocolError as exc:
        result.exit_code, result.exit_reason = 2, f"error: {exc}"
    finally:
        if link is not None:
            confirmed = False
            if link.lost is None:
                try:
                    confirmed = Session(link, rig).disarm(timeout=0.5)
                except (BoardError, LinkLost, UserError):
                    confirmed = False
            if result.exit_code == 0 and not confirmed:
                result.exit_code = 3
                result.exit_reason = "error: the board did not confirm DISARM (check it: status)"
            link.close()
        if own_source:
            try:
                source.close()
            except Exception:  # closing must not mask the outcome
                pass
        stop.restore()
    if stop.reason and result.exit_code == 0:
        result.exit_code, result.exit_reason = stop.code, stop.reason
    return result


def _wait(
    seconds: float, link: Link, stop: StopRequest, out: Any, label: str, status: bool
) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if stop.reason:
            raise _Stopped()
        link.check()
        if status and getattr(out, "isatty", lambda: False)():
            out.write(f"\r{label} {end - time.monotonic():4.1f} s".ljust(100))
            out.flush()
        time.sleep(0.05)


def _step(
    opts: RecordOptions,
    rig: Rig,
    session: Session,
    link: Link,
    source: AngleSource,
    stop: StopRequest,
    j: int,
    ch: int,
    duty: float,
    label: str,
    out: Any,
) -> tuple[list[tuple[float, float, float]], str | None]:
    """One step: baseline, OPEN_LOOP, hold; DISARM confirmed before returning."""
    joint = rig.joint_list[j]
    period = 1.0 / rig.control.stream_hz
    samples: list[tuple[float, float]] = []  # (monotonic t, angle)
    last_t = -math.inf
    note: str | None = None

    def poll() -> None:
        nonlocal last_t
        s = source.read()
        if s.valid[j] and s.t_s > last_t and math.isfinite(s.theta_rad[j]):
            last_t = s.t_s
            samples.append((s.t_s, s.theta_rad[j]))

    t_base = time.monotonic()
    while time.monotonic() - t_base < opts.baseline_s:
        if stop.reason:
            raise _Stopped()
        poll()
        time.sleep(period / 2)
    if not samples:
        raise UserError(f"no valid {opts.joint} angle from {opts.imu} at rest")
    pump = [0.0] * N_CHANNELS
    vent = [100.0] * N_CHANNELS
    pump[ch] = duty
    vent[ch] = 0.0
    sent = time.monotonic()
    try:
        link.request(
            "OPEN_LOOP",
            {"pump": pump, "vent": vent, "duration_ms": int(round(opts.hold_s * 1000))},
            "ACK",
            timeout=0.5,
        )
    except BoardError:
        session.disarm()
        raise
    t_on = 0.5 * (sent + time.monotonic())  # the board applies it between send and ACK
    t_end = t_on + opts.hold_s
    # the board ends OPEN_LOOP safe when no command came for its shortest joint timeout
    # (less a tick): a longer gap between our PINGs is this host's own stall
    limit_s = min(jj.timeout_s for jj in rig.joint_list) - period
    last_ping = sent  # OPEN_LOOP itself is the first command the board heard
    worst_gap = 0.0
    last_status = 0.0
    try:
        while True:
            now = time.monotonic()
            if stop.reason:
                raise _Stopped()
            if now >= t_end:
                break
            if now - last_ping >= _PING_S:
                worst_gap = max(worst_gap, now - last_ping)
                link.send("PING", {"token": int(now * 1000) & 0xFFFFFFFF})
                last_ping = now
            poll()
            theta = samples[-1][1]
            if not joint.min_rad - 0.05 <= theta <= joint.max_rad:
                note = (
                    f"ended early at {now - t_on:.2f} s: angle {math.degrees(theta):.1f} deg "
                    "left the joint range"
                )
                break
            tele = link.telemetry[-1].frame.fields if link.telemetry else {}
            if tele and tele["state"] == codec.STATE_CODES["FAULT"]:
                names = ", ".join(codec.fault_names(tele["faults"]))
                why = ""
                gap = max(worst_gap, now - last_ping)  # the silence now counts too
                if gap >= limit_s:
                    why = (
                        f"; this host sent the board nothing for {gap:.2f} s, past its "
                        f"{limit_s:.2f} s limit: the computer was too busy (close what else "
                        "runs, then record again)"
                    )
                raise BoardError(f"the board faulted during the step: {names} (outputs safe){why}")
            if opts.status_line and now - last_status > 0.1 and out.isatty():
                last_status = now
                out.write(
                    f"\r{label}: t={now - t_on:5.2f}/{opts.hold_s:g} s "
                    f"angle={math.degrees(theta):6.1f} deg".ljust(100)
                )
                out.flush()
            time.sleep(period / 2)
    finally:
        if not session.disarm(timeout=1.0):  # outputs safe, confirmed, before anything else
            raise BoardError("the board did not confirm DISARM after a step (check it: status)")
    return _rows(samples, t_base, t_on, min(t_end, time.monotonic()), duty), note


def _rows(
    samples: list[tuple[float, float]], t0: float, t_on: float, t_end: float, duty: float
) -> list[tuple[float, float, float]]:
    ts = np.array([s[0] for s in samples])
    ys = np.array([s[1] for s in samples])
    rows = [(t - t0, 0.0 if t < t_on else duty, y) for t, y in samples if t < t_end]
    if ts.size >= 2 and ts[0] < t_on < ts[-1]:
        rows.append((t_on - t0, duty, float(np.interp(t_on, ts, ys))))
        rows.sort(key=lambda r: r[0])
    # times equal to the inserted row would not increase: drop duplicates
    out: list[tuple[float, float, float]] = []
    for r in rows:
        if not out or r[0] > out[-1][0]:
            out.append(r)
    return out


def _write(path: Path, rows: list[tuple[float, float, float]], meta: dict[str, Any]) -> None:
    dts = np.diff([r[0] for r in rows]) if len(rows) > 1 else np.array([])
    meta = dict(meta)
    meta["samples"] = len(rows)
    meta["sample_time_s"] = float(np.median(dts)) if dts.size else None
    meta["sample_time_max_s"] = float(np.max(dts)) if dts.size else None
    meta["written"] = datetime.now(UTC).isoformat()
    tmp = path.with_suffix(".csv.tmp")
    try:
        with open(tmp, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(("time_s", "duty_pct", "angle_rad"))
            for t, d, y in rows:
                w.writerow((f"{t:.6f}", f"{d:g}", f"{y:.7f}"))
        os.replace(tmp, path)
        path.with_suffix(".json").write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")
    except OSError as exc:
        raise UserError(f"cannot write {path}: {exc.strerror}") from None
