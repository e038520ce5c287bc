"""Quintic time scaling (Lynch & Park, Modern Robotics, Sec. 9.2.2) and trajectory planning."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from host.errors import UserError
from host.geometry.kinematics import forward
from host.geometry.targets import TARGETS, get_target
from host.geometry.trajectory import (
    INFANT_PEAK_WRIST_SPEED_M_S,
    QuinticTrajectory,
    plan,
    quintic_coefficients,
)
from host.rig import Rig, load_rig

RIG = load_rig()
D_SE, D_EW = RIG.geometry.upper_arm_m, RIG.geometry.forearm_m


def _with_joint_limits(rig: Rig, **changes: float) -> Rig:
    joints = {k: dataclasses.replace(j, **changes) for k, j in rig.joints.items()}
    return dataclasses.replace(rig, joints=joints)


def _wrist_by_differences(p, n: int = 20001) -> tuple[np.ndarray, np.ndarray]:
    """Wrist speed from finite differences of FK positions, and the chord path length."""
    t = np.linspace(0, p.duration_s, n)
    q, _, _ = p.sample(t)
    xyz = forward(q[:, 0], q[:, 1], D_SE, D_EW)
    step = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    return step / np.diff(t), step.sum()


def test_coefficients_match_the_closed_form():
    # Rest to rest: q(t) = q0 + (q1 - q0) (10 s^3 - 15 s^4 + 6 s^5), s = t / T.
    q0, q1, T = np.array([0.3, -1.0]), np.array([1.2, 0.5]), 0.8
    c = quintic_coefficients(q0, q1, T)
    dq = q1 - q0
    expected = np.array([6 * dq / T**5, -15 * dq / T**4, 10 * dq / T**3, 0 * dq, 0 * dq, q0])
    np.testing.assert_allclose(c, expected, rtol=1e-12, atol=1e-12)


def test_boundary_conditions_hold_exactly():
    tr = QuinticTrajectory([1.5707963267948966, 0.0], [0.25, 1.3], 0.73)
    q, qd, qdd = tr.sample(np.array([0.0, tr.duration_s]))
    np.testing.assert_allclose(q[0], tr.q0, atol=1e-15)
    np.testing.assert_allclose(q[1], tr.q1, atol=1e-14)
    # interior evaluation of the derivative polynomials at the ends (not the hold branch)
    eps = 1e-9
    _, qd_e, qdd_e = tr.sample(np.array([eps, tr.duration_s - eps]))
    np.testing.assert_allclose(qd_e, 0.0, atol=1e-13)
    np.testing.assert_allclose(qdd_e, 0.0, atol=1e-6)
    np.testing.assert_array_equal(qd, 0.0)
    np.testing.assert_array_equal(qdd, 0.0)


def test_holds_before_and_after():
    tr = QuinticTrajectory([0.1, 0.2], [0.9, 0.4], 1.0)
    q, qd, qdd = tr.sample(np.array([-1.0, 1.0, 2.0, 50.0]))
    np.testing.assert_allclose(q[0], [0.1, 0.2])
    np.testing.assert_allclose(q[1:], [[0.9, 0.4]] * 3, atol=1e-14)
    assert np.all(qd == 0) and np.all(qdd == 0)
    assert tr.sample(0.5)[0].shape == (2,)
    assert tr.sample(np.zeros((3, 4)))[0].shape == (3, 4, 2)


def test_derivatives_match_finite_differences():
    tr = QuinticTrajectory([0.1, 1.5], [1.4, 0.2], 0.9)
    t = np.linspace(0.05, 0.85, 30)
    h = 1e-6
    q_p, qd_p, _ = tr.sample(t + h)
    q_m, qd_m, _ = tr.sample(t - h)
    _, qd, qdd = tr.sample(t)
    np.testing.assert_allclose(qd, (q_p - q_m) / (2 * h), atol=1e-7)
    np.testing.assert_allclose(qdd, (qd_p - qd_m) / (2 * h), atol=1e-6)


def test_peak_over_average_of_a_straight_quintic_is_15_over_8():
    tr = QuinticTrajectory([0.0], [1.0], 2.0)
    t = np.linspace(0, 2.0, 100001)
    _, qd, qdd = tr.sample(t)
    average = 1.0 / 2.0
    assert qd.max() / average == pytest.approx(15 / 8, rel=1e-9)
    np.testing.assert_allclose(tr.peak_velocity_rad_s, qd.max(), rtol=1e-9)
    np.testing.assert_allclose(tr.peak_acceleration_rad_s2, np.abs(qdd).max(), rtol=1e-7)


@pytest.mark.parametrize("name", ["P1", "P2", "P3", "P6"])
def test_single_joint_moves_give_15_over_8_at_the_wrist(name):
    # BO and DO move one joint: the wrist runs along a circle at a speed
    # proportional to that joint's rate, so the ratio is the quintic's.
    p = plan(name, RIG)
    assert p.peak_wrist_speed_m_s / p.average_wrist_speed_m_s == pytest.approx(15 / 8, rel=1e-6)


@pytest.mark.parametrize("name", [t.name for t in TARGETS[1:]])
def test_plan_reports_match_independent_measurements(name):
    p = plan(name, RIG)
    assert p.q0_rad == pytest.approx(RIG.start_pose())
    assert p.q1_rad == pytest.approx(get_target(name).joints_rad)
    speed, length = _wrist_by_differences(p)
    assert p.path_length_m == pytest.approx(length, rel=1e-6)
    assert p.average_wrist_speed_m_s == pytest.approx(length / p.duration_s, rel=1e-6)
    assert p.peak_wrist_speed_m_s == pytest.approx(speed.max(), rel=1e-5)
    # the automatic duration respects every limit, and one of them is tight
    t = np.linspace(0, p.duration_s, 4001)
    _, qd, qdd = p.sample(t)
    ratios = [p.peak_wrist_speed_m_s / INFANT_PEAK_WRIST_SPEED_M_S]
    for k, joint in enumerate(("shoulder", "elbow")):
        j = RIG.joints[joint]
        ratios += [np.abs(qd[:, k]).max() / j.max_velocity_rad_s]
        ratios += [np.abs(qdd[:, k]).max() / j.max_acceleration_rad_s2]
    assert max(ratios) == pytest.approx(1.0, rel=1e-4)
    assert all(r <= 1 + 1e-9 for r in ratios)


def test_wrist_speed_sets_the_duration_when_joint_limits_are_loose():
    loose = _with_joint_limits(RIG, max_velocity_rad_s=100.0, max_acceleration_rad_s2=10000.0)
    for name in ("P4", "P6", "P8"):
        p = plan(name, loose)
        assert p.duration_limited_by == "wrist peak speed"
        speed, _ = _wrist_by_differences(p)
        assert speed.max() == pytest.approx(INFANT_PEAK_WRIST_SPEED_M_S, rel=1e-5)
        # with a quintic, peak 565.4 mm/s means an average near 565.4 / 1.875, above 283
        assert p.average_wrist_speed_m_s > 0.283


def test_given_duration_is_used_and_checked():
    p = plan("P5", RIG, 2.0)
    assert p.duration_s == 2.0 and p.duration_limited_by == "given"
    with pytest.raises(UserError, match=r"elbow would peak at 9\.82 rad/s.*max_velocity_rad_s"):
        plan("P2", RIG, 0.3)
    fast = _with_joint_limits(RIG, max_velocity_rad_s=100.0, max_acceleration_rad_s2=10000.0)
    p = plan("P6", fast, 0.2)  # allowed by the joints, but faster than infant reaching
    assert p.exceeds_wrist_speed
    for bad in (0.0, -1.0, math.inf, "soon"):
        with pytest.raises(UserError, match="duration"):
            plan("P5", RIG, bad)  # type: ignore[arg-type]


def test_xyz_targets_go_through_ik_and_the_workspace():
    p = plan(get_target("P5").xyz_paper_m, RIG)
    assert p.q1_rad == pytest.approx((math.pi / 4, math.pi / 2), abs=2e-3)
    fk = forward(0.6, 0.9, D_SE, D_EW)
    assert plan(tuple(fk), RIG).q1_rad == pytest.approx((0.6, 0.9), abs=1e-12)


def test_unreachable_targets_are_refused_with_the_reason():
    with pytest.raises(UserError, match=r"unreachable: 60\.0 mm off the reachable surface"):
        plan((0.2, 0.0, 0.0), RIG)
    below = tuple(forward(0.3, -0.25, D_SE, D_EW))
    with pytest.raises(UserError, match=r"0\.250 rad below the elbow minimum"):
        plan(below, RIG)
    with pytest.raises(UserError, match="unreachable"):
        plan(get_target("P0").xyz_paper_m, RIG)
    with pytest.raises(UserError, match="unknown target 'Q1'"):
        plan("Q1", RIG)
    with pytest.raises(UserError, match="start pose"):
        plan("P0", RIG)
    narrow = dataclasses.replace(
        RIG, joints={**RIG.joints, "elbow": dataclasses.replace(RIG.joints["elbow"], max_rad=1.0)}
    )
    with pytest.raises(UserError, match=r"P2 needs theta_e = 1\.571 rad, outside the elbow"):
        plan("P2", narrow)
    with pytest.raises(UserError, match=r"above the elbow maximum 1\.000 rad"):
        plan(get_target("P8").xyz_paper_m, narrow)


def test_trajectory_rejects_bad_arguments():
    with pytest.raises(ValueError, match="duration_s"):
        QuinticTrajectory([0.0], [1.0], 0.0)
    with pytest.raises(ValueError, match="shape"):
        QuinticTrajectory([0.0, 1.0], [1.0], 1.0)
