"""The board's logic: link handling, state machine, PD loop, safety and telemetry.

Hardware is injected, so this runs under CPython tests and a MicroPython
interpreter unchanged. ``hw`` offers ``write(pump, vent)`` (duties in 0.01 %
per channel; called at least once every tick, and it must set every pin each
time, so that a pin disturbed since is put right within a tick; the firmware
orders what it hands over, see ``_write``) and ``pressure(ch)`` (0.1 kPa, or -1
without a sensor);
``send(buf)`` writes bytes to the host. Times are ``ticks_ms`` values.

``pressure_range`` (per channel: None, or ``(lo, hi)`` in 0.1 kPa) declares a
sensor's plausible readings: ``hi`` is its full-scale reading (what a railed
sensor reads), ``lo`` the least a working one can read (a reading below its zero
output, unplugged or broken, is below it). For such a channel ``pressure(ch)``
returns the calibrated reading unclamped (it may be negative). A cap needs a
declared range, below ``hi``; without one every cap is refused.

``ceilings`` (``ceilings(board_config)``, the default) are the board's own limits, in
wire units, that no CONFIG or OPEN_LOOP may exceed (ABOVE_CEILING); HELLO_REPLY reports
them. ``boot_faults`` are the faults the previous boot ended with (HELLO_REPLY).

A session: HELLO_REPLY gives a fresh random number while no joint is armed and no
OPEN_LOOP runs; every command but HELLO, PING and DISARM must carry it (NO_SESSION
otherwise), and only those feed the host clock estimate. A HELLO during an active
session is answered with session 0 and changes nothing. CLEAR_FAULTS clears STALE and
INFO faults only; a HARDWARE fault needs a reset of the firmware (NEEDS_RESET).

``vent_energised`` is board_config's VALVE_ENERGISED_VENTS: True refuses ARM and
OPEN_LOOP (NOT_FAIL_SAFE) unless ``vent_path`` declares a hardware vent that opens
by itself when the board stops driving its pins.

    fw = Firmware(hw, send, board_id=b"12345678", boot_id=7)
    fw.rx_byte(b, now_ms)     # for every byte from the host
    fw.tick(now_ms)           # once per control period

The safety rules (protocol/README.md, section 15): outputs are safe on boot,
DISARM, any fault, and whenever an armed joint's freshest valid measurement
or setpoint is older than its timeout; faults are sticky; refused commands
leave the last good state in force; ``tick`` and the STREAM path allocate
nothing. Nothing here raises out: the caller turns a stray exception into
the INTERNAL fault.
"""

from array import array

from device import channels, kernel, wire
from device.channels import ChannelMap
from device.control import Improved, PressureEstimate
from device.maps import make_room
from device.pd import PD
from device.pd import check as pd_check
from device.ticks import ticks_add, ticks_diff
from protocol import cobs, codec, table

try:
    from micropython import const, heap_lock, heap_unlock
except ImportError:  # CPython

    def const(x):  # type: ignore[misc]  # same behaviour, simpler signature
        return x

    def heap_lock():  # type: ignore[misc]
        pass

    def heap_unlock():  # type: ignore[misc]
        return 0


FW_VERSION = (0, 1, 0)
NJ = table.N_JOINTS
NC = table.N_CHANNELS

# States and faults, by name from the table.
IDLE = codec.STATE_CODES["IDLE"]
CONFIGURED = codec.STATE_CODES["CONFIGURED"]
ARMED = codec.STATE_CODES["ARMED"]
STREAMING = codec.STATE_CODES["STREAMING"]
OPEN_LOOP = codec.STATE_CODES["OPEN_LOOP"]
FAULT = codec.STATE_CODES["FAULT"]
F_STALE_MEAS = codec.FAULT_BITS["STALE_MEASUREMENT"]
F_STALE_SP = codec.FAULT_BITS["STALE_SETPOINT"]
F_OVERPRESSURE = codec.FAULT_BITS["OVERPRESSURE"]
F_INTERNAL = codec.FAULT_BITS["INTERNAL"]
F_MEAS_RANGE = codec.FAULT_BITS["MEAS_OUT_OF_RANGE"]
F_SENSOR = codec.FAULT_BITS["PRESSURE_SENSOR"]
F_WDT = codec.FAULT_BITS["WATCHDOG_RESET"]
E = codec.ERROR_CODES

_T = {}
for _name in codec.BY_NAME:
    _T[_name] = codec.BY_NAME[_name].type_id
T_HELLO = _T["HELLO"]
T_CONFIG = _T["CONFIG"]
T_ARM = _T["ARM"]
T_DISARM = _T["DISARM"]
T_STREAM = _T["STREAM"]
T_PING = _T["PING"]
T_OPEN_LOOP = _T["OPEN_LOOP"]
T_CLEAR = _T["CLEAR_FAULTS"]
T_REPL = _T["REPL"]
T_STATUS = _T["STATUS"]
T_TELEMETRY = _T["TELEMETRY"]

