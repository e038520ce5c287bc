"""Stand-ins for MicroPython's built-in modules, bound to one emulated board.

``make_modules(board)`` builds fresh ``machine``, ``micropython``, ``time``,
``select``, ``sys``, ``os`` and ``gc`` modules (plus their ``u``-prefixed
aliases) for one soft-reset lifetime of the board; code run by the emulator
imports these instead of CPython's. They follow the rp2 port's behaviour,
including the places where it differs from CPython: ticks wrap at 2**30,
``OSError`` text is ``[Errno 2] ENOENT``, ``sys.stdin.buffer.readinto`` blocks
until the buffer is full, ``print`` turns ``\\n`` into ``\\r\\n``.

    mods = make_modules(board)
    mods["time"].ticks_diff(mods["time"].ticks_add(5, -10), 5)    # -10
"""

from __future__ import annotations

import errno
import gc as _cpython_gc
import os as _cpython_os
import time as _time
import types
from collections.abc import Callable, Iterator
from typing import Any

from host.emulator import rp2
from host.emulator.repl import format_exception
from host.emulator.rp2 import (
    MACHINE_NAME,
    MP_BUILD,
    MP_VERSION,
    MP_VERSION_STR,
    PWRON_RESET,
    SYS_MPY,
    TICKS_HALF,
    TICKS_MAX,
    TICKS_PERIOD,
    WDT_MAX_TIMEOUT_MS,
    WDT_RESET,
    WDT_SCRATCH0_ADDR,
)
from host.emulator.services import BoardServices
from host.emulator.vfs import mp_oserror

# CPython modules MicroPython also has, close enough to pass straight through.
PASS_THROUGH = (
    "struct",
    "array",
    "math",
    "cmath",
    "binascii",
    "random",
    "errno",
    "hashlib",
    "json",
    "collections",
    "re",
    "io",
    "heapq",
)

POLLIN = 0x0001
POLLOUT = 0x0004
POLLERR = 0x0008
POLLHUP = 0x0010

_STREAM_POLL = 3  # MP_STREAM_POLL: the ioctl a Python-level stream answers for poll()


def _module(name: str, doc: str, **attrs: Any) -> types.ModuleType:
    mod = types.ModuleType(name, doc)
    for key, value in attrs.items():
        setattr(mod, key, value)
    return mod


def _int_arg(value: Any, what: str) -> int:
    # MicroPython's ticks functions take small ints only; a float here is the
    # "tick count stored in a float" bug the design forbids, so refuse it.
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError("%s: can't convert %s to int" % (what, type(value).__name__))
    return value


# --- console streams ----------------------------------------------------------


class StdoutBuffer:
    """``sys.stdout.buffer``: raw bytes to the serial line."""

    def __init__(self, board: BoardServices) -> None:
        self._board = board

    def write(self, buf: Any, n: int | None = None) -> int:
        data = bytes(memoryview(buf).cast("B"))
        if n is not None:
            data = data[:n]
        self._board.console_write(data)
        return len(data)

    def flush(self) -> None:
        pass


class StdoutText:
    """``sys.stdout``: text, with MicroPython's ``\\n`` -> ``\\r\\n``."""

    def __init__(self, board: BoardServices) -> None:
        self._board = board
        self.buffer = StdoutBuffer(board)

    def write(self, s: Any) -> int:
        if isinstance(s, bytes | bytearray | memoryview):
            data = bytes(s)
        else:
            data = str(s).encode("utf-8", "surrogateescape")
        self._board.console_write(data.replace(b"\n", b"\r\n"))
        return len(s)

    def flush(self) -> None:
        pass


class StdinBuffer:
    """``sys.stdin.buffer``: blocking reads of raw bytes from the serial line."""

    def __init__(self, board: BoardServices) -> None:
        self._board = board

    def read(self, n: int = -1) -> bytes:
        if n is None or n < 0:
            # No EOF on a serial line: return what has arrived, at least one byte.
            first = self._board.stdin.read_byte()
            return bytes([first]) + self._board.stdin.read_available()
        return self._board.stdin.read_exactly(n)

    def readinto(self, buf: Any, n: int | None = None) -> int:
        view = memoryview(buf).cast("B")
        count = len(view) if n is None else min(n, len(view))
        view[:count] = self._board.stdin.read_exactly(count)
        return count

    def readline(self) -> bytes:
        out = bytearray()
        while True:
            c = self._board.stdin.read_byte()
            out.append(c)
            if c == 0x0A:
                return bytes(out)


