"""Rig configuration: one TOML file that holds every number belonging to a rig.

The file is validated as it is read: an unknown key, a wrong type or a value
out of range raises :class:`RigError` naming the key, the value and what was
allowed. Everything else in the host takes its geometry, gains, limits,
channel map and plant assumptions from the :class:`Rig` this returns.

    >>> rig = load_rig()                      # the paper's rig
    >>> rig.joints["elbow"].kp_pct_per_deg
    213.0
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from protocol import codec

DEFAULT_RIG = Path(__file__).resolve().parent.parent / "config" / "paper-rig.toml"

JOINT_NAMES = ("shoulder", "elbow")
N_CHANNELS = 4


class RigError(ValueError):
    """A rig file that cannot be used; the message names the key and the value."""


# --- schema ---------------------------------------------------------------
# Each key: (type, lo, hi) for numbers, (str, choices) for strings,
# (list, item-type, min-len, max-len, lo, hi) for lists. Ranges are inclusive.
_NUM = (int, float)
_FIXED_SCHEMA: dict[str, dict[str, tuple[Any, ...]]] = {
    "rig": {"name": (str, None), "description": (str, None)},
    "geometry": {
        "upper_arm_m": (_NUM, 0.005, 2.0),
        "forearm_m": (_NUM, 0.005, 2.0),
    },
    "control": {
        "loop_hz": (int, 10, 1000),
        "stream_hz": (int, 1, 1000),
        "telemetry_divider": (int, 1, 100),
        "open_loop_max_s": (_NUM, 0.1, 60.0),
        "board_silence_s": (_NUM, 0.25, 10.0),
    },
    "board": {
        "max_pressure_kpa": (_NUM, 1.0, 500.0),
        "pressure_cap_kpa": (_NUM, 0.0, 500.0),
    },
    "pressure": {
        "fill_time_constant_s": (_NUM, 0.001, 10.0),
        "vent_time_constant_s": (_NUM, 0.001, 10.0),
    },
    "imu": {
        "fusion_mode": (str, ("NDoF", "IMUPlus")),
        "upper_arm_mac": (str, None),
        "forearm_mac": (str, None),
        "calibration_pose": (str, ("start", "rest")),
        "calibration_samples": (int, 1, 1000),
        "stall_timeout_s": (_NUM, 0.01, 5.0),
    },
    "sim": {
        "seed": (int, 0, 2**31 - 1),
        "upper_arm_mounting_error_deg": (_NUM, 0.0, 90.0),
        "forearm_mounting_error_deg": (_NUM, 0.0, 90.0),
        "quaternion_noise_deg": (_NUM, 0.0, 20.0),
        "heading_drift_deg_per_min": (_NUM, 0.0, 60.0),
        "packet_loss": (_NUM, 0.0, 0.9),
        "burst_loss_probability": (_NUM, 0.0, 0.5),
        "burst_length_s": (_NUM, 0.0, 5.0),
        "plant_input_noise_pct": (_NUM, 0.0, 50.0),
        "plant_input_noise_time_constant_s": (_NUM, 0.001, 10.0),
    },
}
# Gains the wire can carry (CONFIG kp/kd are in %/rad and %*s/rad there).
_WIRE_CONFIG = {f[0]: f for f in codec.BY_NAME["CONFIG"].fields}
_KP_MAX_PCT_PER_DEG = _WIRE_CONFIG["kp"][6] * math.pi / 180.0
_KD_MAX_PCT_S_PER_DEG = _WIRE_CONFIG["kd"][6] * math.pi / 180.0

_JOINT_SCHEMA: dict[str, tuple[Any, ...]] = {
    "min_rad": (_NUM, -math.pi, math.pi),
    "max_rad": (_NUM, -math.pi, math.pi),
    "start_rad": (_NUM, -math.pi, math.pi),
    "max_velocity_rad_s": (_NUM, 0.01, 100.0),
    "max_acceleration_rad_s2": (_NUM, 0.01, 10000.0),
    "kp_pct_per_deg": (_NUM, 0.0, round(_KP_MAX_PCT_PER_DEG, 1)),
    "kd_pct_s_per_deg": (_NUM, 0.0, round(_KD_MAX_PCT_S_PER_DEG, 1)),
    "derivative": (str, ("error", "measurement")),
    "derivative_filter_s": (_NUM, 0.0, 10.0),
    "rate_limit_pct_per_s": (_NUM, 0.0, 100000.0),
    "timeout_s": (_NUM, 0.02, 5.0),
    "measurement_margin_rad": (_NUM, 0.0, math.pi),
}
_ACTUATOR_SCHEMA: dict[str, tuple[Any, ...]] = {
    "kind": (str, ("single", "bidirectional")),
    "channels": (list, int, 1, 2, 0, N_CHANNELS - 1),
    "max_duty_pct": (_NUM, 0.0, 100.0),
}
_PLANT_SCHEMA: dict[str, tuple[Any, ...]] = {
    "num": (list, _NUM, 1, 3, -1e6, 1e6),
    "den": (list, _NUM, 2, 4, -1e6, 1e6),
    "input_unit": (str, ("pct", "fraction")),
    "output_unit": (str, ("deg", "rad")),
    "rest_rad": (_NUM, -math.pi, math.pi),
    "channel_directions": (list, _NUM, 1, 2, -1.0, 1.0),
}
_PER_JOINT = {"joints": _JOINT_SCHEMA, "actuators": _ACTUATOR_SCHEMA, "plant": _PLANT_SCHEMA}


def _type_name(t: Any) -> str:
    if t is _NUM:
        return "a number"
    return {int: "an integer", str: "a string", list: "a list", bool: "true/false"}[t]


def _check_value(key: str, value: Any, spec: tuple[Any, ...]) -> Any:
    kind = spec[0]
    if kind is str:
        if not isinstance(value, str):
            raise RigError(f"{key} = {value!r}: expected {_type_name(str)}")
        if spec[1] is not None and value not in spec[1]:
            allowed = ", ".join(repr(c) for c in spec[1])
            raise RigError(f"{key} = {value!r}: expected one of {allowed}")
        return value
    if kind is list:
        _, item, lo_len, hi_len, lo, hi = spec
        if not isinstance(value, list):
            raise RigError(f"{key} = {value!r}: expected {_type_name(list)}")
        if not lo_len <= len(value) <= hi_len:
            raise RigError(
                f"{key} = {value!r}: expected {lo_len} to {hi_len} items, got {len(value)}"
            )
        return [_check_value(f"{key}[{i}]", v, (item, lo, hi)) for i, v in enumerate(value)]
    lo, hi = spec[1], spec[2]
    if isinstance(value, bool) or not isinstance(value, kind):
        raise RigError(f"{key} = {value!r}: expected {_type_name(kind)}")
    if isinstance(value, float) and not math.isfinite(value):
        raise RigError(f"{key} = {value!r}: expected a finite number")
    if not lo <= value <= hi:
        raise RigError(f"{key} = {value!r}: out of range, allowed {lo} to {hi}")
    return float(value) if kind is _NUM else value


def _check_table(prefix: str, table: Any, schema: dict[str, tuple[Any, ...]]) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise RigError(f"[{prefix}]: expected a table, got {table!r}")
    for key in table:
        if key not in schema:
            known = ", ".join(sorted(schema))
            raise RigError(f"[{prefix}] {key}: unknown key (known keys: {known})")
    for key in schema:
        if key not in table:
            raise RigError(f"[{prefix}] {key}: missing")
    return {k: _check_value(f"[{prefix}] {k}", table[k], schema[k]) for k in schema}


# --- the validated rig ----------------------------------------------------


@dataclass(frozen=True)
class Geometry:
    upper_arm_m: float
    forearm_m: float


@dataclass(frozen=True)
class Joint:
    name: str
    index: int
    min_rad: float
    max_rad: float
    start_rad: float
    max_velocity_rad_s: float
    max_acceleration_rad_s2: float
    kp_pct_per_deg: float
    kd_pct_s_per_deg: float
    derivative: str
    derivative_filter_s: float
    rate_limit_pct_per_s: float
    timeout_s: float
    measurement_margin_rad: float


@dataclass(frozen=True)
class Actuator:
    joint: str
    kind: str
    channels: tuple[int, ...]
    max_duty_pct: float


@dataclass(frozen=True)
class Plant:
    joint: str
    num: tuple[float, ...]
    den: tuple[float, ...]
    input_unit: str
    output_unit: str
    rest_rad: float
    channel_directions: tuple[float, ...]


@dataclass(frozen=True)
class Control:
    loop_hz: int
    stream_hz: int
    telemetry_divider: int
    open_loop_max_s: float
    board_silence_s: float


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
    board: dict[str, float]
    pressure: dict[str, float]
    imu: dict[str, Any]
    sim: dict[str, Any]
    raw: dict[str, Any]

    @property
    def joint_list(self) -> list[Joint]:
        """Joints in wire order (index 0 first)."""
        return sorted(self.joints.values(), key=lambda j: j.index)

    def start_pose(self) -> tuple[float, float]:
        return tuple(j.start_rad for j in self.joint_list)  # type: ignore[return-value]


def parse_rig(data: dict[str, Any], path: str = "<memory>") -> Rig:
    """Validate a parsed TOML document and build a :class:`Rig`."""
    known = set(_FIXED_SCHEMA) | set(_PER_JOINT)
    for section in data:
        if section not in known:
            raise RigError(f"[{section}]: unknown section (known: {', '.join(sorted(known))})")
    fixed = {}
    for section, schema in _FIXED_SCHEMA.items():
        if section not in data:
            raise RigError(f"[{section}]: missing section")
        fixed[section] = _check_table(section, data[section], schema)
    per_joint: dict[str, dict[str, dict[str, Any]]] = {}
    for section, schema in _PER_JOINT.items():
        tables = data.get(section)
        if not isinstance(tables, dict):
            raise RigError(f"[{section}]: missing section")
        for name in tables:
            if name not in JOINT_NAMES:
                raise RigError(
                    f"[{section}.{name}]: unknown joint (known: {', '.join(JOINT_NAMES)})"
                )
        per_joint[section] = {}
        for name in JOINT_NAMES:
            if name not in tables:
                raise RigError(f"[{section}.{name}]: missing")
            per_joint[section][name] = _check_table(f"{section}.{name}", tables[name], schema)

    joints = {}
    for index, name in enumerate(JOINT_NAMES):
        j = per_joint["joints"][name]
        if not j["min_rad"] < j["max_rad"]:
            raise RigError(
                f"[joints.{name}] min_rad = {j['min_rad']}: must be below max_rad = {j['max_rad']}"
            )
        if not j["min_rad"] <= j["start_rad"] <= j["max_rad"]:
            raise RigError(
                f"[joints.{name}] start_rad = {j['start_rad']}: outside "
                f"[{j['min_rad']}, {j['max_rad']}]"
            )
        joints[name] = Joint(name=name, index=index, **j)

    actuators = {}
    used: dict[int, str] = {}
    for name in JOINT_NAMES:
        a = per_joint["actuators"][name]
        need = 2 if a["kind"] == "bidirectional" else 1
        if len(a["channels"]) != need:
            raise RigError(
                f"[actuators.{name}] channels = {a['channels']}: a {a['kind']} actuator "
                f"takes {need} channel(s)"
            )
        for ch in a["channels"]:
            if ch in used:
                raise RigError(
                    f"[actuators.{name}] channels: channel {ch} is already used by {used[ch]}"
                )
            used[ch] = name
        actuators[name] = Actuator(
            joint=name,
            kind=a["kind"],
            channels=tuple(a["channels"]),
            max_duty_pct=a["max_duty_pct"],
        )

    plants = {}
    for name in JOINT_NAMES:
        p = per_joint["plant"][name]
        if p["den"][0] == 0:
            raise RigError(f"[plant.{name}] den = {p['den']}: leading coefficient must not be 0")
        n_ch = len(actuators[name].channels)
        if len(p["channel_directions"]) != n_ch:
            raise RigError(
                f"[plant.{name}] channel_directions = {p['channel_directions']}: expected "
                f"{n_ch} value(s), one per actuator channel"
            )
        plants[name] = Plant(
            joint=name,
            num=tuple(p["num"]),
            den=tuple(p["den"]),
            input_unit=p["input_unit"],
            output_unit=p["output_unit"],
            rest_rad=p["rest_rad"],
            channel_directions=tuple(p["channel_directions"]),
        )

    control = fixed["control"]
    for joint in joints.values():
        # two STREAMs per timeout at least, or one late frame faults the board
        if 2.0 / control["stream_hz"] > joint.timeout_s:
            need_hz = math.ceil(2.0 / joint.timeout_s)
            raise RigError(
                f"[control] stream_hz = {control['stream_hz']}: too slow for "
                f"[joints.{joint.name}] timeout_s = {joint.timeout_s:g}, which needs at least "
                f"{need_hz} Hz (two frames per timeout)"
            )
    tel_period = control["telemetry_divider"] / control["loop_hz"]
    if 2.0 * tel_period > control["board_silence_s"]:
        raise RigError(
            f"[control] telemetry_divider = {control['telemetry_divider']}: TELEMETRY every "
            f"{tel_period:g} s at loop_hz = {control['loop_hz']}, too rare for board_silence_s = "
            f"{control['board_silence_s']:g} (at most {control['board_silence_s'] / 2:g} s)"
        )
    if fixed["board"]["pressure_cap_kpa"] > fixed["board"]["max_pressure_kpa"]:
        raise RigError(
            f"[board] pressure_cap_kpa = {fixed['board']['pressure_cap_kpa']}: above "
            f"max_pressure_kpa = {fixed['board']['max_pressure_kpa']}"
        )
    return Rig(
        name=fixed["rig"]["name"],
        description=fixed["rig"]["description"],
        path=path,
        geometry=Geometry(**fixed["geometry"]),
        control=Control(**fixed["control"]),
        joints=joints,
        actuators=actuators,
        plant=plants,
        board=fixed["board"],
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
