"""Joint angles from quaternions: quaternion helpers against scipy, estimator accuracy."""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import pytest
import scipy.optimize
from scipy.spatial.transform import Rotation

from host.geometry.kinematics import link_frames
from host.geometry.targets import get_target
from host.geometry.trajectory import plan
from host.imu.angles import (
    JointAngleEstimator,
    as_quat,
    mean_quat,
    qconj,
    qmul,
    rotvec,
    twist_angle,
)
from host.imu.metawear import parse_quaternion
from host.rig import Rig, parse_rig
from host.sim.imu import SAMPLE_PERIOD_S, SimulatedImus
from tests.support.rigs import start_calibrated_rig

RNG_SEED = 20240611


@pytest.fixture(scope="module")
def rig() -> Rig:
    return start_calibrated_rig()


def changed(rig: Rig, section: str, **values: Any) -> Rig:
    data = copy.deepcopy(rig.raw)
    data[section].update(values)
    return parse_rig(data)


def wxyz(r: Rotation) -> np.ndarray:
    x, y, z, w = r.as_quat()
    return np.array([w, x, y, z])


def scipy_rot(q: Any) -> Rotation:
    return Rotation.from_quat([q[1], q[2], q[3], q[0]])


class ScipySensors:
    """Reference sensor model built with scipy only: q = W * R_segment * M."""

    def __init__(self, rig: Rig, mount_u: Rotation, mount_f: Rotation, world: Rotation) -> None:
        self.rig, self.mount_u, self.mount_f, self.world = rig, mount_u, mount_f, world

    def read(self, ts: float, te: float) -> tuple[np.ndarray, np.ndarray]:
        g = self.rig.geometry
        t01, t02 = link_frames(ts, te, g.upper_arm_m, g.forearm_m)
        qu = self.world * Rotation.from_matrix(t01[:3, :3]) * self.mount_u
        qf = self.world * Rotation.from_matrix(t02[:3, :3]) * self.mount_f
        return wxyz(qu), wxyz(qf)


# --- quaternion helpers against scipy -------------------------------------


def test_qmul_conj_rotvec_match_scipy() -> None:
    rng = np.random.default_rng(RNG_SEED)
    a_all = Rotation.random(50, random_state=rng)
    b_all = Rotation.random(50, random_state=rng)
    for a, b in zip(a_all, b_all, strict=True):
        qa = as_quat(wxyz(a))
        qb = as_quat(wxyz(b))
        prod = scipy_rot(qmul(qa, qb))
        assert (prod * (a * b).inv()).magnitude() < 1e-12
        assert (scipy_rot(qconj(qa)) * a).magnitude() < 1e-12
        assert rotvec(qa) == pytest.approx(a.as_rotvec(), abs=1e-12)
        neg = tuple(-v for v in qa)
        assert rotvec(neg) == pytest.approx(a.as_rotvec(), abs=1e-12)  # type: ignore[arg-type]


def _twist_reference(q: Rotation, axis: np.ndarray) -> float:
    """The twist about ``axis`` is the rotation about it closest to ``q`` (geodesic distance)."""

    def dist(phi: float) -> float:
        return float((q * Rotation.from_rotvec(phi * axis).inv()).magnitude())

    grid = np.linspace(-math.pi, math.pi, 73)
    start = grid[int(np.argmin([dist(p) for p in grid]))]
    res = scipy.optimize.minimize_scalar(
        dist, bounds=(start - 0.1, start + 0.1), method="bounded", options={"xatol": 1e-10}
    )
    return float(res.x)


def test_twist_angle_is_the_closest_rotation_about_the_axis() -> None:
    rng = np.random.default_rng(RNG_SEED + 1)
    for _ in range(40):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        theta = rng.uniform(-3.0, 3.0)
        swing_axis = np.cross(axis, rng.normal(size=3))
        swing_axis /= np.linalg.norm(swing_axis)
        swing = Rotation.from_rotvec(rng.uniform(0.0, 2.5) * swing_axis)
        q = swing * Rotation.from_rotvec(theta * axis)
        got = twist_angle(as_quat(wxyz(q)), axis)
        assert got == pytest.approx(theta, abs=1e-9)
        assert got == pytest.approx(_twist_reference(q, axis), abs=1e-6)
        neg = as_quat(-wxyz(q))
        assert twist_angle(neg, axis) == pytest.approx(theta, abs=1e-9)


