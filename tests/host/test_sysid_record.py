"""``sysid record`` on the emulated board: the files, the safe state between steps, the loop."""

from __future__ import annotations

import csv
import json
import re

import pytest

from host.emulator import start_emulator
from host.ident.fit import ModelSpec, deviations, fit_records, read_record
from host.ident.record import RecordOptions, record
from host.rig import load_rig

pytestmark = pytest.mark.realtime  # against the wall clock: tests/conftest.py

PUMP_PINS = (2, 3, 4, 5)  # device/board_config.py


def _record_on_an_emulator(tmp_path, hold, duties=(40, 80)):
    trace = tmp_path / "trace.csv"
    with start_emulator(tmp_path, trace=trace) as emu:
        result = record(
            RecordOptions(
                port=emu.port,
                imu=f"sim:{emu.imu}",
                joint="elbow",
                duties=list(duties),
                out_dir=str(tmp_path / "steps"),
                hold_s=hold,
                rest_s=1.0,
                status_line=False,
            )
        )
    return result, trace


def test_record_on_the_emulator_writes_steps_that_recover_the_rigs_model(tmp_path):
    hold = 5.0
    result, trace = _record_on_an_emulator(tmp_path / "a", hold)
    if result.exit_code and "STALE" in result.exit_reason:
        # this machine stopped the host or the emulator for longer than the OPEN_LOOP
        # timeout: the board went safe, as it must, and the recording is the machine's;
        # one more go (any other failure is this test's)
        result, trace = _record_on_an_emulator(tmp_path / "b", hold)
    assert result.exit_code == 0, result.exit_reason
    assert [p.name for p in result.files] == ["elbow-40pct-1.csv", "elbow-80pct-1.csv"]
    for p in result.files:
        with open(p, newline="") as f:
            assert next(csv.reader(f)) == ["time_s", "duty_pct", "angle_rad"]
        meta = json.loads(p.with_suffix(".json").read_text())
        assert meta["joint"] == "elbow" and meta["rig"]["rig"]["name"] == "paper-rig"
        assert meta["board"]["fw_version"] and meta["software_version"]
        assert 0.005 < meta["sample_time_s"] < 0.02

    # from the board's side: a pump runs only within an OPEN_LOOP's hold, never between steps
    with open(trace, newline="") as f:
        rows = list(csv.DictReader(f))
    starts = [float(r["t_s"]) for r in rows if r["event"] == "frame" and r["msg"] == "OPEN_LOOP"]
    assert len(starts) == 2
    on: dict[str, float] = {}
    for r in rows:
        if r["event"] == "pwm" and r["pin"] in {str(p) for p in PUMP_PINS}:
            t, v = float(r["t_s"]), float(r["value"])
            if v > 0:
                on[r["pin"]] = t
                assert any(0 <= t - s < 0.05 for s in starts), "pump on without an OPEN_LOOP"
            elif r["pin"] in on:
                t_on = on.pop(r["pin"])
                began = max(s for s in starts if s <= t_on)
                assert t - began <= hold + 0.05, "pump left on after its step"
    assert not on, "a pump was still on at the end"

    # the loop closes: the fit recovers the rig's eq. 9 elbow model
    records = [read_record(p) for p in result.files]
    fit = fit_records(records, ModelSpec(input_lag_s=None, delay_s=None))
    plant = load_rig().plant["elbow"]
    dev = deviations(fit, (plant.num, plant.den))
    assert max(abs(v) for v in dev.values()) < 0.03, dev
    assert fit.fit_percent > 85.0


def test_a_starved_host_is_named_when_the_board_ends_a_step(tmp_path, monkeypatch):
    # PINGs 0.4 s apart, as from a host the machine starved: past the board's OPEN_LOOP
    # limit (the 0.2 s joint timeout less a tick), so it ends the step safe
    import host.ident.record as rec

    monkeypatch.setattr(rec, "_PING_S", 0.4)
    result, _trace = _record_on_an_emulator(tmp_path, 3.0, duties=(40,))
    assert result.exit_code == 3
    assert re.search(
        r"STALE_SETPOINT \(outputs safe\); this host sent the board nothing for 0\.\d\d s, "
        r"past its 0\.19 s limit: the computer was too busy",
        result.exit_reason,
    ), result.exit_reason