class StdinText:
    """``sys.stdin``: text reads; MicroPython turns a received ``\\r`` into ``\\n``."""

    def __init__(self, board: BoardServices) -> None:
        self._board = board
        self.buffer = StdinBuffer(board)

    def read(self, n: int = -1) -> str:
        data = self.buffer.read(n)
        # Latin-1 keeps one character per received byte, as MicroPython's str does.
        return data.replace(b"\r", b"\n").decode("latin-1")

    def readinto(self, buf: Any, n: int | None = None) -> int:
        return self.buffer.readinto(buf, n)

    def readline(self) -> str:
        out = []
        while True:
            c = self._board.stdin.read_byte()
            ch = "\n" if c == 0x0D else chr(c)
            out.append(ch)
            if ch == "\n":
                return "".join(out)


def _is_stdin(obj: Any) -> bool:
    return isinstance(obj, StdinText | StdinBuffer)


# --- select -----------------------------------------------------------------


class Poll:
    """``select.poll()`` over the console streams and Python-level streams."""

    def __init__(self, board: BoardServices) -> None:
        self._board = board
        self._objs: dict[int, tuple[Any, int]] = {}

    def register(self, obj: Any, eventmask: int = POLLIN | POLLOUT) -> None:
        self._objs[id(obj)] = (obj, eventmask)

    def unregister(self, obj: Any) -> None:
        self._objs.pop(id(obj), None)

    def modify(self, obj: Any, eventmask: int) -> None:
        if id(obj) not in self._objs:
            raise mp_oserror(errno.ENOENT)
        self._objs[id(obj)] = (obj, eventmask)

    def _ready(self) -> list[tuple[Any, int]]:
        out = []
        for obj, mask in self._objs.values():
            ev = 0
            if _is_stdin(obj):
                if mask & POLLIN and self._board.stdin.available():
                    ev |= POLLIN
            elif isinstance(obj, StdoutText | StdoutBuffer):
                if self._board.console_writable():  # a byte of room in the USB TX FIFO
                    ev |= mask & POLLOUT
            elif hasattr(obj, "any") and callable(obj.any):
                if mask & POLLIN and obj.any():
                    ev |= POLLIN
                ev |= mask & POLLOUT
            elif hasattr(obj, "ioctl"):
                ev |= int(obj.ioctl(_STREAM_POLL, mask) or 0) & (mask | POLLERR | POLLHUP)
            if ev:
                out.append((obj, ev))
        return out

    def poll(self, timeout: int = -1) -> list[tuple[Any, int]]:
        self._board.run_pending()
        deadline = None if timeout is None or timeout < 0 else _time.monotonic() + timeout / 1000
        only_stdin = all(_is_stdin(o) for o, _ in self._objs.values())
        while True:
            ready = self._ready()
            if ready:
                return ready
            now = _time.monotonic()
            if deadline is not None and now >= deadline:
                return []
            slice_s = 0.02 if deadline is None else min(0.02, deadline - now)
            if only_stdin and self._objs:
                self._board.stdin.wait_readable(slice_s)
            else:
                _time.sleep(min(slice_s, 0.001))

    def ipoll(self, timeout: int = -1, flags: int = 0) -> Iterator[tuple[Any, int]]:
        return iter(self.poll(timeout))


def _select(board: BoardServices) -> Callable[..., tuple[list[Any], list[Any], list[Any]]]:
    def select(
        rlist: list[Any], wlist: list[Any], xlist: list[Any], timeout: float | None = None
    ) -> tuple[list[Any], list[Any], list[Any]]:
        p = Poll(board)
        for o in rlist:
            p.register(o, POLLIN)
        for o in wlist:
            p.register(o, POLLOUT)
        ready = p.poll(-1 if timeout is None else int(timeout * 1000))
        r = [o for o, ev in ready if ev & POLLIN]
        w = [o for o, ev in ready if ev & POLLOUT]
        return r, w, []

    return select


# --- machine ------------------------------------------------------------------


