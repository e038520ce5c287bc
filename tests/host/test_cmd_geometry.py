"""The geometry commands through ``host.cli.main``: output fields, files, and one-line errors."""

from __future__ import annotations

import csv
import json
import math
import re
import struct
from pathlib import Path

import numpy as np
import pytest

from host.cli import main
from host.geometry.targets import TARGETS
from host.rig import DEFAULT_RIG

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def _assert_png(path: Path, min_bytes: int = 20_000) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    assert len(data) > min_bytes
    width, height = struct.unpack(">II", data[16:24])  # IHDR
    assert width > 400 and height > 300


def _one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert "Traceback" not in err
    return lines[0]


def test_points_json(capsys):
    rc, out, _ = _run(capsys, "points", "--json")
    assert rc == 0
    rows = json.loads(out)
    assert [r["name"] for r in rows] == [t.name for t in TARGETS]
    for r in rows:
        for key in ("name", "type", "theta_s", "theta_e", "xyz_paper", "xyz_fk", "residual_m"):
            assert key in r
        assert isinstance(r["consistent"], bool)
        assert len(r["xyz_paper"]) == len(r["xyz_fk"]) == 3
        residual = math.dist(r["xyz_paper"], r["xyz_fk"])
        assert r["residual_m"] == pytest.approx(residual)
    p0 = rows[0]
    assert p0["consistent"] is False and "(0, 0.14, 0)" in p0["note"]
    assert p0["theta_s"] == pytest.approx(math.pi / 2) and p0["theta_e"] == 0.0
    assert all(r["consistent"] and r["residual_m"] < 1e-4 for r in rows[1:])


def test_points_table_shows_the_p0_note(capsys):
    rc, out, _ = _run(capsys, "points")
    assert rc == 0
    p0 = next(line for line in out.splitlines() if line.startswith("P0"))
    assert p0.rstrip().endswith("NO")
    assert "note: Table III lists P0 at (0, 0, 0.14) m" in out
    assert sum(line.rstrip().endswith("yes") for line in out.splitlines()) == 8


def test_points_with_another_rig(capsys, tmp_path):
    text = DEFAULT_RIG.read_text(encoding="utf-8")
    text = re.sub(r"upper_arm_m = [0-9.]+", "upper_arm_m = 0.090", text)
    rig = tmp_path / "long.toml"
    rig.write_text(text, encoding="utf-8")
    rc, out, _ = _run(capsys, "points", "--json", "--rig", str(rig))
    assert rc == 0
    rows = json.loads(out)
    assert rows[6]["xyz_fk"] == pytest.approx([0.16, 0.0, 0.0])  # P6: straight arm along x
    assert not any(r["consistent"] for r in rows)


def test_workspace_plot(capsys, tmp_path):
    png = tmp_path / "ws.png"
    rc, out, _ = _run(capsys, "workspace", "--plot", str(png))
    assert rc == 0
    _assert_png(png)
    assert "P0: FK point inside; printed point" in out and "not reachable" in out
    assert out.count("FK point inside") == 9


def test_singularities_prints_the_four_points_and_plots(capsys, tmp_path):
    png = tmp_path / "sg.png"
    rc, out, _ = _run(capsys, "singularities", "--plot", str(png))
    assert rc == 0
    _assert_png(png)
    found = re.findall(r"\(theta_s, theta_e\) = \(([-0-9.]+), ([-0-9.]+)\) rad", out)
    got = sorted((float(a), float(b)) for a, b in found)
    h = round(math.pi / 2, 4)
    assert got == sorted([(0.0, 0.0), (h, 0.0), (0.0, h), (h, h)])


def test_trajectory_csv_and_plot(capsys, tmp_path):
    png, table = tmp_path / "p5.png", tmp_path / "p5.csv"
    rc, out, _ = _run(capsys, "trajectory", "P5", "--plot", str(png), "--csv", str(table))
    assert rc == 0
    _assert_png(png)
    duration = float(re.search(r"duration ([0-9.]+) s", out).group(1))
    peak = float(re.search(r"peak speed ([0-9.]+) mm/s", out).group(1))
    average = float(re.search(r"average ([0-9.]+) mm/s", out).group(1))
    assert "283 mm/s" in out and "565.4" in out
    with table.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["t_s"]) for r in rows])
    assert t[0] == 0.0 and t[-1] == pytest.approx(duration, abs=1e-3)
    assert np.allclose(np.diff(t)[:-1], 0.01)  # rig stream_hz = 100
    last = rows[-1]
    assert float(last["theta_s_rad"]) == pytest.approx(math.pi / 4)
    assert float(last["theta_e_rad"]) == pytest.approx(math.pi / 2)
    speed = np.array([float(r["wrist_speed_m_s"]) for r in rows])
    assert speed.max() * 1e3 == pytest.approx(peak, abs=1.0)  # 100 Hz samples near the peak
    xyz = np.array([[float(r[k]) for k in ("x_m", "y_m", "z_m")] for r in rows])
    path = np.linalg.norm(np.diff(xyz, axis=0), axis=1).sum()
    assert path / duration * 1e3 == pytest.approx(average, rel=2e-3)


def test_trajectory_xyz_and_duration(capsys):
    rc, out, _ = _run(
        capsys, "trajectory", "--xyz", "0.0845", "0.0845", "0.0495", "--duration", "1.5"
    )
    assert rc == 0
    assert "duration 1.500 s (given)" in out


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["trajectory", "P9"], "unknown target 'P9': expected one of P0, P1"),
        (["trajectory", "--xyz", "0.3", "0", "0"], "160.0 mm off the reachable surface"),
        (["trajectory", "--xyz", "0.07", "0", "-0.07"], "below the elbow minimum"),
        (["trajectory", "P2", "--duration", "0.2"], "too short"),
        (["trajectory"], "give a target name"),
        (["trajectory", "P5", "--plot", "/nonexistent-dir/x.png"], "does not exist"),
        (["trajectory", "P5", "--csv", "/nonexistent-dir/x.csv"], "does not exist"),
        (["workspace", "--plot", "out.unknownext"], "unknown image type"),
        (["points", "--rig", "/nonexistent-dir/rig.toml"], "cannot read rig file"),
    ],
)
def test_user_errors_are_one_line(capsys, argv, needle):
    rc, out, err = _run(capsys, *argv)
    assert rc == 2
    assert needle in _one_error_line(err)
    assert out == ""
