"""The host checks its rig against the ceilings the board reports, before any CONFIG."""

from __future__ import annotations

import copy
import tomllib

import pytest

from host.errors import BoardError
from host.link.configure import check_ceilings
from host.link.session import board_info
from host.rig import DEFAULT_RIG, parse_rig
from protocol import codec
from tests.support.firmware_harness import Bench

PAPER = tomllib.loads(DEFAULT_RIG.read_text())


def board_ceilings() -> dict:
    """What a board with the shipped board_config says in HELLO_REPLY (physical units)."""
    b = Bench(ceilings=None)
    wire = codec.encode_frame("HELLO", 1, 0, {"proto_hash": 1, "proto_version": 1})
    b.feed(wire)
    reply = [f for f in b.frames() if f.msg == "HELLO_REPLY"][-1]
    frame = codec.decode_payload(codec.encode_payload("HELLO_REPLY", 0, 0, reply.fields))
    return board_info(frame).ceilings


def test_the_paper_rig_fits_the_shipped_ceilings():
    check_ceilings(parse_rig(copy.deepcopy(PAPER)), board_ceilings())


@pytest.mark.parametrize(
    "section, key, value, message",
    [
        (
            "joints.elbow",
            "timeout_s",
            0.3,
            r"\[joints.elbow\] timeout_s = 0.3 s is above the ceiling of the board's 0.25 s",
        ),
        (
            "joints.shoulder",
            "max_rad",
            2.5,
            r"\[joints.shoulder\] max_rad = 2.5 rad is above the ceiling of the board's 1.8 rad",
        ),
        ("joints.elbow", "measurement_margin_rad", 1.0, r"measurement_margin_rad = 1 rad is above"),
        (
            "control",
            "loop_hz",
            500,
            r"\[control\] loop_hz = 500 Hz is above the ceiling of the board's 200 Hz",
        ),
        (
            "control",
            "open_loop_max_s",
            30.0,
            r"\[control\] open_loop_max_s = 30 s is above the board's 10 s",
        ),
    ],
)
def test_a_rig_key_beyond_a_ceiling_is_one_line_naming_both_sides(section, key, value, message):
    data = copy.deepcopy(PAPER)
    table = data
    for part in section.split("."):
        table = table[part]
    table[key] = value
    with pytest.raises(BoardError, match=message) as exc:
        check_ceilings(parse_rig(data), board_ceilings())
    text = str(exc.value)
    assert "\n" not in text and "rig file" in text and "device/board_config.py" in text
