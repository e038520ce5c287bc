"""Paired quaternion source (calibration, staleness), the sim:<address> client and lockstep."""

from __future__ import annotations

import copy
import math
import time
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from host.errors import UserError
from host.geometry.kinematics import link_frames
from host.geometry.targets import get_target
from host.geometry.trajectory import plan
from host.imu.metawear import encode_quaternion
from host.imu.paired import PairedQuaternionSource
from host.imu.source import QuaternionSample
from host.rig import Rig, parse_rig
from host.sim.client import (
    LockstepImus,
    NotificationFeed,
    SimImuSource,
    open_sim_source,
    parse_address,
)
from host.sim.imu import SAMPLE_PERIOD_S
from host.sim.imu_server import ImuServer
from tests.support.rigs import start_calibrated_rig

pytestmark = pytest.mark.realtime  # against the wall clock: tests/conftest.py


@pytest.fixture(scope="module")
def rig() -> Rig:
    return start_calibrated_rig()


def sim_rig(rig: Rig, **sim: Any) -> Rig:
    data = copy.deepcopy(rig.raw)
    data["sim"].update(sim)
    return parse_rig(data)


def orientations(rig: Rig, ts: float, te: float) -> tuple[np.ndarray, np.ndarray]:
    """Aligned sensors in a tilted earth frame, built with scipy from the DH frames."""
    world = Rotation.from_rotvec([0.3, -0.2, 1.1])
    t01, t02 = link_frames(ts, te, rig.geometry.upper_arm_m, rig.geometry.forearm_m)
    out = []
    for t in (t01, t02):
        x, y, z, w = (world * Rotation.from_matrix(t[:3, :3])).as_quat()
        out.append(np.array([w, x, y, z]))
    return out[0], out[1]


class Clock:
    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += dt


class FakeFeed:
    """A feed as PairedQuaternionSource sees one: latest() plus optional start/close."""

    def __init__(self) -> None:
        self.sample: QuaternionSample | None = None
        self.started = 0
        self.closed = 0

    def put(self, q: np.ndarray, t_s: float) -> None:
        self.sample = QuaternionSample(t_s, *(float(v) for v in q))

    def latest(self) -> QuaternionSample | None:
        return self.sample

    def start(self) -> None:
        self.started += 1

    def close(self) -> None:
        self.closed += 1


class LiveFeed(FakeFeed):
    """A sensor that keeps streaming: its latest sample is always just now."""

    def __init__(self, q: np.ndarray, clock: Clock) -> None:
        super().__init__()
        self.q, self.clock = q, clock

    def latest(self) -> QuaternionSample | None:
        return QuaternionSample(self.clock(), *(float(v) for v in self.q))


def make_pair(
    rig: Rig, clock: Clock, pairs: int = 1
) -> tuple[PairedQuaternionSource, FakeFeed, FakeFeed]:
    up, fo = FakeFeed(), FakeFeed()
    src = PairedQuaternionSource(
        up, fo, rig, clock=clock, sleep=clock.sleep, calibration_pairs=pairs
    )
    return src, up, fo


def put_pose(rig: Rig, up: FakeFeed, fo: FakeFeed, pose: tuple[float, float], t: float) -> None:
    qu, qf = orientations(rig, *pose)
    up.put(qu, t)
    fo.put(qf, t)


def test_calibrates_on_start_and_measures(rig: Rig) -> None:
    clock = Clock()
    src, up, fo = make_pair(rig, clock)
    put_pose(rig, up, fo, rig.start_pose(), clock.t)
    src.start()
    assert up.started == fo.started == 1
    assert src.calibrated
    clock.t += 0.01
    put_pose(rig, up, fo, (0.4, 1.1), clock.t)
    s = src.read()
    assert s.valid == (True, True)
    assert s.theta_rad == pytest.approx((0.4, 1.1), abs=1e-9)
    assert s.t_s == clock.t
    src.close()
    src.close()
    assert up.closed == fo.closed == 1