def _pin_id(board: BoardServices, pin: Any) -> int:
    if isinstance(pin, Pin):
        return pin.id
    if isinstance(pin, str):
        name = pin.upper()
        if name == "LED":
            return 25
        if name.startswith("GPIO"):
            name = name[4:]
        elif name.startswith("GP"):
            name = name[2:]
        try:
            return _pin_id(board, int(name))
        except ValueError:
            raise ValueError('unknown named pin "%s"' % pin) from None
    pid = _int_arg(pin, "Pin")
    if not 0 <= pid <= 29:
        raise ValueError("invalid pin")
    return pid


class Pin:
    """``machine.Pin`` (rp2): OUT pins are outputs the plant and the trace see."""

    IN = rp2.PIN_IN
    OUT = rp2.PIN_OUT
    OPEN_DRAIN = rp2.PIN_OPEN_DRAIN
    ALT = rp2.PIN_ALT
    PULL_UP = rp2.PULL_UP
    PULL_DOWN = rp2.PULL_DOWN
    IRQ_FALLING = 4
    IRQ_RISING = 8

    _board: BoardServices  # set on the per-board subclass

    def __init__(self, id: Any, mode: int = -1, pull: int = -1, *, value: Any = None, **kw: Any):
        self.id = _pin_id(self._board, id)
        self.init(mode, pull, value=value)

    def init(self, mode: int = -1, pull: int = -1, *, value: Any = None, **kw: Any) -> None:
        hw = self._board.hw
        if value is not None:
            hw.pin_write(self.id, 1 if value else 0)
        if mode != -1:
            hw.pin_mode(self.id, mode)
        if pull != -1:
            hw.pins_pull[self.id] = pull

    def value(self, x: Any = None) -> int | None:
        hw = self._board.hw
        if x is None:
            return hw.pin_read(self.id)
        hw.pin_write(self.id, 1 if x else 0)
        return None

    __call__ = value

    def on(self) -> None:
        self.value(1)

    def off(self) -> None:
        self.value(0)

    high = on
    low = off

    def toggle(self) -> None:
        self.value(0 if self._board.hw.pin_out.get(self.id, 0) else 1)

    def mode(self, mode: int | None = None) -> int | None:
        if mode is None:
            return self._board.hw.pins_mode.get(self.id, Pin.IN)
        self._board.hw.pin_mode(self.id, mode)
        return None

    def pull(self, pull: int | None = None) -> int | None:
        if pull is None:
            return self._board.hw.pins_pull.get(self.id, 0)
        self._board.hw.pins_pull[self.id] = pull
        return None

    def irq(self, handler: Any = None, trigger: int = IRQ_FALLING | IRQ_RISING, **kw: Any) -> Any:
        self._irq = (handler, trigger)
        return self

    def __repr__(self) -> str:
        mode = {0: "IN", 1: "OUT", 2: "OPEN_DRAIN", 3: "ALT"}.get(self.mode() or 0, "IN")
        return "Pin(GPIO%d, mode=%s)" % (self.id, mode)


