"""protocol/README.md stays in step with protocol/table.py, and its worked example with the bytes.

The generated blocks must equal what ``protocol.spec`` builds from the table now;
the worked example, the CRC code and the hash text are checked against
independent references (``binascii.crc_hqx``, the C ``cobs`` package, a local
FNV-1a, tests/golden/frames.json).
"""

from __future__ import annotations

import binascii
import json
import random
import re
import subprocess
import sys
from pathlib import Path

import pytest
from cobs import cobs as c_cobs

from device import board_config, firmware
from protocol import codec, spec, table

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "protocol" / "README.md"
TEXT = README.read_text(encoding="utf-8")
GOLDEN = json.loads((Path(__file__).parents[1] / "golden" / "frames.json").read_text())
GOLDEN_STREAM = next(f for f in GOLDEN["frames"] if f["msg"] == "STREAM")


def _section(text: str, heading: str) -> str:
    """The text from a markdown heading line to the next heading of the same or higher level."""
    level = heading.split(" ", 1)[0]
    start = text.index("\n" + heading + "\n") + 1
    nxt = re.compile(r"^#{1,%d} " % len(level), re.M)
    m = nxt.search(text, start + len(heading))
    return text[start : m.start() if m else len(text)]


def _rows(block: str) -> list[list[str]]:
    """Body rows of the first markdown table in ``block``, cells stripped."""
    lines: list[str] = []
    for ln in block.splitlines():
        if ln.startswith("|"):
            lines.append(ln)
        elif lines:
            break
    return [[c.strip() for c in ln.strip("|").split(" | ")] for ln in lines[2:]]


def _fnv1a32(data: bytes) -> int:
    h = 0x811C9DC5
    for b in data:
        h = ((h ^ b) * 0x01000193) % (1 << 32)
    return h


# --- the generated blocks ------------------------------------------------------


def test_generated_blocks_equal_what_the_table_gives_now():
    assert spec.stale(TEXT) == []
    assert spec.render(TEXT) == TEXT  # nothing else (spacing around markers) drifts either


def test_generator_follows_the_table(monkeypatch):
    msgs = list(table.MESSAGES)
    i = next(k for k, m in enumerate(msgs) if m[1] == "STREAM")
    m = msgs[i]
    meas = ("meas", "h", table.N_JOINTS, "rad", 0.0001, -1.0, 1.0, "narrower on purpose")
    fields = tuple(meas if f[0] == "meas" else f for f in m[3])
    msgs[i] = (m[0], m[1], m[2], fields, "A reworded STREAM doc.")
    monkeypatch.setattr(table, "MESSAGES", tuple(msgs))
    fresh = spec.generate()
    assert "A reworded STREAM doc." in fresh["messages"]
    assert "| -1 to 1 (wire -10000 to 10000) | narrower on purpose |" in fresh["messages"]
    # a range is part of the layout: the hash moves with it, and the README is now stale
    assert set(spec.stale(TEXT)) == {"constants", "messages", "hash"}


def test_check_and_write_commands(tmp_path, capsys):
    path = tmp_path / "README.md"
    edited = TEXT.replace("| control loop rate |", "| control loop rate, hand-edited |")
    assert edited != TEXT
    path.write_text(edited, encoding="utf-8")
    assert spec.main(["--check", str(path)]) == 1
    assert "messages" in capsys.readouterr().err
    assert spec.main(["--write", str(path)]) == 0
    assert path.read_text(encoding="utf-8") == TEXT
    assert spec.main(["--check", str(path)]) == 0


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: t.replace("<!-- END GENERATED: hash -->\n", ""), "'hash': <!-- BEGIN"),
        (lambda t: t.replace("<!-- END GENERATED: example -->\n", ""), "'example' has no"),
        (lambda t: t.replace("<!-- BEGIN GENERATED: errors -->\n", ""), "'errors': no"),
        (lambda t: t + "\n<!-- BEGIN GENERATED: bogus -->\n", "unknown generated block 'bogus'"),
        (
            lambda t: t + "\n<!-- BEGIN GENERATED: states -->\n<!-- END GENERATED: states -->\n",
            "'states' appears twice",
        ),
    ],
)
def test_broken_markers_are_named(tmp_path, capsys, edit, message):
    path = tmp_path / "README.md"
    path.write_text(edit(TEXT), encoding="utf-8")
    assert spec.main(["--write", str(path)]) == 2
    assert message in capsys.readouterr().err


