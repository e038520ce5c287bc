"""The fault suite's records: a fault, what it acts on, one repetition's result, the bounds."""

from __future__ import annotations

import subprocess
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

from host.emulator import EmulatorHandle
from host.faultsuite.proxy import ImuProxy, JunkWriter, LineProxy
from host.rig import Rig

REPO = Path(__file__).resolve().parents[2]
SCHED_ALLOWANCE_MS = 5.0  # the emulator's thread scheduling on a shared machine
HELLO_BOUND_MS = 100.0
QUIET_S = 0.1  # the line is quiet this long before the HELLO


@dataclass
class World:
    """What a fault acts on during one repetition."""

    emu: EmulatorHandle
    host: subprocess.Popen[bytes] | None
    line: LineProxy | None
    imu: ImuProxy | None
    rig: Rig
    junk: JunkWriter | None = None
    folder: Path | None = None  # the host's run folder (its telemetry.csv)


@dataclass(kw_only=True)
class Rep:
    figure_ms: float | None
    ok: bool
    notes: list[str] = field(default_factory=list)
    host_exit: int | None = None
    host_reason: str = ""
    rows_lost: int | None = None
    hello_ms: float | None = None
    hello_checked: bool = False
    host_stall_ms: float = 0.0  # the host's own longest tick gap (a loaded machine)
    both_chambers: list[float] = field(default_factory=list)  # each overlap, s


class Kind(Enum):
    """The rule a fault is judged by (each has its judge: ``JUDGES``)."""

    SAFE = "safe"  # the board goes safe within the bound and stays safe
    RESET = "reset"  # the board resets: safe at once, the host exits non-zero
    RIDE = "ride"  # the board stays STREAMING through it
    REFUSE = "refuse"  # the board answers with ERROR and stays STREAMING
    FRESH = "fresh"  # the board never acts on data older than the bound
    OFFLINE = "offline"  # judged by its own function, without a run


@dataclass
class Fault:
    """One fault: how to provoke it, which rule it is judged by, and the figure."""

    key: str
    what: str
    kind: Kind
    inject: Callable[[World], None] = lambda w: None
    line: bool = False
    imu: bool = False
    emu_args: tuple[str, ...] = ()
    offline: Callable[[Path, Rig, int, bool], Rep] | None = None
    imu_hold: bool = False  # the host may hold IMU data stall_timeout_s first
    refused: bool = False  # the board gets frames it must refuse from the fault on
    sample_loss: bool = False  # the sample behind the data froze at the fault

    def bound_ms(self, rig: Rig) -> float:
        timeout = 1000 * min(j.timeout_s for j in rig.joint_list)
        tick = 1000 / rig.control.loop_hz
        extra = 1000 * rig.imu.stall_timeout_s if self.imu_hold else 0.0
        return timeout + tick + extra

    def bound_text(self, rig: Rig) -> str:
        b = self.bound_ms(rig)
        tick = 1000 / rig.control.loop_hz
        return {
            Kind.SAFE: "safe <= %.0f ms and stays safe" % b,
            Kind.RESET: "safe at once, stays safe, host exits non-zero",
            Kind.RIDE: "stays STREAMING, gap < %.0f ms" % (b - tick),
            Kind.REFUSE: "ERROR reply, stays STREAMING",
            Kind.FRESH: "never acts on data > %.0f ms old" % (b - tick),
            Kind.OFFLINE: "see detail",
        }[self.kind]
