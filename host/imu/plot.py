"""The figure of a recording's joint angles (``softwear angles --plot F.png``).

One panel per joint, angle in degrees against time since the calibration
instant. A sample without a valid angle (a sensor stale for longer than the
rig's ``[imu] stall_timeout_s``) is a break in the line and a shaded span, so
gaps are seen, never bridged; the joint's range from the rig is drawn dashed,
so an angle outside it (a sensor slipped or mounted the wrong way) stands out.
Drawn on matplotlib's Agg canvas (no pyplot), as the other figures are.

    fig = angles_figure(t_s, theta_rad, valid, rig, title="upper.csv + forearm.csv")
    save_figure(fig, "angles.png")        # host.figure
"""

from __future__ import annotations

import math

import numpy as np
from matplotlib.figure import Figure

from host.rig import Rig

JOINTS = ("shoulder", "elbow")
_SYMBOL = {"shoulder": r"$\theta_s$", "elbow": r"$\theta_e$"}


def invalid_spans(t_s: np.ndarray, valid: np.ndarray) -> list[tuple[float, float]]:
    """(start, end) seconds of each run of invalid samples; a run covers its samples'
    whole periods, so one lost sample is a span one period wide."""
    bad = ~np.asarray(valid, bool)
    if bad.size == 0:
        return []
    period = float(np.median(np.diff(t_s))) if t_s.size > 1 else 0.0
    edges = np.diff(np.concatenate([[0], bad.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [(float(t_s[a]), float(t_s[b]) + period) for a, b in zip(starts, ends, strict=True)]


def angles_figure(
    t_s: np.ndarray, theta_rad: np.ndarray, valid: np.ndarray, rig: Rig, title: str = ""
) -> Figure:
    """Shoulder and elbow angle (deg) over time (s); line labels are the joint names."""
    fig = Figure(figsize=(9, 5.5))
    axes = fig.subplots(2, 1, sharex=True)
    for k, (ax, joint) in enumerate(zip(axes, JOINTS, strict=True)):
        ok = np.asarray(valid[:, k], bool)
        deg = np.where(ok, np.degrees(theta_rad[:, k]), np.nan)
        ax.plot(t_s, deg, color="tab:blue", linewidth=1.2, label=joint)
        spans = invalid_spans(t_s, ok)
        for i, (a, b) in enumerate(spans):
            ax.axvspan(
                a,
                b,
                color="tab:red",
                alpha=0.18,
                linewidth=0,
                label="no valid angle" if i == 0 else None,
            )
        j = rig.joints[joint]
        for limit in (j.min_rad, j.max_rad):
            ax.axhline(math.degrees(limit), color="0.5", linestyle="--", linewidth=0.8)
        missing = int((~ok).sum())
        share = 100.0 * ok.mean() if ok.size else 0.0
        ax.set_ylabel(f"{joint} {_SYMBOL[joint]} (deg)")
        ax.set_title(
            f"{joint}: {share:.1f} % valid, {missing} samples without an angle in "
            f"{len(spans)} gap{'s' if len(spans) != 1 else ''}; dashed: joint range",
            fontsize=9,
            loc="left",
        )
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time since calibration (s)")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig
