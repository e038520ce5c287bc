"""The thin hardware layer: PWM outputs, pressure ADCs, host link, pins, watchdog, reset.

Only this module touches ``machine``, so a fault suite has one seam to fake.

hw = Hardware(board_config)    # every output safe before anything else runs
hw.write(pump, vent)           # duties in 0.01 % per channel
link = open_link(board_config)
b = link.read_byte(timeout_ms) # -1 when nothing arrived
wdt = start_watchdog(timeout_ms); wdt.feed()
"""

import select
import sys

import machine

_FULL = 10000


class Hardware:
    def __init__(self, cfg):
        self.vent_energised = cfg.VALVE_ENERGISED_VENTS
        self.pumps = []
        self.valves = []
        for p in cfg.PUMP_PINS:
            pwm = machine.PWM(machine.Pin(p))
            pwm.freq(cfg.PWM_FREQ_HZ)
            self.pumps.append(pwm)
        for p in cfg.VALVE_PINS:
            pwm = machine.PWM(machine.Pin(p))
            pwm.freq(cfg.PWM_FREQ_HZ)
            self.valves.append(pwm)
        n = len(self.pumps)
        self.last_pump = [-1] * n
        self.last_vent = [-1] * n
        self.adcs = []
        for p in cfg.PRESSURE_ADC_PINS:
            self.adcs.append(machine.ADC(p) if p is not None else None)
        self.has_pressure = False
        for a in self.adcs:
            if a is not None:
                self.has_pressure = True
        self.p_offset = cfg.PRESSURE_OFFSET
        # 0.1 kPa per count in Q16, so the tick stays in integers
        self.p_scale_q = int(cfg.PRESSURE_KPA_PER_COUNT * 10 * 65536 + 0.5)
        safe = [0] * n
        vent = [_FULL] * n
        self.write(safe, vent)

    def write(self, pump, vent):
        for ch in range(len(self.pumps)):
            d = pump[ch]
            if d != self.last_pump[ch]:
                self.pumps[ch].duty_u16(d * 65535 // _FULL)
                self.last_pump[ch] = d
            v = vent[ch]
            if v != self.last_vent[ch]:
                self.valves[ch].duty_u16((v if self.vent_energised else _FULL - v) * 65535 // _FULL)
                self.last_vent[ch] = v

    def pressure(self, ch):
        a = self.adcs[ch] if ch < len(self.adcs) else None
        if a is None:
            return -1
        raw = a.read_u16() - self.p_offset
        return (raw * self.p_scale_q) >> 16 if raw > 0 else 0

    def safe(self):
        n = len(self.pumps)
        self.write([0] * n, [_FULL] * n)


class _Link:
    def __init__(self, rx, tx):
        self.rx = rx
        self.tx = tx
        self.one = bytearray(1)
        self.poller = select.poll()
        self.poller.register(rx, select.POLLIN)

    def read_byte(self, timeout_ms):
        """One byte, waiting at most ``timeout_ms``; -1 if none came."""
        if not self.poller.poll(timeout_ms):
            return -1
        if self.rx.readinto(self.one) != 1:
            return -1
        return self.one[0]

    def write(self, buf):
        self.tx.write(buf)


def open_link(cfg):
    if cfg.LINK == "uart":
        uart = machine.UART(
            cfg.UART_ID,
            cfg.UART_BAUD,
            tx=machine.Pin(cfg.UART_TX_PIN),
            rx=machine.Pin(cfg.UART_RX_PIN),
        )
        return _Link(uart, uart)
    # poll sys.stdin (what select accepts), read raw bytes from its buffer
    link = _Link(sys.stdin, sys.stdout.buffer)
    link.rx = sys.stdin.buffer
    return link


def pin_is_low(pin):
    """True when ``pin``, read as an input with its pull-up, is held low (the REPL pin)."""
    return machine.Pin(pin, machine.Pin.IN, machine.Pin.PULL_UP).value() == 0


def start_watchdog(timeout_ms):
    """Start the hardware watchdog (it cannot be stopped); ``feed()`` it within the timeout."""
    return machine.WDT(timeout=timeout_ms)


def reset_by_watchdog():
    """True when this boot follows a watchdog reset (``machine.reset()`` is one on rp2)."""
    return machine.reset_cause() == machine.WDT_RESET


def unique_id():
    """The chip's unique id (bytes)."""
    return machine.unique_id()


def reset():
    """Hard reset now: the watchdog stops, outputs go to their reset state, the board boots."""
    machine.reset()
