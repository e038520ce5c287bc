"""The thin hardware layer: PWM outputs, pressure ADCs, host link, pins, watchdog, reset.

Only this module touches ``machine``, so a fault suite has one seam to fake.

hw = Hardware(board_config)    # every output safe before anything else runs
hw.write(pump, vent)           # duties in 0.01 % per channel
link = open_link(board_config)
b = link.read_byte(timeout_ms) # -1 when nothing arrived
link.write(frame)              # queued whole or dropped (counted): never blocks
link.pump(budget)              # move queued bytes out while the port takes them
wdt = start_watchdog(timeout_ms); wdt.feed()
marker = take_reset_marker()   # what the previous boot wrote before it reset
"""

import select
import sys
from array import array

import machine

from device.ticks import ticks_diff, ticks_us
from device.wire import copy, pwm_write, read_line

try:
    from micropython import const
except ImportError:  # CPython tests of the link with a fake machine

    def const(x):  # type: ignore[misc]  # same behaviour, simpler signature
        return x


_FULL = 10000


class Hardware:
    def __init__(self, cfg):
        self.vent_energised = cfg.VALVE_ENERGISED_VENTS
        self.energised = 1 if cfg.VALVE_ENERGISED_VENTS else 0  # wire.pwm_write's flag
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
        self.pwms = self.pumps + self.valves
        self.duties = [pwm.duty_u16 for pwm in self.pwms]  # wire.pwm_write's, bound once
        # the safe state as int arrays (what wire.pwm_write reads)
        self.safe_pump = array("i", [0] * n)
        self.safe_vent = array("i", [_FULL] * n)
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
        # per channel, the readings (0.1 kPa) a working sensor can give: a little below
        # zero to its full scale; outside it the firmware sees an unplugged or railed one
        full = ((65535 - self.p_offset) * self.p_scale_q) >> 16
        self.pressure_range = [None if a is None else (-10, full) for a in self.adcs]
        self.safe()

    def write(self, pump, vent):
        # every pin on every call: a register upset or a glitch is undone within a tick
        pwm_write(self.duties, pump, vent, self.energised)

    def pressure(self, ch):
        a = self.adcs[ch] if ch < len(self.adcs) else None
        if a is None:
            return -1
        # signed: below the offset is how an unplugged sensor shows (the firmware's window)
        return ((a.read_u16() - self.p_offset) * self.p_scale_q) >> 16

    def safe(self):
        self.write(self.safe_pump, self.safe_vent)


# The transmit queue: a few frames (TELEMETRY is 66 bytes on the wire). A frame that
# does not fit whole is dropped and counted, never cut.
_TX_QUEUE = const(512)
# Room kept for replies (ACK, ERROR, HELLO_REPLY): TELEMETRY may not use it.
_TX_RESERVE = const(192)
# One USB full-speed bulk packet, the unit of every write (see _Link).
_PACKET = const(64)


