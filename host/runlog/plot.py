"""One run as a person reads it: joint tracking, PWM duties and the board's state over time.

The figure of ``softwear plot RUN_DIR``, drawn from the run's own folder
(:func:`host.runlog.read.read_run`), on the log's clock (``t_host_s``):

- per joint, the setpoint, the angle the controller saw (the IMU estimate;
  gaps where a sample was invalid) and, in simulation, the true arm
  (``truth.csv``), in degrees;
- under each joint, the duties of the pumps and vents of its actuator's
  channels (from the rig in ``run.json``): pumps drawn up, vents drawn down,
  as in the campaign's per-target figure;
- at the bottom, the board's state as coloured spans, with the sticky faults
  named over the spans where they were set; fault spans are shaded on every
  panel, and the run's phases (back to the start pose, settle, trajectory,
  hold) are marked at the top.

Every line carries a ``gid`` (``"elbow:setpoint"``, ``"duty:pump2"``,
``"state:STREAMING"``, ``"fault:STALE_MEASUREMENT"``...) so tests can find it.

    save_run_plot(read_run(Path("runs/20261216T190039-P4")), "p4.png")
"""

from __future__ import annotations

import textwrap
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TypeVar

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Patch
from matplotlib.ticker import FuncFormatter

from host.figure import save_figure
from host.rig import JOINT_NAMES, N_CHANNELS
from host.runlog.read import RunRecord
from protocol import codec

_JOINT_SUFFIX = {"shoulder": "s", "elbow": "e"}
_CHANNEL_COLORS = ("C0", "C1", "C2", "C4")
_STATE_COLORS = {
    "": "#ffffff",  # no TELEMETRY yet
    "IDLE": "#bdbdbd",
    "CONFIGURED": "#d9d9d9",
    "ARMED": "#fdd49e",
    "STREAMING": "#a1d99b",
    "OPEN_LOOP": "#9ecae1",
    "FAULT": "#fcbba1",
}
_FAULT_SHADE = "#d62728"

V = TypeVar("V")


def spans(t: np.ndarray, values: Sequence[V]) -> Iterator[tuple[float, float, V]]:
    """(start, end, value) of each run of equal values; a row lasts until the next one."""
    n = len(t)
    if n == 0:
        return
    dt = float(np.median(np.diff(t))) if n > 1 else 0.01
    start = 0
    for i in range(1, n + 1):
        if i == n or values[i] != values[start]:
            end = float(t[i]) if i < n else float(t[-1]) + dt
            yield float(t[start]), end, values[start]
            start = i


def channel_groups(meta: dict[str, object]) -> list[tuple[str, list[int]]]:
    """Per joint, the board channels its actuator drives (from the rig in ``run.json``)."""
    rig = meta.get("rig")
    acts = rig.get("actuators") if isinstance(rig, dict) else None
    groups: list[tuple[str, list[int]]] = []
    if isinstance(acts, dict):
        for joint in JOINT_NAMES:
            chans = (
                acts.get(joint, {}).get("channels") if isinstance(acts.get(joint), dict) else None
            )
            if isinstance(chans, list) and all(
                isinstance(c, int) and 0 <= c < N_CHANNELS for c in chans
            ):
                groups.append((joint, list(chans)))
    if len(groups) != len(JOINT_NAMES):
        return [("all channels", list(range(N_CHANNELS)))]  # a rig we cannot read: show all
    return groups


def _phases(meta: dict[str, object]) -> list[tuple[float, str]]:
    """(start time, name) of the run's phases that ``run.json`` records."""
    try:
        t_traj = float(meta["trajectory_start_s"])  # type: ignore[arg-type]
        dur = float(meta["trajectory_duration_s"])  # type: ignore[arg-type]
    except (KeyError, TypeError, ValueError):
        return []
    out = [(0.0, "to start pose")]
    back = meta.get("return_to_start_s")
    if isinstance(back, int | float) and 0 < back < t_traj:
        out.append((float(back), "settle"))
    out += [(t_traj, "trajectory"), (t_traj + dur, "hold")]
    return out


