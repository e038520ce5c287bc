"""What a plant sees of an emulated board: its outputs, its inputs, the rig's channels."""

from __future__ import annotations

import builtins
import importlib
import types
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

from host.emulator.hardware import Hardware


class BoardIO:
    """What a plant may touch: the outputs (read) and the inputs (write)."""

    def __init__(self, hw: Hardware) -> None:
        self._hw = hw

    def pwm_duty(self, pin: int) -> float:
        """Duty fraction 0..1 of a pin (a digital output counts as 0 or 1)."""
        return self._hw.output(pin)

    def set_adc(self, pin: int, u16: int) -> None:
        """The reading ``ADC(pin).read_u16()`` returns from now on (GPIO26..29 or channel)."""
        self._hw.set_adc(pin, u16)

    def set_input(self, pin: int, level: int | None) -> None:
        """Drive an input pin from outside (None: released to its pull)."""
        self._hw.set_input(pin, level)


class Plant(Protocol):
    def step(self, dt_s: float, board_io: BoardIO) -> None: ...


class TrivialPlant:
    """A plant that only records the duties of ``pins``; its angles never move."""

    def __init__(self, theta_rad: Sequence[float] = (0.0, 0.0), pins: Sequence[int] = ()) -> None:
        self.theta_rad = (float(theta_rad[0]), float(theta_rad[1]))
        self.pins = tuple(pins)
        self.last_duty: dict[int, float] = {}
        self.t_s = 0.0

    def step(self, dt_s: float, board_io: BoardIO) -> None:
        self.t_s += dt_s
        self.last_duty = {p: board_io.pwm_duty(p) for p in self.pins}


class _Sim(Protocol):
    @property
    def theta_rad(self) -> tuple[float, float]: ...

    def step(self, dt_s: float, pump_duty: Sequence[float], vent_open: Sequence[float]) -> None: ...


def load_board_config(path: Path) -> dict[str, Any]:
    """The names defined by a board-config file (MicroPython data, run under CPython)."""
    const_mod = types.ModuleType("micropython")
    const_mod.const = lambda x: x  # type: ignore[attr-defined]

    def _import(name: str, *args: Any, **kwargs: Any) -> Any:
        if name == "micropython":
            return const_mod
        return importlib.import_module(name)

    env: dict[str, Any] = {"__builtins__": {**builtins.__dict__, "__import__": _import}}
    exec(compile(path.read_text(), str(path), "exec"), env)
    return {k: v for k, v in env.items() if not k.startswith("__")}


class ChannelAdapter:
    """Couples a channel-level plant (``PlantSim``) to board pins via the board config.

    Channel i is pump ``PUMP_PINS[i]`` plus valve ``VALVE_PINS[i]``; with
    ``VALVE_ENERGISED_VENTS`` False (normally-open vent valves) a valve at duty
    d leaves the vent open 1 - d. Pressures go to ``PRESSURE_ADC_PINS`` when set.
    """

    def __init__(self, sim: _Sim, config: Mapping[str, Any]) -> None:
        self.sim = sim
        try:
            self.pump_pins = tuple(int(p) for p in config["PUMP_PINS"])
            self.valve_pins = tuple(int(p) for p in config["VALVE_PINS"])
        except KeyError as exc:
            raise ValueError("board config has no %s" % exc.args[0]) from None
        self.energised_vents = bool(config.get("VALVE_ENERGISED_VENTS", False))
        self.pressure_pins = tuple(config.get("PRESSURE_ADC_PINS", ()) or ())
        self.pressure_offset = float(config.get("PRESSURE_OFFSET", 0))
        self.kpa_per_count = float(config.get("PRESSURE_KPA_PER_COUNT", 0) or 0)

    @property
    def theta_rad(self) -> tuple[float, float]:
        return self.sim.theta_rad

    def channel_inputs(self, board_io: BoardIO) -> tuple[list[float], list[float]]:
        pump = [board_io.pwm_duty(p) for p in self.pump_pins]
        valve = [board_io.pwm_duty(p) for p in self.valve_pins]
        vent = valve if self.energised_vents else [1.0 - v for v in valve]
        return pump, vent

    def step(self, dt_s: float, board_io: BoardIO) -> None:
        pump, vent = self.channel_inputs(board_io)
        self.sim.step(dt_s, pump, vent)
        if self.kpa_per_count > 0:
            pressures = getattr(self.sim, "pressure_kpa", ())
            for pin, kpa in zip(self.pressure_pins, pressures, strict=False):
                if pin is not None:
                    board_io.set_adc(
                        int(pin), round(self.pressure_offset + kpa / self.kpa_per_count)
                    )
