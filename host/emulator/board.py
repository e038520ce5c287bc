"""The emulated board: a MicroPython rp2 board in a CPython process, on a pseudo-terminal.

A :class:`Board` owns a flash folder, a pty, the firmware thread (boot.py,
main.py, the REPL), the hardware state the stand-ins drive (PWM, pins, ADC,
watchdog, timers), a plant thread that reads the outputs and writes the ADC
inputs, and the event trace.

Reset behaviour follows the rp2 port. A hard reset (start, ``machine.reset()``,
an unfed watchdog) drives every output safe, forgets everything, and runs
``boot.py`` then ``main.py``. A soft reset (Ctrl-D) keeps the REPL mode, the
watchdog and the GPIO levels, turns PWM off, and runs ``boot.py`` -- and
``main.py`` only when the friendly REPL was active. After ``machine.reset()``
``machine.reset_cause()`` is ``WDT_RESET``, as on the rp2 (it resets through
the watchdog).

Imports search as ``py/builtinimport.c`` does: a folder (package), then ``X.py``,
then ``X.mpy``, which runs only as the source it is proven built from
(:mod:`host.emulator.mpy`).

    board = Board(Path("/tmp/flash"), plant=TrivialPlant())
    board.start()
    print(board.port_path)          # open it with pyserial or mpremote
    board.outputs()                 # {2: 0.0, ...} duty fraction per driven pin
    board.stop()
"""

from __future__ import annotations

import ast
import builtins
import ctypes
import heapq
import importlib
import itertools
import queue
import sys
import threading
import time
import traceback
import types
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, Protocol

from host.emulator import rp2, stubs
from host.emulator.mpy import mpy_source
from host.emulator.pty_port import PtyPort
from host.emulator.repl import FORCED_EXIT, Repl, format_exception
from host.emulator.trace import FrameSniffer, TraceWriter
from host.emulator.usb_cdc import CdcRx, CdcTx
from host.emulator.vfs import Vfs

# A housekeeping wake-up later than this is the host machine's stall, not the board's.
_HOST_STALL_S = 0.03
DEFAULT_PWM_FREQ_HZ = 1907  # rp2 slice after reset: 125 MHz / 65536
CORE_TEMP_U16 = 14022  # ADC channel 4 at about 27 degC (0.706 V of 3.3 V)


class HardReset(BaseException):
    """Raised in the firmware thread to reset it; a BaseException, so firmware cannot eat it."""


class BoardStop(BaseException):
    """Raised in the firmware thread when the emulator shuts down."""


class SoftReset(SystemExit):
    """``machine.soft_reset()``: a SystemExit that forces a soft reboot."""


def _async_raise(thread_id: int, exc: type[BaseException] | None) -> None:
    # PyThreadState_SetAsyncExc: the only way to interrupt a CPython thread
    # running a tight `while True: pass` -- what 0x03 does on a real board.
    ctypes.pythonapi.PyThreadState_SetAsyncExc(
        ctypes.c_ulong(thread_id), ctypes.py_object(exc) if exc is not None else None
    )


# --- console input ------------------------------------------------------------------


# --- hardware -----------------------------------------------------------------------


