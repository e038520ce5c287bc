"""Session and Link behaviour that needs no board: pyserial's loop:// echoes what is sent."""

from __future__ import annotations

import math

import pytest

from host.cli import main
from host.errors import UserError
from host.link.framing import Link
from host.link.session import Session
from host.rig import load_rig


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 3.2, -3.5])
def test_an_angle_the_wire_cannot_carry_is_sent_invalid_never_as_a_stand_in(bad):
    with Link("loop://") as link:
        s = Session(link, load_rig())
        s.stream((bad, 0.5), (True, True), (1.0, 0.5))
        rec = link.wait_for(lambda f: f.msg == "STREAM", 2.0)
    assert rec is not None
    f = rec.frame.fields
    assert f["valid"] == 0b10  # shoulder invalid, elbow still valid
    assert f["meas"][1] == pytest.approx(0.5)


def test_link_rejects_out_of_range_frames_from_the_board_side():
    with Link("loop://") as link:
        link.send("TELEMETRY", _telemetry(state=9), raw=True, check=False)
        link.send("PING", {"token": 3})
        assert link.wait_for(lambda f: f.msg == "PING", 2.0) is not None
        assert link.telemetry_count == 0 and link.bad_kinds.get("OUT_OF_RANGE") == 1


def test_unencodable_values_are_a_user_error():
    with Link("loop://") as link, pytest.raises(UserError, match="cannot send STREAM"):
        link.send(
            "STREAM", {"meas": (math.inf, 0.0), "valid": 3, "setpoint": (0.0, 0.0), "ff": (0, 0)}
        )


def test_capture_into_a_folder_is_one_line(tmp_path, capsys):
    data = "tests/data/metabase/"
    imu = f"replay:{data}android.csv,{data}ios_legacy.csv"
    code = main(
        [
            "run",
            "--port",
            "loop://",
            "--target",
            "P1",
            "--imu",
            imu,
            "--capture",
            str(tmp_path),
            "--open-loop-replay",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and "cannot write the capture file" in err and "Traceback" not in err


def _telemetry(state):
    return {
        "last_seq": 1,
        "state": state,
        "faults": 0,
        "armed_mask": 0,
        "pump": (0,) * 4,
        "vent": (0,) * 4,
        "u": (0, 0),
        "error": (0, 0),
        "meas_age_ms": (0, 0),
        "sp_age_ms": 0,
        "pressure": (0,) * 4,
        "rx_bad": 0,
        "rx_refused": 0,
        "overruns": 0,
        "tick_us": 0,
    }