def test_stale_sensors_invalidate_their_joints_within_the_stall_timeout(rig: Rig) -> None:
    stall = rig.imu.stall_timeout_s
    assert stall == pytest.approx(0.1)
    clock = Clock()
    src, up, fo = make_pair(rig, clock)
    put_pose(rig, up, fo, rig.start_pose(), clock.t)
    src.start()
    t_data = clock.t
    # The same sample stays usable up to the timeout, with its own timestamp...
    clock.t = t_data + stall
    s = src.read()
    assert s.valid == (True, True) and s.t_s == t_data
    # ...and not a microsecond longer.
    clock.t = t_data + stall + 1e-6
    s = src.read()
    assert s.valid == (False, False)
    assert all(math.isnan(v) for v in s.theta_rad)
    # Forearm stalls, upper arm fresh: the shoulder is still measured, the elbow is not.
    qu, _ = orientations(rig, 1.2, 0.5)
    up.put(qu, clock.t)
    s = src.read()
    assert s.valid == (True, False)
    assert s.theta_rad[0] == pytest.approx(1.2, abs=1e-9) and math.isnan(s.theta_rad[1])
    # Upper arm stalls, forearm fresh: both joints need the upper arm.
    clock.t += 0.2
    _, qf = orientations(rig, 1.2, 0.5)
    fo.put(qf, clock.t)
    assert src.read().valid == (False, False)
    # Both fresh again: both valid.
    put_pose(rig, up, fo, (1.2, 0.5), clock.t)
    s = src.read()
    assert s.valid == (True, True)
    assert s.theta_rad == pytest.approx((1.2, 0.5), abs=1e-9)


def test_start_without_data_names_the_missing_sensor(rig: Rig) -> None:
    clock = Clock()
    src, up, fo = make_pair(rig, clock)
    with pytest.raises(
        UserError, match="no data from the upper-arm IMU, no data from the forearm IMU within 5 s"
    ):
        src.start()
    assert clock.t == pytest.approx(105.0, abs=0.01)  # waited the timeout on its clock
    qu, qf = orientations(rig, *rig.start_pose())
    up, fo = LiveFeed(qu, clock), FakeFeed()
    src = PairedQuaternionSource(up, fo, rig, clock=clock, sleep=clock.sleep)
    with pytest.raises(UserError, match=r"paired IMUs: no data from the forearm IMU within"):
        src.start()
    assert not src.read().valid[0]  # not calibrated: nothing is valid
    fo.put(qf, clock.t - 1.0)
    with pytest.raises(UserError, match=r"the forearm IMU stopped \(6.00 s ago\)"):
        src.start()


def test_calibration_averages_distinct_fresh_pairs(rig: Rig) -> None:
    clock = Clock()
    src, up, fo = make_pair(rig, clock, pairs=3)
    put_pose(rig, up, fo, rig.start_pose(), clock.t)
    assert not src.poll_calibration()
    assert not src.poll_calibration()  # the same pair again does not count
    for _ in range(2):
        clock.t += SAMPLE_PERIOD_S
        put_pose(rig, up, fo, rig.start_pose(), clock.t)
        done = src.poll_calibration()
    assert done and src.calibrated
    with pytest.raises(ValueError, match="calibration_pairs = 0"):
        make_pair(rig, clock, pairs=0)


def test_calibration_pairs_default_comes_from_the_rig(rig: Rig) -> None:
    src, _, _ = make_pair(rig, Clock(), pairs=1)
    assert src.calibration_pairs == 1
    assert PairedQuaternionSource(FakeFeed(), FakeFeed(), rig).calibration_pairs == int(
        rig.imu.calibration_samples
    )


def test_notification_feed_parses_and_counts_bad_data() -> None:
    feed = NotificationFeed("upper arm")
    assert feed.latest() is None
    feed.push(b"\x19\x08" + bytes(16), 1.0)  # Euler angles, not a quaternion
    assert feed.latest() is None and feed.bad == 1 and "19 08" in str(feed.last_error)
    feed.push(encode_quaternion(0.5, 0.5, 0.5, 0.5), 2.0)
    assert feed.latest() == QuaternionSample(2.0, 0.5, 0.5, 0.5, 0.5)
    assert feed.count == 1


@pytest.mark.parametrize("address", ["", "localhost", "127.0.0.1:", ":5", "h:0", "h:70000", "h:x"])
def test_bad_addresses_are_user_errors(address: str) -> None:
    with pytest.raises(UserError, match="expected sim:HOST:PORT"):
        parse_address(address)


def test_refused_connection_names_the_address(rig: Rig) -> None:
    server = ImuServer(lambda: (1.0, 0.0), rig)
    address = server.address
    server.stop()  # the port is now closed
    src = open_sim_source(address, rig)
    with pytest.raises(UserError, match=f"simulated IMUs at {address}: cannot connect"):
        src.start()


