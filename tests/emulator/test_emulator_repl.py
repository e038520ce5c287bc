"""The emulated board's REPL, stand-ins, resets and trace, byte by byte through its pty.

Expected bytes come from MicroPython's pyexec.c / readline.c behaviour (the
raw-paste handshake ``R\\x01`` + window ``\\x80\\x00\\x01``, the auto-indent
of the friendly REPL, ``KeyboardInterrupt: `` with its trailing space) and
from the rp2 port (ticks wrap at 2**30, ``WDT_RESET`` = 3).
"""

from __future__ import annotations

import random
import re
import sys
import time
from pathlib import Path

import pytest
import serial

from host.emulator import start_emulator
from host.emulator.board import Board
from host.emulator.plant_io import BoardIO, ChannelAdapter
from host.emulator.repl import continue_with_input, exception_line
from host.emulator.stubs import TICKS_PERIOD, ticks_add, ticks_diff
from host.emulator.vfs import populate_flash
from protocol import codec
from tests.support.emulator_fixtures import RawRepl, read_csv, wait_for_rows

pytestmark = pytest.mark.realtime  # against the wall clock: tests/conftest.py


@pytest.fixture(scope="module")
def emu(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("emu-repl")
    flash = tmp / "flash"
    flash.mkdir()
    trace = tmp / "trace.csv"
    handle = start_emulator(
        tmp, trace=trace, extra_args=["--flash", str(flash), "--ticks-wrap-s", "1.5"]
    )
    handle.trace = trace  # type: ignore[attr-defined]
    yield handle
    assert handle.stop() == 0, handle.log()
    # Stopping flushed the trace and drove the outputs safe.
    rows = read_csv(trace)
    assert rows[-1]["event"] == "stop"


@pytest.fixture
def repl(emu):
    r = RawRepl(emu.port)
    r.enter()
    yield r
    r.close()


# --- raw REPL and raw-paste ---------------------------------------------------------


def test_raw_exec_output_and_traceback(repl):
    assert repl.exec("print('a', 1 + 1)") == ("a 2\r\n", "")
    out, err = repl.exec("def f():\n    raise ValueError('bad value')\nf()")
    assert out == ""
    assert err == (
        "Traceback (most recent call last):\r\n"
        '  File "<stdin>", line 3, in <module>\r\n'
        '  File "<stdin>", line 2, in f\r\n'
        "ValueError: bad value\r\n"
    )
    _, err = repl.exec("open('no/such/file')")
    assert err.endswith("OSError: [Errno 2] ENOENT\r\n")
    _, err = repl.exec("x = (")
    assert err == (
        'Traceback (most recent call last):\r\n  File "<stdin>", line 1\r\n'
        "SyntaxError: invalid syntax\r\n"
    )


def test_raw_paste_handshake_and_flow_control(repl):
    s = repl.s
    s.write(b"\x05A\x01")
    assert repl.read_until(b"\x80\x00\x01", 2.0) == b"R\x01\x80\x00\x01"
    window = 128
    program = ("n = 0\n" + "n += 1\n" * 150 + "print('n =', n)\n").encode()
    remain, i, grants = window * 2, 0, 0
    while i < len(program):
        while remain == 0 or s.in_waiting:
            c = s.read(1)
            if c == b"\x01":
                remain += window
                grants += 1
            else:
                assert c == b"", c
        chunk = program[i : i + remain]
        s.write(chunk)
        i += len(chunk)
        remain -= len(chunk)
    s.write(b"\x04")
    tail = repl.read_until(b"\x04", 5.0)
    grants += tail.count(b"\x01")
    # One grant per full window the board consumed, as MicroPython's stdin reader sends.
    assert grants == len(program) // window
    assert repl.follow() == ("n = 150\r\n", "")


def test_ctrl_c_interrupts_running_code(repl):
    repl.send("while True:\n    pass")
    time.sleep(0.3)
    repl.s.write(b"\x03")
    out, err = repl.follow(3.0)
    assert out == ""
    assert re.fullmatch(
        r'Traceback \(most recent call last\):\r\n  File "<stdin>", line [12], in <module>\r\n'
        r"KeyboardInterrupt: \r\n",
        err,
    ), err


def test_ctrl_c_interrupts_a_blocking_read(repl):
    repl.send("import sys\nsys.stdin.buffer.read(4)")
    repl.s.write(b"ab\x03")
    _, err = repl.follow(3.0)
    assert err.endswith("KeyboardInterrupt: \r\n")


def test_kbd_intr_off_passes_ctrl_c_as_data(repl):
    repl.send("import micropython, sys\nmicropython.kbd_intr(-1)\nprint(sys.stdin.buffer.read(4))")
    repl.s.write(b"\x03a\x03b")
    assert repl.follow(3.0) == ("b'\\x03a\\x03b'\r\n", "")
    # The REPL re-arms Ctrl-C for the next command.
    repl.send("while True:\n    pass")
    time.sleep(0.2)
    repl.s.write(b"\x03")
    assert "KeyboardInterrupt" in repl.follow(3.0)[1]


def test_select_poll_on_stdin(repl):
    repl.send(
        "import select, sys\np = select.poll()\np.register(sys.stdin, select.POLLIN)\n"
        "print(p.poll(0))\nprint(len(p.poll(2000)))\nprint(sys.stdin.read(1))"
    )
    time.sleep(0.3)
    repl.s.write(b"\r")
    out, err = repl.follow(3.0)
    assert err == ""
    # MicroPython's text stdin turns a received \r into \n.
    assert out == "[]\r\n1\r\n\r\n\r\n"


def test_soft_reset_gives_fresh_modules(emu, repl):
    (emu.flash / "counter.py").write_text("N = 1\n")
    (emu.flash / "old.mpy").write_bytes(b"M\x06\x00\x1f")
    try:
        assert repl.exec("import counter\ncounter.N += 1\nprint(counter.N)")[0] == "2\r\n"
        assert repl.exec("import counter\ncounter.N += 1\nprint(counter.N)")[0] == "3\r\n"
        repl.enter(soft_reset=True)
        assert repl.exec("import counter\nprint(counter.N)")[0] == "1\r\n"
        _, err = repl.exec("import old")
        assert err.startswith("Traceback") and "ImportError" in err and "old.mpy" in err
        _, err = repl.exec("import threading")  # CPython-only: not on the board
        assert err.endswith("ImportError: no module named 'threading'\r\n")
    finally:
        (emu.flash / "counter.py").unlink()
        (emu.flash / "old.mpy").unlink()


def test_os_module_is_micropythons(emu, repl):
    (emu.flash / "sub").mkdir()
    (emu.flash / "sub" / "f.bin").write_bytes(b"12345")
    try:
        out, err = repl.exec(
            "import os\nprint(list(os.ilistdir('sub')))\nprint(os.stat('/sub/f.bin')[:7])\n"
            "os.chdir('sub')\nprint(os.getcwd(), os.listdir())\nos.chdir('..')\n"
            "print(os.statvfs('/')[0], len(os.urandom(8)))"
        )
        assert err == ""
        assert out.split("\r\n")[:4] == [
            "[('f.bin', 32768, 0, 5)]",
            "(32768, 0, 0, 0, 0, 0, 5)",
            "/sub ['f.bin']",
            "4096 8",
        ]
        # Confined to the flash folder: '..' above the root stays at the root.
        out, _ = repl.exec("print(open('/../../sub/f.bin').read())")
        assert out == "12345\r\n"
    finally:
        (emu.flash / "sub" / "f.bin").unlink()
        (emu.flash / "sub").rmdir()


# --- friendly REPL --------------------------------------------------------------------


def test_friendly_repl_auto_indent_paste_and_soft_reboot(repl):
    s = repl.s
    s.write(b"\x02")
    banner = repl.read_until(b">>> ")
    assert re.search(
        rb"MicroPython v1\.\d+\.\d+ on [\d-]+; Raspberry Pi Pico \(emulated\) with RP2040\r\n"
        rb'Type "help\(\)" for more information\.\r\n>>> $',
        banner,
    )
    s.write(b"for i in range(2):\r")
    time.sleep(0.05)
    s.write(b"print(i)\r\r\r\r")
    # readline auto-indents after ':' and keeps the indent; the body ends after two
    # all-space lines and an empty one (MicroPython docs: press Enter three times).
    assert repl.read_until(b"1\r\n>>> ", 3.0) == (
        b"for i in range(2):\r\n...     print(i)\r\n...     \r\n...     \r\n... \r\n0\r\n1\r\n>>> "
    )
    s.write(b"x = 6\rx * 7\r")
    assert repl.read_until(b"42\r\n>>> ").endswith(b">>> x * 7\r\n42\r\n>>> ")
    s.write(b"\x05")
    s.write(b"def g():\r    return 'pasted'\r\rprint(g())\r\x04")
    assert repl.read_until(b"pasted\r\n>>> ").startswith(
        b"\r\npaste mode; Ctrl-C to cancel, Ctrl-D to finish\r\n=== def g():\r\n===     return"
    )
    s.write(b"\x04")
    assert repl.read_until(b">>> ").startswith(b"\r\nMPY: soft reboot\r\nMicroPython v1.")


# --- ticks, watchdog, trace ---------------------------------------------------------------


def test_ticks_wrap_soon_after_hard_reset(repl):
    repl.send("import machine\nmachine.reset()")
    repl.read_until(b">>> ", 5.0)  # booted into the friendly REPL
    repl.enter()
    out, err = repl.exec(
        "import time\na = time.ticks_ms(); ua = time.ticks_us(); wa = time.time_ns()\n"
        "while time.ticks_ms() >= a:\n    pass\n"
        "time.sleep_ms(100)\n"
        "b = time.ticks_ms(); ub = time.ticks_us(); wb = time.time_ns()\n"
        "print(a, b, time.ticks_diff(b, a), time.ticks_diff(ub, ua), (wb - wa) // 1000)",
        timeout_s=5.0,
    )
    assert err == ""
    a, b, d_ms, d_us, wall_us = (int(v) for v in out.split())
    assert TICKS_PERIOD - 1500 <= a < TICKS_PERIOD  # started 1.5 s before the wrap
    assert b < a  # wrapped
    assert abs(d_ms - wall_us / 1000) <= 3
    assert abs(d_us - wall_us) <= 3000


def test_watchdog_resets_an_unfed_board(emu, repl):
    out, err = repl.exec(
        "import machine, time\npwm = machine.PWM(machine.Pin(2), freq=1000, duty_u16=32768)\n"
        "wdt = machine.WDT(timeout=300)\n"
        "for i in range(8):\n    time.sleep_ms(100)\n    wdt.feed()\nprint('fed', i)",
        timeout_s=5.0,
    )
    assert (out, err) == ("fed 7\r\n", "")
    t0 = time.monotonic()
    # Unfed now: the board resets by itself and boots into the friendly REPL.
    repl.read_until(b'Type "help()" for more information.\r\n>>> ', 3.0)
    assert time.monotonic() - t0 < 1.0
    repl.enter()
    assert repl.exec("import machine\nprint(machine.reset_cause() == machine.WDT_RESET)")[0] == (
        "True\r\n"
    )
    rows = wait_for_rows(emu.trace, lambda r: r["event"] == "reset" and r["detail"] == "wdt")
    assert rows
    t_reset = float(rows[-1]["t_s"])
    pin2 = [r for r in read_csv(emu.trace) if r["event"] == "pwm" and r["pin"] == "2"]
    assert any(r["value"] == "0.500008" for r in pin2)
    # The PWM went to 0 when the watchdog fired, before the reboot.
    off = [r for r in pin2 if r["detail"] == "wdt"]
    assert off and off[-1]["value"] == "0.000000" and float(off[-1]["t_s"]) <= t_reset


def test_timer_calls_back_periodically(repl):
    out, err = repl.exec(
        "import machine, time\nn = [0]\n"
        "def tick(t):\n    n[0] += 1\n"
        "t = machine.Timer(period=20, mode=machine.Timer.PERIODIC, callback=tick)\n"
        "time.sleep_ms(400)\nt.deinit()\nk = n[0]\ntime.sleep_ms(100)\nprint(k, n[0] - k)",
        timeout_s=3.0,
    )
    assert err == ""
    fired, after = (int(v) for v in out.split())
    assert 12 <= fired <= 21  # 400 ms / 20 ms, with scheduling slack
    assert after <= 1  # deinit stops it


def test_trace_sniffs_frames_both_ways(emu, repl):
    request = codec.encode_frame("STATUS", 41, 1000, {"session": 7})
    reply = codec.encode_frame("ACK", 9, 1234, {"ack_type": 0x0A, "ack_seq": 41, "state": 2})
    repl.send(
        "import sys, micropython\nmicropython.kbd_intr(-1)\n"
        "got = sys.stdin.buffer.read(%d)\nsys.stdout.buffer.write(%r)" % (len(request), reply)
    )
    repl.s.write(request)
    # The frame may hold 0x04 bytes, so read up to the end markers by hand.
    assert repl.read_until(b"\x00\x04\x04>", 3.0) == reply + b"\x04\x04>"
    rows = wait_for_rows(emu.trace, lambda r: r["event"] == "frame" and r["seq"] in ("41", "9"))
    got = {(r["dir"], r["msg"], r["seq"]) for r in rows}
    assert got == {("rx", "STATUS", "41"), ("tx", "ACK", "9")}
    states = [r for r in read_csv(emu.trace) if r["event"] == "state"]
    assert states[-1]["value"] == "2" and states[-1]["detail"].startswith("ARMED")


# --- in-process board, plant interface, pure functions ---------------------------------------


class MirrorPlant:
    """Feeds pin 2's duty back as the GPIO26 ADC reading."""

    def __init__(self) -> None:
        self.steps = 0

    def step(self, dt_s: float, board_io: BoardIO) -> None:
        self.steps += 1
        board_io.set_adc(26, round(board_io.pwm_duty(2) * 65535))


def test_in_process_board_plant_io_and_no_module_leak(tmp_path):
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "__init__.py").write_text("from . import sub\n")
    (tmp_path / "pkg" / "sub.py").write_text("M = 'sub'\n")
    (tmp_path / "flashmod.py").write_text("N = 7\n")
    plant = MirrorPlant()
    board = Board(tmp_path, plant=plant, plant_hz=500).start()
    r = RawRepl(board.port_path)
    try:
        r.enter()
        assert r.exec("import flashmod, pkg\nprint(flashmod.N, pkg.sub.M)") == ("7 sub\r\n", "")
        assert "flashmod" not in sys.modules and "pkg" not in sys.modules
        r.exec("import machine\np = machine.PWM(machine.Pin(2))\np.duty_u16(16384)")
        assert board.outputs()[2] == pytest.approx(16384 / 65535)
        time.sleep(0.05)
        out, _ = r.exec("import machine\nprint(machine.ADC(26).read_u16())")
        assert int(out) == 16384
        _, err = r.exec("p.duty_u16(70000)")
        assert "ValueError" in err
        assert plant.steps > 10
    finally:
        r.close()
        board.stop()
    assert board.outputs()[2] == 0.0  # stop drives outputs safe


