"""Check that the board-side code (device/, protocol/) is MicroPython code, not just Python.

Three independent checks, each installing what it needs on first use (fast afterwards):

- ``--mpy-cross``: compile every ``.py`` with MicroPython's own compiler for the rp2
  target (``-march=armv6m``, RP2040); a syntax MicroPython lacks fails here.
- ``--typecheck``: mypy against the ``micropython-rp2-stubs`` typeshed, so a module,
  function or argument the board does not have is an error.
- ``--micropython``: confirm the Node-hosted MicroPython runner works (imports, heap lock,
  loading an ``.mpy`` made by mpy-cross).

Use::

    python tools/check_device.py all          # or any of --mpy-cross --typecheck --micropython
    python tools/check_device.py setup        # only install (npm ci, stubs, mypy/mpy-cross)

Exit status 0 when every requested check passed, 1 when one found a problem, 2 when a
tool is missing or the command line is wrong.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import json
import os
import runpy
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from fnmatch import fnmatch
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
TOOLS = REPO_ROOT / "tools"
NODE_PROJECT = TOOLS / "micropython"
RUNNER = NODE_PROJECT / "run.mjs"
NODE_PACKAGE = "@micropython/micropython-webassembly-pyscript"
STUB_REQUIREMENTS = TOOLS / "stubs" / "requirements.txt"
MYPY_CONFIG = TOOLS / "stubs" / "mypy.ini"
DEFAULT_STUBS_DIR = REPO_ROOT / "build" / "stubs"
# When this Python lacks them (no dev extras installed), the checks install these into
# build/pytools; the ranges are those of the project's dev extra.
PYTHON_TOOLS = {"mypy": "mypy>=1.10,<3", "mpy_cross": "mpy-cross>=1.22,<2"}
PYTOOLS_DIR = REPO_ROOT / "build" / "pytools"
# device/manifest.py is the one list of what ships to a board; plain data, read by path so
# this script needs nothing installed. Its host-only files (protocol's dump, spec and
# __main__, which use argparse, json...) are never flashed, so never checked.
MANIFEST = runpy.run_path(str(REPO_ROOT / "device" / "manifest.py"))
DEFAULT_DIRS: tuple[str, ...] = tuple(MANIFEST["FOLDERS"])
DEFAULT_EXCLUDE: tuple[str, ...] = tuple(MANIFEST["HOST_ONLY"])
# RP2040 is a Cortex-M0+; only @native/@viper functions depend on it (the RP2350 is armv7emsp).
DEFAULT_MARCH = "armv6m"
# Bump when the typeshed merge below changes, so an old build/stubs is rebuilt.
_MERGE_FORMAT = "1"


class ToolError(RuntimeError):
    """A tool the checks need is missing or failed to install."""


@dataclass(frozen=True)
class Problem:
    """One finding: the file (repo-relative) and what is wrong with it."""

    path: str
    message: str

    def __str__(self) -> str:
        return f"{self.path}: {self.message}"


# ---------------------------------------------------------------- installation


def _run(cmd: Sequence[str], what: str, cwd: Path | None = None) -> None:
    try:
        proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, check=False)
    except FileNotFoundError as exc:
        raise ToolError(f"{what}: {cmd[0]} not found on PATH") from exc
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-15:]
        raise ToolError(f"{what} failed ({proc.returncode}): " + "\n".join(tail))


def node_executable() -> str:
    """Path of ``node``; raises ToolError if Node is not installed."""
    node = shutil.which("node")
    if node is None:
        raise ToolError("node not found on PATH (Node.js >= 18 is needed for the runner)")
    return node


def micropython_installed(project: Path = NODE_PROJECT) -> bool:
    """True when node_modules holds exactly the package version that package-lock.json pins."""
    lock_file = project / "package-lock.json"
    installed = project / "node_modules" / NODE_PACKAGE / "package.json"
    if not lock_file.is_file() or not installed.is_file():
        return False
    lock = json.loads(lock_file.read_text())
    wanted = lock.get("packages", {}).get(f"node_modules/{NODE_PACKAGE}", {}).get("version")
    have = json.loads(installed.read_text()).get("version")
    return wanted is not None and wanted == have


def ensure_micropython(project: Path = NODE_PROJECT) -> Path:
    """Install the pinned MicroPython WebAssembly package (``npm ci``) unless it already is.

    Returns the runner script. Raises ToolError if Node or npm is missing or npm fails.
    """
    node_executable()
    if not micropython_installed(project):
        npm = shutil.which("npm")
        if npm is None:
            raise ToolError("npm not found on PATH (needed once to install the runner)")
        _run(
            [npm, "ci", "--prefix", str(project), "--no-audit", "--no-fund", "--loglevel=error"],
            "npm ci",
        )
        if not micropython_installed(project):
            raise ToolError(f"npm ci ran but {NODE_PACKAGE} is still not installed in {project}")
    return project / "run.mjs"


def _origin(module: str) -> Path | None:
    spec = importlib.util.find_spec(module)
    if spec is None:
        return None
    if spec.origin:
        return Path(spec.origin)
    locations = list(spec.submodule_search_locations or ())
    return Path(locations[0]) if locations else None


def ensure_python_tool(module: str) -> dict[str, str]:
    """Make ``module`` (mypy or mpy_cross) importable; returns the environment to run it with.

    Uses this Python's copy when there is one; otherwise installs it once with
    ``pip install --target build/pytools`` and puts that folder on sys.path and PYTHONPATH.
    """
    env = {k: v for k, v in os.environ.items() if k != "MYPYPATH"}
    target = str(PYTOOLS_DIR)
    origin = _origin(module)
    if origin is None:
        if target not in sys.path:
            sys.path.append(target)
            importlib.invalidate_caches()
        origin = _origin(module)
    if origin is None:
        cmd = [sys.executable, "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
        _run([*cmd, "--target", target, PYTHON_TOOLS[module]], f"pip install {module}")
        importlib.invalidate_caches()
        origin = _origin(module)
        if origin is None:
            raise ToolError(f"{module} still not importable after installing it in {target}")
    if origin.is_relative_to(PYTOOLS_DIR):
        env["PYTHONPATH"] = os.pathsep.join(p for p in (target, env.get("PYTHONPATH")) if p)
    return env


def _stub_stamp() -> str:
    digest = hashlib.sha256(STUB_REQUIREMENTS.read_bytes())
    digest.update(_MERGE_FORMAT.encode())
    return digest.hexdigest()


def ensure_stubs(stubs_dir: Path = DEFAULT_STUBS_DIR) -> Path:
    """Install the rp2 stubs and build a typeshed directory from them; returns that directory.

    ``pip install --target stubs_dir/site`` keeps the stubs out of the venv. The stubs ship a
    reduced typeshed ``stdlib/`` next to the port modules (``machine.pyi``, ``time.pyi``, ...);
    both are merged into ``stubs_dir/typeshed/stdlib`` and the port modules are listed in its
    ``VERSIONS``, so mypy's ``--custom-typeshed-dir`` alone resolves every board module and
    (as for any typeshed) does not report the stubs' own internal errors.
    """
    typeshed = stubs_dir / "typeshed"
    stamp = stubs_dir / "STAMP"
    if stamp.is_file() and stamp.read_text().strip() == _stub_stamp():
        return typeshed
    site = stubs_dir / "site"
    shutil.rmtree(stubs_dir, ignore_errors=True)
    _run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
            "--no-compile",
            "--target",
            str(site),
            "-r",
            str(STUB_REQUIREMENTS),
        ],
        "pip install (MicroPython stubs)",
    )
    _merge_typeshed(site, typeshed)
    stamp.write_text(_stub_stamp() + "\n")
    return typeshed


def _merge_typeshed(site: Path, typeshed: Path) -> None:
    src_stdlib = site / "stdlib"
    if not (src_stdlib / "VERSIONS").is_file():
        raise ToolError(f"{src_stdlib}/VERSIONS missing: the stub packages changed layout")
    stdlib = typeshed / "stdlib"
    shutil.copytree(src_stdlib, stdlib)
    if (site / "stubs").is_dir():
        shutil.copytree(site / "stubs", typeshed / "stubs")
    versions = stdlib / "VERSIONS"
    listed = {
        line.split(":", 1)[0].strip()
        for line in versions.read_text().splitlines()
        if ":" in line and not line.lstrip().startswith("#")
    }
    added: list[str] = []
    for entry in sorted(site.iterdir()):
        name = entry.name
        if name in ("stdlib", "stubs") or name.endswith(".dist-info") or name.startswith("."):
            continue
        if entry.is_file() and name.endswith(".pyi"):
            module = name[: -len(".pyi")]
        elif entry.is_dir() and any(entry.glob("*.pyi")):
            module = name
        else:
            continue
        # The reduced stdlib wins where both define a module (struct, array, io, sys...).
        if (stdlib / name).exists() or (stdlib / module).exists():
            continue
        if entry.is_dir():
            shutil.copytree(entry, stdlib / name)
        else:
            shutil.copy2(entry, stdlib / name)
        if module not in listed:
            added.append(f"{module}: 3.0-")
    with versions.open("a") as fh:
        fh.write("\n# MicroPython port modules (added by tools/check_device.py)\n")
        fh.write("".join(line + "\n" for line in added))


# ---------------------------------------------------------------- the checks


def python_sources(
    root: Path, dirs: Iterable[str], exclude: Iterable[str] = DEFAULT_EXCLUDE
) -> list[Path]:
    """Every ``.py`` under ``root/<dir>`` for each dir, sorted, less the ``exclude`` globs.

    Globs are matched against repo-relative POSIX paths (``protocol/dump.py``,
    ``device/test_*.py``). A missing dir is a ToolError.
    """
    patterns = list(exclude)
    files: list[Path] = []
    for d in dirs:
        base = root / d
        if not base.is_dir():
            raise ToolError(f"{d}/: no such directory under {root}")
        for path in base.rglob("*.py"):
            rel = path.relative_to(root).as_posix()
            if "__pycache__" in path.parts or any(fnmatch(rel, pat) for pat in patterns):
                continue
            files.append(path)
    return sorted(files)


def unlisted_files(root: Path, dirs: Iterable[str]) -> list[Problem]:
    """Board-side ``.py`` files the manifest names neither as firmware nor as host-only."""
    listed = set(MANIFEST["FIRMWARE"]) | set(MANIFEST["HOST_ONLY"])
    return [
        Problem(
            path.relative_to(root).as_posix(), "not in device/manifest.py (FIRMWARE or HOST_ONLY)"
        )
        for path in python_sources(root, dirs, exclude=())
        if path.relative_to(root).as_posix() not in listed
    ]


def _mpy_cross_binary() -> str:
    ensure_python_tool("mpy_cross")
    import mpy_cross  # type: ignore[import-untyped]

    mpy_cross.fix_perms()
    return str(mpy_cross.mpy_cross)


def _compile_error(stderr: str) -> str:
    # mpy-cross prints a traceback: '  File "x.py", line 3' then 'SyntaxError: ...'.
    lines = [ln.strip() for ln in stderr.strip().splitlines() if ln.strip()]
    where = next((ln for ln in lines if ln.startswith("File ")), "")
    line_no = where.rsplit("line ", 1)[-1] if "line " in where else "?"
    last = lines[-1] if lines else "mpy-cross failed without a message"
    return f"line {line_no}: {last}"


def compile_mpy(
    root: Path, files: Sequence[Path], out_dir: Path, march: str = DEFAULT_MARCH
) -> list[Problem]:
    """Compile each file with mpy-cross into out_dir (same relative layout); returns problems."""
    binary = _mpy_cross_binary()
    problems: list[Problem] = []
    for src in files:
        rel = src.relative_to(root).as_posix()
        dest = out_dir / Path(rel).with_suffix(".mpy")
        dest.parent.mkdir(parents=True, exist_ok=True)
        # -s embeds the repo-relative name, so a traceback on the board names the source file.
        cmd = [binary, f"-march={march}", "-s", rel, "-o", str(dest), str(src)]
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            problems.append(Problem(rel, _compile_error(proc.stderr or proc.stdout)))
    return problems


def run_typecheck(
    root: Path,
    dirs: Sequence[str],
    stubs_dir: Path = DEFAULT_STUBS_DIR,
    exclude: Iterable[str] = DEFAULT_EXCLUDE,
) -> int:
    """Run mypy on the board files under root/<dirs> against the MicroPython stubs.

    Prints mypy's report and returns its exit status (0 clean, 1 errors found).
    """
    typeshed = ensure_stubs(stubs_dir)
    files = python_sources(root, dirs, exclude)
    if not files:
        raise ToolError(f"no .py files to type-check under {', '.join(d + '/' for d in dirs)}")
    env = ensure_python_tool("mypy")
    cmd = [
        sys.executable,
        "-m",
        "mypy",
        "--config-file",
        str(MYPY_CONFIG),
        # The board's stdlib and port modules replace CPython's typeshed...
        "--custom-typeshed-dir",
        str(typeshed),
        # ...and nothing from the venv (numpy, pyserial, CPython-only stubs) is visible.
        "--no-site-packages",
        "--cache-dir",
        str(stubs_dir / "mypy-cache"),
        *(f.relative_to(root).as_posix() for f in files),
    ]
    try:
        proc = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, check=False)
    except FileNotFoundError as exc:
        raise ToolError(f"cannot run {sys.executable}") from exc
    sys.stdout.write(proc.stdout)
    sys.stderr.write(proc.stderr)
    return proc.returncode


_SELF_CHECK = """
import micropython, struct, sys
from selfcheck import probe
assert probe.answer() == 42, probe.answer()
buf = bytearray(8)
micropython.heap_lock()
try:
    struct.pack_into("<hh", buf, 0, 1, -2)   # no allocation: must pass under the lock
    try:
        bytearray(4)                          # allocation: must be refused
        refused = False
    except MemoryError:
        refused = True