def _title(rec: RunRecord) -> str:
    m = rec.meta
    # run.json's "controller" is the law that ran; its "rig" is the file's text, which names
    # the file's law even when a campaign ran another (older logs have only that)
    head = [f"target {m.get('target', '?')}"]
    if m.get("controller"):
        head.append(f"controller {m['controller']}")
    if m.get("port"):
        head.append(f"port {m['port']}")
    reason = str(m.get("exit_reason", "running"))
    if reason == "running":
        reason = "running (the run never finished: the host was stopped or is still running)"
    where = Path(*rec.folder.resolve().parts[-4:])
    lines = [f"{where}: " + ", ".join(head), f"exit: {reason}"]
    late = exit_faults(rec)
    if late:
        lines.append(
            "faults at exit (reported after the log's last row, marked X): " + ", ".join(late)
        )
    if rec.cut_rows:
        lines.append("its last row was cut short (the writer was stopped) and is left out")
    return "\n".join(textwrap.fill(x, 120) for x in lines)


def run_figure(rec: RunRecord) -> Figure:
    """The figure of one run (see the module's docstring)."""
    t = rec.t_s
    groups = channel_groups(rec.meta)
    per_joint = groups[0][0] != "all channels"
    rows: list[tuple[str, str, list[int]]] = []  # (kind, joint or group, channels)
    for j, joint in enumerate(JOINT_NAMES):
        rows.append(("angle", joint, []))
        if per_joint:
            rows.append(("duty", *groups[j]))
    if not per_joint:
        rows.append(("duty", *groups[0]))
    rows.append(("state", "", []))
    ratios = [3.0 if k == "angle" else 2.0 if k == "duty" else 0.7 for k, _n, _c in rows]
    fig = Figure(figsize=(11, 2.0 + 1.9 * sum(ratios) / 2.5))
    gs = fig.add_gridspec(len(rows), 1, height_ratios=ratios, hspace=0.12)
    axes: list[Axes] = []
    for i in range(len(rows)):
        axes.append(fig.add_subplot(gs[i], sharex=axes[0] if axes else None))

    fault_bits = rec.faults
    fault_spans = [(a, b, int(v)) for a, b, v in spans(t, [int(x) for x in fault_bits]) if v]
    truth = rec.truth
    for ax, (kind, name, chans) in zip(axes, rows, strict=True):
        if kind == "angle":
            _angles(ax, rec, t, name, truth)
        elif kind == "duty":
            _duties(ax, rec, t, name, chans)
        else:
            _states(ax, rec, t, fault_spans)
        for a, b, bits in fault_spans:
            ax.axvspan(a, b, color=_FAULT_SHADE, alpha=0.12, lw=0, gid=f"faultspan:{bits}")
        ax.grid(alpha=0.3)
        if ax is not axes[-1]:
            ax.tick_params(labelbottom=False)
    for t0, name in _phases(rec.meta):
        for ax in axes[:-1]:
            ax.axvline(t0, color="0.45", lw=0.8, ls=":", gid=f"phase:{name}")
        at = max(t0, float(t[0]))  # the first phase starts before the first row
        if at <= t[-1]:
            axes[0].annotate(
                name,
                (at, 1.0),
                xycoords=("data", "axes fraction"),
                xytext=(2, 2),
                textcoords="offset points",
                fontsize=7,
                color="0.3",
                va="bottom",
            )
    axes[-1].set_xlabel("time since the run started (s, host clock)")
    axes[0].set_xlim(float(t[0]), float(t[-1]))
    fig.suptitle(_title(rec), fontsize=9, x=0.07, ha="left", y=0.995, va="top")
    fig.subplots_adjust(left=0.08, right=0.85, top=1 - 0.75 / fig.get_figheight(), bottom=0.06)
    return fig


