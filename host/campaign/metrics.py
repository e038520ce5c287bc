"""What one tracked run achieved: joint and wrist errors, step figures, valve chatter, reach.

The campaign judges every run with these functions, from the run's own log
(``telemetry.csv`` + ``run.json``) and, in simulation, from the true arm.
All errors are ``setpoint - angle`` in degrees; the window is the trajectory
and the hold after it (the settle and the return to the start pose before
it are not judged).

    series = load_series(Path("runs/P5-..."), truth=(t, q_true))
    m = run_metrics(series, rig, reach=reachable_ranges(rig))
    m["rms_deg"]["elbow"]

Definitions (the README's metrics table says the same):

- ``rms_deg``: RMS of the joint error over trajectory and hold.
- ``rms_achievable_deg``: the same against the setpoint clipped to the
  range the joint can reach at full duty (:func:`reachable_ranges`), so a
  controller is judged on what the physics allows.
- ``final_deg``: the mean error over the last :data:`FINAL_WINDOW_S` of the
  hold (steady-state error, signed).
- ``overshoot_deg``: how far the joint went past the target in the
  direction of the move (0 if it never did, or if the joint does not move).
- ``rise_s``: 10 % to 90 % of the move from the start to the target angle,
  in the response after the trajectory starts (MATLAB ``stepinfo``'s
  RiseTime, but toward the target instead of the response's final value);
  ``None`` if 90 % is never reached.
- ``settling_s``: time from the trajectory's start after which the error
  stays within :data:`SETTLING_BAND` of the move (at least
  :data:`SETTLING_FLOOR_DEG`); ``None`` if it never settles.
- ``wrist_rms_mm``/``wrist_final_mm``: the distance between the wrist
  positions (forward kinematics) of setpoint and angle.
- ``switches``: how often a pump or valve duty goes between 0 and non-zero,
  summed over channels (chatter wears valves and makes noise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from host.errors import UserError
from host.geometry.kinematics import forward
from host.rig import JOINT_NAMES, N_CHANNELS, Rig, reachable_ranges  # noqa: F401 -- re-exported: what a run is judged against
from host.runlog.read import read_run
from protocol import codec

FINAL_WINDOW_S = 0.25
SETTLING_BAND = 0.02  # of the move, as MATLAB stepinfo's default
SETTLING_FLOOR_DEG = 1.0  # a move of 5 deg is not held to 0.1 deg
MOVE_EPS_RAD = math.radians(0.5)  # a joint that moves less than this "does not move"


@dataclass(frozen=True)
class RunSeries:
    """One run's samples over the judged window and a little before it."""

    t_s: np.ndarray  # (N,) host time since the run started
    setpoint_rad: np.ndarray  # (N, 2)
    estimate_rad: np.ndarray  # (N, 2) what the controller saw (NaN where invalid)
    truth_rad: np.ndarray | None  # (N, 2) the true arm, in simulation
    pump_pct: np.ndarray  # (N, 4)
    vent_pct: np.ndarray  # (N, 4)
    t_traj_s: float  # trajectory start
    t_hold_s: float  # trajectory end = hold start
    t_end_s: float  # end of the hold
    start_rad: np.ndarray  # (2,) setpoint at the trajectory's start
    target_rad: np.ndarray  # (2,) setpoint at its end
    faults: tuple[str, ...] = ()

    def window(self) -> np.ndarray:
        """Boolean mask of the judged samples (trajectory and hold)."""
        return (self.t_s >= self.t_traj_s) & (self.t_s <= self.t_end_s)


