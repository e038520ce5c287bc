"""What the stand-in modules (``stubs/``) need from an emulated board, as protocols.

:class:`host.emulator.board.Board` implements :class:`BoardServices`; the stubs
depend only on these protocols, so ``stubs`` never imports ``board`` and a fake
board (a fault suite, a test) can serve them too.

    def _machine(board: BoardServices) -> types.ModuleType: ...
"""

from __future__ import annotations

import types
from collections.abc import Callable
from typing import Any, Protocol

from host.emulator.vfs import Vfs


class Pins(Protocol):
    """The RP2040's pins as the stand-ins drive them: GPIO levels, PWM, ADC."""

    pwm_duty: dict[int, int]
    pins_mode: dict[int, int]
    pins_pull: dict[int, int]
    pin_out: dict[int, int]

    def pwm_attach(self, pin: int) -> None: ...

    def pwm_set_duty(self, pin: int, duty_u16: int) -> None: ...

    def pwm_set_freq(self, pin: int, freq_hz: int) -> None: ...

    def pwm_freq_of(self, pin: int) -> int: ...

    def pwm_deinit(self, pin: int) -> None: ...

    def pin_mode(self, pin: int, mode: int) -> None: ...

    def pin_write(self, pin: int, value: int) -> None: ...

    def pin_read(self, pin: int) -> int: ...

    def adc_read(self, channel: int) -> int: ...


class SerialInput(Protocol):
    """Bytes received on the serial line, read by the firmware thread (blocking reads)."""

    def available(self) -> int: ...

    def wait_readable(self, timeout_s: float) -> bool: ...

    def read_byte(self) -> int: ...

    def read_exactly(self, n: int) -> bytes: ...

    def read_available(self) -> bytes: ...


class Clock(Protocol):
    """MicroPython's wrapping tick counters."""

    def ticks_ms(self) -> int: ...

    def ticks_us(self) -> int: ...


class BoardServices(Protocol):
    """Clock, pins and PWM, stdin/stdout, flash, resets, watchdog, timers, heap."""

    HEAP_BYTES: int
    cpu_freq_hz: int  # machine.freq() sets it
    rtc_offset_s: float  # RTC.datetime() sets it
    reset_cause: int
    unique_id: bytes
    wdt_scratch: list[int]  # the watchdog's scratch registers (machine.mem32)

    # read-only, so the board's concrete classes satisfy them
    @property
    def hw(self) -> Pins: ...

    @property
    def stdin(self) -> SerialInput: ...

    @property
    def ticks(self) -> Clock: ...

    @property
    def vfs(self) -> Vfs: ...

    # console
    def console_write(self, data: bytes) -> None: ...

    def console_writable(self) -> bool: ...

    def stdout_text(self, text: str) -> None: ...

    def set_interrupt_char(self, c: int) -> None: ...

    def is_emulated_file(self, filename: str) -> bool: ...

    # the interpreter (host.emulator.imports)
    def compile(self, source: bytes, filename: str, mode: str) -> types.CodeType: ...

    # resets, watchdog, timers, scheduler
    def request_hard_reset(self, cause: str) -> None: ...

    def request_soft_reset(self) -> None: ...

    def wdt_start(self, timeout_ms: int) -> None: ...

    def wdt_feed(self) -> None: ...

    def timer_start(
        self, owner: Any, period_s: float, periodic: bool, callback: Callable[[Any], Any]
    ) -> dict[str, Any]: ...

    def timer_stop(self, handle: dict[str, Any]) -> None: ...

    def schedule(self, func: Callable[[Any], Any], arg: Any) -> None: ...

    def run_pending(self) -> None: ...

    def sleep_s(self, seconds: float) -> None: ...

    def gc_mem_free(self) -> int: ...