# Offsets into decoded frames, field indices (ERROR.field) and scales, derived from the table.
_SM = codec.offset("STREAM", "meas")
_SV = codec.offset("STREAM", "valid")
_SS = codec.offset("STREAM", "setpoint")
_SF = codec.offset("STREAM", "ff")
_FI_FF = codec.field_index("STREAM", "ff")
_FF_LIMITS = codec.wire_limits(codec.field("STREAM", "ff"))
_FF_SCALE = codec.field("STREAM", "ff").scale
IMPROVED = codec.CONTROLLER_KINDS["IMPROVED"]
_IMPROVED_FILTER_MAX_MS = const(200)  # its latency alignment keeps this many ms of setpoints
_FI_MEAS = codec.field_index("STREAM", "meas")
_FI_VALID = codec.field_index("STREAM", "valid")
_FI_SP = codec.field_index("STREAM", "setpoint")
_MEAS_LIMITS = codec.wire_limits(codec.field("STREAM", "meas"))
_SP_LIMITS = codec.wire_limits(codec.field("STREAM", "setpoint"))
_ANGLE_SCALE = codec.field("STREAM", "meas").scale
_FI_MAGIC = codec.field_index("REPL", "magic")
_FI_JOINT_MASK = codec.field_index("ARM", "joint_mask")
_FI_OL_PUMP = codec.field_index("OPEN_LOOP", "pump")
_FI_OL_DURATION = codec.field_index("OPEN_LOOP", "duration_ms")
_FI_OL_VENT = codec.field_index("OPEN_LOOP", "vent")
_PUMP_SCALE = codec.field("OPEN_LOOP", "pump").scale
_CONFIG_INDEX = codec.BY_NAME["CONFIG"].index
_CAP_SCALE = codec.field("CONFIG", "pressure_cap").scale
_CONFIG_ANGLE_SCALE = codec.field("CONFIG", "angle_min").scale
# capabilities every build of this firmware has; main adds those of its board
_CAPABILITIES = codec.CAPABILITY_BITS["OPEN_LOOP"] | codec.CAPABILITY_BITS["REPL_ESCAPE"]
NO_FIELD = codec.NO_FIELD
_PRESSURE_NONE = codec.NO_PRESSURE
TEL = codec.BY_NAME["TELEMETRY"]
HARDWARE = codec.HARDWARE_FAULTS
_SESSION_OFF = codec.offset("STREAM", "session")  # the same in every command that has one
_FI_MASK = codec.field_index("CLEAR_FAULTS", "mask")
_SAGE = codec.offset("STREAM", "meas_age")
_OL_MS_SCALE = codec.field("OPEN_LOOP", "duration_ms").scale
_TIMEOUT_SCALE = codec.field("CONFIG", "timeout_ms").scale
_TO = TEL.offsets
# TELEMETRY offsets as plain ints: the tick fills this frame, so no dict lookup there
_T_LAST_SEQ = _TO["last_seq"]
_T_STATE = _TO["state"]
_T_FAULTS = _TO["faults"]
_T_ARMED = _TO["armed_mask"]
_T_PUMP = _TO["pump"]
_T_VENT = _TO["vent"]
_T_PRESSURE = _TO["pressure"]
_T_U = _TO["u"]
_T_ERROR = _TO["error"]
_T_MEAS_AGE = _TO["meas_age_ms"]
_T_SP_AGE = _TO["sp_age_ms"]
_T_RX_BAD = _TO["rx_bad"]
_T_RX_REFUSED = _TO["rx_refused"]
_T_OVERRUNS = _TO["overruns"]
_T_TICK_US = _TO["tick_us"]
_TEL_SIZE = TEL.size
_STREAM_SIZE = codec.BY_NAME["STREAM"].size
_VERSION = table.PROTOCOL_VERSION
# wire.stream_in's layout and wire.pack_telemetry's (see there)
# (then the session's and meas_age's offsets, and the session expected: set per HELLO)
_STREAM_LAYOUT = (
    _SM,
    _SV,
    _SS,
    _SF,
    _STREAM_SIZE,
    T_STREAM,
    _VERSION,
    ARMED,
    STREAMING,
    _SESSION_OFF,
    _SAGE,
    0,
)
_LAY_SESSION = const(11)
# Commands that need no session: anyone may say HELLO, PING or make the board safe.
_OPEN = (T_HELLO, T_PING, T_DISARM)
_TEL_LAYOUT = (
    _T_LAST_SEQ,
    _T_STATE,
    _T_FAULTS,
    _T_ARMED,
    _T_PUMP,
    _T_VENT,
    _T_PRESSURE,
    _T_U,
    _T_ERROR,
    _T_MEAS_AGE,
    _T_SP_AGE,
    _T_RX_BAD,
    _T_RX_REFUSED,
    _T_OVERRUNS,
    _T_TICK_US,
    _TEL_SIZE,
    _VERSION,
    T_TELEMETRY,
)

_RX_IDLE_MS = const(100)  # a partial frame older than this is dropped
_SENSOR_DEBOUNCE = const(3)  # implausible pressure readings in a row that fault
_ESC_QUIET_MS = const(50)  # the REPL escape needs this much silence before and after it
_LINGER_MS = const(1000)  # keep sending TELEMETRY this long after leaving an active state
_ERRORS_PER_S = const(20)  # ERROR replies are rate-limited so noise cannot flood the link
ESCAPE = const(1)  # rx_byte result: the host line asked for the REPL
# The host clock's offset is the least (arrival - host t_ms) over wire.CLK_N (16) buckets
# of 4096 ms each (about 65 s): a backlog shorter than that cannot hide its delay, and a
# host clock drifting by r ppm skews an age by at most r * 65 s (6.5 ms at 100 ppm).


def _joint_limits(amin, amax, margin, timeout):
    # wire.take_stream's limits: per joint, then the wire ranges of meas, setpoint, ff
    lims = list(amin) + list(amax) + list(margin) + list(timeout)
    return array("i", lims + list(_MEAS_LIMITS) + list(_SP_LIMITS) + list(_FF_LIMITS))


def ceilings(cfg):
    """The board's ceilings from its config module, in wire units (see HELLO_REPLY).

    (max timeout ms, loop_hz min, loop_hz max, OPEN_LOOP duty 0.01 %, OPEN_LOOP ms,
    angle floor per joint, angle ceiling per joint, margin per joint (0.1 mrad), cap
    0.1 kPa). A timeout above 254 ms could never be met: STREAM.meas_age saturates there.
    """
    lo = []
    hi = []
    for j in range(NJ):
        lo.append(int(round(cfg.ANGLE_RANGE_RAD[j][0] / _ANGLE_SCALE)))
        hi.append(int(round(cfg.ANGLE_RANGE_RAD[j][1] / _ANGLE_SCALE)))
    return (
        min(int(cfg.MAX_TIMEOUT_MS), 254),
        int(cfg.LOOP_HZ_RANGE[0]),
        int(cfg.LOOP_HZ_RANGE[1]),
        int(round(cfg.OPEN_LOOP_MAX_DUTY_PCT / _PUMP_SCALE)),
        int(cfg.OPEN_LOOP_MAX_MS),
        tuple(lo),
        tuple(hi),
        tuple(int(round(m / _ANGLE_SCALE)) for m in cfg.MAX_MARGIN_RAD),
        int(round(cfg.MAX_PRESSURE_CAP_KPA / _CAP_SCALE)),
    )


def _default_ceilings():
    from device import board_config

    return ceilings(board_config)


def _rand16():
    # a session number, never 0
    try:
        import os

        b = os.urandom(2)
        v = b[0] | (b[1] << 8)
    except (ImportError, AttributeError, OSError):
        import random

        v = random.getrandbits(16)
    return v or 1


def _ints(n, v=0):
    # an int array: the viper code (device.wire, device.kernel) reads it as 32-bit words
    return array("i", [v] * n)


