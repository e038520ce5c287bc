"""The campaign's figures, drawn from its own runs: the paper's Fig. 9 and 10 and more.

Every function takes the runs grouped as ``{controller: {target: [RunSeries, ...]}}``
and writes one PNG. With several controllers the panels stand side by side
on the same axes, so a reader compares like with like.

- :func:`wrist_paths` -- Fig. 9: desired vs achieved wrist paths in 3D, all targets.
- :func:`joint_error` -- Fig. 10: mean absolute joint error vs time, per target.
- :func:`target_detail` -- one target: joint tracking and the PWM duties over time.
- :func:`imu_vs_truth` -- the IMU estimate against the true angle (the paper's motion capture).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from host.campaign.metrics import RunSeries, wrist_path
from host.figure import save_figure
from host.rig import JOINT_NAMES, Rig

Runs = Mapping[str, Mapping[str, Sequence[RunSeries]]]
_COLORS = ("C0", "C1", "C2", "C3", "C4", "C5", "C6", "C7", "C8", "C9")


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_figure(fig, path, 110)


def _achieved(s: RunSeries) -> np.ndarray:
    """The true angle where the simulation knows it, otherwise the IMU estimate."""
    return s.truth_rad if s.truth_rad is not None else s.estimate_rad


def target_names(runs: Runs) -> list[str]:
    names: list[str] = []
    for per_target in runs.values():
        names += [t for t in per_target if t not in names]
    return sorted(names)


def wrist_paths(runs: Runs, rig: Rig, path: Path) -> Path:
    """Fig. 9: per controller, every target's desired (dashed) and achieved wrist paths."""
    ctrls = list(runs)
    fig = Figure(figsize=(5.2 * len(ctrls), 5.0))
    targets = target_names(runs)
    for k, ctrl in enumerate(ctrls):
        ax = fig.add_subplot(1, len(ctrls), k + 1, projection="3d")
        for i, name in enumerate(targets):
            color = _COLORS[i % len(_COLORS)]
            labelled = False
            for s in runs[ctrl].get(name, ()):
                w = s.window()
                want = wrist_path(s.setpoint_rad[w], rig) * 1000
                got = wrist_path(_achieved(s)[w], rig) * 1000
                if len(want) == 0:  # a run stopped before its trajectory: nothing to draw
                    continue
                if not labelled:
                    labelled = True
                    ax.plot(*want.T, "--", color=color, lw=1.4)
                    ax.text(*want[-1], f" {name}", color=color, fontsize=8)
                ax.plot(*got.T, "-", color=color, lw=0.8, alpha=0.6)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_zlabel("z (mm)")
        ax.set_title(f"{ctrl}: desired (dashed) vs achieved wrist paths")
        ax.view_init(elev=22, azim=35)
    fig.tight_layout()
    return _save(fig, path)


def _mean_abs_error(group: Sequence[RunSeries], grid: np.ndarray) -> np.ndarray:
    """Mean over repetitions of |setpoint - achieved| (deg) on a grid of time since the start."""
    errs = []
    for s in group:
        t = s.t_s - s.t_traj_s
        e = np.degrees(np.abs(s.setpoint_rad - _achieved(s)))
        errs.append(np.column_stack([np.interp(grid, t, e[:, j]) for j in range(2)]))
    return np.nanmean(np.stack(errs), axis=0)


