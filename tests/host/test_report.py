"""The campaign report from synthetic runs: every figure written, the HTML self-contained."""

from __future__ import annotations

import html.parser
import math
import types

import numpy as np

from host.campaign.metrics import RunSeries, aggregate, reachable_ranges, run_metrics
from host.campaign.report import write_report
from host.geometry.targets import get_target
from host.rig import load_rig


def synthetic_run(target: str, lag_s: float, seed: int) -> RunSeries:
    """A first-order follower of a ramp from P0 to the target, capped at the elbow's reach."""
    rig = load_rig()
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 4.0, 0.01)
    q0 = np.array(rig.start_pose())
    q1 = np.array(get_target(target).joints_rad)
    ramp = np.clip((t - 1.0) / 1.0, 0, 1)[:, None]
    sp = q0 + (q1 - q0) * ramp
    truth = np.empty_like(sp)
    truth[0] = q0
    a = 0.01 / lag_s
    for i in range(1, len(t)):
        truth[i] = truth[i - 1] + a * (sp[i] - truth[i - 1])
    truth[:, 1] = np.minimum(truth[:, 1], math.radians(43.68))
    est = truth + rng.normal(0, 0.005, truth.shape)
    pump = np.zeros((len(t), 4))
    pump[:, 2] = np.where(sp[:, 1] - est[:, 1] > 0, 100.0, 0.0)
    return RunSeries(t, sp, est, truth, pump, 100.0 - pump, 1.0, 2.0, 4.0, sp[100], sp[-1])


def test_report_from_two_controllers(tmp_path):
    rig = load_rig()
    reach = reachable_ranges(rig)
    runs = {
        c: {p: [synthetic_run(p, lag, s) for s in range(2)] for p in ("P1", "P2", "P6")}
        for c, lag in (("paper", 0.15), ("improved", 0.05))
    }
    metrics = {
        "engine": "lockstep",
        "wall_s": 1.0,
        "seed": 1,
        "reps": 2,
        "targets": ["P1", "P2", "P6"],
        "rig": {"name": rig.name, "path": rig.path},
        "software_version": "0",
        "runs_done": 12,
        "runs_planned": 12,
        "complete": True,
        "controllers": {
            c: {
                "targets": {
                    p: aggregate([run_metrics(s, rig, reach) for s in g]) for p, g in per.items()
                }
            }
            for c, per in runs.items()
        },
    }
    md, page = write_report(tmp_path, metrics, runs, rig)
    text = md.read_text()
    assert "| P2 | BO | 2 | 0 | yes/no |" in text  # n, failed; the elbow at pi/2 out of reach
    assert "from the true arm (the simulated one" in text  # every target has the true arm
    side = text.split("## Side by side")[1].split("## Controller")[0]
    assert "| paper | 6 | 0 |" in side and "| improved | 6 | 0 |" in side
    paper, improved = text.split("## Controller `paper`")[1].split("## Controller `improved`")
    assert " ± " in paper  # two repetitions: a spread
    assert "bang-bang" in paper and "bang-bang" not in improved.split("## Figures")[0]
    assert "pressure servo" in improved
    assert "Large steady-state elbow error at P2" in text and "reproduced" in text
    figs = sorted(p.name for p in (tmp_path / "figures").glob("*.png"))
    assert figs == [
        "P1.png",
        "P2.png",
        "P6.png",
        "fig10_joint_error.png",
        "fig9_wrist_paths.png",
        "imu_vs_truth.png",
    ]
    assert all((tmp_path / "figures" / f).stat().st_size > 10_000 for f in figs)

    class Parser(html.parser.HTMLParser):
        imgs: list[str] = []
        tables = 0

        def handle_starttag(self, tag, attrs):
            if tag == "img":
                self.imgs.append(dict(attrs)["src"])
            if tag == "table":
                self.tables += 1

    p = Parser()
    p.feed(page.read_text())
    p.close()
    assert p.tables == 3  # side by side, then one per controller
    assert len(p.imgs) == 6 and all(src.startswith("data:image/png;base64,") for src in p.imgs)


def test_a_run_stopped_before_its_trajectory_is_left_out_of_the_figures(tmp_path):
    from dataclasses import replace

    from host.campaign.figures import joint_error, wrist_paths

    rig = load_rig()
    whole = synthetic_run("P1", 0.1, 0)
    early = whole.t_s < 0.5  # stopped while settling: no judged sample
    cut = replace(
        whole,
        t_s=whole.t_s[early],
        setpoint_rad=whole.setpoint_rad[early],
        estimate_rad=whole.estimate_rad[early],
        truth_rad=whole.truth_rad[early],
        pump_pct=whole.pump_pct[early],
        vent_pct=whole.vent_pct[early],
        t_end_s=0.49,
    )
    runs = {"paper": {"P1": [cut, whole], "P2": [cut]}}
    fig9 = wrist_paths(runs, rig, tmp_path / "fig9.png")
    fig10 = joint_error(runs, tmp_path / "fig10.png")
    assert fig9.stat().st_size > 0 and fig10.stat().st_size > 0


def test_a_run_that_ended_before_its_trajectory_draws_no_point_and_no_traceback(tmp_path):
    # a failed run of a campaign (the board faulted at once): its window holds no sample
    import numpy as np

    from host.campaign import figures

    empty = types.SimpleNamespace(
        truth_rad=np.zeros((0, 2)), estimate_rad=np.zeros((0, 2)), window=lambda: slice(0, 0)
    )
    out = figures.imu_vs_truth({"improved": {"P6": [empty]}}, tmp_path / "imu.png")
    assert out.exists() and out.stat().st_size > 0
