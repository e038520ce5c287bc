"""The message table: the one machine-readable definition of the wire.

Board and host both derive their codec from this file (``protocol.codec``);
no layout is written anywhere else. ``protocol.codec.protocol_hash()`` hashes
everything here except the ``doc`` strings, so any change to a layout, unit,
scale, range, id, code or flag gives a new hash and a mismatched pair refuses
to run. Change ``PROTOCOL_VERSION`` too when you change the table.

A field is ``(name, code, count, unit, scale, lo, hi, doc)`` (positions ``F_NAME``
.. ``F_DOC`` below; ``protocol.codec`` gives them names, ``field.hi``):

- ``code``: a ``struct`` code (little-endian): B b H h I f
- ``count``: number of elements (per joint: ``N_JOINTS``, per channel: ``N_CHANNELS``)
- ``unit``/``scale``: the physical value is ``wire * scale`` in ``unit``
- ``lo``/``hi``: allowed physical range (inclusive), ``None`` = the type's range.
  The receiver of a message enforces them (the board for host->board
  messages, refusing the frame with an ERROR; the host for board->host).

This file is plain data in the Python subset MicroPython runs.
"""

PROTOCOL_VERSION = 6  # never 3, 2 or 5: protocol/README.md section 13
N_JOINTS = 2
N_CHANNELS = 4
MAX_FRAME = 160  # decoded bytes, header and checksum included (< 254: fixed COBS overhead)
HEADER = (
    ("version", "B", "protocol version of the sender"),
    ("type", "B", "message type id"),
    ("seq", "H", "sender's sequence number, +1 per frame sent, wraps at 65536"),
    (
        "t_ms",
        "I",
        "sender's clock in ms, wrapping at 2**32 or 2**30 (the board's ticks_ms); the board "
        "ages a STREAM by it",
    ),
)
CHECKSUM = "CRC-16/CCITT-FALSE"  # poly 0x1021, init 0xFFFF, no reflection, no xorout

# Board states, reported in TELEMETRY and ACK.
STATES = (
    (0, "IDLE", "booted, safe, no accepted CONFIG yet"),
    (1, "CONFIGURED", "a CONFIG is in force; outputs safe"),
    (2, "ARMED", "armed, waiting for the first fresh STREAM; outputs safe"),
    (3, "STREAMING", "PD loop driving the outputs"),
    (4, "OPEN_LOOP", "fixed duties for a bounded time (identification)"),
    (5, "FAULT", "a sticky fault is set; outputs safe until CLEAR_FAULTS"),
)

# Sticky fault flags (bit values), cleared only by CLEAR_FAULTS. Any fault but
# WATCHDOG_RESET forces the safe state and the FAULT state.
FAULTS = (
    (
        0x0001,
        "STALE_MEASUREMENT",
        "an armed joint's freshest valid measurement is older than its timeout",
    ),
    (0x0002, "STALE_SETPOINT", "the freshest setpoint is older than the timeout"),
    (0x0004, "OVERPRESSURE", "a channel's pressure sensor read above its cap"),
    (0x0008, "INTERNAL", "an exception was caught in the control loop"),
    (
        0x0010,
        "WATCHDOG_RESET",
        "the board booted from a watchdog reset it did not ask for (its loop hung while "
        "the watchdog ran); such a boot comes up in FAULT with the faults it had, and only "
        "a reset clears it; a reset the firmware or the REPL asked for (rp2's "
        "machine.reset()) is not reported",
    ),
    (
        0x0020,
        "MEAS_OUT_OF_RANGE",
        "a valid measurement of an armed joint lay beyond [angle_min - margin, "
        "angle_max + margin]: the sensor or the arm is not where it should be",
    ),
    (
        0x0040,
        "PRESSURE_SENSOR",
        "a capped channel's pressure sensor read outside its plausible window (below its "
        "zero output: unplugged; or at full scale: railed) 3 ticks running while active",
    ),
    (
        0x0080,
        "OVERRUN",
        "the loop did not hold its configured rate while active: ticks kept starting more "
        "than half a period after their deadlines (each late tick scores 2, each punctual "
        "one takes 1 off; the fault at 10)",
    ),
)