class FakeSim:
    def __init__(self) -> None:
        self.theta_rad = (0.1, 0.2)
        self.calls: list[tuple[list[float], list[float]]] = []

    def step(self, dt_s, pump_duty, vent_open) -> None:
        self.calls.append((list(pump_duty), list(vent_open)))


class FixedIO:
    def __init__(self, duties: dict[int, float]) -> None:
        self.duties = duties

    def pwm_duty(self, pin: int) -> float:
        return self.duties.get(pin, 0.0)

    def set_adc(self, pin: int, u16: int) -> None:
        pass


def test_channel_adapter_maps_pins_to_channels():
    from device import board_config as cfg

    config = {k: getattr(cfg, k) for k in dir(cfg) if k.isupper()}
    duties = {cfg.PUMP_PINS[1]: 0.25, cfg.VALVE_PINS[1]: 1.0, cfg.VALVE_PINS[3]: 0.4}
    sim = FakeSim()
    ChannelAdapter(sim, config).step(0.001, FixedIO(duties))  # type: ignore[arg-type]
    pump, vent = sim.calls[0]
    assert pump == [0.0, 0.25, 0.0, 0.0]
    if cfg.VALVE_ENERGISED_VENTS:
        assert vent == [0.0, 1.0, 0.0, 0.4]
    else:  # normally-open vents: an energised valve holds pressure
        assert vent == pytest.approx([1.0, 0.0, 1.0, 0.6])


