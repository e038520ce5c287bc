"""`softwear plot RUN_DIR`: the figure's lines are the log's columns, read here with the csv module."""

from __future__ import annotations

import csv
import json
import math
import shutil
import struct
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from host.campaign.runner import CampaignOptions, run_campaign
from host.cli import main
from host.emulator.trace import read_trace
from host.rig import load_rig
from host.runlog.plot import run_figure
from host.runlog.read import read_run
from host.runlog.write import RunLog
from protocol import table

pytestmark = pytest.mark.realtime  # against the wall clock: tests/conftest.py

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
BITS = {name: bit for bit, name, _doc in table.FAULTS}


@pytest.fixture(scope="module")
def campaign(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("camp") / "c"
    run_campaign(
        CampaignOptions(out=str(out), targets=("P4",), reps=1, progress=False, jobs=1, hold_s=1.0)
    )
    return out


@pytest.fixture
def run_dir(campaign, tmp_path) -> Path:
    d = tmp_path / "run"
    shutil.copytree(campaign / "runs" / "paper" / "P4" / "rep0", d)
    return d


def _csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _num(rows, col):
    return np.array([float(r[col]) if r[col] != "" else math.nan for r in rows])


def _lines(fig) -> dict[str, object]:
    out = {}
    for ax in fig.axes:
        for line in ax.get_lines():
            if line.get_gid():
                out[line.get_gid()] = line
    return out


def _gids(fig) -> list[str]:
    return [a.get_gid() for ax in fig.axes for a in ax.get_children() if a.get_gid()]


def _assert_png(path: Path) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    width, height = struct.unpack(">II", data[16:24])
    assert width > 800 and height > 800


def test_the_lines_are_the_logs_columns_and_the_true_arm(run_dir):
    rows = _csv(run_dir / "telemetry.csv")
    truth = _csv(run_dir / "truth.csv")
    lines = _lines(run_figure(read_run(run_dir)))
    t = _num(rows, "t_host_s")
    for joint, sfx in (("shoulder", "s"), ("elbow", "e")):
        for kind, col in (("setpoint", f"setpoint_{sfx}_rad"), ("estimate", f"measured_{sfx}_rad")):
            x, y = lines[f"{joint}:{kind}"].get_data()
            np.testing.assert_array_equal(x, t)
            np.testing.assert_allclose(y, np.degrees(_num(rows, col)), rtol=0, atol=1e-9)
        # the true arm where the simulation knows it, within the log's time span
        tt = _num(truth, "t_host_s")
        keep = (tt >= t[0]) & (tt <= t[-1])
        x, y = lines[f"{joint}:true"].get_data()
        np.testing.assert_array_equal(x, tt[keep])
        want = np.degrees(_num(truth, f"theta_{sfx}_rad")[keep])
        np.testing.assert_allclose(y, want, rtol=0, atol=1e-9)
        assert len(x) > 0.9 * len(t)
    # the empty estimate before... any invalid sample stays a gap, not a zero
    assert np.isnan(lines["shoulder:estimate"].get_data()[1]).sum() == sum(
        r["measured_s_rad"] == "" for r in rows
    )


def test_the_duties_of_each_joints_channels_pumps_up_vents_down(run_dir):
    rows = _csv(run_dir / "telemetry.csv")
    rig = load_rig(None)  # the rig the campaign ran: which channels drive which joint
    fig = run_figure(read_run(run_dir))
    lines = _lines(fig)
    used = sorted(c for a in rig.actuators.values() for c in a.channels)
    assert used == [0, 1, 2]
    for c in used:
        np.testing.assert_array_equal(
            lines[f"duty:pump{c}"].get_data()[1], _num(rows, f"pump{c}_pct")
        )
        np.testing.assert_array_equal(
            lines[f"duty:vent{c}"].get_data()[1], -_num(rows, f"vent{c}_pct")
        )
    assert "duty:pump3" not in lines  # the spare channel drives no joint of this rig
    # each joint's duties sit on the panel under its angle
    for joint in ("shoulder", "elbow"):
        angle_ax = lines[f"{joint}:setpoint"].axes
        duty_ax = fig.axes[fig.axes.index(angle_ax) + 1]
        want = {f"duty:{k}{c}" for c in rig.actuators[joint].channels for k in ("pump", "vent")}
        assert {
            ln.get_gid() for ln in duty_ax.get_lines() if "duty:" in (ln.get_gid() or "")
        } == want
        assert "actuator" in duty_ax.get_ylabel()


def test_the_board_state_spans_cover_the_rows_that_say_it(run_dir):
    rows = _csv(run_dir / "telemetry.csv")
    fig = run_figure(read_run(run_dir))
    state_ax = fig.axes[-1]
    t = _num(rows, "t_host_s")
    bars = [c for c in state_ax.collections if (c.get_gid() or "").startswith("state:")]
    streaming = [r for r in rows if r["state"] == "STREAMING"]
    assert streaming
    spans = []
    for b in bars:
        for path in b.get_paths():
            x = path.vertices[:, 0]
            spans.append((b.get_gid(), x.min(), x.max()))
    covered = [name for name, a, b in spans if name == "state:STREAMING"]
    assert covered
    first = next(i for i, r in enumerate(rows) if r["state"] == "STREAMING")
    s = [(a, b) for name, a, b in spans if name == "state:STREAMING"]
    assert min(a for a, _ in s) == pytest.approx(t[first])
    assert max(b for _, b in s) >= t[-1]
    # the run's phases from run.json
    meta = json.loads((run_dir / "run.json").read_text())
    phases = {g: ln.get_xdata()[0] for g, ln in _lines(fig).items() if g.startswith("phase:")}
    assert phases["phase:trajectory"] == pytest.approx(meta["trajectory_start_s"])
    assert phases["phase:hold"] == pytest.approx(
        meta["trajectory_start_s"] + meta["trajectory_duration_s"]
    )


def _faulted_log(folder: Path, summary_faults=()) -> tuple[float, int]:
    """A run log (the real writer) whose board faults at row 60: STALE_MEASUREMENT + STALE_SETPOINT."""
    bits = BITS["STALE_MEASUREMENT"] | BITS["STALE_SETPOINT"]
    log = RunLog.at(
        folder, {"target": "P5", "trajectory_start_s": 0.2, "trajectory_duration_s": 0.5}
    )
    for i in range(100):
        faulted = i >= 60
        log.row(
            {
                "t_host_s": i * 0.01,
                "seq": i,
                "setpoint_s_rad": 0.5,
                "setpoint_e_rad": 0.1 * i / 100,
                "measured_s_rad": 0.49,
                "measured_e_rad": None if i % 7 == 0 else 0.09 * i / 100,
                "pump0_pct": 0.0 if faulted else 50.0,
                "vent0_pct": 100.0 if faulted else 0.0,
                "state": "FAULT" if faulted else "STREAMING",
                "faults": bits if faulted else 0,
            }
        )
    log.finish(
        "error: the board faulted",
        {"faults": ["STALE_MEASUREMENT", "STALE_SETPOINT", *summary_faults]},
    )
    return 0.60, bits


def test_fault_spans_are_named_and_shaded_on_every_panel(tmp_path):
    t_fault, bits = _faulted_log(tmp_path / "r")
    fig = run_figure(read_run(tmp_path / "r"))
    gids = _gids(fig)
    assert "fault:STALE_MEASUREMENT,STALE_SETPOINT" in gids
    assert "state:FAULT" in gids and "state:STREAMING" in gids
    panels = [ax for ax in fig.axes if ax.get_lines() or ax.collections]
    for ax in panels:
        shades = [p for p in ax.patches if p.get_gid() == f"faultspan:{bits}"]
        assert len(shades) == 1, ax.get_ylabel()
        x0 = shades[0].get_x()
        assert x0 == pytest.approx(t_fault)  # from the first row with the faults set
        assert x0 + shades[0].get_width() == pytest.approx(1.00)  # to the last row's end
    texts = [t.get_text() for t in fig.axes[-1].texts]
    assert any("STALE_MEASUREMENT, STALE_SETPOINT" in t for t in texts)
    # a log with no truth.csv has no true line
    assert not any(g.endswith(":true") for g in _lines(fig))


def test_faults_the_board_reported_after_the_last_row_are_marked_at_the_end(tmp_path, capsys):
    _faulted_log(tmp_path / "r", summary_faults=("OVERPRESSURE",))
    fig = run_figure(read_run(tmp_path / "r"))
    assert "exitfault:OVERPRESSURE" in _gids(fig)
    assert main(["plot", str(tmp_path / "r")]) == 0
    out = capsys.readouterr().out
    assert "fault 0.60-1.00 s: STALE_MEASUREMENT, STALE_SETPOINT" in out
    assert "faults at exit (after the last row): OVERPRESSURE" in out
    _assert_png(tmp_path / "r" / "run.png")


def test_a_half_written_last_row_is_left_out_and_said(run_dir, capsys, tmp_path):
    rows = _csv(run_dir / "telemetry.csv")
    with open(run_dir / "telemetry.csv", "a", newline="") as f:
        f.write("9.990000,123,99999,0.7")  # the writer killed inside a row: no newline
    rec = read_run(run_dir)
    assert rec.cut_rows == 1 and len(rec) == len(rows)
    x, _ = _lines(run_figure(rec))["elbow:setpoint"].get_data()
    assert x[-1] == float(rows[-1]["t_host_s"])
    png = tmp_path / "p.png"
    assert main(["plot", str(run_dir), "--out", str(png)]) == 0
    out = capsys.readouterr().out
    assert f"wrote {png}: {len(rows)} rows" in out and "last row was cut short" in out
    _assert_png(png)


def test_a_last_row_cut_at_a_cell_boundary_is_left_out(run_dir):
    rows = _csv(run_dir / "telemetry.csv")
    with open(run_dir / "telemetry.csv", "a", newline="") as f:
        f.write("9.990000,123,99999\r\n")
    rec = read_run(run_dir)
    assert rec.cut_rows == 1 and len(rec) == len(rows)


def _one_error_line(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "Traceback" not in err[0]
    return err[0]


def test_a_folder_that_is_not_a_run_is_one_clear_line(run_dir, campaign, tmp_path, capsys):
    assert "no such folder" in _one_error_line(capsys, ["plot", str(tmp_path / "nope")])
    empty = tmp_path / "empty"
    empty.mkdir()
    assert "no telemetry.csv" in _one_error_line(capsys, ["plot", str(empty)])
    line = _one_error_line(capsys, ["plot", str(campaign)])
    assert "is a campaign folder" in line and "runs/paper/P4/rep0" in line
    assert "is a file" in _one_error_line(capsys, ["plot", str(run_dir / "run.json")])
    # the run's sidecar missing
    other = tmp_path / "other"
    shutil.copytree(run_dir, other)
    (other / "run.json").unlink()
    assert "no run.json" in _one_error_line(capsys, ["plot", str(other)])
    # a row in the middle with the wrong number of cells: not something a kill leaves
    lines = (run_dir / "telemetry.csv").read_text().splitlines(keepends=True)
    lines[5] = "1,2,3\r\n"
    (run_dir / "telemetry.csv").write_text("".join(lines))
    assert "line 6 has 3 cells, expected 24" in _one_error_line(capsys, ["plot", str(run_dir)])
    # only a header: the run ended before its first tick
    (other / "run.json").write_text("{}")
    (other / "telemetry.csv").write_text(lines[0])
    assert "no rows" in _one_error_line(capsys, ["plot", str(other)])
    (other / "telemetry.csv").write_text("a,b\r\n1,2\r\n")
    assert "not a run log" in _one_error_line(capsys, ["plot", str(other)])


def test_the_output_must_be_a_png_in_an_existing_folder(run_dir, tmp_path, capsys):
    line = _one_error_line(capsys, ["plot", str(run_dir), "--out", "x.jpg"])
    assert "ending in .png or .svg or .pdf" in line
    line = _one_error_line(capsys, ["plot", str(run_dir), "--out", str(tmp_path / "no" / "x.png")])
    assert "does not exist" in line


def test_a_run_on_the_emulated_board_takes_its_true_arm_from_the_trace(tmp_path, capsys):
    from host.emulator import start_emulator
    from host.run.supervisor import RunOptions, run

    trace = tmp_path / "trace.csv"
    with start_emulator(tmp_path, trace=trace) as emu:
        time.sleep(1.0)  # the arm comes to rest (vented) before the sensors calibrate
        opts = RunOptions(
            port=emu.port,
            target="P4",
            imu=f"sim:{emu.imu}",
            settle_s=0.3,
            hold_s=0.5,
            status_line=False,
            log_dir=str(tmp_path / "runs"),
        )
        result = run(opts)
    assert result.exit_code == 0, result.exit_reason
    folder = result.log_folder
    png = tmp_path / "emu.png"
    assert main(["plot", str(folder), "--trace", str(trace), "--out", str(png)]) == 0
    assert f"true arm from {trace}" in capsys.readouterr().out
    _assert_png(png)
    # the trace's plant rows, read here, on the log's clock through run.json's t0_monotonic
    rec_trace = read_trace(trace)
    t0_trace = rec_trace.t0
    plant = [(float(r["t_s"]), *map(float, r["value"].split())) for r in rec_trace.events("plant")]
    assert plant
    t0_run = json.loads((folder / "run.json").read_text())["t0_monotonic"]
    p = np.array(plant)
    t_plant = p[:, 0] + t0_trace - t0_run
    rec = read_run(folder)
    from host.cli.plot import _with_trace

    lines = _lines(run_figure(_with_trace(rec, str(trace))))
    rows = _csv(folder / "telemetry.csv")
    t = _num(rows, "t_host_s")
    keep = (t_plant >= t[0]) & (t_plant <= t[-1])
    x, y = lines["elbow:true"].get_data()
    np.testing.assert_allclose(x, t_plant[keep], atol=1e-9)
    np.testing.assert_allclose(y, np.degrees(p[keep, 2]), atol=1e-9)
    # laid right: the IMU estimate follows the true arm it measured (a misplaced clock would not)
    est = np.degrees(_num(rows, "measured_e_rad"))
    true_at_rows = np.interp(t, x, y)
    ok = np.isfinite(est)
    assert np.sqrt(np.mean((est[ok] - true_at_rows[ok]) ** 2)) < 3.0
    # and the MATLAB export of the same run carries that true arm
    mat = tmp_path / "emu.mat"
    assert main(["export", str(folder), "--trace", str(trace), "--mat", str(mat)]) == 0
    capsys.readouterr()
    v = scipy.io.loadmat(mat, squeeze_me=True)
    np.testing.assert_allclose(v["true_t_s"], t_plant, atol=1e-9)
    np.testing.assert_allclose(v["shoulder_true_deg"], np.degrees(p[:, 1]), atol=1e-9)
    np.testing.assert_allclose(v["elbow_estimate_deg"], est, atol=1e-9)
    # a trace of another session holds nothing of this run
    other = tmp_path / "other.csv"
    with open(trace, newline="") as f:
        cells = list(csv.reader(f))
    for row in cells:
        if row[1] == "start":  # the same trace, its clock origin 9e6 s later
            start = json.loads(row[7])
            row[7] = json.dumps({**start, "t0_monotonic": start["t0_monotonic"] + 9e6})
    with open(other, "w", newline="") as f:
        csv.writer(f).writerows(cells)
    assert main(["plot", str(folder), "--trace", str(other)]) == 2
    assert "holds no sample of this run" in capsys.readouterr().err


def test_a_run_plots_as_svg_and_pdf_for_a_paper(run_dir, tmp_path, capsys):
    for name, head in (("run.svg", b"<?xml"), ("run.pdf", b"%PDF-")):
        out = tmp_path / name
        assert main(["plot", str(run_dir), "--out", str(out)]) == 0
        assert out.read_bytes().startswith(head)
        assert f"wrote {out}" in capsys.readouterr().out
    svg = (tmp_path / "run.svg").read_text()
    assert svg.count("<path") > 20  # vector lines, not an embedded picture
    assert "<image" not in svg