# Who may clear a fault: (code, class, member faults, doc). The board enforces it.
FAULT_CLASSES = (
    (
        1,
        "STALE",
        ("STALE_MEASUREMENT", "STALE_SETPOINT", "OVERRUN"),
        "the data stopped or came late and the board went safe as it should: CLEAR_FAULTS "
        "clears it, within a session",
    ),
    (
        2,
        "HARDWARE",
        ("OVERPRESSURE", "INTERNAL", "WATCHDOG_RESET", "MEAS_OUT_OF_RANGE", "PRESSURE_SENSOR"),
        "the rig, a sensor or the firmware misbehaved: only a reset of the firmware clears "
        "it, and the boot after that reset reports it (HELLO_REPLY.boot_faults)",
    ),
    (3, "INFO", (), "reported, never blocking: cleared by CLEAR_FAULTS"),
)

# ERROR codes.
ERRORS = (
    (1, "BAD_COBS", "the bytes between two 0x00 are not valid COBS"),
    (2, "BAD_CHECKSUM", "checksum mismatch"),
    (3, "TOO_LONG", "more than MAX_FRAME + 1 encoded bytes before a 0x00"),
    (4, "TOO_SHORT", "shorter than header + checksum"),
    (5, "BAD_VERSION", "header protocol version differs"),
    (6, "UNKNOWN_TYPE", "no message with that type id"),
    (7, "BAD_LENGTH", "payload length differs from the message's layout"),
    (8, "OUT_OF_RANGE", "a field is outside its range (detail names field and value)"),
    (9, "NOT_FINITE", "a float field is NaN or infinite"),
    (10, "BAD_STATE", "the command is not allowed in the current state"),
    (11, "NO_HELLO", "no HELLO with a matching protocol hash since boot"),
    (13, "BAD_CONFIG", "the CONFIG is inconsistent (detail names the field)"),
    (14, "WRONG_DIRECTION", "a board->host message was sent to the board"),
    (15, "INCOMPLETE", "a partial frame's last byte is over 100 ms old with no 0x00: dropped"),
    (
        16,
        "TOO_OLD",
        "a STREAM arrived a joint's timeout or more later than the fastest recent frames "
        "(by its t_ms): that joint takes nothing from it (value = the excess delay, ms)",
    ),
    (
        17,
        "NOT_FAIL_SAFE",
        "ARM or OPEN_LOOP refused: the vents open only when energised "
        "(VALVE_ENERGISED_VENTS), so a reset or a dead board would seal every chamber",
    ),
    (
        18,
        "NO_SESSION",
        "the command carried no session or another one than HELLO_REPLY gave (value = the "
        "session it carried); only HELLO, PING and DISARM need none",
    ),
    (
        19,
        "NEEDS_RESET",
        "CLEAR_FAULTS refused: the mask holds HARDWARE faults the board has (value = those "
        "bits), which only a reset of the firmware clears",
    ),
    (
        20,
        "ABOVE_CEILING",
        "a CONFIG or OPEN_LOOP field beyond the board's own ceiling (HELLO_REPLY; detail "
        "names the field; value = the ceiling, in the field's unit)",
    ),
    (
        21,
        "FROM_FUTURE",
        "a frame's t_ms is later than the host clock the board has estimated can be (value "
        "= by how much, ms): it is taken for nothing; a run of them rebuilds the estimate",
    ),
)

# Capability bits in HELLO_REPLY.
CAPABILITIES = (
    (0x0001, "WATCHDOG", "a hardware watchdog resets a hung board"),
    (0x0002, "PRESSURE_SENSORS", "at least one channel has a pressure sensor"),
    (0x0004, "OPEN_LOOP", "OPEN_LOOP is supported"),
    (
        0x0008,
        "REPL_ESCAPE",
        "REPL command, and when not armed the 0x0D 0x03 / 0x03 0x03 escape between silences",
    ),
)

REPL_MAGIC = 0x4C504552  # "REPL" little-endian: the REPL command needs it

