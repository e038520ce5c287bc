"""Which files are the firmware, and which of them may touch the hardware.

``device/manifest.py`` is the one list of what ships; ``flash``, the emulator and
``tools/check_device.py`` all read it. ``device/hal.py`` is the only board module
that imports ``machine``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from device import manifest
from host.emulator.vfs import populate_flash
from host.link.flash import flash_files
from tests.support.mpy_runner import load_check_device

REPO = Path(__file__).resolve().parents[2]
HARDWARE_MODULES = {"machine", "umachine"}


def machine_imports(source: str, filename: str = "<src>") -> list[int]:
    """Line numbers where ``source`` imports ``machine`` (or ``umachine``) in any form."""
    lines = []
    for node in ast.walk(ast.parse(source, filename)):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            names = [node.module or ""]
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id == "__import__"
            and node.args
            and isinstance(node.args[0], ast.Constant)
        ):
            names = [str(node.args[0].value)]
        else:
            continue
        if any(n.partition(".")[0] in HARDWARE_MODULES for n in names):
            lines.append(node.lineno)
    return lines


@pytest.mark.parametrize(
    "source, found",
    [
        ("import machine\n", [1]),
        ("import os, umachine as m\n", [1]),
        ("def f():\n    from machine import Pin\n", [2]),
        ("m = __import__('machine')\n", [1]),
        ("import machinery\nfrom device import machine_names\n", []),
        ("from . import machine\n", []),  # a sibling module of that name, not the port's
    ],
)
def test_machine_import_finder(source, found):
    assert machine_imports(source) == found


def test_only_hal_imports_machine():
    board_modules = sorted((REPO / "device").glob("*.py"))
    assert REPO / "device" / "hal.py" in board_modules and len(board_modules) > 3
    offenders = {
        path.name: lines
        for path in board_modules
        if path.name != "hal.py" and (lines := machine_imports(path.read_text(), str(path)))
    }
    assert offenders == {}, "only device/hal.py may import machine"
    assert machine_imports((REPO / "device" / "hal.py").read_text())  # the seam is real


# --- the manifest ---------------------------------------------------------------------


def _firmware_folder_files() -> set[str]:
    return {
        p.relative_to(REPO).as_posix()
        for folder in manifest.FOLDERS
        for p in (REPO / folder).rglob("*.py")
        if "__pycache__" not in p.parts
    }


def test_every_board_side_file_is_either_firmware_or_host_only():
    firmware, host_only = set(manifest.FIRMWARE), set(manifest.HOST_ONLY)
    assert len(firmware) == len(manifest.FIRMWARE) and not firmware & host_only
    assert firmware | host_only == _firmware_folder_files()
    assert manifest.MAIN in firmware
    assert all(p.partition("/")[0] in manifest.FOLDERS for p in firmware)


def test_host_tools_are_not_flashed():
    shipped = {repo for repo, _ in manifest.board_files()}
    for tool in ("protocol/__main__.py", "protocol/dump.py", "protocol/spec.py"):
        assert tool not in shipped
    # a host-only tool needs what the board lacks; a flashed file must not
    for path in shipped:
        tree = ast.parse((REPO / path).read_text())
        imported = {
            a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names
        } | {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
        assert not imported & {"argparse", "json", "pathlib", "typing"}, path


def test_emulated_flash_holds_what_flash_copies(tmp_path):
    flash = tmp_path / "flash"
    flash.mkdir()
    written = populate_flash(flash, REPO)
    on_flash = sorted(p.relative_to(flash).as_posix() for p in flash.rglob("*") if p.is_file())
    pairs = flash_files(False, tmp_path / "build")
    flashed = sorted(remote.removeprefix(":") for _, remote in pairs)
    assert on_flash == flashed == sorted(w.removeprefix("/") for w in written)
    assert "main.py" in flashed and "protocol/dump.py" not in flashed
    for local, remote in pairs:  # the same bytes, too
        assert (flash / remote.removeprefix(":")).read_bytes() == local.read_bytes()


def test_check_device_checks_the_manifest(tmp_path):
    cd = load_check_device()
    checked = {p.relative_to(REPO).as_posix() for p in cd.python_sources(REPO, manifest.FOLDERS)}
    assert checked == set(manifest.FIRMWARE)
    assert cd.unlisted_files(REPO, manifest.FOLDERS) == []
    (tmp_path / "device").mkdir()
    (tmp_path / "protocol").mkdir()
    (tmp_path / "device" / "stray.py").write_text("x = 1\n")
    assert [p.path for p in cd.unlisted_files(tmp_path, manifest.FOLDERS)] == ["device/stray.py"]
