"""Lockstep: one tracked run on a virtual clock, the real code on every side of the wire.

An in-process rig stands in for the board, the arm and the sensors, and the
unchanged :func:`host.run.supervisor.run` drives it through its seams:

- the board is ``device/firmware.py``'s :class:`Firmware` itself (its PD,
  channel map, safety and link code), ticked every configured control period
  and fed every byte the host writes, as ``device/main.py`` does;
- its hardware writes the duties into :class:`host.sim.plant.PlantSim`, held
  between writes (a zero-order hold, as a PWM output is) and integrated in
  steps of at most ``plant_step_s`` (2 ms by default: the plant's steps are
  exact for held duties but for the pressure fed to the joint models as its
  step mean, and P4's final true angles at 2 ms differ from those at 0.5 ms by under
  0.01 deg, at 1 ms as the emulator steps by under 0.005 deg, for half the cost);
- :class:`host.sim.imu.SimulatedImus` turns the plant's angles into
  MetaMotionRL notifications every :data:`~host.sim.imu.SAMPLE_PERIOD_S`,
  which reach the host's parser, pairing and estimator (the ones ``--imu sim:``
  uses) after the BLE latency;
- the host's link talks to the board over a :class:`~host.link.transport.PipeTransport`
  with a one-way latency, pumped on the host's thread, and everything runs on one
  :class:`~host.link.clock.VirtualClock`: the host's sleeps run the world.

So the same seed gives the same log, row for row, and a run costs what its
Python costs, not its duration.

    result = run_lockstep("P4", log_dir="runs/lockstep", seed=3)
    result.run.exit_code, result.states          # 0, [(t, "CONFIGURED"), (t, "ARMED"), ...]
    result.t_s, result.theta_rad                 # the true joint angles, every IMU sample

Latencies (:class:`Latencies`): the IMU sample period is the MetaMotionRL's
fixed 100 Hz; the rest are the rig's ``[sim]`` ``imu_latency_s``,
``link_latency_s``, ``board_tick_phase_s`` and ``imu_phase_s`` (a BLE
notification about one 10 ms connection event after its sample, a USB
full-speed frame each way, a board tick and an IMU slot falling inside the
host's stream period rather than on it: a real rig's clocks are not aligned).
The emulator's IMU server delays its notifications by the same ``imu_latency_s``.
"""

from __future__ import annotations

import dataclasses
import io
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from device.firmware import Firmware
from host.imu.paired import PairedQuaternionSource
from host.link.clock import VirtualClock
from host.link.configure import config_fields
from host.link.transport import PipeTransport, Transport
from host.rig import Rig, load_rig
from host.run.supervisor import RunOptions, RunResult, run
from host.sim.client import NotificationFeed
from host.sim.imu import SAMPLE_PERIOD_S, SENSOR_NAMES, SimulatedImus
from host.sim.plant import PlantSim
from protocol import codec

_FULL = 10000  # the firmware's duty unit: 0.01 %
_TICKS_MASK = (1 << 30) - 1  # MicroPython's ticks_ms wrap
_STATE_NAMES = codec.STATE_NAMES


@dataclass(frozen=True)
class Latencies:
    """Delays and clock phases of a real rig, seconds."""

    imu_s: float = 0.010  # IMU sample -> its notification at the host (BLE)
    link_s: float = 0.001  # host -> board and board -> host, each way (USB CDC)
    board_tick_phase_s: float = 0.005  # the board's first tick after power-on
    imu_phase_s: float = 0.003  # the IMUs' first sample slot after power-on

    @classmethod
    def from_rig(cls, rig: Rig) -> Latencies:
        """The rig's ``[sim]`` latencies."""
        sim = rig.sim
        return cls(sim.imu_latency_s, sim.link_latency_s, sim.board_tick_phase_s, sim.imu_phase_s)


