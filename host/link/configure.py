"""The board's CONFIG message, built from a rig; and the check of its read-back.

Units are converted here, once, at the edge: the rig's gains are in PWM %
per degree (the paper's reading), the wire's in % per radian.

    fields = config_fields(rig)          # physical units, for protocol.codec
    check_readback(fields, reply_fields) # BoardError naming the first field that differs
"""

from __future__ import annotations

import math
from typing import Any

from host.errors import BoardError
from host.rig import Rig
from protocol import codec, table

# The rig file names a kind in lower case ("single"); the wire carries the table's code.
_KIND = {name.lower(): code for name, code in codec.ACTUATOR_KINDS.items() if code}
_DEG_PER_RAD = 180.0 / math.pi
_CONTROLLER = {"pd": codec.CONTROLLER_KINDS["PD"], "improved": codec.CONTROLLER_KINDS["IMPROVED"]}


def config_fields(rig: Rig) -> dict[str, Any]:
    """CONFIG fields (physical units) for this rig."""
    joints = rig.joint_list
    n_ch = table.N_CHANNELS
    max_duty = [0.0] * n_ch
    cap = [0.0] * n_ch
    kind, act_a, act_b = [], [], []
    for j in joints:
        a = rig.actuators[j.name]
        kind.append(_KIND[a.kind])
        act_a.append(a.channels[0])
        act_b.append(a.channels[1] if len(a.channels) > 1 else codec.NO_CHANNEL)
        for ch in a.channels:
            max_duty[ch] = a.max_duty_pct
            cap[ch] = rig.board.pressure_cap_kpa
    improved = rig.control.controller == "improved"
    gains = [rig.improved[j.name] for j in joints]
    fill_ms = int(round(rig.pressure.fill_time_constant_s * 1000))
    vent_ms = int(round(rig.pressure.vent_time_constant_s * 1000))
    if improved:
        kp = tuple(g.kp_pct_per_deg * _DEG_PER_RAD for g in gains)
        kd = tuple(g.kd_pct_s_per_deg * _DEG_PER_RAD for g in gains)
        d_filter_ms = tuple(int(round(g.filter_s * 1000)) for g in gains)
    else:
        kp = tuple(j.kp_pct_per_deg * _DEG_PER_RAD for j in joints)
        kd = tuple(j.kd_pct_s_per_deg * _DEG_PER_RAD for j in joints)
        d_filter_ms = tuple(int(round(j.derivative_filter_s * 1000)) for j in joints)
    return {
        "loop_hz": rig.control.loop_hz,
        "telemetry_div": rig.control.telemetry_divider,
        "kp": kp,
        "kd": kd,
        "angle_min": tuple(j.min_rad for j in joints),
        "angle_max": tuple(j.max_rad for j in joints),
        "meas_margin": tuple(j.measurement_margin_rad for j in joints),
        "timeout_ms": tuple(int(round(j.timeout_s * 1000)) for j in joints),
        "d_filter_ms": d_filter_ms,
        "rate_limit": tuple(0.0 if improved else j.rate_limit_pct_per_s for j in joints),
        "d_on_meas": tuple(1 if improved or j.derivative == "measurement" else 0 for j in joints),
        "act_kind": tuple(kind),
        "act_a": tuple(act_a),
        "act_b": tuple(act_b),
        "max_duty": tuple(max_duty),
        "pressure_cap": tuple(cap),
        "open_loop_max_ms": int(round(rig.control.open_loop_max_s * 1000)),
        "ctl_kind": (_CONTROLLER[rig.control.controller],) * len(joints),
        "ki": tuple(g.ki_pct_per_deg_s * _DEG_PER_RAD for g in gains),
        "i_max": tuple(g.integral_limit_pct for g in gains),
        "e_band": tuple(math.radians(g.error_band_deg) for g in gains),
        "e_max": tuple(math.radians(g.error_limit_deg) for g in gains),
        "p_band": tuple(g.pressure_band_pct for g in gains),
        "fill_ms": (fill_ms,) * len(joints),
        "vent_ms": (vent_ms,) * len(joints),
        "delay_ms": tuple(int(round(g.measurement_delay_s * 1000)) for g in gains),
    }


_BOARD_SIDE = "or raise the board's ceiling in device/board_config.py and flash it"


def check_ceilings(rig: Rig, ceilings: dict[str, Any]) -> None:
    """BoardError, one line naming the rig key and the board's ceiling, for the first rig
    value beyond what the board's HELLO_REPLY says it accepts (nothing sent yet)."""
    if not ceilings:
        return  # a board that reports none (an older firmware refuses by itself)

    def over(key: str, value: float, limit: float, unit: str, which: str) -> BoardError:
        return BoardError(
            f"{key} = {value:g}{unit} is {which} the board's {limit:g}{unit}; change it in "
            f"the rig file ({rig.path}), {_BOARD_SIDE}"
        )

    c = ceilings
    hz = rig.control.loop_hz
    if hz < c["loop_hz_min"]:
        raise over("[control] loop_hz", hz, c["loop_hz_min"], " Hz", "below the floor of")
    if hz > c["loop_hz_max"]:
        raise over("[control] loop_hz", hz, c["loop_hz_max"], " Hz", "above the ceiling of")
    ol_ms = rig.control.open_loop_max_s * 1000
    if ol_ms > c["max_ol_ms"]:
        raise over("[control] open_loop_max_s", ol_ms / 1000, c["max_ol_ms"] / 1000, " s", "above")
    for i, j in enumerate(rig.joint_list):
        where = f"[joints.{j.name}]"
        if j.timeout_s * 1000 > c["max_timeout_ms"]:
            limit = c["max_timeout_ms"] / 1000
            raise over(f"{where} timeout_s", j.timeout_s, limit, " s", "above the ceiling of")
        if j.min_rad < c["angle_floor"][i] - 1e-4:
            limit = c["angle_floor"][i]
            raise over(f"{where} min_rad", j.min_rad, limit, " rad", "below the floor of")
        if j.max_rad > c["angle_ceiling"][i] + 1e-4:
            limit = c["angle_ceiling"][i]
            raise over(f"{where} max_rad", j.max_rad, limit, " rad", "above the ceiling of")
        if j.measurement_margin_rad > c["max_margin"][i] + 1e-4:
            limit = c["max_margin"][i]
            key = f"{where} measurement_margin_rad"
            raise over(key, j.measurement_margin_rad, limit, " rad", "above the ceiling of")
    if rig.board.pressure_cap_kpa > c["max_cap"] + 1e-6:
        cap = rig.board.pressure_cap_kpa
        raise over("[board] pressure_cap_kpa", cap, c["max_cap"], " kPa", "above the ceiling of")


def wire_config(fields: dict[str, Any]) -> dict[str, Any]:
    """The same fields as the board will hold them (wire resolution), for comparison."""
    payload = codec.encode_payload("CONFIG", 0, 0, {"session": 0, **fields})
    out = codec.decode_payload(payload, raw=True).fields
    del out["session"]  # the link's, not the rig's
    return out


def check_readback(sent: dict[str, Any], reply: dict[str, Any]) -> None:
    """Raise BoardError naming the first field where the board's read-back differs."""
    want = wire_config(sent)
    for f in codec.BY_NAME["CONFIG"].fields:
        name = f.name
        if name == "session":
            continue  # the link's, not the rig's
        a, b = want[name], reply.get(name)
        if a != b:
            raise BoardError(
                f"config read-back mismatch: {name} sent {a!r}, board holds {b!r} "
                "(wire units); the board did not accept the configuration as sent"
            )