class Hardware:
    """Output and input state of the emulated RP2040 pins, traced on every change."""

    def __init__(self, trace: TraceWriter) -> None:
        self._trace = trace
        self.lock = threading.RLock()
        self.pwm_duty: dict[int, int] = {}
        self.slice_freq: dict[int, int] = {}
        self.pins_mode: dict[int, int] = {}
        self.pins_pull: dict[int, int] = {}
        self.pin_out: dict[int, int] = {}
        self.pin_in: dict[int, int] = {}  # levels driven from outside (plant, --hold-low)
        self.adc = [0, 0, 0, 0, CORE_TEMP_U16]
        self.frozen = False  # a reset is under way: the old firmware can't drive outputs

    # PWM
    def pwm_attach(self, pin: int) -> None:
        with self.lock:
            if self.frozen:
                return
            if pin not in self.pwm_duty:
                self.pwm_duty[pin] = 0
                self.pins_mode[pin] = rp2.PIN_ALT
                self._trace.event("pwm", pin=pin, value="%.6f" % 0.0, detail="init")

    def pwm_set_duty(self, pin: int, duty_u16: int) -> None:
        with self.lock:
            if self.frozen:
                return
            old = self.pwm_duty.get(pin)
            self.pwm_duty[pin] = duty_u16
            self.pins_mode[pin] = rp2.PIN_ALT
            if old != duty_u16:
                self._trace.event(
                    "pwm",
                    pin=pin,
                    value="%.6f" % (duty_u16 / 65535),
                    detail="duty_u16=%d" % duty_u16,
                )

    def pwm_set_freq(self, pin: int, freq_hz: int) -> None:
        with self.lock:
            if self.frozen:
                return
            sl = (pin >> 1) & 7
            if self.slice_freq.get(sl) != freq_hz:
                self.slice_freq[sl] = freq_hz
                self._trace.event("pwm_freq", pin=pin, value=freq_hz, detail="slice=%d" % sl)

    def pwm_freq_of(self, pin: int) -> int:
        return self.slice_freq.get((pin >> 1) & 7, DEFAULT_PWM_FREQ_HZ)

    def pwm_deinit(self, pin: int) -> None:
        with self.lock:
            if pin in self.pwm_duty:
                old = self.pwm_duty.pop(pin)
                self.pins_mode[pin] = rp2.PIN_IN
                if old:
                    self._trace.event("pwm", pin=pin, value="%.6f" % 0.0, detail="deinit")

    # GPIO
    def pin_mode(self, pin: int, mode: int) -> None:
        with self.lock:
            if self.frozen:
                return
            if mode != rp2.PIN_ALT and pin in self.pwm_duty:
                self.pwm_deinit(pin)
            old = self.pins_mode.get(pin)
            self.pins_mode[pin] = mode
            if mode == rp2.PIN_OUT and old != mode:
                self._trace.event("pin", pin=pin, value=self.pin_out.get(pin, 0), detail="out")

    def pin_write(self, pin: int, value: int) -> None:
        with self.lock:
            if self.frozen:
                return
            old = self.pin_out.get(pin, 0)
            self.pin_out[pin] = value
            if self.pins_mode.get(pin) == rp2.PIN_OUT and old != value:
                self._trace.event("pin", pin=pin, value=value)

    def pin_read(self, pin: int) -> int:
        with self.lock:
            mode = self.pins_mode.get(pin, rp2.PIN_IN)
            if mode == rp2.PIN_OUT:
                return self.pin_out.get(pin, 0)
            if pin in self.pin_in:
                return self.pin_in[pin]
            return 1 if self.pins_pull.get(pin) == rp2.PULL_UP else 0

    def set_input(self, pin: int, level: int | None) -> None:
        with self.lock:
            if level is None:
                self.pin_in.pop(pin, None)
            else:
                self.pin_in[pin] = 1 if level else 0

    # ADC
    def adc_read(self, channel: int) -> int:
        return self.adc[channel]

    def set_adc(self, pin: int, u16: int) -> None:
        channel = pin - 26 if pin >= 26 else pin
        if not 0 <= channel <= 4:
            raise ValueError("pin %d has no ADC" % pin)
        self.adc[channel] = max(0, min(65535, int(u16)))

    # outputs as the plant sees them
    def output(self, pin: int) -> float:
        with self.lock:
            if pin in self.pwm_duty:
                return self.pwm_duty[pin] / 65535
            if self.pins_mode.get(pin) == rp2.PIN_OUT:
                return float(self.pin_out.get(pin, 0))
            return 0.0

    def outputs(self) -> dict[int, float]:
        with self.lock:
            pins = set(self.pwm_duty) | {p for p, m in self.pins_mode.items() if m == rp2.PIN_OUT}
            return {p: self.output(p) for p in sorted(pins)}

    def safe(self, reason: str) -> None:
        """Drive every output to its safe value: PWM 0, digital outputs low."""
        with self.lock:
            for pin, duty in sorted(self.pwm_duty.items()):
                if duty:
                    self.pwm_duty[pin] = 0
                    self._trace.event("pwm", pin=pin, value="%.6f" % 0.0, detail=reason)
            for pin, level in sorted(self.pin_out.items()):
                if level and self.pins_mode.get(pin) == rp2.PIN_OUT:
                    self.pin_out[pin] = 0
                    self._trace.event("pin", pin=pin, value=0, detail=reason)
            self._trace.event("safe", detail=reason)

    def power_on(self) -> None:
        """Chip reset: all pins inputs, PWM slices off; ADC inputs keep their level."""
        with self.lock:
            self.pwm_duty.clear()
            self.slice_freq.clear()
            self.pins_mode.clear()
            self.pins_pull.clear()
            self.pin_out.clear()
            self.frozen = False

    def soft_reset(self) -> None:
        """Soft reset: PWM off (pins back to GPIO inputs); GPIO output levels stay."""
        with self.lock:
            for pin in sorted(self.pwm_duty):
                self.pwm_deinit(pin)