class _PlantHardware:
    """The firmware's ``hw``: duties into the plant (held until the next write), pressures out."""

    def __init__(self, rig_: LockstepRig, has_sensors: bool) -> None:
        self._rig = rig_
        self.has_sensors = has_sensors
        self.pump = [0.0] * 4
        self.vent = [1.0] * 4

    def write(self, pump: list[int], vent: list[int]) -> None:
        self._rig.advance_plant()  # the old duties held until now
        for ch in range(len(self.pump)):
            self.pump[ch] = pump[ch] / _FULL
            self.vent[ch] = vent[ch] / _FULL

    def pressure(self, ch: int) -> int:
        if not self.has_sensors:
            return -1
        return round(self._rig.plant.pressure_kpa[ch] * 10.0)  # 0.1 kPa


class SimulatedArm:
    """The arm and its sensors on a virtual clock, for a board engine to drive.

    The plant (``plant_rig``, else ``rig``) at rest at the calibration pose, the
    simulated IMUs sampling it every slot from :meth:`start_sensors` on, and the
    host's side of them (``feeds``, ``source``); ``truth_*`` record the true angles
    at every slot and ``states`` the board's states. A board engine subclasses it:
    it makes ``transport`` (the host's side of the link) and integrates the plant
    with the board's outputs in :meth:`advance_plant`.
    """

    transport: Transport

    def __init__(
        self,
        rig: Rig,
        seed: int | None = None,
        latencies: Latencies | None = None,
        clock: VirtualClock | None = None,
        plant_step_s: float = 0.002,
        plant_rig: Rig | None = None,
    ) -> None:
        self.rig = rig
        self.seed = seed  # None: the rig's own [sim] seed
        self.latencies = latencies or Latencies.from_rig(rig)
        self.clock = clock or VirtualClock()
        lat = self.latencies
        self._imu_us = round(lat.imu_s * 1e6)
        self._slot_us = round(SAMPLE_PERIOD_S * 1e6)
        self._plant_step_us = max(1, round(plant_step_s * 1e6))
        # the host's side of the sensors: the parser's feeds, pairing and estimator
        self.feeds = tuple(NotificationFeed(name) for name in SENSOR_NAMES)
        self.source = PairedQuaternionSource(
            self.feeds[0],
            self.feeds[1],
            rig,
            clock=self.clock.now,
            description="lockstep simulated IMUs",
            sleep=lambda s: self.clock.sleep_until(self.clock.now() + s),
            calibration_timeout_s=2.0,
        )
        # the arm starts where the sensors are calibrated, at rest there
        # the arm as it is (``plant_rig``), which the controller's model may not match
        self.plant = PlantSim.from_rig(plant_rig or rig, seed=seed)
        self.plant.reset(self.source.estimator.calibration_pose_rad)
        self._plant_us = self.clock.t_us
        self.imus = SimulatedImus(rig, seed=seed)
        self.truth_t_s: list[float] = []
        self.truth_rad: list[tuple[float, float]] = []
        self.states: list[tuple[float, str]] = []

    def start_sensors(self) -> None:
        """The IMUs' first sample slot, ``imu_phase_s`` from now; then one every period."""
        self.clock.call_at(self.clock.now() + self.latencies.imu_phase_s, self._imu_slot)

    def advance_plant(self) -> None:
        """Integrate the plant up to the clock's present with the board's outputs."""
        raise NotImplementedError

    def _imu_slot(self) -> None:
        self.advance_plant()
        t_s = self.clock.now()
        theta = self.plant.theta_rad
        self.truth_t_s.append(t_s)
        self.truth_rad.append(theta)
        arrive_us = self.clock.t_us + self._imu_us
        for index, notification in self.imus.slot(t_s, theta[0], theta[1]):
            self.clock.call_at_us(arrive_us, self._delivery(index, notification))
        self.clock.call_at_us(self.clock.t_us + self._slot_us, self._imu_slot)

    def _delivery(self, index: int, notification: bytes) -> Callable[[], None]:
        feed = self.feeds[index]
        return lambda: feed.push(notification, self.clock.now())


