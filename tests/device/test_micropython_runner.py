"""The MicroPython runner and the device checks, exercised on small modules made here.

These tests pin what the board-side tests rely on: code really runs under MicroPython
(not CPython), a traceback becomes a test failure, ``heap_lock`` makes an allocating
section fail (so a no-allocation test means something), and mpy-cross / mypy reject
code the board would reject.
"""

from __future__ import annotations

import importlib.util
import random
import shutil
import struct
import sys
import textwrap
import zlib
from pathlib import Path
from types import ModuleType

import pytest

from tests.support.mpy_runner import (
    ensure_micropython,
    load_check_device,
    micropython_available,
    run_micropython,
    run_micropython_process,
)

# A sample of the kind of code the firmware runs in its loop: integer fixed point,
# preallocated buffers, no floats. Used under both interpreters.
FIXED_SRC = '''\
"""Q8 fixed-point PD step on milliradian integers (sample module for the runner tests)."""
import struct

from micropython import const

_SHIFT = const(8)
_FRAME = bytearray(6)


def q8(numerator, denominator):
    return (numerator << _SHIFT) // denominator


def pd_step(error_mrad, derror_mrad_s, kp_q8, kd_q8, limit):
    # |kp_q8 * error| stays below 2**30 for gains up to ~600 and errors up to pi/2.
    out = (kp_q8 * error_mrad + kd_q8 * derror_mrad_s) >> _SHIFT
    if out > limit:
        return limit
    if out < -limit:
        return -limit
    return out


def pack_frame(seq, value):
    struct.pack_into("<Hi", _FRAME, 0, seq & 0xFFFF, value)
    return _FRAME


def scaled_float(x):
    return x * 1.5
'''

CPYTHON_MICROPYTHON_SHIM = "def const(x):\n    return x\n"


def _write_sample(root: Path) -> Path:
    pkg = root / "sample"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "fixed.py").write_text(FIXED_SRC)
    return pkg


