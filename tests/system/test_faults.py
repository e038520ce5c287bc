"""The fault suite: its table is well formed, and every fault is survived within its bound."""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
from pathlib import Path

import pytest

from host.faultsuite.catalogue import ALL_FAULTS
from host.faultsuite.judge import JUDGES
from host.faultsuite.outputs import OutputTrace, Pins
from host.faultsuite.proxy import LineFault
from host.faultsuite.records import Kind
from host.rig import load_rig

pytestmark = pytest.mark.realtime  # against the wall clock: tests/conftest.py

ROOT = Path(__file__).resolve().parents[2]


def test_quick_suite_writes_a_complete_table_and_every_fault_passes(tmp_path):
    res = subprocess.run(
        # one fault at a time beside the other realtime tests (make test runs them on two
        # processes): never more boards and hosts at once than the suite's own two jobs
        [sys.executable, "-m", "host", "faults", "--quick", "--out", str(tmp_path)]
        + (["--jobs", "1"] if os.environ.get("PYTEST_XDIST_WORKER") else []),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert "Traceback" not in res.stderr, res.stderr[-2000:]
    report = json.loads((tmp_path / "reliability.json").read_text())
    rows = {r["key"]: r for r in report["rows"]}
    assert {f.key for f in ALL_FAULTS} <= set(rows)
    for row in rows.values():
        assert row["bound"] and row["verdict"] in ("pass", "fail")
        assert "figure_median_ms" in row and "figure_worst_ms" in row
        assert row["repetitions"], row["key"]
    assert res.returncode == (0 if all(r["verdict"] == "pass" for r in rows.values()) else 1)
    md = (tmp_path / "reliability.md").read_text()
    # one repetition each (the every-run rows hold one per run, not per fault)
    assert report["reps"] == 1 and "median / worst over 1 repetition(s)" in md
    assert md.count("\n| ") == len(rows) + 1  # a header and one line per row
    failing = {k: r["repetitions"][0]["notes"] for k, r in rows.items() if r["verdict"] != "pass"}
    assert not failing


def _trace(tmp_path: Path, pwm: list[tuple[float, int, float]]) -> OutputTrace:
    lines = ["t_s,event,dir,pin,value,msg,seq,detail", '0.0,start,,,,,,"{""t0_monotonic"": 5.0}"']
    lines += ["%f,pwm,,%d,%f,,," % (t, pin, v) for t, pin, v in pwm]
    path = tmp_path / "trace.csv"
    path.write_text("\n".join(lines) + "\n")
    return OutputTrace(path, Pins.of(load_rig()))


def test_the_trace_reader_finds_the_lasting_safe_state_and_chamber_overlaps(tmp_path):
    # shoulder channels 0, 1 on pins 2, 3 (vents 6, 7): on, off for a moment, on, both, off
    t = _trace(
        tmp_path,
        [
            (1.0, 2, 0.5),
            (1.0, 6, 1.0),
            (1.1, 2, 0.0),
            (1.1, 6, 0.0),
            (1.2, 2, 0.7),
            (1.2, 6, 1.0),
            (1.3, 3, 0.4),
            (1.3, 7, 1.0),
            (1.31, 2, 0.0),
            (1.5, 3, 0.0),
            (1.5, 6, 0.0),
            (1.5, 7, 0.0),
        ],
    )
    assert t.at(5.25) == 0.25
    assert t.first_safe_after(1.05) == 1.5  # the safe moment at 1.1 did not last
    spans = t.both_chambers()
    assert len(spans) == 1 and abs(spans[0] - 0.01) < 1e-9
    assert t.closed_pump_after(1.25) == 1.3 and t.closed_pump_after(1.4) is None


def test_line_faults_hit_bytes_at_their_rate():
    data = bytes(random.Random(5).randrange(256) for _ in range(200_000))
    fault = LineFault(drop=0.01, rng=random.Random(1))
    out = fault.apply(data)
    assert 1600 < fault.dropped < 2400 and len(out) == len(data) - fault.dropped
    flip = LineFault(flip=0.01, rng=random.Random(2))
    out = flip.apply(data)
    diff = sum(a != b for a, b in zip(out, data, strict=True))
    assert diff == flip.flipped and 1600 < diff < 2400
    dup = LineFault(duplicate=0.01, rng=random.Random(3))
    assert len(dup.apply(data)) == len(data) + dup.duplicated
    assert LineFault(cut=True).apply(data) == b""


def test_every_kind_has_its_judge_and_every_fault_a_kind():
    assert set(JUDGES) == set(Kind) - {Kind.OFFLINE}  # an offline fault judges itself
    for f in ALL_FAULTS:
        assert isinstance(f.kind, Kind), f.key
        assert (f.kind is Kind.OFFLINE) == (f.offline is not None), f.key
