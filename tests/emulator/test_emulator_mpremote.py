"""The real mpremote against the emulated board, through its pseudo-terminal.

Each test runs ``mpremote connect <pty> ...`` as a subprocess and checks what
it printed, and the flash folder on the host as the independent record of
what the board's filesystem holds.
"""

from __future__ import annotations

import random
import subprocess
import time
from pathlib import Path

import pytest

from host.emulator import REPO, start_emulator
from tests.support.emulator_fixtures import MPREMOTE, read_csv, run_mpremote

pytestmark = [
    pytest.mark.realtime,  # against the wall clock: tests/conftest.py
    pytest.mark.skipif(not MPREMOTE.exists(), reason="mpremote not installed"),
]


@pytest.fixture(scope="module")
def emu(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("emu-mpremote")
    flash = tmp / "flash"
    flash.mkdir()
    handle = start_emulator(tmp, trace=tmp / "trace.csv", extra_args=["--flash", str(flash)])
    yield handle
    assert handle.stop() == 0, handle.log()


def mp(emu, *args: str, ok: bool = True) -> subprocess.CompletedProcess:
    res = run_mpremote(emu.port, *args)
    if ok:
        assert res.returncode == 0, (res.stdout, res.stderr, emu.log())
    return res


def test_exec_and_eval(emu):
    assert mp(emu, "exec", "print(1+1)").stdout == "2\n"
    assert mp(emu, "eval", "[x * x for x in range(4)]").stdout.strip() == "[0, 1, 4, 9]"
    # MicroPython identity, which mpremote and the firmware's tools look at.
    out = mp(emu, "exec", "import sys; print(sys.platform, sys.implementation.name)").stdout
    assert out.split() == ["rp2", "micropython"]


def test_fs_mkdir_cp_both_ways_ls_cat_rm(emu, tmp_path):
    flash = emu.flash
    rng = random.Random(7)
    payload = bytes(range(256)) * 12
    payload = bytes(rng.sample(payload, len(payload)))  # every byte value, in no order
    src = tmp_path / "blob.bin"
    src.write_bytes(payload)

    mp(emu, "fs", "mkdir", ":data")
    assert (flash / "data").is_dir()
    mp(emu, "fs", "cp", str(src), ":data/blob.bin")
    assert (flash / "data" / "blob.bin").read_bytes() == payload

    back = tmp_path / "back.bin"
    mp(emu, "fs", "cp", ":data/blob.bin", str(back))
    assert back.read_bytes() == payload

    listing = mp(emu, "fs", "ls", ":data").stdout.splitlines()
    assert listing[-1].split() == [str(len(payload)), "blob.bin"]
    root = mp(emu, "fs", "ls").stdout
    assert "data/" in root

    (tmp_path / "notes.txt").write_text("line one\nline two\n")
    mp(emu, "fs", "cp", str(tmp_path / "notes.txt"), ":notes.txt")
    assert mp(emu, "fs", "cat", ":notes.txt").stdout.splitlines() == ["line one", "line two"]

    # Copying the same file again is skipped by hash: the board's hashlib agrees with ours.
    again = mp(emu, "fs", "cp", str(src), ":data/blob.bin").stdout
    assert "Up to date" in again

    mp(emu, "fs", "rm", ":data/blob.bin")
    assert not (flash / "data" / "blob.bin").exists()
    mp(emu, "fs", "rmdir", ":data")
    assert not (flash / "data").exists()


def test_fs_errors_are_parsed_by_mpremote(emu):
    # mpremote turns the board's "OSError: [Errno 2] ENOENT" into the host's errno text.
    res = mp(emu, "fs", "cat", ":missing.txt", ok=False)
    assert res.returncode != 0
    assert "No such file or directory" in res.stdout + res.stderr
    mp(emu, "fs", "mkdir", ":twice")
    res = mp(emu, "fs", "mkdir", ":twice", ok=False)
    assert "File exists" in res.stdout + res.stderr
    mp(emu, "fs", "rmdir", ":twice")


def test_exception_traceback_text(emu):
    res = mp(emu, "exec", "def f():\n    return 1 / 0\nf()", ok=False)
    assert res.returncode == 1
    assert res.stdout.replace("\r\n", "\n") == (
        "Traceback (most recent call last):\n"
        '  File "<stdin>", line 3, in <module>\n'
        '  File "<stdin>", line 2, in f\n'
        "ZeroDivisionError: divide by zero\n"
    )


def test_run_script(emu, tmp_path):
    script = tmp_path / "script.py"
    script.write_text("import os\ntotal = sum(range(10))\nprint('total', total, os.getcwd())\n")
    assert mp(emu, "run", str(script)).stdout == "total 45 /\n"


def test_soft_reset_clears_globals(emu):
    kept = mp(emu, "exec", "x = 5", "+", "exec", "print('x' in globals())").stdout
    assert kept.strip() == "True"
    cleared = mp(
        emu, "exec", "x = 5", "+", "soft-reset", "+", "exec", "print('x' in globals())"
    ).stdout
    assert cleared.strip() == "False"


def test_ctrl_c_interrupts_a_busy_board(emu):
    hung = subprocess.Popen(
        [str(MPREMOTE), "connect", emu.port, "exec", "while True: pass"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    time.sleep(1.0)
    assert hung.poll() is None  # still looping
    hung.kill()
    hung.wait(5)
    # The next mpremote starts with \r\x03, which must break the loop.
    assert mp(emu, "exec", "print('alive')").stdout == "alive\n"


def test_hard_reset_runs_main_py(emu):
    flash: Path = emu.flash
    (flash / "main.py").write_text(
        "import machine\n"
        "with open('boots.txt', 'a') as f:\n"
        "    f.write('%d\\n' % machine.reset_cause())\n"
        "print('main done')\n"
    )
    (flash / "boot.py").write_text("open('boot.txt', 'w').write('boot ran')\n")
    try:
        mp(emu, "reset")
        deadline = time.monotonic() + 5
        while not (flash / "boots.txt").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        # machine.reset() goes through the rp2 watchdog: reset_cause() is WDT_RESET (3).
        assert (flash / "boots.txt").read_text() == "3\n"
        assert (flash / "boot.txt").read_text() == "boot ran"
        # A soft reset from the raw REPL (every mpremote start) runs boot.py, not main.py.
        (flash / "boot.txt").unlink()
        mp(emu, "exec", "pass")
        assert (flash / "boot.txt").exists()
        assert (flash / "boots.txt").read_text() == "3\n"
    finally:
        (flash / "main.py").unlink()
        (flash / "boot.py").unlink()


def test_df_reports_pico_flash(emu):
    out = mp(emu, "df").stdout.splitlines()
    assert out[1].split()[:2] == ["<VfsLfs2>", str(352 * 4096)]


@pytest.mark.skipif(not (REPO / "device" / "main.py").exists(), reason="no firmware yet")
def test_default_flash_runs_the_repo_firmware(tmp_path):
    """What ``make flash`` copies is what boots; mpremote still gets the REPL from it."""
    import serial

    from protocol import codec

    trace = tmp_path / "trace.csv"
    with start_emulator(tmp_path, trace=trace) as emu:
        with serial.Serial(emu.port, timeout=0.2) as s:
            time.sleep(0.3)
            s.reset_input_buffer()
            hello = {"proto_hash": codec.protocol_hash(), "proto_version": codec.VERSION}
            s.write(codec.encode_frame("HELLO", 5, 0, hello))  # open to anyone
            deadline = time.monotonic() + 3
            frames: list = []
            dec = codec.FrameDecoder()
            while not frames and time.monotonic() < deadline:
                frames = [f for f in dec.feed(s.read(512)) if isinstance(f, codec.Frame)]
        assert frames and frames[0].msg == "HELLO_REPLY"
        listing = mp(emu, "fs", "ls").stdout.split()
        assert {"main.py", "device/", "protocol/"} <= set(listing)
        assert (emu.flash / "main.py").read_bytes() == (REPO / "device" / "main.py").read_bytes()
    rows = read_csv(trace)
    assert ("rx", "HELLO", "5") in {(r["dir"], r["msg"], r["seq"]) for r in rows}
    assert rows[-1]["event"] == "stop"
