"""The rp2040 engine: one tracked run with the board on the emulated RP2040, on a virtual clock.

As in :mod:`host.run.lockstep`, the unchanged host ``run()`` tracks a target on
a simulated arm and its IMUs (:class:`~host.run.lockstep.SimulatedArm`), but
the board is :mod:`host.chip`'s emulated RP2040: the committed MicroPython image
booting the files ``softwear flash`` puts on a board (``.mpy`` by default, as
``flash`` installs them), the real ``main.py`` and ``hal.py`` on the Cortex-M0+
instruction set, the real ``machine`` module. Its outputs and its link are the
chip's own:

- chip time is the clock's time: the chip powers on at the clock's 0 and runs only
  when the world runs (``Chip.run_until_ns``), in steps of ``step_s`` (1 ms) while
  the host sleeps, so a run is deterministic for a seed (the chip's ring-oscillator
  seed included);
- the USB CDC is the link (:class:`ChipTransport`), ``link_latency_s`` each way. The
  chip is kept exactly one latency ahead of the host's clock: the host's bytes go to
  ``Chip.write`` at the chip time they arrive, and each USB packet the chip sends,
  stamped with the chip time it left, reaches the host one latency later;
- the PWM duties of the pump and valve pins (``device/board_config.py``), as each
  slice latched them, at their chip times, are the plant's inputs, piecewise
  constant between changes; a valve pin's duty is its energised time, so with
  normally-open valves (``VALVE_ENERGISED_VENTS = False``) the vent's opening is
  ``1 - duty``. Before the firmware drives them the pins are off: pumps stopped,
  vents open, as on a board.

The IMU slots, their latency and phase are the lockstep engine's
(:class:`~host.run.lockstep.Latencies`); the board's tick phase is whatever the
chip's boot makes it. Pressure sensors are not emulated: a rig that caps pressure is
refused. The chip runs 5 to 10 times slower than its own clock on this kind of machine.

    result = run_chip("P4", seed=3, log_dir="runs/rp2040")
    result.run.exit_code, result.theta_rad      # 0, the true joint angles at every IMU slot
"""

from __future__ import annotations

import collections
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from types import TracebackType

from device import board_config
from host import mpy
from host.chip import Chip, ChipError, DutyChange, build_image, check_setup, manifest_files
from host.chip.driver import DEFAULT_UF2
from host.errors import UserError
from host.link import fastcodec
from host.link.clock import Clock, VirtualClock
from host.link.configure import config_fields
from host.link.transport import Arrivals
from host.rig import Rig, load_rig
from host.run.lockstep import Latencies, LockstepResult, SimulatedArm, run_in_world
from protocol import codec

_N_CHANNELS = len(board_config.PUMP_PINS)
_STATE_NAMES = codec.STATE_NAMES
_WITH_STATE = ("TELEMETRY", "ACK", "HELLO_REPLY")  # board frames that carry its state


def check_engine() -> None:
    """UserError (one line, what to install) unless the emulated chip can run here."""
    try:
        check_setup()
    except ChipError as exc:
        raise UserError(f"--engine rp2040: {exc}") from None
    if not mpy.available():
        raise UserError("--engine rp2040: mpy-cross is not installed (make setup installs it)")


class ChipTransport:
    """The host's side of the chip's USB CDC: polled, each chunk stamped with its arrival."""

    blocking = False

    def __init__(self, world: ChipRig) -> None:
        self._world = world
        self._rx = Arrivals()
        self.closed = False

    def write(self, data: bytes) -> None:
        if self.closed:
            raise OSError("the emulated chip's USB line is closed")
        self._world.sync()  # the chip at the time these bytes reach it
        self._world.chip.write(bytes(data))

    def deliver(self, arrival_us: int, data: bytes) -> None:
        """Bytes the chip sent, due at the host at ``arrival_us`` (in order)."""
        if not self.closed:
            self._rx.put(arrival_us, data)

    def receive(self, clock: Clock) -> list[tuple[float, bytes]]:
        self._world.sync()
        return self._rx.due(self._world.clock.t_us)

    def close(self) -> None:
        self.closed = True