class LockstepRig(SimulatedArm):
    """Firmware, plant and IMUs on a virtual clock; ``transport`` and ``source`` face the host.

    Fault injection for tests and campaigns: :meth:`reboot` (a fresh firmware,
    as after a reset) and :meth:`power_off` (no ticks, no bytes either way).
    """

    transport: PipeTransport

    def __init__(
        self,
        rig: Rig,
        seed: int | None = None,
        latencies: Latencies | None = None,
        clock: VirtualClock | None = None,
        plant_step_s: float = 0.002,
        plant_rig: Rig | None = None,
    ) -> None:
        super().__init__(rig, seed, latencies, clock, plant_step_s, plant_rig)
        lat = self.latencies
        self.transport = PipeTransport(self.clock, self._to_board, lat.link_s)
        # pressure sensors where the rig configures a cap (the board refuses a cap it cannot read)
        self.hw = _PlantHardware(self, any(config_fields(rig)["pressure_cap"]))
        self._powered = True
        self._boot(0x5EED0000 | ((seed or 0) & 0xFFFF), lat.board_tick_phase_s)
        self.start_sensors()

    # --- the board ------------------------------------------------------------

    def _boot(self, boot_id: int, first_tick_s: float) -> None:
        caps = codec.CAPABILITY_BITS["WATCHDOG"]  # as device/main.py reports
        if self.hw.has_sensors:
            caps |= codec.CAPABILITY_BITS["PRESSURE_SENSORS"]
        self.firmware = Firmware(
            self.hw, self.transport.from_board, b"lockstep", boot_id, False, caps
        )
        self._note_state()
        self._generation = getattr(self, "_generation", 0) + 1
        gen = self._generation
        self.clock.call_at(self.clock.now() + first_tick_s, lambda: self._tick(gen))

    def _ms(self) -> int:
        return (self.clock.t_us // 1000) & _TICKS_MASK

    def _tick(self, generation: int) -> None:
        if generation != self._generation or not self._powered:
            return  # a firmware that was reset or switched off
        fw = self.firmware
        now = self._ms()
        fw.tick(now)
        fw.rx_idle(now)
        self._note_state()
        self.clock.call_at_us(self.clock.t_us + fw.period_us, lambda: self._tick(generation))

    def _to_board(self, data: bytes) -> None:
        if not self._powered:
            return
        fw = self.firmware
        now = self._ms()
        for b in data:
            fw.rx_byte(b, now)
        self._note_state()

    def _note_state(self) -> None:
        name = _STATE_NAMES.get(self.firmware.state, str(self.firmware.state))
        if not self.states or self.states[-1][1] != name:
            self.states.append((self.clock.now(), name))

    def reboot(self, boot_id: int) -> None:
        """Reset the board now: outputs safe, state and configuration forgotten."""
        self._powered = True
        self._boot(boot_id, self.latencies.board_tick_phase_s)

    def power_off(self) -> None:
        """The board stops: no ticks, nothing received or sent (outputs stay safe)."""
        self.firmware.safe_outputs()
        self._powered = False

    # --- the arm -----------------------------------------------------------------

    def advance_plant(self) -> None:
        """Integrate the plant up to the clock's present with the duties held."""
        t_us = self.clock.t_us
        hw = self.hw
        while self._plant_us < t_us:
            step = min(self._plant_step_us, t_us - self._plant_us)
            self.plant.step(step * 1e-6, hw.pump, hw.vent)
            self._plant_us += step


def perturbed_plant(rig: Rig, gain: float, damping: float) -> Rig:
    """``rig`` with every joint model's gain and damping term scaled by ``1 + gain`` and
    ``1 + damping`` (``0.3`` = 30 % more): the arm as it might be, not as identified."""
    plant = {
        name: dataclasses.replace(
            p,
            num=tuple(c * (1.0 + gain) for c in p.num),
            den=tuple(
                c * (1.0 + damping) if i == len(p.den) - 2 else c for i, c in enumerate(p.den)
            ),
        )
        for name, p in rig.plant.items()
    }
    return dataclasses.replace(rig, plant=plant)


@dataclass
class LockstepResult:
    """One lockstep run: the host's result, the board's states and the true joint angles."""

    run: RunResult
    states: list[tuple[float, str]]  # (virtual time, state) at every change
    t_s: np.ndarray  # virtual time of each true sample (one per IMU slot)
    theta_rad: np.ndarray  # (N, 2) true joint angles
    t0_s: float | None  # the run loop's start on the virtual clock (log t_host_s = t - t0)
    wall_s: float
    simulated_s: float
    meta: dict[str, Any] = field(default_factory=dict)

    def truth_at(self, t_host_s: np.ndarray | float) -> np.ndarray:
        """True joint angles at log times ``t_host_s`` (linear between samples)."""
        t = np.asarray(t_host_s, dtype=float) + (self.t0_s or 0.0)
        return np.stack([np.interp(t, self.t_s, self.theta_rad[:, j]) for j in range(2)], -1)


def run_lockstep(
    target: str | tuple[float, float, float],
    rig: str | Rig | None = None,
    seed: int | None = None,
    log_dir: str | Path = "runs/lockstep",
    log_folder: str | Path | None = None,
    settle_s: float = 1.0,
    hold_s: float = 2.0,
    duration: str | float = "auto",
    latencies: Latencies | None = None,
    prepare: Callable[[LockstepRig], None] | None = None,
    plant_rig: Rig | None = None,
) -> LockstepResult:
    """Track ``target`` once in lockstep: calibrate, then the whole ``host run`` path.

    ``prepare(world)`` is called once the sensors are calibrated, before the
    host connects: the place to schedule a fault (``world.clock.call_at(t, world.power_off)``).
    ``plant_rig`` simulates another arm than the one ``rig`` describes to the controller
    (:func:`perturbed_plant`).
    """
    wall0 = time.perf_counter()
    the_rig = rig if isinstance(rig, Rig) else load_rig(rig)
    world = LockstepRig(the_rig, seed=seed, latencies=latencies, plant_rig=plant_rig)
    world.source.start()  # calibrates at the rest pose, the world running meanwhile
    if prepare is not None:
        prepare(world)
    return run_in_world(
        world, target, the_rig, log_dir, log_folder, settle_s, hold_s, duration, wall0
    )


def run_in_world(
    world: SimulatedArm,
    target: str | tuple[float, float, float],
    rig: Rig,
    log_dir: str | Path = "runs/lockstep",
    log_folder: str | Path | None = None,
    settle_s: float = 1.0,
    hold_s: float = 2.0,
    duration: str | float = "auto",
    wall0: float | None = None,
    port: str = "lockstep",
) -> LockstepResult:
    """The unchanged ``host run`` on a world whose sensors are calibrated: its result and truth.

    ``port`` names the board in the run's log (``lockstep``, ``rp2040``)."""
    wall0 = time.perf_counter() if wall0 is None else wall0
    opts = RunOptions(
        port=port,
        target=target,
        imu="lockstep",
        rig=rig,
        log_dir=str(log_dir),
        log_folder=None if log_folder is None else str(log_folder),
        duration=duration,
        settle_s=settle_s,
        hold_s=hold_s,
        status_line=False,
    )
    result = run(
        opts, source=world.source, out=io.StringIO(), clock=world.clock, transport=world.transport
    )
    meta: dict[str, Any] = {}
    if result.log_folder is not None:
        meta = json.loads((result.log_folder / "run.json").read_text())
    return LockstepResult(
        run=result,
        states=world.states,
        t_s=np.asarray(world.truth_t_s),
        theta_rad=np.asarray(world.truth_rad).reshape(-1, 2),
        t0_s=meta.get("t0_monotonic"),
        wall_s=time.perf_counter() - wall0,
        simulated_s=world.clock.now(),
        meta=meta,
    )