def test_populate_flash_copies_the_manifest_only(tmp_path):
    from device import manifest

    repo = tmp_path / "repo"
    extras = ("protocol/README.md", "protocol/dump.py", "device/manifest.py", "device/notes.py")
    for rel in manifest.FIRMWARE + extras:
        (repo / rel).parent.mkdir(parents=True, exist_ok=True)
        (repo / rel).write_text("# %s\n" % rel)
    flash = tmp_path / "flash"
    flash.mkdir()
    written = populate_flash(flash, repo)
    files = sorted(str(p.relative_to(flash)) for p in flash.rglob("*") if p.is_file())
    assert files == sorted([*manifest.FIRMWARE, "main.py"])
    assert sorted(w.lstrip("/") for w in written) == files
    assert (flash / "main.py").read_text() == "# device/main.py\n"


def test_ticks_arithmetic_matches_micropython_semantics():
    rng = random.Random(3)
    half = TICKS_PERIOD // 2
    for _ in range(2000):
        t = rng.randrange(TICKS_PERIOD)
        d = rng.randrange(-half + 1, half)
        later = ticks_add(t, d)
        assert 0 <= later < TICKS_PERIOD
        assert ticks_diff(later, t) == d
        assert ticks_diff(t, later) == -d
    assert ticks_add(TICKS_PERIOD - 1, 1) == 0
    assert ticks_diff(0, TICKS_PERIOD - 1) == 1
    with pytest.raises(OverflowError):
        ticks_add(0, half)
    with pytest.raises(TypeError):
        ticks_diff(1.0, 0)  # a tick count stored in a float is refused