class _Link:
    """The host line: reads of what has arrived, and writes that never block.

    On rp2 a USB CDC write of n bytes waits (up to 500 ms, MICROPY_HW_USB_CDC_TX_TIMEOUT)
    until n bytes fit in TinyUSB's 256-byte TX FIFO, and POLLOUT only says that one byte
    fits. So every write is one whole 64-byte packet, the tail zero-padded (0x00 is the
    frame delimiter: padding reads as empty frames, which a receiver skips): the FIFO then
    only ever holds whole packets, since TinyUSB moves min(64, held) bytes per transfer,
    so one free byte means a free packet and a write never waits. A line whose host
    drains nothing fills the FIFO to 256 and POLLOUT goes away; nothing blocks.

    A read takes one byte per poll (stdin's readinto waits for as many bytes as asked),
    up to the end of a frame, so the firmware sees at most one delimiter per read.
    """

    def __init__(self, rx, tx, rx_poller, tx_poller):
        self.rx = rx
        self.tx = tx
        self.one = bytearray(1)
        self.poller = rx_poller  # registered for POLLIN on the receive stream
        # read_line's calls, bound once (a bound method is made once, allocated here)
        self.rx_ipoll = rx_poller.ipoll
        self.rx_readinto = rx.readinto
        self.tx_poller = tx_poller  # registered for POLLOUT on the transmit stream
        self.q = bytearray(_TX_QUEUE)
        self.q_head = 0
        self.q_n = 0
        self.packet = bytearray(_PACKET)
        self.bulk = None  # the buffer whose frames yield to replies (the TELEMETRY frame)
        self.poll_excess_us = 0  # the boot probe's stand-in poll: its cost beyond the real
        self.tx_dropped = 0  # frames dropped whole because the queue had no room

    def read_into(self, buf, cap, at_start=False):
        """Bytes that have arrived into ``buf[:cap]``, stopping after a 0x00; how many.

        ``at_start``: a frame starts here, so stop after two bytes that may be the REPL
        escape (0x03 or 0x0D, then 0x03): what follows it must stay on the line for the
        REPL when the firmware takes it (mpremote's Ctrl-A).
        """
        return read_line(self.rx_ipoll, self.rx_readinto, self.one, buf, cap, 1 if at_start else 0)

    def read_byte(self, timeout_ms):
        """One byte, waiting at most ``timeout_ms``; -1 if none came."""
        if not _ready(self.poller, timeout_ms):
            return -1
        if self.rx.readinto(self.one) != 1:
            return -1
        return self.one[0]

    def wait(self, timeout_ms):
        """Wait at most ``timeout_ms`` for a byte to arrive; True if one has."""
        return _ready(self.poller, timeout_ms)

    def write(self, buf):
        """Queue a whole frame, or drop it and count it; never waits for the port.

        A frame of exactly one packet (TELEMETRY) with nothing queued before it goes
        straight out when the port has room: no copy, one write.
        """
        n = len(buf)
        if n == _PACKET and not self.q_n:
            for _ in self.tx_poller.ipoll(0):  # (inline: a call of _ready costs more)
                self.tx.write(buf)
                return
        room = _TX_QUEUE - self.q_n
        if buf is self.bulk:
            room -= _TX_RESERVE
        if n > room:
            self.tx_dropped += 1
            return
        q = self.q
        i = self.q_head + self.q_n
        if i >= _TX_QUEUE:
            i -= _TX_QUEUE
        k = _TX_QUEUE - i  # bytes up to the end of the ring
        if k > n:
            k = n
        copy(q, i, buf, 0, k)
        if k < n:
            copy(q, 0, buf, k, n - k)
        self.q_n += n

    def pump(self, budget):
        """Send queued bytes as whole packets while the port has room; what is left queued."""
        pkt = self.packet
        q = self.q
        while self.q_n and budget > 0 and _ready(self.tx_poller, 0):
            n = self.q_n if self.q_n < _PACKET else _PACKET
            h = self.q_head
            k = _TX_QUEUE - h
            if k > n:
                k = n
            copy(pkt, 0, q, h, k)
            if k < n:
                copy(pkt, k, q, 0, n - k)
            if n < _PACKET:
                copy(pkt, n, _ZEROS, 0, _PACKET - n)
            self.tx.write(pkt)
            h += n
            self.q_head = h - _TX_QUEUE if h >= _TX_QUEUE else h
            self.q_n -= n
            budget -= _PACKET
        return self.q_n


_ZEROS = bytes(_PACKET)


def _ready(poller, timeout_ms):
    # ipoll, not poll: it reuses its result instead of allocating a list every call
    for _ in poller.ipoll(timeout_ms):
        return True
    return False


def _uart(cfg):
    return machine.UART(
        cfg.UART_ID, cfg.UART_BAUD, tx=machine.Pin(cfg.UART_TX_PIN), rx=machine.Pin(cfg.UART_RX_PIN)
    )


def open_link(cfg):
    if cfg.LINK == "uart":
        uart = _uart(cfg)
        return _Link(uart, uart, _poller(uart, select.POLLIN), _poller(uart, select.POLLOUT))
    # poll sys.stdin / sys.stdout (what select accepts), move raw bytes through their buffers
    return _Link(
        sys.stdin.buffer,
        sys.stdout.buffer,
        _poller(sys.stdin, select.POLLIN),
        _poller(sys.stdout, select.POLLOUT),
    )