def test_python_dash_m_entry_point():
    proc = subprocess.run(
        [sys.executable, "-m", "protocol.spec", "--check"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert "up to date" in proc.stdout


# --- everything in the table is in the README -------------------------------------


def test_every_message_and_field_is_specified_under_its_own_heading():
    for type_id, name, direction, fields, _doc in table.MESSAGES:
        arrow = "host → board" if direction == "HB" else "board → host"
        body = _section(TEXT, "#### `0x%02x` %s (%s)" % (type_id, name, arrow))
        documented = [r[1].strip("`") for r in _rows(body)]
        assert documented == [f[0] for f in fields], name
        for f, row in zip(fields, _rows(body), strict=True):
            assert row[0] == str(fields.index(f))  # the index ERROR.field refers to
            assert row[3] == str(f[2])


def test_every_state_fault_error_and_capability_is_listed():
    for group in (table.STATES, table.FAULTS, table.ERRORS, table.CAPABILITIES):
        for _value, name, _doc in group:
            assert "`%s`" % name in TEXT, name


def test_state_command_table_covers_every_command_and_state():
    body = _section(TEXT, "### State × command")
    header = next(ln for ln in body.splitlines() if ln.startswith("| command"))
    states = [c.strip() for c in header.strip("|").split("|")][1:]
    assert states == [s[1] for s in table.STATES]
    rows = _rows(body)
    assert [r[0].strip("`") for r in rows] == [m[1] for m in table.MESSAGES if m[2] == "HB"]
    assert all(len(r) == len(states) + 1 for r in rows)


# --- the worked example, against the golden vector and independent codecs ---------


def test_worked_example_is_the_golden_stream_frame():
    body = _section(TEXT, "## 16. Worked example: one STREAM frame")
    wire_m = re.search(r"On the wire \((\d+) bytes\): `([0-9a-f ]+)`", body)
    assert wire_m
    wire = bytes.fromhex(wire_m.group(2))
    assert wire.hex() == GOLDEN_STREAM["wire_hex"]
    assert int(wire_m.group(1)) == len(wire)

    decoded = c_cobs.decode(wire[:-1])  # the PyPI C extension, not protocol.cobs
    dec_m = re.search(r"Decoded frame \((\d+) bytes\): `([0-9a-f ]+)`", body)
    assert dec_m and bytes.fromhex(dec_m.group(2)) == decoded

    rows = _rows(body)
    # the byte table walks the decoded frame without gaps
    assert b"".join(bytes.fromhex(r[1].strip("`")) for r in rows) == decoded
    values = {r[2]: r[3] for r in rows}
    assert values["version"] == str(table.PROTOCOL_VERSION)
    assert values["seq"] == str(GOLDEN_STREAM["seq"])
    assert values["t_ms"] == str(GOLDEN_STREAM["t_ms"])
    for name, v in GOLDEN_STREAM["fields"].items():
        for e, x in enumerate(v if isinstance(v, list) else [v]):
            assert values["%s[%d]" % (name, e) if isinstance(v, list) else name] == str(x)
    assert int(values["checksum"], 16) == binascii.crc_hqx(decoded[:-2], 0xFFFF)
    assert decoded[-2:] == binascii.crc_hqx(decoded[:-2], 0xFFFF).to_bytes(2, "little")


# --- the checksum and the hash as documented ----------------------------------------


def test_documented_crc_code_and_check_value():
    body = _section(TEXT, "## 4. Checksum")
    assert "**0x29B1**" in body and binascii.crc_hqx(b"123456789", 0xFFFF) == 0x29B1
    code = re.search(r"```python\n(.*?)```", body, re.S)
    assert code
    ns: dict = {}
    exec(code.group(1), ns)
    rng = random.Random(7)
    for n in (0, 1, 9, 17, 158):
        data = bytes(rng.randrange(256) for _ in range(n))
        assert ns["crc16"](data) == binascii.crc_hqx(data, 0xFFFF)


def test_hash_text_hashes_to_the_pinned_value():
    body = _section(TEXT, "## 12. The protocol hash")
    block = re.search(r"```text\n(.*?)\n```", body, re.S)
    assert block
    data = block.group(1).encode()
    h = _fnv1a32(data)
    assert h == int(GOLDEN["protocol_hash"], 16)
    assert "%d bytes" % len(data) in body and "`0x%08x`" % h in body
    consts = _rows(_section(TEXT, "## 1. Constants"))
    assert ["protocol hash", "`0x%08x`" % h] == next(
        r[:2] for r in consts if r[0] == "protocol hash"
    )


def test_spec_module_compiles_with_mpy_cross(tmp_path):
    mpy_cross = pytest.importorskip("mpy_cross")
    mpy_cross.fix_perms()
    out = tmp_path / "spec.mpy"
    src = ROOT / "protocol" / "spec.py"
    proc = subprocess.run(
        [str(mpy_cross.mpy_cross), "-march=armv6m", "-o", str(out), str(src)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert out.stat().st_size > 0


def test_hand_written_numbers_match_the_code():
    claims = [
        "`MAX_FRAME` = %d decoded bytes" % table.MAX_FRAME,
        "`MAX_ENCODED` = %d" % codec.MAX_ENCODED,
        "%d at most" % (codec.MAX_ENCODED + 1),
        "header + checksum = %d bytes" % codec.OVERHEAD,
        "for more than %d ms is dropped with `INCOMPLETE`" % firmware._RX_IDLE_MS,
        "at most %d ERROR frames per second" % firmware._ERRORS_PER_S,
        "TELEMETRY for %g s more" % (firmware._LINGER_MS / 1000),
        "`WDT_TIMEOUT_MS` = %g s" % (board_config.WDT_TIMEOUT_MS / 1000),
        "GPIO %s in `device/board_config.py`" % board_config.REPL_PIN,
        "bound the buffer to %d bytes" % codec.MAX_ENCODED,
    ]
    prose = " ".join(TEXT.split())  # line breaks in the markdown do not matter
    missing = [c for c in claims if c not in prose]
    assert missing == []
