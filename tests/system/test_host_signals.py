"""Stopping ``host run`` by signal: the board must be safe quickly and the log complete."""

from __future__ import annotations

import csv
import json
import os
import signal
import time
from pathlib import Path

import pytest

from host.emulator import start_emulator
from host.emulator.trace import read_trace
from tests.support.emulator_fixtures import start_host_run

pytestmark = pytest.mark.realtime  # against the wall clock: tests/conftest.py

ROOT = Path(__file__).resolve().parents[2]
PUMPS = (2, 3, 4, 5)
VENTS = (6, 7, 8, 9)


def _trace(path: Path) -> tuple[float, list[dict[str, str]]]:
    rec = read_trace(path)
    return rec.t0, rec.rows


def _safe_after(rows, t_from: float) -> float:
    """Emulator time of the first moment after t_from with every pump off and vent open."""
    state: dict[int, float] = {}
    for r in rows:
        if r["event"] != "pwm":
            continue
        state[int(r["pin"])] = float(r["value"])
        t = float(r["t_s"])
        if t >= t_from and all(state.get(p, 0.0) == 0.0 for p in PUMPS + VENTS):
            return t
    raise AssertionError("never safe after %.3f" % t_from)


def _wait_streaming(log_dir: Path, timeout_s: float = 20.0) -> Path:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for csv_path in log_dir.glob("*/telemetry.csv"):
            text = csv_path.read_text()
            if text.count("STREAMING") > 30:
                return csv_path.parent
        time.sleep(0.1)
    raise AssertionError("the run never started streaming")


def test_sigint_disarms_at_once_and_leaves_a_complete_log(tmp_path):
    trace = tmp_path / "trace.csv"
    with start_emulator(tmp_path, trace=trace) as emu:
        proc = start_host_run(emu, tmp_path / "runs")
        folder = _wait_streaming(tmp_path / "runs")
        t_signal = time.monotonic()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
        time.sleep(0.2)
    assert proc.returncode == 130, err.decode()
    assert "stopped by SIGINT" in err.decode() and "Traceback" not in err.decode()
    meta = json.loads((folder / "run.json").read_text())
    assert meta["exit_reason"] == "stopped by SIGINT" and meta["summary"]["disarm_confirmed"]
    with open(folder / "telemetry.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == meta["rows"] and all(len(r) == len(rows[0]) for r in rows)
    t0, trace_rows = _trace(trace)
    t_sig = t_signal - t0
    delay_ms = (_safe_after(trace_rows, t_sig) - t_sig) * 1000
    print("safe %.1f ms after SIGINT" % delay_ms)
    assert delay_ms < 100.0
    disarm = [r for r in trace_rows if r["event"] == "frame" and r["msg"] == "DISARM"]
    assert disarm and float(disarm[0]["t_s"]) > t_sig


def test_sigkill_of_the_host_leaves_the_board_safe_within_its_timeout(tmp_path):
    trace = tmp_path / "trace.csv"
    with start_emulator(tmp_path, trace=trace) as emu:
        proc = start_host_run(emu, tmp_path / "runs")
        _wait_streaming(tmp_path / "runs")
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        time.sleep(0.6)
    _t0, rows = _trace(trace)
    last = max(float(r["t_s"]) for r in rows if r["event"] == "frame" and r["dir"] == "rx")
    delay_ms = (_safe_after(rows, last) - last) * 1000
    print("safe %.1f ms after the host's last frame" % delay_ms)
    assert delay_ms <= 200 + 10 + 5  # timeout + one tick (+ the emulator's scheduling)
    faults = [r for r in rows if r["event"] == "fault"]
    assert faults and "STALE" in faults[-1]["detail"] + faults[-1]["value"]