def joint_error(runs: Runs, path: Path) -> Path:
    """Fig. 10: mean absolute joint error vs time from the trajectory's start, per target."""
    ctrls = list(runs)
    targets = target_names(runs)
    fig = Figure(figsize=(5.0 * len(ctrls), 6.0))
    axes = fig.subplots(2, len(ctrls), squeeze=False, sharex=True, sharey="row")
    for k, ctrl in enumerate(ctrls):
        for i, name in enumerate(targets):
            # a run stopped before its trajectory has no error curve to add
            group = [s for s in runs[ctrl].get(name, ()) if s.t_end_s > s.t_traj_s and len(s.t_s)]
            if not group:
                continue
            end = min(s.t_end_s - s.t_traj_s for s in group)
            grid = np.linspace(0.0, end, 400)
            e = _mean_abs_error(group, grid)
            for j in range(2):
                axes[j][k].plot(grid, e[:, j], color=_COLORS[i % len(_COLORS)], lw=1.1, label=name)
        for j, joint in enumerate(JOINT_NAMES):
            ax = axes[j][k]
            ax.set_title(f"{ctrl}: {joint}", fontsize=10)
            ax.set_ylabel("mean |error| (deg)")
            ax.grid(alpha=0.3)
        axes[1][k].set_xlabel("time since the trajectory started (s)")
    axes[0][0].legend(fontsize=7, ncol=4)
    fig.tight_layout()
    return _save(fig, path)


def target_detail(runs: Runs, target: str, path: Path) -> Path:
    """One target, first repetition: joint angles (setpoint, estimate, truth) and duties."""
    ctrls = [c for c in runs if runs[c].get(target)]
    fig = Figure(figsize=(5.0 * len(ctrls), 7.0))
    axes = fig.subplots(3, len(ctrls), squeeze=False, sharex=True)
    for k, ctrl in enumerate(ctrls):
        s = runs[ctrl][target][0]
        t = s.t_s - s.t_traj_s
        for j, joint in enumerate(JOINT_NAMES):
            ax = axes[j][k]
            ax.plot(t, np.degrees(s.setpoint_rad[:, j]), "k--", lw=1.0, label="setpoint")
            ax.plot(t, np.degrees(s.estimate_rad[:, j]), color="C0", lw=1.0, label="IMU estimate")
            if s.truth_rad is not None:
                ax.plot(t, np.degrees(s.truth_rad[:, j]), color="C3", lw=0.9, label="true")
            ax.set_ylabel(f"{joint} (deg)")
            ax.set_title(f"{ctrl}: {target} {joint}", fontsize=10)
            ax.grid(alpha=0.3)
        ax = axes[2][k]
        for ch in range(s.pump_pct.shape[1]):
            if np.nanmax(s.pump_pct[:, ch], initial=0) > 0:
                ax.plot(t, s.pump_pct[:, ch], lw=0.8, label=f"pump {ch}")
        for ch in range(s.vent_pct.shape[1]):
            if np.nanmin(s.vent_pct[:, ch], initial=100) < 100:
                ax.plot(t, -s.vent_pct[:, ch], lw=0.8, ls=":", label=f"vent {ch}")
        ax.set_ylabel("pump duty, vent open\n(%, vents drawn down)")
        ax.set_xlabel("time since the trajectory started (s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


def imu_vs_truth(runs: Runs, path: Path) -> Path:
    """Estimated against true joint angles over every run (the paper's motion-capture check)."""
    fig = Figure(figsize=(9.0, 4.2))
    axes = fig.subplots(1, 2, squeeze=False)[0]
    for j, joint in enumerate(JOINT_NAMES):
        ax = axes[j]
        lo, hi = math.inf, -math.inf
        for k, ctrl in enumerate(runs):
            for group in runs[ctrl].values():
                for s in group:
                    if s.truth_rad is None:
                        continue
                    w = s.window()
                    x, y = np.degrees(s.truth_rad[w, j]), np.degrees(s.estimate_rad[w, j])
                    if not np.isfinite(x).any():
                        continue  # a run that ended before its trajectory (a failed one)
                    ax.plot(x, y, ".", ms=1.0, color=_COLORS[k % len(_COLORS)], alpha=0.4)
                    lo, hi = min(lo, np.nanmin(x)), max(hi, np.nanmax(x))
        if math.isfinite(lo):
            ax.plot([lo, hi], [lo, hi], "k-", lw=0.8)
        ax.set_xlabel(f"true {joint} (deg)")
        ax.set_ylabel(f"IMU estimate {joint} (deg)")
        ax.set_title(f"{joint}: IMU estimate vs the simulated arm", fontsize=10)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)
