"""The campaign report: ``report.md`` and a self-contained ``report.html`` beside ``metrics.json``.

Both say what was run (rig, controllers, seed, engine, version, wall time),
give the metrics table (mean +- sample standard deviation over repetitions),
show the figures drawn from the runs (:mod:`host.campaign.figures`) and
state which of the paper's findings the runs reproduce, with the numbers.
The HTML embeds its figures, so it can be mailed or archived as one file.

    write_report(Path("out"), metrics, runs, rig)
"""

from __future__ import annotations

import base64
import html
import math
from pathlib import Path
from typing import Any

from host.campaign import figures
from host.campaign.figures import Runs
from host.geometry.targets import get_target
from host.rig import JOINT_NAMES, Rig

# The paper's two findings (Sec. V, Fig. 10) and the targets they are about.
SMALL_ERROR_TARGETS = ("P1", "P3", "P4", "P6", "P7")  # elbow flexion within pi/4
LARGE_ELBOW_TARGETS = ("P2", "P5", "P8")  # elbow at pi/2: out of the board's reach


def _fmt(mean: Any, spread: Any = None, digits: int = 2, n: int = 2) -> str:
    """``mean ± spread``; the mean alone where there is no spread (one repetition: n = 1)."""
    if mean is None or (isinstance(mean, float) and not math.isfinite(mean)):
        return "-"
    text = f"{mean:.{digits}f}"
    if n >= 2 and spread is not None and isinstance(spread, float) and math.isfinite(spread):
        text += f" ± {spread:.{digits}f}"
    return text


def _judged(agg: dict[str, Any]) -> dict[str, Any]:
    """The figures from the true arm where known (simulation), else from the IMU estimate."""
    return agg.get("true", agg)


def from_true_arm(metrics: dict[str, Any]) -> bool:
    """Whether every target's figures have the true arm (a simulation), not only the estimate."""
    aggs = [a for per in metrics["controllers"].values() for a in per["targets"].values()]
    return bool(aggs) and all("true" in a for a in aggs)


COLUMNS = (
    "target",
    "type",
    "n",
    "failed",
    "reachable s/e",
    "RMS s (deg)",
    "RMS e (deg)",
    "achievable RMS s/e (deg)",
    "final s/e (deg)",
    "overshoot s/e (deg)",
    "wrist RMS (mm)",
    "switches",
    "faults",
)


def _failed(metrics: dict[str, Any], ctrl: str, target: str | None = None) -> int:
    return sum(
        1
        for r in metrics.get("runs_failed", [])
        if r["controller"] == ctrl and (target is None or r["target"] == target)
    )


def table_rows(metrics: dict[str, Any], ctrl: str) -> list[list[str]]:
    """One row per target of one controller: from the true arm where every target has it.

    ``n`` is the repetitions judged (a run that failed after its trajectory began is
    judged too, and counted under ``failed`` as well).
    """
    rows = []
    true = from_true_arm(metrics)
    for name, agg in metrics["controllers"][ctrl]["targets"].items():
        m = agg["true"] if true else agg
        sp = m["spread"] if "spread" in m else agg["spread"]
        n = len(agg.get("reps", []))
        reach = agg["reachable"]
        rows.append(
            [
                name,
                get_target(name).type,
                str(n),
                str(_failed(metrics, ctrl, name)),
                "/".join("yes" if reach[j] else "no" for j in JOINT_NAMES),
                _fmt(m["rms_deg"]["shoulder"], sp["rms_deg"]["shoulder"], n=n),
                _fmt(m["rms_deg"]["elbow"], sp["rms_deg"]["elbow"], n=n),
                "/".join(_fmt(m["rms_achievable_deg"][j]) for j in JOINT_NAMES),
                "/".join(_fmt(m["final_deg"][j]) for j in JOINT_NAMES),
                "/".join(_fmt(m["overshoot_deg"][j]) for j in JOINT_NAMES),
                _fmt(m["wrist_rms_mm"], sp["wrist_rms_mm"], 1, n=n),
                _fmt(agg["switches"], None, 0),
                ", ".join(agg["faults"]) or "-",
            ]
        )
    return rows


def overall(metrics: dict[str, Any], ctrl: str) -> dict[str, float]:
    """Means over targets and joints of one controller's headline figures (as its table)."""
    true = from_true_arm(metrics)
    targets = metrics["controllers"][ctrl]["targets"].values()
    vals: dict[str, list[float]] = {"rms_deg": [], "rms_achievable_deg": [], "switches": []}
    for agg in targets:
        m = agg["true"] if true else agg
        for j in JOINT_NAMES:
            vals["rms_deg"].append(m["rms_deg"][j])
            vals["rms_achievable_deg"].append(m["rms_achievable_deg"][j])
        vals["switches"].append(agg["switches"])
    return {k: _mean(v) for k, v in vals.items()}


SIDE_COLUMNS = (
    "controller",
    "runs judged",
    "failed",
    "RMS (deg)",
    "achievable RMS (deg)",
    "switches per run",
)


