"""A non-editable install, as a lab gets from ``pip install .``: the wheel alone must work.

The wheel is built from this checkout and installed without dependencies into a fresh
venv whose only other path is the dev venv's site-packages (a ``.pth`` line, which does
not run the editable install's hook), and every command runs from a folder outside the
checkout, so nothing can come from the source tree.
"""

from __future__ import annotations

import json
import os
import site
import subprocess
import sys
import time
import venv
import zipfile
from pathlib import Path

import pytest

from device import manifest

pytestmark = pytest.mark.realtime  # against the wall clock: tests/conftest.py

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("installed")
    wheels = root / "wheels"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation"]
        + ["--wheel-dir", str(wheels), str(REPO)],
        check=True,
        cwd=root,
    )
    (wheel,) = wheels.glob("softwear-*.whl")
    env_dir = root / "venv"
    venv.create(env_dir, with_pip=False)
    py = env_dir / "bin" / "python"
    purelib = subprocess.run(
        [py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    # The dependencies (numpy, scipy, ...) from the dev venv, after the wheel's own files.
    (Path(purelib) / "zz_deps.pth").write_text(site.getsitepackages()[0] + "\n")
    subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(py), "install", "--quiet", "--no-deps"]
        + [str(wheel)],
        check=True,
        cwd=root,
    )
    return env_dir


def _run(env_dir: Path, *args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return subprocess.run(
        [str(env_dir / "bin" / "softwear"), *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
        timeout=120,
    )


def test_wheel_carries_the_rig_and_every_board_file(tmp_path: Path) -> None:
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation"]
        + ["--wheel-dir", str(tmp_path), str(REPO)],
        check=True,
        cwd=tmp_path,
    )
    (wheel,) = tmp_path.glob("softwear-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert "host/paper-rig.toml" in names
    missing = [rel for rel, _ in manifest.board_files() if rel not in names]
    assert missing == []


def test_installed_points_json_runs_outside_the_checkout(installed: Path, tmp_path: Path) -> None:
    where = subprocess.run(
        [str(installed / "bin" / "python"), "-c", "import host; print(host.__file__)"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        check=True,
    ).stdout
    assert str(installed) in where and str(REPO) not in where
    r = _run(installed, "points", "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    points = json.loads(r.stdout)
    assert [p["name"] for p in points][:9] == [f"P{i}" for i in range(9)]
    # Usage names the command the user typed.
    r = _run(installed, "points", "--bogus", cwd=tmp_path)
    assert r.returncode == 2 and "softwear points" in r.stderr


def test_installed_rig_init_copies_the_packaged_rig(installed: Path, tmp_path: Path) -> None:
    r = _run(installed, "rig-init", "lab.toml", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "lab.toml").read_bytes() == (REPO / "host" / "paper-rig.toml").read_bytes()


def test_installed_emulate_serves_a_board(installed: Path, tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    proc = subprocess.Popen(
        [str(installed / "bin" / "softwear"), "emulate"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
        env=env,
    )
    try:
        assert proc.stdout is not None
        port = None
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            if line.startswith("PORT "):
                port = line.split()[1]
            if line.startswith("READY"):
                break
        assert port is not None, proc.stderr.read() if proc.poll() is not None else "no PORT"
        r = _run(installed, "status", "--port", port, "--json", cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        status = json.loads(r.stdout)
        assert status["protocol_match"] is True
    finally:
        proc.terminate()
        proc.wait(timeout=20)
