"""Rig configuration: one TOML file that holds every number belonging to a rig.

Each section of the file is a frozen dataclass below, and each key is declared
once, as a field of it: its type annotation is the type the file must hold
(``float``, ``int``, ``str``, a ``Literal`` of the allowed strings, or a
``tuple`` for a list), and :func:`key` gives its unit, range and meaning. The
checker, its error messages and :func:`rig_keys` (the reference table) are
derived from those declarations, so a key cannot be checked one way and used
another. The file is validated as it is read: an unknown key, a missing key,
a wrong type or a value out of range raises :class:`RigError` naming the
section, the key, the value and what was allowed. Everything else in the host
takes its geometry, gains, limits, channel map and plant assumptions from the
:class:`Rig` this returns, by attribute.

    >>> rig = load_rig()                      # the paper's rig
    >>> rig.joints["elbow"].kp_pct_per_deg
    213.0
    >>> rig.imu.stall_timeout_s
    0.1
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from protocol import codec

# Package data, so an installed (non-editable) softwear finds it too.
DEFAULT_RIG = Path(__file__).resolve().parent / "paper-rig.toml"

JOINT_NAMES = ("shoulder", "elbow")
N_CHANNELS = 4

# Gains the wire can carry (CONFIG kp/kd are in %/rad and %*s/rad there).
_WIRE_CONFIG = {f[0]: f for f in codec.BY_NAME["CONFIG"].fields}
_KP_MAX_PCT_PER_DEG = round(_WIRE_CONFIG["kp"].hi * math.pi / 180.0, 1)
_KD_MAX_PCT_S_PER_DEG = round(_WIRE_CONFIG["kd"].hi * math.pi / 180.0, 1)


class RigError(ValueError):
    """A rig file that cannot be used; the message names the key and the value."""


def key(
    unit: str,
    doc: str,
    lo: float | None = None,
    hi: float | None = None,
    items: tuple[int, int] | None = None,
) -> Any:
    """Declare a rig-file key: its unit ("" for text), meaning, inclusive range, list length."""
    return field(metadata={"unit": unit, "doc": doc, "lo": lo, "hi": hi, "items": items})


# --- the sections, one frozen dataclass each --------------------------------


@dataclass(frozen=True)
class RigInfo:
    name: str = key("", "short name of the rig, written into every run log")
    description: str = key("", "what the rig is, for people")


@dataclass(frozen=True)
class Geometry:
    upper_arm_m: float = key("m", "shoulder-to-elbow length (paper d_se)", 0.005, 2.0)
    forearm_m: float = key("m", "elbow-to-wrist length (paper d_ew)", 0.005, 2.0)


@dataclass(frozen=True)
class Control:
    loop_hz: int = key("Hz", "board control-loop rate", 10, 1000)
    stream_hz: int = key("Hz", "host STREAM rate (measurements and setpoints)", 1, 1000)
    telemetry_divider: int = key("", "TELEMETRY every Nth control tick", 1, 100)
    open_loop_max_s: float = key("s", "longest OPEN_LOOP run the board accepts", 0.1, 60.0)
    board_silence_s: float = key(
        "s", "host declares a board silent after this long without TELEMETRY", 0.25, 10.0
    )
    controller: Literal["pd", "improved"] = key(
        "", "the board's control law: the PD of [joints.*] or the law of [improved.*]"
    )


# What runs, campaigns and reports call each [control] controller: the paper's PD, ours.
LAW_NAMES = {"pd": "paper", "improved": "improved"}


@dataclass(frozen=True)
class Joint:
    name: str
    index: int
    min_rad: float = key("rad", "lower joint limit (mechanical stop)", -math.pi, math.pi)
    max_rad: float = key("rad", "upper joint limit (mechanical stop)", -math.pi, math.pi)
    start_rad: float = key("rad", "angle at the start of a trajectory", -math.pi, math.pi)
    max_velocity_rad_s: float = key("rad/s", "trajectory velocity limit", 0.01, 100.0)
    max_acceleration_rad_s2: float = key("rad/s^2", "trajectory acceleration limit", 0.01, 1e4)
    kp_pct_per_deg: float = key("%/deg", "proportional gain", 0.0, _KP_MAX_PCT_PER_DEG)
    kd_pct_s_per_deg: float = key("%*s/deg", "derivative gain", 0.0, _KD_MAX_PCT_S_PER_DEG)
    derivative: Literal["error", "measurement"] = key(
        "", "differentiate the error (paper eq. 7) or the measurement"
    )
    derivative_filter_s: float = key(
        "s", "first-order filter time constant on the derivative; 0 = off", 0.0, 10.0
    )
    rate_limit_pct_per_s: float = key("%/s", "output slew limit; 0 = off", 0.0, 1e5)
    timeout_s: float = key("s", "stale measurement or setpoint -> safe state", 0.05, 5.0)
    measurement_margin_rad: float = key(
        "rad", "the board refuses measurements this far outside the limits", 0.0, math.pi
    )


@dataclass(frozen=True)
class ImprovedGains:
    """The IMPROVED law's gains (device/control.py); its model is [plant.*] and [pressure]."""

    joint: str
    kp_pct_per_deg: float = key("%/deg", "proportional gain on the filtered error", 0.0, 100.0)
    ki_pct_per_deg_s: float = key("%/(deg*s)", "integral gain", 0.0, 1000.0)
    kd_pct_s_per_deg: float = key("%*s/deg", "derivative gain on the filtered error", 0.0, 10.0)
    filter_s: float = key("s", "measurement low-pass time constant (P, I and D)", 0.001, 0.2)
    integral_limit_pct: float = key("%", "largest integral term", 0.0, 100.0)
    error_band_deg: float = key("deg", "error dead band of P and I", 0.0, 5.0)
    error_limit_deg: float = key(
        "deg", "P, I and D see the error clipped to this (a far target: no kick)", 0.0, 45.0
    )
    pressure_band_pct: float = key("%", "pressure hold band: no valve moves inside it", 0.0, 50.0)
    measurement_delay_s: float = key(
        "s", "age of the measurement at the board: the feedback aligns the setpoint by it", 0.0, 0.2
    )
    feedforward_lead_s: float = key(
        "s", "the host's feedforward is the pressure for the setpoint this far ahead", 0.0, 0.2
    )


