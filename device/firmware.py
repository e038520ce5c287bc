"""The board's logic: link handling, state machine, PD loop, safety and telemetry.

Hardware is injected, so this runs under CPython tests and a MicroPython
interpreter unchanged. ``hw`` offers ``write(pump, vent)`` (duties in 0.01 %
per channel) and ``pressure(ch)`` (0.1 kPa, or -1 without a sensor);
``send(buf)`` writes bytes to the host. Times are ``ticks_ms`` values.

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

from device import channels
from device.channels import ChannelMap
from device.control import Improved, PressureEstimate
from device.pd import PD
from device.ticks import ticks_add, ticks_diff
from protocol import cobs, codec, table

try:
    from micropython import const
except ImportError:  # CPython

    def const(x):  # type: ignore[misc]  # same behaviour, simpler signature
        return x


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
_PUMP_SCALE = codec.field("OPEN_LOOP", "pump").scale
_CONFIG_INDEX = codec.BY_NAME["CONFIG"].index
_CAP_SCALE = codec.field("CONFIG", "pressure_cap").scale
_CONFIG_ANGLE_SCALE = codec.field("CONFIG", "angle_min").scale
# capabilities every build of this firmware has; main adds those of its board
_CAPABILITIES = codec.CAPABILITY_BITS["OPEN_LOOP"] | codec.CAPABILITY_BITS["REPL_ESCAPE"]
NO_FIELD = codec.NO_FIELD
_PRESSURE_NONE = codec.NO_PRESSURE
TEL = codec.BY_NAME["TELEMETRY"]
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
_T_RX_FRAMES = _TO["rx_frames"]
_T_RX_BAD = _TO["rx_bad"]
_T_RX_REFUSED = _TO["rx_refused"]
_T_OVERRUNS = _TO["overruns"]
_T_TICK_US = _TO["tick_us"]

_RX_IDLE_MS = const(100)  # a partial frame older than this is dropped
_LINGER_MS = const(1000)  # keep sending TELEMETRY this long after leaving an active state
_ERRORS_PER_S = const(20)  # ERROR replies are rate-limited so noise cannot flood the link
ESCAPE = const(1)  # rx_byte result: the host line asked for the REPL
_SAT16 = const(65535)


def _sat16(v):
    return v if v < _SAT16 else _SAT16


class Firmware:
    def __init__(self, hw, send, board_id=b"", boot_id=0, wdt_reset=False, capabilities=0):
        self.hw = hw
        self.send = send
        self.board_id = (bytes(board_id) + bytes(8))[:8]
        self.boot_id = boot_id & 0xFFFFFFFF
        self.capabilities = capabilities | _CAPABILITIES
        self.proto_hash = codec.protocol_hash()
        self.state = IDLE
        # informational: the board is safe after any boot, so this does not block ARM
        self.faults = F_WDT if wdt_reset else 0
        self.hello_ok = False
        self.exit_requested = False
        self.seq = 0
        # link buffers, allocated once
        self.rx = bytearray(codec.MAX_ENCODED)
        self.rx_n = 0
        self.rx_overflow = False
        self.rx_ms = 0
        self.dec = bytearray(codec.MAX_FRAME)
        self.tel = bytearray(TEL.size)
        self.tel_wire = bytearray(TEL.size + 2)  # exactly size + 1 after COBS, then 0x00
        # configuration (wire units) and derived controller state
        self.config = None
        self.period_us = 10000
        self.wants_watchdog = False  # set at the first ARM / OPEN_LOOP
        self.tel_div = 1
        self.amin = [0] * NJ
        self.amax = [0] * NJ
        self.margin = [0] * NJ
        self.timeout = [200] * NJ
        self.cap = [0] * NC
        self.ol_max_ms = 0
        self.pd = [PD() for _ in range(NJ)]
        self.ctl = [Improved() for _ in range(NJ)]
        self.ctl_kind = [0] * NJ
        self.ff = [0] * NJ
        self.pest = PressureEstimate(NC)
        self.uses_pest = False
        self.map = ChannelMap(NJ, NC)
        # run-time state
        self.armed = 0
        self.fresh = 0  # joints with a valid measurement since ARM
        self.have_sp = False
        self.sp = [0] * NJ
        self.meas = [0] * NJ
        self.meas_ms = [0] * NJ
        self.sp_ms = 0
        self.last_seq = 0
        self.u = [0] * NJ
        self.err = [0] * NJ
        self.pump = [0] * NC
        self.vent = [0] * NC
        self.ol_pump = [0] * NC
        self.ol_vent = [0] * NC
        self.ol_end = 0
        self.host_ms = 0
        self.ol_timeout = 200
        self.tick_n = 0
        self.linger_until = 0
        self.lingering = False
        # counters
        self.rx_frames = 0
        self.rx_bad = 0
        self.rx_refused = 0
        self.overruns = 0
        self.tick_us = 0
        self.err_budget = _ERRORS_PER_S
        self.err_window = 0
        channels.safe(self.pump, self.vent)
        hw.write(self.pump, self.vent)

    # --- receiving ---------------------------------------------------------

    def rx_byte(self, b, now):
        """Feed one byte from the host; returns ESCAPE when the REPL was asked for."""
        if b == 0:
            n = self.rx_n
            self.rx_n = 0
            if self.rx_overflow:
                self.rx_overflow = False
                self._bad(E["TOO_LONG"], now)
            elif n:
                self._frame(n, now)
            return 1 if self.exit_requested else 0
        n = self.rx_n
        if (
            n == 1
            and b == 0x03
            and not self.rx_overflow
            and (self.rx[0] == 0x03 or self.rx[0] == 0x0D)
        ):
            # Ctrl-C Ctrl-C or mpremote's "\r\x03" at a frame start: never a valid
            # frame (the version byte is not 3), so it is a person or mpremote
            # asking for the REPL.
            self.rx_n = 0
            self.request_repl()
            return ESCAPE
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

    def rx_idle(self, now):
        """Drop a partial frame that has waited too long for its delimiter."""
        if (self.rx_n or self.rx_overflow) and ticks_diff(now, self.rx_ms) > _RX_IDLE_MS:
            self.rx_n = 0
            self.rx_overflow = False
            self._bad(E["INCOMPLETE"], now)

    def _frame(self, n, now):
        m = cobs.decode_into(self.rx, n, self.dec)
        if m < 0:
            self._bad(E["TOO_LONG"] if m == cobs.ERR_OVERFLOW else E["BAD_COBS"], now)
            return
        buf = self.dec
        code = codec.frame_error(buf, m)
        if code:
            ref_type = 0
            ref_seq = 0
            if codec.header_trusted(code):
                ref_type = buf[1]
                ref_seq = codec.get_u16(buf, 2)
            self._bad(code, now, ref_type, ref_seq)
            return
        self.rx_frames = (self.rx_frames + 1) & 0xFFFF
        self.host_ms = now  # the host is alive (OPEN_LOOP needs it)
        t = buf[1]
        if t == T_STREAM:
            self._on_stream(buf, now)
        else:
            self._command(t, buf, m, now)

    def _bad(self, code, now, ref_type=0, ref_seq=0):
        self.rx_bad = (self.rx_bad + 1) & 0xFFFF
        self._error(code, ref_type, ref_seq, NO_FIELD, 0, 0.0, now)

    def _refuse(self, code, t, seq, now, field=NO_FIELD, element=0, value=0.0):
        self.rx_refused = (self.rx_refused + 1) & 0xFFFF
        self._error(code, t, seq, field, element, value, now)

    def _error(self, code, ref_type, ref_seq, field, element, value, now):
        d = ticks_diff(now, self.err_window)
        if d >= 1000 or d < 0:  # d < 0: the window start is more than 2**29 ms old
            self.err_window = now
            self.err_budget = _ERRORS_PER_S
        if self.err_budget <= 0:
            return
        self.err_budget -= 1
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
        self.seq = (self.seq + 1) & 0xFFFF
        self.send(codec.encode_frame(name, self.seq, now, fields, raw=True, check=False))

    # --- the STREAM path (allocation-free) ------------------------------------

    def _on_stream(self, buf, now):
        seq = codec.get_u16(buf, 2)
        st = self.state
        if st != ARMED and st != STREAMING:
            self._refuse(E["BAD_STATE"], T_STREAM, seq, now)
            return
        valid = buf[_SV]
        if valid >= (1 << NJ):
            self._refuse(E["OUT_OF_RANGE"], T_STREAM, seq, now, _FI_VALID, 0, valid)
            return
        lo, hi = _MEAS_LIMITS
        sp_lo, sp_hi = _SP_LIMITS
        for j in range(NJ):
            sp = codec.get_i16(buf, _SS + 2 * j)
            if (
                sp < sp_lo
                or sp > sp_hi
                or ((self.armed >> j) & 1 and (sp < self.amin[j] or sp > self.amax[j]))
            ):
                self._refuse(E["OUT_OF_RANGE"], T_STREAM, seq, now, _FI_SP, j, sp * _ANGLE_SCALE)
                return
            if (valid >> j) & 1:
                m = codec.get_i16(buf, _SM + 2 * j)
                if (
                    m < lo
                    or m > hi
                    or m < self.amin[j] - self.margin[j]
                    or m > self.amax[j] + self.margin[j]
                ):
                    self._refuse(
                        E["OUT_OF_RANGE"], T_STREAM, seq, now, _FI_MEAS, j, m * _ANGLE_SCALE
                    )
                    return
            ff = codec.get_i16(buf, _SF + 2 * j)
            if ff < _FF_LIMITS[0] or ff > _FF_LIMITS[1]:
                self._refuse(E["OUT_OF_RANGE"], T_STREAM, seq, now, _FI_FF, j, ff * _FF_SCALE)
                return
        for j in range(NJ):
            self.sp[j] = codec.get_i16(buf, _SS + 2 * j)
            self.ff[j] = codec.get_i16(buf, _SF + 2 * j)
            if (valid >> j) & 1:
                self.meas[j] = codec.get_i16(buf, _SM + 2 * j)
                self.meas_ms[j] = now
                self.fresh |= 1 << j
        self.sp_ms = now
        self.have_sp = True
        self.last_seq = seq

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
            self.hello_ok = (
                f["proto_hash"] == self.proto_hash and f["proto_version"] == table.PROTOCOL_VERSION
            )
            self._hello_reply(now)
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
            self.faults &= ~f["mask"]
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

    def _ack(self, t, seq, now):
        self._send("ACK", {"ack_type": t, "ack_seq": seq, "state": self.state}, now)

    def _hello_reply(self, now):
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
            },
            now,
        )

    def _on_config(self, f, seq, now):
        t = T_CONFIG
        if self.state not in (IDLE, CONFIGURED, FAULT):
            self._refuse(E["BAD_STATE"], t, seq, now)
            return
        index = _CONFIG_INDEX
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
            if f["pressure_cap"][ch] and self.hw.pressure(ch) < 0:
                # a cap the board cannot measure would never trip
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
        # accepted: apply everything at once
        self.config = f
        hz = f["loop_hz"]
        self.period_us = 1000000 // hz
        self.tel_div = f["telemetry_div"]
        for j in range(NJ):
            self.amin[j] = f["angle_min"][j]
            self.amax[j] = f["angle_max"][j]
            self.margin[j] = f["meas_margin"][j]
            self.timeout[j] = f["timeout_ms"][j]
            self.pd[j].configure(
                f["kp"][j],
                f["kd"][j],
                hz,
                f["d_filter_ms"][j],
                f["rate_limit"][j],
                f["d_on_meas"][j],
            )
            self.ctl_kind[j] = f["ctl_kind"][j] if f["act_kind"][j] else 0
            if self.ctl_kind[j] == IMPROVED:
                self._configure_improved(f, j, trial, hz)
        self.uses_pest = IMPROVED in self.ctl_kind
        for ch in range(NC):
            self.cap[ch] = f["pressure_cap"][ch]
        self.map = trial
        self.ol_max_ms = f["open_loop_max_ms"]
        if self.state == IDLE:
            self.state = CONFIGURED
        self._send("CONFIG_REPLY", f, now)

    def _configure_improved(self, f, j, cmap, hz):
        a = f["act_a"][j]
        bidir = f["act_kind"][j] == channels.BIDIRECTIONAL
        b = f["act_b"][j] if bidir else a
        self.ctl[j].configure(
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
            self.pest.configure(ch, f["fill_ms"][j], f["vent_ms"][j], hz)

    def _on_arm(self, f, seq, now):
        t = T_ARM
        if self.state != CONFIGURED:
            self._refuse(E["BAD_STATE"], t, seq, now)
            return
        mask = f["joint_mask"]
        for j in range(NJ):
            if (mask >> j) & 1 and self.map.kind[j] == channels.NONE:
                self._refuse(E["BAD_CONFIG"], t, seq, now, _FI_JOINT_MASK, j, mask)
                return
        self.armed = mask
        self.fresh = 0
        self.have_sp = False
        self.sp_ms = now
        for j in range(NJ):
            self.meas_ms[j] = now
        self.state = ARMED
        self.lingering = False
        self.wants_watchdog = True
        self._ack(t, seq, now)

    def _on_open_loop(self, f, seq, now):
        t = T_OPEN_LOOP
        if self.state != CONFIGURED:
            self._refuse(E["BAD_STATE"], t, seq, now)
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
                if f["pump"][self.map.a[j]] and f["pump"][self.map.b[j]]:
                    self._refuse(
                        E["OUT_OF_RANGE"],
                        t,
                        seq,
                        now,
                        _FI_OL_PUMP,
                        self.map.b[j],
                        f["pump"][self.map.b[j]] * _PUMP_SCALE,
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
        self.hw.write(self.pump, self.vent)

    def _leave_active(self, now):
        st = self.state
        if st == ARMED or st == STREAMING or st == OPEN_LOOP:  # no tuple: this runs in the tick
            self.lingering = True
            self.linger_until = ticks_add(now, _LINGER_MS)
        self.armed = 0
        self.safe_outputs()

    def fault(self, bits, now):
        """Set sticky fault bits and go safe."""
        self._leave_active(now)
        self.faults |= bits
        self.state = FAULT

    # --- the control tick (allocation-free) ---------------------------------------

    def tick(self, now):
        st = self.state
        if st == ARMED or st == STREAMING:
            bits = 0
            for j in range(NJ):
                if (self.armed >> j) & 1:
                    if ticks_diff(now, self.meas_ms[j]) > self.timeout[j]:
                        bits |= F_STALE_MEAS
                    if ticks_diff(now, self.sp_ms) > self.timeout[j]:
                        bits |= F_STALE_SP
            if bits:
                self.fault(bits, now)
            elif st == ARMED:
                if self.have_sp and (self.fresh & self.armed) == self.armed:
                    for j in range(NJ):
                        self.pd[j].reset(self.sp[j], self.meas[j])
                        self.ctl[j].reset(self.sp[j], self.meas[j])
                    self.state = STREAMING
            if self.state == STREAMING:
                for j in range(NJ):
                    self.err[j] = self.sp[j] - self.meas[j]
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
            if ticks_diff(now, self.host_ms) > self.ol_timeout:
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
        if self.state == STREAMING or self.state == OPEN_LOOP:
            for ch in range(NC):
                cap = self.cap[ch]
                if cap:
                    p = self.hw.pressure(ch)
                    if p > cap:
                        self.fault(F_OVERPRESSURE, now)
                        break
        self.hw.write(self.pump, self.vent)
        if self.uses_pest:
            self.pest.update(self.pump, self.vent)
        self.tick_n = (self.tick_n + 1) & 0x3FFFFFFF
        st = self.state
        active = st == ARMED or st == STREAMING or st == OPEN_LOOP
        if self.lingering and ticks_diff(now, self.linger_until) >= 0:
            self.lingering = False
        if (active or self.lingering) and self.tick_n % self.tel_div == 0:
            self._telemetry(now)

    def _telemetry(self, now):
        b = self.tel
        codec.put_header(b, T_TELEMETRY, (self.seq + 1) & 0xFFFF, now)
        self.seq = (self.seq + 1) & 0xFFFF
        codec.put_u16(b, _T_LAST_SEQ, self.last_seq)
        b[_T_STATE] = self.state
        codec.put_u16(b, _T_FAULTS, self.faults)
        b[_T_ARMED] = self.armed
        for ch in range(NC):
            codec.put_u16(b, _T_PUMP + 2 * ch, self.pump[ch])
            codec.put_u16(b, _T_VENT + 2 * ch, self.vent[ch])
            p = self.hw.pressure(ch)
            codec.put_u16(b, _T_PRESSURE + 2 * ch, _PRESSURE_NONE if p < 0 else _sat16(p))
        for j in range(NJ):
            codec.put_i16(b, _T_U + 2 * j, self.u[j])
            e = self.err[j]
            codec.put_i16(
                b, _T_ERROR + 2 * j, 32767 if e > 32767 else (-32768 if e < -32768 else e)
            )
            codec.put_u16(
                b, _T_MEAS_AGE + 2 * j, _sat16(ticks_diff(now, self.meas_ms[j]) & 0x3FFFFFFF)
            )
        codec.put_u16(b, _T_SP_AGE, _sat16(ticks_diff(now, self.sp_ms) & 0x3FFFFFFF))
        codec.put_u16(b, _T_RX_FRAMES, self.rx_frames)
        codec.put_u16(b, _T_RX_BAD, self.rx_bad)
        codec.put_u16(b, _T_RX_REFUSED, self.rx_refused)
        codec.put_u16(b, _T_OVERRUNS, self.overruns & 0xFFFF)
        codec.put_u16(b, _T_TICK_US, _sat16(self.tick_us))
        self.tick_us = 0
        codec.seal(b, TEL.size)
        w = self.tel_wire
        n = cobs.encode_into(b, TEL.size, w)
        w[n] = 0
        self.send(w)