def load_series(
    folder: Path, truth: tuple[np.ndarray, np.ndarray] | None = None, t0: float | None = None
) -> RunSeries:
    """Read a run folder; ``truth`` = (time on the run's clock (N,), true angles (N, 2)).

    Through :func:`host.runlog.read.read_run`, the one reader of a run log (a
    last row cut by a killed host is left out there).
    """
    rec = read_run(folder)
    meta = rec.meta
    if "trajectory_start_s" not in meta:
        raise UserError(f"{folder}: the run ended before its trajectory")

    def col(name: str) -> np.ndarray:
        return rec.column(name) if rec.has(name) else np.full(len(rec), math.nan)

    t = col("t_host_s")
    sp = np.column_stack([col("setpoint_s_rad"), col("setpoint_e_rad")])
    est = np.column_stack([col("measured_s_rad"), col("measured_e_rad")])
    pump = np.column_stack([col(f"pump{c}_pct") for c in range(N_CHANNELS)])
    vent = np.column_stack([col(f"vent{c}_pct") for c in range(N_CHANNELS)])
    t_traj = float(meta["trajectory_start_s"])
    t_hold = t_traj + float(meta["trajectory_duration_s"])
    t_end = min(t_hold + float(meta["hold_s"]), float(t[-1]))
    true = None
    if truth is not None:
        tt, qq = truth
        true = np.column_stack([np.interp(t, tt, qq[:, j]) for j in range(2)])
    i0 = int(np.searchsorted(t, t_traj))
    faults: set[str] = set()
    for bits in set(rec.faults.tolist()) - {0}:
        faults.update(codec.fault_names(int(bits)))
    summary = meta.get("summary", {})
    faults.update(summary.get("faults", []) if isinstance(summary, dict) else [])
    return RunSeries(
        t_s=t,
        setpoint_rad=sp,
        estimate_rad=est,
        truth_rad=true,
        pump_pct=pump,
        vent_pct=vent,
        t_traj_s=t_traj,
        t_hold_s=t_hold,
        t_end_s=t_end,
        start_rad=sp[min(i0, len(sp) - 1)],
        target_rad=sp[-1],
        faults=tuple(sorted(faults)),
    )