def probe_link(cfg, line):
    """A link that reads from ``line`` (the boot probe's host) and writes to the real line.

    Each byte read is polled for as the real line's are: with the transmit side's poll
    (the same C path and cost as the receive side's) when it is ready now, else with
    ``line.ipoll``.
    """
    if cfg.LINK == "uart":
        uart = _uart(cfg)
        tx_poller = _poller(uart, select.POLLOUT)
        return _Link(line, uart, tx_poller if _ready(tx_poller, 0) else line, tx_poller)
    tx_poller = _poller(sys.stdout, select.POLLOUT)
    if _ready(tx_poller, 0):
        return _Link(line, sys.stdout.buffer, tx_poller, tx_poller)
    link = _Link(line, sys.stdout.buffer, line, tx_poller)
    link.poll_excess_us = _excess(line, _poller(sys.stdin, select.POLLIN))
    return link


def _excess(line, real):
    # us per call that ``line.ipoll`` (Python) costs beyond the real receive poll (C)
    n = 16
    t0 = ticks_us()
    for _ in range(n):
        _ready(line, 0)
    t1 = ticks_us()
    for _ in range(n):
        _ready(real, 0)
    t2 = ticks_us()
    d = ticks_diff(t1, t0) - ticks_diff(t2, t1)
    return d // n if d > 0 else 0


def _poller(stream, mask):
    p = select.poll()
    p.register(stream, mask)
    # ipoll allocates the tuple it then reuses at its first call: make that call here,
    # not in the loop, which polls with the heap locked
    for _ in p.ipoll(0):
        pass
    return p


def pin_is_low(pin):
    """True when ``pin``, read as an input with its pull-up, is held low (the REPL pin)."""
    return machine.Pin(pin, machine.Pin.IN, machine.Pin.PULL_UP).value() == 0


def start_watchdog(timeout_ms):
    """Start the hardware watchdog (it cannot be stopped); ``feed()`` it within the timeout."""
    return machine.WDT(timeout=timeout_ms)


def reset_by_watchdog():
    """True when this boot follows a watchdog reset (``machine.reset()`` is one on rp2)."""
    return machine.reset_cause() == machine.WDT_RESET


# The RP2040's watchdog scratch registers 0..3 (the SDK's reboot uses 4..7): kept across a
# watchdog reset and machine.reset(), cleared at power-on. Two words carry what a boot
# must know of the one before: why it reset (a marker written just before a requested
# reset) and its sticky faults (an unfed watchdog erases RAM, not these).
def _scratch(cfg, i):
    return cfg.WDT_SCRATCH_ADDR + 4 * i


def take_reset_marker(cfg):
    """(reset marker, carried word) from the previous boot, both cleared; (0, 0) if none."""
    if cfg.WDT_SCRATCH_ADDR is None:
        return 0, 0
    a = _scratch(cfg, 0)
    b = _scratch(cfg, 1)
    marker = machine.mem32[a] & 0xFFFFFFFF
    carried = machine.mem32[b] & 0xFFFFFFFF
    machine.mem32[a] = 0
    machine.mem32[b] = 0
    return marker, carried


def carry(cfg, word):
    """Keep ``word`` across a watchdog reset (one register store: cheap, cannot fail)."""
    if cfg.WDT_SCRATCH_ADDR is not None:
        machine.mem32[_scratch(cfg, 1)] = word


def unique_id():
    """The chip's unique id (bytes)."""
    return machine.unique_id()


def reset(cfg=None, marker=0):
    """Hard reset now, leaving ``marker`` for the next boot (so it can tell this reset from
    an unfed watchdog): the watchdog stops, outputs go to their reset state, the board boots."""
    if cfg is not None and cfg.WDT_SCRATCH_ADDR is not None:
        machine.mem32[_scratch(cfg, 0)] = marker
    machine.reset()
