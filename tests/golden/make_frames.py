"""Regenerate tests/golden/frames.json (run only when the table changes on purpose).

    python tests/golden/make_frames.py

The vectors pin the wire: a codec change that alters any byte fails
tests/protocol/test_codec.py until this file is regenerated and the diff reviewed.
"""

import json
from pathlib import Path

from protocol import codec, spec

# Raw (wire-unit) field values for one frame of every message type.
SAMPLES = {
    "HELLO": {"proto_hash": 0x12345678, "proto_version": 1},
    "HELLO_REPLY": {
        "proto_hash": 0x9ABCDEF0,
        "proto_version": 1,
        "hash_ok": 1,
        "fw_version": (0, 1, 0),
        "board_id": (0xE6, 0x61, 0x41, 0x04, 0x03, 0x2B, 0x6C, 0x2A),
        "boot_id": 0x0BADCAFE,
        "capabilities": 0x000D,
        "n_joints": 2,
        "n_channels": 4,
        "state": 0,
        "faults": 0x0010,
        "pressure_full_scale": (654, 654, 0, 0),
        "tick_capacity_hz": 1150,
        "session": 0xA5C3,
        "boot_faults": 0x0004,
        "max_timeout_ms": 250,
        "loop_hz_min": 10,
        "loop_hz_max": 200,
        "max_ol_duty": 8000,
        "max_ol_ms": 10000,
        "angle_floor": (-2000, -2000),
        "angle_ceiling": (18000, 18000),
        "max_margin": (4000, 4000),
        "max_cap": 500,
    },
    "CONFIG": {
        "session": 0xA5C3,
        "loop_hz": 100,
        "telemetry_div": 1,
        "kp": (12089.35, 12203.94),
        "kd": (859.44, 1546.99),
        "angle_min": (0, 0),
        "angle_max": (15708, 15708),
        "meas_margin": (3491, 3491),
        "timeout_ms": (200, 200),
        "d_filter_ms": (0, 20),
        "rate_limit": (0.0, 5000.0),
        "d_on_meas": (0, 1),
        "act_kind": (2, 1),
        "act_a": (0, 2),
        "act_b": (1, 255),
        "max_duty": (10000, 10000, 10000, 0),
        "pressure_cap": (0, 0, 0, 0),
        "open_loop_max_ms": 10000,
        "ctl_kind": (1, 0),
        "ki": (229.18, 0.0),
        "i_max": (3000, 0),
        "e_band": (35, 0),
        "e_max": (873, 0),
        "p_band": (200, 0),
        "fill_ms": (50, 50),
        "vent_ms": (50, 50),
        "delay_ms": (20, 0),
    },
    "ARM": {"session": 0xA5C3, "joint_mask": 3},
    "DISARM": {},
    "STREAM": dict(spec.EXAMPLE_FIELDS),  # protocol/README.md's worked example
    "PING": {"token": 0xDEADBEEF},
    "PONG": {"token": 0xDEADBEEF},
    "OPEN_LOOP": {
        "session": 0xA5C3,
        "pump": (5000, 0, 0, 0),
        "vent": (0, 10000, 0, 0),
        "duration_ms": 2000,
    },
    "CLEAR_FAULTS": {"session": 0xA5C3, "mask": 0xFFFF},
    "REPL": {"session": 0xA5C3, "magic": 0x4C504552},
    "STATUS": {"session": 0xA5C3},
    "ACK": {"ack_type": 3, "ack_seq": 41, "state": 2},
    "TELEMETRY": {
        "last_seq": 65535,
        "state": 3,
        "faults": 0,
        "armed_mask": 3,
        "pump": (10000, 0, 2500, 0),
        "vent": (0, 10000, 0, 10000),
        "u": (10000, -2500),
        "error": (-12, 300),
        "meas_age_ms": (9, 12),
        "sp_age_ms": 7,
        "pressure": (65535, 65535, 65535, 65535),
        "rx_bad": 3,
        "rx_refused": 1,
        "overruns": 0,
        "tick_us": 812,
    },
    "CONFIG_REPLY": None,  # same fields as CONFIG
    "ERROR": {"code": 8, "ref_type": 5, "ref_seq": 77, "field": 2, "element": 1, "value": 1.75},
}
SAMPLES["CONFIG_REPLY"] = SAMPLES["CONFIG"]


def build():
    vectors = []
    for i, (name, fields) in enumerate(SAMPLES.items()):
        seq, t_ms = 100 + i, 0x3FFFFFF0 + i  # near the 2**30 tick wrap
        wire = codec.encode_frame(name, seq, t_ms, fields, raw=True)
        vectors.append(
            {
                "msg": name,
                "direction": codec.BY_NAME[name].direction,
                "seq": seq,
                "t_ms": t_ms,
                "fields": {k: list(v) if isinstance(v, tuple) else v for k, v in fields.items()},
                "wire_hex": wire.hex(),
            }
        )
    return {"protocol_hash": "0x%08x" % codec.protocol_hash(), "frames": vectors}


if __name__ == "__main__":
    path = Path(__file__).with_name("frames.json")
    path.write_text(json.dumps(build(), indent=1) + "\n")
    print("wrote", path)