def rms(x: np.ndarray) -> float:
    """RMS over the finite entries (NaN if there are none)."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x**2))) if x.size else math.nan


def switch_count(duty: np.ndarray) -> int:
    """Transitions between 0 and non-zero, summed over the columns of ``duty`` (N, C)."""
    d = np.asarray(duty, dtype=float)
    if d.ndim == 1:
        d = d[:, None]
    on = d > 0
    ok = np.isfinite(d)
    both = ok[1:] & ok[:-1]
    return int(np.count_nonzero((on[1:] != on[:-1]) & both))


def step_info(
    t: np.ndarray, y: np.ndarray, t0: float, y0: float, y1: float
) -> dict[str, float | None]:
    """Rise time, settling time and overshoot of ``y`` moving from ``y0`` to ``y1`` after ``t0``.

    Times are from ``t0``; overshoot is in the units of ``y``, past ``y1`` in
    the direction of the move. NaN samples are skipped.
    """
    keep = (t >= t0) & np.isfinite(y)
    t, y = t[keep], y[keep]
    move = y1 - y0
    if t.size == 0:
        return {"rise_s": None, "settling_s": None, "overshoot": None}
    if abs(move) < MOVE_EPS_RAD:
        return {"rise_s": None, "settling_s": None, "overshoot": 0.0}
    frac = (y - y0) / move
    overshoot = max(0.0, float(np.max(frac) - 1.0) * abs(move))
    rise: float | None = None
    i10 = np.flatnonzero(frac >= 0.1)
    i90 = np.flatnonzero(frac >= 0.9)
    if i10.size and i90.size:
        rise = float(_cross(t, frac, i90[0], 0.9) - _cross(t, frac, i10[0], 0.1))
    band = max(SETTLING_BAND * abs(move), math.radians(SETTLING_FLOOR_DEG))
    outside = np.flatnonzero(np.abs(y - y1) > band)
    settling: float | None
    if outside.size == 0:
        settling = 0.0
    elif outside[-1] == t.size - 1:
        settling = None
    else:
        settling = float(t[outside[-1] + 1] - t0)
    return {"rise_s": rise, "settling_s": settling, "overshoot": overshoot}


def _cross(t: np.ndarray, frac: np.ndarray, i: int, level: float) -> float:
    """Time at which ``frac`` crosses ``level`` between samples i-1 and i (linear)."""
    if i == 0:
        return float(t[0])
    f0, f1 = frac[i - 1], frac[i]
    a = (level - f0) / (f1 - f0) if f1 != f0 else 1.0
    return float(t[i - 1] + a * (t[i] - t[i - 1]))


def joint_metrics(
    s: RunSeries, angle: np.ndarray, reach: dict[str, tuple[float, float]]
) -> dict[str, Any]:
    """Per-joint figures (degrees, seconds) of ``angle`` (N, 2) against the setpoint."""
    w = s.window()
    final_w = w & (s.t_s >= s.t_end_s - FINAL_WINDOW_S)
    out: dict[str, dict[str, Any]] = {
        k: {}
        for k in (
            "rms_deg",
            "rms_achievable_deg",
            "final_deg",
            "overshoot_deg",
            "rise_s",
            "settling_s",
            "reachable",
        )
    }
    for j, name in enumerate(JOINT_NAMES):
        lo, hi = reach[name]
        err = s.setpoint_rad[w, j] - angle[w, j]
        err_ok = np.clip(s.setpoint_rad[w, j], lo, hi) - angle[w, j]
        out["rms_deg"][name] = math.degrees(rms(err))
        out["rms_achievable_deg"][name] = math.degrees(rms(err_ok))
        fin = s.setpoint_rad[final_w, j] - angle[final_w, j]
        fin = fin[np.isfinite(fin)]
        out["final_deg"][name] = math.degrees(float(np.mean(fin))) if fin.size else math.nan
        info = step_info(s.t_s, angle[:, j], s.t_traj_s, s.start_rad[j], s.target_rad[j])
        ov = info["overshoot"]
        out["overshoot_deg"][name] = math.degrees(ov) if ov is not None else math.nan
        out["rise_s"][name] = info["rise_s"]
        out["settling_s"][name] = info["settling_s"]
        tol = math.radians(0.1)
        out["reachable"][name] = bool(lo - tol <= s.target_rad[j] <= hi + tol)
    return out


def wrist_errors_mm(s: RunSeries, angle: np.ndarray, rig: Rig) -> tuple[float, float]:
    """(RMS over the window, final) distance in mm between desired and achieved wrist."""
    w = s.window()
    d = wrist_path(s.setpoint_rad[w], rig) - wrist_path(angle[w], rig)
    dist = np.linalg.norm(d, axis=1) * 1000.0
    final = dist[np.isfinite(dist)]
    return rms(dist), (float(final[-1]) if final.size else math.nan)


def wrist_path(q: np.ndarray, rig: Rig) -> np.ndarray:
    """Wrist positions (N, 3) in m for joint angles (N, 2); NaN rows stay NaN."""
    g = rig.geometry
    return forward(q[:, 0], q[:, 1], g.upper_arm_m, g.forearm_m)


def run_metrics(s: RunSeries, rig: Rig, reach: dict[str, tuple[float, float]]) -> dict[str, Any]:
    """Every figure of one run, from the estimate and (``true``) from the true arm."""
    out = joint_metrics(s, s.estimate_rad, reach)
    out["wrist_rms_mm"], out["wrist_final_mm"] = wrist_errors_mm(s, s.estimate_rad, rig)
    w = s.window()
    w[:-1] |= w[1:]  # a switch into the window's first sample counts
    out["switches"] = switch_count(s.pump_pct[w]) + switch_count(s.vent_pct[w])
    out["faults"] = list(s.faults)
    if s.truth_rad is not None:
        true = joint_metrics(s, s.truth_rad, reach)
        true["wrist_rms_mm"], true["wrist_final_mm"] = wrist_errors_mm(s, s.truth_rad, rig)
        out["true"] = true
    return out


def _stats(values: list[float]) -> tuple[float, float]:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if not v.size:
        return math.nan, math.nan
    return float(np.mean(v)), float(np.std(v, ddof=1)) if v.size > 1 else 0.0


def aggregate(reps: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean over repetitions (same keys as one run) plus ``spread`` (sample std) and ``reps``."""
    out: dict[str, Any] = {}
    spread: dict[str, Any] = {}
    first = reps[0]
    for key, value in first.items():
        if key in ("faults", "reachable", "rep", "exit_reason"):
            continue
        if isinstance(value, dict) and key != "true":
            out[key], spread[key] = {}, {}
            for name in value:
                out[key][name], spread[key][name] = _stats([r[key][name] for r in reps])
        elif isinstance(value, int | float):
            out[key], spread[key] = _stats([r[key] for r in reps])
    out["reachable"] = first["reachable"]
    if "true" in first:
        out["true"] = {k: v for k, v in aggregate([r["true"] for r in reps]).items() if k != "reps"}
    out["faults"] = sorted({f for r in reps for f in r["faults"]}) if "faults" in first else []
    out["spread"] = spread
    out["reps"] = reps
    return out
