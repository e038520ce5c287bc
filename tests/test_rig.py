"""Rig files are validated as they are read: one clear line per mistake, naming key and value."""

import copy
import tomllib
from pathlib import Path

import pytest

from host.cli import main
from host.rig import DEFAULT_RIG, RigError, load_rig, parse_rig

PAPER = tomllib.loads(DEFAULT_RIG.read_text())


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "rig.toml"
    p.write_text(text)
    return p


def test_paper_rig_holds_the_paper_numbers():
    rig = load_rig()
    assert rig.geometry.upper_arm_m == rig.geometry.forearm_m == 0.070
    assert (rig.joints["shoulder"].kp_pct_per_deg, rig.joints["shoulder"].kd_pct_s_per_deg) == (
        211,
        15,
    )
    assert (rig.joints["elbow"].kp_pct_per_deg, rig.joints["elbow"].kd_pct_s_per_deg) == (213, 27)
    assert rig.plant["shoulder"].den == (1.0, 15.57, 101.10)
    assert rig.plant["elbow"].num == (16.11,)
    assert rig.board.max_pressure_kpa == 50.0


@pytest.mark.parametrize(
    "old, new, message",
    [
        (
            "kp_pct_per_deg = 211.0",
            "kp_pct_per_dge = 211.0",
            "[joints.shoulder] kp_pct_per_dge: unknown key",
        ),
        (
            "upper_arm_m = 0.070",
            'upper_arm_m = "70 mm"',
            "[geometry] upper_arm_m = '70 mm': expected a number",
        ),
        (
            "kd_pct_s_per_deg = 27.0",
            "kd_pct_s_per_deg = 2700.0",
            "[joints.elbow] kd_pct_s_per_deg = 2700.0: out of range, allowed 0.0 to 174.5",
        ),
        ("loop_hz = 100", "loop_hz = 100.5", "[control] loop_hz = 100.5: expected an integer"),
        (
            'kind = "single"',
            'kind = "singel"',
            "[actuators.elbow] kind = 'singel': expected one of 'single', 'bidirectional'",
        ),
        (
            "channels = [2]",
            "channels = [1]",
            "[actuators.elbow] channels: channel 1 is already used by shoulder",
        ),
        (
            "stream_hz = 100",
            "stream_hz = 5",
            "[control] stream_hz = 5: too slow for [joints.shoulder] timeout_s = 0.2, "
            "which needs at least 10 Hz",
        ),
        (
            "telemetry_divider = 1",
            "telemetry_divider = 50",
            "[control] telemetry_divider = 50: TELEMETRY every 0.5 s at loop_hz = 100, too rare "
            "for board_silence_s = 0.5 (at most 0.25 s)",
        ),
    ],
)
def test_one_clear_line_per_mistake(tmp_path, capsys, old, new, message):
    text = DEFAULT_RIG.read_text()
    assert old in text
    path = _write(tmp_path, text.replace(old, new, 1))
    with pytest.raises(RigError) as exc:
        load_rig(path)
    assert message in str(exc.value) and str(path) in str(exc.value)
    # through the command line: one line on stderr, no traceback, non-zero exit
    code = main(["trajectory", "P5", "--rig", str(path)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and message in err and "Traceback" not in err


def test_missing_section_and_key_are_named():
    data = copy.deepcopy(PAPER)
    del data["pressure"]
    with pytest.raises(RigError, match=r"\[pressure\]: missing section"):
        parse_rig(data)
    data = copy.deepcopy(PAPER)
    del data["joints"]["elbow"]["timeout_s"]
    with pytest.raises(RigError, match=r"\[joints.elbow\] timeout_s: missing"):
        parse_rig(data)


def test_inconsistent_limits_are_refused():
    data = copy.deepcopy(PAPER)
    data["joints"]["elbow"]["min_rad"] = 1.0
    data["joints"]["elbow"]["max_rad"] = 0.5
    with pytest.raises(RigError, match="min_rad = 1.0: must be below max_rad = 0.5"):
        parse_rig(data)


def test_nan_and_bad_toml(tmp_path):
    text = DEFAULT_RIG.read_text().replace("timeout_s = 0.2  ", "timeout_s = nan  ", 1)
    with pytest.raises(RigError, match="expected a finite number"):
        load_rig(_write(tmp_path, text))
    with pytest.raises(RigError, match="not valid TOML"):
        load_rig(_write(tmp_path, "[rig\nname = 1"))
    with pytest.raises(RigError, match="cannot read rig file"):
        load_rig(tmp_path / "missing.toml")