class ChipRig(SimulatedArm):
    """The emulated RP2040 running the firmware, the plant and the IMUs on one virtual clock.

    ``compiled``: the ``.mpy`` file set (``softwear flash``), else ``.py`` (``--py``);
    ``files`` replaces the manifest's (board path -> contents). ``step_s`` is how much
    chip time runs at a time while the host waits. ``states`` are the board's, read
    from its own frames (``BOOT`` until the first, ``RESET`` at a watchdog reset);
    ``pump`` and ``vent`` the plant's inputs now. Close it (or use ``with``): the chip
    is a ``node`` process.
    """

    transport: ChipTransport

    def __init__(
        self,
        rig: Rig,
        seed: int | None = None,
        latencies: Latencies | None = None,
        clock: VirtualClock | None = None,
        plant_step_s: float = 0.002,
        plant_rig: Rig | None = None,
        compiled: bool = True,
        step_s: float = 0.001,
        files: dict[str, bytes] | None = None,
        uf2: Path = DEFAULT_UF2,
    ) -> None:
        if any(config_fields(rig)["pressure_cap"]):
            raise UserError(
                "--engine rp2040: the rig caps pressure ([board] pressure_cap_kpa), and the "
                "emulated chip has no pressure sensors; use --engine lockstep"
            )
        super().__init__(rig, seed, latencies, clock, plant_step_s, plant_rig)
        self._link_us = round(self.latencies.link_s * 1e6)
        self._step_us = max(1, round(step_s * 1e6))
        self._plant_step_ns = self._plant_step_us * 1000
        self._plant_ns = self.clock.t_us * 1000
        self._t0_ns = self.clock.t_us * 1000  # the chip's power-on on the clock
        self._pins: dict[int, tuple[bool, int]] = {}  # gpio -> (is a pump, channel)
        for ch, gpio in enumerate(board_config.PUMP_PINS):
            self._pins[gpio] = (True, ch)
        for ch, gpio in enumerate(board_config.VALVE_PINS):
            self._pins[gpio] = (False, ch)
        self._vents_energised = bool(board_config.VALVE_ENERGISED_VENTS)
        self.pump = [0.0] * _N_CHANNELS
        self.vent = [0.0 if self._vents_energised else 1.0] * _N_CHANNELS
        self._changes: collections.deque[DutyChange] = collections.deque()
        self.sent_bytes = 0  # every byte the chip sent over USB
        self.first_byte_s: float | None = None  # when the firmware first spoke (clock time)
        self._tap = codec.FrameDecoder(decode=fastcodec.decode_frame)
        if files is None:
            with tempfile.TemporaryDirectory(prefix="chip-rig-") as tmp:
                files = manifest_files(compiled=compiled, build=Path(tmp))
        chip_seed = (rig.sim.seed if seed is None else seed) & 0xFFFFFFFF or 1
        self.chip = Chip(fs_image=build_image(files), uf2=uf2, seed=chip_seed)
        self.transport = ChipTransport(self)
        self.states.append((self.clock.now(), "BOOT"))
        self.clock.call_at_us(self.clock.t_us + self._step_us, self._step)
        self.start_sensors()

    # --- the chip ---------------------------------------------------------------

    def sync(self) -> None:
        """Run the chip to one link latency past the clock's present; take what it did."""
        target = self._t0_ns + (self.clock.t_us + self._link_us) * 1000
        if target <= self.chip.now_ns:
            return
        result = self.chip.run_until_ns(target)
        self.chip.read()  # taken from the result: nothing piles up in the driver
        self.chip.pwm_changes()
        self.chip.events()
        for change in result.pwm:
            if change.gpio in self._pins:
                self._changes.append(change)
        at = 0
        for t_ns, n in result.usb_chunks:
            data = result.usb[at : at + n]
            at += n
            sent_us = -(-(t_ns - self._t0_ns) // 1000)  # the first microsecond at or after it
            self.transport.deliver(sent_us + self._link_us, data)
            self._note(data, sent_us * 1e-6)
        for event in result.events:
            if event.kind == "reset":
                self.states.append(((event.t_ns - self._t0_ns) * 1e-9, "RESET"))

    def _note(self, data: bytes, t_s: float) -> None:
        """The board's state, from its own frames as they leave."""
        if self.first_byte_s is None:
            self.first_byte_s = t_s
        self.sent_bytes += len(data)
        for item in self._tap.feed(data):
            if isinstance(item, codec.ProtocolError) or item.msg not in _WITH_STATE:
                continue
            name = _STATE_NAMES.get(item.fields["state"], str(item.fields["state"]))
            if self.states[-1][1] != name:
                self.states.append((t_s, name))

    def _step(self) -> None:
        self.sync()
        self.clock.call_at_us(self.clock.t_us + self._step_us, self._step)

    def wait_ready(self, timeout_s: float = 10.0) -> None:
        """Run the world until the firmware has sent its first bytes (it boots, probes, opens
        the link: about 1 s of chip time from ``.mpy``, 3 s from ``.py``)."""
        deadline = self.clock.now() + timeout_s
        while self.first_byte_s is None:
            if self.clock.now() >= deadline:
                raise UserError(
                    f"the emulated RP2040 sent nothing within {timeout_s:g} s of chip time "
                    "(is the firmware on its image?)"
                )
            self.clock.sleep_until(self.clock.now() + 0.01)

    # --- the arm ------------------------------------------------------------------

    def advance_plant(self) -> None:
        """Integrate the plant up to the clock's present, each duty from its chip time on."""
        self.sync()
        t_ns = self._t0_ns + self.clock.t_us * 1000
        changes = self._changes
        while True:
            while changes and changes[0].t_ns <= self._plant_ns:
                self._apply(changes.popleft())
            if self._plant_ns >= t_ns:
                return
            end = min(t_ns, self._plant_ns + self._plant_step_ns)
            if changes and changes[0].t_ns < end:
                end = changes[0].t_ns
            self.plant.step((end - self._plant_ns) * 1e-9, self.pump, self.vent)
            self._plant_ns = end

    def _apply(self, change: DutyChange) -> None:
        is_pump, ch = self._pins[change.gpio]
        if is_pump:
            self.pump[ch] = change.duty
        else:
            self.vent[ch] = change.duty if self._vents_energised else 1.0 - change.duty

    # --- lifetime -----------------------------------------------------------------

    def close(self) -> None:
        """Stop the chip (idempotent)."""
        self.transport.close()
        self.chip.close()

    def __enter__(self) -> ChipRig:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def run_chip(
    target: str | tuple[float, float, float],
    rig: str | Rig | None = None,
    seed: int | None = None,
    log_dir: str | Path = "runs/rp2040",
    log_folder: str | Path | None = None,
    settle_s: float = 1.0,
    hold_s: float = 2.0,
    duration: str | float = "auto",
    latencies: Latencies | None = None,
    prepare: Callable[[ChipRig], None] | None = None,
    plant_rig: Rig | None = None,
    compiled: bool = True,
) -> LockstepResult:
    """Track ``target`` once with the board on the emulated chip: as ``run_lockstep``.

    The sensors calibrate while the chip boots; the host connects once the firmware
    has spoken. ``prepare(world)`` runs just before that (the place to schedule a fault).
    """
    wall0 = time.perf_counter()
    the_rig = rig if isinstance(rig, Rig) else load_rig(rig)
    with ChipRig(
        the_rig, seed=seed, latencies=latencies, plant_rig=plant_rig, compiled=compiled
    ) as world:
        world.source.start()  # calibrates at the rest pose while the chip boots
        world.wait_ready()
        if prepare is not None:
            prepare(world)
        return run_in_world(
            world,
            target,
            the_rig,
            log_dir,
            log_folder,
            settle_s,
            hold_s,
            duration,
            wall0,
            port="rp2040",
        )