def side_by_side(metrics: dict[str, Any]) -> list[list[str]]:
    """One row per controller: the means over its targets and joints, next to each other."""
    rows = []
    for ctrl, per in metrics["controllers"].items():
        o = overall(metrics, ctrl)
        judged = sum(len(a.get("reps", [])) for a in per["targets"].values())
        rows.append(
            [
                ctrl,
                str(judged),
                str(_failed(metrics, ctrl)),
                _fmt(o["rms_deg"]),
                _fmt(o["rms_achievable_deg"]),
                _fmt(o["switches"], None, 0),
            ]
        )
    return rows


def _mean(v: list[float]) -> float:
    v = [x for x in v if x is not None and math.isfinite(x)]
    return sum(v) / len(v) if v else math.nan


# What each law's figures come from, in a sentence (a law added later says its own).
LAW_TEXT = {
    "paper": "With the paper's gains a 1 deg error saturates the output, so the loop is "
    "bang-bang and its error depends on the rig's latency (see bench/latency_sweep.py).",
    "improved": "The improved law (device/control.py) moves the joint with the host's "
    "model feedforward and a pressure servo on the board's estimate of each chamber, its "
    "PI-D only correcting what the model misses, so a held pose switches no valve; its "
    "error depends on how well the rig's identified models and [pressure] match the arm.",
}


def reproduction(metrics: dict[str, Any], ctrl: str) -> list[str]:
    """The paper's findings, checked against one controller's runs (sentences with numbers)."""
    targets = metrics["controllers"][ctrl]["targets"]
    out = []
    small = [t for t in SMALL_ERROR_TARGETS if t in targets]
    large = [t for t in LARGE_ELBOW_TARGETS if t in targets]
    if small:
        rms_small = _mean(
            [_judged(targets[t])["rms_achievable_deg"][j] for t in small for j in JOINT_NAMES]
        )
        fin_small = _mean([abs(_judged(targets[t])["final_deg"]["elbow"]) for t in small])
        verdict = "reproduced" if fin_small < 5.0 else "not reproduced"
        out.append(
            f"Small error on the BO/DO/CM targets within pi/4 of elbow flexion "
            f"({', '.join(small)}): {verdict}. Mean RMS error against the reachable setpoint "
            f"{rms_small:.2f} deg, mean |final elbow error| {fin_small:.2f} deg."
        )
    if large:
        fin_large = _mean([abs(_judged(targets[t])["final_deg"]["elbow"]) for t in large])
        verdict = "reproduced" if fin_large > 20.0 else "not reproduced"
        out.append(
            f"Large steady-state elbow error at {', '.join(large)} (pi/2 of elbow flexion): "
            f"{verdict}. Mean |final elbow error| {fin_large:.1f} deg: the identified elbow "
            f"model settles at 16.11/36.88 x 100 % = 43.7 deg at full duty, 46.3 deg short of "
            f"pi/2, the paper's 'insufficient pressure from the pneumatic board'."
        )
    out.append(
        "Where it differs: the simulation has no mannequin out of its shoulder plane, no "
        "actuator slipping on the forearm and no motion capture; its IMU errors are the "
        "simulated sensors' mounting error, noise, drift and packet loss (rig [sim])."
        + (" " + LAW_TEXT[ctrl] if ctrl in LAW_TEXT else "")
    )
    return out


def _figures(out: Path, runs: Runs, rig: Rig) -> list[tuple[str, Path]]:
    fig_dir = out / "figures"
    made = [
        (
            "Fig. 9: desired vs achieved wrist paths",
            figures.wrist_paths(runs, rig, fig_dir / "fig9_wrist_paths.png"),
        ),
        (
            "Fig. 10: mean absolute joint error vs time",
            figures.joint_error(runs, fig_dir / "fig10_joint_error.png"),
        ),
    ]
    if any(s.truth_rad is not None for per in runs.values() for g in per.values() for s in g):
        made.append(
            (
                "IMU estimate vs the true angle",
                figures.imu_vs_truth(runs, fig_dir / "imu_vs_truth.png"),
            )
        )
    for name in figures.target_names(runs):
        made.append(
            (
                f"{name}: joint tracking and PWM duties (first repetition)",
                figures.target_detail(runs, name, fig_dir / f"{name}.png"),
            )
        )
    return made


def _header(metrics: dict[str, Any]) -> list[tuple[str, str]]:
    runs_done = metrics.get("runs_done")
    planned = metrics.get("runs_planned")
    why = metrics.get("stopped") or "interrupted"
    if metrics.get("complete", True):
        state = "complete"
    elif why == "interrupted":
        state = "INTERRUPTED: partial results"
    else:
        state = f"STOPPED, partial results: {why}"
    return [
        ("engine", str(metrics["engine"])),
        ("rig", f"{metrics['rig']['name']} ({metrics['rig']['path']})"),
        ("controllers", ", ".join(metrics["controllers"])),
        ("targets x repetitions", f"{', '.join(metrics['targets'])} x {metrics['reps']}"),
        ("seed", str(metrics["seed"])),
        ("runs", f"{runs_done} of {planned} ({state})"),
        ("wall time", f"{metrics['wall_s']:.1f} s"),
        (
            "software",
            f"softwear {metrics['software_version']} ({metrics.get('git_commit') or 'no git'})",
        ),
    ]


