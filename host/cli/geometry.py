"""Commands for the arm's geometry: ``points``, ``workspace``, ``singularities``, ``trajectory``.

Every number comes from the rig (``--rig FILE``, default the paper's rig).

    python -m host points --json
    python -m host trajectory P5 --duration auto --plot p5.png --csv p5.csv
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from typing import Any

import numpy as np

from host.cli.argtypes import check_output, integer, positive, rate_hz
from host.errors import UserError
from host.geometry.kinematics import find_singularities, forward, manipulability
from host.geometry.targets import P0_NOTE, TABLE_LINKS_M, TARGETS, check_all
from host.geometry.trajectory import (
    INFANT_AVERAGE_WRIST_SPEED_M_S,
    INFANT_PEAK_WRIST_SPEED_M_S,
    INFANT_REACH_DURATION_S,
    Plan,
    plan,
)
from host.geometry.workspace import DEFAULT_TOL_M, Workspace
from host.rig import Rig, load_rig


def _ranges(rig: Rig) -> tuple[tuple[float, float], tuple[float, float]]:
    sh, el = rig.joints["shoulder"], rig.joints["elbow"]
    return (sh.min_rad, sh.max_rad), (el.min_rad, el.max_rad)


def _links(rig: Rig) -> tuple[float, float]:
    return rig.geometry.upper_arm_m, rig.geometry.forearm_m


def _xyz(p: Any) -> str:
    return "(" + ", ".join(f"{v:+.4f}" for v in p) + ")"


def _note_for(name: str, consistent: bool) -> str | None:
    if name == "P0" and not consistent:
        return P0_NOTE
    return None


def cmd_points(args: argparse.Namespace) -> int:
    rig = load_rig(args.rig)
    checks = check_all(*_links(rig))
    if args.json:
        rows = [
            {
                "name": c.target.name,
                "type": c.target.type,
                "theta_s": c.target.theta_s_rad,
                "theta_e": c.target.theta_e_rad,
                "theta_s_label": c.target.theta_s_label,
                "theta_e_label": c.target.theta_e_label,
                "xyz_paper": list(c.target.xyz_paper_m),
                "xyz_fk": list(c.xyz_fk_m),
                "residual_m": c.residual_m,
                "consistent": c.consistent,
                "note": _note_for(c.target.name, c.consistent),
            }
            for c in checks
        ]
        print(json.dumps(rows, indent=2))
        return 0
    upper, fore = _links(rig)
    print(
        f"Paper Table III against forward kinematics "
        f"(rig {rig.name}: d_se = {upper * 1e3:.1f} mm, d_ew = {fore * 1e3:.1f} mm)"
    )
    print(
        f"{'name':<5}{'type':<7}{'theta_s':>8}{'theta_e':>8}  {'xyz paper (m)':<29}"
        f"{'xyz FK (m)':<29}{'residual mm':>11}  agrees"
    )
    for c in checks:
        t = c.target
        print(
            f"{t.name:<5}{t.type:<7}{t.theta_s_label:>8}{t.theta_e_label:>8}  "
            f"{_xyz(t.xyz_paper_m):<29}{_xyz(c.xyz_fk_m):<29}{c.residual_m * 1e3:>11.3f}  "
            f"{'yes' if c.consistent else 'NO'}"
        )
    for c in checks:
        note = _note_for(c.target.name, c.consistent)
        if note:
            print(f"note: {note}")
    if (upper, fore) != TABLE_LINKS_M:
        print(
            f"note: Table III was computed for {TABLE_LINKS_M[0] * 1e3:.0f} mm links; "
            "this rig's links differ, so printed coordinates are not expected to match."
        )
    return 0


def cmd_workspace(args: argparse.Namespace) -> int:
    check_output(args.plot, "--plot", image=True)
    rig = load_rig(args.rig)
    ws = Workspace.from_rig(rig, samples_per_axis=args.samples)
    lo, hi = ws.points_m.min(axis=0), ws.points_m.max(axis=0)
    (s0, s1), (e0, e1) = _ranges(rig)
    targets = []
    for t in TARGETS:
        fk = forward(t.theta_s_rad, t.theta_e_rad, *_links(rig))
        m_fk = ws.check(fk, args.tol_mm * 1e-3)
        m_paper = ws.check(t.xyz_paper_m, args.tol_mm * 1e-3)
        targets.append((t, fk, m_fk, m_paper))
    plot = None
    if args.plot:
        from host.geometry.plots import save_workspace

        plot = str(save_workspace(ws, check_all(*_links(rig)), args.plot))
    if args.json:
        doc = {
            "rig": rig.name,
            "theta_s_range_rad": [s0, s1],
            "theta_e_range_rad": [e0, e1],
            "samples": len(ws.points_m),
            "triangles": len(ws.triangles),
            "alpha_rad": ws.alpha_rad,
            "area_cm2": ws.area_m2 * 1e4,
            "extent_m": {
                axis: [float(lo[i]), float(hi[i])] for i, axis in enumerate(("x", "y", "z"))
            },
            "tol_mm": args.tol_mm,
            "targets": [
                {
                    "name": t.name,
                    "xyz_fk_m": [float(v) for v in fk],
                    "fk_inside": m_fk.inside,
                    "fk_reason": m_fk.reason or None,
                    "xyz_paper_m": list(t.xyz_paper_m),
                    "paper_inside": m_paper.inside,
                    "paper_reason": m_paper.reason or None,
                }
                for t, fk, m_fk, m_paper in targets
            ],
            "plot": plot,
        }
        print(json.dumps(doc, indent=2))
        return 0
    print(
        f"workspace of rig {rig.name}: theta_s in [{s0:.3f}, {s1:.3f}] rad, "
        f"theta_e in [{e0:.3f}, {e1:.3f}] rad"
    )
    print(
        f"  {len(ws.points_m)} wrist samples, {len(ws.triangles)} triangles in the alpha shape "
        f"(alpha = {ws.alpha_rad:.4f} rad in the joint chart), surface area "
        f"{ws.area_m2 * 1e4:.2f} cm^2"
    )
    print(
        f"  extent x [{lo[0]:+.4f}, {hi[0]:+.4f}] m, y [{lo[1]:+.4f}, {hi[1]:+.4f}] m, "
        f"z [{lo[2]:+.4f}, {hi[2]:+.4f}] m"
    )
    for t, _fk, m_fk, m_paper in targets:
        line = f"  {t.name}: FK point {'inside' if m_fk else 'OUTSIDE: ' + m_fk.reason}"
        if not m_paper:
            line += f"; printed point {_xyz(t.xyz_paper_m)} m is not reachable: {m_paper.reason}"
        print(line)
    if plot:
        print(f"wrote {plot}")
    return 0


def cmd_singularities(args: argparse.Namespace) -> int:
    check_output(args.plot, "--plot", image=True)
    rig = load_rig(args.rig)
    upper, fore = _links(rig)
    sr, er = _ranges(rig)
    found = find_singularities(upper, fore, sr, er)
    ts, te = np.meshgrid(np.linspace(*sr, 91), np.linspace(*er, 91))
    mu = manipulability(ts, te, upper, fore)
    plot = None
    if args.plot:
        from host.geometry.plots import save_singularities

        plot = str(save_singularities(upper, fore, sr, er, found, args.plot))
    if args.json:
        doc = {
            "rig": rig.name,
            "singularities": [
                {
                    "theta_s_rad": s.theta_s_rad,
                    "theta_e_rad": s.theta_e_rad,
                    "theta_s_deg": math.degrees(s.theta_s_rad),
                    "theta_e_deg": math.degrees(s.theta_e_rad),
                    "vanishing": list(s.vanishing),
                    "kind": s.kind,
                    "wrist_m": [
                        float(v) for v in forward(s.theta_s_rad, s.theta_e_rad, upper, fore)
                    ],
                }
                for s in found
            ],
            "min_manipulability_mm2": float(mu.min()) * 1e6,
            "plot": plot,
        }
        print(json.dumps(doc, indent=2))
        return 0
    print(f"singular configurations of J1, J2, J3 (rig {rig.name}), found numerically:")
    for s in found:
        p = forward(s.theta_s_rad, s.theta_e_rad, upper, fore)
        print(
            f"  (theta_s, theta_e) = ({s.theta_s_rad:.4f}, {s.theta_e_rad:.4f}) rad = "
            f"({math.degrees(s.theta_s_rad):.1f}, {math.degrees(s.theta_e_rad):.1f}) deg: "
            f"det {', '.join(s.vanishing)} = 0 ({s.kind}); wrist {_xyz(p)} m"
        )
    print(
        f"the 3x2 position Jacobian keeps full rank over the range: "
        f"min sqrt(det(J^T J)) = {float(mu.min()) * 1e6:.1f} mm^2"
    )
    if plot:
        print(f"wrote {plot}")
    return 0


def _write_csv(p: Plan, path: str, rate_hz: float) -> None:
    n = max(2, int(math.floor(p.duration_s * rate_hz + 1e-9)) + 1)
    t = np.arange(n) / rate_hz
    if t[-1] < p.duration_s - 1e-12:
        t = np.append(t, p.duration_s)
    q, qd, qdd = p.sample(t)
    xyz, speed = p.wrist(t)
    header = [
        "t_s",
        "theta_s_rad",
        "theta_e_rad",
        "theta_s_rad_s",
        "theta_e_rad_s",
        "theta_s_rad_s2",
        "theta_e_rad_s2",
        "x_m",
        "y_m",
        "z_m",
        "wrist_speed_m_s",
    ]
    try:
        with open(path, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(header)
            for i in range(len(t)):
                row = [t[i], *q[i], *qd[i], *qdd[i], *xyz[i], speed[i]]
                w.writerow([f"{v:.9g}" for v in row])
    except OSError as exc:
        raise UserError(f"cannot write CSV {path}: {exc.strerror or exc}") from None


def _duration(text: str) -> str | float:
    if text == "auto":
        return "auto"
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected seconds or 'auto'") from None


def cmd_trajectory(args: argparse.Namespace) -> int:
    if (args.target is None) == (args.xyz is None):
        raise UserError("give a target name (P1..P8) or --xyz X Y Z, not both and not neither")
    check_output(args.plot, "--plot", image=True)
    check_output(args.csv, "--csv")
    rig = load_rig(args.rig)
    target: Any = args.target if args.target is not None else tuple(args.xyz)
    p = plan(
        target,
        rig,
        args.duration,
        max_wrist_speed_m_s=args.max_wrist_speed_mm_s * 1e-3,
        tol_m=args.tol_mm * 1e-3,
    )
    print(
        f"trajectory to {p.target}: joints ({p.q0_rad[0]:.4f}, {p.q0_rad[1]:.4f}) -> "
        f"({p.q1_rad[0]:.4f}, {p.q1_rad[1]:.4f}) rad; wrist {_xyz(p.xyz_start_m)} -> "
        f"{_xyz(p.xyz_target_m)} m"
    )
    if p.q0_rad == TARGETS[0].joints_rad:
        print(f"start pose = P0 joint angles; {P0_NOTE}")
    print(f"duration {p.duration_s:.3f} s ({p.duration_limited_by}); shortest allowed by:")
    for name, value in p.shortest_durations_s.items():
        if value == 0.0:
            continue  # that joint does not move
        print(f"  {name:<28} {value:.3f} s")
    peak_v = p.trajectory.peak_velocity_rad_s
    peak_a = p.trajectory.peak_acceleration_rad_s2
    print(
        f"peak joint velocity ({peak_v[0]:.2f}, {peak_v[1]:.2f}) rad/s, "
        f"acceleration ({peak_a[0]:.2f}, {peak_a[1]:.2f}) rad/s^2"
    )
    print(
        f"wrist path {p.path_length_m * 1e3:.1f} mm; peak speed {p.peak_wrist_speed_m_s * 1e3:.1f}"
        f" mm/s (limit {p.max_wrist_speed_m_s * 1e3:.1f}); average "
        f"{p.average_wrist_speed_m_s * 1e3:.1f} mm/s (infant reaching: "
        f"{INFANT_AVERAGE_WRIST_SPEED_M_S * 1e3:.0f} mm/s, peak "
        f"{INFANT_PEAK_WRIST_SPEED_M_S * 1e3:.1f} mm/s, about {INFANT_REACH_DURATION_S:.0f} s)"
    )
    if p.exceeds_wrist_speed:
        print(
            f"warning: the given duration takes the wrist to {p.peak_wrist_speed_m_s * 1e3:.1f} "
            f"mm/s, above the {p.max_wrist_speed_m_s * 1e3:.1f} mm/s infant peak"
        )
    if args.csv:
        rate = args.rate if args.rate is not None else float(rig.control.stream_hz)
        _write_csv(p, args.csv, rate)
        print(f"wrote {args.csv} ({rate:g} Hz)")
    if args.plot:
        from host.geometry.plots import save_trajectory

        print(f"wrote {save_trajectory(p, args.plot)}")
    return 0


def register(subparsers: Any) -> None:
    """Add the geometry commands to the ``python -m host`` parser."""

    def rig_option(p: argparse.ArgumentParser) -> None:
        p.add_argument("--rig", metavar="FILE", help="rig TOML file (default: the paper's rig)")

    p = subparsers.add_parser(
        "points", help="paper Table III targets with forward kinematics and residuals"
    )
    p.add_argument("--json", action="store_true", help="print a JSON list instead of a table")
    rig_option(p)
    p.set_defaults(func=cmd_points)

    p = subparsers.add_parser("workspace", help="reachable wrist workspace (paper Fig. 3)")
    p.add_argument("--plot", metavar="FILE.png", help="write the workspace figure")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument(
        "--samples",
        type=integer(3, 101),
        default=31,
        help="joint samples per axis, 3 to 101 (default 31)",
    )
    p.add_argument(
        "--tol-mm",
        type=positive,
        default=DEFAULT_TOL_M * 1e3,
        help="membership tolerance in mm (default %(default)g)",
    )
    rig_option(p)
    p.set_defaults(func=cmd_workspace)

    p = subparsers.add_parser(
        "singularities", help="sub-Jacobian determinants and singular points (paper Fig. 4)"
    )
    p.add_argument("--plot", metavar="FILE.png", help="write the determinant figure")
    p.add_argument("--json", action="store_true", help="print the configurations as JSON")
    rig_option(p)
    p.set_defaults(func=cmd_singularities)

    p = subparsers.add_parser(
        "trajectory", help="quintic rest-to-rest trajectory from the start pose to a target"
    )
    p.add_argument("target", nargs="?", help="Table III name, e.g. P5")
    p.add_argument(
        "--xyz",
        nargs=3,
        type=float,
        metavar=("X", "Y", "Z"),
        help="wrist target in metres instead of a name",
    )
    p.add_argument(
        "--duration",
        type=_duration,
        default="auto",
        help="seconds, or 'auto' (default): shortest within the speed limits",
    )
    p.add_argument(
        "--max-wrist-speed-mm-s",
        type=positive,
        default=INFANT_PEAK_WRIST_SPEED_M_S * 1e3,
        help="peak wrist speed for 'auto' (default %(default)g, infant reaching)",
    )
    p.add_argument(
        "--tol-mm",
        type=positive,
        default=DEFAULT_TOL_M * 1e3,
        help="how far off the workspace an --xyz target may be (default %(default)g)",
    )
    p.add_argument("--plot", metavar="FILE.png", help="write the trajectory figure")
    p.add_argument("--csv", metavar="FILE", help="write the sampled trajectory as CSV")
    p.add_argument("--rate", type=rate_hz, help="CSV sample rate in Hz (default: rig stream_hz)")
    rig_option(p)
    p.set_defaults(func=cmd_trajectory)
