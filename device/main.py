"""Board entry point (copied to the board as /main.py): boot safe, then run the control loop.

The loop never returns on its own and never raises out: a stray exception
becomes the sticky INTERNAL fault with outputs safe, and the schedule, the
receive budget and the watchdog feed run whatever the tick did. Writes to the
host never block (``hal._Link``): TELEMETRY that does not fit is dropped and
counted. It leaves for the MicroPython REPL only when asked (the REPL
command, or Ctrl-C Ctrl-C / mpremote's ``\\r\\x03`` at a frame start); if the
watchdog is already running (it starts at the first ARM and cannot be
stopped), the board resets into a boot that stays in the REPL once. Holding
REPL_PIN low at reset skips the firmware.

A reset the firmware asks for leaves a marker in a register that survives it
(``hal.reset``); a watchdog reset without one is unexpected: the board boots
with WATCHDOG_RESET and the faults it had (carried the same way) in FAULT,
so ARM is refused until CLEAR_FAULTS.

    loop(fw, link, Board(cfg))   # what main() runs; tests pass a fake Board
"""

import micropython

# First of all: a host may still be streaming binary frames (full of 0x03) at a
# board that has just reset; Ctrl-C must not interrupt the boot.
micropython.kbd_intr(-1)

import gc  # noqa: E402

# The viper modules first, while the heap is empty: from .py, compiling them on the
# board takes the most RAM of any import (device/kernel.py would fall back to the slow
# plain classes on a MemoryError).
gc.collect()
from device import kernel, wire  # noqa: E402, F401, I001

import io  # noqa: E402
import os  # noqa: E402
import sys  # noqa: E402

from device import board_config as cfg  # noqa: E402
from device import hal  # noqa: E402
from device.firmware import F_INTERNAL, F_WDT, Firmware, ceilings  # noqa: E402
from device.ticks import ticks_add, ticks_diff, ticks_ms, ticks_us  # noqa: E402
from device.wire import read_line  # noqa: E402  -- hal._Link.read_into, one call less
from protocol import codec  # noqa: E402
from protocol.codec import CAPABILITY_BITS  # noqa: E402

REPL_FLAG = "/repl_next_boot"

# Markers left by a requested reset (small ints: no allocation on the board).
MARK_RESET = 0x1E5E0001  # a plain requested reset
MARK_REPL = 0x1E5E0002  # a reset into a boot that stays in the REPL once
_CARRY_TAG = 0x1FA0000  # carried word = tag | watchdog running | fault bits (in 16)
_CARRY_WDT = 0x10000
_CARRY_MASK = 0xFFFF

# Bytes read per loop iteration even when the tick is late: the link is served
# every period whatever the tick costs (one STREAM frame is 29 bytes).
RX_BUDGET = 64
RX_CHUNK = 32  # one read gathers at most this much (a whole STREAM), up to a 0x00
# Queued bytes written per iteration: two 64-byte packets (hal._Link.pump).
TX_BUDGET = 128
# A tick that starts more than half a period after its deadline is late (the loop's work
# did not fit in the period); each late tick adds 2 to a score and each punctual one takes
# 1 away, and a score of 2 * OVERRUN_LIMIT while active is the OVERRUN fault: a loop that
# loses a period every few ticks does not hold its rate, one GC pause or burst does not.
OVERRUN_LIMIT = 5
F_OVERRUN = codec.FAULT_BITS["OVERRUN"]
_ACTIVE = (
    codec.STATE_CODES["ARMED"],
    codec.STATE_CODES["STREAMING"],
    codec.STATE_CODES["OPEN_LOOP"],
)


class Board:
    """What the loop needs of the board: the clock and the watchdog (a test fakes it).

    The clock is ``time``'s own functions, held as attributes: a call of a Python
    method costs the loop more than the C function's whole work on the RP2040.
    """

    def __init__(self, config):
        self.cfg = config
        self.ticks_us = ticks_us
        self.ticks_ms = ticks_ms

    def start_watchdog(self):
        return hal.start_watchdog(self.cfg.WDT_TIMEOUT_MS)

    def carry(self, word):
        hal.carry(self.cfg, word)


