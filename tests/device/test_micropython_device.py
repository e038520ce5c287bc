"""The protocol and firmware logic under a genuine MicroPython interpreter (WebAssembly port).

Same bytes as CPython for the golden vectors, same firmware outputs for a
whole scenario, and no allocation in the STREAM path and the control tick.
"""

import collections
import json
import subprocess
import sys
from pathlib import Path

import pytest

from protocol import codec
from tests.support.mpy_runner import ensure_micropython, run_micropython

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = json.loads((ROOT / "tests" / "golden" / "frames.json").read_text())


@pytest.fixture(scope="module", autouse=True)
def _interpreter():
    ensure_micropython()


def test_golden_vectors_encode_and_decode_identically_under_micropython():
    vectors = [(v["msg"], v["seq"], v["t_ms"], v["fields"]) for v in GOLDEN["frames"]]
    script = (
        "from protocol import codec\n"
        "V = %r\n"
        "print('%%08x' %% codec.protocol_hash())\n"
        "for name, seq, t, fields in V:\n"
        "    f = {}\n"
        "    for k in fields:\n"
        "        v = fields[k]\n"
        "        f[k] = tuple(v) if isinstance(v, list) else v\n"
        "    w = codec.encode_frame(name, seq, t, f, raw=True)\n"
        "    d = codec.decode_frame(w[:-1], raw=True)\n"
        "    print(name, w.hex(), d.seq, d.t_ms, sorted(d.fields.items()) == sorted(f.items()))\n"
    ) % (vectors,)
    lines = run_micropython(script, dirs=("protocol",)).splitlines()
    assert lines[0] == "%08x" % codec.protocol_hash()
    for v, line in zip(GOLDEN["frames"], lines[1:], strict=True):
        name, wire, seq, t, same = line.split()
        assert (name, wire, int(seq), int(t)) == (v["msg"], v["wire_hex"], v["seq"], v["t_ms"])
        # floats round-trip through float32 exactly only for values representable in it
        assert same == "True" or name in ("CONFIG", "CONFIG_REPLY", "ERROR")


def test_cobs_matches_under_micropython():
    script = (
        "from protocol import cobs\n"
        "import random\n"
        "random.seed(3)\n"
        "for n in (0, 1, 253, 254, 255, 600):\n"
        "    for fill in (0, 1, 255, -1):\n"
        "        d = bytes([(random.getrandbits(8) if fill < 0 else fill) for _ in range(n)])\n"
        "        e = cobs.encode(d)\n"
        "        assert cobs.decode(e) == d\n"
        "        print(d.hex() if d else '-', e.hex())\n"
    )
    from cobs import cobs as ref

    for line in run_micropython(script, dirs=("protocol",)).splitlines():
        d_hex, e_hex = line.split(" ")
        d = b"" if d_hex == "-" else bytes.fromhex(d_hex)
        assert ref.encode(d) == bytes.fromhex(e_hex)


def test_firmware_scenario_same_under_micropython_and_cpython_without_allocation():
    mp = run_micropython(
        (ROOT / "tests" / "support" / "device_scenario.py").read_text(), dirs=("protocol", "device")
    )
    cp = subprocess.run(
        [sys.executable, "tests/support/device_scenario.py"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
        env={"PYTHONPATH": str(ROOT)},
    ).stdout
    mp_lines, cp_lines = mp.splitlines(), cp.splitlines()
    assert mp_lines[-1] == "locked ticks 66 micropython True"
    assert cp_lines[-1] == "locked ticks 66 micropython False"
    assert mp_lines[:-1] == cp_lines[:-1]
    states = [int(line.split()[2]) for line in mp_lines if line.startswith("t ")]
    assert states[-1] == 3  # STREAMING
    assert mp_lines[-4].startswith(
        "after silence 5 3 0 0 0 10000 10000"
    )  # FAULT, both STALE bits, safe
    # the host clock's estimate: the excess over the least delay seen within its window
    # (frame k arrives 7 * (k % 5) ms faster than the slowest, frame 20 300 ms late)
    jitter = [(k % 5) * 7 for k in range(40)]
    want = [0] * 5 + [28 - jitter[k] + (300 if k == 20 else 0) for k in range(5, 40)]
    assert [int(x) for x in mp_lines[-3].split()[1:]] == want
    # a capped sensor unplugged at the third tick: faulted at the fifth (3 readings running)
    assert mp_lines[-2] == "pressure window 3 3 3 3 5 5 %d" % codec.FAULT_BITS["PRESSURE_SENSOR"]


def test_an_allocation_under_heap_lock_is_detected():
    # The control test above is only meaningful if an allocation really fails.
    out = run_micropython(
        "import micropython\n"
        "micropython.heap_lock()\n"
        "try:\n"
        "    x = [1, 2, 3]\n"
        "    r = 'allocated'\n"
        "except MemoryError:\n"
        "    r = 'refused'\n"
        "micropython.heap_unlock()\n"
        "print(r)\n",
        dirs=(),
    )
    assert out.strip() == "refused"


def test_the_main_loop_streams_with_a_full_line_without_allocating():
    # every iteration under heap_lock: receive budget, tick, TELEMETRY queued or dropped,
    # byte pump; a MemoryError would have become the INTERNAL fault (state FAULT)
    out = run_micropython((ROOT / "tests" / "support" / "loop_under_micropython.py").read_text())
    assert out.split() == ["locked", "6000", "dropped", "True", "state", "3"]  # STREAMING


def test_every_kind_of_host_frame_is_served_under_the_loops_own_heap_lock():
    # The loop locks the heap for its work and every path that allocates unlocks first:
    # a path that did not would raise MemoryError, the INTERNAL fault (counted here).
    out = run_micropython(
        (ROOT / "tests" / "support" / "commands_under_micropython.py").read_text(), timeout=120
    )
    head, board_bytes = out.strip().split("\n")
    assert head.split() == ["internal", "0", "state", "1", "faults", "0", "locked", "False"]
    frames = codec.FrameDecoder().feed(bytes.fromhex(board_bytes))
    assert not [f for f in frames if isinstance(f, codec.ProtocolError)]
    count = collections.Counter(f.msg for f in frames)
    assert count["HELLO_REPLY"] == 2 and count["CONFIG_REPLY"] == 1 and count["PONG"] == 3
    type_names = {m.type_id: name for name, m in codec.BY_NAME.items()}
    assert [type_names[f.fields["ack_type"]] for f in frames if f.msg == "ACK"] == [
        "ARM",
        "CLEAR_FAULTS",
        "ARM",
        "DISARM",
        "OPEN_LOOP",
    ]
    assert [codec.ERROR_NAMES[f.fields["code"]] for f in frames if f.msg == "ERROR"] == [
        "TOO_SHORT",  # the junk
        "OUT_OF_RANGE",  # the setpoint beyond the joint's range
        "FROM_FUTURE",  # the STREAM stamped 10 s ahead
        "BAD_STATE",  # CONFIG while streaming
        "BAD_CHECKSUM",
    ]
    states = []
    for f in frames:
        if f.msg == "TELEMETRY" and (not states or states[-1] != f.fields["state"]):
            states.append(f.fields["state"])
    assert [codec.STATE_NAMES[s] for s in states] == [
        "ARMED",
        "STREAMING",
        "FAULT",  # no STREAM for 0.6 s: stale data
        "CONFIGURED",
        "ARMED",
        "STREAMING",
        "CONFIGURED",
        "OPEN_LOOP",
        "CONFIGURED",
    ]
