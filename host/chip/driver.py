"""The emulated RP2040 as a Python object: ``node tools/rp2040/chip.mjs`` behind typed methods.

Chip time moves only in :meth:`Chip.run_us`, deterministically: the same image, inputs
and calls give the same bytes at the same chip nanoseconds, however fast the host is.
Each run returns what the device sent over USB CDC and every change of a pin's duty
(PWM as latched by its slice, or a plain output's level as 0 or 1) with its chip time,
so a plant can integrate the outputs as piecewise-constant functions of chip time.

    with Chip(fs_image=build_image({"main.py": b"print('hi')\\n"})) as chip:
        chip.run_us(2_000_000)
        print(chip.read(), chip.duties([2, 3]))
"""

from __future__ import annotations

import base64
import json
import shutil
import subprocess
import tempfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Literal

REPO = Path(__file__).resolve().parents[2]
NODE_PROJECT = REPO / "tools" / "rp2040"
CHIP_SCRIPT = NODE_PROJECT / "chip.mjs"
DEFAULT_UF2 = NODE_PROJECT / "firmware" / "micropython-v1.23.0-RPI_PICO.uf2"
# device/board_config.py's REPL_PIN: held low, the firmware skips itself. rp2040js models
# no pad pull-ups, so the pin is driven high unless the caller says otherwise.
DEFAULT_INPUTS: Mapping[int, bool] = {15: True}

WATCHDOG_SCRATCH0 = 0x4005800C
WATCHDOG_REASON = 0x40058008
FUNC_PWM = 4
FUNC_SIO = 5


class ChipError(RuntimeError):
    """The chip driver refused a command, or died (the message ends with its stderr)."""


class ChipSetupError(ChipError):
    """Something the emulated chip needs is not installed or built."""


@dataclass(frozen=True)
class DutyChange:
    """A GPIO's duty (fraction of time high, 0..1) from ``t_ns`` on, chip nanoseconds."""

    t_ns: int
    gpio: int
    duty: float


@dataclass(frozen=True)
class LevelChange:
    """A GPIO under SIO (a plain output) going to ``level`` at ``t_ns``."""

    t_ns: int
    gpio: int
    level: int


@dataclass(frozen=True)
class ChipEvent:
    """Something the chip did: ``usb`` connected/disconnected, ``watchdog`` timer/force,
    ``reset`` (the chip restarted, its clock from 0), ``halt`` (a breakpoint)."""

    t_ns: int
    kind: str
    detail: str


@dataclass(frozen=True)
class RunResult:
    """What one :meth:`Chip.run_us` saw; ``usb_chunks`` are (t_ns, bytes) of each USB IN packet."""

    t_ns: int
    usb: bytes
    usb_chunks: tuple[tuple[int, int], ...]
    pwm: tuple[DutyChange, ...]
    levels: tuple[LevelChange, ...]
    events: tuple[ChipEvent, ...]


@dataclass(frozen=True)
class PwmState:
    """A PWM slice's registers as written (CC and TOP latch at the next wrap)."""

    slice: int
    channel: str
    enabled: bool
    phase_correct: bool
    csr: int
    div: int
    cc: int
    top: int
    compare: int  # this channel's half of CC: high while the counter is below it

    @property
    def frequency_hz(self) -> float:
        """The PWM frequency at the emulated 125 MHz clk_sys."""
        div = (self.div >> 4) + (self.div & 0xF) / 16 or 256.0
        return 125e6 / div / (self.top + 1) / (2 if self.phase_correct else 1)


@dataclass(frozen=True)
class Pin:
    """One GPIO: its function (4 PWM, 5 SIO, 31 none), duty, output level, input level."""

    gpio: int
    function: int
    duty: float
    level: int | None  # None: output not enabled
    input: int
    pwm: PwmState | None


def _node_modules_ok() -> bool:
    lock = NODE_PROJECT / "package-lock.json"
    installed = NODE_PROJECT / "node_modules" / "rp2040js" / "package.json"
    if not lock.is_file() or not installed.is_file():
        return False
    wanted = json.loads(lock.read_text())["packages"]["node_modules/rp2040js"]["version"]
    return bool(json.loads(installed.read_text()).get("version") == wanted)


