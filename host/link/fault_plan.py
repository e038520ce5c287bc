"""Who may clear which fault: the board's sticky faults sorted by what they mean.

A fault is the board saying it went safe and why. No host clears one on its
own (``run`` refuses to start on a board in FAULT and names the faults with
their cause); a person clears them, knowing why they happened:

- *stale data* (the table's STALE class: STALE_MEASUREMENT, STALE_SETPOINT,
  OVERRUN): the data stopped or came late (a host killed or frozen mid-run, a
  stalled sensor, a jammed line). The board did what it should; ``host
  clear-faults`` (or ``run --clear-faults``) clears them.
- *hardware or firmware* (the HARDWARE class: OVERPRESSURE, INTERNAL, an
  unexpected WATCHDOG_RESET..., and any fault this host does not know):
  something misbehaved. The board itself refuses to clear them (NEEDS_RESET):
  ``host reset`` starts the firmware afresh (a new boot id), once the rig has
  been checked, and the new boot reports what the last one ended with.
- *informational* (the INFO class): reported, never blocking.

The classes are the protocol table's (``protocol/table.py`` FAULT_CLASSES),
which the board enforces; this module only words them for a person.

    plan = sort_faults(info.faults)
    if plan.hardware: raise BoardError(plan.refusal(port))
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from host.errors import BoardError, command_hint
from protocol import codec, table

STALE = tuple(name for _bit, name, _d in table.FAULTS if codec.FAULT_CLASS[name] == "STALE")
INFORMATIONAL = tuple(name for _bit, name, _d in table.FAULTS if codec.FAULT_CLASS[name] == "INFO")

# What each fault most likely means at the rig, in a few words.
CAUSES = {
    "STALE_MEASUREMENT": "no fresh measurement within the joint timeout",
    "STALE_SETPOINT": "no fresh setpoint within the timeout",
    "OVERPRESSURE": "a chamber read above its pressure cap",
    "INTERNAL": "the firmware caught an exception in its control loop",
    "WATCHDOG_RESET": "the board booted from a watchdog reset",
    "OVERRUN": "the loop did not hold its rate",
    "MEAS_OUT_OF_RANGE": "a measurement beyond the joint's range and margin",
    "PRESSURE_SENSOR": "a pressure sensor unplugged or railed",
}


def describe(names: list[str] | tuple[str, ...]) -> str:
    """'STALE_SETPOINT (no fresh setpoint within the timeout), ...'."""
    return ", ".join(f"{n} ({CAUSES[n]})" if n in CAUSES else n for n in names)


@dataclass(frozen=True)
class FaultPlan:
    """A board's fault names, sorted: what a person may clear, and what needs a reset."""

    stale: tuple[str, ...]
    hardware: tuple[str, ...]
    informational: tuple[str, ...]

    @property
    def clearable_mask(self) -> int:
        """The bits ``clear-faults`` may clear: stale data and informational flags."""
        return sum(codec.FAULT_BITS[n] for n in self.stale + self.informational)

    def reset_refusal(self, port: str) -> str:
        return (
            f"the board on {port} reports {describe(self.hardware)}: the hardware or firmware "
            "misbehaved, which clearing a flag does not undo; check the rig, then restart "
            f"the firmware: {command_hint('reset')} --port {port}"
        )

    def clear_refusal(self, port: str) -> str:
        return (
            f"the board on {port} is in FAULT: {describe(self.stale)} (a host killed or "
            "frozen mid-run, a stalled sensor?); once you know why, clear it: "
            f"{command_hint('clear-faults')} --port {port} (or run --clear-faults)"
        )


def sort_faults(names: list[str]) -> FaultPlan:
    known = set(STALE) | set(INFORMATIONAL)
    return FaultPlan(
        stale=tuple(n for n in names if n in STALE),
        hardware=tuple(n for n in names if n not in known),  # unknown: the cautious side
        informational=tuple(n for n in names if n in INFORMATIONAL),
    )


def face_faults(session: Any, names: list[str], port: str, clear: bool, out: Any) -> None:
    """Refuse a faulted board, naming the faults; clear stale ones only when ``clear`` says so."""
    plan = sort_faults(names)
    if plan.hardware:
        raise BoardError(plan.reset_refusal(port))
    if plan.stale and not clear:
        raise BoardError(plan.clear_refusal(port))
    if plan.stale:
        print(f"clearing, as --clear-faults asks: {describe(plan.stale)}", file=out)
        session.clear_faults(sum(codec.FAULT_BITS[n] for n in plan.stale))
