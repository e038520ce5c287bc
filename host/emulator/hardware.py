"""The emulated RP2040's pins, as the stand-ins drive them, and its tick clock."""

from __future__ import annotations

import threading
import time

from host.emulator import rp2
from host.emulator.trace import TraceWriter

DEFAULT_PWM_FREQ_HZ = 1907  # rp2 slice after reset: 125 MHz / 65536
CORE_TEMP_U16 = 14022  # ADC channel 4 at about 27 degC (0.706 V of 3.3 V)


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
