"""``machine``: Pin, PWM, ADC, WDT, Timer, UART, RTC and mem32, bound to one board."""

from __future__ import annotations

import time as _time
import types
from collections.abc import Callable
from typing import Any

from host.emulator import rp2
from host.emulator.rp2 import (
    PWRON_RESET,
    WDT_MAX_TIMEOUT_MS,
    WDT_RESET,
    WDT_SCRATCH0_ADDR,
)
from host.emulator.services import BoardServices
from host.emulator.stubs.common import _int_arg, _module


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