@dataclass(frozen=True)
class Actuator:
    joint: str
    kind: Literal["single", "bidirectional"] = key(
        "", "single: one inflating channel, venting lowers; bidirectional: [raise, lower]"
    )
    channels: tuple[int, ...] = key(
        "", "board channels (pump i + valve i) driving the joint", 0, N_CHANNELS - 1, (1, 2)
    )
    max_duty_pct: float = key("%", "largest PWM duty the board may command", 0.0, 100.0)


@dataclass(frozen=True)
class Plant:
    joint: str
    num: tuple[float, ...] = key(
        "", "transfer-function numerator, highest power first (eq. 9)", -1e6, 1e6, (1, 3)
    )
    den: tuple[float, ...] = key(
        "", "transfer-function denominator, highest power first (eq. 9)", -1e6, 1e6, (2, 4)
    )
    input_unit: Literal["pct", "fraction"] = key("", "unit of the model input (PWM duty)")
    output_unit: Literal["deg", "rad"] = key("", "unit of the model output (angle from rest)")
    rest_rad: float = key("rad", "angle a vented joint settles at", -math.pi, math.pi)
    channel_directions: tuple[float, ...] = key(
        "", "sign of each actuator channel's effect on the angle", -1.0, 1.0, (1, 2)
    )


@dataclass(frozen=True)
class Board:
    max_pressure_kpa: float = key("kPa", "board supply pressure limit (Sec. IV-A)", 1.0, 500.0)
    pressure_cap_kpa: float = key(
        "kPa", "firmware vents above this with pressure sensors; 0 = no sensors", 0.0, 500.0
    )