def _skip_firmware():
    try:
        os.stat(REPL_FLAG)
        os.remove(REPL_FLAG)
        return True
    except OSError:
        pass
    if cfg.REPL_PIN is not None:
        if hal.pin_is_low(cfg.REPL_PIN):
            return True
    return False


def _boot_id():
    try:
        b = os.urandom(4)
        return b[0] | (b[1] << 8) | (b[2] << 16) | (b[3] << 24)
    except (AttributeError, OSError):
        return ticks_us()


def _receive(fw, link, board, chunk, budget):
    """Feed what has arrived, a frame (or RX_CHUNK bytes) at a time, up to ``budget`` bytes."""
    while budget > 0 and not fw.exit_requested:
        # a pending escape is decided by its next byte: read no further than that
        cap = 1 if fw.esc_pending else (RX_CHUNK if budget > RX_CHUNK else budget)
        k = read_line(
            link.rx_ipoll, link.rx_readinto, link.one, chunk, cap, 1 if fw.rx_n == 0 else 0
        )
        if k == 0:
            return
        budget -= k
        try:
            fw.rx_bytes(chunk, k, board.ticks_ms())
        except Exception:  # never leave the loop: fault safe, keep serving
            _internal(fw, board)


def _internal(fw, board):
    try:
        fw.unlock()  # the exception may be an allocation the lock refused
        fw.fault(F_INTERNAL, board.ticks_ms())
    except Exception:
        pass


