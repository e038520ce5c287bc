"""``python -m host demo``: the paper's targets on the emulated board, end to end.

Starts ``python -m host emulate`` (firmware, simulated plant and IMUs), then
tracks P1..P8 once each with ``host run --imu sim:...`` and prints, per
target, the final and RMS joint errors both from the estimated angles (what
the controller saw) and from the simulated truth (what the arm did).

    python -m host demo [--targets P1,P5] [--log runs/demo]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from host.emulator import start_emulator
from host.errors import UserError
from host.experiment.run import RunOptions, run
from host.experiment.sources import open_source
from host.geometry.targets import get_target
from host.rig import load_rig


def load_truth(trace: Path) -> tuple[np.ndarray, np.ndarray]:
    """(monotonic time (N,), joint angles (N, 2)) of the simulated plant from a trace."""
    t0 = None
    times, angles = [], []
    with open(trace, newline="") as f:
        for r in csv.DictReader(f):
            if r["event"] == "start" and "t0_monotonic=" in r["detail"]:
                t0 = float(r["detail"].split("t0_monotonic=")[1].split()[0])
            elif r["event"] == "plant" and t0 is not None:
                a, b = r["value"].split()
                times.append(t0 + float(r["t_s"]))
                angles.append((float(a), float(b)))
    if not times:
        raise UserError(f"{trace}: no simulated joint angles in the trace")
    return np.asarray(times), np.asarray(angles)


def errors(folder: Path, truth: tuple[np.ndarray, np.ndarray]) -> dict[str, Any]:
    """Final and RMS errors (deg) of one run, estimated and true, over the trajectory and hold."""
    meta = json.loads((folder / "run.json").read_text())
    with open(folder / "telemetry.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if float(r["t_host_s"]) >= meta["trajectory_start_s"]]
    if not rows:
        raise UserError(f"{folder}: the run ended before its trajectory")
    t = np.array([float(r["t_host_s"]) for r in rows]) + meta["t0_monotonic"]
    sp = np.array([[float(r["setpoint_s_rad"]), float(r["setpoint_e_rad"])] for r in rows])
    est = np.array(
        [[float(r["measured_s_rad"] or "nan"), float(r["measured_e_rad"] or "nan")] for r in rows]
    )
    tt, ta = truth
    true = np.column_stack([np.interp(t, tt, ta[:, j]) for j in range(2)])
    out: dict[str, Any] = {"exit_reason": meta["exit_reason"]}
    for name, meas in (("est", est), ("true", true)):
        e = np.degrees(sp - meas)
        out[f"final_{name}"] = e[-1]
        out[f"rms_{name}"] = np.sqrt(np.nanmean(e**2, axis=0))
    out["rms_estimation"] = np.sqrt(np.nanmean(np.degrees(est - true) ** 2, axis=0))
    u_e = [float(r["u_e_pct"]) for r in rows[-10:] if r["u_e_pct"]]
    # pushing at full duty over the last 0.1 s and still well short of the target
    out["elbow_saturated"] = bool(u_e) and min(u_e) >= 99.0 and out["final_true"][1] > 5.0
    return out


def _run_all(
    args: argparse.Namespace, emu: Any, source: Any, targets: list, log_root: Path
) -> list:
    folders = []
    for target in targets:
        print(f"  {target.name} ({target.type}) ...", end="", flush=True)
        opts = RunOptions(
            port=emu.port,
            target=target.name,
            imu=f"sim:{emu.imu}",
            rig=args.rig,
            log_dir=str(log_root),
            hold_s=args.hold,
            status_line=False,
        )
        result = run(opts, source=source)
        print(" " + result.exit_reason)
        folders.append((target, result.log_folder, result.exit_reason))
        if result.exit_code:
            break
    return folders


def _full_duty_deg(rig_path: str | None) -> float:
    """The elbow angle (deg) where its plant model settles at 100 % duty."""
    plant = load_rig(rig_path).plant["elbow"]
    full = 100.0 if plant.input_unit == "pct" else 1.0
    y = plant.num[-1] / plant.den[-1] * full
    return math.degrees(plant.rest_rad) + (y if plant.output_unit == "deg" else math.degrees(y))


def cmd_demo(args: argparse.Namespace) -> int:
    names = [n.strip() for n in args.targets.split(",") if n.strip()]
    if not names:
        raise UserError(f"--targets {args.targets!r}: name at least one target, e.g. P1,P4")
    targets = [get_target(n) for n in names]
    log_root = Path(args.log) / time.strftime("demo-%Y%m%dT%H%M%S")
    try:
        log_root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--log {args.log}: cannot create {log_root} ({exc.strerror})") from None
    trace = log_root / "emulator-trace.csv"
    print(f"starting the emulated board (firmware, plant, IMUs); logs in {log_root}")
    folders: list[tuple[Any, Path | None, str]] = []
    with tempfile.TemporaryDirectory(prefix="demo-emu-") as tmp:
        extra = ["--rig", args.rig] if args.rig else []
        with start_emulator(tmp, trace=trace, extra_args=extra) as emu:
            print(f"board on {emu.port}, simulated IMUs at {emu.imu}")
            # The board boots with its vents open: let the arm settle at rest, where the
            # IMUs are calibrated once for all the runs (as one would strap them on).
            time.sleep(args.settle_before)
            source = open_source(f"sim:{emu.imu}", load_rig(args.rig))
            source.start()
            try:
                folders = _run_all(args, emu, source, targets, log_root)
            finally:
                source.close()
    truth = load_truth(trace)
    print()
    print("errors in deg (setpoint - angle), shoulder/elbow over the trajectory and hold;")
    print("'est' = the IMU estimate the board used, 'true' = the simulated arm")
    print(
        f"{'target':7s}{'type':5s}{'final est':>15s}{'final true':>15s}{'RMS est':>15s}"
        f"{'RMS true':>15s}{'IMU RMS err':>15s}"
    )
    ok = True
    saturated: list[str] = []
    for target, folder, reason in folders:
        if folder is None:
            print(f"{target.name:7s}{target.type:5s}  {reason}")
            ok = False
            continue
        try:
            e = errors(folder, truth)
        except UserError as exc:
            print(f"{target.name:7s}{target.type:5s}  {exc}")
            ok = False
            continue

        def pair(v: np.ndarray, sign: str = "+") -> str:
            return f"{v[0]:{sign}6.1f}/{v[1]:{sign}6.1f}"

        print(
            f"{target.name:7s}{target.type:5s}{pair(e['final_est']):>15s}{pair(e['final_true']):>15s}"
            f"{pair(e['rms_est'], ''):>15s}{pair(e['rms_true'], ''):>15s}"
            f"{pair(e['rms_estimation'], ''):>15s}"
        )
        if e["elbow_saturated"]:
            saturated.append(target.name)
        ok = ok and reason == "completed"
    print()
    if saturated:
        print(
            f"At {', '.join(saturated)} the elbow ended pushing at 100 % and still short of its "
            f"target: at full duty the rig's elbow model settles at {_full_duty_deg(args.rig):.1f}"
            " deg (the paper saw its pi/2 targets fall short)."
        )
    print(f"logs: {log_root} (one folder per target: telemetry.csv, run.json; emulator-trace.csv)")
    return 0 if ok else 1


__all__ = ["cmd_demo", "errors", "load_truth"]
