"""Rig files are validated as they are read: one clear line per mistake, naming key and value."""

import copy
import dataclasses
import tomllib
from pathlib import Path

import pytest

from host.cli import main
from host.rig import DEFAULT_RIG, RigError, load_rig, parse_rig, rig_keys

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


def test_a_timeout_shorter_than_two_board_ticks_is_refused():
    data = copy.deepcopy(PAPER)
    data["control"]["loop_hz"] = 10
    data["joints"]["elbow"]["timeout_s"] = 0.15
    with pytest.raises(RigError, match=r"\[joints.elbow\] timeout_s = 0.15: shorter than two"):
        parse_rig(data)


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


# --- every key is declared once, with type, unit, range and meaning ---------------------

# The unit a key's name promises (its suffix), longest suffix first; the declaration must agree.
_NAME_UNITS = [
    ("_pct_s_per_deg", "%*s/deg"),
    ("_pct_per_deg_s", "%/(deg*s)"),
    ("_pct_per_deg", "%/deg"),
    ("_pct_per_s", "%/s"),
    ("_deg_per_min", "deg/min"),
    ("_rad_s2", "rad/s^2"),
    ("_rad_s", "rad/s"),
    ("_kpa", "kPa"),
    ("_pct", "%"),
    ("_deg", "deg"),
    ("_rad", "rad"),
    ("_hz", "Hz"),
    ("_s", "s"),
    ("_m", "m"),
]


def _table(data: dict, section: str) -> dict:
    """The TOML table of a rig_keys() section ('joints.<joint>' -> the elbow's)."""
    head, _, joint = section.partition(".")
    return data[head]["elbow"] if joint else data[head]


def _label(section: str) -> str:
    return section.replace("<joint>", "elbow")


ALL_KEYS = rig_keys()
KEY_IDS = [f"{s}.{k.name}" for s, k in ALL_KEYS]


def test_every_key_has_a_meaning_and_the_unit_its_name_promises():
    assert len(ALL_KEYS) == len(set(KEY_IDS)) > 40
    for section, spec in ALL_KEYS:
        assert spec.doc.strip() and not spec.doc.endswith("."), spec
        promised = next((u for suffix, u in _NAME_UNITS if spec.name.endswith(suffix)), "")
        assert spec.unit == promised, f"{section}.{spec.name}: unit {spec.unit!r}"
        # a number either has a range or is a string with (or without) choices
        assert (spec.lo is not None) == (spec.kind is not str), spec


def test_the_paper_rig_file_holds_exactly_the_declared_keys():
    declared = {(s, k.name) for s, k in ALL_KEYS}
    in_file = {(s, name) for s, _ in ALL_KEYS for name in _table(PAPER, s)}
    assert in_file == declared


@pytest.mark.parametrize("section, spec", ALL_KEYS, ids=KEY_IDS)
def test_each_key_refuses_a_wrong_type_and_a_missing_value_naming_itself(section, spec):
    where = f"[{_label(section)}] {spec.name}"
    data = copy.deepcopy(PAPER)
    bad = {"wrong": True}  # a table: no key of any type takes one
    _table(data, section)[spec.name] = bad
    with pytest.raises(RigError) as exc:
        parse_rig(data)
    assert str(exc.value) == f"{where} = {bad!r}: expected " + (
        "a list"
        if spec.items
        else "a string"
        if spec.kind is str
        else spec.expected().split(",")[0]
    )
    del _table(data, section)[spec.name]
    with pytest.raises(RigError) as exc:
        parse_rig(data)
    assert str(exc.value) == f"{where}: missing (expected {spec.expected()})"


RANGED = [(s, k) for s, k in ALL_KEYS if k.lo is not None]


@pytest.mark.parametrize("section, spec", RANGED, ids=[f"{s}.{k.name}" for s, k in RANGED])
def test_each_number_refuses_a_value_out_of_its_range(section, spec):
    data = copy.deepcopy(PAPER)
    over = spec.hi + 1 if spec.kind is int else spec.hi * 1.5 + 1.0
    good = _table(data, section)[spec.name]
    _table(data, section)[spec.name] = [over] * len(good) if spec.items else over
    with pytest.raises(RigError) as exc:
        parse_rig(data)
    where = f"[{_label(section)}] {spec.name}" + ("[0]" if spec.items else "")
    unit = f" {spec.unit}" if spec.unit else ""
    assert (
        str(exc.value) == f"{where} = {over!r}: out of range, allowed {spec.lo} to {spec.hi}{unit}"
    )


