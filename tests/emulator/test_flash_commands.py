"""``disarm``, ``status``, ``ports`` and a missing port, as the issue's reports had them."""

from __future__ import annotations

import json

import pytest
from serial.tools import list_ports
from serial.tools.list_ports_common import ListPortInfo

from host.cli import main
from host.emulator import start_emulator
from tests.system.test_host_run import make_flash

pytestmark = pytest.mark.realtime  # against the wall clock: tests/conftest.py


def test_disarm_on_a_board_left_at_the_repl_starts_the_firmware_and_confirms(tmp_path, capsys):
    with start_emulator(tmp_path) as emu:
        assert main(["repl", "--port", emu.port]) == 0
        assert "left for the MicroPython REPL" in capsys.readouterr().out
        assert main(["disarm", "--port", emu.port]) == 0
        assert "disarmed: state IDLE, outputs safe" in capsys.readouterr().out


def test_disarm_on_a_board_left_at_the_raw_repl_starts_the_firmware(tmp_path, capsys):
    from tests.support.emulator_fixtures import RawRepl

    with start_emulator(tmp_path) as emu:
        assert main(["repl", "--port", emu.port]) == 0
        repl = RawRepl(emu.port)
        try:
            repl.enter(soft_reset=True)  # as an mpremote killed mid-command leaves it
        finally:
            repl.close()
        assert main(["disarm", "--port", emu.port]) == 0
        assert "disarmed: state IDLE, outputs safe" in capsys.readouterr().out


def test_disarm_on_a_board_without_firmware_says_it_is_at_the_repl(tmp_path, capsys):
    with start_emulator(tmp_path, extra_args=["--blank"]) as emu:
        assert main(["disarm", "--port", emu.port]) == 3
    err = capsys.readouterr().err
    assert "is at the MicroPython REPL" in err and err.count("\n") == 1
    assert f"python -m host flash --port {emu.port}" in err  # as pytest's argv[0] names it


def test_a_watchdog_reset_is_a_hardware_fault_only_a_reset_clears(tmp_path, capsys):
    # the boot an unfed watchdog leaves: WATCHDOG_RESET set, FAULT until the firmware restarts
    flash = make_flash(
        tmp_path / "flash",
        {
            "main.py": (
                "unexpected, faults, repl_asked, ended = boot_faults(",
                "unexpected, faults, repl_asked, ended = True, F_WDT, False, F_WDT\n    _ = (",
            )
        },
    )
    with start_emulator(tmp_path, extra_args=["--flash", str(flash)]) as emu:
        assert main(["status", "--port", emu.port, "--json"]) == 0
        report = json.loads(capsys.readouterr().out)
        assert report["state"] == "FAULT"  # the board's own verdict: ARM waits
        assert report["faults"] == ["WATCHDOG_RESET"] and report["last_reset"] == "watchdog"
        assert report["boot_faults"] == ["WATCHDOG_RESET"]
        assert main(["status", "--port", emu.port]) == 0
        text = capsys.readouterr().out
        assert "faults: WATCHDOG_RESET (the board booted from a watchdog reset)" in text
        assert f"to restart the firmware: python -m host reset --port {emu.port}" in text
        assert main(["clear-faults", "--port", emu.port]) != 0  # the host refuses, and says
        err = capsys.readouterr().err
        assert "WATCHDOG_RESET" in err and "reset --port" in err


def test_a_missing_port_is_one_line_naming_it_and_ports(capsys, monkeypatch):
    import sys

    monkeypatch.setattr(sys, "argv", ["/venv/bin/softwear"])  # hints name what the user ran
    for cmd in ("status", "disarm", "flash", "repl", "reset"):
        assert main([cmd, "--port", "/dev/ttyNOPE9"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "/dev/ttyNOPE9" in err, (cmd, err)
        assert "softwear ports lists the serial ports" in err, (cmd, err)
        assert err.count("Errno") <= 1 and err.count("/dev/ttyNOPE9") == 1, (cmd, err)
    monkeypatch.setattr(sys, "argv", ["/repo/host/__main__.py"])
    assert main(["status", "--port", "/dev/ttyNOPE9"]) == 2
    assert "; python -m host ports lists the serial ports" in capsys.readouterr().err


def _port(device, vid, pid, description):
    p = ListPortInfo(device, skip_link_detection=True)
    p.vid, p.pid, p.description = vid, pid, description
    return p


def test_ports_json_has_the_text_columns(monkeypatch, capsys):
    fake = [
        _port("/dev/ttyACM0", 0x2E8A, 0x0005, "Board in FS mode"),
        _port("/dev/ttyS0", None, None, "n/a"),
    ]
    monkeypatch.setattr(list_ports, "comports", lambda: fake)
    assert main(["ports", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert main(["ports"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [r["device"] for r in rows] == ["/dev/ttyACM0", "/dev/ttyS0"]
    assert rows[0] == {
        "device": "/dev/ttyACM0",
        "usb_id": "2e8a:0005",
        "description": "Board in FS mode",
        "likely": "Raspberry Pi (RP2040/RP2350)",
    }
    assert rows[1]["usb_id"] is None and rows[1]["likely"] is None
    for row, line in zip(rows, lines, strict=True):  # the same facts as the text columns
        assert line.split()[:2] == [row["device"], row["usb_id"] or "-"]
        assert row["description"] in line and ((row["likely"] or "<-") in line) == bool(
            row["likely"]
        )
