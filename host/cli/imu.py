"""``python -m host angles``: joint angles from a pair of MetaBase recordings, offline.

    python -m host angles --imu replay:upper.csv,forearm.csv --out angles.csv
    python -m host angles --imu replay:upper.csv,forearm.csv --plot angles.png

Writes ``time_s, theta_s_rad, theta_e_rad, valid_s, valid_e`` (time since the
calibration instant at the start of the recording; NaN angles where invalid).
The file is written to a temporary name and renamed, so a failure never
leaves a half-written output.
"""

from __future__ import annotations

import argparse
import csv
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from host.cli.argtypes import check_output, rate_hz
from host.errors import UserError
from host.imu.replay import angles_from_recordings, load_metabase, split_replay_paths
from host.rig import load_rig
from host.run.sources import split_spec

ANGLE_COLUMNS = ("time_s", "theta_s_rad", "theta_e_rad", "valid_s", "valid_e")


def write_angles_csv(
    path: str | Path, t_s: np.ndarray, theta_rad: np.ndarray, valid: np.ndarray
) -> None:
    """Write the angle table atomically (temporary file in the same folder, then rename)."""
    out = Path(path)
    folder = out.parent if str(out.parent) else Path(".")
    if not folder.is_dir():
        raise UserError(f"--out {out}: folder {folder} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(ANGLE_COLUMNS)
            for k in range(t_s.shape[0]):
                w.writerow(
                    (
                        f"{t_s[k]:.6f}",
                        f"{theta_rad[k, 0]:.6f}",
                        f"{theta_rad[k, 1]:.6f}",
                        int(valid[k, 0]),
                        int(valid[k, 1]),
                    )
                )
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, out)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(exc, OSError):
            raise UserError(f"--out {out}: cannot write ({exc.strerror})") from None
        raise


def cmd_angles(args: argparse.Namespace) -> int:
    kind, rest = split_spec(args.imu)
    if kind != "replay":
        raise UserError(
            f"--imu {args.imu!r}: angles works offline on recordings; "
            "use replay:UPPER.csv,FOREARM.csv"
        )
    if args.out is None and args.plot is None:
        raise UserError("angles: give --out FILE.csv, --plot FILE.png, or both")
    if args.plot is not None:
        check_output(args.plot, "--plot", image=True)
    upper_path, forearm_path = split_replay_paths(rest)
    rig = load_rig(args.rig)
    upper, forearm = load_metabase(upper_path), load_metabase(forearm_path)
    t_s, theta, valid = angles_from_recordings(upper, forearm, rig, rate_hz=args.rate)
    if args.out is not None:
        write_angles_csv(args.out, t_s, theta, valid)
    if args.plot is not None:
        from host.figure import save_figure
        from host.imu.plot import angles_figure

        title = f"{Path(upper_path).name} (upper arm) + {Path(forearm_path).name} (forearm)"
        save_figure(angles_figure(t_s, theta, valid, rig, title), args.plot)
    n = t_s.shape[0]
    written = " and ".join(str(f) for f in (args.out, args.plot) if f is not None)
    print(
        f"{written}: {n} samples over {t_s[-1]:.2f} s; valid shoulder "
        f"{100.0 * valid[:, 0].mean():.1f} %, elbow {100.0 * valid[:, 1].mean():.1f} %"
    )
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "angles",
        help="joint angles from MetaBase quaternion recordings (offline)",
        description=(
            "Turn a pair of MetaBase quaternion exports (upper arm, forearm) into joint "
            "angles, calibrating at the rig's calibration pose at the start of the recording."
        ),
    )
    p.add_argument(
        "--imu",
        required=True,
        metavar="replay:UPPER.csv,FOREARM.csv",
        help="the two recordings, upper arm first",
    )
    p.add_argument("--rig", metavar="FILE", default=None, help="rig TOML (default: paper rig)")
    p.add_argument("--out", metavar="FILE", help="output CSV")
    p.add_argument(
        "--plot",
        metavar="FILE.png",
        help="figure of both joint angles (deg) over time (s), gaps shaded",
    )
    p.add_argument(
        "--rate",
        type=rate_hz,
        default=None,
        metavar="HZ",
        help="output rate (default: the rig's [control] stream_hz)",
    )
    p.set_defaults(func=cmd_angles)