# Actuator kinds, the values of CONFIG.act_kind.
ACTUATORS = (
    (0, "NONE", "joint not driven; its channels stay safe"),
    (1, "SINGLE", "one chamber on act_a: u > 0 inflates it, u < 0 vents it"),
    (2, "BIDIRECTIONAL", "two chambers against each other: act_a raises the angle, act_b lowers"),
)

# Control laws, the values of CONFIG.ctl_kind.
CONTROLLERS = (
    (0, "PD", "the paper's PD (eq. 7): kp, kd, d_filter_ms, rate_limit, d_on_meas; ff ignored"),
    (
        1,
        "IMPROVED",
        "STREAM.ff plus PI-D on a filtered measurement (kp, ki, kd, d_filter_ms), through a "
        "pressure estimate (fill_ms, vent_ms) and a hold band (p_band) to pump/hold/vent",
    ),
)

# Values that mean "none" in a field that otherwise holds an index or a reading.
SENTINELS = (
    (255, "NO_CHANNEL", "CONFIG.act_b of a joint that is not bidirectional"),
    (255, "NO_FIELD", "ERROR.field of a refusal that names no field"),
    (65535, "NO_PRESSURE", "TELEMETRY.pressure of a channel without a sensor"),
)

# Positions in a field tuple (the board indexes fields by these, the host by name).
F_NAME = 0
F_CODE = 1
F_COUNT = 2
F_UNIT = 3
F_SCALE = 4
F_LO = 5
F_HI = 6
F_DOC = 7

_J = N_JOINTS
_C = N_CHANNELS
_LAST_STATE = STATES[-1][0]
_PI = 3.1416  # range bound for angles, rounded outwards

_SESSION = ("session", "H", 1, "", 1, None, None, "HELLO_REPLY.session: the host's session")

_CONFIG_FIELDS = (
    _SESSION,
    ("loop_hz", "H", 1, "Hz", 1, 10, 1000, "control loop rate"),
    ("telemetry_div", "B", 1, "", 1, 1, 100, "send TELEMETRY every Nth tick while active"),
    ("kp", "f", _J, "%/rad", 1, 0.0, 100000.0, "proportional gain per joint"),
    ("kd", "f", _J, "%*s/rad", 1, 0.0, 10000.0, "derivative gain per joint"),
    ("angle_min", "h", _J, "rad", 0.0001, -_PI, _PI, "lowest allowed setpoint per joint"),
    ("angle_max", "h", _J, "rad", 0.0001, -_PI, _PI, "highest allowed setpoint per joint"),
    (
        "meas_margin",
        "h",
        _J,
        "rad",
        0.0001,
        0.0,
        _PI,
        "a valid measurement beyond [angle_min - margin, angle_max + margin] is refused; "
        "for an armed joint it is the MEAS_OUT_OF_RANGE fault",
    ),
    (
        "timeout_ms",
        "H",
        _J,
        "ms",
        1,
        20,
        5000,
        "stale measurement/setpoint timeout per joint; the board faults safe by it (a tick "
        "early); at least two ticks (1000 / loop_hz ms, rounded up)",
    ),
    ("d_filter_ms", "H", _J, "ms", 1, 0, 10000, "derivative low-pass time constant; 0 = off"),
    ("rate_limit", "f", _J, "%/s", 1, 0.0, 1000000.0, "output slew-rate limit; 0 = off"),
    ("d_on_meas", "B", _J, "", 1, 0, 1, "1: derivative on measurement instead of on error"),
    ("act_kind", "B", _J, "", 1, 0, ACTUATORS[-1][0], "actuator per joint: ACTUATORS kind"),
    ("act_a", "B", _J, "", 1, 0, _C - 1, "channel that raises the angle (inflates on u > 0)"),
    (
        "act_b",
        "B",
        _J,
        "",
        1,
        0,
        255,
        "bidirectional: channel that lowers the angle (inflates on u < 0); else NO_CHANNEL",
    ),
    ("max_duty", "H", _C, "%", 0.01, 0.0, 100.0, "per-channel pump duty limit (pressure stand-in)"),
    (
        "pressure_cap",
        "H",
        _C,
        "kPa",
        0.1,
        0.0,
        500.0,
        "vent and fault above this pressure; 0 = no cap; must be below the channel's "
        "HELLO_REPLY.pressure_full_scale",
    ),
    ("open_loop_max_ms", "H", 1, "ms", 1, 0, 60000, "longest OPEN_LOOP run accepted"),
    ("ctl_kind", "B", _J, "", 1, 0, CONTROLLERS[-1][0], "control law per joint: CONTROLLERS"),
    ("ki", "f", _J, "%/(rad*s)", 1, 0.0, 100000.0, "IMPROVED: integral gain per joint"),
    ("i_max", "H", _J, "%", 0.01, 0.0, 100.0, "IMPROVED: limit of the integral term"),
    ("e_band", "H", _J, "rad", 0.0001, 0.0, 0.1, "IMPROVED: error dead band of P and I"),
    (
        "e_max",
        "H",
        _J,
        "rad",
        0.0001,
        0.0,
        1.0,
        "IMPROVED: P, I and D see the error clipped to this (a far target, no kick); 0 = off",
    ),
    ("p_band", "H", _J, "%", 0.01, 0.0, 50.0, "IMPROVED: pressure hold band (anti-chatter)"),
    ("fill_ms", "H", _J, "ms", 1, 0, 5000, "IMPROVED: chamber fill time constant (> 0)"),
    ("vent_ms", "H", _J, "ms", 1, 0, 5000, "IMPROVED: chamber vent time constant (> 0)"),
    (
        "delay_ms",
        "H",
        _J,
        "ms",
        1,
        0,
        200,
        "IMPROVED: measurement age; feedback compares it with the setpoint that old",
    ),
)

