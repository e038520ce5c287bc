"""Identification and tuning: ``sysid record``, ``sysid fit`` and ``tune``.

softwear sysid record --port P --imu sim:ADDR --joint elbow --duties 20,40,60 --out sysid/
softwear sysid fit sysid/elbow-*.csv --plot fit.png [--json] [--write-rig my-rig.toml]
softwear tune --rig my-rig.toml --joint elbow --bandwidth 12 [--plot step.png]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from host.cli.argtypes import integer, number, positive, seconds
from host.errors import UserError
from host.rig import JOINT_NAMES, load_rig


def _duties(text: str) -> list[float]:
    try:
        values = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected duties in %, e.g. 20,40,60") from None
    if not values:
        raise argparse.ArgumentTypeError(f"{text!r}: expected at least one duty")
    return values


def _fixed_or_fit(text: str) -> float | None:
    if text.strip().lower() == "fit":
        return None
    return number(0.0, 2.0, what="seconds (or 'fit')")(text)


def register(sub: Any) -> None:
    p = sub.add_parser("sysid", help="identify a joint's model from open-loop PWM steps")
    group = p.add_subparsers(dest="sysid_command", metavar="STEP")
    r = group.add_parser("record", help="open-loop duty steps on a board, joint angle logged")
    r.add_argument("--port", required=True, help="serial port path or pyserial URL")
    r.add_argument("--imu", required=True, help="IMU source: sim:ADDR, metawear:..., replay:...")
    r.add_argument("--joint", required=True, choices=JOINT_NAMES)
    r.add_argument(
        "--duties", required=True, type=_duties, help="PWM duty steps in %%, e.g. 20,40,60"
    )
    r.add_argument("--reps", type=integer(1, 100), default=1, help="repetitions of each duty")
    r.add_argument("--hold", type=positive, default=8.0, help="hold each duty this long (s)")
    r.add_argument("--rest", type=seconds, default=3.0, help="rest vented between steps (s)")
    r.add_argument("--rig", help="rig TOML file (default: the paper's rig)")
    r.add_argument("--out", required=True, help="folder for the step CSVs and sidecars")
    r.add_argument("--baud", type=int, default=115200)
    r.set_defaults(func=cmd_record)

    f = group.add_parser("fit", help="fit b / (s^2 + a1 s + a0) to step records (tfest)")
    f.add_argument("files", nargs="+", help="step CSVs (time_s, duty_pct, angle_rad)")
    f.add_argument("--order", type=integer(1, 4), default=2, help="order of the denominator")
    f.add_argument(
        "--input-lag",
        type=_fixed_or_fit,
        default=0.0,
        help="first-order input lag in s, or 'fit' (default 0: the paper's form)",
    )
    f.add_argument("--delay", type=_fixed_or_fit, default=0.0, help="dead time in s, or 'fit'")
    f.add_argument("--joint", choices=JOINT_NAMES, help="default: from the records' sidecars")
    f.add_argument("--plot", help="PNG of measured and fitted responses (Fig. 6 top)")
    f.add_argument("--json", action="store_true", help="one JSON object")
    f.add_argument("--write-rig", help="write num/den into this rig file's [plant.JOINT]")
    f.set_defaults(func=cmd_fit)
    p.set_defaults(func=lambda _a: p.print_help() or 2)

    t = sub.add_parser("tune", help="PD gains for a rig's joint model (pidTuner)")
    t.add_argument("--rig", required=True, help="rig TOML file with the identified model")
    t.add_argument("--joint", required=True, choices=JOINT_NAMES)
    goal = t.add_mutually_exclusive_group()
    goal.add_argument("--bandwidth", type=positive, help="crossover frequency (rad/s)")
    goal.add_argument("--settling", type=positive, help="2 %% settling time of the step (s)")
    t.add_argument(
        "--phase-margin", type=number(0.0, 90.0, lo_open=True, what="degrees"), default=60.0
    )
    t.add_argument(
        "--latency",
        type=number(0.0, 1.0, what="seconds"),
        help="measurement latency (s); default two stream periods",
    )
    t.add_argument("--step", type=positive, default=20.0, help="step size for the plot (deg)")
    t.add_argument("--plot", help="PNG of the closed-loop step with saturation (Fig. 6 bottom)")
    t.add_argument("--json", action="store_true", help="one JSON object")
    t.add_argument("--write-rig", help="write kp/kd into this rig file's [joints.JOINT]")
    t.set_defaults(func=cmd_tune)


def cmd_record(args: argparse.Namespace) -> int:
    from host.ident.record import RecordOptions, record

    opts = RecordOptions(
        port=args.port,
        imu=args.imu,
        joint=args.joint,
        duties=args.duties,
        out_dir=args.out,
        reps=args.reps,
        hold_s=args.hold,
        rest_s=args.rest,
        rig=args.rig,
        baudrate=args.baud,
    )
    result = record(opts)
    for note in result.notes:
        print(f"note: {note}", file=sys.stderr)
    print(f"sysid record: {result.exit_reason}; {len(result.files)} file(s) in {args.out}")
    return result.exit_code


def _reference(records: list, joint: str | None) -> tuple[str | None, Any]:
    """The joint and the recording rig's model of it, from the sidecars (if any)."""
    metas = [r.meta for r in records if r.meta]
    joint = joint or (metas[0].get("joint") if metas else None)
    if not metas or joint is None:
        return joint, None
    plant = metas[0].get("rig", {}).get("plant", {}).get(joint)
    if not plant or plant.get("input_unit", "pct") != "pct" or plant.get("output_unit") != "deg":
        return joint, None
    return joint, (plant["num"], plant["den"])


