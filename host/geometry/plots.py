"""Figures for the kinematics commands: workspace (paper Fig. 3), sub-Jacobian
determinants with singular points (Fig. 4) and a planned trajectory.

Figures are drawn on matplotlib's Agg canvas directly (no pyplot, no global
backend switch), so they render the same on a headless CI machine.

    >>> save_workspace(Workspace.from_rig(rig), check_all(0.07, 0.07), "ws.png")  # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from host.figure import save_figure
from host.geometry.kinematics import Singularity, sub_determinants
from host.geometry.targets import TargetCheck
from host.geometry.trajectory import INFANT_AVERAGE_WRIST_SPEED_M_S, Plan
from host.geometry.workspace import Workspace

_MM = 1e3


def save_workspace(ws: Workspace, checks: Sequence[TargetCheck], path: str | Path) -> Path:
    """Workspace surface (left) and the target points on it (right), in mm."""
    fig = Figure(figsize=(11, 5))
    pts = ws.points_m * _MM
    for k, title in enumerate(("Reachable wrist surface (alpha shape)", "Target points")):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        ax.plot_trisurf(
            pts[:, 0],
            pts[:, 1],
            pts[:, 2],
            triangles=ws.triangles,
            color="tab:blue",
            alpha=0.55 if k == 0 else 0.15,
            linewidth=0.1,
            edgecolor="tab:blue" if k == 0 else "none",
        )
        ax.scatter([0], [0], [0], color="black", s=20)  # shoulder
        if k == 1:
            for c in checks:
                fk = np.asarray(c.xyz_fk_m) * _MM
                color = "tab:red" if c.consistent else "tab:orange"
                ax.scatter(*fk, color=color, s=30, depthshade=False)
                ax.text(*fk, f" {c.target.name}", fontsize=8)
                if not c.consistent:
                    printed = np.asarray(c.target.xyz_paper_m) * _MM
                    ax.scatter(*printed, facecolors="none", edgecolors=color, s=40)
                    ax.text(*printed, f" {c.target.name} as printed", fontsize=7, color=color)
        ax.set_xlabel("X (mm)")
        ax.set_ylabel("Y (mm)")
        ax.set_zlabel("Z (mm)")
        ax.set_title(title, fontsize=10)
        ax.view_init(elev=25, azim=35)
    if any(not c.consistent for c in checks):
        fig.text(
            0.5,
            0.02,
            "Orange: printed coordinates disagree with FK of the joint angles "
            "(hollow marker: as printed in Table III).",
            ha="center",
            fontsize=8,
        )
    return save_figure(fig, path)


_CONFIG_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")


def angle_label(theta_rad: float) -> str:
    """A joint angle as the paper writes it: 0, pi/4, pi/2... (mathtext), else degrees."""
    for num, den, text in (
        (0, 1, "0"),
        (1, 4, r"\pi/4"),
        (1, 2, r"\pi/2"),
        (3, 4, r"3\pi/4"),
        (1, 1, r"\pi"),
    ):
        if abs(theta_rad - np.pi * num / den) < 1e-6:
            return text
    return f"{np.degrees(theta_rad):.1f}^\\circ"


def config_label(s: Singularity) -> str:
    return f"$({angle_label(s.theta_s_rad)}, {angle_label(s.theta_e_rad)})$"


def save_singularities(
    upper_arm_m: float,
    forearm_m: float,
    shoulder_range_rad: tuple[float, float],
    elbow_range_rad: tuple[float, float],
    singularities: Sequence[Singularity],
    path: str | Path,
    samples_per_axis: int = 91,
) -> Path:
    """det J1, det J2, det J3 (mm^2) over the joint range, zero curves and singular points.

    Each panel marks the configurations where its own determinant vanishes
    (``Singularity.vanishing``), one marker shape per configuration across the
    panels; a configuration is not drawn where that panel's determinant is far
    from zero (det J1 is 4900 mm^2 at the flexed-elbow configurations).
    """
    fig = singularities_figure(
        upper_arm_m,
        forearm_m,
        shoulder_range_rad,
        elbow_range_rad,
        singularities,
        samples_per_axis,
    )
    return save_figure(fig, path)


def singularities_figure(
    upper_arm_m: float,
    forearm_m: float,
    shoulder_range_rad: tuple[float, float],
    elbow_range_rad: tuple[float, float],
    singularities: Sequence[Singularity],
    samples_per_axis: int = 91,
) -> Figure:
    """The figure :func:`save_singularities` writes; marker ``gid`` = ``"singular:J1:<index>"``."""
    ts, te = np.meshgrid(
        np.linspace(*shoulder_range_rad, samples_per_axis),
        np.linspace(*elbow_range_rad, samples_per_axis),
    )
    dets = sub_determinants(ts, te, upper_arm_m, forearm_m) * _MM**2
    fig = Figure(figsize=(13, 5.0))
    handles: dict[int, Any] = {}
    for k, name in enumerate(("J1", "J2", "J3")):
        ax = fig.add_subplot(1, 3, k + 1)
        d = dets[..., k]
        lim = float(np.max(np.abs(d))) or 1.0
        mesh = ax.pcolormesh(ts, te, d, cmap="RdBu_r", vmin=-lim, vmax=lim, shading="auto")
        if np.min(d) < 0 < np.max(d):
            ax.contour(ts, te, d, levels=[0.0], colors="black", linewidths=1.0)
        here = [(i, s) for i, s in enumerate(singularities) if name in s.vanishing]
        for i, s in here:
            (line,) = ax.plot(
                s.theta_s_rad,
                s.theta_e_rad,
                _CONFIG_MARKERS[i % len(_CONFIG_MARKERS)],
                ms=10,
                mfc="gold",
                mec="black",
                mew=1.2,
                clip_on=False,
                zorder=5,
                gid=f"singular:{name}:{i}",
            )
            handles.setdefault(i, line)
        ax.set_xlabel(r"$\theta_s$ (rad)")
        ax.set_ylabel(r"$\theta_e$ (rad)")
        where = ", ".join(config_label(s) for _i, s in here) or "nowhere in the range"
        ax.set_title(f"det {name} (mm$^2$)\nsingular at {where}", fontsize=9)
        ax.margins(0.04)
        ax.set_xlim(shoulder_range_rad[0] - 0.06, shoulder_range_rad[1] + 0.06)
        ax.set_ylim(elbow_range_rad[0] - 0.06, elbow_range_rad[1] + 0.06)
        fig.colorbar(mesh, ax=ax)
    labels = [
        f"{config_label(s)}: det {', '.join(s.vanishing)} = 0"
        for i, s in enumerate(singularities)
        if i in handles
    ]
    fig.legend(
        [handles[i] for i in sorted(handles)],
        labels,
        loc="lower center",
        ncol=min(4, max(1, len(labels))),
        fontsize=8,
        title=r"singular configurations $(\theta_s, \theta_e)$, each drawn where it is singular",
        title_fontsize=8,
        frameon=False,
    )
    fig.suptitle("Sub-Jacobian determinants (paper Fig. 4)", fontsize=10)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    return fig


def save_trajectory(p: Plan, path: str | Path, samples: int = 400) -> Path:
    """Joint angles, velocities, accelerations and wrist speed against time."""
    t = np.linspace(0.0, p.duration_s, samples)
    q, qd, qdd = p.sample(t)
    _, speed = p.wrist(t)
    fig = Figure(figsize=(8, 9))
    axes = [fig.add_subplot(4, 1, i + 1) for i in range(4)]
    rows = ((q, "angle (rad)"), (qd, "velocity (rad/s)"), (qdd, "acceleration (rad/s$^2$)"))
    for ax, (y, label) in zip(axes, rows, strict=False):
        ax.plot(t, y[:, 0], label=r"shoulder $\theta_s$")
        ax.plot(t, y[:, 1], label=r"elbow $\theta_e$")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    ax = axes[3]
    ax.plot(t, speed * _MM, color="tab:green", label="wrist speed")
    ax.axhline(
        p.max_wrist_speed_m_s * _MM,
        color="tab:red",
        ls="--",
        lw=1,
        label=f"peak limit {p.max_wrist_speed_m_s * _MM:.1f} mm/s",
    )
    ax.axhline(
        p.average_wrist_speed_m_s * _MM,
        color="tab:green",
        ls=":",
        lw=1,
        label=f"average {p.average_wrist_speed_m_s * _MM:.1f} mm/s",
    )
    ax.axhline(
        INFANT_AVERAGE_WRIST_SPEED_M_S * _MM,
        color="gray",
        ls=":",
        lw=1,
        label=f"infant average {INFANT_AVERAGE_WRIST_SPEED_M_S * _MM:.0f} mm/s",
    )
    ax.set_ylabel("wrist speed (mm/s)")
    ax.set_xlabel("time (s)")
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)
    fig.suptitle(
        f"Trajectory to {p.target}: T = {p.duration_s:.3f} s ({p.duration_limited_by})", fontsize=10
    )
    fig.tight_layout()
    return save_figure(fig, path)