def test_bad_quaternions_are_refused() -> None:
    with pytest.raises(ValueError, match="expected 4 components"):
        as_quat([1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="not a unit quaternion"):
        as_quat([0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="not a unit quaternion"):
        as_quat([math.nan, 0.0, 0.0, 1.0])


# --- the estimator ----------------------------------------------------------


def test_estimate_before_calibrate_is_an_error(rig: Rig) -> None:
    with pytest.raises(RuntimeError, match="calibrate"):
        JointAngleEstimator(rig).estimate(np.array([1.0, 0, 0, 0]), np.array([1.0, 0, 0, 0]))


def test_aligned_sensors_give_exact_angles_in_any_earth_frame(rig: Rig) -> None:
    rng = np.random.default_rng(RNG_SEED + 2)
    ident = Rotation.identity()
    sensors = ScipySensors(rig, ident, ident, Rotation.random(random_state=rng))
    est = JointAngleEstimator(rig)
    est.calibrate(*sensors.read(*rig.start_pose()))
    grid = np.linspace(0.0, math.pi / 2, 7)
    for ts in grid:
        for te in grid:
            qu, qf = sensors.read(ts, te)
            assert est.estimate(qu, qf) == pytest.approx((ts, te), abs=1e-9)
            assert est.estimate(-qu, qf) == pytest.approx((ts, te), abs=1e-9)  # q and -q


def test_axes_are_learnt_from_the_motion(rig: Rig) -> None:
    rng = np.random.default_rng(RNG_SEED + 3)

    def mount(deg: float) -> Rotation:
        axis = rng.normal(size=3)
        return Rotation.from_rotvec(math.radians(deg) * axis / np.linalg.norm(axis))

    m_u, m_f = mount(20.0), mount(25.0)
    sensors = ScipySensors(rig, m_u, m_f, Rotation.random(random_state=rng))
    est = JointAngleEstimator(rig)
    est.calibrate(*sensors.read(*rig.start_pose()))
    for k in range(101):  # P0 -> P5 in 100 samples, no noise
        s = k / 100
        est.estimate(*sensors.read(math.pi / 2 - s * math.pi / 4, s * math.pi / 2))
    # True axes in the sensor frames: the segment axes (y1, z2) seen through the mountings.
    true_s = m_u.inv().apply([0.0, 1.0, 0.0])
    true_e = m_f.inv().apply([0.0, 0.0, 1.0])
    axis_s, axis_e = est.axes
    assert math.degrees(math.acos(min(1.0, float(np.dot(axis_s, true_s))))) < 0.5
    assert math.degrees(math.acos(min(1.0, float(np.dot(axis_e, true_e))))) < 0.5
    got = est.estimate(*sensors.read(0.3, 1.2))
    assert np.degrees(np.abs(np.array(got) - (0.3, 1.2))).max() < 0.05


def test_calibration_at_the_rest_pose(rig: Rig) -> None:
    r = changed(rig, "imu", calibration_pose="rest")
    est = JointAngleEstimator(r)
    rest = (r.plant["shoulder"].rest_rad, r.plant["elbow"].rest_rad)
    assert est.calibration_pose_rad == rest
    assert JointAngleEstimator(rig).calibration_pose_rad == rig.start_pose()
    rng = np.random.default_rng(RNG_SEED + 4)
    ident = Rotation.identity()
    sensors = ScipySensors(r, ident, ident, Rotation.random(random_state=rng))
    est.calibrate(*sensors.read(*rest))
    assert est.estimate(*sensors.read(1.4, 0.2)) == pytest.approx((1.4, 0.2), abs=1e-9)


def paper_runs() -> list[tuple[str, np.ndarray, np.ndarray]]:
    """P0 -> Pi -> P0 for i = 1..8 (Table III), quintic, holds at both ends; 100 Hz."""
    rig = start_calibrated_rig()
    runs = []
    for i in range(1, 9):
        target = get_target(f"P{i}")
        out = plan(target, rig)
        back = plan(get_target("P0"), rig, start_rad=target.joints_rad)
        t_go = np.arange(0.0, out.duration_s + 0.5, SAMPLE_PERIOD_S)
        t_back = np.arange(0.0, back.duration_s + 0.5, SAMPLE_PERIOD_S)
        hold = np.tile(rig.start_pose(), (30, 1))
        theta = np.vstack([hold, out.sample(t_go)[0], back.sample(t_back)[0]])
        runs.append((target.name, SAMPLE_PERIOD_S * np.arange(len(theta)), theta))
    return runs


def track(
    rig: Rig,
    seed: int,
    t: np.ndarray,
    theta: np.ndarray,
    learn: bool = True,
    calibration_pairs: int = 10,
) -> np.ndarray:
    """Errors (deg, (N, 2)) of the estimate against the truth, through the sensor bytes.

    The run starts at rest at the calibration pose; the first ``calibration_pairs``
    fresh pairs calibrate (as PairedQuaternionSource does).
    """
    imus = SimulatedImus(rig, seed=seed)
    est = JointAngleEstimator(rig, learn_axes=learn)
    latest: dict[int, np.ndarray] = {}
    cal: list[tuple[np.ndarray, np.ndarray]] = []
    errors = []
    for tk, th in zip(t, theta, strict=True):
        arrived = imus.slot(float(tk), float(th[0]), float(th[1]))
        for index, data in arrived:
            latest[index] = np.array(parse_quaternion(data))
        if len(arrived) < 2:
            continue  # compare only fresh pairs with the truth of their own slot
        if not est.calibrated:
            cal.append((latest[0], latest[1]))
            if len(cal) == calibration_pairs:
                est.calibrate(np.array([u for u, _ in cal]), np.array([f for _, f in cal]))
            continue
        errors.append(np.degrees(np.array(est.estimate(latest[0], latest[1])) - th))
    return np.array(errors)


@pytest.mark.parametrize("mounting_deg", [None, (30.0, 40.0)])
def test_paper_trajectories_tracked_within_1_deg_rms(
    rig: Rig, mounting_deg: tuple[float, float] | None
) -> None:
    r = rig
    if mounting_deg is not None:
        r = changed(
            rig,
            "sim",
            upper_arm_mounting_error_deg=mounting_deg[0],
            forearm_mounting_error_deg=mounting_deg[1],
        )
    assert min(r.sim.upper_arm_mounting_error_deg, r.sim.forearm_mounting_error_deg) >= 10
    assert r.sim.quaternion_noise_deg > 0 and r.sim.packet_loss > 0
    worst = np.zeros(2)
    worst_one_pair = np.zeros(2)
    for k, (name, t, theta) in enumerate(paper_runs()):
        err = track(r, seed=r.sim.seed + k, t=t, theta=theta)
        rms = np.sqrt(np.mean(err**2, axis=0))
        one = np.sqrt(np.mean(track(r, r.sim.seed + k, t, theta, calibration_pairs=1) ** 2, 0))
        print(
            f"{name}: RMS error shoulder {rms[0]:.3f} deg, elbow {rms[1]:.3f} deg "
            f"(calibrated on one pair: {one[0]:.3f}, {one[1]:.3f})"
        )
        worst = np.maximum(worst, rms)
        worst_one_pair = np.maximum(worst_one_pair, one)
        assert np.all(rms < 1.0), name
    print(f"worst RMS over P1..P8: shoulder {worst[0]:.3f} deg, elbow {worst[1]:.3f} deg")
    print(f"  calibrated on one pair: {worst_one_pair[0]:.3f}, {worst_one_pair[1]:.3f} deg")


def test_learning_the_axes_is_what_removes_the_mounting_error(rig: Rig) -> None:
    r = changed(
        rig,
        "sim",
        upper_arm_mounting_error_deg=30.0,
        forearm_mounting_error_deg=40.0,
        quaternion_noise_deg=0.0,
        heading_drift_deg_per_min=0.0,
    )
    name, t, theta = paper_runs()[7]  # P8: both joints move by pi/2
    learnt = np.sqrt(np.mean(track(r, 3, t, theta) ** 2, axis=0))
    nominal = np.sqrt(np.mean(track(r, 3, t, theta, learn=False) ** 2, axis=0))
    print(f"{name}, no noise: RMS learnt axes {learnt} deg, nominal axes {nominal} deg")
    assert np.all(learnt < 0.1)
    assert nominal.max() > 1.0


def test_calibration_average_matches_scipy_mean() -> None:
    rng = np.random.default_rng(RNG_SEED + 5)
    base = Rotation.random(random_state=rng)
    samples = base * Rotation.from_rotvec(rng.normal(scale=0.05, size=(20, 3)))
    quats = [as_quat(wxyz(s) * (1 if k % 3 else -1)) for k, s in enumerate(samples)]
    got = scipy_rot(mean_quat(quats))
    assert (got * samples.mean().inv()).magnitude() < 1e-9
    assert mean_quat(quats[:1]) == quats[0]
