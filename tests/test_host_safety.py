"""The host's own safety rules: what ``host run`` refuses, stops on, and says, with the
board's side (the lockstep world or the emulator's trace) as the reference."""

from __future__ import annotations

from pathlib import Path

from host.cli import main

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