class Ticks:
    """MicroPython's ticks counters, started ``wrap_in_s`` before their 2**30 wrap."""

    def __init__(self, wrap_in_s: float) -> None:
        self.wrap_in_s = wrap_in_s
        self.rebase()

    def rebase(self) -> None:
        self._t0_ns = time.monotonic_ns()
        self._ms0 = (rp2.TICKS_PERIOD - round(self.wrap_in_s * 1e3)) % rp2.TICKS_PERIOD
        self._us0 = (rp2.TICKS_PERIOD - round(self.wrap_in_s * 1e6)) % rp2.TICKS_PERIOD

    def ticks_ms(self) -> int:
        return (self._ms0 + (time.monotonic_ns() - self._t0_ns) // 1_000_000) & rp2.TICKS_MAX

    def ticks_us(self) -> int:
        return (self._us0 + (time.monotonic_ns() - self._t0_ns) // 1_000) & rp2.TICKS_MAX


# --- plant interface ------------------------------------------------------------------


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


# --- per-reset interpreter namespace ---------------------------------------------------


def _pointer(fmt: Literal["B", "H", "i"]) -> Any:
    def cast(obj: Any) -> memoryview:
        return memoryview(obj).cast("B").cast(fmt)

    return cast


class _Namespace:
    """Everything that lives for one soft-reset lifetime: modules, builtins, ``__main__``."""

    def __init__(self, board: Board) -> None:
        self.board = board
        self.modules: dict[str, Any] = {}
        self.standins = stubs.make_modules(board, self.modules)
        self.sys = self.standins["sys"]
        bi = dict(builtins.__dict__)
        for name in ("exit", "quit", "copyright", "credits", "license", "breakpoint"):
            bi.pop(name, None)
        bi.update(
            print=self._print,
            input=self._input,
            open=board.vfs.open,
            __import__=self._import,
            help=self._help,
            _repl_display=self._display,
            # viper's pointer casts (``@micropython.viper`` runs as Python here): the
            # buffer's bytes seen as 8- and 16-bit unsigned or 32-bit signed words, as on the chip
            ptr8=_pointer("B"),
            ptr16=_pointer("H"),
            ptr32=_pointer("i"),  # a word load is a signed int in viper
        )
        self.builtins = bi
        main = types.ModuleType("__main__")
        main.__builtins__ = bi  # type: ignore[attr-defined]
        self.main: dict[str, Any] = main.__dict__
        self.modules["__main__"] = main

    # builtins ----------------------------------------------------------
    def _print(self, *args: Any, sep: str | None = " ", end: str | None = "\n", file: Any = None):
        text = (" " if sep is None else sep).join(str(a) for a in args) + (
            "\n" if end is None else end
        )
        (file or self.sys.stdout).write(text)

    def _input(self, prompt: str = "") -> str:
        out = self.sys.stdout
        out.write(prompt)
        line = bytearray()
        stdin = self.board.stdin
        while True:
            c = stdin.read_byte()
            if c == 0x0D:
                out.write("\n")
                return line.decode("utf-8", "surrogateescape")
            if c in (0x08, 0x7F):
                if line:
                    del line[-1]
                    self.board.console_write(b"\x08\x1b[K")
                continue
            if c == 0x0A:
                continue
            line.append(c)
            self.board.console_write(bytes([c]))

    def _help(self, obj: Any = None) -> None:
        if obj is None:
            self.sys.stdout.write(
                "Welcome to MicroPython on the emulated RP2040!\n\n"
                "Control commands:\n  CTRL-A -- on a blank line, enter raw REPL mode\n"
                "  CTRL-B -- on a blank line, enter normal REPL mode\n"
                "  CTRL-C -- interrupt a running program\n"
                "  CTRL-D -- on a blank line, do a soft reset of the board\n"
                "  CTRL-E -- on a blank line, enter paste mode\n"
            )
        else:
            self.sys.stdout.write("object %r is of type %s\n" % (obj, type(obj).__name__))

    def _display(self, value: Any) -> None:
        if value is not None:
            self.sys.stdout.write(repr(value) + "\n")

    # imports -----------------------------------------------------------
    def _import(
        self,
        name: str,
        globals: Mapping[str, Any] | None = None,
        locals: Any = None,
        fromlist: Sequence[str] | None = (),
        level: int = 0,
    ) -> Any:
        if level > 0:
            g = globals or {}
            package = g.get("__package__") or ""
            if not package:
                modname = g.get("__name__", "")
                package = modname if "__path__" in g else modname.rpartition(".")[0]
            base = package.split(".")
            if level > 1:
                base = base[: -(level - 1)]
            if not base or not base[0]:
                raise ImportError("can't perform relative import")
            fullname = ".".join(base + ([name] if name else []))
        else:
            fullname = name
        module = self._import_full(fullname)
        if fromlist:
            for item in fromlist:
                if item != "*" and not hasattr(module, item) and hasattr(module, "__path__"):
                    try:
                        self._import_full(fullname + "." + item)
                    except ImportError:
                        pass  # the from-import itself reports the missing name
            return module
        if level > 0:
            return module
        return self.modules[fullname.partition(".")[0]]

    def _import_full(self, fullname: str) -> Any:
        parts = fullname.split(".")
        module = None
        for i in range(len(parts)):
            sub = ".".join(parts[: i + 1])
            if sub in self.modules:
                module = self.modules[sub]
                continue
            module = self._load(sub, module)
            if i > 0:
                setattr(self.modules[".".join(parts[:i])], parts[i], module)
        return module

    def _load(self, fullname: str, parent: Any) -> Any:
        if parent is None:
            if fullname in self.standins:
                self.modules[fullname] = self.standins[fullname]
                return self.standins[fullname]
            if fullname in stubs.PASS_THROUGH:
                mod = importlib.import_module(fullname)
                self.modules[fullname] = mod
                return mod
            search = [self._path_dir(p) for p in self.sys.path]
        else:
            search = list(getattr(parent, "__path__", []))
            if not search:
                raise ImportError("no module named '%s'" % fullname)
        leaf = fullname.rpartition(".")[2]
        vfs = self.board.vfs
        for directory in search:
            if directory is None:
                continue
            base = directory.rstrip("/") + "/" + leaf if directory else leaf
            host = vfs.host_path(base)
            if host.is_dir():
                return self._exec_module(fullname, base, package=True)
            # as py/builtinimport.c's stat_file_py_or_mpy: X.py first, then X.mpy
            for ext in (".py", ".mpy"):
                if vfs.host_path(base + ext).is_file():
                    return self._exec_module(fullname, base + ext, package=False)
        raise ImportError("no module named '%s'" % fullname)

    def _path_dir(self, entry: str) -> str | None:
        if entry == ".frozen":
            return None
        return entry  # "" = the current directory, as on the board

    def _exec_module(self, fullname: str, path: str, package: bool) -> Any:
        vfs = self.board.vfs
        mod = types.ModuleType(fullname)
        mod.__builtins__ = self.builtins  # type: ignore[attr-defined]
        if package:
            mod.__path__ = [path]  # type: ignore[attr-defined]
            mod.__package__ = fullname
            inits = (path + "/__init__.py", path + "/__init__.mpy")
            source_path = next((i for i in inits if vfs.host_path(i).is_file()), None)
        else:
            mod.__package__ = fullname.rpartition(".")[0]
            source_path = path
        self.modules[fullname] = mod
        if source_path is None:
            return mod
        display = source_path.lstrip("/") if not path.startswith("/") else source_path
        mod.__file__ = display
        try:
            source = vfs.host_path(source_path).read_bytes()
            if source_path.endswith(".mpy"):
                # its source, once proven to be what the .mpy was built from
                source, display = mpy_source(source_path, source)
            code = self.board.compile(source, display, "exec")
            exec(code, mod.__dict__)
        except BaseException:
            self.modules.pop(fullname, None)
            raise
        return mod


# --- the board ----------------------------------------------------------------------------


class Board:
    """One emulated rp2 board. ``start()`` opens the pty and boots; ``stop()`` ends it safely."""

    HEAP_BYTES = 233_024  # rp2 GC heap of a Pico

    def __init__(
        self,
        flash: Path,
        *,
        trace_path: Path | None = None,
        plant: Plant | None = None,
        plant_hz: float = 1000.0,
        ticks_wrap_s: float = 10.0,
        held_low: Sequence[int] = (),
        unique_id: bytes = b"\xe6\x61\x38\x97\x13\x2f\x52\x2c",
    ) -> None:
        self.trace = TraceWriter(trace_path)
        self.vfs = Vfs(flash)
        self.hw = Hardware(self.trace)
        for pin in held_low:
            self.hw.set_input(int(pin), 0)
        self.ticks = Ticks(ticks_wrap_s)
        self.stdin = CdcRx()
        self.plant = plant
        self.plant_hz = float(plant_hz)
        self.io = BoardIO(self.hw)
        self.unique_id = bytes(unique_id)
        self.cpu_freq_hz = 125_000_000
        self.rtc_offset_s = 0.0
        self.reset_cause = rp2.PWRON_RESET
        self.wdt_scratch = [0] * rp2.WDT_SCRATCH_COUNT
        self.repl_mode = "friendly"
        self.boots = 0

        self._port = PtyPort(self._on_rx, self.stdin.room, self.stdin.wait_room)
        self.port_path = self._port.path
        self._tx = CdcTx(self._port.try_write, self._port.wait_writable)
        self._sniff_rx = FrameSniffer(self.trace, "rx")
        self._sniff_tx = FrameSniffer(self.trace, "tx")
        self._sniff_lock = threading.Lock()
        self._running_code = False

        self._irq_lock = threading.Lock()
        self._interrupt_char = -1
        self._fw_ident: int | None = None
        self._pending_reset: str | None = None
        self._last_inject = 0.0
        self._soft_forced = False

        self._wdt_timeout_s: float | None = None
        self._wdt_deadline: float | None = None

        self._timers: list[tuple[float, int, dict[str, Any]]] = []
        self._timer_ids = itertools.count()
        self._timer_lock = threading.Lock()
        self._irq_queue: queue.SimpleQueue[tuple[Callable[[Any], Any], Any] | None] = (
            queue.SimpleQueue()
        )
        self._scheduled = 0

        self._emulated_files = {"<stdin>", "<string>"}
        self._ns: _Namespace | None = None
        self._stopping = threading.Event()
        self._threads: list[threading.Thread] = []

    # lifecycle -------------------------------------------------------------
    def start(self) -> Board:
        self.trace.start(port=str(self.port_path), flash=str(self.vfs.root))
        self._port.start()
        for target, name in (
            (self._firmware_thread, "firmware"),
            (self._housekeeping_thread, "housekeeping"),
            (self._irq_thread, "irq"),
            (self._plant_thread, "plant"),
        ):
            if name == "plant" and self.plant is None:
                continue
            t = threading.Thread(target=target, name=name, daemon=True)
            self._threads.append(t)
            t.start()
        return self

    def stop(self) -> None:
        """Outputs safe, firmware stopped, trace flushed and closed, pty closed."""
        if self._stopping.is_set():
            return
        with self.hw.lock:
            self.hw.frozen = True
            self.hw.safe("stop")
        self._stopping.set()
        self.trace.event("stop")
        if self._fw_ident is not None:
            _async_raise(self._fw_ident, BoardStop)
        self._irq_queue.put(None)
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=1.0)
        self.trace.close()
        self._tx.close()
        self._port.close()

    def outputs(self) -> dict[int, float]:
        """Duty fraction per driven pin (PWM, or 0/1 for a digital output)."""
        return self.hw.outputs()

    @property
    def plant_angles(self) -> tuple[float, float] | None:
        theta = getattr(self.plant, "theta_rad", None)
        return tuple(theta) if theta is not None else None  # type: ignore[return-value]

    # console ---------------------------------------------------------------
    def _on_rx(self, data: bytes) -> None:
        if self._running_code:
            with self._sniff_lock:
                self._sniff_rx.feed(data)
        start = 0
        while True:
            ichar = self._interrupt_char
            if ichar < 0:
                self.stdin.put(data[start:])
                return
            i = data.find(bytes([ichar]), start)
            if i < 0:
                self.stdin.put(data[start:])
                return
            self.stdin.put(data[start:i])
            self._keyboard_interrupt()
            start = i + 1

    def _keyboard_interrupt(self) -> None:
        with self._irq_lock:
            if self._interrupt_char >= 0 and self._fw_ident is not None:
                _async_raise(self._fw_ident, KeyboardInterrupt)

    def set_interrupt_char(self, c: int) -> None:
        with self._irq_lock:
            self._interrupt_char = c

    def console_write(self, data: bytes) -> None:
        if self.hw.frozen or not data:
            return
        if self._running_code:
            with self._sniff_lock:
                self._sniff_tx.feed(data)
        self._tx.write(data)

    def console_writable(self) -> bool:
        return self._tx.writable()

    def stdout_text(self, text: str) -> None:
        self.console_write(text.encode("utf-8", "surrogateescape").replace(b"\n", b"\r\n"))

    # Console protocol for the REPL
    def read_char(self) -> int:
        return self.stdin.read_byte()

    def write(self, data: bytes) -> None:
        self.console_write(data)

    def banner(self) -> bytes:
        return (
            'MicroPython %s; %s\r\nType "help()" for more information.\r\n'
            % (rp2.MP_BUILD, rp2.MACHINE_NAME)
        ).encode()

    # running code ------------------------------------------------------------
    def is_emulated_file(self, filename: str) -> bool:
        return filename in self._emulated_files

    def compile(self, source: bytes, filename: str, mode: str) -> types.CodeType:
        self._emulated_files.add(filename)
        if mode == "single":
            tree = ast.parse(source, filename, "single")
            body = [
                ast.Expr(
                    ast.Call(ast.Name("_repl_display", ast.Load()), [stmt.value], []),
                    lineno=stmt.lineno,
                    col_offset=stmt.col_offset,
                )
                if isinstance(stmt, ast.Expr)
                else stmt
                for stmt in tree.body
            ]
            module = ast.Module(body=body, type_ignores=[])
            ast.fix_missing_locations(module)
            return compile(module, filename, "exec", dont_inherit=True)
        return compile(source, filename, mode, dont_inherit=True)

    def _begin_run(self) -> None:
        with self._sniff_lock:
            self._sniff_rx.reset()
            self._sniff_tx.reset()
        self._running_code = True
        self.set_interrupt_char(0x03)

    def _end_run(self) -> None:
        with self._irq_lock:
            self._interrupt_char = -1
            if self._fw_ident is not None:
                _async_raise(self._fw_ident, None)  # drop a Ctrl-C that came too late
        self._running_code = False
        if self._pending_reset is not None:
            raise HardReset(self._pending_reset)

    def execute(self, source: bytes, filename: str, mode: str, print_eof: bool) -> int:
        """``parse_compile_execute``: 1 = ran, 0 = raised, FORCED_EXIT = soft reboot."""
        assert self._ns is not None
        error: BaseException | None = None
        ret = 1
        try:
            self._begin_run()
            try:
                code = self.compile(source, filename, mode)
                exec(code, self._ns.main)
            finally:
                self._end_run()
        except (HardReset, BoardStop):
            raise
        except SystemExit as exc:
            ret = FORCED_EXIT if isinstance(exc, SoftReset) or self._soft_forced else 0
        except BaseException as exc:  # everything the firmware raised, reported like the board
            error = exc
            ret = 0
        if print_eof:
            self.console_write(b"\x04")
        if error is not None:
            self.stdout_text(format_exception(error, self.is_emulated_file))
        if print_eof:
            self.console_write(b"\x04")
        return ret

    def exec_file(self, name: str) -> int:
        """``pyexec_file_if_exists``: a missing file counts as success."""
        host = self.vfs.host_path("/" + name)
        if not host.is_file():
            return 1
        self.trace.event("run", detail=name)
        ret = self.execute(host.read_bytes(), name, "exec", False)
        outcome = {1: "returned", 0: "raised"}.get(ret, "soft reset")
        self.trace.event("run_end", detail="%s %s" % (name, outcome))
        return ret

    # resets --------------------------------------------------------------------
    def request_hard_reset(self, cause: str) -> None:
        """Reset now: outputs safe at once, the firmware thread unwinds and boots."""
        with self._irq_lock:
            if self._pending_reset is None:
                self._pending_reset = cause
                with self.hw.lock:
                    self.hw.frozen = True
                    self.hw.safe(cause)
                self._wdt_deadline = None
            in_firmware = threading.get_ident() == self._fw_ident
            if not in_firmware and self._fw_ident is not None:
                _async_raise(self._fw_ident, HardReset)
                self._last_inject = time.monotonic()
        if in_firmware:
            raise HardReset(cause)

    def request_soft_reset(self) -> None:
        self._soft_forced = True
        raise SoftReset()

    def _power_on(self, cause: str) -> None:
        with self._irq_lock:
            self._pending_reset = None
            if self._fw_ident is not None:
                _async_raise(self._fw_ident, None)
        self._stop_timers()
        # The line stays open across a reset: what mpremote sends after the escape (Ctrl-A
        # for the raw REPL) reaches the new boot. A real board drops off USB instead and
        # the first mpremote fails; here it works first time.
        self._wdt_timeout_s = None
        self._wdt_deadline = None
        self.hw.power_on()
        self.ticks.rebase()
        self.repl_mode = "friendly"
        wdt_like = cause in ("wdt", "machine.reset")
        self.reset_cause = rp2.WDT_RESET if wdt_like else rp2.PWRON_RESET
        if not wdt_like:
            self.wdt_scratch[:] = [0] * rp2.WDT_SCRATCH_COUNT
        self.trace.event("reset", detail=cause)

    def _soft_cycle(self) -> None:
        self._soft_forced = False
        self._ns = _Namespace(self)
        self.boots += 1
        self.trace.event("boot", value=self.boots, detail="mode=%s" % self.repl_mode)
        ret = self.exec_file("boot.py")
        if not ret & FORCED_EXIT and self.repl_mode == "friendly" and ret != 0:
            ret = self.exec_file("main.py")
        if not ret & FORCED_EXIT:
            Repl(self).run()
        self.console_write(b"MPY: soft reboot\r\n")
        self._stop_timers()
        self.hw.soft_reset()
        self.trace.event("reset", detail="soft")

    def _firmware_thread(self) -> None:
        self._fw_ident = threading.get_ident()
        cause: str | None = "power_on"
        while not self._stopping.is_set():
            try:
                while not self._stopping.is_set():
                    try:
                        if cause is not None:
                            self._power_on(cause)
                            cause = None
                        self._soft_cycle()
                    except HardReset as exc:
                        cause = self._pending_reset or (str(exc.args[0]) if exc.args else "hard")
            except HardReset as exc:
                cause = self._pending_reset or (str(exc.args[0]) if exc.args else "hard")
            except BoardStop:
                return
            except BaseException:  # an emulator bug: say so, then behave like a crashed chip
                if self._stopping.is_set():
                    return
                sys.stderr.write("emulator: firmware thread crashed:\n" + traceback.format_exc())
                self.trace.event("crash", detail=traceback.format_exc(limit=1).strip()[-200:])
                with self.hw.lock:
                    self.hw.safe("crash")
                cause = "crash"

    # watchdog, timers, schedule --------------------------------------------------
    def wdt_start(self, timeout_ms: int) -> None:
        self._wdt_timeout_s = timeout_ms / 1000
        self._wdt_deadline = time.monotonic() + self._wdt_timeout_s
        self.trace.event("wdt_start", value=timeout_ms)

    def wdt_feed(self) -> None:
        if self._wdt_timeout_s is not None and self._pending_reset is None:
            self._wdt_deadline = time.monotonic() + self._wdt_timeout_s

    def timer_start(
        self, owner: Any, period_s: float, periodic: bool, callback: Callable[[Any], Any]
    ) -> dict[str, Any]:
        handle = {"owner": owner, "period": period_s, "periodic": periodic, "cb": callback}
        with self._timer_lock:
            heapq.heappush(
                self._timers, (time.monotonic() + period_s, next(self._timer_ids), handle)
            )
        return handle

    def timer_stop(self, handle: dict[str, Any]) -> None:
        handle["stopped"] = True

    def _stop_timers(self) -> None:
        with self._timer_lock:
            for _, _, handle in self._timers:
                handle["stopped"] = True
            self._timers.clear()
        self._scheduled = 0

    def schedule(self, func: Callable[[Any], Any], arg: Any) -> None:
        if self._scheduled >= 4:  # MICROPY_SCHEDULER_DEPTH
            raise RuntimeError("schedule queue full")
        self._scheduled += 1
        self._irq_queue.put((func, arg))

    def run_pending(self) -> None:
        """Called from blocking stand-ins; the interrupt thread runs callbacks on its own."""

    def sleep_s(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            time.sleep(min(left, 0.02))

    def gc_mem_free(self) -> int:
        n = len(self._ns.modules) if self._ns is not None else 0
        return max(8192, self.HEAP_BYTES - 20_000 - 4_000 * n)

    def _irq_thread(self) -> None:
        while True:
            item = self._irq_queue.get()
            if item is None or self._stopping.is_set():
                return
            func, arg = item
            if self._pending_reset is not None:
                continue
            try:
                func(arg)
            except (HardReset, BoardStop, SystemExit):
                pass
            except BaseException as exc:  # a callback's error is printed, like the board does
                self.stdout_text(format_exception(exc, self.is_emulated_file))

    def _fire_timers(self, now: float) -> None:
        with self._timer_lock:
            while self._timers and self._timers[0][0] <= now:
                due, tid, handle = heapq.heappop(self._timers)
                if handle.get("stopped"):
                    continue
                self._irq_queue.put((handle["cb"], handle["owner"]))
                if handle["periodic"]:
                    nxt = max(due + handle["period"], now)
                    heapq.heappush(self._timers, (nxt, tid, handle))

    def _housekeeping_thread(self) -> None:
        last = time.monotonic()
        while True:
            step = 0.002 if self._timers or self._wdt_deadline else 0.01
            if self._stopping.wait(step):
                return
            now = time.monotonic()
            # This thread waking far too late means the host machine did not run the
            # emulator at all (a loaded CI box): a real chip never loses that time, so
            # the watchdog does not count it. A hung firmware cannot cause it -- a
            # thread spinning in Python yields the GIL every few ms -- so the watchdog
            # still fires on a hang.
            lost = now - last - step - _HOST_STALL_S
            last = now
            if lost > 0 and self._wdt_deadline is not None:
                self._wdt_deadline += lost
                self.trace.event("host_stall", value=round(lost * 1000))
            deadline = self._wdt_deadline
            if deadline is not None and now > deadline and self._pending_reset is None:
                self.trace.event("wdt_timeout", value=round((self._wdt_timeout_s or 0) * 1000))
                self.request_hard_reset("wdt")
            with self._irq_lock:
                if (
                    self._pending_reset is not None
                    and self._fw_ident is not None
                    and now - self._last_inject > 0.05
                ):
                    # Firmware that swallowed the reset gets it again.
                    _async_raise(self._fw_ident, HardReset)
                    self._last_inject = now
            self._fire_timers(now)
            self.trace.flush_if_due(1.0)

    def _plant_thread(self) -> None:
        """Step the plant in fixed steps of 1/plant_hz, keeping up with the wall clock.

        Fixed steps keep the plant's discretisation cached; after a stall
        (loaded machine) at most 50 steps are caught up, the rest is dropped.
        """
        assert self.plant is not None
        period = 1.0 / self.plant_hz
        next_t = time.monotonic() + period
        failed = False
        next_truth = 0.0
        while not self._stopping.is_set():
            if self.trace.enabled and time.monotonic() >= next_truth:
                # the simulated truth at 100 Hz, for comparing estimated angles with it
                next_truth = time.monotonic() + 0.01
                theta = self.plant_angles
                if theta is not None:
                    self.trace.event("plant", value="%.6f %.6f" % (theta[0], theta[1]))
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            behind = int((time.monotonic() - next_t) / period)
            steps = 1 + min(max(behind, 0), 49)
            next_t += period * (1 + max(behind, 0))
            for _ in range(steps):
                try:
                    self.plant.step(period, self.io)
                except Exception as exc:  # a plant error must not take the board down
                    if not failed:
                        sys.stderr.write("emulator: plant step failed: %r\n" % (exc,))
                        self.trace.event("plant_error", detail=repr(exc)[:200])
                    failed = True
                    break
