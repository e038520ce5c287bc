"""``python -m host angles``: writes the angle CSV, fails with one line, never half-writes."""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from host.cli import main
from host.cli.imu import ANGLE_COLUMNS, write_angles_csv

DATA = Path(__file__).parents[1] / "data" / "metabase"
REPO = Path(__file__).resolve().parents[2]


def _spec(a: str, b: str) -> str:
    return f"replay:{DATA / a},{DATA / b}"


def test_angles_writes_the_csv(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "angles.csv"
    rc = main(["angles", "--imu", _spec("android.csv", "metabase2.csv"), "--out", str(out)])
    assert rc == 0
    with out.open(newline="") as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == ANGLE_COLUMNS
    # Both fixtures hold the same 5 samples over 40 ms: 5 rows at the rig's 100 Hz.
    assert len(rows) == 1 + 5
    times = [float(r[0]) for r in rows[1:]]
    np.testing.assert_allclose(times, [0.0, 0.01, 0.02, 0.03, 0.04], atol=1e-9)
    for r in rows[1:]:
        assert r[3:] == ["1", "1"]
        assert all(math.isfinite(float(v)) for v in r[1:3])
    # Identical rotations on both segments: the elbow (relative rotation) stays at its start.
    assert [float(r[2]) for r in rows[1:]] == pytest.approx([0.0] * 5, abs=2e-3)
    assert "5 samples" in capsys.readouterr().out
    assert list(tmp_path.iterdir()) == [out]  # no temporary file left behind


def test_angles_rate_option(tmp_path: Path) -> None:
    out = tmp_path / "a.csv"
    spec = _spec("shuffled.csv", "ios_legacy.csv")
    assert main(["angles", "--imu", spec, "--out", str(out), "--rate", "50"]) == 0
    assert len(out.read_text().splitlines()) == 1 + 3  # 0, 20, 40 ms


def test_bad_input_leaves_existing_output_untouched(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "angles.csv"
    out.write_text("previous result\n")
    bad = tmp_path / "bad.csv"
    bad.write_text("epoch (ms),w,x,y,z\n1,1,0,0,zz\n")
    rc = main(["angles", "--imu", f"replay:{bad},{DATA / 'android.csv'}", "--out", str(out)])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "bad.csv:2: column 'z': 'zz' is not a number" in err
    assert out.read_text() == "previous result\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["angles.csv", "bad.csv"]


@pytest.mark.parametrize(
    ("imu", "message"),
    [
        ("metawear:C4:7A:61:0D:7E:01,D2:11:9A:5B:33:02", "angles works offline on recordings"),
        ("tcp:1234", "unknown IMU source"),
        ("replay:only-one.csv", "expected two MetaBase CSV files"),
    ],
)
def test_bad_specs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], imu: str, message: str
) -> None:
    assert main(["angles", "--imu", imu, "--out", str(tmp_path / "o.csv")]) == 2
    assert message in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_failure_while_writing_removes_the_temporary_file(tmp_path: Path) -> None:
    out = tmp_path / "angles.csv"
    t = np.array([0.0, 0.01])
    theta = np.zeros((3, 2))  # one row short of t: the writer fails half-way
    with pytest.raises(IndexError):
        write_angles_csv(out, np.arange(4) * 0.01, theta, np.ones((4, 2), bool))
    assert not any(tmp_path.iterdir())
    write_angles_csv(out, t, theta[:2], np.ones((2, 2), bool))
    assert out.read_text().splitlines()[1] == "0.000000,0.000000,0.000000,1,1"


def test_missing_output_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "no" / "such" / "angles.csv"
    assert main(["angles", "--imu", _spec("android.csv", "android.csv"), "--out", str(out)]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_module_entry_point(tmp_path: Path) -> None:
    out = tmp_path / "angles.csv"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "host",
            "angles",
            "--imu",
            _spec("android.csv", "metabase2.csv"),
            "--out",
            str(out),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert out.exists()