finally:
    micropython.heap_unlock()
assert refused, "heap_lock() did not stop an allocation"
print("ok", sys.implementation.name, ".".join(str(v) for v in sys.implementation.version[:3]))
"""


def check_runner() -> list[Problem]:
    """Run a probe under MicroPython: a package import from an mpy-cross ``.mpy``, heap_lock."""
    runner = ensure_micropython()
    with tempfile.TemporaryDirectory(prefix="mpy-selfcheck-") as tmp:
        root = Path(tmp)
        pkg = root / "selfcheck"
        pkg.mkdir()
        (pkg / "probe.py").write_text("def answer():\n    return 6 * 7\n")
        problems = compile_mpy(root, [pkg / "probe.py"], root / "mpy")
        if problems:
            return problems
        (pkg / "probe.py").unlink()
        shutil.move(root / "mpy" / "selfcheck" / "probe.mpy", pkg / "probe.mpy")
        (root / "check.py").write_text(_SELF_CHECK)
        cmd = [node_executable(), str(runner), "--root", str(root), "--dir", "selfcheck"]
        proc = subprocess.run(
            [*cmd, str(root / "check.py")], capture_output=True, text=True, timeout=60, check=False
        )
    if proc.returncode != 0 or not proc.stdout.startswith("ok micropython"):
        return [Problem("tools/micropython/run.mjs", (proc.stderr or proc.stdout).strip())]
    print(f"micropython: runner works ({proc.stdout.strip()[3:]})")
    return []


# ---------------------------------------------------------------- command line


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="check_device.py",
        description="Compile, type-check and run-check the board code as MicroPython.",
    )
    p.add_argument(
        "what",
        nargs="?",
        choices=("all", "setup"),
        help="all: every check; setup: only install what the checks need",
    )
    p.add_argument("--mpy-cross", action="store_true", help="compile with mpy-cross")
    p.add_argument("--typecheck", action="store_true", help="mypy against micropython-rp2-stubs")
    p.add_argument("--micropython", action="store_true", help="confirm the MicroPython runner")
    p.add_argument(
        "--root", type=Path, default=REPO_ROOT, help="tree holding the dirs (default: the repo)"
    )
    p.add_argument(
        "--dir",
        dest="dirs",
        action="append",
        metavar="DIR",
        help="folder to check, relative to --root (repeatable; default: device, protocol)",
    )
    p.add_argument(
        "--exclude",
        action="append",
        metavar="GLOB",
        help="repo-relative glob of host-only files to skip (repeatable; default: "
        + ", ".join(DEFAULT_EXCLUDE)
        + ")",
    )
    p.add_argument("--march", default=DEFAULT_MARCH, help="mpy-cross -march (default: armv6m)")
    p.add_argument("--out", type=Path, help="keep the .mpy files here (default: a temp dir)")
    p.add_argument(
        "--stubs-dir", type=Path, default=DEFAULT_STUBS_DIR, help="where stubs are installed"
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    root: Path = args.root.resolve()
    dirs: list[str] = args.dirs or list(DEFAULT_DIRS)
    exclude: list[str] = args.exclude if args.exclude is not None else list(DEFAULT_EXCLUDE)
    everything = args.what == "all" or not (args.mpy_cross or args.typecheck or args.micropython)
    try:
        if args.what == "setup":
            ensure_python_tool("mpy_cross")
            ensure_python_tool("mypy")
            ensure_micropython()
            print(f"typeshed: {ensure_stubs(args.stubs_dir)}")
            print(f"runner: {RUNNER}")
            return 0
        failed = False
        if root == REPO_ROOT and not args.dirs:
            for problem in unlisted_files(root, dirs):
                print(f"manifest: {problem}")
                failed = True
        if everything or args.mpy_cross:
            files = python_sources(root, dirs, exclude)
            if not files:
                raise ToolError(f"no .py files under {', '.join(d + '/' for d in dirs)}")
            with tempfile.TemporaryDirectory(prefix="mpy-cross-") as tmp:
                out = args.out.resolve() if args.out else Path(tmp)
                problems = compile_mpy(root, files, out, args.march)
            for problem in problems:
                print(f"mpy-cross: {problem}")
            print(f"mpy-cross: {len(files) - len(problems)}/{len(files)} files compiled")
            failed |= bool(problems)
        if everything or args.typecheck:
            status = run_typecheck(root, dirs, args.stubs_dir, exclude)
            failed |= status != 0
        if everything or args.micropython:
            problems = check_runner()
            for problem in problems:
                print(f"micropython: {problem}")
            failed |= bool(problems)
    except ToolError as exc:
        print(f"check_device: {exc}", file=sys.stderr)
        return 2
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
