"""Every test module that runs against the wall clock is marked realtime (tests/support/wallclock.py)."""

from __future__ import annotations

from pathlib import Path

from tests.support.wallclock import unmarked

TESTS = Path(__file__).resolve().parents[1]


def test_every_wall_clock_module_is_marked():
    assert unmarked(list(TESTS.rglob("test_*.py"))) == []


def test_a_planted_sleeping_test_without_the_mark_is_named(tmp_path):
    planted = tmp_path / "test_planted.py"
    planted.write_text("import time\n\n\ndef test_waits():\n    time.sleep(0.5)\n")
    assert unmarked([planted]) == [
        "test_planted.py:5 sleeps (time.sleep() but is not marked realtime"
    ]
    marked = tmp_path / "test_marked.py"
    marked.write_text(
        "import time\n\nimport pytest\n\npytestmark = pytest.mark.realtime\n\n\n"
        "def test_waits():\n    time.sleep(0.5)\n"
    )
    assert unmarked([marked]) == []


def test_each_kind_of_wall_clock_use_is_caught(tmp_path):
    uses = {
        "from time import sleep\nsleep(1)\n": "sleeps",
        "with start_emulator(tmp) as emu:\n    pass\n": "starts the emulated board",
        "run_campaign(CampaignOptions(engine='emulator'))\n": "starts the emulated board",
        "master, slave = os.openpty()\n": "opens a real terminal or port",
        "ser = serial.Serial('/dev/ttyACM0')\n": "opens a real terminal or port",
        "proc = subprocess.Popen(['python'])\n": "starts or signals a process",
        "proc.send_signal(2)\n": "starts or signals a process",
    }
    for k, (source, why) in enumerate(uses.items()):
        path = tmp_path / f"test_use{k}.py"
        path.write_text(source)
        (found,) = unmarked([path])
        assert why in found, (source, found)
    # a match said not to be one, with its reason, is not counted
    excused = tmp_path / "test_excused.py"
    excused.write_text("# not realtime: refused before it starts\nrun(engine='emulator')\n")
    assert unmarked([excused]) == []
