"""A campaign's report survives a Ctrl-C while its figures are drawn, and `report` rebuilds it."""

from __future__ import annotations

import json
import shutil

import host.campaign.report as report
from host.campaign.runner import CampaignOptions, run_campaign
from host.cli import main


def _campaign(out):
    opts = CampaignOptions(out=str(out), targets=("P1",), reps=1, progress=False, jobs=1)
    return run_campaign(opts)


def _files(folder):
    return {
        p.relative_to(folder).as_posix(): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and (p.name.startswith("report.") or p.parent.name == "figures")
    }


def test_report_rebuilds_the_report_and_figures_byte_for_byte(tmp_path, capsys):
    out = tmp_path / "c"
    assert _campaign(out).exit_code == 0
    before = _files(out)
    assert {"report.md", "report.html", "figures/fig10_joint_error.png"} <= set(before)
    (out / "report.md").unlink()
    (out / "report.html").unlink()
    shutil.rmtree(out / "figures")
    assert main(["report", str(out)]) == 0
    assert f"report: {out / 'report.md'}" in capsys.readouterr().out
    assert _files(out) == before
    rows = [r for r in before["report.md"].decode().splitlines() if r.startswith("| P1 |")]
    assert rows and all(" ± " not in r for r in rows)  # one repetition: no spread to show
    assert "| P1 | BO | 1 | 0 |" in rows[0]


def test_a_ctrl_c_while_the_figures_are_drawn_leaves_a_report_that_says_so(
    tmp_path, monkeypatch, capsys
):
    def interrupted(*_a, **_k):
        raise KeyboardInterrupt

    monkeypatch.setattr(report.figures, "joint_error", interrupted)
    out = tmp_path / "c"
    result = _campaign(out)
    assert result.exit_code == 130
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["complete"] is False and metrics["stopped"] == "interrupted"
    assert metrics["runs_done"] == 1 and metrics["controllers"]["paper"]["targets"]["P1"]
    md = (out / "report.md").read_text()
    assert "figures/" not in md  # the text alone: no figure it did not finish
    assert "draws them" in capsys.readouterr().err
    monkeypatch.undo()
    assert main(["report", str(out)]) == 0  # the figures, drawn again
    assert "figures/fig10_joint_error.png" in (out / "report.md").read_text()


def test_report_of_a_folder_that_is_no_campaign_is_one_line(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no metrics.json (is it a campaign folder?)" in err and err.count("\n") == 1
    (tmp_path / "metrics.json").write_text("{not json")
    assert main(["report", str(tmp_path)]) == 2
    assert "metrics.json: cannot read it" in capsys.readouterr().err
