"""``softwear emulate``: run the emulated board on a pseudo-terminal.

Prints ``PORT <path>`` first (then ``IMU <host:port>`` when the simulated IMU
server is available, ``FLASH <dir>``, and ``READY``), then serves until
SIGINT/SIGTERM, when it drives every output safe, flushes the trace and exits 0.

    softwear emulate --trace run.csv
    mpremote connect /dev/pts/7 fs ls
"""

from __future__ import annotations

import argparse
import contextlib
import shutil
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from host.errors import UserError
from host.rig import Rig, load_rig

REPO = Path(__file__).resolve().parents[2]


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "emulate",
        help="run the emulated board (MicroPython REPL on a pseudo-terminal)",
        description=(
            "Start an emulated MicroPython rp2 board on a pseudo-terminal; prints 'PORT <path>' "
            "first. By default its flash is a fresh folder holding the repo's protocol/ and "
            "device/ as 'make flash' lays them out."
        ),
    )
    src = p.add_mutually_exclusive_group()
    src.add_argument("--flash", metavar="DIR", help="use this folder as the board's flash")
    src.add_argument("--blank", action="store_true", help="start with an empty flash")
    p.add_argument("--trace", metavar="FILE.csv", help="write the event trace here")
    p.add_argument("--rig", metavar="FILE", help="rig TOML (default: the paper's rig)")
    p.add_argument(
        "--plant-hz", type=float, default=1000.0, help="plant update rate, Hz (default 1000)"
    )
    p.add_argument(
        "--ticks-wrap-s",
        type=float,
        default=10.0,
        help="seconds after each hard reset at which ticks_ms/ticks_us wrap (default 10)",
    )
    p.add_argument(
        "--hold-low",
        type=int,
        action="append",
        default=[],
        metavar="PIN",
        help="hold this GPIO low from outside (e.g. the REPL pin); repeatable",
    )
    p.add_argument("--no-imu", action="store_true", help="do not start the simulated IMU server")
    p.add_argument(
        "--stall-ms",
        type=int,
        default=50,
        help="on SIGUSR2 the firmware loop blocks this long, once: a slow tick (default 50)",
    )
    p.set_defaults(func=run)


def _check_args(args: argparse.Namespace) -> None:
    if not 1.0 <= args.plant_hz <= 20000.0:
        raise UserError("--plant-hz %g: expected 1..20000" % args.plant_hz)
    if not 0.0 <= args.ticks_wrap_s <= 500_000.0:
        raise UserError("--ticks-wrap-s %g: expected 0..500000" % args.ticks_wrap_s)
    for pin in args.hold_low:
        if not 0 <= pin <= 29:
            raise UserError("--hold-low %d: expected a GPIO number 0..29" % pin)


def _flash_dir(args: argparse.Namespace, cleanup: contextlib.ExitStack) -> Path:
    if args.flash:
        flash = Path(args.flash)
        if not flash.is_dir():
            raise UserError("--flash %s: no such folder" % args.flash)
        return flash
    from host.emulator.vfs import populate_flash

    tmp = Path(tempfile.mkdtemp(prefix="emu-flash-"))
    cleanup.callback(shutil.rmtree, tmp, True)
    if not args.blank:
        populate_flash(tmp, REPO)
    return tmp


def make_plant(rig: Rig, flash: Path) -> Any:
    """The rig's plant behind the board's pins, or a trivial one if the pieces are missing."""
    from host.emulator.plant_io import ChannelAdapter, TrivialPlant, load_board_config

    config: dict[str, Any] | None = None
    for candidate in (flash / "device" / "board_config.py", REPO / "device" / "board_config.py"):
        if candidate.is_file():
            try:
                config = load_board_config(candidate)
            except Exception as exc:  # a broken config must not stop the emulator starting
                sys.stderr.write("emulator: cannot read %s: %r\n" % (candidate, exc))
                continue
            break
    start = rig.start_pose()
    try:
        from host.sim import plant as sim_plant
    except ImportError:
        sim_plant = None  # type: ignore[assignment]
    if config is None or sim_plant is None or "PUMP_PINS" not in config:
        pins = tuple(config.get("PUMP_PINS", ()) + config.get("VALVE_PINS", ())) if config else ()
        return TrivialPlant(start, pins)
    return ChannelAdapter(sim_plant.PlantSim.from_rig(rig), config)


def _start_imu(board: Any, rig: Rig) -> Any:
    try:
        from host.sim.imu_server import ImuServer
    except ImportError:
        return None

    def angles() -> tuple[float, float]:
        theta = board.plant_angles
        if theta is None:
            raise RuntimeError("plant has no angles")
        return theta

    return ImuServer(angles, rig).start()


def _fault_hooks(board: Any, stall_ms: int) -> None:
    """SIGUSR1 resets the board (its RUN pin); SIGUSR2 stalls the firmware loop once.

    The stall blocks the firmware thread inside its next ``ticks_us()`` (the loop
    reads it every pass), as a long GC pause or a slow tick would; the plant, the
    IMUs and the line go on. Both are stamped in the trace (``fault_hook``).
    """
    stall = threading.Event()
    plain_ticks_us = board.ticks.ticks_us

    def ticks_us() -> int:
        if stall.is_set() and threading.current_thread().name == "firmware":
            stall.clear()
            board.trace.event("fault_hook", value=stall_ms, detail="stall begins")
            time.sleep(stall_ms / 1000)
            board.trace.event("fault_hook", value=stall_ms, detail="stall ends")
        return plain_ticks_us()

    def on_reset(signum: int, frame: Any) -> None:
        board.trace.event("fault_hook", detail="reset pin")
        board.request_hard_reset("reset_pin")

    board.ticks.ticks_us = ticks_us
    signal.signal(signal.SIGUSR1, on_reset)
    signal.signal(signal.SIGUSR2, lambda signum, frame: stall.set())


def run(args: argparse.Namespace) -> int:
    _check_args(args)
    rig = load_rig(args.rig)
    from host.emulator.board import Board

    with contextlib.ExitStack() as cleanup:
        flash = _flash_dir(args, cleanup)
        plant = make_plant(rig, flash)
        trace = Path(args.trace) if args.trace else None
        if trace is not None:
            if not trace.parent.is_dir():
                raise UserError(f"--trace {args.trace}: folder {trace.parent} does not exist")
            if trace.is_dir():
                raise UserError(f"--trace {args.trace}: is a folder, expected a CSV file name")
            try:
                trace.open("a").close()
            except OSError as exc:
                raise UserError(f"--trace {args.trace}: cannot write ({exc.strerror})") from None
        stop = threading.Event()

        def on_signal(signum: int, frame: Any) -> None:
            stop.set()

        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)
        board = Board(
            flash,
            trace_path=trace,
            plant=plant,
            plant_hz=args.plant_hz,
            ticks_wrap_s=args.ticks_wrap_s,
            held_low=args.hold_low,
        )
        cleanup.callback(board.stop)
        _fault_hooks(board, args.stall_ms)
        print("PORT", board.port_path, flush=True)
        board.start()
        imu = None if args.no_imu else _start_imu(board, rig)
        if imu is not None:
            cleanup.callback(imu.stop)
            print("IMU", imu.address, flush=True)
        print("FLASH", flash, flush=True)
        print("READY", flush=True)
        while not stop.wait(0.5):
            pass
    return 0
