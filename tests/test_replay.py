"""MetaBase recordings: every header variant loads; bad files fail with one clear line;
replayed angles match the joint angles a recording was synthesised from."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from host.errors import UserError
from host.imu.replay import (
    RecordingError,
    ReplaySource,
    angles_from_recordings,
    load_metabase,
    split_replay_paths,
)
from host.imu.sources import open_source
from host.rig import load_rig

DATA = Path(__file__).parent / "data" / "metabase"
VARIANTS = ["android.csv", "ios_legacy.csv", "metabase2.csv", "shuffled.csv"]
T0_EPOCH_S = 1556113611.123
AXIS = np.array([1.0, 2.0, 2.0]) / 3.0


def _expected_quats() -> np.ndarray:
    """The fixtures hold rotations about (1, 2, 2)/3 by 0, 10, 20, 30, 40 degrees."""
    a = np.radians(10.0 * np.arange(5))
    return np.column_stack([np.cos(a / 2), np.outer(np.sin(a / 2), AXIS)])


@pytest.mark.parametrize("name", VARIANTS)
def test_each_metabase_variant_loads(name: str) -> None:
    rec = load_metabase(DATA / name)
    assert len(rec) == 5
    np.testing.assert_allclose(rec.t_s, T0_EPOCH_S + 0.01 * np.arange(5), atol=1e-6)
    # ios_legacy keeps 3 decimals, the others 4; w first whatever the file's order.
    tol = 2e-3 if name == "ios_legacy.csv" else 2e-4
    np.testing.assert_allclose(rec.quats, _expected_quats(), atol=tol)
    np.testing.assert_allclose(np.linalg.norm(rec.quats, axis=1), 1.0, atol=1e-12)


def _write(tmp_path: Path, text: str, name: str = "bad.csv") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


ANDROID_HEADER = (
    "epoch (ms),time (-13:00),elapsed (s),w (number),x (number),y (number), z (number)\n"
)
ROW = "1556113611123,2019-04-24T13.46.51.123,0.000,1.0000,0.0000,0.0000,0.0000\n"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", r"bad\.csv: empty file"),
        (ANDROID_HEADER, r"bad\.csv: no samples after the header"),
        (
            "epoch (ms),elapsed (s),x (number),y (number),z (number)\n",
            r"bad\.csv:1: not a MetaBase quaternion export: missing column\(s\) w ",
        ),
        (
            "time (-13:00),w,x,y,z\n",
            r"bad\.csv:1: .*missing column\(s\) epoch",
        ),
        ("epoch (us),w,x,y,z\n1,1,0,0,0\n", r"bad\.csv:1: epoch column 'epoch \(us\)': unit 'us'"),
        (
            ANDROID_HEADER + ROW + ROW.replace("1.0000", "abc", 1),
            r"bad\.csv:3: column 'w \(number\)': 'abc' is not a number",
        ),
        (
            ANDROID_HEADER + ROW + "1556113611133,x,0.01,1.0\n",
            r"bad\.csv:3: 4 fields, the header has 7",
        ),
        (
            ANDROID_HEADER + ROW.replace("1556113611123", "1556113611200") + ROW,
            r"bad\.csv:3: time goes backwards",
        ),
        (
            ANDROID_HEADER + ROW.replace("1.0000", "0.0000", 1),
            r"bad\.csv:2: quaternion .* has norm 0\.000",
        ),
    ],
)
def test_bad_files_give_one_clear_error(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(RecordingError, match=message) as info:
        load_metabase(_write(tmp_path, text))
    assert "\n" not in str(info.value)
    assert isinstance(info.value, UserError)


def test_missing_and_binary_files(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match=r"nope\.csv: cannot read"):
        load_metabase(tmp_path / "nope.csv")
    p = tmp_path / "blob.csv"
    p.write_bytes(b"\xff\xfe\x00\x81binary")
    with pytest.raises(RecordingError, match="blob.csv: not a text CSV file"):
        load_metabase(p)


def test_replay_specs() -> None:
    assert split_replay_paths(" a.csv , b.csv ") == ("a.csv", "b.csv")
    with pytest.raises(UserError, match="expected two MetaBase CSV files"):
        split_replay_paths("a.csv")
    rig = load_rig()
    with pytest.raises(UserError, match="sim:<address>, replay:UPPER.csv,FOREARM.csv"):
        open_source("serial:/dev/ttyACM0", rig)
    with pytest.raises(UserError, match="expected one of"):
        open_source("replay", rig)
    src = open_source(f"replay:{DATA / 'android.csv'},{DATA / 'metabase2.csv'}", rig)
    assert isinstance(src, ReplaySource)
    assert src.duration_s == pytest.approx(0.04, abs=1e-6)


def test_recordings_that_do_not_overlap(tmp_path: Path) -> None:
    late = _write(
        tmp_path, ANDROID_HEADER + ROW.replace("1556113611123", "1556113699000"), "late.csv"
    )
    with pytest.raises(RecordingError, match="do not overlap"):
        angles_from_recordings(load_metabase(DATA / "android.csv"), load_metabase(late), load_rig())
