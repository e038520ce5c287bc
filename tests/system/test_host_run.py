"""``host run`` against ``python -m host emulate`` over the real pseudo-terminal."""

from __future__ import annotations

import csv
import json
import shutil
import threading
import time
from pathlib import Path

import pytest

from host.emulator import start_emulator
from host.link.flash import flash_files
from host.run.supervisor import RunOptions, run
from protocol import codec

pytestmark = pytest.mark.realtime  # against the wall clock: tests/conftest.py


def make_flash(folder: Path, patches: dict[str, tuple[str, str]] | None = None) -> Path:
    """A board flash laid out as ``make flash`` does, optionally with patched files."""
    for local, remote in flash_files(False, folder / "build"):
        dest = folder / remote.lstrip(":")
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(local, dest)
    for rel, (old, new) in (patches or {}).items():
        p = folder / rel
        text = p.read_text()
        assert old in text, f"{old!r} not in {rel}"
        p.write_text(text.replace(old, new))
    shutil.rmtree(folder / "build", ignore_errors=True)
    return folder


def read_trace(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _opts(emu, tmp_path: Path, target: str = "P1", **kw) -> RunOptions:
    base = dict(settle_s=0.3, hold_s=0.3, status_line=False, log_dir=str(tmp_path / "runs"))
    base.update(kw)
    return RunOptions(port=emu.port, target=target, imu=f"sim:{emu.imu}", **base)


def test_full_run_completes_and_its_log_matches_the_trace(tmp_path):
    trace = tmp_path / "trace.csv"
    with start_emulator(tmp_path, trace=trace) as emu:
        result = run(_opts(emu, tmp_path, "P1"))
    assert result.exit_code == 0, result.exit_reason
    folder = result.log_folder
    meta = json.loads((folder / "run.json").read_text())
    assert meta["exit_reason"] == "completed"
    assert meta["protocol_hash"] == "0x%08x" % codec.protocol_hash()
    assert meta["board"]["fw_version"] and meta["rig"]["rig"]["name"] == "paper-rig"
    assert meta["summary"]["disarm_confirmed"] is True
    with open(folder / "telemetry.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == meta["rows"] > 100
    logged = [int(r["seq"]) for r in rows]
    seen = [
        int(r["seq"]) for r in read_trace(trace) if r["event"] == "frame" and r["msg"] == "STREAM"
    ]
    assert logged == seen  # every STREAM the host logged reached the board, in order
    assert rows[-1]["state"] == "STREAMING"
    # the board's own record of its duties agrees with the host's log
    pumps = {float(r["pump2_pct"]) for r in rows if r["pump2_pct"]}
    assert max(pumps) > 50.0  # the elbow actuator was driven


def test_protocol_hash_mismatch_is_refused_naming_both_sides(tmp_path):
    flash = make_flash(
        tmp_path / "flash",
        {"protocol/table.py": ('"%/rad", 1, 0.0, 100000.0', '"%/radian", 1, 0.0, 100000.0')},
    )
    with start_emulator(tmp_path, extra_args=["--flash", str(flash)]) as emu:
        result = run(_opts(emu, tmp_path))
    assert result.exit_code == 3
    mine = "0x%08x" % codec.protocol_hash()
    assert "protocol mismatch" in result.exit_reason and mine in result.exit_reason
    assert result.exit_reason.count("hash 0x") == 2 and "re-flash" in result.exit_reason


def test_a_board_of_another_protocol_version_is_refused_naming_both(tmp_path):
    flash = make_flash(
        tmp_path / "flash",
        {"protocol/table.py": ("PROTOCOL_VERSION = 6", "PROTOCOL_VERSION = 7")},
    )
    with start_emulator(tmp_path, extra_args=["--flash", str(flash)]) as emu:
        result = run(_opts(emu, tmp_path))
    assert result.exit_code == 3
    assert "protocol mismatch: the board on" in result.exit_reason
    assert "speaks protocol version 7, this host speaks version 6" in result.exit_reason
    assert "re-flash" in result.exit_reason


def test_config_read_back_mismatch_is_refused_naming_the_field(tmp_path):
    flash = make_flash(
        tmp_path / "flash",
        {
            "device/firmware.py": (
                'self._send("CONFIG_REPLY", f, now)',
                'f["timeout_ms"] = (250, 200)\n        self._send("CONFIG_REPLY", f, now)',
            )
        },
    )
    with start_emulator(tmp_path, extra_args=["--flash", str(flash)]) as emu:
        result = run(_opts(emu, tmp_path))
    assert result.exit_code == 3
    assert (
        "config read-back mismatch: timeout_ms sent (200, 200), board holds (250, 200)"
        in result.exit_reason
    )


def test_emulator_killed_mid_run_ends_the_host_with_a_clear_error(tmp_path):
    with start_emulator(tmp_path) as emu:
        killer = threading.Timer(2.0, emu.proc.kill)
        killer.start()
        t0 = time.monotonic()
        result = run(_opts(emu, tmp_path, "P6", hold_s=5.0))
        killer.cancel()
    # whichever the host notices first: the port or the emulator's IMU socket going away
    assert result.exit_code in (2, 3)
    assert any(
        m in result.exit_reason for m in ("lost the serial port", "went silent", "connection lost")
    ), result.exit_reason
    assert "Traceback" not in result.exit_reason
    assert time.monotonic() - t0 < 4.0
    meta = json.loads((result.log_folder / "run.json").read_text())
    assert meta["exit_reason"] == result.exit_reason


def test_a_board_that_reboots_mid_run_stops_the_run_by_name(tmp_path):
    flash = make_flash(
        tmp_path / "flash",
        {
            "device/firmware.py": (
                "    def tick(self, now):\n",
                "    def tick(self, now):\n        if self.tick_n == 150 and self.armed:\n            import machine\n\n            machine.reset()\n",
            )
        },
    )
    with start_emulator(tmp_path, extra_args=["--flash", str(flash)]) as emu:
        result = run(_opts(emu, tmp_path, "P6", hold_s=5.0))
    assert result.exit_code == 3
    assert result.exit_reason.startswith(
        "error: the board rebooted during the run (boot id changed)"
    )


def test_a_board_that_goes_silent_mid_run_stops_the_run(tmp_path):
    flash = make_flash(
        tmp_path / "flash",
        {
            "device/firmware.py": (
                "    def _telemetry(self, now):\n",
                "    def _telemetry(self, now):\n        if self.tick_n > 150:\n            return\n",
            )
        },
    )
    with start_emulator(tmp_path, extra_args=["--flash", str(flash)]) as emu:
        t0 = time.monotonic()
        result = run(_opts(emu, tmp_path, "P6", hold_s=5.0))
    assert result.exit_code == 3
    assert (
        "the board stopped sending TELEMETRY" in result.exit_reason
        or "went silent" in result.exit_reason
    )
    assert time.monotonic() - t0 < 8.0


def test_a_failed_run_reports_no_final_error_not_the_previous_runs(tmp_path, capsys):
    import io

    from host.cli import main
    from host.run.supervisor import print_summary

    with start_emulator(tmp_path) as emu:
        first = run(_opts(emu, tmp_path, "P3"))
        assert first.exit_code == 0, first.exit_reason
        assert len(first.summary["final_error_rad"]) == 2
        # the board still holds P3's error; an IMU that never answers fails before STREAM
        code = main(
            ["run", "--port", emu.port, "--target", "P1", "--imu", "sim:127.0.0.1:9"]
            + ["--settle", "0.3", "--hold", "0.3", "--log", str(tmp_path / "runs"), "--json"]
        )
    out = json.loads(capsys.readouterr().out)
    assert code != 0 and out["exit_code"] == code
    assert out["final_error_rad"] is None
    assert {"exit_reason", "frames_sent", "faults", "disarm_confirmed"} <= set(out)
    from host.run.supervisor import RunResult

    text = io.StringIO()
    print_summary(RunResult(code, out["exit_reason"], None, out), text)
    assert "no final error" in text.getvalue() and "[]" not in text.getvalue()