def _basis(metrics: dict[str, Any]) -> str:
    where = (
        "from the true arm (the simulated one; the IMU estimate the board saw is drawn in the "
        "figure 'IMU estimate vs the true angle')"
        if from_true_arm(metrics)
        else "from the IMU estimate (what the board saw; a real arm has no true angle here)"
    )
    return (
        f"Errors are setpoint minus angle, {where}; `s`/`e` = shoulder/elbow; mean ± sample "
        "standard deviation over the n repetitions judged (the mean alone where n is 1); "
        "failed: runs that ended with an error."
    )


Block = tuple[str, Any]  # ("h2" | "h3" | "p" | "ul", text or items) or ("table", (cols, rows))


def _blocks(metrics: dict[str, Any]) -> list[Block]:
    """The report's body, once for both renderings."""
    out: list[Block] = [("p", _basis(metrics))]
    if len(metrics["controllers"]) > 1:
        out += [("h2", "Side by side"), ("table", (SIDE_COLUMNS, side_by_side(metrics)))]
    for ctrl in metrics["controllers"]:
        o = overall(metrics, ctrl)
        out += [
            ("h2", f"Controller `{ctrl}`"),
            (
                "p",
                f"Over all targets and joints: RMS {o['rms_deg']:.2f} deg, against the "
                f"reachable setpoint {o['rms_achievable_deg']:.2f} deg, {o['switches']:.0f} "
                "switches per run.",
            ),
            ("table", (COLUMNS, table_rows(metrics, ctrl))),
            ("h3", "Reproduction of the paper"),
            ("ul", reproduction(metrics, ctrl)),
        ]
    return out


def markdown(metrics: dict[str, Any], made: list[tuple[str, Path]], out: Path) -> str:
    lines = ["# Campaign report", ""]
    lines += [f"- **{k}**: {v}" for k, v in _header(metrics)]
    lines.append("")
    for kind, body in _blocks(metrics):
        if kind == "h2":
            lines += [f"## {body}", ""]
        elif kind == "h3":
            lines += [f"### {body}", ""]
        elif kind == "p":
            lines += [body, ""]
        elif kind == "ul":
            lines += [f"- {s}" for s in body] + [""]
        else:
            cols, rows = body
            lines += ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
            lines += ["| " + " | ".join(r) + " |" for r in rows] + [""]
    lines += ["## Figures", ""]
    for title, path in made:
        lines += [f"### {title}", "", f"![{title}]({path.relative_to(out).as_posix()})", ""]
    return "\n".join(lines)


def _code(text: str) -> str:
    """Markdown's `code` spans as HTML, the rest escaped."""
    parts = html.escape(text).split("`")
    return "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))


def _html(metrics: dict[str, Any], made: list[tuple[str, Path]]) -> str:
    e = html.escape
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        "<title>Campaign report</title><style>",
        "body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}",
        "table{border-collapse:collapse;font-size:13px;margin:1em 0}",
        "td,th{border:1px solid #bbb;padding:3px 7px;text-align:right}",
        "td:first-child,th:first-child{text-align:left}th{background:#eee}",
        "img{max-width:100%;border:1px solid #ddd}dt{font-weight:bold;float:left;width:12em}",
        "dd{margin-left:13em}</style></head><body><h1>Campaign report</h1><dl>",
    ]
    parts += [f"<dt>{e(k)}</dt><dd>{e(v)}</dd>" for k, v in _header(metrics)]
    parts.append("</dl>")
    for kind, body in _blocks(metrics):
        if kind in ("h2", "h3", "p"):
            parts.append(f"<{kind}>{_code(body)}</{kind}>")
        elif kind == "ul":
            parts.append("<ul>" + "".join(f"<li>{_code(s)}</li>" for s in body) + "</ul>")
        else:
            cols, rows = body
            parts.append("<table><tr>" + "".join(f"<th>{e(c)}</th>" for c in cols) + "</tr>")
            for r in rows:
                parts.append("<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>")
            parts.append("</table>")
    parts.append("<h2>Figures</h2>")
    for title, path in made:
        data = base64.b64encode(path.read_bytes()).decode("ascii")
        parts.append(
            f"<h3>{e(title)}</h3><img alt='{e(title)}' src='data:image/png;base64,{data}'>"
        )
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(
    out: Path, metrics: dict[str, Any], runs: Runs, rig: Rig, with_figures: bool = True
) -> tuple[Path, Path]:
    """Write the figures, ``report.md`` and ``report.html`` into ``out``; return the two paths.

    ``with_figures=False``: the text alone (the report of a campaign stopped while its
    figures were drawn; ``softwear report`` draws them again).
    """
    made = _figures(out, runs, rig) if with_figures else []
    md, page = out / "report.md", out / "report.html"
    for path, text in ((md, markdown(metrics, made, out)), (page, _html(metrics, made))):
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(path)
    return md, page
