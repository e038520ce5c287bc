"""``flash`` leaves a board holding exactly the manifest and running: the emulated board
driven by the real ``mpremote``, the emulator's flash folder the independent record.

What the board imports is asked of the board itself (``__file__`` of a module, over
mpremote), so a ``.py`` left beside a ``.mpy`` -- which MicroPython imports first --
would show.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from device import manifest
from host.cli import main
from host.emulator import start_emulator
from host.errors import BoardError
from host.link import flash as flash_module
from host.link.reset import await_firmware
from host.rig import load_rig
from protocol import codec
from tests.support.emulator_fixtures import run_mpremote
from tests.system.test_host_run import make_flash

pytestmark = pytest.mark.realtime  # against the wall clock: tests/conftest.py


def expected_files(compiled: bool) -> set[str]:
    """The board paths the manifest says a flash holds (main.py always as source)."""
    out = set()
    for _rel, remote in manifest.board_files():
        if compiled and Path(remote).name != "main.py":
            remote = remote[: -len(".py")] + ".mpy"
        out.add(remote)
    return out


def code_files(flash: Path) -> set[str]:
    """Every .py/.mpy on the emulated flash, by board path."""
    return {
        p.relative_to(flash).as_posix()
        for p in flash.rglob("*")
        if p.is_file() and p.suffix in (".py", ".mpy")
    }


def imported_from(port: str, module: str) -> str:
    """The file the board imports ``module`` from (after the firmware left for the REPL)."""
    assert main(["repl", "--port", port]) == 0
    res = run_mpremote(port, "exec", f"import {module} as m; print(m.__file__)")
    assert res.returncode == 0, res.stdout + res.stderr
    return res.stdout.strip()


def flash(port: str, capsys, *extra: str) -> str:
    assert main(["flash", "--port", port, *extra]) == 0, capsys.readouterr().err
    return capsys.readouterr().out


def test_flash_then_flash_mpy_leaves_exactly_the_manifests_mpy_and_answers_hello(tmp_path, capsys):
    with start_emulator(tmp_path, extra_args=["--blank"]) as emu:
        assert emu.flash is not None
        (emu.flash / "data").mkdir()
        (emu.flash / "data" / "run.csv").write_text("t,x\n")  # a user's: stays
        (emu.flash / "lib").mkdir()
        (emu.flash / "lib" / "theirs.py").write_text("X = 1\n")  # outside the manifest's
        out = flash(emu.port, capsys, "--py")
        assert code_files(emu.flash) - {"lib/theirs.py"} == expected_files(False)
        assert "answers: protocol hash" in out

        (emu.flash / "device" / "retired.py").write_text("X = 1\n")  # left the manifest
        (emu.flash / "boot.py").write_text("X = 1\n")  # a top-level .py: the manifest's
        out = flash(emu.port, capsys)  # .mpy: the default
        assert code_files(emu.flash) - {"lib/theirs.py"} == expected_files(True)
        assert "device/retired.py" in out and "boot.py" in out
        assert (emu.flash / "data" / "run.csv").read_text() == "t,x\n"
        assert (emu.flash / "lib" / "theirs.py").is_file()
        for name in expected_files(True) - {"main.py", "device/main.py"}:
            assert (emu.flash / name).read_bytes()[:2] == b"M\x06", name  # mpy v6
        # the board answered HELLO with this host's hash, running the .mpy files
        assert "answers: protocol hash" in out and "(this host's)" in out
        assert imported_from(emu.port, "device.pd") == "device/pd.mpy"


def test_flash_mpy_then_py_flash_leaves_no_mpy(tmp_path, capsys):
    with start_emulator(tmp_path, extra_args=["--blank"]) as emu:
        assert emu.flash is not None
        flash(emu.port, capsys, "--mpy")
        assert code_files(emu.flash) == expected_files(True)
        # a leftover skip-the-firmware-once flag would keep the flashed board at the REPL
        (emu.flash / flash_module.SKIP_FLAG).write_text("")
        out = flash(emu.port, capsys, "--py")
        assert flash_module.SKIP_FLAG in out and not (emu.flash / flash_module.SKIP_FLAG).exists()
        assert code_files(emu.flash) == expected_files(False)
        assert not list(emu.flash.rglob("*.mpy")) and "protocol/codec.mpy" in out
        assert imported_from(emu.port, "device.pd") == "device/pd.py"


def test_a_py_beside_its_mpy_is_what_the_board_imports(tmp_path, capsys):
    # what `flash --mpy` after `flash` left before it removed what the manifest does not list
    with start_emulator(tmp_path, extra_args=["--blank"]) as emu:
        assert emu.flash is not None
        flash(emu.port, capsys, "--mpy")
        (emu.flash / "device" / "pd.py").write_bytes(Path("device/pd.py").read_bytes())
        assert imported_from(emu.port, "device.pd") == "device/pd.py"


def test_a_mpy_not_built_from_this_tree_stops_the_firmware_and_flash_says_why(tmp_path, capsys):
    from host import mpy

    with start_emulator(tmp_path, extra_args=["--blank"]) as emu:
        assert emu.flash is not None
        flash(emu.port, capsys, "--mpy")
        assert main(["repl", "--port", emu.port]) == 0
        other = tmp_path / "pd.py"
        other.write_text(Path("device/pd.py").read_text() + "\nOTHER = 1\n")
        mpy.compile_mpy(other, emu.flash / "device" / "pd.mpy", "device/pd.py")
        assert run_mpremote(emu.port, "reset").returncode == 0
        with pytest.raises(BoardError) as err:
            await_firmware(emu.port, load_rig(None), timeout_s=4.0)
    text = str(err.value)
    assert "did not answer HELLO" in text and "\n" not in text
    assert "device/pd.mpy was not built from this tree's source" in text


def test_a_mpy_of_another_format_is_refused_as_on_the_board(tmp_path, capsys):
    with start_emulator(tmp_path, extra_args=["--blank"]) as emu:
        assert emu.flash is not None
        good = Path("device/pd.py").read_bytes()
        (emu.flash / "device").mkdir()
        (emu.flash / "device" / "__init__.py").write_text("")
        cases = {
            b"M\x05\x00\x1f": "incompatible .mpy file",  # version 5 (MicroPython 1.12-1.18)
            b"M\x06\x00\x3f": "incompatible .mpy file",  # 63-bit small ints
            b"M\x06\x1f\x1f": "incompatible .mpy arch",  # armv7emsp native code
        }
        for header, why in cases.items():
            (emu.flash / "device" / "pd.mpy").write_bytes(header + good)
            res = run_mpremote(emu.port, "exec", "import device.pd")
            assert f"ValueError: {why}" in res.stdout + res.stderr, header


def test_flash_names_a_board_of_another_protocol(tmp_path):
    folder = make_flash(
        tmp_path / "flash",
        {"protocol/table.py": ('"%/rad", 1, 0.0, 100000.0', '"%/radian", 1, 0.0, 100000.0')},
    )
    with start_emulator(tmp_path, extra_args=["--flash", str(folder)]) as emu:
        with pytest.raises(BoardError) as err:
            await_firmware(emu.port, load_rig(None), timeout_s=5.0)
    text = str(err.value)
    mine = "0x%08x" % codec.protocol_hash()
    assert f"this host {mine}: " in text and "flash again" in text
    assert text.count("hash 0x") == 1 and "runs protocol hash 0x" in text


def test_the_skip_flag_flash_removes_is_the_one_main_py_reads():
    import ast

    tree = ast.parse(Path("device/main.py").read_text())
    flag = next(
        n.value.value
        for n in tree.body
        if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", "") == "REPL_FLAG"
    )
    assert flag == "/" + flash_module.SKIP_FLAG
