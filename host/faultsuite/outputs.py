"""The board's outputs over a repetition, read from the emulator's trace: when they were safe."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from host.emulator.plant_io import load_board_config
from host.emulator.trace import read_trace
from host.faultsuite.records import REPO
from host.rig import Rig


@dataclass
class Pins:
    """The board's pump and vent pins per channel, and the bidirectional pairs."""

    pump: list[int]
    vent: list[int]
    pairs: list[tuple[int, int]]  # channel indices that must never inflate together

    @classmethod
    def of(cls, rig: Rig) -> Pins:
        cfg = load_board_config(REPO / "device" / "board_config.py")
        pairs = [
            (int(a.channels[0]), int(a.channels[1]))
            for a in rig.actuators.values()
            if a.kind == "bidirectional"
        ]
        return cls(list(cfg["PUMP_PINS"]), list(cfg["VALVE_PINS"]), pairs)


class OutputTrace:
    """An emulator trace (``read_trace``) as the suite judges it: the outputs over time."""

    def __init__(self, path: Path, pins: Pins) -> None:
        rec = read_trace(path)
        self.events = rec.events  # rows of one event, as the reader gives them
        self.rows = rec.rows
        self.t0 = rec.t0
        self.pins = pins
        self.end = float(self.rows[-1]["t_s"]) if self.rows else 0.0
        duty: dict[int, float] = {}
        self.timeline: list[tuple[float, dict[int, float]]] = [(0.0, {})]
        for r in self.rows:
            if r["event"] == "pwm":
                duty[int(r["pin"])] = float(r["value"])
                self.timeline.append((float(r["t_s"]), dict(duty)))

    def at(self, t: float) -> float:
        """Trace time of a monotonic instant."""
        return t - self.t0

    def frames(self, direction: str, msg: str | None = None) -> list[dict[str, str]]:
        return [
            r
            for r in self.rows
            if r["event"] == "frame" and r["dir"] == direction and (msg is None or r["msg"] == msg)
        ]

    def safe(self, d: dict[int, float]) -> bool:
        return all(d.get(p, 0.0) == 0.0 for p in self.pins.pump + self.pins.vent)

    def first_safe_after(self, t: float) -> float | None:
        """The moment from which the outputs stay safe to the end of the trace (not before t)."""
        t_safe: float | None = None
        for tt, d in self.timeline:
            if not self.safe(d):
                t_safe = None
            elif t_safe is None:
                t_safe = tt
        return None if t_safe is None else max(t_safe, t)

    def pumping_after(self, t: float) -> float | None:
        """First moment after ``t`` with any pump on (None: none)."""
        return next(
            (
                tt
                for tt, d in self.timeline
                if tt > t and any(d.get(p, 0) > 0 for p in self.pins.pump)
            ),
            None,
        )

    def closed_pump_after(self, t: float) -> float | None:
        """First moment after ``t`` with a pump on and its vent closed."""
        pv = list(zip(self.pins.pump, self.pins.vent, strict=True))
        return next(
            (
                tt
                for tt, d in self.timeline
                if tt > t and any(d.get(p, 0) > 0 and d.get(v, 0) > 0 for p, v in pv)
            ),
            None,
        )

    def inflating(self, d: dict[int, float], ch: int) -> bool:
        """Pump on and vent closed (normally-open vent valve energised)."""
        return d.get(self.pins.pump[ch], 0) > 0 and d.get(self.pins.vent[ch], 0) > 0

    def both_chambers(self) -> list[float]:
        """Each stretch (s) when both chambers of a bidirectional actuator were inflating."""
        spans: list[float] = []
        start: float | None = None
        for t, d in self.timeline:
            both = any(self.inflating(d, a) and self.inflating(d, b) for a, b in self.pins.pairs)
            if both and start is None:
                start = t
            elif not both and start is not None:
                spans.append(t - start)
                start = None
        if start is not None:
            spans.append(self.end - start)
        return spans

    def states_between(self, t_a: float, t_b: float) -> list[str]:
        return [
            r["detail"].split(" ")[0]
            for r in self.rows
            if r["event"] == "state" and t_a < float(r["t_s"]) <= t_b
        ]

    def faulted_after(self, t: float) -> bool:
        return "FAULT" in self.states_between(t, math.inf)