@dataclass(frozen=True)
class Pressure:
    fill_time_constant_s: float = key(
        "s", "first-order fill of a channel (sim; the IMPROVED law's estimate)", 0.001, 5.0
    )
    vent_time_constant_s: float = key(
        "s", "first-order vent of a channel (sim; the IMPROVED law's estimate)", 0.001, 5.0
    )


@dataclass(frozen=True)
class Imu:
    fusion_mode: Literal["NDoF", "IMUPlus"] = key("", "MetaMotionRL sensor-fusion mode")
    upper_arm_mac: str = key("", "MAC address of the upper-arm sensor")
    forearm_mac: str = key("", "MAC address of the forearm sensor")
    calibration_pose: Literal["start", "rest"] = key(
        "", "pose held while calibrating: the plant's rest angles or start_rad"
    )
    calibration_samples: int = key("", "fresh sample pairs averaged for the calibration", 1, 1000)
    stall_timeout_s: float = key("s", "a sample older than this is never used", 0.01, 5.0)


@dataclass(frozen=True)
class Sim:
    seed: int = key("", "seed of the simulated sensors and plant noise", 0, 2**31 - 1)
    upper_arm_mounting_error_deg: float = key(
        "deg", "upper-arm sensor mounting error, about an arbitrary axis", 0.0, 90.0
    )
    forearm_mounting_error_deg: float = key(
        "deg", "forearm sensor mounting error, about an arbitrary axis", 0.0, 90.0
    )
    quaternion_noise_deg: float = key("deg", "orientation noise, std dev per axis", 0.0, 20.0)
    heading_drift_deg_per_min: float = key("deg/min", "heading drift of both sensors", 0.0, 60.0)
    packet_loss: float = key("", "probability that a sample is lost", 0.0, 0.9)
    burst_loss_probability: float = key("", "probability per sample of a loss burst", 0.0, 0.5)
    burst_length_s: float = key("s", "length of a loss burst", 0.0, 5.0)
    plant_input_noise_pct: float = key(
        "%", "disturbance noise on the plant input, std dev; 0 = off", 0.0, 50.0
    )
    plant_input_noise_time_constant_s: float = key(
        "s", "correlation time of the plant input noise", 0.001, 10.0
    )
    imu_latency_s: float = key("s", "IMU sample to its notification at the host (BLE)", 0.0, 0.5)
    link_latency_s: float = key("s", "host to board and back, each way (USB CDC)", 0.0, 0.1)
    board_tick_phase_s: float = key(
        "s", "lockstep: the board's first control tick after power-on", 0.0, 0.1
    )
    imu_phase_s: float = key("s", "lockstep: the IMUs' first sample slot after power-on", 0.0, 0.1)


# Section name in the file -> its dataclass. Per-joint sections are tables of
# one sub-table per joint ([joints.elbow]).
SECTIONS: dict[str, type] = {
    "rig": RigInfo,
    "geometry": Geometry,
    "control": Control,
    "board": Board,
    "pressure": Pressure,
    "imu": Imu,
    "sim": Sim,
}
PER_JOINT_SECTIONS: dict[str, type] = {
    "joints": Joint,
    "actuators": Actuator,
    "plant": Plant,
    "improved": ImprovedGains,
}


# --- the checker, derived from the declarations ----------------------------


@dataclass(frozen=True)
class KeySpec:
    """One declared key: what the file must hold there."""

    name: str
    kind: type  # float, int or str (for a list: the item type)
    unit: str
    doc: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] | None = None
    items: tuple[int, int] | None = None  # a list of lo..hi items

    def expected(self) -> str:
        """What is allowed, in words: 'a number in s, 0.02 to 5.0'."""
        if self.choices is not None:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        text = _TYPE_NAMES[self.kind]
        if self.items is not None:
            text = f"a list of {self.items[0]} to {self.items[1]} {_ITEM_NAMES[self.kind]}"
        if self.unit:
            text += f" in {self.unit}"
        if self.lo is not None:
            text += f", {self.lo} to {self.hi}"
        return text


_TYPE_NAMES = {float: "a number", int: "an integer", str: "a string"}
_ITEM_NAMES = {float: "numbers", int: "integers", str: "strings"}


