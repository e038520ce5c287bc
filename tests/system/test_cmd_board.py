"""``status``, ``disarm``, ``ports`` and ``repl`` against the emulated board."""

from __future__ import annotations

import json
import os

import pytest

from host.cli import main
from host.emulator import start_emulator
from protocol import codec

pytestmark = pytest.mark.realtime  # against the wall clock: tests/conftest.py


def test_status_json_and_disarm(tmp_path, capsys):
    with start_emulator(tmp_path) as emu:
        assert main(["status", "--port", emu.port, "--json"]) == 0
        report = json.loads(capsys.readouterr().out)
        assert report["protocol_match"] is True
        assert report["proto_hash"] == report["host_proto_hash"] == "0x%08x" % codec.protocol_hash()
        assert report["state"] == "IDLE" and report["vent_pct"] == [100.0] * 4
        assert main(["disarm", "--port", emu.port]) == 0
        assert "outputs safe" in capsys.readouterr().out
        assert main(["status", "--port", emu.port]) == 0
        text = capsys.readouterr().out
        assert "state IDLE; faults: none" in text and "matches" in text
        assert main(["repl", "--port", emu.port]) == 0
        assert "left for the MicroPython REPL" in capsys.readouterr().out


def test_repl_on_a_board_at_the_repl_leaves_it_there(tmp_path, capsys):
    # A frame's leading 0x04 is Ctrl-D at the REPL (a soft reset into main.py): repl must
    # not bring the firmware back, however often it is run.
    with start_emulator(tmp_path) as emu:
        assert main(["repl", "--port", emu.port]) == 0
        assert "left for the MicroPython REPL" in capsys.readouterr().out
        for _ in range(2):
            assert main(["repl", "--port", emu.port]) == 0
            assert "is at the MicroPython REPL" in capsys.readouterr().out


def test_repl_on_a_port_where_nothing_answers_is_an_error(capsys):
    master, slave = os.openpty()  # a serial line with nothing at the other end
    try:
        assert main(["repl", "--port", os.ttyname(slave)]) == 3
    finally:
        os.close(master)
        os.close(slave)
    err = capsys.readouterr().err
    assert "neither the firmware nor a MicroPython REPL answered" in err and err.count("\n") == 1


def test_status_of_a_missing_port_is_one_line(capsys):
    assert main(["status", "--port", "/dev/does-not-exist"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: cannot open port /dev/does-not-exist") and err.count("\n") == 1


def test_status_of_a_port_without_firmware_says_so(tmp_path, capsys):
    with start_emulator(tmp_path, extra_args=["--blank"]) as emu:
        assert main(["status", "--port", emu.port]) == 3
    err = capsys.readouterr().err
    assert "no answer to HELLO" in err and err.count("\n") == 1


def test_ports_lists_without_error(capsys):
    assert main(["ports"]) == 0
    assert capsys.readouterr().out.strip()


def test_disarm_clear_faults_and_reset_say_it_as_json(tmp_path, capsys):
    with start_emulator(tmp_path) as emu:
        assert main(["disarm", "--port", emu.port, "--json"]) == 0
        doc = json.loads(capsys.readouterr().out)
        assert doc == {"port": emu.port, "state": "IDLE", "outputs_safe": True, "faults": []}
        assert main(["clear-faults", "--port", emu.port, "--json"]) == 0
        assert json.loads(capsys.readouterr().out) == {
            "port": emu.port,
            "cleared": [],
            "state": "IDLE",
        }
        assert main(["status", "--port", emu.port, "--json"]) == 0
        before = json.loads(capsys.readouterr().out)["boot_id"]
        assert main(["reset", "--port", emu.port, "--json"]) == 0
        doc = json.loads(capsys.readouterr().out)
        assert doc["previous_boot_id"] == before and doc["boot_id"] != before
        assert doc["state"] == "IDLE" and doc["faults"] == [] and doc["port"] == emu.port
        assert main(["status", "--port", emu.port, "--json"]) == 0
        assert json.loads(capsys.readouterr().out)["boot_id"] == doc["boot_id"]