def _angles(
    ax: Axes,
    rec: RunRecord,
    t: np.ndarray,
    joint: str,
    truth: tuple[np.ndarray, np.ndarray] | None,
) -> None:
    sfx = _JOINT_SUFFIX[joint]
    ax.plot(
        t,
        np.degrees(rec.column(f"setpoint_{sfx}_rad")),
        "k--",
        lw=1.1,
        label="setpoint",
        gid=f"{joint}:setpoint",
    )
    if rec.has(f"measured_{sfx}_rad"):
        ax.plot(
            t,
            np.degrees(rec.column(f"measured_{sfx}_rad")),
            color="C0",
            lw=1.0,
            label="IMU estimate",
            gid=f"{joint}:estimate",
        )
    if truth is not None:
        tt, qq = truth
        keep = (tt >= t[0]) & (tt <= t[-1])
        j = JOINT_NAMES.index(joint)
        ax.plot(
            tt[keep],
            np.degrees(qq[keep, j]),
            color="C3",
            lw=1.0,
            label="true (simulated)",
            gid=f"{joint}:true",
        )
    ax.set_ylabel(f"{joint} (deg)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.005, 1.0), borderaxespad=0.0)


def _duties(ax: Axes, rec: RunRecord, t: np.ndarray, name: str, chans: list[int]) -> None:
    for c in chans:
        color = _CHANNEL_COLORS[c % len(_CHANNEL_COLORS)]
        if rec.has(f"pump{c}_pct"):
            ax.plot(
                t,
                rec.column(f"pump{c}_pct"),
                color=color,
                lw=0.9,
                drawstyle="steps-post",
                label=f"pump {c}",
                gid=f"duty:pump{c}",
            )
        if rec.has(f"vent{c}_pct"):
            ax.plot(
                t,
                -rec.column(f"vent{c}_pct"),
                color=color,
                lw=0.9,
                ls=":",
                drawstyle="steps-post",
                label=f"vent {c}",
                gid=f"duty:vent{c}",
            )
    ax.axhline(0.0, color="0.2", lw=0.6)
    ax.set_ylim(-108, 108)
    ax.set_yticks([-100, -50, 0, 50, 100])
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _p: f"{abs(v):g}"))
    label = f"{name} actuator" if name in JOINT_NAMES else name
    ax.set_ylabel(f"{label} (%)\npump up, vent down", fontsize=8)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.005, 1.0), borderaxespad=0.0)


def _states(
    ax: Axes, rec: RunRecord, t: np.ndarray, fault_spans: list[tuple[float, float, int]]
) -> None:
    seen: list[str] = []
    for start, end, state in spans(t, rec.state):
        name = str(state)
        ax.broken_barh(
            [(start, end - start)],
            (0.0, 1.0),
            facecolors=_STATE_COLORS.get(name, "#c7e9c0"),
            edgecolor="0.5" if name == "" else "none",
            hatch="//" if name == "" else None,
            lw=0.5,
            gid=f"state:{name or 'none'}",
        )
        if name not in seen:
            seen.append(name)
    for start, end, bits in fault_spans:
        names = codec.fault_names(bits)
        ax.broken_barh(
            [(start, end - start)],
            (0.0, 0.35),
            facecolors=_FAULT_SHADE,
            gid="fault:" + ",".join(names),
        )
        ax.text(
            start,
            0.68,
            " " + ", ".join(names),
            fontsize=7,
            va="center",
            ha="left",
            clip_on=True,
        )
    late = exit_faults(rec)
    if late:  # the board reported them after the log's last row (the host stopped on them)
        ax.plot(
            [float(t[-1])],
            [0.5],
            "X",
            color=_FAULT_SHADE,
            ms=9,
            clip_on=False,
            gid="exitfault:" + ",".join(late),
        )
    ax.set_ylim(0, 1)
    ax.set_yticks([])
    ax.set_ylabel("board", fontsize=8)
    handles = [
        Patch(
            facecolor=_STATE_COLORS.get(s, "#c7e9c0"),
            edgecolor="0.5",
            hatch="//" if s == "" else None,
            label=s or "no telemetry",
        )
        for s in seen
    ]
    if fault_spans or late:
        handles.append(Patch(facecolor=_FAULT_SHADE, label="fault set"))
    ax.legend(
        handles=handles,
        fontsize=7,
        loc="upper left",
        bbox_to_anchor=(1.005, 1.3),
        borderaxespad=0.0,
    )


def exit_faults(rec: RunRecord) -> list[str]:
    """Faults the run's summary names that the log's last row does not show."""
    summary = rec.meta.get("summary")
    names = summary.get("faults", []) if isinstance(summary, dict) else []
    shown = set(codec.fault_names(int(rec.faults[-1])))
    return [str(n) for n in names if n not in shown] if isinstance(names, list) else []


def save_run_plot(rec: RunRecord, path: str | Path, dpi: int = 110) -> Path:
    """Write the run's figure; a path that cannot be written is a :class:`UserError`."""
    return save_figure(run_figure(rec), path, dpi)


def fault_summary(rec: RunRecord) -> list[str]:
    """One line per fault span: when it was set and which faults, for the command's output."""
    out = []
    for a, b, bits in spans(rec.t_s, [int(x) for x in rec.faults]):
        if bits:
            out.append(f"{a:.2f}-{b:.2f} s: {', '.join(codec.fault_names(int(bits)))}")
    return out


__all__ = ["channel_groups", "fault_summary", "run_figure", "save_run_plot", "spans"]
