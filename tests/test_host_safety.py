"""The host's own safety rules: what ``host run`` refuses, stops on, and says, with the
board's side (the lockstep world or the emulator's trace) as the reference."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from host.cli import main
from host.emulator import start_emulator

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / "data" / "metabase"
REPLAY = f"replay:{DATA / 'android.csv'},{DATA / 'ios_legacy.csv'}"


def test_a_replay_is_refused_as_feedback_without_the_open_loop_flag(tmp_path, capsys):
    capture = tmp_path / "bytes.bin"
    code = main(["run", "--port", "loop://", "--target", "P1", "--imu", REPLAY,
                 "--capture", str(capture), "--log", str(tmp_path / "runs")])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and "--open-loop-replay" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not capture.exists() and not (tmp_path / "runs").exists()  # the port was never opened


def test_a_second_program_on_the_port_is_refused_naming_the_holder(tmp_path, capsys):
    with start_emulator(tmp_path) as emu:
        holder = subprocess.Popen(
            [sys.executable, "-c", HOLD, emu.port], cwd=ROOT, stdout=subprocess.PIPE, text=True
        )
        try:
            assert holder.stdout is not None and holder.stdout.readline().strip() == "open"
            code = main(["status", "--port", emu.port])
            err = capsys.readouterr().err
        finally:
            holder.kill()
            holder.wait()
        assert code == 2 and "Traceback" not in err, err
        assert f"the port {emu.port} is in use by PID {holder.pid} (" in err
        assert len(err.strip().splitlines()) == 1
        # once it is gone the port is free again
        assert main(["status", "--port", emu.port]) == 0


# a host holding the port: a Link, as `host run` opens it
HOLD = """
import sys, time
from host.board.link import Link
link = Link(sys.argv[1])
print("open", flush=True)
time.sleep(60)
"""
