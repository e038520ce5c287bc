"""``softwear scan``: the MetaMotionRL sensors in range, and their addresses into a rig file.

    softwear scan                                   # table, strongest signal first
    softwear scan --json --timeout 10
    softwear scan --blink C4:7A:61:0D:7E:01          # which one is it? its LED blinks
    softwear scan --write-rig my-rig.toml --upper-arm C4:7A:61:0D:7E:01 --forearm D2:11:9A:5B:33:02

A scan cannot tell which sensor sits on which segment, so ``--write-rig``
never guesses: both sensors are named, each must have been heard in this scan,
and the two addresses are written into the rig's ``[imu]`` section with its
comments kept (:func:`host.rigwrite.write_rig_values`).
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from host.errors import UserError
from host.imu.ble import ClientFactory, check_address, is_placeholder
from host.imu.scan import BLINK_PERIOD_S, Discover, Found, blink, scan, table
from host.rig import load_rig
from host.rigwrite import write_rig_values

TELL_APART = (
    "a scan cannot tell which sensor is on which segment: to tell them apart, blink one "
    "(softwear scan --blink ADDR), or scan with one held next to this computer (it is "
    "listed first, strongest signal)"
)


def _assignment(args: argparse.Namespace) -> tuple[str, str] | None:
    """The checked (upper arm, forearm) addresses to write, or None; before any scan."""
    given = {"--upper-arm": args.upper_arm, "--forearm": args.forearm}
    if args.write_rig is None:
        named = [k for k, v in given.items() if v is not None]
        if named:
            raise UserError(f"{' and '.join(named)} only go with --write-rig FILE")
        return None
    missing = [k for k, v in given.items() if v is None]
    if missing:
        raise UserError(
            f"--write-rig needs both --upper-arm ADDR and --forearm ADDR "
            f"(missing {' and '.join(missing)}); {TELL_APART}"
        )
    checked = []
    for option, value in given.items():
        address = check_address(value)
        if is_placeholder(address):
            raise UserError(f"{option} {address}: a placeholder, not a sensor's address")
        checked.append(address)
    if checked[0] == checked[1]:
        raise UserError(f"--upper-arm and --forearm are the same sensor {checked[0]}")
    load_rig(args.write_rig)  # a rig that cannot be read fails now, not after the scan
    return checked[0], checked[1]


def _check_heard(found: list[Found], addresses: tuple[str, str], timeout_s: float) -> None:
    heard = {f.address: f for f in found}
    for option, address in zip(("--upper-arm", "--forearm"), addresses, strict=True):
        f = heard.get(address)
        if f is None:
            names = ", ".join(heard) or "none"
            raise UserError(
                f"{option} {address}: not heard in this {timeout_s:g} s scan (heard: {names}); "
                "wake it (press its button), or scan longer (--timeout)"
            )
        if f.mode != "metawear":
            raise UserError(
                f"{option} {address}: in bootloader mode (MetaBoot), it cannot stream; "
                "restart it or finish its firmware update in MetaBase first"
            )


BLINK_S = 5.0


def cmd_scan(
    args: argparse.Namespace,
    discover: Discover | None = None,
    client_factory: ClientFactory | None = None,
) -> int:
    if args.blink is not None:
        mixed = (
            ("--write-rig", args.write_rig),
            ("--upper-arm", args.upper_arm),
            ("--forearm", args.forearm),
            ("--json", args.json),
        )
        others = [option for option, value in mixed if value]
        if others:
            raise UserError(f"--blink does not scan: leave out {' and '.join(others)}")
        mac = check_address(args.blink)

        def connected() -> None:
            print(f"{mac}: connected, its LED blinks blue for {BLINK_S:g} s", file=sys.stderr)

        blink(mac, BLINK_S, client_factory, on_connected=connected)
        print(f"{mac}: blinked {round(BLINK_S / BLINK_PERIOD_S)} times", file=sys.stderr)
        return 0
    assignment = _assignment(args)
    found = scan(args.timeout, discover)
    if args.json:
        print(json.dumps([f.as_dict() for f in found], indent=2))
    elif found:
        print(table(found))
        if assignment is None and sum(f.mode == "metawear" for f in found) >= 2:
            print(
                "which is which? 'softwear scan --blink ADDR' blinks one sensor's LED",
                file=sys.stderr,
            )
    if not found:
        print(
            f"no MetaWear sensor heard in {args.timeout:g} s: is it charged and awake (press "
            "its button), and not connected to another program (MetaBase, a running "
            "softwear)? A connected sensor does not advertise.",
            file=sys.stderr,
        )
    if assignment is not None:
        _check_heard(found, assignment, args.timeout)
        upper, forearm = assignment
        write_rig_values(
            args.write_rig, {("imu", "upper_arm_mac"): upper, ("imu", "forearm_mac"): forearm}
        )
        print(
            f"wrote [imu] upper_arm_mac = {upper}, forearm_mac = {forearm} into {args.write_rig}",
            file=sys.stderr,
        )
    return 0 if found else 1


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not 0.0 < value <= 600.0:
        raise argparse.ArgumentTypeError(f"{text} s: must be above 0 and at most 600")
    return value


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "scan",
        help="MetaMotionRL sensors in range (Bluetooth LE), and their addresses into a rig",
        description=(
            "Listen for MetaWear advertisements and list the sensors heard, strongest "
            "signal first: name, address, signal strength (rssi_dbm) and mode (metaboot: "
            "in its bootloader, cannot stream). The battery level is not advertised and "
            "a scan does not connect, so it is not shown. Needs bleak (pip install -e .[ble])."
        ),
        epilog=(
            "A scan cannot tell which sensor is on which segment: blink one (--blink ADDR) "
            "or hold it next to the computer (it is listed first), then "
            "'softwear scan --write-rig my-rig.toml --upper-arm ADDR --forearm ADDR'. "
            "Exit status 1 when no sensor was heard."
        ),
    )
    p.add_argument(
        "--timeout",
        type=_seconds,
        default=5.0,
        metavar="S",
        help="how long to listen (default 5 s)",
    )
    p.add_argument("--json", action="store_true", help="a JSON list with the table's keys")
    p.add_argument(
        "--write-rig",
        metavar="FILE",
        help="write the two addresses into this rig file's [imu] (needs both options below)",
    )
    p.add_argument(
        "--blink",
        metavar="ADDR",
        help=f"instead of scanning, connect to ADDR and blink its LED blue for {BLINK_S:g} s",
    )
    p.add_argument("--upper-arm", metavar="ADDR", help="the upper-arm sensor's address")
    p.add_argument("--forearm", metavar="ADDR", help="the forearm sensor's address")
    p.set_defaults(func=cmd_scan)