def test_tcp_round_trip_tracks_the_plant_and_reports_a_closed_server(rig: Rig) -> None:
    angles = [math.pi / 2, 0.0]
    with ImuServer(lambda: (angles[0], angles[1]), rig) as server:
        src = SimImuSource(server.address, rig, calibration_pairs=5)
        assert isinstance(open_sim_source(server.address, rig), SimImuSource)
        src.start()
        try:
            errors = []
            for k in range(60):  # 0.6 s: move both joints slowly, compare
                angles[0] = math.pi / 2 - 0.005 * k
                angles[1] = 0.01 * k
                time.sleep(0.01)
                s = src.read()
                if s.valid == (True, True):
                    errors.append(np.degrees(np.subtract(s.theta_rad, angles)))
                assert time.monotonic() - s.t_s <= rig.imu.stall_timeout_s or not any(s.valid)
            assert len(errors) > 40
            # Real time: a sample may be one 10 ms slot behind the angles (0.6 deg/slot at most).
            assert np.max(np.abs(errors)) < 2.0
            assert src.client.feeds[0].count > 30 and src.client.feeds[0].bad == 0
        finally:
            server.stop()
        deadline = time.monotonic() + 1.0
        while src.client.closed_reason is None and time.monotonic() < deadline:
            time.sleep(0.01)
        with pytest.raises(UserError, match=f"simulated IMUs at {server.address}: connection lost"):
            src.read()
        src.close()
        src.close()


def test_a_stalled_server_makes_angles_invalid_within_the_timeout(rig: Rig) -> None:
    state = {"stalled": False}

    def angles() -> tuple[float, float]:
        if state["stalled"]:
            raise RuntimeError("plant stalled")
        return (1.0, 0.3)

    with ImuServer(angles, rig) as server:
        src = open_sim_source(server.address, rig)
        src.start()
        try:
            assert src.read().valid == (True, True)
            state["stalled"] = True
            t_stall = time.monotonic()
            while src.read().valid != (False, False):
                assert time.monotonic() - t_stall < 0.5
                time.sleep(0.002)
            t_invalid = time.monotonic()
            last = src.client.feeds[0].latest()
            assert last is not None
            # Invalid no later than the timeout after the last sample arrived (+ poll/GIL slack).
            assert t_invalid - last.t_s <= rig.imu.stall_timeout_s + 0.02
            assert t_invalid - last.t_s > rig.imu.stall_timeout_s
        finally:
            src.close()


def test_lockstep_paper_trajectories_through_the_source(rig: Rig) -> None:
    worst = np.zeros(2)
    for i in range(1, 9):
        target = get_target(f"P{i}")
        out = plan(target, rig)
        imus = LockstepImus(rig, seed=100 + i, calibration_pairs=10)
        t = 0.0
        while not imus.source.calibrated:
            imus.advance(t, rig.start_pose())
            t += SAMPLE_PERIOD_S
        imus.source.start()  # already calibrated: returns at once
        t0 = t
        errors = []
        for k in range(int((out.duration_s + 0.5) / SAMPLE_PERIOD_S)):
            tk = t0 + k * SAMPLE_PERIOD_S
            theta = out.sample(k * SAMPLE_PERIOD_S)[0]
            imus.advance(tk, (float(theta[0]), float(theta[1])))
            s = imus.source.read()
            if s.valid == (True, True) and s.t_s == tk:
                errors.append(np.degrees(np.subtract(s.theta_rad, theta)))
            assert not any(s.valid) or tk - s.t_s <= rig.imu.stall_timeout_s
        rms = np.sqrt(np.mean(np.array(errors) ** 2, axis=0))
        worst = np.maximum(worst, rms)
        assert np.all(rms < 1.0), target.name
    print(f"lockstep worst RMS over P1..P8: shoulder {worst[0]:.3f}, elbow {worst[1]:.3f} deg")


def test_lockstep_loss_bursts_become_invalid_after_the_timeout(rig: Rig) -> None:
    r = sim_rig(rig, packet_loss=0.0, burst_loss_probability=0.02, burst_length_s=0.3)
    imus = LockstepImus(r, seed=5, calibration_pairs=1)
    ages = []
    invalid = 0
    for k in range(3000):
        t = k * SAMPLE_PERIOD_S
        imus.advance(t, (1.0, 0.4))
        if not imus.source.calibrated:
            continue
        s = imus.source.read()
        if s.valid[0]:
            ages.append(t - s.t_s)
        else:
            invalid += 1
    assert invalid > 100  # 300 ms bursts outlast the 100 ms timeout
    assert max(ages) <= r.imu.stall_timeout_s + 1e-9