def cmd_fit(args: argparse.Namespace) -> int:
    from host.ident.fit import ModelSpec, describe, fit_records, plot_fit, read_record

    records = [read_record(f) for f in args.files]
    spec = ModelSpec(order=args.order, input_lag_s=args.input_lag, delay_s=args.delay)
    fit = fit_records(records, spec)
    joint, ref = _reference(records, args.joint)
    if args.json:
        d = fit.as_dict()
        d["joint"] = joint
        if ref is not None:
            from host.ident.fit import deviations

            d["deviation_from_recording_rig"] = deviations(fit, ref)
        print(json.dumps(d, indent=1, allow_nan=False, default=_nan_none))
    else:
        print(describe(fit, ref))
    if args.plot:
        plot_fit(records, fit, args.plot)
    if args.write_rig:
        if joint is None:
            raise UserError("--write-rig: which joint? give --joint (the records have no sidecar)")
        from host.rigwrite import write_rig_values

        rig = load_rig(args.write_rig)
        plant = rig.plant[joint]
        k = (1.0 if plant.output_unit == "deg" else math.pi / 180.0) * (
            1.0 if plant.input_unit == "pct" else 100.0
        )
        write_rig_values(
            args.write_rig,
            {
                ("plant", joint, "num"): [round(v * k, 6) for v in fit.num],
                ("plant", joint, "den"): [round(v, 6) for v in fit.den],
            },
        )
        print(f"wrote [plant.{joint}] num, den into {args.write_rig}", file=sys.stderr)
    return 0


def _nan_none(v: Any) -> Any:
    return None


def cmd_tune(args: argparse.Namespace) -> int:
    from host.ident.tune import describe, plot, tune

    rig = load_rig(args.rig)
    result = tune(
        rig,
        args.joint,
        bandwidth_rad_s=args.bandwidth,
        settling_s=args.settling,
        phase_margin_deg=args.phase_margin,
        latency_s=args.latency,
        step_deg=args.step,
    )
    if args.json:
        d = {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in result.as_dict().items()
        }
        print(json.dumps(d, indent=1))
    else:
        print(describe(result))
    if args.plot:
        plot(rig, result, args.step, args.plot)
    if args.write_rig:
        from host.rigwrite import write_rig_values

        write_rig_values(
            args.write_rig,
            {
                ("joints", args.joint, "kp_pct_per_deg"): round(result.kp_pct_per_deg, 4),
                ("joints", args.joint, "kd_pct_s_per_deg"): round(result.kd_pct_s_per_deg, 4),
            },
        )
        print(f"wrote [joints.{args.joint}] kp, kd into {args.write_rig}", file=sys.stderr)
    return 0