def check_setup(uf2: Path = DEFAULT_UF2) -> None:
    """ChipSetupError (one line, what to do) unless node, rp2040js and the image are there."""
    if shutil.which("node") is None:
        raise ChipSetupError("node not found on PATH: install Node.js >= 18, then run make setup")
    if not _node_modules_ok():
        raise ChipSetupError(
            f"rp2040js is not installed in {NODE_PROJECT.relative_to(REPO)}/node_modules "
            "as package-lock.json pins it: run make setup"
        )
    if not uf2.is_file():
        raise ChipSetupError(
            f"no MicroPython image at {uf2} (tools/rp2040/build_firmware.sh builds it)"
        )


class Chip:
    """An emulated Raspberry Pi Pico (RP2040, rp2040js) booting ``uf2`` with ``fs_image``.

    ``inputs`` are the input pins driven before boot (default GP15 high); ``watchdog``
    ``"reset"`` restarts the chip when its watchdog fires (scratch registers and the
    reason kept, as on silicon), ``"report"`` only reports it as an event. ``seed``
    drives the ring oscillator's random bit (``os.urandom``, ``random``): each boot draws
    other bytes, and the same seed draws them again.
    """

    def __init__(
        self,
        fs_image: bytes | Path | None = None,
        uf2: Path = DEFAULT_UF2,
        inputs: Mapping[int, bool] = DEFAULT_INPUTS,
        watchdog: Literal["reset", "report"] = "reset",
        seed: int = 1,
    ) -> None:
        check_setup(uf2)
        self._tmp = tempfile.TemporaryDirectory(prefix="chip-")
        args = ["node", str(CHIP_SCRIPT), "--uf2", str(uf2), "--watchdog", watchdog]
        args += ["--seed", str(seed)]
        if fs_image is not None:
            if isinstance(fs_image, bytes):
                path = Path(self._tmp.name) / "fs.img"
                path.write_bytes(fs_image)
                fs_image = path
            args += ["--fs", str(fs_image)]
        for gpio, level in sorted(inputs.items()):
            args += ["--input", f"{gpio}={int(bool(level))}"]
        self._stderr: IO[bytes] = tempfile.TemporaryFile(prefix="chip-stderr-")
        self._proc = subprocess.Popen(
            args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._stderr
        )
        self._deadline_ns = 0
        self._now_ns = 0
        self._usb = bytearray()
        self._pwm: list[DutyChange] = []
        self._events: list[ChipEvent] = []
        self._receive()  # the ready line

    # ------------------------------------------------------------ the protocol

    def _stderr_tail(self, lines: int = 15) -> str:
        self._stderr.seek(0)
        text = self._stderr.read().decode(errors="replace").strip()
        return "\n".join(text.splitlines()[-lines:]) or "(no stderr)"

    def _died(self) -> ChipError:
        try:
            code = self._proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            code = None
        return ChipError(f"the chip driver exited ({code}):\n{self._stderr_tail()}")

    def _receive(self) -> dict[str, Any]:
        assert self._proc.stdout is not None
        line = self._proc.stdout.readline()
        if not line:
            raise self._died()
        answer: dict[str, Any] = json.loads(line)
        if not answer.get("ok"):
            raise ChipError(f"the chip driver refused: {answer.get('error')}")
        return answer

    def _call(self, cmd: str, **args: Any) -> dict[str, Any]:
        if self._proc.stdin is None or self._proc.poll() is not None:
            raise self._died()
        try:
            self._proc.stdin.write(json.dumps({"cmd": cmd, **args}).encode() + b"\n")
            self._proc.stdin.flush()
        except BrokenPipeError:
            raise self._died() from None
        return self._receive()

    # ------------------------------------------------------------ time

    @property
    def now_ns(self) -> int:
        """Chip time in nanoseconds since power-on, at the end of the last run."""
        return self._now_ns

    def now_us(self) -> int:
        """Chip time in microseconds (what ``time.ticks_us()`` reads, before any reset)."""
        return self._now_ns // 1000

    def run_us(self, us: int) -> RunResult:
        """Run ``us`` microseconds of chip time past the end of the previous run's span.

        Spans are laid end to end (a run overshoots its end by at most one instruction),
        so ``run_us(1000)`` ten times ends where ``run_us(10_000)`` does.
        """
        if us < 0:
            raise ValueError(f"run_us({us}): chip time only moves forward")
        return self.run_until_ns(self._deadline_ns + us * 1000)

    def run_until_ns(self, t_ns: int) -> RunResult:
        """Run until chip time reaches ``t_ns``; what the chip did meanwhile."""
        self._deadline_ns = max(self._deadline_ns, t_ns)
        a = self._call("run", until_ns=t_ns)
        result = RunResult(
            t_ns=round(a["t_ns"]),
            usb=base64.b64decode(a["usb"]),
            usb_chunks=tuple((round(t), n) for t, n in a["usb_chunks"]),
            pwm=tuple(DutyChange(round(t), g, d) for t, g, d in a["pwm"]),
            levels=tuple(LevelChange(round(t), g, v) for t, g, v in a["levels"]),
            events=tuple(ChipEvent(round(t), k, d) for t, k, d in a["events"]),
        )
        self._now_ns = result.t_ns
        self._usb += result.usb
        self._pwm += result.pwm
        self._events += result.events
        return result

    # ------------------------------------------------------------ USB CDC

    def write(self, data: bytes) -> None:
        """Queue bytes host -> device on the USB CDC (they go as the device reads)."""
        self._call("write", data=base64.b64encode(data).decode())

    def read(self) -> bytes:
        """Every byte the device sent since the last read."""
        out = bytes(self._usb)
        self._usb.clear()
        return out

    # ------------------------------------------------------------ pins, ADC, memory

    def pins(self, gpios: Iterable[int] | None = None) -> list[Pin]:
        """The state of the given GPIOs (all 30 by default), now."""
        args: dict[str, Any] = {} if gpios is None else {"gpios": list(gpios)}
        return [
            Pin(
                gpio=p["gpio"],
                function=p["function"],
                duty=p["duty"],
                level=p["level"],
                input=p["input"],
                pwm=None if p["pwm"] is None else PwmState(**p["pwm"]),
            )
            for p in self._call("pins", **args)["pins"]
        ]

    def duties(self, gpios: Iterable[int]) -> dict[int, float]:
        """GPIO -> duty now: PWM CC/(TOP+1) as latched, or 0/1 for a plain output or none."""
        return {p.gpio: p.duty for p in self.pins(gpios)}

    def pwm_changes(self) -> list[DutyChange]:
        """Every duty change since the last call, in chip-time order (then forgotten)."""
        out, self._pwm = self._pwm, []
        return out

    def events(self) -> list[ChipEvent]:
        """Every chip event since the last call (USB connect, watchdog, reset, halt)."""
        out, self._events = self._events, []
        return out

    def set_input(self, gpio: int, level: bool) -> None:
        """Drive an input pin high or low (from now on, across resets)."""
        self._call("gpio_in", gpio=gpio, value=bool(level))

    def set_adc(self, channel: int, value: int) -> None:
        """The 12-bit value (0..4095) ADC ``channel`` reads: 0-3 are GP26-GP29, 4 the sensor."""
        self._call("adc", channel=channel, value=value)

    def mem32(self, addr: int, count: int = 1) -> list[int]:
        """``count`` 32-bit words from ``addr`` (a peripheral read may have side effects)."""
        if addr % 4:
            raise ValueError(f"mem32(0x{addr:08x}): not word-aligned")
        return [int(w) for w in self._call("mem", addr=addr, count=count)["words"]]

    def profile(self, on: bool, watch: int | None = None) -> dict[int, int]:
        """Instructions executed per PC since the last ``profile(True)``; counting goes on if
        ``on``. At the address ``watch`` the caller is counted instead, as ``-LR``."""
        args: dict[str, Any] = {"on": on}
        if watch is not None:
            args["watch"] = watch & ~1
        return {int(pc): int(n) for pc, n in self._call("profile", **args)["counts"]}

    def status(self) -> dict[str, Any]:
        """The driver's view: t_ns, USB connected, bytes queued to the device, halted, resets."""
        return self._call("status")

    # ------------------------------------------------------------ lifetime

    def close(self) -> None:
        """Stop the driver process (idempotent)."""
        if self._proc.poll() is None:
            try:
                self._call("quit")
            except ChipError:
                pass
            try:
                self._proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        for stream in (self._proc.stdin, self._proc.stdout):
            if stream is not None:
                stream.close()
        self._stderr.close()
        self._tmp.cleanup()

    def __enter__(self) -> Chip:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