def test_exception_text_matches_micropython():
    assert exception_line(OSError(2, "ENOENT")) == "OSError: [Errno 2] ENOENT"
    assert exception_line(FileNotFoundError(2, "No such file")) == "OSError: [Errno 2] ENOENT"
    assert exception_line(OSError(39)) == "OSError: 39"
    assert exception_line(KeyboardInterrupt()) == "KeyboardInterrupt: "
    assert exception_line(KeyError("k")) == "KeyError: k"
    assert exception_line(ValueError(1, 2)) == "ValueError: (1, 2)"
    assert (
        exception_line(NameError("name 'q' is not defined")) == "NameError: name 'q' isn't defined"
    )


def test_continue_with_input_follows_micropython():
    assert continue_with_input("for i in x:")
    assert continue_with_input("for i in x:\n    print(i)\n    ")
    assert not continue_with_input("for i in x:\n    print(i)\n")
    assert continue_with_input("f(1,")
    assert continue_with_input("s = '''abc")
    assert not continue_with_input("x = 1")
    assert not continue_with_input("iffy = 1")
    assert continue_with_input("@decorator")


def test_emulator_rejects_a_missing_flash_folder(tmp_path):
    from host.emulator import EmulatorStartError

    with pytest.raises(EmulatorStartError, match="no such folder"):
        start_emulator(tmp_path, extra_args=["--flash", str(tmp_path / "nope")], timeout_s=10)


def test_pty_is_a_real_serial_port(emu):
    # pyserial opens it like hardware, and a stray open/close does not disturb the board.
    with serial.Serial(emu.port, 115200, timeout=0.1) as s:
        s.write(b"\r\x03\x02")
        time.sleep(0.2)
        assert b">>> " in s.read(4096)
    assert Path(emu.port).exists()