class Firmware:
    def __init__(
        self,
        hw,
        send,
        board_id=b"",
        boot_id=0,
        wdt_reset=False,
        capabilities=0,
        pressure_range=None,
        vent_energised=False,
        vent_path=False,
        ceilings=None,
        boot_faults=0,
    ):
        self.hw = hw
        # The STREAMING tick writes the PWMs as hw.write does, without its Python call:
        # hal.Hardware's bound duty_u16 methods and vent flag (None: another hw, its write).
        self.duties = getattr(hw, "duties", None)
        self.energised = getattr(hw, "energised", 0)
        self.ceil = ceilings if ceilings is not None else _default_ceilings()
        self.boot_faults = boot_faults & 0xFFFF
        self.session = 0  # none until a HELLO with the right hash
        self.send = send
        self.board_id = (bytes(board_id) + bytes(8))[:8]
        self.boot_id = boot_id & 0xFFFFFFFF
        self.capabilities = capabilities | _CAPABILITIES
        self.proto_hash = codec.protocol_hash()
        # Vents that open only when energised seal every chamber on reset, in boot, at the
        # REPL or with a dead interpreter: no ARM unless a hardware vent path is declared.
        self.fail_safe = not vent_energised or vent_path
        self.state = IDLE
        # a HARDWARE fault: the loop hung while armed; ARM waits for a reset
        self.faults = F_WDT if wdt_reset else 0
        if wdt_reset:
            self.state = FAULT
        self.hello_ok = False
        self.exit_requested = False
        self.locked = False  # the heap, locked by the main loop while it works (lock())
        self.seq = 0
        # link buffers, allocated once
        self.rx = bytearray(codec.MAX_ENCODED)
        self.rx_n = 0
        self.rx_overflow = False
        self.rx_ms = 0
        self.rx_last = 0  # any byte, 0x00 included
        self.rx_heard = False
        # Bytes before the first delimiter since boot are the tail of what the line held
        # then (a frame the reset cut, the REPL's input): not a bad frame, not counted.
        self.rx_synced = False
        self.esc_quiet = False  # the frame being received began after a silence
        self.esc_pending = False  # its first two bytes are the escape; what follows decides
        self.esc_ms = 0
        self.dec = bytearray(codec.MAX_FRAME)
        self.tel = bytearray(TEL.size)
        self.tel_wire = bytearray(TEL.size + 2)  # exactly size + 1 after COBS, then 0x00
        self.tel_lay = array("i", _TEL_LAYOUT)
        self.pres = _ints(NC, _PRESSURE_NONE)  # TELEMETRY's pressures, as sent
        self.has_pressure = getattr(hw, "has_pressure", True)  # False: never a reading
        self.sv = _ints(wire.SV_SIZE)  # a STREAM's fields (wire.parse_stream, take_stream)
        self.stream_lay = array("i", _STREAM_LAYOUT)
        # configuration (wire units) and derived controller state
        self.config = None
        self.period_us = 10000
        self.wants_watchdog = False  # set at the first ARM / OPEN_LOOP
        self.tel_div = 1
        self.amin = [0] * NJ
        self.amax = [0] * NJ
        self.margin = [0] * NJ
        self.timeout = [200] * NJ
        self.period_ms = 10
        self.stale_after = array("i", [190] * NJ)  # timeout - one period: see tick
        self.jl = _joint_limits(self.amin, self.amax, self.margin, self.timeout)
        self.cap = [0] * NC
        self.capped = False  # some channel has a pressure cap
        # pressure sensors' plausible windows (see the module doc)
        self.p_known = [False] * NC
        self.p_lo = [0] * NC
        self.p_hi = [0] * NC
        self.p_bad = [0] * NC  # consecutive implausible readings
        for ch in range(NC):
            r = pressure_range[ch] if pressure_range is not None else None
            if r is not None:
                self.p_known[ch] = True
                self.p_lo[ch] = r[0]
                self.p_hi[ch] = r[1]
        self.ol_max_ms = 0
        self.tick_capacity_hz = 0  # measured by main at boot; 0 = not measured
        self.pd = [PD() for _ in range(NJ)]
        self.ctl = [Improved() for _ in range(NJ)]
        self.ctl_kind = [0] * NJ
        self.ff = _ints(NJ)
        self.pest = PressureEstimate(NC)
        self.uses_pest = False
        self.ks = None  # the kernel's state (device.kernel), built at CONFIG where it runs
        self.map = ChannelMap(NJ, NC)
        # run-time state
        self.armed = 0
        self.fresh = 0  # joints with a valid measurement since ARM
        self.sp_fresh = 0  # joints with a valid setpoint since ARM
        self.sp = _ints(NJ)
        self.meas = _ints(NJ)
        self.meas_ms = _ints(NJ)
        self.sp_ms = _ints(NJ)
        self.last_seq = 0
        self.u = _ints(NJ)
        self.err = _ints(NJ)
        self.pump = _ints(NC)
        self.vent = _ints(NC)
        self.ol_pump = [0] * NC
        self.ol_vent = [0] * NC
        self.ol_end = 0
        self.host_ms = 0
        self.ol_timeout = 200
        self.tick_n = 0
        self.linger_until = 0
        self.lingering = False
        # counters
        self.rx_bad = 0
        self.rx_refused = 0
        self.overruns = 0
        self.tick_us = 0
        # ERROR budgets, [0] for dropped bytes (line noise), [1] for refused commands: noise
        # must not use up the budget that tells the host its ARM was refused
        self.err_budget = [_ERRORS_PER_S, _ERRORS_PER_S]
        self.err_window = [0, 0]
        # the host clock's offset (see _host_delay): bucket minima, index, start, offset, flag
        self.clk = _ints(wire.CLK_SIZE)
        self.rx_delay = 0  # excess delay of the frame being handled, ms
        # what was last handed to hw.write, and a scratch pair for the safe-ward half-step
        self.out_pump = _ints(NC)
        self.out_vent = _ints(NC)
        self.mid_pump = _ints(NC)
        self.mid_vent = _ints(NC)
        channels.safe(self.pump, self.vent)
        self._write()
        make_room(self)  # every self.method() of the tick misses this table: see device.maps

    # --- receiving ---------------------------------------------------------

    def rx_byte(self, b, now):
        """Feed one byte from the host; returns ESCAPE when the REPL was asked for.

        The escape (0x03 0x03, or mpremote's 0x0D 0x03, as a frame's first two bytes) is
        taken only when no joint is armed and no OPEN_LOOP runs, only after a silence
        (_ESC_QUIET_MS without a byte), and only when a silence follows it too (seen by
        ``rx_idle``) or, for 0x0D 0x03, the 0x0D of mpremote's 0x0D 0x01 (the 0x01 is
        left on the line for the REPL). Noise on a busy line cannot make that pattern.
        """
        last = self.rx_last
        self.rx_last = now
        if self.esc_pending:
            self.esc_pending = False
            if b == 0x0D and self.rx[0] == 0x0D and not self._active():
                self.rx_n = 0
                self.request_repl()
                return ESCAPE
        if b == 0:
            self.rx_heard = True
            n = self.rx_n
            self.rx_n = 0
            if self.rx_overflow:
                self.rx_overflow = False
                self._bad(E["TOO_LONG"], now)
            elif n:
                self._frame(n, now)
            self.rx_synced = True
            return 1 if self.exit_requested else 0
        n = self.rx_n
        if n == 0:  # a frame starts: after a silence?
            self.esc_quiet = not self.rx_heard or ticks_diff(now, last) >= _ESC_QUIET_MS
            self.rx_heard = True
        elif (
            n == 1
            and b == 0x03
            and self.esc_quiet
            and not self.rx_overflow
            and (self.rx[0] == 0x03 or self.rx[0] == 0x0D)
            and not self._active()
        ):
            # never a valid frame (the version byte is not 3): maybe a person or
            # mpremote asking for the REPL; decided by what follows
            self.esc_pending = True
            self.esc_ms = now
        self.rx_ms = now
        if self.rx_overflow:
            return 0  # dropping until the next 0x00
        if n >= len(self.rx):
            self.rx_overflow = True
            self.rx_n = 0
            return 0
        self.rx[n] = b
        self.rx_n = n + 1
        return 0

    def rx_bytes(self, src, k, now):
        """Feed ``src[:k]`` at once; as ``rx_byte`` for each byte, at a fraction of the cost.

        A frame's first two bytes (the REPL escape is decided there), a pending escape, an
        overflowing frame and each 0x00 go through ``rx_byte``; the bytes between are
        copied into the frame buffer in one call. Returns as ``rx_byte`` at the first
        byte that asked for the REPL or ended a frame that did (the rest is not read).
        """
        r = wire.stream_in(self, src, k, now)
        if r >= 0:  # the usual case, one whole STREAM taken: the rest of rx_byte's steps
            self.rx_heard = True
            self.rx_synced = True
            self.rx_last = now
            self.rx_ms = now
            if r & 0x7F0:  # something refused or out of range: the full account
                self.rx_delay = self.sv[wire.SV_DELAY]
                self._stream_taken(r, now)
            else:
                self.sp_fresh |= r & 3
                self.fresh |= (r >> 2) & 3
                self.last_seq = self.sv[0]
            return 0
        rx = self.rx
        if (
            k > 2
            and src[k - 1] == 0
            and self.rx_n == 0
            and not (self.esc_pending or self.rx_overflow)
        ):
            # the usual case, one whole frame: rx_byte's steps for it, at once
            z = wire.find_zero(src, 0, k)
            if z == k - 1 and z <= len(rx):
                quiet = not self.rx_heard or ticks_diff(now, self.rx_last) >= _ESC_QUIET_MS
                b0 = src[0]
                if not (src[1] == 0x03 and quiet and (b0 == 0x03 or b0 == 0x0D)) or self._active():
                    self.esc_quiet = quiet
                    self.rx_heard = True
                    self.rx_last = now
                    self.rx_ms = now
                    wire.copy(rx, 0, src, 0, z)
                    self._frame(z, now)
                    self.rx_synced = True
                    return 1 if self.exit_requested else 0
        i = 0
        while i < k:
            if self.rx_n < 2 or self.esc_pending or self.rx_overflow:
                r = self.rx_byte(src[i], now)
                i += 1
                if r:
                    return r
                continue
            z = wire.find_zero(src, i, k)
            m = z - i
            if m:
                n = self.rx_n
                self.rx_last = now
                self.rx_ms = now
                if n + m > len(rx):
                    self.rx_overflow = True  # dropping until the next 0x00, as byte by byte
                    self.rx_n = 0
                else:
                    wire.copy(rx, n, src, i, m)
                    self.rx_n = n + m
            i = z
            if i < k:
                r = self.rx_byte(0, now)
                i += 1
                if r:
                    return r
        return 0

    def lock(self):
        """Lock the heap for the loop's work: what runs then must not allocate.

        With the heap locked, every Python call keeps its frame on the C stack. Unlocked, a
        call whose locals and stack pass 11 words (most of the loop's) has its frame
        allocated on the heap and freed on return; on a fragmented heap, gc_alloc's search
        for the room made one period cost 0.9 ms more for good on the RP2040 (its profile:
        gc_alloc called from fun_bc_call). Every path that allocates unlocks first.
        """
        if not self.locked:
            heap_lock()
            self.locked = True

    def unlock(self):
        """Let what follows allocate (a frame that is not the STREAM of a tick, a reply)."""
        if self.locked:
            self.locked = False
            heap_unlock()

    def _active(self):
        st = self.state
        return st == ARMED or st == STREAMING or st == OPEN_LOOP

    def rx_idle(self, now):
        """Take an escape followed by silence; drop a partial frame that waited too long."""
        if self.esc_pending:
            if ticks_diff(now, self.esc_ms) < _ESC_QUIET_MS:
                return
            self.esc_pending = False
            self.rx_n = 0
            if not self._active():
                self.request_repl()
            return
        if (self.rx_n or self.rx_overflow) and ticks_diff(now, self.rx_ms) > _RX_IDLE_MS:
            self.rx_n = 0
            self.rx_overflow = False
            self._bad(E["INCOMPLETE"], now)
            self.rx_synced = True  # a silence: the next byte starts a frame

    def _frame(self, n, now):
        self.unlock()  # a command's decode and reply allocate
        m = wire.cobs_decode(self.rx, n, self.dec)
        if m < 0:
            self._bad(E["TOO_LONG"] if m == cobs.ERR_OVERFLOW else E["BAD_COBS"], now)
            return
        buf = self.dec
        if (
            m == _STREAM_SIZE
            and buf[1] == T_STREAM
            and buf[0] == _VERSION
            and wire.crc16(buf, m - 2) == buf[m - 2] | (buf[m - 1] << 8)
        ):
            code = 0  # the frame of every tick: frame_error's checks, without its lookups
        else:
            code = codec.frame_error(buf, m, wire.crc16)
        if code:
            ref_type = 0
            ref_seq = 0
            if codec.header_trusted(code):
                ref_type = buf[1]
                ref_seq = codec.get_u16(buf, 2)
            self._bad(code, now, ref_type, ref_seq)
            return
        t = buf[1]
        if t < 0x80 and t != T_HELLO and t != T_PING and t != T_DISARM:
            # before anything else, the clock estimate included: a second writer's frame
            # changes nothing but the refusal count
            got = buf[_SESSION_OFF] | (buf[_SESSION_OFF + 1] << 8)
            if got != self.session or not self.session:
                self._refuse(E["NO_SESSION"], t, codec.get_u16(buf, 2), now, NO_FIELD, 0, got)
                return
            self.rx_delay = self._host_delay(buf, now)
        elif t == T_HELLO and not self._active():
            # a new session, maybe a restarted host: a new clock, from its next frame (a
            # HELLO may have waited in the line while the board booted: it proves nothing)
            self.clk[wire.CLK_N + 3] = 0
        if t == T_STREAM:
            self._on_stream(buf, now)
        else:
            refused = self.rx_refused
            self._command(t, buf, m, now)
            if self.rx_refused == refused:
                # an accepted host command: the host is alive (OPEN_LOOP needs it); refused
                # frames, and the board's own frames echoed back, prove nothing
                self.host_ms = now

    def _bad(self, code, now, ref_type=0, ref_seq=0):
        if not self.rx_synced:
            return
        self.rx_bad = (self.rx_bad + 1) & 0xFFFF
        self._error(0, code, ref_type, ref_seq, NO_FIELD, 0, 0.0, now)

    def _refuse(self, code, t, seq, now, field=NO_FIELD, element=0, value=0.0):
        self.rx_refused = (self.rx_refused + 1) & 0xFFFF
        self._error(1, code, t, seq, field, element, value, now)

    def _error(self, k, code, ref_type, ref_seq, field, element, value, now):
        self.unlock()  # the ERROR frame allocates
        d = ticks_diff(now, self.err_window[k])
        if d >= 1000 or d < 0:  # d < 0: the window start is more than 2**29 ms old
            self.err_window[k] = now
            self.err_budget[k] = _ERRORS_PER_S
        if self.err_budget[k] <= 0:
            return
        self.err_budget[k] -= 1
        self._send(
            "ERROR",
            {
                "code": code,
                "ref_type": ref_type,
                "ref_seq": ref_seq,
                "field": field,
                "element": element,
                "value": value,
            },
            now,
        )

    def _send(self, name, fields, now):
        self.unlock()
        self.seq = (self.seq + 1) & 0xFFFF
        self.send(codec.encode_frame(name, self.seq, now, fields, raw=True, check=False))

    # --- the STREAM path (allocation-free) ------------------------------------

    def _host_delay(self, buf, now):
        """This frame's delay beyond the least seen recently, in ms; updates the estimate.

        d = arrival - host t_ms (mod 2**30; the host's 2**32 wrap is a multiple) is the
        host clock's offset plus the frame's delay. Its minimum over 16 buckets of 4096 ms
        (about 65 s) is the offset plus the least delay, so d - min is
        how much longer this frame took than the fastest recent one: the time it waited
        in a backlog, however it got there (``wire.host_delay`` keeps the buckets).
        """
        ht = buf[4] | (buf[5] << 8) | (buf[6] << 16) | ((buf[7] & 0x3F) << 24)  # small ints
        return wire.host_delay(self.clk, now, ht)

    def _on_stream(self, buf, now):
        """Take each field on its own merits: one bad value never discards the others.

        A setpoint out of range keeps that joint's last good setpoint (and its age);
        a measurement of an armed joint beyond [angle_min - margin, angle_max + margin]
        is evidence that something is wrong, so the board faults at once.
        """
        sv = self.sv
        wire.parse_stream(buf, self.stream_lay, sv)  # seq, t, valid, meas[], sp[], ff[]
        seq = sv[0]
        st = self.state
        if st != ARMED and st != STREAMING:
            self._refuse(E["BAD_STATE"], T_STREAM, seq, now)
            return
        valid = sv[2]
        if valid >= (1 << NJ):
            self._refuse(E["OUT_OF_RANGE"], T_STREAM, seq, now, _FI_VALID, 0, valid)
            return
        # the data is as old as its delay: stamp it with when it was sent, on the board's clock
        delay = self.rx_delay
        r = wire.take_stream(
            sv,
            self.jl,
            self.sp,
            self.ff,
            self.sp_ms,
            self.meas,
            self.meas_ms,
            self.armed,
            delay,
            ticks_add(now, -delay),
        )
        self._stream_taken(r, now)

    def _stream_taken(self, r, now):
        """What follows wire.take_stream's result ``r``: freshness, refusals, the fault."""
        self.unlock()  # a refusal's value and its ERROR allocate
        sv = self.sv
        seq = sv[0]
        delay = self.rx_delay
        self.sp_fresh |= r & 3
        self.fresh |= (r >> 2) & 3
        self.last_seq = seq
        bad = (r >> 6) & 3
        if r & 0x400:
            self._refuse(E["FROM_FUTURE"], T_STREAM, seq, now, NO_FIELD, 0, -delay)
            return
        if r & 0x10:
            self._refuse(E["TOO_OLD"], T_STREAM, seq, now, NO_FIELD, 0, delay)
        elif r & 0x200:
            # a fresh STREAM with a stale sample behind it (value: the sample's age, ms)
            self._refuse(E["TOO_OLD"], T_STREAM, seq, now, _FI_MEAS, 0, sv[wire.SV_OLD])
        elif bad:
            field = _FI_SP if bad == 1 else (_FI_FF if bad == 2 else _FI_MEAS)
            value = sv[9] * (_FF_SCALE if bad == 2 else _ANGLE_SCALE)
            self._refuse(E["OUT_OF_RANGE"], T_STREAM, seq, now, field, (r >> 8) & 1, value)
        if r & 0x20:
            self.fault(F_MEAS_RANGE, now)

    # --- commands ------------------------------------------------------------

    def _command(self, t, buf, n, now):
        seq = codec.get_u16(buf, 2)
        m = codec.MESSAGES[t]
        if m.direction != "HB":
            self._refuse(E["WRONG_DIRECTION"], t, seq, now)
            return
        frame = codec.decode_payload(bytes(buf[:n]), raw=True)
        try:
            codec.validate(frame)
        except codec.ProtocolError as exc:
            self._refuse(E[exc.code], t, seq, now, exc.field, exc.element, exc.value)
            return
        f = frame.fields
        if t == T_HELLO:
            if self._active():
                # answered, but the session and the clock estimate stay the armed host's
                self._hello_reply(now, 0)
                return
            self.hello_ok = (
                f["proto_hash"] == self.proto_hash and f["proto_version"] == table.PROTOCOL_VERSION
            )
            self.session = _rand16() if self.hello_ok else 0
            self.stream_lay[_LAY_SESSION] = self.session
            self._hello_reply(now, self.session)
        elif t == T_PING:
            self._send("PONG", {"token": f["token"]}, now)
        elif t == T_STATUS:
            self._telemetry(now)
        elif t == T_DISARM:
            self._leave_active(now)
            if self.state != FAULT and self.state != IDLE:
                self.state = CONFIGURED
            self._ack(t, seq, now)
        elif t == T_REPL:
            if f["magic"] != table.REPL_MAGIC:
                self._refuse(E["OUT_OF_RANGE"], t, seq, now, _FI_MAGIC, 0, f["magic"])
                return
            self.request_repl()
            self._ack(t, seq, now)
        elif t == T_CLEAR:
            hard = f["mask"] & self.faults & HARDWARE
            if hard:
                self._refuse(E["NEEDS_RESET"], t, seq, now, _FI_MASK, 0, hard)
                return
            self.faults &= ~(f["mask"] & ~HARDWARE)
            if self.state == FAULT and not self.faults:
                self.state = CONFIGURED if self.config is not None else IDLE
            self._ack(t, seq, now)
        elif not self.hello_ok:
            self._refuse(E["NO_HELLO"], t, seq, now)
        elif t == T_CONFIG:
            self._on_config(f, seq, now)
        elif t == T_ARM:
            self._on_arm(f, seq, now)
        elif t == T_OPEN_LOOP:
            self._on_open_loop(f, seq, now)

    def set_tick_capacity_hz(self, hz):
        """The loop rate main measured at boot; CONFIG refuses a faster one, HELLO reports it."""
        self.tick_capacity_hz = hz if 0 < hz < 65536 else (65535 if hz >= 65536 else 0)

    def _ack(self, t, seq, now):
        self._send("ACK", {"ack_type": t, "ack_seq": seq, "state": self.state}, now)

    def _hello_reply(self, now, session):
        c = self.ceil
        self._send(
            "HELLO_REPLY",
            {
                "proto_hash": self.proto_hash,
                "proto_version": table.PROTOCOL_VERSION,
                "hash_ok": 1 if self.hello_ok else 0,
                "fw_version": FW_VERSION,
                "board_id": tuple(self.board_id),
                "boot_id": self.boot_id,
                "capabilities": self.capabilities,
                "n_joints": NJ,
                "n_channels": NC,
                "state": self.state,
                "faults": self.faults,
                "pressure_full_scale": tuple(
                    self.p_hi[ch] if self.p_known[ch] else 0 for ch in range(NC)
                ),
                "tick_capacity_hz": self.tick_capacity_hz,
                "session": session,
                "boot_faults": self.boot_faults,
                "max_timeout_ms": c[0],
                "loop_hz_min": c[1],
                "loop_hz_max": c[2],
                "max_ol_duty": c[3],
                "max_ol_ms": c[4],
                "angle_floor": c[5],
                "angle_ceiling": c[6],
                "max_margin": c[7],
                "max_cap": c[8],
            },
            now,
        )

    def _on_config(self, f, seq, now):
        t = T_CONFIG
        if self.state not in (IDLE, CONFIGURED, FAULT):
            self._refuse(E["BAD_STATE"], t, seq, now)
            return
        index = _CONFIG_INDEX
        over = self._above_ceiling(f)
        if over is not None:
            self._refuse(E["ABOVE_CEILING"], t, seq, now, index[over[0]], over[1], over[2])
            return
        if self.tick_capacity_hz and f["loop_hz"] > self.tick_capacity_hz:
            # a rate the board cannot hold would starve the link and the checks
            self._refuse(E["BAD_CONFIG"], t, seq, now, index["loop_hz"], 0, f["loop_hz"])
            return
        for j in range(NJ):
            if f["act_kind"][j] and f["angle_min"][j] >= f["angle_max"][j]:
                self._refuse(
                    E["BAD_CONFIG"],
                    t,
                    seq,
                    now,
                    index["angle_min"],
                    j,
                    f["angle_min"][j] * _CONFIG_ANGLE_SCALE,
                )
                return
            if f["timeout_ms"][j] < 2 * ((1000000 // f["loop_hz"] + 999) // 1000):
                # the board goes safe one tick early: a timeout needs room for ticks
                self._refuse(
                    E["BAD_CONFIG"], t, seq, now, index["timeout_ms"], j, f["timeout_ms"][j]
                )
                return
            bad = pd_check(
                f["kp"][j], f["kd"][j], f["loop_hz"], f["d_filter_ms"][j], f["rate_limit"][j]
            )
            if bad is not None:
                self._refuse(E["BAD_CONFIG"], t, seq, now, index[bad[0]], j, bad[1])
                return
            if f["act_kind"][j] == channels.BIDIRECTIONAL and f["act_b"][j] >= NC:
                self._refuse(E["BAD_CONFIG"], t, seq, now, index["act_b"], j, f["act_b"][j])
                return
            if f["act_kind"][j] and f["ctl_kind"][j] == IMPROVED:
                for name in ("fill_ms", "vent_ms", "d_filter_ms"):
                    v = f[name][j]
                    if v <= 0 if name != "d_filter_ms" else v > _IMPROVED_FILTER_MAX_MS:
                        self._refuse(E["BAD_CONFIG"], t, seq, now, index[name], j, v)
                        return
        for ch in range(NC):
            cap = f["pressure_cap"][ch]
            if cap and (not self.p_known[ch] or cap >= self.p_hi[ch]):
                # a cap on no sensor, or at or above the sensor's full scale, never trips
                self._refuse(
                    E["BAD_CONFIG"],
                    t,
                    seq,
                    now,
                    index["pressure_cap"],
                    ch,
                    f["pressure_cap"][ch] * _CAP_SCALE,
                )
                return
        trial = ChannelMap(NJ, NC)
        trial.configure(f["act_kind"], f["act_a"], f["act_b"], f["max_duty"])
        bad = trial.check(NC)
        if bad is not None:
            self._refuse(E["BAD_CONFIG"], t, seq, now, index[bad[1]], bad[0], bad[2])
            return
        # Accepted. Build the whole new state aside (everything that allocates, and may
        # run out of heap, happens here), then swap it in by rebinding attributes that
        # exist already, which allocates nothing: a CONFIG is in force entirely or not.
        hz = f["loop_hz"]
        period_us = 1000000 // hz
        period_ms = (period_us + 999) // 1000
        pds = []
        stale_after = _ints(NJ)
        for j in range(NJ):
            pd = PD()
            pd.configure(
                f["kp"][j],
                f["kd"][j],
                hz,
                f["d_filter_ms"][j],
                f["rate_limit"][j],
                f["d_on_meas"][j],
            )
            pds.append(pd)
            stale_after[j] = f["timeout_ms"][j] - period_ms
        ctl_kind = [f["ctl_kind"][j] if f["act_kind"][j] else 0 for j in range(NJ)]
        ctls = [Improved() for _ in range(NJ)]
        pest = PressureEstimate(NC)
        for j in range(NJ):
            if ctl_kind[j] == IMPROVED:
                self._configure_improved(f, j, trial, hz, ctls[j], pest)
        amin = list(f["angle_min"])
        amax = list(f["angle_max"])
        margin = list(f["meas_margin"])
        timeout = list(f["timeout_ms"])
        cap = list(f["pressure_cap"])
        jl = _joint_limits(amin, amax, margin, timeout)
        ks = kernel.build(pds, ctls, ctl_kind, trial, pest) if kernel.FAST else None
        # the swap
        self.config = f
        self.period_us = period_us
        self.period_ms = period_ms
        self.tel_div = f["telemetry_div"]
        self.amin = amin
        self.amax = amax
        self.margin = margin
        self.timeout = timeout
        self.stale_after = stale_after
        self.jl = jl
        self.pd = pds
        self.ctl = ctls
        self.ctl_kind = ctl_kind
        self.pest = pest
        self.ks = ks
        self.uses_pest = IMPROVED in ctl_kind
        self.cap = cap
        self.capped = max(cap) > 0
        self.map = trial
        self.ol_max_ms = f["open_loop_max_ms"]
        if self.state == IDLE:
            self.state = CONFIGURED
        self._send("CONFIG_REPLY", f, now)

    def _above_ceiling(self, f):
        """(field, element, the ceiling in the field's unit) of the first CONFIG field
        beyond the board's ceilings, or None."""
        c = self.ceil
        hz = f["loop_hz"]
        if hz < c[1]:
            return "loop_hz", 0, c[1]
        if hz > c[2]:
            return "loop_hz", 0, c[2]
        for j in range(NJ):
            if not f["act_kind"][j]:
                continue  # an undriven joint's limits bound nothing
            if f["timeout_ms"][j] > c[0]:
                return "timeout_ms", j, c[0] * _TIMEOUT_SCALE
            if f["angle_min"][j] < c[5][j]:
                return "angle_min", j, c[5][j] * _CONFIG_ANGLE_SCALE
            if f["angle_max"][j] > c[6][j]:
                return "angle_max", j, c[6][j] * _CONFIG_ANGLE_SCALE
            if f["meas_margin"][j] > c[7][j]:
                return "meas_margin", j, c[7][j] * _CONFIG_ANGLE_SCALE
        for ch in range(NC):
            if f["pressure_cap"][ch] > c[8]:
                return "pressure_cap", ch, c[8] * _CAP_SCALE
        if f["open_loop_max_ms"] > c[4]:
            return "open_loop_max_ms", 0, c[4] * _OL_MS_SCALE
        return None

    def _configure_improved(self, f, j, cmap, hz, ctl, pest):
        a = f["act_a"][j]
        bidir = f["act_kind"][j] == channels.BIDIRECTIONAL
        b = f["act_b"][j] if bidir else a
        ctl.configure(
            f["kp"][j],
            f["ki"][j],
            f["kd"][j],
            hz,
            f["d_filter_ms"][j],
            f["i_max"][j],
            f["e_band"][j],
            f["e_max"][j],
            f["p_band"][j],
            f["fill_ms"][j],
            f["vent_ms"][j],
            f["delay_ms"][j],
            bidir,
            a,
            b,
            cmap.max_duty[a],
        )
        for ch in (a, b):
            pest.configure(ch, f["fill_ms"][j], f["vent_ms"][j], hz)

    def _on_arm(self, f, seq, now):
        t = T_ARM
        if self.state != CONFIGURED:
            self._refuse(E["BAD_STATE"], t, seq, now)
            return
        if not self.fail_safe:
            self._refuse(E["NOT_FAIL_SAFE"], t, seq, now)
            return
        mask = f["joint_mask"]
        for j in range(NJ):
            if (mask >> j) & 1 and self.map.kind[j] == channels.NONE:
                self._refuse(E["BAD_CONFIG"], t, seq, now, _FI_JOINT_MASK, j, mask)
                return
        self.armed = mask
        self.fresh = 0
        self.sp_fresh = 0
        for j in range(NJ):
            self.meas_ms[j] = now
            self.sp_ms[j] = now
        self.state = ARMED
        self.lingering = False
        self.wants_watchdog = True
        self._ack(t, seq, now)

    def _on_open_loop(self, f, seq, now):
        t = T_OPEN_LOOP
        if self.state != CONFIGURED:
            self._refuse(E["BAD_STATE"], t, seq, now)
            return
        if not self.fail_safe:
            self._refuse(E["NOT_FAIL_SAFE"], t, seq, now)
            return
        c = self.ceil
        if f["duration_ms"] > c[4]:
            self._refuse(E["ABOVE_CEILING"], t, seq, now, _FI_OL_DURATION, 0, c[4] * _OL_MS_SCALE)
            return
        for ch in range(NC):
            if f["pump"][ch] > c[3]:
                self._refuse(E["ABOVE_CEILING"], t, seq, now, _FI_OL_PUMP, ch, c[3] * _PUMP_SCALE)
                return
        if f["duration_ms"] > self.ol_max_ms:
            self._refuse(E["OUT_OF_RANGE"], t, seq, now, _FI_OL_DURATION, 0, f["duration_ms"])
            return
        for ch in range(NC):
            if f["pump"][ch] > self.map.max_duty[ch]:
                self._refuse(
                    E["OUT_OF_RANGE"], t, seq, now, _FI_OL_PUMP, ch, f["pump"][ch] * _PUMP_SCALE
                )
                return
        for j in range(NJ):
            if self.map.kind[j] == channels.BIDIRECTIONAL:
                # as in STREAMING: a pumped chamber's antagonist is pump off, vent fully open
                a = self.map.a[j]
                b = self.map.b[j]
                if f["pump"][a] and f["pump"][b]:
                    self._refuse(
                        E["OUT_OF_RANGE"], t, seq, now, _FI_OL_PUMP, b, f["pump"][b] * _PUMP_SCALE
                    )
                    return
                for ch, other in ((a, b), (b, a)):
                    if f["pump"][ch] and f["vent"][other] != channels.FULL:
                        self._refuse(
                            E["OUT_OF_RANGE"],
                            t,
                            seq,
                            now,
                            _FI_OL_VENT,
                            other,
                            f["vent"][other] * _PUMP_SCALE,
                        )
                        return
        for ch in range(NC):
            self.ol_pump[ch] = f["pump"][ch]
            self.ol_vent[ch] = f["vent"][ch]
        self.ol_end = ticks_add(now, f["duration_ms"])
        # the host must keep talking (PING or STATUS) within the shortest joint timeout
        self.ol_timeout = self.timeout[0]
        for j in range(NJ):
            if self.timeout[j] < self.ol_timeout:
                self.ol_timeout = self.timeout[j]
        self.state = OPEN_LOOP
        self.lingering = False
        self.wants_watchdog = True
        self._ack(t, seq, now)

    # --- state changes -----------------------------------------------------------

    def request_repl(self):
        """Go safe and ask the main loop to leave for the REPL."""
        self.armed = 0
        st = self.state
        if st == ARMED or st == STREAMING or st == OPEN_LOOP:
            self.state = CONFIGURED
        self.safe_outputs()
        self.exit_requested = True

    def safe_outputs(self):
        channels.safe(self.pump, self.vent)
        for j in range(NJ):
            self.u[j] = 0
        self._write()

    def _write(self):
        """Hand the outputs to the hardware, every decrease before any increase.

        hw.write sets the channels one after the other; when a bidirectional joint
        reverses, the pump going on may come before the one going off. So when some
        output moves towards safe (pump down, vent open) while another moves away, the
        safe-ward half is written first, on its own.
        """
        if wire.order_outputs(
            self.pump, self.vent, self.out_pump, self.out_vent, self.mid_pump, self.mid_vent
        ):
            self.hw.write(self.mid_pump, self.mid_vent)
        self.hw.write(self.pump, self.vent)

    def _leave_active(self, now):
        st = self.state
        if st == ARMED or st == STREAMING or st == OPEN_LOOP:  # no tuple: this runs in the tick
            self.lingering = True
            self.linger_until = ticks_add(now, _LINGER_MS)
        self.armed = 0
        self.safe_outputs()

    def fault(self, bits, now):
        """Set sticky fault bits and go safe.

        After INTERNAL nothing the board holds is trusted: a fresh CONFIG is needed (so
        CLEAR_FAULTS leads to IDLE).
        """
        self._leave_active(now)
        self.faults |= bits
        self.state = FAULT
        if bits & F_INTERNAL:
            self.config = None

    # --- the control tick (allocation-free) ---------------------------------------

    def tick(self, now):
        ks = self.ks
        if self.state == STREAMING and ks is not None and not self.capped:
            # the tick of every period of a run: the general path's steps for this state,
            # in fewer calls (stale data falls through to it, which faults)
            if not wire.stale_bits(
                now,
                self.armed,
                self.meas_ms,
                self.sp_ms,
                self.stale_after,
                self.sp,
                self.meas,
                self.err,
            ):
                kernel.control(
                    ks,
                    self.sp,
                    self.meas,
                    self.ff,
                    self.armed,
                    self.u,
                    self.err,
                    self.pump,
                    self.vent,
                )
                d = self.duties
                if wire.order_outputs(
                    self.pump, self.vent, self.out_pump, self.out_vent, self.mid_pump, self.mid_vent
                ):
                    if d is None:
                        self.hw.write(self.mid_pump, self.mid_vent)
                    else:
                        wire.pwm_write(d, self.mid_pump, self.mid_vent, self.energised)
                if d is None:
                    self.hw.write(self.pump, self.vent)
                else:
                    wire.pwm_write(d, self.pump, self.vent, self.energised)
                if self.uses_pest:
                    kernel.update_pressure(ks, self.pump, self.vent)
                n = (self.tick_n + 1) & 0x3FFFFFFF
                self.tick_n = n
                if n % self.tel_div == 0:
                    self._telemetry(now)
                return
        st = self.state
        if st == ARMED or st == STREAMING:
            # safe on the last tick before the age would pass the timeout (err[] too)
            stale = wire.stale_bits(
                now,
                self.armed,
                self.meas_ms,
                self.sp_ms,
                self.stale_after,
                self.sp,
                self.meas,
                self.err,
            )
            bits = (F_STALE_MEAS if stale & 1 else 0) | (F_STALE_SP if stale & 2 else 0)
            if bits:
                self.fault(bits, now)
            elif st == ARMED:
                if (self.fresh & self.sp_fresh & self.armed) == self.armed:
                    for j in range(NJ):
                        if self.ks is not None:
                            kernel.reset(self.ks, j, self.sp[j], self.meas[j])
                        else:
                            self.pd[j].reset(self.sp[j], self.meas[j])
                            self.ctl[j].reset(self.sp[j], self.meas[j])
                    self.state = STREAMING
            if self.state == STREAMING and self.ks is not None:
                # both laws, the channel map and the reliefs in one viper call
                kernel.control(
                    self.ks,
                    self.sp,
                    self.meas,
                    self.ff,
                    self.armed,
                    self.u,
                    self.err,
                    self.pump,
                    self.vent,
                )
            elif self.state == STREAMING:  # the plain classes: the reference
                for j in range(NJ):
                    if not (self.armed >> j) & 1:
                        self.u[j] = 0
                    elif self.ctl_kind[j] == IMPROVED:
                        c = self.ctl[j]
                        self.u[j] = c.step(self.sp[j], self.meas[j], self.ff[j], self.pest.p)
                    else:
                        self.u[j] = self.pd[j].step(self.sp[j], self.meas[j])
                self.map.apply(self.u, self.armed, self.pump, self.vent)
                for j in range(NJ):
                    c = self.ctl[j]
                    if self.ctl_kind[j] == IMPROVED and (self.armed >> j) & 1 and c.relief:
                        self.map.relieve(j, c.relief, self.pump, self.vent)
        elif st == OPEN_LOOP:
            if ticks_diff(now, self.host_ms) > self.ol_timeout - self.period_ms:
                self.fault(F_STALE_SP, now)  # the host went away mid-run
            elif ticks_diff(now, self.ol_end) >= 0:
                self._leave_active(now)
                self.state = CONFIGURED
            else:
                for ch in range(NC):
                    self.pump[ch] = self.ol_pump[ch]
                    self.vent[ch] = self.ol_vent[ch]
        else:
            channels.safe(self.pump, self.vent)
        st = self.state
        if self.capped and (st == ARMED or st == STREAMING or st == OPEN_LOOP):
            for ch in range(NC):
                cap = self.cap[ch]
                if cap:
                    p = self.hw.pressure(ch)
                    if p > cap and st != ARMED:
                        self.fault(F_OVERPRESSURE, now)
                        break
                    if p < self.p_lo[ch] or p >= self.p_hi[ch]:
                        self.p_bad[ch] += 1
                        if self.p_bad[ch] >= _SENSOR_DEBOUNCE:
                            self.fault(F_SENSOR, now)
                            break
                    else:
                        self.p_bad[ch] = 0
        self._write()
        if self.uses_pest:
            if self.ks is not None:
                kernel.update_pressure(self.ks, self.pump, self.vent)
            else:
                self.pest.update(self.pump, self.vent)
        self.tick_n = (self.tick_n + 1) & 0x3FFFFFFF
        st = self.state
        active = st == ARMED or st == STREAMING or st == OPEN_LOOP
        if self.lingering and ticks_diff(now, self.linger_until) >= 0:
            self.lingering = False
        if (active or self.lingering) and self.tick_n % self.tel_div == 0:
            self._telemetry(now)

    def _telemetry(self, now):
        seq = (self.seq + 1) & 0xFFFF
        self.seq = seq
        if self.has_pressure:
            pres = self.pres
            for ch in range(NC):
                p = self.hw.pressure(ch)
                if p < 0:
                    p = 0 if self.p_known[ch] else _PRESSURE_NONE
                pres[ch] = p
        wire.pack_telemetry(self, seq, now)
        self.tick_us = 0
        self.send(self.tel_wire)  # n == len(tel_wire): the frame is under 254 bytes