def _spec(f: dataclasses.Field[Any], hint: Any) -> KeySpec:
    m = f.metadata
    choices = None
    items = m["items"]
    kind = hint
    if typing.get_origin(hint) is Literal:
        choices, kind = typing.get_args(hint), str
    elif typing.get_origin(hint) is tuple:
        kind = typing.get_args(hint)[0]
        if items is None:
            raise TypeError(f"{f.name}: a tuple key needs items=(min, max)")
    if kind not in _TYPE_NAMES:
        raise TypeError(f"{f.name}: rig keys are float, int, str, Literal or tuple, not {hint}")
    return KeySpec(f.name, kind, m["unit"], m["doc"], m["lo"], m["hi"], choices, items)


def section_keys(cls: type) -> dict[str, KeySpec]:
    """The file keys of a section dataclass (fields declared with :func:`key`), in order."""
    hints = typing.get_type_hints(cls)
    return {
        f.name: _spec(f, hints[f.name]) for f in dataclasses.fields(cls) if "unit" in f.metadata
    }


def rig_keys() -> list[tuple[str, KeySpec]]:
    """Every key a rig file holds, as (section, spec): the source of a reference table."""
    out = [(s, k) for s, cls in SECTIONS.items() for k in section_keys(cls).values()]
    out += [
        (f"{s}.<joint>", k)
        for s, cls in PER_JOINT_SECTIONS.items()
        for k in section_keys(cls).values()
    ]
    return out


def _check_scalar(where: str, value: Any, spec: KeySpec) -> Any:
    unit = f" {spec.unit}" if spec.unit else ""
    if spec.kind is str:
        if not isinstance(value, str):
            raise RigError(f"{where} = {value!r}: expected a string")
        if spec.choices is not None and value not in spec.choices:
            raise RigError(f"{where} = {value!r}: expected {spec.expected()}")
        return value
    number = (int, float) if spec.kind is float else int
    if isinstance(value, bool) or not isinstance(value, number):
        in_unit = f" in{unit}" if unit else ""
        raise RigError(f"{where} = {value!r}: expected {_TYPE_NAMES[spec.kind]}{in_unit}")
    if isinstance(value, float) and not math.isfinite(value):
        raise RigError(f"{where} = {value!r}: expected a finite number")
    if spec.lo is not None and spec.hi is not None and not spec.lo <= value <= spec.hi:
        raise RigError(f"{where} = {value!r}: out of range, allowed {spec.lo} to {spec.hi}{unit}")
    return float(value) if spec.kind is float else value


def _check_value(where: str, value: Any, spec: KeySpec) -> Any:
    if spec.items is None:
        return _check_scalar(where, value, spec)
    lo_len, hi_len = spec.items
    if not isinstance(value, list):
        raise RigError(f"{where} = {value!r}: expected a list")
    if not lo_len <= len(value) <= hi_len:
        raise RigError(
            f"{where} = {value!r}: expected {lo_len} to {hi_len} items, got {len(value)}"
        )
    item = dataclasses.replace(spec, items=None)
    return tuple(_check_scalar(f"{where}[{i}]", v, item) for i, v in enumerate(value))


def _check_table(prefix: str, table: Any, cls: type, **extra: Any) -> Any:
    """Check one table against its dataclass and build it (``extra``: non-file fields)."""
    if not isinstance(table, dict):
        raise RigError(f"[{prefix}]: expected a table, got {table!r}")
    specs = section_keys(cls)
    for name, value in table.items():
        if name not in specs:
            close = difflib.get_close_matches(name, specs, n=1)
            hint = f"did you mean {close[0]}?" if close else "known keys: " + ", ".join(specs)
            raise RigError(f"[{prefix}] {name}: unknown key (= {value!r}; {hint})")
    for name, spec in specs.items():
        if name not in table:
            raise RigError(f"[{prefix}] {name}: missing (expected {spec.expected()})")
    values = {n: _check_value(f"[{prefix}] {n}", table[n], s) for n, s in specs.items()}
    return cls(**extra, **values)


