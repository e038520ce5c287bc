"""The protocol hash identifies the layout: stable across runs, changed by any layout change."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from protocol import codec, table

GOLDEN = json.loads((Path(__file__).parents[1] / "golden" / "frames.json").read_text())


def test_hash_is_stable_across_processes_and_pinned():
    code = "from protocol import codec; print('0x%08x' % codec.protocol_hash())"
    runs = {
        subprocess.check_output([sys.executable, "-c", code], text=True).strip() for _ in range(2)
    }
    assert runs == {"0x%08x" % codec.protocol_hash()}
    assert int(GOLDEN["protocol_hash"], 16) == codec.protocol_hash()


def _hash_with(monkeypatch, messages):
    monkeypatch.setattr(table, "MESSAGES", messages)
    return codec.fnv1a32(codec.canonical_layout().encode())


def _variants():
    """Every single-element change to every field of every message."""
    for mi, m in enumerate(table.MESSAGES):
        for fi, f in enumerate(m[3]):
            for ei in range(7):  # name, code, count, unit, scale, lo, hi (not doc)
                g = list(f)
                v = g[ei]
                if ei == 0 or ei == 3:
                    g[ei] = v + "x"
                elif ei == 1:
                    g[ei] = "h" if v != "h" else "H"
                elif ei == 2:
                    g[ei] = v + 1
                else:
                    g[ei] = (v or 0) + 1
                fields = m[3][:fi] + (tuple(g),) + m[3][fi + 1 :]
                msgs = (
                    table.MESSAGES[:mi]
                    + ((m[0], m[1], m[2], fields, m[4]),)
                    + table.MESSAGES[mi + 1 :]
                )
                yield "%s.%s[%d]" % (m[1], f[0], ei), msgs


def test_hash_changes_when_any_field_changes(monkeypatch):
    base = codec.protocol_hash()
    seen = {base}
    for label, msgs in _variants():
        h = _hash_with(monkeypatch, msgs)
        assert h != base, label
        seen.add(h)
    assert len(seen) > 300  # and the variants do not collide with each other much


def test_docstrings_do_not_change_the_hash(monkeypatch):
    base = codec.protocol_hash()
    msgs = tuple(
        (m[0], m[1], m[2], tuple(f[:7] + ("reworded",) for f in m[3]), "reworded")
        for m in table.MESSAGES
    )
    assert _hash_with(monkeypatch, msgs) == base


@pytest.mark.parametrize("name", ["PROTOCOL_VERSION", "N_JOINTS", "MAX_FRAME"])
def test_constants_are_part_of_the_hash(monkeypatch, name):
    base = codec.protocol_hash()
    monkeypatch.setattr(codec, "VERSION", codec.VERSION + (name == "PROTOCOL_VERSION"))
    monkeypatch.setattr(table, name, getattr(table, name) + 1)
    monkeypatch.setattr(codec, "MAX_FRAME", table.MAX_FRAME)
    assert codec.fnv1a32(codec.canonical_layout().encode()) != base


@pytest.mark.parametrize(
    "group", ["STATES", "FAULTS", "ERRORS", "CAPABILITIES", "ACTUATORS", "SENTINELS"]
)
def test_every_code_and_meaning_is_part_of_the_hash(monkeypatch, group):
    # Two peers that disagree on what a value means (a kind, a "none" value, an error
    # code) must not shake hands: renumbering or renaming any entry changes the hash.
    base = codec.protocol_hash()
    entries = getattr(table, group)
    for i, (value, name, doc) in enumerate(entries):
        for changed in ((value + 1, name, doc), (value, name + "X", doc)):
            monkeypatch.setattr(table, group, entries[:i] + (changed,) + entries[i + 1 :])
            assert codec.fnv1a32(codec.canonical_layout().encode()) != base, (group, changed)
        monkeypatch.setattr(
            table, group, entries[:i] + ((value, name, "reworded"),) + entries[i + 1 :]
        )
        assert codec.fnv1a32(codec.canonical_layout().encode()) == base