def loop(fw, link, board, probe=None):
    """Run ticks on time and serve the link every period, until the REPL is asked for.

    Each iteration: a tick when due (its exceptions are the INTERNAL fault),
    then -- in a ``finally``, so a raising tick cannot skip them -- the next
    deadline, the lateness score, the watchdog feed and the fault word kept
    across a reset; then up to RX_BUDGET received bytes and TX_BUDGET sent
    ones even when the tick ran late, and, with time to spare, a wait for the
    line until the next deadline. Returns the watchdog if it was started (at
    the first ARM), else None.

    Each iteration's work runs with the heap locked (``Firmware.lock``: no
    call's frame goes to the heap); what allocates unlocks it first.

    ``probe`` (a list; the boot probe's scratch firmware): instead of waiting,
    each period's work -- from the tick's start to the first idle moment after
    it -- is appended, and the loop spins to the deadline.
    """
    wdt = None
    chunk = bytearray(RX_CHUNK)
    period = fw.period_us
    next_t = ticks_add(board.ticks_us(), period)
    score = 0
    carried = -1
    running = 0
    t_tick = 0
    idle = True
    while not fw.exit_requested:
        if not fw.locked:
            fw.lock()
        now_us = board.ticks_us()
        wait = ticks_diff(next_t, now_us)
        if wait <= 0:
            try:
                period = fw.period_us
                if -wait > period:
                    next_t = now_us  # a period lost: skip it, do not catch up
                t_tick = now_us
                idle = False
                fw.tick(board.ticks_ms())
            except Exception:  # never leave the loop on an error: fault safe, keep serving
                _internal(fw, board)
            finally:
                try:
                    spent = ticks_diff(board.ticks_us(), now_us)
                    if spent > fw.tick_us:
                        fw.tick_us = spent
                    if -wait > period >> 1:
                        fw.overruns += 1
                        score += 2
                        if score >= 2 * OVERRUN_LIMIT and fw.state in _ACTIVE:
                            fw.fault(F_OVERRUN, board.ticks_ms())
                    elif score:
                        score -= 1
                    fw.tx_dropped = link.tx_dropped  # frames the link could not take
                    next_t = ticks_add(next_t, period)
                    if wdt is not None:
                        wdt.feed()
                    elif fw.wants_watchdog:
                        fw.unlock()  # the WDT object
                        wdt = board.start_watchdog()
                        running = _CARRY_WDT
                    if fw.faults | running != carried:
                        carried = fw.faults | running
                        fw.unlock()  # the scratch register's address is a big int
                        board.carry(_CARRY_TAG | running | (fw.faults & _CARRY_MASK))
                    fw.rx_idle(board.ticks_ms())
                except Exception:
                    _internal(fw, board)
        _receive(fw, link, board, chunk, RX_BUDGET)
        try:
            # (the queue's length read here: a call of pump costs more when it is empty)
            if link.q_n == 0 or link.pump(TX_BUDGET) == 0:
                # nothing left to send: sleep on the line until the deadline (or a byte)
                now_us = board.ticks_us()
                wait = ticks_diff(next_t, now_us)
                if probe is not None:
                    if not idle:
                        idle = True
                        fw.unlock()  # the list may grow
                        probe.append(ticks_diff(now_us, t_tick))
                elif wait > 1000:
                    link.wait((wait - 500) // 1000)
        except Exception:
            _internal(fw, board)
    fw.unlock()
    return wdt


# The workload the capacity is measured on: both joints armed and streaming (wire units,
# as the host's CONFIG sends them), one STREAM frame received and one tick with TELEMETRY.
_PROBE_CONFIG = {
    "loop_hz": 100,
    "telemetry_div": 1,
    "kp": (12089.35, 12203.94),
    "kd": (859.44, 1546.99),
    "angle_min": (0, 0),
    "angle_max": (15708, 15708),
    "meas_margin": (3491, 3491),
    "timeout_ms": (200, 200),
    "d_filter_ms": (20, 20),
    "rate_limit": (5000.0, 5000.0),
    "d_on_meas": (1, 1),
    "act_kind": (2, 1),
    "act_a": (0, 2),
    "act_b": (1, 255),
    "max_duty": (10000, 10000, 10000, 0),
    "pressure_cap": (0, 0, 0, 0),
    "open_loop_max_ms": 10000,
    # both joints on the IMPROVED law, the costlier one: the capacity holds for either
    "ctl_kind": (1, 1),
    "ki": (1000.0, 1000.0),
    "i_max": (3000, 3000),
    "e_band": (10, 10),
    "e_max": (2000, 2000),
    "p_band": (200, 200),
    "fill_ms": (50, 50),
    "vent_ms": (50, 50),
    "delay_ms": (20, 20),
}


# The rate reported leaves this factor of the period for what a period may hold beyond
# one STREAM and one tick: a command and its reply, a burst of frames after a stall, a
# GC pass started by an allocation elsewhere, wake-up jitter. (The probe runs on the chip
# it reports for, so the emulated RP2040's optimism does not enter it.)
CAPACITY_MARGIN = 2
PROBE_PERIODS = 16
# A packet the probe could not write (no USB host reading at boot) counts this much: a
# 64-byte write with its poll on the emulated chip (bench/bench_rp2040.py), times 1.9.
# (Neither this nor the poll's excess below arises when a host reads during the probe.)
_PACKET_US = 190


class _ProbeHw:
    has_pressure = False

    def write(self, pump, vent):
        pass

    def pressure(self, ch):
        return -1


class _ProbeLine:
    """The probe's host: one STREAM per tick, stamped 10 ms apart like a punctual host's.

    Each frame is read through an ``io.BytesIO``'s ``readinto`` (C, like the USB
    stream's); the poll before each byte is the real line's transmit poll where that
    is ready (C, as dear as the receive poll: hal.probe_link), else ``ipoll`` below, a
    Python method and dearer: the probe then errs on the slow side.
    """

    def __init__(self):
        self.readers = []
        self.k = -1
        self.ready = [(self, 1)]
        self.readinto = None
        self.link = None  # the link reading this line: its bound readinto follows the frame

    def load(self, frames):
        self.readers = [io.BytesIO(f).readinto for f in frames]
        self.readinto = self.readers[0]
        setattr(self.link, "rx_readinto", self.readinto)  # (setattr: self.link is set later)

    def next(self):
        self.k = (self.k + 1) % len(self.readers)
        self.readinto = self.readers[self.k]
        setattr(self.link, "rx_readinto", self.readinto)

    def ipoll(self, timeout_ms):
        return self.ready  # readinto says when the frame is over (it returns 0)


class _ProbeBoard:
    """The board's clock, without its watchdog or reset registers (the probe's loop)."""

    def __init__(self, board):
        self.board = board
        # the board's own clock functions, as Board holds them: the probe's loop must
        # cost what the real one does (a Python method here cost 20 us a call)
        self.ticks_us = board.ticks_us
        self.ticks_ms = board.ticks_ms

    def start_watchdog(self):
        return self

    def feed(self):
        pass

    def carry(self, word):
        pass


def measure_capacity_hz(board, link_for, period_us=10000):
    """The highest loop rate this board holds, and '' or why it could not be measured.

    A scratch firmware streams both joints on the IMPROVED law (the costlier) through
    ``loop`` itself, for PROBE_PERIODS periods of ``period_us``: each period's work is
    a fresh STREAM read through ``link_for(line)``'s link (the real one's transmit side:
    its TELEMETRY goes out as as many zero bytes, empty frames to a host), the tick with
    its TELEMETRY and the loop's own bookkeeping. The rate is 1 s over CAPACITY_MARGIN x
    the median period's work (a preempted probe says nothing about the board).
    """
    try:
        hello = {"proto_hash": codec.protocol_hash(), "proto_version": codec.VERSION}
        cfg_ = dict(_PROBE_CONFIG)
        cfg_["loop_hz"] = 1000000 // period_us
        now = board.ticks_ms()
        line = _ProbeLine()
        costs = []  # type: list[int]  # each period's work, us
        fw = _ProbeFirmware(link_for(line), line, costs)
        link = line.link = fw.link
        frame = codec.encode_frame("HELLO", 1, now, hello)
        fw.rx_bytes(frame, len(frame), now)
        cfg_["session"] = fw.session
        setup = (
            codec.encode_frame("CONFIG", 2, now, cfg_, raw=True),
            codec.encode_frame("ARM", 3, now, {"session": fw.session, "joint_mask": 3}),
        )
        stream = {
            "session": fw.session,
            "meas": (7000, 3000),
            "valid": 3,
            "setpoint": (7500, 3500),
            "ff": (0, 0),
            "meas_age": (5, 5),
        }
        payload = bytearray(codec.encode_payload("STREAM", 4, now, stream, raw=True))
        for frame in setup:
            fw.rx_bytes(frame, len(frame), now)
        link.q_n = 0  # the replies to the setup: not the probe's to send
        if fw.state != codec.STATE_CODES["ARMED"]:
            return 0, "the probe firmware did not arm (state %d)" % fw.state
        # Stamped from the clock now, as a punctual host stamps each as it sends it: the
        # setup's own time (CONFIG builds the kernel, a collection may run) is no delay.
        line.load(_stamped(payload, board.ticks_ms(), period_us // 1000))
        loop(fw, link, _ProbeBoard(board), costs)
        if fw.state != codec.STATE_CODES["STREAMING"]:
            return 0, "the probe firmware left STREAMING (faults 0x%04x)" % fw.faults
        costs.sort()
        work = costs[len(costs) // 2]
        if link.q_n:  # no host read at boot: count what its TELEMETRY packet would have cost
            work += _PACKET_US
        # the stand-in poll's excess over the real one's, per byte of the period's STREAM
        work -= link.poll_excess_us * (len(payload) + 2)
        return 1000000 // (max(1, work) * CAPACITY_MARGIN), ""
    except Exception as exc:  # a probe failure must not stop the board: 0, and why
        return 0, "the probe raised %r" % (exc,)


def _stamped(payload, now, step):
    """The probe's STREAMs: ``payload`` (a decoded STREAM) re-stamped ``step`` ms apart
    from ``now`` and sealed, as wire frames (CRC and COBS in viper: a few ms for all)."""
    n = len(payload)
    frames = []
    for k in range(PROBE_PERIODS + 4):
        codec.put_header(payload, payload[1], 4 + k, ticks_add(now, step * (k + 1)))
        codec.seal(payload, n, wire.crc16)
        out = bytearray(n + 2)  # COBS adds one byte below 254, then the 0x00
        m = wire.cobs_encode(payload, n, out)
        out[m] = 0
        frames.append(bytes(out[: m + 1]))
    return frames


class _ProbeFirmware(Firmware):
    """A scratch firmware for the probe: its TELEMETRY goes out as as many zero bytes."""

    def __init__(self, link, line, costs):
        Firmware.__init__(self, _ProbeHw(), self._out, b"", 0)
        self.link = link
        self.line = line
        self.costs = costs
        self.zeros = bytes(len(self.tel_wire))

    def _out(self, buf):
        self.link.write(self.zeros if buf is self.tel_wire else buf)

    def tick(self, now):
        Firmware.tick(self, now)
        if len(self.costs) >= PROBE_PERIODS:
            self.exit_requested = True
        else:
            self.line.next()  # the host's STREAM for the next period arrives now


def tell_capacity(fw, hz):
    """Hand the measured rate to the firmware (HELLO reports it, CONFIG refuses above it)."""
    fw.set_tick_capacity_hz(hz)


def boot_faults(by_watchdog, marker, carried):
    """(unexpected watchdog reset, faults to restore, REPL asked, the faults the last boot
    ended with) from the reset registers.

    A watchdog reset is unexpected when the previous boot had started the watchdog
    and left no marker: on rp2 ``machine.reset()`` is a watchdog reset too, and one
    typed at the REPL (``mpremote reset`` after a flash) never ran the firmware's.
    """
    tagged = carried & ~(_CARRY_WDT | _CARRY_MASK) == _CARRY_TAG
    requested = marker == MARK_RESET or marker == MARK_REPL
    unexpected = by_watchdog and not requested and tagged and carried & _CARRY_WDT != 0
    faults = 0
    if unexpected:
        faults = F_WDT | (carried & _CARRY_MASK)
    ended = (carried & _CARRY_MASK) if tagged else 0
    return unexpected, faults, by_watchdog and marker == MARK_REPL, ended | faults


def make_firmware(hw, send, board_id, boot_id, unexpected, capabilities, ended=0):
    """The Firmware, told whether this boot follows an unexpected watchdog reset, and
    the faults the last boot ended with."""
    return Firmware(
        hw,
        send,
        board_id,
        boot_id,
        wdt_reset=unexpected,
        capabilities=capabilities,
        pressure_range=getattr(hw, "pressure_range", None),  # a test double may have none
        vent_energised=cfg.VALVE_ENERGISED_VENTS,
        vent_path=cfg.VENT_PATH,
        ceilings=ceilings(cfg),
        boot_faults=ended,
    )


def leave(wdt):
    """Leave the loop: with the watchdog running, reset into the REPL -- in every case."""
    if wdt is None:
        micropython.kbd_intr(3)
        sys.stdout.write("\r\nfirmware stopped: MicroPython REPL\r\n")
        return
    # The watchdog cannot be stopped, and a timer feeding it would die with the soft
    # reset mpremote does on entering the raw REPL: reset instead, into a boot that
    # stays in the REPL once (a hard reset stops the watchdog). The marker is one
    # register store, written before anything that could raise; Ctrl-C stays off.
    try:
        wdt.feed()
    finally:
        hal.reset(cfg, MARK_REPL)


def main():
    hw = hal.Hardware(cfg)  # outputs safe before anything else
    marker, carried = hal.take_reset_marker(cfg)
    unexpected, faults, repl_asked, ended = boot_faults(hal.reset_by_watchdog(), marker, carried)
    if repl_asked or _skip_firmware():
        # the REPL's boot: the faults carried on to the boot that runs the firmware next
        hal.carry(cfg, carried & ~_CARRY_WDT)  # (this boot runs no watchdog)
        micropython.kbd_intr(3)
        print("firmware skipped: staying in the REPL")
        return
    caps = CAPABILITY_BITS["WATCHDOG"]
    if hw.has_pressure:
        caps |= CAPABILITY_BITS["PRESSURE_SENSORS"]
    board = Board(cfg)
    capacity, why = measure_capacity_hz(board, lambda line: hal.probe_link(cfg, line))
    if why:
        print("tick capacity not measured:", why)  # before the first frame: a host skips it
    gc.collect()  # the probe's garbage, before the loop starts
    link = hal.open_link(cfg)
    link.write(b"\x00")  # ends the REPL's or boot's text on the line: our first frame is whole
    fw = make_firmware(hw, link.write, hal.unique_id(), _boot_id(), unexpected, caps, ended)
    link.bulk = getattr(fw, "tel_wire", None)
    tell_capacity(fw, capacity)
    if faults:
        fw.fault(faults, ticks_ms())  # sticky: ARM waits for CLEAR_FAULTS
    wdt = None
    try:
        wdt = loop(fw, link, board)
    finally:
        hw.safe()
        leave(wdt)


if __name__ == "__main__":
    main()