# --- the validated rig ----------------------------------------------------


@dataclass(frozen=True)
class Rig:
    name: str
    description: str
    path: str
    geometry: Geometry
    control: Control
    joints: dict[str, Joint]
    actuators: dict[str, Actuator]
    plant: dict[str, Plant]
    improved: dict[str, ImprovedGains]
    board: Board
    pressure: Pressure
    imu: Imu
    sim: Sim
    raw: dict[str, Any]

    @property
    def joint_list(self) -> list[Joint]:
        """Joints in wire order (index 0 first)."""
        return sorted(self.joints.values(), key=lambda j: j.index)

    def start_pose(self) -> tuple[float, float]:
        return tuple(j.start_rad for j in self.joint_list)  # type: ignore[return-value]


def _per_joint(data: dict[str, Any], section: str, cls: type, **extra: Any) -> dict[str, Any]:
    tables = data.get(section)
    if not isinstance(tables, dict):
        raise RigError(f"[{section}]: missing section")
    for name in tables:
        if name not in JOINT_NAMES:
            raise RigError(f"[{section}.{name}]: unknown joint (known: {', '.join(JOINT_NAMES)})")
    out = {}
    for index, name in enumerate(JOINT_NAMES):
        if name not in tables:
            raise RigError(f"[{section}.{name}]: missing")
        ids = {"name": name, "index": index} if cls is Joint else {"joint": name}
        out[name] = _check_table(f"{section}.{name}", tables[name], cls, **ids)
    return out


def parse_rig(data: dict[str, Any], path: str = "<memory>") -> Rig:
    """Validate a parsed TOML document and build a :class:`Rig`."""
    known = [*SECTIONS, *PER_JOINT_SECTIONS]
    for section in data:
        if section not in known:
            raise RigError(f"[{section}]: unknown section (known: {', '.join(sorted(known))})")
    fixed: dict[str, Any] = {}
    for section, cls in SECTIONS.items():
        if section not in data:
            raise RigError(f"[{section}]: missing section")
        fixed[section] = _check_table(section, data[section], cls)
    joints: dict[str, Joint] = _per_joint(data, "joints", Joint)
    actuators: dict[str, Actuator] = _per_joint(data, "actuators", Actuator)
    plants: dict[str, Plant] = _per_joint(data, "plant", Plant)
    improved: dict[str, ImprovedGains] = _per_joint(data, "improved", ImprovedGains)

    # Checks across keys; each names the key it blames and the values involved.
    for name, j in joints.items():
        if not j.min_rad < j.max_rad:
            raise RigError(
                f"[joints.{name}] min_rad = {j.min_rad}: must be below max_rad = {j.max_rad}"
            )
        if not j.min_rad <= j.start_rad <= j.max_rad:
            raise RigError(
                f"[joints.{name}] start_rad = {j.start_rad}: outside [{j.min_rad}, {j.max_rad}]"
            )
    used: dict[int, str] = {}
    for name, a in actuators.items():
        need = 2 if a.kind == "bidirectional" else 1
        if len(a.channels) != need:
            raise RigError(
                f"[actuators.{name}] channels = {list(a.channels)}: a {a.kind} actuator "
                f"takes {need} channel(s)"
            )
        for ch in a.channels:
            if ch in used:
                raise RigError(
                    f"[actuators.{name}] channels: channel {ch} is already used by {used[ch]}"
                )
            used[ch] = name
    for name, p in plants.items():
        if p.den[0] == 0:
            raise RigError(f"[plant.{name}] den = {list(p.den)}: leading coefficient must not be 0")
        n_ch = len(actuators[name].channels)
        if len(p.channel_directions) != n_ch:
            raise RigError(
                f"[plant.{name}] channel_directions = {list(p.channel_directions)}: expected "
                f"{n_ch} value(s), one per actuator channel"
            )

    control: Control = fixed["control"]
    for joint in joints.values():
        # two STREAMs per timeout at least, or one late frame faults the board
        if 2.0 / control.stream_hz > joint.timeout_s:
            need_hz = math.ceil(2.0 / joint.timeout_s)
            raise RigError(
                f"[control] stream_hz = {control.stream_hz}: too slow for "
                f"[joints.{joint.name}] timeout_s = {joint.timeout_s:g}, which needs at least "
                f"{need_hz} Hz (two frames per timeout)"
            )
        # the board goes safe a tick before the timeout, so it needs two ticks at least
        if math.ceil(1000.0 / control.loop_hz) * 2 > round(joint.timeout_s * 1000):
            raise RigError(
                f"[joints.{joint.name}] timeout_s = {joint.timeout_s:g}: shorter than two "
                f"board ticks at [control] loop_hz = {control.loop_hz}"
            )
    imu = fixed["imu"]
    shortest = min(joints.values(), key=lambda j: j.timeout_s)
    if imu.stall_timeout_s > shortest.timeout_s:
        # a sample the host still calls fresh would be older than the board allows
        raise RigError(
            f"[imu] stall_timeout_s = {imu.stall_timeout_s:g}: above [joints.{shortest.name}] "
            f"timeout_s = {shortest.timeout_s:g}; make it at most {shortest.timeout_s:g}"
        )
    tel_period = control.telemetry_divider / control.loop_hz
    if 2.0 * tel_period > control.board_silence_s:
        raise RigError(
            f"[control] telemetry_divider = {control.telemetry_divider}: TELEMETRY every "
            f"{tel_period:g} s at loop_hz = {control.loop_hz}, too rare for board_silence_s = "
            f"{control.board_silence_s:g} (at most {control.board_silence_s / 2:g} s)"
        )
    board: Board = fixed["board"]
    if board.pressure_cap_kpa > board.max_pressure_kpa:
        raise RigError(
            f"[board] pressure_cap_kpa = {board.pressure_cap_kpa}: above "
            f"max_pressure_kpa = {board.max_pressure_kpa}"
        )
    info: RigInfo = fixed["rig"]
    return Rig(
        name=info.name,
        description=info.description,
        path=path,
        geometry=fixed["geometry"],
        control=control,
        joints=joints,
        actuators=actuators,
        plant=plants,
        improved=improved,
        board=board,
        pressure=fixed["pressure"],
        imu=fixed["imu"],
        sim=fixed["sim"],
        raw=data,
    )


