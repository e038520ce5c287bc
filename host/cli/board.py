"""Commands that talk to a board: run, status, disarm, clear-faults, reset, ports, repl, flash.

python -m host ports
python -m host status --port /dev/ttyACM0 [--json]
python -m host run --port /dev/ttyACM0 --target P5 --imu sim:127.0.0.1:7000
python -m host clear-faults --port /dev/ttyACM0
python -m host reset --port /dev/ttyACM0
python -m host flash --port /dev/ttyACM0
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

from host.cli.argtypes import seconds
from host.errors import BoardError, UserError, command_hint
from host.link.fault_plan import describe, sort_faults
from host.link.flash import copy_with_mpremote, flash_files, wait_for_port
from host.link.framing import Link
from host.link.repl import at_repl, escape_to_repl, start_main
from host.link.reset import await_firmware, reset_board
from host.link.session import Session
from host.rig import load_rig
from host.run.supervisor import RunOptions, print_summary, run, summary_json
from protocol import codec

# USB vendor ids of boards that usually run MicroPython.
_MICROPYTHON_VIDS = {
    0x2E8A: "Raspberry Pi (RP2040/RP2350)",
    0xF055: "MicroPython",
    0x303A: "Espressif",
    0x239A: "Adafruit",
}


def _add_port(p: argparse.ArgumentParser) -> None:
    p.add_argument("--port", required=True, help="serial port path or pyserial URL")
    p.add_argument("--baud", type=int, default=115200, help="baud rate (ignored by USB CDC)")


def register(sub: Any) -> None:
    p = sub.add_parser("run", help="drive the wrist to a target (paper Table III) on a board")
    _add_port(p)
    p.add_argument("--target", required=True, help="P1..P8, or x,y,z in metres")
    p.add_argument(
        "--imu",
        required=True,
        help="IMU source: sim:ADDR (from emulate), replay:U.csv,F.csv, metawear:MAC1,MAC2",
    )
    p.add_argument("--rig", help="rig TOML file (default: the paper's rig)")
    p.add_argument("--log", default="runs", help="folder for run logs (default: runs)")
    p.add_argument("--duration", default="auto", help="trajectory duration in s, or auto")
    p.add_argument("--settle", type=seconds, default=1.0, help="hold the start pose first (s)")
    p.add_argument("--hold", type=seconds, default=2.0, help="hold the target afterwards (s)")
    p.add_argument("--capture", help="append every byte received to this file (protocol dump)")
    p.add_argument(
        "--open-loop-replay",
        action="store_true",
        help="allow --imu replay: (the recording, not the arm, is the feedback: the loop is open)",
    )
    p.add_argument(
        "--clear-faults",
        action="store_true",
        help="clear stale-data faults (STALE_*) first, saying which; others need: reset",
    )
    p.add_argument(
        "--json", action="store_true", help="the closing summary as one JSON object on stdout"
    )
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("status", help="HELLO fields, state, faults and counters of a board")
    _add_port(p)
    p.add_argument("--json", action="store_true", help="one JSON object")
    p.set_defaults(func=cmd_status)

    p = sub.add_parser(
        "disarm",
        help="send DISARM and wait for the board's confirmation (a board at the REPL: "
        "its firmware is started first)",
    )
    _add_port(p)
    p.add_argument("--json", action="store_true", help="one JSON object: the state it confirmed")
    p.set_defaults(func=cmd_disarm)

    p = sub.add_parser(
        "clear-faults", help="clear the board's stale-data faults (STALE_*), naming them"
    )
    _add_port(p)
    p.add_argument(
        "--json", action="store_true", help="one JSON object: what was cleared and the state"
    )
    p.set_defaults(func=cmd_clear_faults)

    p = sub.add_parser("reset", help="restart the board's firmware, confirmed by a new boot id")
    _add_port(p)
    p.add_argument(
        "--json",
        action="store_true",
        help="one JSON object: the new and old boot ids, state and faults",
    )
    p.set_defaults(func=cmd_reset)

    p = sub.add_parser("ports", help="list serial ports, marking likely MicroPython boards")
    p.add_argument(
        "--json", action="store_true", help="a JSON list: device, usb_id, description, likely"
    )
    p.set_defaults(func=cmd_ports)

    p = sub.add_parser("repl", help="make the firmware leave for the MicroPython REPL")
    _add_port(p)
    p.set_defaults(func=cmd_repl)

    p = sub.add_parser(
        "flash",
        help="make the board hold exactly device/manifest.py's files (mpremote), reset, "
        "and wait for the firmware's HELLO",
        description="Copy device/manifest.py's files to the board with mpremote and remove "
        "what the manifest does not list: it owns the top-level .py and .mpy files (a "
        "boot.py too) and everything in its folders (protocol/, device/); other files and "
        "folders (a data/ or lib/ of yours) stay. Then reset the board and wait until the "
        "firmware answers HELLO with this host's protocol hash.",
    )
    _add_port(p)
    kind = p.add_mutually_exclusive_group()
    kind.add_argument(
        "--py",
        dest="mpy",
        action="store_false",
        help="copy the .py sources as they are (the board compiles them at every boot, about "
        "2 s on an RP2040, and needs more RAM); the default compiles every module but "
        "main.py to .mpy with mpy-cross, and the .py files go",
    )
    kind.add_argument("--mpy", dest="mpy", action="store_true", help="the default: .mpy files")
    p.set_defaults(func=cmd_flash, mpy=True)


def _target(text: str) -> str | tuple[float, float, float]:
    if "," in text:
        try:
            x, y, z = (float(v) for v in text.split(","))
        except ValueError:
            raise UserError(f"--target {text!r}: expected a name (P1..P8) or x,y,z") from None
        return (x, y, z)
    return text


def cmd_run(args: argparse.Namespace) -> int:
    duration: str | float = args.duration
    if duration != "auto":
        try:
            duration = float(duration)
        except ValueError:
            raise UserError(f"--duration {args.duration!r}: expected seconds or auto") from None
    opts = RunOptions(
        port=args.port,
        target=_target(args.target),
        imu=args.imu,
        rig=args.rig,
        log_dir=args.log,
        duration=duration,
        settle_s=args.settle,
        hold_s=args.hold,
        baudrate=args.baud,
        capture=args.capture,
        open_loop_replay=args.open_loop_replay,
        clear_faults=args.clear_faults,
    )
    result = run(opts)
    if args.json:
        print(json.dumps(summary_json(result)))
    else:
        print_summary(result)
    return result.exit_code


def _open(args: argparse.Namespace) -> tuple[Link, Session]:
    link = Link(args.port, args.baud)
    return link, Session(link, load_rig(None))


def cmd_status(args: argparse.Namespace) -> int:
    link, s = _open(args)
    with link:
        info = s.hello(check=False)
        # STATUS needs a session: none for a board of another protocol or in another
        # host's session, which still says its state and faults in HELLO_REPLY
        tel = s.status().fields if info.session else None
        report: dict[str, Any] = info.as_dict()
        report["host_proto_hash"] = f"0x{codec.protocol_hash():08x}"
        report["protocol_match"] = info.proto_hash == codec.protocol_hash()
        report["state"] = codec.STATE_NAMES.get(tel["state"], tel["state"]) if tel else info.state
        names = codec.fault_names(tel["faults"]) if tel else info.faults
        plan = sort_faults(names)
        # informational flags are not faults
        report["faults"] = list(plan.stale + plan.hardware)
        report["last_reset"] = _last_reset(tuple(names))
        keys = ("rx_bad", "rx_refused", "overruns", "tick_us")
        report["counters"] = {k: tel[k] for k in keys} if tel else None
        report["pump_pct"] = list(tel["pump"]) if tel else None
        report["vent_pct"] = list(tel["vent"]) if tel else None
        report["host_bad_frames"] = link.bad
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"board {report['board_id']} firmware {report['fw_version']} boot {report['boot_id']}")
    match = "matches" if report["protocol_match"] else "DIFFERS from this host's"
    print(
        f"protocol v{report['proto_version']} hash {report['proto_hash']} ({match} "
        f"{report['host_proto_hash']})"
    )
    last = f"; last reset: {report['last_reset']}" if report["last_reset"] else ""
    print(f"state {report['state']}; faults: {describe(report['faults']) or 'none'}{last}")
    if report["boot_faults"]:
        print(f"the boot before this one ended with {describe(report['boot_faults'])}")
    if plan.hardware:
        print(f"to restart the firmware: {command_hint('reset')} --port {args.port}")
    elif plan.stale:
        print(f"to clear them: {command_hint('clear-faults')} --port {args.port}")
    elif report["state"] == "FAULT":
        print(f"ARM waits for: {command_hint('clear-faults')} --port {args.port}")
    print("capabilities: " + (", ".join(report["capabilities"]) or "none"))
    c = report["counters"]
    if c is None:
        print(
            "counters and outputs: not readable without a session (a board of another "
            "protocol, or in another host's session)"
        )
        return 0
    print(
        f"frames dropped {c['rx_bad']}, refused {c['rx_refused']}; "
        f"tick overruns {c['overruns']}; longest tick {c['tick_us']} us"
    )
    print("pump % " + " ".join(f"{d:.1f}" for d in report["pump_pct"]))
    print("vent % " + " ".join(f"{d:.1f}" for d in report["vent_pct"]))
    return 0


def cmd_disarm(args: argparse.Namespace) -> int:
    link, s = _open(args)
    with link:
        # HELLO first, with its retries: at the REPL the first frame's leading 0x04 is
        # Ctrl-D, a soft reset into main.py, and the firmware answers the next one
        try:
            s.hello(check=False)
        except BoardError:
            if not at_repl(link.tail):
                raise
            start_main(link)  # the raw REPL (an mpremote killed mid-command) runs no main.py
            try:
                s.hello(check=False)
            except BoardError:
                raise BoardError(
                    f"the board on {args.port} is at the MicroPython REPL and main.py did not "
                    "start the firmware (none drives the outputs; code typed at the REPL may): "
                    f"mpremote connect {args.port} repl, then Ctrl-D, shows why; "
                    f"{command_hint('flash')} --port {args.port} installs it"
                ) from None
        if not s.disarm(timeout=1.0):
            raise BoardError(f"the board on {args.port} did not confirm DISARM")
        tel = s.status().fields
    state = codec.STATE_NAMES.get(tel["state"], tel["state"])
    if args.json:
        faults = codec.fault_names(tel["faults"])
        print(
            json.dumps({"port": args.port, "state": state, "outputs_safe": True, "faults": faults})
        )
        return 0
    print(f"disarmed: state {state}, outputs safe")
    return 0


def cmd_clear_faults(args: argparse.Namespace) -> int:
    link, s = _open(args)
    with link:
        info = s.hello(check=False)
        names = info.faults
        plan = sort_faults(names)
        if plan.hardware:
            raise BoardError(plan.reset_refusal(args.port))
        if not names:
            if args.json:
                print(json.dumps({"port": args.port, "cleared": [], "state": info.state}))
            else:
                print(f"the board on {args.port} reports no faults")
            return 0
        state = s.clear_faults(plan.clearable_mask)
    if args.json:
        print(json.dumps({"port": args.port, "cleared": names, "state": state}))
        return 0
    print(f"cleared {describe(names)}; state {state}")
    return 0


def cmd_reset(args: argparse.Namespace) -> int:
    old, info = reset_board(args.port, load_rig(None), args.baud)
    was = f"0x{old:08x}" if old is not None else "unknown"
    plan = sort_faults(info.faults)
    note = f"; the last boot ended with {describe(info.boot_faults)}" if info.boot_faults else ""
    if args.json:
        doc = {
            "port": args.port,
            "boot_id": f"0x{info.boot_id:08x}",
            "previous_boot_id": None if old is None else f"0x{old:08x}",
            "state": info.state,
            "faults": plan.stale + plan.hardware,
            "boot_faults": info.boot_faults,
        }
        print(json.dumps(doc))
        return 0
    faults = ", ".join(plan.stale + plan.hardware) or "none"
    print(
        f"the board on {args.port} restarted: boot 0x{info.boot_id:08x} (was {was}), "
        f"state {info.state}, faults {faults}{note}"
    )
    return 0


def cmd_ports(args: argparse.Namespace) -> int:
    from serial.tools import list_ports

    rows = [
        {
            "device": p.device,
            "usb_id": f"{p.vid:04x}:{p.pid:04x}"
            if p.vid is not None and p.pid is not None
            else None,
            "description": p.description or "",
            "likely": _MICROPYTHON_VIDS.get(p.vid or -1),  # likely MicroPython: whose chip
        }
        for p in sorted(list_ports.comports(), key=lambda p: p.device)
    ]
    if args.json:
        print(json.dumps(rows))
        return 0
    if not rows:
        print("no serial ports found")
        return 0
    for r in rows:
        tag = f"  <- likely MicroPython ({r['likely']})" if r["likely"] else ""
        print(f"{r['device']:24s} {r['usb_id'] or '-':10s} {r['description']}{tag}")
    return 0


def cmd_repl(args: argparse.Namespace) -> int:
    how = escape_to_repl(args.port, args.baud)
    if how == "firmware":
        print(f"the firmware on {args.port} left for the MicroPython REPL")
    elif how == "repl":
        print(f"{args.port} is at the MicroPython REPL")
    else:
        raise BoardError(
            f"neither the firmware nor a MicroPython REPL answered on {args.port} "
            f"(is it the board? {command_hint('ports')} lists them)"
        )
    return 0


def cmd_flash(args: argparse.Namespace) -> int:
    how = escape_to_repl(args.port, args.baud)
    if how == "firmware":
        print("firmware stopped; waiting for the REPL")
        time.sleep(1.0)  # an armed board resets into the REPL (and re-enumerates on USB)
        wait_for_port(args.port, 10.0)
    # compiled aside: an installed package's own folder may not be writable
    with tempfile.TemporaryDirectory(prefix="softwear-flash-") as build:
        pairs = flash_files(args.mpy, Path(build))
        removed = copy_with_mpremote(args.port, pairs)
    kind = ".mpy and main.py" if args.mpy else ".py"
    gone = f"; removed {len(removed)} not in it: {', '.join(removed)}" if removed else ""
    print(f"flashed the manifest's {len(pairs)} files ({kind}) to {args.port}{gone}")
    print("reset the board; waiting for the firmware's HELLO")
    info = await_firmware(args.port, load_rig(None), args.baud)
    print(
        f"the firmware {info.fw_version} answers: protocol hash 0x{info.proto_hash:08x} "
        f"(this host's), boot 0x{info.boot_id:08x}, state {info.state}"
    )
    return 0


def _last_reset(faults: tuple[str, ...]) -> str | None:
    """'watchdog' when the board says it booted from one (the only cause it reports)."""
    return "watchdog" if "WATCHDOG_RESET" in faults else None
