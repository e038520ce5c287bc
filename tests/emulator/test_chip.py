"""The emulated RP2040 (host.chip): stock MicroPython v1.23.0 booted on rp2040js, checked
against facts that do not come from the driver itself.

One chip boots per test process with a tiny test ``main.py`` (not the project firmware)
beside the manifest's ``.mpy`` files and a viper module; about a second of chip time in all.
The facts: the raw REPL computes ``1 + 1``; ``duty_u16(32768)`` at 1 kHz is CC = 32258 of
TOP + 1 = 64516 in the slice's registers (MicroPython: ``cc = duty * (top + 1) // 65535``;
TOP 64515 and DIV 1 + 15/16 are 1 kHz from 125 MHz); ``time.ticks_us()`` is the chip time
at which its bytes left; a second chip fed the same bytes at the same chip times sends the
same bytes at the same nanoseconds; an mpy-cross ``@viper`` function runs; ``os.listdir()``
is the image's; a watchdog left unfed resets the chip, ``machine.reset_cause()`` says so and
``os.urandom`` draws other bytes than before.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from host import mpy
from host.chip import (
    Chip,
    ChipError,
    ChipSetupError,
    RawRepl,
    ReplError,
    RunResult,
    build_image,
    check_setup,
    manifest_files,
    read_image,
)
from host.chip.driver import DEFAULT_UF2
from host.link import flash as flash_module

try:
    check_setup()
    SETUP_MISSING = ""
except ChipSetupError as exc:
    SETUP_MISSING = str(exc)
needs_chip = pytest.mark.skipif(bool(SETUP_MISSING), reason=SETUP_MISSING)
needs_mpy_cross = pytest.mark.skipif(not mpy.available(), reason="mpy-cross is not installed")

TEST_MAIN = b"import time\nprint('test main up at', time.ticks_us())\n"

VIPER = b"""\
import micropython

@micropython.viper
def total(buf) -> int:
    p = ptr8(buf)
    s = 0
    for i in range(int(len(buf))):
        s += p[i]
    return s