def load_rig(path: str | Path | None = None) -> Rig:
    """Read and validate a rig file (default: the paper's rig)."""
    p = Path(path) if path is not None else DEFAULT_RIG
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise RigError(f"{p}: cannot read rig file ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise RigError(f"{p}: not a UTF-8 text file (byte {exc.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RigError(f"{p}: not valid TOML ({exc})") from None
    try:
        return parse_rig(data, str(p))
    except RigError as exc:
        raise RigError(f"{p}: {exc}") from None


def reachable_ranges(rig: Rig) -> dict[str, tuple[float, float]]:
    """Per joint, the angles (rad) its model reaches in steady state at full duty.

    The plant's DC gain times the actuator's ``max_duty_pct``, both ways for
    each channel direction, around the rest angle, within the joint's stops.
    On the paper rig the elbow reaches 43.7 deg (16.11/36.88 x 100 %).
    """
    out: dict[str, tuple[float, float]] = {}
    for name in JOINT_NAMES:
        plant, act, joint = rig.plant[name], rig.actuators[name], rig.joints[name]
        dc = plant.num[-1] / plant.den[-1]
        full = 1.0 if plant.input_unit == "fraction" else 100.0
        span = dc * full * act.max_duty_pct / 100.0
        if plant.output_unit == "deg":
            span = math.radians(span)
        ups = sum(d for d in plant.channel_directions if d > 0)
        downs = sum(d for d in plant.channel_directions if d < 0)
        lo = plant.rest_rad + min(downs * span, 0.0) if span >= 0 else plant.rest_rad + ups * span
        hi = plant.rest_rad + max(ups * span, 0.0) if span >= 0 else plant.rest_rad + downs * span
        out[name] = (max(joint.min_rad, lo), min(joint.max_rad, hi))
    return out