@pytest.mark.parametrize(
    "old, new, message",
    [
        (
            "stall_timeout_s = 0.1",
            "stall_timeout_sec = 0.1",
            "[imu] stall_timeout_sec: unknown key (= 0.1; did you mean stall_timeout_s?)",
        ),
        (
            "stall_timeout_s = 0.1",
            'stall_timeout_s = "100 ms"',
            "[imu] stall_timeout_s = '100 ms': expected a number in s",
        ),
        (
            "stall_timeout_s = 0.1",
            "stall_timeout_s = 9.0",
            "[imu] stall_timeout_s = 9.0: out of range, allowed 0.01 to 5.0 s",
        ),
        (
            "calibration_samples = 10\n",
            "",
            "[imu] calibration_samples: missing (expected an integer, 1 to 1000)",
        ),
        (
            "seed = 1\n",
            "seed = 1\nsead = 2\n",
            "[sim] sead: unknown key (= 2; did you mean seed?)",
        ),
        (
            'fusion_mode = "NDoF"',
            'fusion_mode = "ndof"',
            "[imu] fusion_mode = 'ndof': expected one of 'NDoF', 'IMUPlus'",
        ),
        (
            "channels = [0, 1]",
            "channels = [0, 1, 3]",
            "[actuators.shoulder] channels = [0, 1, 3]: expected 1 to 2 items, got 3",
        ),
    ],
)
def test_a_mistake_in_a_section_is_one_line_naming_section_key_and_value(
    tmp_path, old, new, message
):
    text = DEFAULT_RIG.read_text()
    assert text.count(old) == 1
    path = _write(tmp_path, text.replace(old, new))
    with pytest.raises(RigError) as exc:
        load_rig(path)
    assert str(exc.value) == f"{path}: {message}"


def test_sections_are_typed_frozen_dataclasses():
    rig = load_rig()
    for section in (rig.geometry, rig.control, rig.board, rig.pressure, rig.imu, rig.sim):
        assert dataclasses.is_dataclass(section)
        with pytest.raises(dataclasses.FrozenInstanceError):
            section.__setattr__(dataclasses.fields(section)[0].name, 0)
    assert isinstance(rig.imu.stall_timeout_s, float) and rig.imu.stall_timeout_s == 0.1
    assert isinstance(rig.imu.calibration_samples, int) and rig.imu.calibration_samples == 10
    assert isinstance(rig.sim.seed, int) and rig.board.pressure_cap_kpa == 0.0
    # an integer in the file is a float where a number is declared
    data = copy.deepcopy(PAPER)
    data["pressure"]["fill_time_constant_s"] = 1
    assert type(parse_rig(data).pressure.fill_time_constant_s) is float
    assert rig.actuators["shoulder"].channels == (0, 1)


def test_rig_keys_prints_the_reference_table(capsys):
    assert main(["rig-keys"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("| section | key | unit |")
    rows = out[2:]
    assert len(rows) == len(ALL_KEYS)
    assert (
        "| imu | stall_timeout_s | s | 0.01 to 5 | a sample older than this is never used |" in rows
    )


def test_a_stall_bound_above_a_joint_timeout_is_refused_naming_both():
    # the host would call a sample fresh that the board must already refuse as stale
    data = copy.deepcopy(PAPER)
    data["imu"]["stall_timeout_s"] = 0.3
    with pytest.raises(
        RigError, match=r"\[imu\] stall_timeout_s = 0.3: above \[joints.\w+\] timeout_s = 0.2"
    ):
        parse_rig(data)


def test_a_timeout_a_tick_from_the_board_going_safe_is_refused():
    data = copy.deepcopy(PAPER)
    data["joints"]["elbow"]["timeout_s"] = 0.02  # two ticks at 100 Hz: it faults at once
    with pytest.raises(RigError, match=r"timeout_s = 0.02: out of range, allowed 0.05"):
        parse_rig(data)