class PWM:
    """``machine.PWM`` (rp2): per-pin duty, frequency shared by the two pins of a slice."""

    _board: BoardServices

    def __init__(
        self,
        dest: Any,
        *,
        freq: int | None = None,
        duty_u16: int | None = None,
        duty_ns: int | None = None,
        invert: bool = False,
    ) -> None:
        self.pin = _pin_id(self._board, dest)
        self._board.hw.pwm_attach(self.pin)
        self.init(freq=freq, duty_u16=duty_u16, duty_ns=duty_ns, invert=invert)

    def init(
        self,
        *,
        freq: int | None = None,
        duty_u16: int | None = None,
        duty_ns: int | None = None,
        invert: bool = False,
    ) -> None:
        if freq is not None:
            self.freq(freq)
        if duty_u16 is not None:
            self.duty_u16(duty_u16)
        if duty_ns is not None:
            self.duty_ns(duty_ns)
        self._invert = bool(invert)

    def freq(self, value: int | None = None) -> int | None:
        hw = self._board.hw
        if value is None:
            return hw.pwm_freq_of(self.pin)
        f = _int_arg(value, "freq") if not isinstance(value, float) else int(value)
        if f < 8:
            raise ValueError("freq too small")
        if f > 62_500_000:
            raise ValueError("freq too large")
        hw.pwm_set_freq(self.pin, f)
        return None

    def duty_u16(self, value: int | None = None) -> int | None:
        hw = self._board.hw
        if value is None:
            return hw.pwm_duty.get(self.pin, 0)
        duty = _int_arg(value, "duty_u16")
        if not 0 <= duty <= 65535:
            # The rp2 port would wrap this into a garbage compare value;
            # refusing it catches the firmware bug instead.
            raise ValueError("duty_u16 must be 0..65535, got %d" % duty)
        hw.pwm_set_duty(self.pin, duty)
        return None

    def duty_ns(self, value: int | None = None) -> int | None:
        period_ns = 1_000_000_000 // self._board.hw.pwm_freq_of(self.pin)
        if value is None:
            return self._board.hw.pwm_duty.get(self.pin, 0) * period_ns // 65535
        ns = _int_arg(value, "duty_ns")
        self.duty_u16(max(0, min(65535, ns * 65535 // period_ns)))
        return None

    def deinit(self) -> None:
        self._board.hw.pwm_deinit(self.pin)

    def __repr__(self) -> str:
        hw = self._board.hw
        return "<PWM slice=%d channel=%d invert=%d>" % (
            (self.pin >> 1) & 7,
            self.pin & 1,
            int(self._invert),
        ) + " freq=%d duty_u16=%d" % (hw.pwm_freq_of(self.pin), hw.pwm_duty.get(self.pin, 0))


class ADC:
    """``machine.ADC``: GPIO26..29 or channels 0..4; readings come from the plant."""

    CORE_TEMP = 4
    _board: BoardServices

    def __init__(self, pin: Any) -> None:
        if isinstance(pin, Pin):
            pid = pin.id
        else:
            pid = _int_arg(pin, "ADC")
        if 0 <= pid <= 4:
            self.channel = pid
        elif 26 <= pid <= 29:
            self.channel = pid - 26
        else:
            raise ValueError("Pin doesn't have ADC capabilities")

    def read_u16(self) -> int:
        return self._board.hw.adc_read(self.channel)


class WDT:
    """``machine.WDT``: an unfed watchdog hard-resets the board (outputs safe, then boot)."""

    _board: BoardServices

    def __init__(self, id: int = 0, timeout: int = 5000) -> None:
        timeout = _int_arg(timeout, "timeout")
        if timeout > WDT_MAX_TIMEOUT_MS:
            raise ValueError("WDT timeout too long")
        if timeout < 1:
            raise ValueError("WDT timeout too short")
        self._board.wdt_start(timeout)

    def feed(self) -> None:
        self._board.wdt_feed()


class Timer:
    """``machine.Timer`` (soft timer): callbacks run on the board's interrupt thread."""

    ONE_SHOT = 0
    PERIODIC = 1
    _board: BoardServices

    def __init__(self, id: int = -1, **kwargs: Any) -> None:
        self._handle: Any = None
        if kwargs:
            self.init(**kwargs)

    def init(
        self,
        *,
        mode: int = 1,
        period: int = -1,
        freq: float = -1,
        tick_hz: int = 1000,
        callback: Callable[[Any], None] | None = None,
    ) -> None:
        self.deinit()
        if freq is not None and freq > 0:
            period_s = 1.0 / freq
        elif period is not None and period > 0:
            period_s = period / tick_hz
        else:
            raise ValueError("period must be positive")
        if callback is None:
            return
        self._handle = self._board.timer_start(self, period_s, mode == Timer.PERIODIC, callback)

    def deinit(self) -> None:
        if self._handle is not None:
            self._board.timer_stop(self._handle)
            self._handle = None


class UART:
    """``machine.UART``, minimal: writes are kept, nothing is ever received."""

    _board: BoardServices

    def __init__(self, id: int, baudrate: int = 115200, **kwargs: Any) -> None:
        self.id = id
        self.baudrate = baudrate
        self.tx = bytearray()

    def init(self, baudrate: int = 115200, **kwargs: Any) -> None:
        self.baudrate = baudrate

    def deinit(self) -> None:
        pass

    def write(self, buf: Any) -> int:
        data = bytes(buf)
        self.tx += data
        del self.tx[:-4096]
        return len(data)

    def any(self) -> int:
        return 0

    def read(self, n: int = -1) -> bytes | None:
        return None

    def readinto(self, buf: Any, n: int | None = None) -> int | None:
        return None

    def readline(self) -> bytes | None:
        return None

    def flush(self) -> None:
        pass

    def txdone(self) -> bool:
        return True


class RTC:
    """``machine.RTC``: host wall clock plus a settable offset."""

    _board: BoardServices

    def datetime(self, dt: tuple[int, ...] | None = None) -> tuple[int, ...] | None:
        if dt is not None:
            y, mo, d, _wd, h, mi, s = dt[:7]
            target = _time.mktime((y, mo, d, h, mi, s, 0, 0, -1))
            self._board.rtc_offset_s = target - _time.time()
            return None
        t = _time.localtime(_time.time() + self._board.rtc_offset_s)
        return (t.tm_year, t.tm_mon, t.tm_mday, t.tm_wday, t.tm_hour, t.tm_min, t.tm_sec, 0)


class Mem32:
    """``machine.mem32``, for the registers the emulated board models: the watchdog's scratch."""

    def __init__(self, board: BoardServices) -> None:
        self._board = board

    def _index(self, addr: Any) -> int:
        i = (_int_arg(addr, "mem32") - WDT_SCRATCH0_ADDR) // 4
        if addr % 4 or not 0 <= i < len(self._board.wdt_scratch):
            raise ValueError("emulated board: address 0x%08x is not modelled" % addr)
        return i

    def __getitem__(self, addr: Any) -> int:
        return self._board.wdt_scratch[self._index(addr)]

    def __setitem__(self, addr: Any, value: Any) -> None:
        self._board.wdt_scratch[self._index(addr)] = _int_arg(value, "mem32") & 0xFFFFFFFF


def _bind(cls: type, board: BoardServices) -> type:
    # A subclass per board so class attributes (the board) are not shared.
    return type(cls.__name__, (cls,), {"_board": board, "__module__": "machine"})


def _machine(board: BoardServices) -> types.ModuleType:
    def reset() -> None:
        board.request_hard_reset("machine.reset")

    def soft_reset() -> None:
        board.request_soft_reset()

    def freq(hz: int | None = None) -> int | None:
        if hz is None:
            return board.cpu_freq_hz
        board.cpu_freq_hz = _int_arg(hz, "freq")
        return None

    def idle() -> None:
        board.run_pending()
        _time.sleep(0.0005)

    def lightsleep(ms: int | None = None) -> None:
        board.sleep_s(0 if ms is None else ms / 1000)

    def deepsleep(ms: int | None = None) -> None:
        lightsleep(ms)
        board.request_hard_reset("deepsleep")

    def bootloader() -> None:
        board.request_hard_reset("bootloader")

    def disable_irq() -> int:
        return 0

    def enable_irq(state: int = 0) -> None:
        pass

    return _module(
        "machine",
        "rp2 machine module (emulated)",
        Pin=_bind(Pin, board),
        PWM=_bind(PWM, board),
        ADC=_bind(ADC, board),
        WDT=_bind(WDT, board),
        Timer=_bind(Timer, board),
        UART=_bind(UART, board),
        RTC=_bind(RTC, board),
        reset=reset,
        soft_reset=soft_reset,
        reset_cause=lambda: board.reset_cause,
        mem32=Mem32(board),
        PWRON_RESET=PWRON_RESET,
        WDT_RESET=WDT_RESET,
        unique_id=lambda: board.unique_id,
        freq=freq,
        idle=idle,
        lightsleep=lightsleep,
        deepsleep=deepsleep,
        bootloader=bootloader,
        disable_irq=disable_irq,
        enable_irq=enable_irq,
    )


# --- micropython ----------------------------------------------------------------


def _micropython(board: BoardServices) -> types.ModuleType:
    state = {"heap_lock": 0}

    def kbd_intr(chr: int) -> None:
        board.set_interrupt_char(_int_arg(chr, "kbd_intr"))

    def heap_lock() -> None:
        state["heap_lock"] += 1

    def heap_unlock() -> int:
        state["heap_lock"] = max(0, state["heap_lock"] - 1)
        return state["heap_lock"]

    def heap_locked() -> int:
        return state["heap_lock"]

    def schedule(func: Callable[[Any], Any], arg: Any) -> None:
        board.schedule(func, arg)

    def mem_info(verbose: Any = None) -> None:
        free = board.gc_mem_free()
        board.stdout_text("stack: 532 out of 7936\n")
        board.stdout_text(
            "GC: total: %d, used: %d, free: %d\n"
            % (board.HEAP_BYTES, board.HEAP_BYTES - free, free)
        )

    def identity(f: Any) -> Any:
        return f

    return _module(
        "micropython",
        "MicroPython internals (emulated)",
        const=lambda x: x,
        kbd_intr=kbd_intr,
        heap_lock=heap_lock,
        heap_unlock=heap_unlock,
        heap_locked=heap_locked,
        schedule=schedule,
        alloc_emergency_exception_buf=lambda n: None,
        mem_info=mem_info,
        qstr_info=lambda verbose=None: None,
        stack_use=lambda: 532,
        opt_level=lambda level=None: 0 if level is None else None,
        native=identity,
        viper=identity,
    )


# --- time -----------------------------------------------------------------------


def ticks_diff(a: int, b: int) -> int:
    a = _int_arg(a, "ticks_diff")
    b = _int_arg(b, "ticks_diff")
    return ((a - b + TICKS_HALF) & TICKS_MAX) - TICKS_HALF


def ticks_add(t: int, delta: int) -> int:
    t = _int_arg(t, "ticks_add")
    delta = _int_arg(delta, "ticks_add")
    if not -TICKS_HALF < delta < TICKS_HALF:
        raise OverflowError("ticks interval overflow")
    return (t + delta) & TICKS_MAX


def _time_module(board: BoardServices) -> types.ModuleType:
    def sleep_ms(ms: int) -> None:
        ms = _int_arg(ms, "sleep_ms")
        if ms > 0:
            board.sleep_s(ms / 1000)
        else:
            board.run_pending()

    def sleep_us(us: int) -> None:
        us = _int_arg(us, "sleep_us")
        if us > 0:
            board.sleep_s(us / 1_000_000)

    def sleep(s: float) -> None:
        if s > 0:
            board.sleep_s(float(s))

    def localtime(secs: int | None = None) -> tuple[int, ...]:
        t = _time.gmtime(_time.time() if secs is None else secs)
        return (t.tm_year, t.tm_mon, t.tm_mday, t.tm_hour, t.tm_min, t.tm_sec, t.tm_wday, t.tm_yday)

    def mktime(t: tuple[int, ...]) -> int:
        import calendar

        return int(calendar.timegm((t[0], t[1], t[2], t[3], t[4], t[5], 0, 0, 0)))

    return _module(
        "time",
        "MicroPython time module (emulated)",
        ticks_ms=board.ticks.ticks_ms,
        ticks_us=board.ticks.ticks_us,
        ticks_cpu=board.ticks.ticks_us,
        ticks_diff=ticks_diff,
        ticks_add=ticks_add,
        sleep_ms=sleep_ms,
        sleep_us=sleep_us,
        sleep=sleep,
        time=lambda: int(_time.time()),
        time_ns=_time.time_ns,
        localtime=localtime,
        gmtime=localtime,
        mktime=mktime,
    )


# --- sys, os, gc ------------------------------------------------------------------


def print_exception_to(board: BoardServices, exc: BaseException, file: Any = None) -> None:
    text = format_exception(exc, board.is_emulated_file)
    if file is None:
        board.stdout_text(text)
    else:
        file.write(text)


def _sys(board: BoardServices, modules: dict[str, Any]) -> types.ModuleType:
    stdout = StdoutText(board)
    stdin = StdinText(board)
    impl = types.SimpleNamespace(
        name="micropython", version=MP_VERSION, _machine=MACHINE_NAME, _mpy=SYS_MPY
    )

    def exit(code: Any = None) -> None:
        raise SystemExit(code) if code is not None else SystemExit

    def print_exception(exc: BaseException, file: Any = None) -> None:
        print_exception_to(board, exc, file)

    return _module(
        "sys",
        "MicroPython sys module (emulated)",
        argv=[],
        byteorder="little",
        exit=exit,
        implementation=impl,
        maxsize=2**31 - 1,
        modules=modules,
        path=["", ".frozen", "/lib"],
        platform="rp2",
        print_exception=print_exception,
        stdin=stdin,
        stdout=stdout,
        stderr=stdout,
        version="3.4.0; MicroPython " + MP_BUILD,
        version_info=(3, 4, 0),
        atexit=lambda f: f,
    )


def _os(board: BoardServices) -> types.ModuleType:
    fs = board.vfs
    uname = _Uname(("rp2", "rp2", MP_VERSION_STR, MP_BUILD + " (emulated)", MACHINE_NAME))
    return _module(
        "os",
        "MicroPython os module over the emulated flash",
        sep="/",
        listdir=fs.listdir,
        ilistdir=fs.ilistdir,
        stat=fs.stat,
        mkdir=fs.mkdir,
        remove=fs.remove,
        rmdir=fs.rmdir,
        rename=fs.rename,
        getcwd=fs.getcwd,
        chdir=fs.chdir,
        statvfs=fs.statvfs,
        uname=lambda: uname,
        urandom=_cpython_os.urandom,
        sync=lambda: None,
        dupterm=lambda stream=None, index=0: None,
    )


class VfsLfs2:
    """The flash filesystem object ``vfs.mount()`` lists."""

    def __repr__(self) -> str:
        return "<VfsLfs2>"


def _vfs(board: BoardServices) -> types.ModuleType:
    flash = VfsLfs2()

    def mount(fs: Any = None, mount_point: str | None = None, **kw: Any) -> Any:
        if fs is None:
            return [(flash, "/")]
        raise mp_oserror(errno.EPERM)

    def umount(mount_point: Any) -> None:
        raise mp_oserror(errno.EINVAL)

    return _module(
        "vfs", "MicroPython vfs module (emulated)", mount=mount, umount=umount, VfsLfs2=VfsLfs2
    )


class _Uname(tuple[str, str, str, str, str]):
    _fields = ("sysname", "nodename", "release", "version", "machine")

    def __getattr__(self, name: str) -> str:
        try:
            return self[self._fields.index(name)]
        except ValueError:
            raise AttributeError(name) from None

    def __repr__(self) -> str:
        return "(%s)" % ", ".join("%s=%r" % (k, v) for k, v in zip(self._fields, self, strict=True))


def _gc(board: BoardServices) -> types.ModuleType:
    state = {"enabled": True}

    def collect() -> None:
        # A young-generation pass: as cheap as MicroPython's collect is on the board.
        _cpython_gc.collect(0)

    return _module(
        "gc",
        "MicroPython gc module (emulated)",
        collect=collect,
        mem_free=board.gc_mem_free,
        mem_alloc=lambda: board.HEAP_BYTES - board.gc_mem_free(),
        enable=lambda: state.update(enabled=True),
        disable=lambda: state.update(enabled=False),
        isenabled=lambda: state["enabled"],
        threshold=lambda amount=None: -1 if amount is None else None,
    )


def make_modules(board: BoardServices, modules: dict[str, Any]) -> dict[str, types.ModuleType]:
    """Fresh stand-in modules for one soft-reset lifetime, by import name."""
    select_mod = _module(
        "select",
        "MicroPython select module (emulated)",
        poll=lambda: Poll(board),
        select=_select(board),
        POLLIN=POLLIN,
        POLLOUT=POLLOUT,
        POLLERR=POLLERR,
        POLLHUP=POLLHUP,
    )
    mods = {
        "machine": _machine(board),
        "micropython": _micropython(board),
        "time": _time_module(board),
        "select": select_mod,
        "sys": _sys(board, modules),
        "os": _os(board),
        "gc": _gc(board),
        "vfs": _vfs(board),
    }
    for name in ("time", "select", "sys", "os"):
        mods["u" + name] = mods[name]
    return mods


__all__ = [
    "ADC",
    "TICKS_PERIOD",
    "PASS_THROUGH",
    "PWM",
    "Pin",
    "Poll",
    "Timer",
    "UART",
    "WDT",
    "make_modules",
    "ticks_add",
    "ticks_diff",
]