# (type id, name, direction, fields, doc); direction "HB" host->board, "BH" board->host.
MESSAGES = (
    (
        0x01,
        "HELLO",
        "HB",
        (
            ("proto_hash", "I", 1, "", 1, None, None, "the host's protocol hash"),
            ("proto_version", "B", 1, "", 1, None, None, "the host's PROTOCOL_VERSION"),
        ),
        "Start of a session; the board answers HELLO_REPLY whatever the hash.",
    ),
    (
        0x81,
        "HELLO_REPLY",
        "BH",
        (
            ("proto_hash", "I", 1, "", 1, None, None, "the board's protocol hash"),
            ("proto_version", "B", 1, "", 1, None, None, "the board's PROTOCOL_VERSION"),
            ("hash_ok", "B", 1, "", 1, 0, 1, "1 if the HELLO's hash equals the board's"),
            ("fw_version", "B", 3, "", 1, None, None, "firmware major, minor, patch"),
            ("board_id", "B", 8, "", 1, None, None, "machine.unique_id(), zero-padded"),
            ("boot_id", "I", 1, "", 1, None, None, "random, new on every boot"),
            ("capabilities", "H", 1, "", 1, None, None, "CAPABILITIES bits"),
            ("n_joints", "B", 1, "", 1, None, None, "N_JOINTS"),
            ("n_channels", "B", 1, "", 1, None, None, "N_CHANNELS"),
            ("state", "B", 1, "", 1, 0, _LAST_STATE, "board state"),
            ("faults", "H", 1, "", 1, None, None, "sticky FAULTS bits"),
            (
                "pressure_full_scale",
                "H",
                _C,
                "kPa",
                0.1,
                None,
                None,
                "each channel's sensor full-scale reading; a pressure_cap must be below it; "
                "0 = no sensor (or its range unknown): no cap accepted",
            ),
            (
                "tick_capacity_hz",
                "H",
                1,
                "Hz",
                1,
                None,
                None,
                "the highest loop_hz this board holds, measured at boot; CONFIG refuses more; "
                "0 = not measured",
            ),
            (
                "session",
                "H",
                1,
                "",
                1,
                None,
                None,
                "a fresh random session for this HELLO, carried by every later command but "
                "PING and DISARM; 0 = none given (a hash mismatch, or a session is active: "
                "a joint armed or OPEN_LOOP running)",
            ),
            (
                "boot_faults",
                "H",
                1,
                "",
                1,
                None,
                None,
                "FAULTS bits the firmware had when this boot's reset ended it (0 after power-on)",
            ),
            ("max_timeout_ms", "H", 1, "ms", 1, None, None, "ceiling of CONFIG.timeout_ms"),
            ("loop_hz_min", "H", 1, "Hz", 1, None, None, "floor of CONFIG.loop_hz"),
            ("loop_hz_max", "H", 1, "Hz", 1, None, None, "ceiling of CONFIG.loop_hz"),
            ("max_ol_duty", "H", 1, "%", 0.01, None, None, "ceiling of OPEN_LOOP.pump"),
            ("max_ol_ms", "H", 1, "ms", 1, None, None, "ceiling of OPEN_LOOP.duration_ms"),
            ("angle_floor", "h", _J, "rad", 0.0001, None, None, "floor of CONFIG.angle_min"),
            ("angle_ceiling", "h", _J, "rad", 0.0001, None, None, "ceiling of CONFIG.angle_max"),
            ("max_margin", "h", _J, "rad", 0.0001, None, None, "ceiling of CONFIG.meas_margin"),
            ("max_cap", "H", 1, "kPa", 0.1, None, None, "ceiling of CONFIG.pressure_cap"),
        ),
        "The board's identity and protocol.",
    ),
    (
        0x02,
        "CONFIG",
        "HB",
        _CONFIG_FIELDS,
        "Everything rig-specific the board needs; allowed in IDLE, CONFIGURED and FAULT.",
    ),
    (
        0x82,
        "CONFIG_REPLY",
        "BH",
        _CONFIG_FIELDS,
        "Read-back of the CONFIG now in force (sent after every accepted CONFIG).",
    ),
    (
        0x03,
        "ARM",
        "HB",
        (_SESSION, ("joint_mask", "B", 1, "", 1, 1, (1 << _J) - 1, "bit j: joint j is controlled")),
        "CONFIGURED -> ARMED. Outputs stay safe until a fresh STREAM arrives.",
    ),
    (
        0x04,
        "DISARM",
        "HB",
        (),
        "Any state but FAULT -> CONFIGURED (or IDLE); outputs safe at once.",
    ),
    (
        0x05,
        "STREAM",
        "HB",
        (
            _SESSION,
            ("meas", "h", _J, "rad", 0.0001, -_PI, _PI, "measured joint angle"),
            (
                "valid",
                "B",
                1,
                "",
                1,
                0,
                (1 << _J) - 1,
                "bit j: meas[j] is a fresh valid measurement",
            ),
            (
                "setpoint",
                "h",
                _J,
                "rad",
                0.0001,
                -_PI,
                _PI,
                "desired joint angle; must lie in [angle_min, angle_max] (else that joint "
                "keeps its last good setpoint; the other fields still count)",
            ),
            (
                "ff",
                "h",
                _J,
                "%",
                0.01,
                -100.0,
                100.0,
                "IMPROVED: feedforward chamber pressure (signed, % of max); 0 for the PD",
            ),
            (
                "meas_age",
                "B",
                _J,
                "ms",
                1,
                None,
                None,
                "how old the sample behind meas[j] was when this STREAM was sent (from the "
                "IMU's sample time); 255 = 255 ms or more: never taken",
            ),
        ),
        "One control tick's data from the host (default 100 Hz).",
    ),
    (
        0x06,
        "PING",
        "HB",
        (("token", "I", 1, "", 1, None, None, "echoed in PONG"),),
        "Liveness and round-trip time check, any state.",
    ),
    (
        0x86,
        "PONG",
        "BH",
        (("token", "I", 1, "", 1, None, None, "the PING's token"),),
        "Answer to PING.",
    ),
    (
        0x07,
        "OPEN_LOOP",
        "HB",
        (
            _SESSION,
            ("pump", "H", _C, "%", 0.01, 0.0, 100.0, "pump duty per channel"),
            ("vent", "H", _C, "%", 0.01, 0.0, 100.0, "vent valve opening per channel"),
            (
                "duration_ms",
                "H",
                1,
                "ms",
                1,
                1,
                60000,
                "run length; must not exceed open_loop_max_ms",
            ),
        ),
        "Fixed duties for system identification; CONFIGURED -> OPEN_LOOP -> CONFIGURED.",
    ),
    (
        0x08,
        "CLEAR_FAULTS",
        "HB",
        (_SESSION, ("mask", "H", 1, "", 1, None, None, "FAULTS bits to clear")),
        "Clears STALE and INFO faults (a HARDWARE one in the mask refuses it all: "
        "NEEDS_RESET); FAULT -> CONFIGURED (or IDLE) when none remain.",
    ),
    (
        0x09,
        "REPL",
        "HB",
        (_SESSION, ("magic", "I", 1, "", 1, None, None, "must equal REPL_MAGIC")),
        "Go safe, re-enable Ctrl-C and leave the firmware for the MicroPython REPL.",
    ),
    (0x0A, "STATUS", "HB", (_SESSION,), "Ask for one TELEMETRY frame now, any state."),
    (
        0x8A,
        "ACK",
        "BH",
        (
            ("ack_type", "B", 1, "", 1, None, None, "type id of the accepted command"),
            ("ack_seq", "H", 1, "", 1, None, None, "its sequence number"),
            ("state", "B", 1, "", 1, 0, _LAST_STATE, "board state after the command"),
        ),
        "A command was accepted (ARM, DISARM, OPEN_LOOP, CLEAR_FAULTS, REPL).",
    ),
    (
        0x8B,
        "TELEMETRY",
        "BH",
        (
            (
                "last_seq",
                "H",
                1,
                "",
                1,
                None,
                None,
                "seq of the last accepted STREAM (for round-trip time)",
            ),
            ("state", "B", 1, "", 1, 0, _LAST_STATE, "board state"),
            ("faults", "H", 1, "", 1, None, None, "sticky FAULTS bits"),
            ("armed_mask", "B", 1, "", 1, None, None, "joints under control"),
            ("pump", "H", _C, "%", 0.01, 0.0, 100.0, "applied pump duty per channel"),
            ("vent", "H", _C, "%", 0.01, 0.0, 100.0, "applied vent valve opening per channel"),
            ("u", "h", _J, "%", 0.01, -100.0, 100.0, "controller output per joint"),
            ("error", "h", _J, "rad", 0.0001, None, None, "setpoint - measured, per joint"),
            ("meas_age_ms", "H", _J, "ms", 1, None, None, "age of the freshest valid measurement"),
            (
                "sp_age_ms",
                "H",
                1,
                "ms",
                1,
                None,
                None,
                "age of the freshest setpoint (the oldest over the joints)",
            ),
            (
                "pressure",
                "H",
                _C,
                "kPa",
                0.1,
                None,
                None,
                "pressure per channel; NO_PRESSURE = no sensor",
            ),
            (
                "rx_bad",
                "H",
                1,
                "",
                1,
                None,
                None,
                "frames dropped: COBS, checksum, length, type (wraps)",
            ),
            ("rx_refused", "H", 1, "", 1, None, None, "valid frames refused: range, state (wraps)"),
            (
                "overruns",
                "H",
                1,
                "",
                1,
                None,
                None,
                "ticks started late by more than half a period (wraps)",
            ),
            ("tick_us", "H", 1, "us", 1, None, None, "longest tick since the last TELEMETRY"),
        ),
        "Board state every telemetry_div ticks while ARMED/STREAMING/OPEN_LOOP, "
        "for 1 s after leaving them, and on STATUS.",
    ),
    (
        0x8C,
        "ERROR",
        "BH",
        (
            ("code", "B", 1, "", 1, None, None, "ERRORS code"),
            ("ref_type", "B", 1, "", 1, None, None, "type id of the refused frame (0 if unknown)"),
            ("ref_seq", "H", 1, "", 1, None, None, "seq of the refused frame (0 if unknown)"),
            ("field", "B", 1, "", 1, None, None, "index of the offending field; NO_FIELD = none"),
            ("element", "B", 1, "", 1, None, None, "element index within that field"),
            ("value", "f", 1, "", 1, None, None, "the offending value, in the field's unit"),
        ),
        "A frame was dropped or refused; the last good state stays in force.",
    ),
)