"""

# Fed to the chip at fixed chip times: into the raw REPL, then one program. The REPL's
# bytes, the PWM latch and the printed ticks_us must come out the same on every chip.
SCRIPT_PROGRAM = (
    b"import machine, time\n"
    b"p = machine.PWM(machine.Pin(2))\np.freq(1000)\np.duty_u16(32768)\n"
    b"print('t', time.ticks_us())\n\x04"
)


def scripted_boot(chip: Chip) -> list[RunResult]:
    """Power-on to a program run in the raw REPL, 1 ms at a time: 60 ms of chip time."""
    chip.write(b"\r\x03\x03\x01")
    results = [chip.run_us(1000) for _ in range(30)]
    chip.write(SCRIPT_PROGRAM)
    results += [chip.run_us(1000) for _ in range(30)]
    return results


def sent_at(results: list[RunResult], text: bytes) -> tuple[int, int]:
    """(byte offset just past ``text`` in the USB output, chip ns of the packet carrying it)."""
    stream = b"".join(r.usb for r in results)
    end = stream.index(text) + len(text)
    offset = 0
    for r in results:
        for t_ns, n in r.usb_chunks:
            offset += n
            if offset >= end:
                return end, t_ns
    raise AssertionError(f"{text!r} not in the packets")


@pytest.fixture(scope="module")
def image_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    if not mpy.available():
        pytest.skip("mpy-cross is not installed")
    build = tmp_path_factory.mktemp("chip-image")
    (build / "vip.py").write_bytes(VIPER)
    mpy.compile_mpy(build / "vip.py", build / "vip.mpy", "vip.py")
    extra = {"main.py": TEST_MAIN, "vip.mpy": (build / "vip.mpy").read_bytes()}
    return manifest_files(compiled=True, build=build, extra=extra)


class Booted:
    def __init__(self, chip: Chip, boot: list[RunResult]) -> None:
        self.chip = chip
        self.boot = boot
        self.repl = RawRepl(chip)


@pytest.fixture(scope="module")
def booted(image_files: dict[str, bytes]):
    if SETUP_MISSING:
        pytest.skip(SETUP_MISSING)
    with Chip(fs_image=build_image(image_files)) as chip:
        boot = scripted_boot(chip)
        chip.read()
        yield Booted(chip, boot)


# ---------------------------------------------------------------- no chip needed


def test_image_holds_what_flash_puts_on_a_board(tmp_path: Path) -> None:
    files = manifest_files(compiled=False, build=tmp_path / "image")
    pairs = flash_module.flash_files(compiled=False, build=tmp_path / "flash")
    assert files == {remote.removeprefix(":"): local.read_bytes() for local, remote in pairs}
    assert read_image(build_image(files)) == files


@needs_mpy_cross
def test_compiled_image_holds_what_flash_mpy_puts_on_a_board(
    tmp_path: Path, image_files: dict[str, bytes]
) -> None:
    pairs = flash_module.flash_files(compiled=True, build=tmp_path / "flash")
    flashed = {remote.removeprefix(":"): local.read_bytes() for local, remote in pairs}
    assert set(image_files) == set(flashed) | {"vip.mpy"}
    assert all(image_files[path] == data for path, data in flashed.items() if path != "main.py")


def test_image_replaces_a_manifest_source_and_adds_files(tmp_path: Path) -> None:
    config = b"REPL_PIN = 14\n"
    files = manifest_files(
        compiled=False,
        build=tmp_path,
        sources={"device/board_config.py": config},
        extra={"main.py": b"pass\n", "data/x.bin": b"\x00\xff"},
    )
    assert files["device/board_config.py"] == config
    assert files["main.py"] == b"pass\n"
    assert read_image(build_image(files))["data/x.bin"] == b"\x00\xff"


# ---------------------------------------------------------------- the booted chip


@needs_chip
def test_raw_repl_answers(booted: Booted) -> None:
    assert booted.repl.exec("print(1 + 1)") == "2\r\n"
    with pytest.raises(ReplError, match="ZeroDivisionError"):
        booted.repl.exec("1 // 0")


@needs_chip
def test_pwm_duty_reads_back_from_the_slice_registers(booted: Booted) -> None:
    # The scripted boot set GP2 to duty_u16(32768) at 1 kHz.
    gp2, gp3, gp4 = booted.chip.pins([2, 3, 4])
    assert gp2.function == 4 and gp2.pwm is not None
    assert gp2.pwm.slice == 1 and gp2.pwm.channel == "A" and gp2.pwm.enabled
    assert gp2.pwm.top + 1 == 64516
    assert abs(gp2.pwm.compare - 0.5 * (gp2.pwm.top + 1)) <= 1
    assert gp2.pwm.frequency_hz == pytest.approx(1000.0, rel=1e-3)
    assert gp2.duty == pytest.approx(0.5, abs=1 / 64516)
    assert (gp3.duty, gp4.duty) == (0, 0)  # GP3 shares the slice, channel B never driven
    changes = [c for r in booted.boot for c in r.pwm if c.gpio == 2]
    assert len(changes) == 1 and changes[0].duty == gp2.duty
    assert 0 < changes[0].t_ns < booted.boot[-1].t_ns


@needs_chip
def test_a_plain_output_and_an_input(booted: Booted) -> None:
    chip, repl = booted.chip, booted.repl
    repl.exec("import machine\nmachine.Pin(6, machine.Pin.OUT).value(1)")
    assert chip.duties([6]) == {6: 1}
    chip.set_input(14, True)
    assert repl.exec("print(machine.Pin(14, machine.Pin.IN).value())") == "1\r\n"
    chip.set_input(14, False)
    assert repl.exec("print(machine.Pin(14).value())") == "0\r\n"


@needs_chip
def test_adc_reads_the_value_set(booted: Booted) -> None:
    booted.chip.set_adc(0, 2048)
    out = booted.repl.exec("import machine\nprint(machine.ADC(26).read_u16())")
    assert abs(int(out) - 2048 * 65535 / 4095) <= 16  # 12 bits scaled to 16


@needs_chip
def test_ticks_us_is_the_chip_clock(booted: Booted) -> None:
    first = re.search(rb"t (\d+)", b"".join(r.usb for r in booted.boot))
    assert first is not None
    _, sent_ns = sent_at(booted.boot, first.group(0))
    assert 0 <= sent_ns / 1000 - int(first.group(1)) < 1000

    chip = booted.chip
    chip.run_us(200_000)
    chip.write(b"print('t', time.ticks_us())\x04")
    later = [chip.run_us(1000) for _ in range(5)]
    second = re.search(rb"t (\d+)", b"".join(r.usb for r in later))
    assert second is not None
    _, sent2_ns = sent_at(later, second.group(0))
    board_delta = int(second.group(1)) - int(first.group(1))
    assert abs(board_delta - (sent2_ns - sent_ns) / 1000) < 1000
    assert board_delta > 200_000
    booted.repl.read_until(b"\x04>", 100_000)
    chip.read()


@needs_chip
def test_same_inputs_same_bytes_at_the_same_nanoseconds(
    booted: Booted, image_files: dict[str, bytes]
) -> None:
    with Chip(fs_image=build_image(image_files)) as twin:
        again = scripted_boot(twin)
    assert b"raw REPL; CTRL-B to exit\r\n>OK" in b"".join(r.usb for r in again)
    assert again == booted.boot


@needs_chip
def test_a_viper_mpy_from_mpy_cross_runs(booted: Booted) -> None:
    out = booted.repl.exec("import vip\nprint(vip.total(b'\\x01\\x02\\x03\\xff'))")
    assert out == "261\r\n"


@needs_chip
def test_listdir_shows_the_image(booted: Booted, image_files: dict[str, bytes]) -> None:
    out = booted.repl.exec("import os\nprint(sorted(os.listdir()), sorted(os.listdir('device')))")
    top = sorted({path.split("/")[0] for path in image_files})
    device = sorted(p.split("/")[1] for p in image_files if p.startswith("device/"))
    assert out == f"{top} {device}\r\n"


@needs_chip
def test_host_bytes_beyond_the_usb_fifo_arrive(booted: Booted) -> None:
    payload = "x = '" + "ab" * 1500 + "'\nprint(len(x))"  # 3 KB: six times the CDC FIFO
    assert booted.repl.exec(payload) == "3000\r\n"


@needs_chip
def test_watchdog_scratch_registers_read_through_mem32(booted: Booted) -> None:
    booted.repl.exec("import machine\nmachine.mem32[0x40058014] = 0x5EED1234")
    assert booted.chip.mem32(0x4005800C, 3)[2] == 0x5EED1234


@needs_chip
def test_an_unfed_watchdog_resets_the_chip(booted: Booted) -> None:
    chip, repl = booted.chip, booted.repl
    chip.events()
    drawn = repl.exec("import machine, os\nprint(os.urandom(8))\nw = machine.WDT(timeout=100)")
    fired_from = chip.now_ns
    run = chip.run_us(150_000)
    kinds = [(e.kind, e.detail) for e in chip.events()]
    assert ("watchdog", "timer") in kinds and ("reset", "watchdog timer") in kinds
    reset_ns = next(e.t_ns for e in run.events if e.kind == "reset")
    # timeout=100 ms from the WDT(), which came at most one REPL poll before fired_from
    assert 100_000_000 - 2_100_000 <= reset_ns - fired_from <= 100_100_000
    assert (reset_ns, 2, 0) in [(c.t_ns, c.gpio, c.duty) for c in run.pwm]  # GP2 off with it
    assert chip.status()["resets"] == 1
    repl.enter()
    assert repl.exec("import machine\nprint(machine.reset_cause() == machine.WDT_RESET)") == (
        "True\r\n"
    )
    assert repl.exec("import os\nprint(os.urandom(8))") != drawn  # a new boot, other bytes


# ---------------------------------------------------------------- errors


@pytest.mark.skipif(
    bool(SETUP_MISSING) and "no MicroPython image" not in SETUP_MISSING, reason=SETUP_MISSING
)
def test_errors_say_what_is_missing_or_what_the_driver_said(tmp_path: Path) -> None:
    with pytest.raises(ChipSetupError, match="build_firmware.sh"):
        check_setup(tmp_path / "absent.uf2")
    bad = tmp_path / "bad.uf2"
    bad.write_bytes(b"\x00" * 100)
    with pytest.raises(ChipError, match="not a multiple of 512"):
        Chip(uf2=bad)
    assert DEFAULT_UF2.name == "micropython-v1.23.0-RPI_PICO.uf2"


@needs_chip
def test_the_profile_counts_instructions_per_pc_and_a_watched_pcs_callers(
    booted: Booted,
) -> None:
    chip, repl = booted.chip, booted.repl
    chip.profile(True)
    repl.exec("for i in range(3000):\n    pass")
    counts = chip.profile(False)
    assert sum(counts.values()) > 30_000 and min(counts) >= 0  # 3000 bytecode loops at least
    hot = max(counts, key=counts.__getitem__)
    assert 0x10000000 <= hot < 0x10200000 or 0x20000000 <= hot < 0x20042000  # flash or SRAM
    chip.profile(True, watch=hot)
    repl.exec("for i in range(3000):\n    pass")
    watched = chip.profile(False)
    assert hot not in watched  # counted by its callers instead, as -LR
    callers = {-k: n for k, n in watched.items() if k < 0}
    assert callers and all(0x10000000 <= pc < 0x20042000 for pc in callers)
    assert chip.profile(False) == {}  # off: nothing counted
