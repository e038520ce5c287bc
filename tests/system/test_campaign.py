"""The campaign: deterministic in lockstep, the engines agree, Ctrl-C leaves a valid report."""

from __future__ import annotations

import json
import math

import pytest

import host.campaign.runner as runner
import host.run.lockstep as lockstep
from host.campaign.runner import CampaignOptions, run_campaign
from host.cli import main

pytestmark = pytest.mark.realtime  # against the wall clock: tests/conftest.py


def _opts(out, **kw):
    base = dict(out=str(out), targets=("P4", "P6"), reps=2, progress=False, jobs=2)
    base.update(kw)
    return CampaignOptions(**base)


def _without_wall(m):
    return {k: v for k, v in m.items() if k != "wall_s"}


def test_lockstep_campaign_is_deterministic_and_complete(tmp_path):
    a = run_campaign(_opts(tmp_path / "a"))
    b = run_campaign(_opts(tmp_path / "b", jobs=1))
    ma = json.loads((tmp_path / "a" / "metrics.json").read_text())
    mb = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert _without_wall(ma) == _without_wall(mb)
    assert ma["complete"] and ma["runs_done"] == ma["runs_planned"] == 4
    assert a.exit_code == 0 and b.exit_code == 0
    p4 = ma["controllers"]["paper"]["targets"]["P4"]
    assert [r["rep"] for r in p4["reps"]] == [0, 1]
    # repetitions differ (their seeds do), so the spread is not zero
    assert p4["reps"][0]["rms_deg"] != p4["reps"][1]["rms_deg"]
    assert p4["reachable"] == {"shoulder": True, "elbow": False}  # 45 deg > 43.7 deg
    for key in ("rms_deg", "rms_achievable_deg", "final_deg", "overshoot_deg"):
        assert set(p4[key]) == {"shoulder", "elbow"}
        assert all(math.isfinite(v) for v in p4[key].values())
    assert p4["true"]["rms_deg"]["elbow"] > 0.0
    assert (tmp_path / "a" / "report.html").stat().st_size > 50_000
    assert (tmp_path / "a" / "runs" / "paper" / "P6" / "rep1" / "truth.csv").exists()


def test_another_seed_gives_other_figures(tmp_path):
    a = run_campaign(_opts(tmp_path / "a", targets=("P4",), reps=1, jobs=1))
    b = run_campaign(_opts(tmp_path / "b", targets=("P4",), reps=1, jobs=1, seed=2))
    ra = a.metrics["controllers"]["paper"]["targets"]["P4"]["rms_deg"]
    rb = b.metrics["controllers"]["paper"]["targets"]["P4"]["rms_deg"]
    assert ra != rb


def test_interrupted_campaign_leaves_a_valid_partial_report(tmp_path, monkeypatch):
    real = lockstep.run_lockstep
    calls = []

    def stop_on_third(*a, **kw):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*a, **kw)

    monkeypatch.setattr(lockstep, "run_lockstep", stop_on_third)
    result = run_campaign(_opts(tmp_path, jobs=1))
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert not m["complete"] and m["runs_done"] == 2 and m["runs_planned"] == 4
    assert list(m["controllers"]["paper"]["targets"]) == ["P4"]
    assert result.exit_code == 130
    text = (tmp_path / "report.md").read_text()
    assert "2 of 4 (INTERRUPTED: partial results)" in text


def test_a_campaign_stopped_by_a_run_that_could_not_start_says_why(tmp_path, monkeypatch, capsys):
    real = runner._lockstep
    reason = "error: the board on /dev/pts/0 is in FAULT: OVERRUN (the loop did not hold its rate)"

    def first_then_refused(opts, keys, out):
        it = real(opts, keys, out)
        yield next(it)
        # as the emulator engine stops: a board in FAULT refuses every next run
        yield runner.RunOutcome(keys[1], reason, 3)

    monkeypatch.setattr(runner, "_lockstep", first_then_refused)
    result = run_campaign(_opts(tmp_path, jobs=1))
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert not m["complete"] and m["stopped"] == reason and m["runs_done"] == 2
    assert result.exit_code == 1  # not 130: nobody pressed Ctrl-C
    assert f"STOPPED, partial results: {reason}" in (tmp_path / "report.md").read_text()
    from host.cli.campaign import _report

    _report(result)
    printed = capsys.readouterr().out
    assert "2 of 4 runs" in printed and f"(stopped: {reason})" in printed


def test_lockstep_and_emulator_agree(tmp_path):
    # On the improved law: the paper's PD is bang-bang, so its limit cycle's phase (and
    # with it the RMS) depends on every microsecond of real-time jitter.
    targets = ("P1", "P3", "P4", "P6")
    kw = dict(targets=targets, reps=1, controllers=("improved",))
    lock = run_campaign(_opts(tmp_path / "l", jobs=2, **kw))
    emu = run_campaign(_opts(tmp_path / "e", engine="emulator", **kw))
    done = dict(emu.metrics["controllers"].get("improved", {}).get("targets", {}))
    # A run on the emulated board fails when this machine stops the emulator (or its
    # simulated IMUs) for longer than the joints' timeout: the board goes safe, as it
    # must, with a STALE fault, and the campaign stops there (clearing it is the
    # operator's call). Such a run is the machine's: its target and those not run get
    # one more go, on a fresh board. Any other failure is this test's.
    failed = emu.metrics["runs_failed"]
    assert all("STALE" in r["exit_reason"] for r in failed), failed
    if not emu.metrics["complete"]:
        assert failed and "STALE" in str(emu.metrics["stopped"]), emu.metrics["stopped"]
    redo = {r["target"] for r in failed} | {t for t in targets if t not in done}
    if redo:
        again_kw = dict(kw, targets=tuple(t for t in targets if t in redo))
        again = run_campaign(_opts(tmp_path / "e2", engine="emulator", **again_kw))
        done.update(again.metrics["controllers"].get("improved", {}).get("targets", {}))
        failed = again.metrics["runs_failed"]
        assert again.metrics["complete"] or failed, again.metrics["stopped"]
    assert len(failed) <= 1, failed
    agree = []
    for t in targets:
        if t not in done:
            continue
        a = lock.metrics["controllers"]["improved"]["targets"][t]["true"]["rms_deg"]
        b = done[t]["true"]["rms_deg"]
        if all(abs(a[j] - b[j]) <= 1.0 for j in a):
            agree.append(t)
    assert len(agree) >= 2, (lock.metrics, emu.metrics)


def test_campaign_cli_errors_are_one_line(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["campaign", "--out", str(blocker)]) == 2
    assert main(["campaign", "--out", str(tmp_path / "x"), "--targets", ","]) == 2
    assert main(["campaign", "--out", str(tmp_path / "y"), "--controller", "nope"]) == 2
    assert main(["campaign", "--out", str(tmp_path / "z"), "--targets", "P0"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 4 and all(line.startswith("error: ") for line in err)
    assert "is a file" in err[0] and "name at least one target" in err[1]
    assert "unknown; expected one of paper" in err[2] and "P0 is the start pose" in err[3]


def test_campaign_json_prints_the_metrics(tmp_path, capsys):
    out = tmp_path / "c"
    code = main(
        [
            "campaign",
            "--out",
            str(out),
            "--targets",
            "P6",
            "--reps",
            "1",
            "--json",
            "--no-progress",
            "--jobs",
            "1",
        ]
    )
    assert code == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads((out / "metrics.json").read_text())
    assert printed["controllers"]["paper"]["targets"]["P6"]["reachable"]["elbow"] is True