def _import_under_cpython(path: Path) -> ModuleType:
    # CPython has no `micropython` module: give the sample the one name it imports.
    shim = ModuleType("micropython")
    exec(CPYTHON_MICROPYTHON_SHIM, shim.__dict__)
    saved = sys.modules.get("micropython")
    sys.modules["micropython"] = shim
    try:
        spec = importlib.util.spec_from_file_location("sample_fixed_cpython", path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        if saved is None:
            del sys.modules["micropython"]
        else:
            sys.modules["micropython"] = saved
    return module


@pytest.fixture(scope="module")
def runner() -> Path:
    if shutil.which("node") is None:
        pytest.skip("node is not installed: the MicroPython runner needs Node.js")
    # Installs the pinned npm package on a fresh clone; a failure here is a real failure.
    return ensure_micropython()


@pytest.fixture()
def sample_root(tmp_path: Path) -> Path:
    _write_sample(tmp_path)
    return tmp_path


def test_helper_does_not_pose_as_the_micropython_module() -> None:
    # tests/ is on sys.path under pytest; CPython code importing `micropython` must fail as
    # it would without this file, so its ImportError fallbacks still run.
    saved = sys.modules.pop("micropython", None)
    try:
        with pytest.raises(ImportError, match="(?i)no module named 'micropython'"):
            importlib.import_module("micropython")
        assert "micropython" not in sys.modules
    finally:
        if saved is not None:
            sys.modules["micropython"] = saved


def test_available_after_install(runner: Path) -> None:
    assert runner.is_file()
    assert micropython_available()


def test_code_runs_under_micropython_not_cpython(runner: Path) -> None:
    out = run_micropython("import sys\nprint(sys.implementation.name)\n", dirs=())
    assert out == "micropython\n"


def test_sample_module_matches_cpython(runner: Path, sample_root: Path) -> None:
    rng = random.Random(20240611)
    cases = [
        (rng.randint(-(1 << 17), 1 << 17), rng.randint(-(1 << 17), 1 << 17)) for _ in range(50)
    ]
    code = textwrap.dedent(
        f"""
        from sample import fixed
        kp = fixed.q8(211, 1)
        kd = fixed.q8(15, 1)
        lim = 100000
        for e, de in {cases!r}:
            print(fixed.pd_step(e, de, kp, kd, lim), bytes(fixed.pack_frame(e, de)).hex())
        """
    )
    out = run_micropython(code, dirs=("sample",), root=sample_root)

    ref = _import_under_cpython(sample_root / "sample" / "fixed.py")
    kp, kd, lim = ref.q8(211, 1), ref.q8(15, 1), 100000
    expected = "".join(
        f"{ref.pd_step(e, de, kp, kd, lim)} {bytes(ref.pack_frame(e, de)).hex()}\n"
        for e, de in cases
    )
    assert out == expected


def test_flat_board_layout_via_extra_path(runner: Path, sample_root: Path) -> None:
    out = run_micropython(
        "import fixed\nprint(fixed.q8(1, 4))\n",
        dirs=("sample",),
        root=sample_root,
        paths=("/repo/sample",),
    )
    assert out == "64\n"


def test_uncaught_exception_raises_with_micropython_traceback(runner: Path) -> None:
    code = "print('before')\ndef f(v):\n    raise ValueError('bad value %d' % v)\nf(7)\n"
    with pytest.raises(AssertionError) as info:
        run_micropython(code, dirs=())
    message = str(info.value)
    assert "ValueError: bad value 7" in message
    assert "line 3, in f" in message
    assert "line 4, in <module>" in message
    assert "before" in message  # stdout up to the failure is kept


def test_sys_exit_status_is_passed_through(runner: Path) -> None:
    assert run_micropython_process("import sys\nsys.exit(3)\n", dirs=()).returncode == 3
    assert run_micropython("import sys\nprint('x')\nsys.exit(0)\n", dirs=()) == "x\n"


def test_syntax_error_fails(runner: Path) -> None:
    with pytest.raises(AssertionError, match="SyntaxError"):
        run_micropython("def broken(:\n    pass\n", dirs=())


def test_missing_dir_is_reported(runner: Path, tmp_path: Path) -> None:
    proc = run_micropython_process("print(1)\n", dirs=("nope",), root=tmp_path)
    assert proc.returncode == 2
    assert "--dir nope" in proc.stderr


def test_timeout_stops_a_runaway_script(runner: Path) -> None:
    with pytest.raises(AssertionError, match="did not finish within 1.5 s"):
        run_micropython("while True:\n    pass\n", dirs=(), timeout=1.5)


HEAP_LOCK_HARNESS = """
import micropython
from sample import fixed

def locked(fn):
    # fn takes no arguments: a call with *args would itself allocate under the lock.
    micropython.heap_lock()
    try:
        return fn()
    finally:
        micropython.heap_unlock()
"""


def test_heap_lock_section_that_allocates_raises_memoryerror(
    runner: Path, sample_root: Path
) -> None:
    code = HEAP_LOCK_HARNESS + "x = 2.0\nprint(locked(lambda: fixed.scaled_float(x)))\n"
    proc = run_micropython_process(code, dirs=("sample",), root=sample_root)
    assert proc.returncode == 1
    assert proc.stderr.rstrip().endswith("MemoryError:")
    assert proc.stdout == ""


def test_heap_lock_section_without_allocation_passes(runner: Path, sample_root: Path) -> None:
    code = HEAP_LOCK_HARNESS + textwrap.dedent(
        """
        kp = fixed.q8(213, 1)
        kd = fixed.q8(27, 1)
        e = 0
        step = lambda: fixed.pd_step(e, -2 * e, kp, kd, 100000)
        pack = lambda: fixed.pack_frame(e, e * 3)
        for e in range(-1571, 1572, 7):  # milliradians over [-pi/2, pi/2]
            locked(step)
            locked(pack)
        e = 513
        print(bytes(locked(lambda: fixed.pack_frame(e, -2))).hex(), locked(step))
        """
    )
    out = run_micropython(code, dirs=("sample",), root=sample_root)
    # Q8 gains cancel the >> 8: the step is 213*e + 27*(-2e) for e = 513.
    assert out == f"{struct.pack('<Hi', 513, -2).hex()} {213 * 513 - 27 * 1026}\n"


def test_heap_lock_catches_small_int_overflow(runner: Path, sample_root: Path) -> None:
    # The same step, with an error 100x outside the joint range, needs a big int: it allocates.
    code = HEAP_LOCK_HARNESS + textwrap.dedent(
        """
        kp = fixed.q8(213, 1)
        e = 1571
        lim = 1073741823  # largest small int: the limit itself must not be a big int
        step = lambda: fixed.pd_step(e, 0, kp, 0, lim)
        print(locked(step))
        e = 157080
        print(step())
        print(locked(step))
        """
    )
    proc = run_micropython_process(code, dirs=("sample",), root=sample_root)
    assert proc.stdout == f"{213 * 1571}\n{213 * 157080}\n"
    assert proc.returncode == 1 and proc.stderr.rstrip().endswith("MemoryError:")


def test_exception_escaping_a_locked_section_is_reported(runner: Path) -> None:
    # Without the runner's cleanup MicroPython cannot format the traceback and hangs.
    code = "import micropython\nmicropython.heap_lock()\nraise ValueError('never formatted')\n"
    proc = run_micropython_process(code, dirs=(), timeout=20)
    assert proc.returncode == 1
    assert proc.stderr.strip() == "ValueError:"  # no heap for the message or the frames


# Properties of this port that the firmware's no-allocation tests depend on. If an update
# of the pinned package changes one, these fail and tools/micropython/README.md needs updating.
PORT_PROBE = """
import micropython, struct, time, binascii
def allocates(fn):
    micropython.heap_lock()
    try:
        fn()
        return False
    except MemoryError:
        return True
    finally:
        micropython.heap_unlock()
a, b = 1.5, 2.0
top = 1073741823
big = 2 ** 40
buf = bytearray(8)
print("float_mul", allocates(lambda: a * b))
print("small_int_max", allocates(lambda: top + 0))
print("small_int_overflow", allocates(lambda: top + 1))
print("bigint_op", allocates(lambda: big >> 20))
print("pack_into", allocates(lambda: struct.pack_into("<hI", buf, 0, -1, 0xFFFFFFFF)))
print("unpack_from", allocates(lambda: struct.unpack_from("<h", buf, 0)))
print("ticks", allocates(lambda: time.ticks_diff(time.ticks_ms(), time.ticks_us())))
print("ticks_period", time.ticks_add(0, -1) + 1)
print("double", 1.0 + 2.0 ** -40 != 1.0)
print("heap", hasattr(micropython, "heap_lock"), hasattr(micropython, "kbd_intr"))
"""


def test_port_properties(runner: Path) -> None:
    out = run_micropython(PORT_PROBE, dirs=())
    found = dict(line.split(" ", 1) for line in out.splitlines())
    assert found == {
        "float_mul": "True",  # REPR_A boxes floats, as on rp2
        "small_int_max": "False",
        "small_int_overflow": "True",  # small ints are 31-bit: [-2**30, 2**30 - 1]
        "bigint_op": "True",
        "pack_into": "False",
        "unpack_from": "True",  # returns a new tuple
        "ticks": "False",
        "ticks_period": str(2**30),  # same wrap as rp2
        "double": "True",  # double-precision floats here; rp2 is single
        "heap": "True True",
    }


def test_crc32_matches_zlib(runner: Path) -> None:
    rng = random.Random(7)
    blobs = [bytes(rng.randrange(256) for _ in range(n)) for n in (0, 1, 9, 64, 255)]
    code = "import binascii\n" + "".join(f"print(binascii.crc32({b!r}))\n" for b in blobs)
    out = run_micropython(code, dirs=())
    assert out.split() == [str(zlib.crc32(b)) for b in blobs]


def test_stdin_bytes_reach_sys_stdin_buffer(runner: Path) -> None:
    data = bytes([0x00, 0x03, 0x41, 0xFF, 0x0A])
    out = run_micropython(
        "import sys\nprint(sys.stdin.buffer.read(5).hex(), sys.stdin.buffer.read(1))\n",
        dirs=(),
        stdin=data,
    )
    assert out == "000341ff0a b''\n"


# ---------------------------------------------------------------- tools/check_device.py


def _board_tree(root: Path, extra: dict[str, str]) -> Path:
    (root / "device").mkdir(parents=True)
    (root / "protocol").mkdir()
    (root / "protocol" / "frame.py").write_text(
        "import struct\n\n_HDR = struct.Struct('<BH') if hasattr(struct, 'Struct') else None\n\n"
        "def header(kind, seq):\n    return struct.pack('<BH', kind, seq)\n"
    )
    (root / "device" / "loop.py").write_text(
        "import time\nimport micropython\nfrom micropython import const\n\n_PERIOD_MS = const(20)\n"
        "\n\ndef due(last):\n    return time.ticks_diff(time.ticks_ms(), last) >= _PERIOD_MS\n"
    )
    for rel, text in extra.items():
        (root / rel).write_text(text)
    return root


def test_mpy_cross_compiles_and_names_a_bad_file(tmp_path: Path) -> None:
    cd = load_check_device()
    # MicroPython has no match statement.
    bad = "def f(x):\n    match x:\n        case 1:\n            return 2\n"
    root = _board_tree(tmp_path, {"device/bad.py": bad})
    files = cd.python_sources(root, ["device", "protocol"])
    assert [f.relative_to(root).as_posix() for f in files] == [
        "device/bad.py",
        "device/loop.py",
        "protocol/frame.py",
    ]
    (root / "protocol" / "dump.py").write_text("import argparse\n")  # host-only: skipped
    assert cd.python_sources(root, ["protocol"]) == [root / "protocol" / "frame.py"]
    assert len(cd.python_sources(root, ["protocol"], exclude=())) == 2
    assert cd.python_sources(root, ["device"], exclude=["device/b*.py"]) == [
        root / "device" / "loop.py"
    ]
    problems = cd.compile_mpy(root, files, tmp_path / "out")
    assert [p.path for p in problems] == ["device/bad.py"]
    assert "line 2" in problems[0].message and "SyntaxError" in problems[0].message
    assert (tmp_path / "out" / "device" / "loop.mpy").read_bytes()[:2] == b"M\x06"
    assert cd.main(["--root", str(root), "--mpy-cross"]) == 1


def test_mpy_cross_output_imports_under_micropython(runner: Path, tmp_path: Path) -> None:
    cd = load_check_device()
    root = _board_tree(tmp_path / "src", {})
    assert cd.compile_mpy(root, cd.python_sources(root, ["protocol"]), tmp_path / "mpy") == []
    out = run_micropython(
        "from protocol import frame\nprint(frame.__file__, frame.header(1, 258).hex())\n",
        dirs=("protocol",),
        root=tmp_path / "mpy",
    )
    assert out == "/repo/protocol/frame.mpy 010201\n"


def test_typecheck_against_rp2_stubs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cd = load_check_device()
    good = _board_tree(tmp_path / "good", {})
    assert cd.run_typecheck(good, ["device", "protocol"]) == 0
    capsys.readouterr()

    bad = _board_tree(
        tmp_path / "bad",
        {
            # CPython has time.monotonic; MicroPython has not.
            "device/clock.py": "import time\n\ndef now():\n    return time.monotonic()\n",
            # rp2's machine.PWM has duty_u16, not the CPython-style duty_cycle.
            "device/out.py": "import machine\n\ndef off(p):\n    machine.PWM(p).duty_cycle(0)\n",
        },
    )
    assert cd.run_typecheck(bad, ["device", "protocol"]) == 1
    report = capsys.readouterr().out
    assert 'device/clock.py:4: error: Module has no attribute "monotonic"' in report
    assert "device/out.py:4: error:" in report and "duty_cycle" in report
    assert "frame.py" not in report and "loop.py" not in report


def test_runner_self_check(runner: Path) -> None:
    assert load_check_device().check_runner() == []
