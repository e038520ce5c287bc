"""Campaign metrics on synthetic runs whose answers are known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from host.campaign.metrics import (
    RunSeries,
    aggregate,
    reachable_ranges,
    rms,
    run_metrics,
    step_info,
    switch_count,
)
from host.rig import load_rig


def _series(t, sp, angle, pump=None, vent=None, t_traj=0.0, t_hold=None, t_end=None):
    n = len(t)
    return RunSeries(
        t_s=t,
        setpoint_rad=sp,
        estimate_rad=angle,
        truth_rad=None,
        pump_pct=np.zeros((n, 4)) if pump is None else pump,
        vent_pct=np.full((n, 4), 100.0) if vent is None else vent,
        t_traj_s=t_traj,
        t_hold_s=t[-1] if t_hold is None else t_hold,
        t_end_s=t[-1] if t_end is None else t_end,
        start_rad=sp[np.searchsorted(t, t_traj)],
        target_rad=sp[-1],
    )


def test_constant_offset_gives_that_rms_and_final_error():
    t = np.arange(0, 3, 0.01)
    sp = np.column_stack([np.full_like(t, 0.5), np.full_like(t, 0.2)])
    off = np.radians([2.0, -3.0])
    m = run_metrics(_series(t, sp, sp - off), load_rig(), reachable_ranges(load_rig()))
    assert m["rms_deg"]["shoulder"] == pytest.approx(2.0)
    assert m["rms_deg"]["elbow"] == pytest.approx(3.0)
    assert m["final_deg"]["shoulder"] == pytest.approx(2.0)
    assert m["final_deg"]["elbow"] == pytest.approx(-3.0)


def test_first_order_step_rise_and_settling_times():
    tau = 0.2
    t = np.arange(0, 5, 0.0005)
    y = 1.0 - np.exp(-t / tau)
    info = step_info(t, y, 0.0, 0.0, 1.0)
    assert info["rise_s"] == pytest.approx(tau * math.log(9), rel=1e-3)
    assert info["settling_s"] == pytest.approx(tau * math.log(50), rel=1e-3)
    assert info["overshoot"] == pytest.approx(0.0)


def test_second_order_overshoot_matches_the_closed_form():
    zeta, wn = 0.3, 10.0
    t = np.arange(0, 4, 0.0005)
    _, y = signal.step(signal.TransferFunction([wn**2], [1, 2 * zeta * wn, wn**2]), T=t)
    info = step_info(t, 0.2 + 0.8 * y, 0.0, 0.2, 1.0)
    expected = math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2)) * 0.8
    assert info["overshoot"] == pytest.approx(expected, rel=1e-3)


def test_a_response_that_never_arrives_has_no_rise_or_settling_time():
    t = np.arange(0, 2, 0.01)
    info = step_info(t, 0.5 * (1 - np.exp(-t / 0.1)), 0.0, 0.0, 1.0)
    assert info["rise_s"] is None and info["settling_s"] is None


def test_switch_count_of_a_known_duty_sequence():
    duty = np.array([[0, 100], [50, 100], [50, 0], [0, 0], [30, 100], [30, 100]], dtype=float)
    # column 0: 0->50, 50->0, 0->30 = 3; column 1: 100->0, 0->100 = 2
    assert switch_count(duty) == 5
    assert switch_count(np.zeros((10, 4))) == 0


def test_run_switches_count_pumps_and_vents_in_the_window_only():
    t = np.arange(0, 1, 0.1)
    sp = np.zeros((10, 2))
    pump = np.zeros((10, 4))
    pump[[1, 3, 7], 2] = 50.0  # each on for one sample: 2 switches each (if in the window)
    vent = np.full((10, 4), 100.0)
    s = _series(t, sp, sp, pump=pump, vent=vent, t_traj=0.25)
    m = run_metrics(s, load_rig(), reachable_ranges(load_rig()))
    assert m["switches"] == 4  # the pulse at index 1 is before the trajectory


def test_paper_rig_reach_elbow_43_7_deg_shoulder_whole_range():
    reach = reachable_ranges(load_rig())
    assert math.degrees(reach["elbow"][1]) == pytest.approx(16.11 / 36.88 * 100, rel=1e-9)
    assert reach["elbow"][0] == 0.0
    assert reach["shoulder"] == (0.0, pytest.approx(math.pi / 2))


def test_achievable_error_clips_the_setpoint_to_the_reach():
    rig = load_rig()
    reach = reachable_ranges(rig)
    t = np.arange(0, 2, 0.01)
    sp = np.column_stack([np.full_like(t, 0.3), np.full_like(t, math.pi / 2)])
    angle = np.column_stack([np.full_like(t, 0.3), np.full_like(t, reach["elbow"][1])])
    m = run_metrics(_series(t, sp, angle), rig, reach)
    assert m["rms_deg"]["elbow"] == pytest.approx(90 - 16.11 / 36.88 * 100, rel=1e-6)
    assert m["rms_achievable_deg"]["elbow"] == pytest.approx(0.0, abs=1e-9)
    assert m["reachable"] == {"shoulder": True, "elbow": False}


def test_wrist_error_of_a_known_offset():
    rig = load_rig()
    t = np.arange(0, 1, 0.01)
    sp = np.column_stack([np.full_like(t, 0.0), np.full_like(t, 0.0)])
    angle = np.column_stack([np.full_like(t, 0.0), np.full_like(t, math.pi / 2)])
    m = run_metrics(_series(t, sp, angle), rig, reachable_ranges(rig))
    # forearm (70 mm) along x vs along z: the chord of a right angle
    assert m["wrist_rms_mm"] == pytest.approx(70 * math.sqrt(2))
    assert m["wrist_final_mm"] == pytest.approx(70 * math.sqrt(2))


def test_aggregate_mean_and_spread():
    reps = [
        {"rms_deg": {"shoulder": x, "elbow": 2 * x}, "switches": x, "faults": [], "reachable": {}}
        for x in (1.0, 2.0, 3.0)
    ]
    agg = aggregate(reps)
    assert agg["rms_deg"]["elbow"] == pytest.approx(4.0)
    assert agg["spread"]["rms_deg"]["shoulder"] == pytest.approx(1.0)
    assert agg["switches"] == pytest.approx(2.0)
    assert len(agg["reps"]) == 3


def test_rms_ignores_nan_and_is_nan_for_nothing():
    assert rms(np.array([3.0, math.nan, -3.0])) == pytest.approx(3.0)
    assert math.isnan(rms(np.array([math.nan])))


def test_a_last_row_cut_by_a_killed_host_is_not_read_as_data(tmp_path):
    from host.campaign.metrics import load_series
    from host.run.lockstep import run_lockstep

    res = run_lockstep("P4", seed=3, log_folder=tmp_path / "run", settle_s=0.3, hold_s=0.3)
    assert res.run.exit_code == 0
    log = tmp_path / "run" / "telemetry.csv"
    whole = load_series(tmp_path / "run")
    text = log.read_text()
    last = text.rstrip("\n").rsplit("\n", 1)[1]
    for keep in (len(last) // 2, len(last) - 1):  # cells missing; the last number cut short
        log.write_text(text[: len(text) - len(last) - 1 + keep])
        cut = load_series(tmp_path / "run")
        assert np.array_equal(cut.t_s, whole.t_s[:-1]), keep
        assert np.array_equal(cut.pump_pct, whole.pump_pct[:-1], equal_nan=True), keep
