"""Simulated MetaMotionRL sensors and the TCP IMU server."""

from __future__ import annotations

import copy
import math
import socket
import struct
import time
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from host.geometry.kinematics import link_frames
from host.imu.metawear import encode_quaternion, parse_quaternion
from host.rig import Rig, load_rig, parse_rig
from host.sim.imu import FOREARM, SAMPLE_PERIOD_S, UPPER_ARM, SimulatedImus
from host.sim.imu_server import ImuServer, RecordDecoder, encode_record, slots

pytestmark = pytest.mark.realtime  # against the wall clock: tests/conftest.py

# MetaWear-SDK-Cpp test/test_sensor_fusion.py, test_received_data 'quaternion':
# Quaternion(w=0.940, x=-0.050, y=-0.154, z=-0.301).
SDK_QUATERNION_NOTIFICATION = (
    b"\x19\x07\x1b\x9b\x70\x3f\x8c\x5e\x4d\xbd\x07\x7f\x1d\xbe\x78\x02\x9a\xbe"
)


@pytest.fixture(scope="module")
def rig() -> Rig:
    return load_rig()


def sim_rig(rig: Rig, **sim: Any) -> Rig:
    data = copy.deepcopy(rig.raw)
    data["sim"].update(sim)
    return parse_rig(data)


def quat(notification: bytes) -> Rotation:
    w, x, y, z = parse_quaternion(notification)
    return Rotation.from_quat([x, y, z, w])


def test_notifications_are_sdk_bytes(rig: Rig) -> None:
    # The sim encodes with the same path: the SDK's sample decodes and re-encodes to its bytes.
    assert encode_quaternion(*parse_quaternion(SDK_QUATERNION_NOTIFICATION)) == (
        SDK_QUATERNION_NOTIFICATION
    )
    imus = SimulatedImus(sim_rig(rig, packet_loss=0.0, burst_loss_probability=0.0))
    truth = imus.true_orientations(0.0, 1.0, 0.5)
    records = imus.slot(0.0, 1.0, 0.5)
    assert [i for i, _ in records] == [UPPER_ARM, FOREARM]
    for (_, data), q_true in zip(records, truth, strict=True):
        assert len(data) == 18 and data[:2] == b"\x19\x07"
        w, x, y, z = struct.unpack("<4f", data[2:])
        assert (w, x, y, z) == parse_quaternion(data)
        assert abs(math.sqrt(w * w + x * x + y * y + z * z) - 1.0) < 1e-6
        err = (quat(data) * q_true.inv()).magnitude()
        assert err < math.radians(3.0)  # 0.3 deg/axis noise, nothing else


def test_orientations_follow_the_kinematics_and_mounting(rig: Rig) -> None:
    r = sim_rig(rig, quaternion_noise_deg=0.0, heading_drift_deg_per_min=0.0)
    imus = SimulatedImus(r)
    m_u, m_f = imus.mountings
    assert math.degrees(m_u.magnitude()) == pytest.approx(12.0)
    assert math.degrees(m_f.magnitude()) == pytest.approx(15.0)
    for ts, te in [(0.0, 0.0), (math.pi / 2, 0.0), (0.3, 1.2), (math.pi / 4, math.pi / 2)]:
        q_u, q_f = imus.true_orientations(5.0, ts, te)
        t01, t02 = link_frames(ts, te, r.geometry.upper_arm_m, r.geometry.forearm_m)
        r12 = Rotation.from_matrix(t01[:3, :3].T @ t02[:3, :3])
        assert r12.as_rotvec() == pytest.approx([0.0, 0.0, te], abs=1e-12)  # elbow about z1
        rel = m_u * q_u.inv() * q_f * m_f.inv()
        assert (rel * r12.inv()).magnitude() < 1e-9
        world = q_u * m_u.inv() * Rotation.from_matrix(t01[:3, :3]).inv()
        assert (world * imus.world_offset.inv()).magnitude() < 1e-9
    # The earth frame really is offset from the shoulder frame.
    assert imus.world_offset.magnitude() > math.radians(5)


def test_noise_has_the_configured_size(rig: Rig) -> None:
    r = sim_rig(rig, quaternion_noise_deg=0.5, packet_loss=0.0, burst_loss_probability=0.0)
    imus = SimulatedImus(r)
    errs = []
    for k in range(2000):
        t = k * SAMPLE_PERIOD_S
        truth = imus.true_orientations(t, 0.7, 0.4)
        for (_, data), q_true in zip(imus.slot(t, 0.7, 0.4), truth, strict=True):
            errs.append((q_true.inv() * quat(data)).as_rotvec())
    std_deg = np.degrees(np.std(np.array(errs), axis=0))
    assert std_deg == pytest.approx([0.5, 0.5, 0.5], rel=0.1)


def test_heading_drift_is_about_the_earth_vertical(rig: Rig) -> None:
    r = sim_rig(rig, quaternion_noise_deg=0.0, heading_drift_deg_per_min=6.0)
    imus = SimulatedImus(r)
    for sensor in (0, 1):
        q0 = imus.true_orientations(0.0, 1.0, 0.3)[sensor]
        q1 = imus.true_orientations(30.0, 1.0, 0.3)[sensor]
        drift = (q1 * q0.inv()).as_rotvec()
        assert np.degrees(drift) == pytest.approx([0.0, 0.0, 3.0], abs=1e-9)


def test_packet_loss_rate_and_bursts(rig: Rig) -> None:
    n = 4000
    imus = SimulatedImus(sim_rig(rig, packet_loss=0.2, burst_loss_probability=0.0))
    got = np.zeros((n, 2), bool)
    for k in range(n):
        for i, _ in imus.slot(k * SAMPLE_PERIOD_S, 1.0, 0.0):
            got[k, i] = True
    assert 1.0 - got.mean(axis=0) == pytest.approx([0.2, 0.2], abs=0.03)
    # The two sensors lose packets independently.
    both_lost = np.mean(~got[:, 0] & ~got[:, 1])
    assert both_lost == pytest.approx(0.04, abs=0.015)

    r = sim_rig(rig, packet_loss=0.0, burst_loss_probability=0.01, burst_length_s=0.05)
    imus = SimulatedImus(r)
    got = np.zeros(n, bool)
    for k in range(n):
        got[k] = any(i == UPPER_ARM for i, _ in imus.slot(k * SAMPLE_PERIOD_S, 1.0, 0.0))
    # Lengths of the gaps: 5 slots (50 ms) each, or a multiple-ish when bursts chain.
    edges = np.flatnonzero(np.diff(np.concatenate(([1], got.astype(int), [1]))))
    gaps = edges[1::2] - edges[0::2]
    assert len(gaps) > 10
    assert np.all(gaps >= 5)
    assert np.median(gaps) == 5


def test_runs_repeat_with_the_seed(rig: Rig) -> None:
    def run(seed: int | None) -> list[tuple[int, bytes]]:
        imus = SimulatedImus(rig, seed=seed)
        out = []
        for k in range(300):
            out += imus.slot(k * SAMPLE_PERIOD_S, 1.0 + 0.001 * k, 0.002 * k)
        return out

    assert run(None) == run(None)
    assert run(None) != run(2)


def test_quaternion_stream_is_sign_continuous(rig: Rig) -> None:
    imus = SimulatedImus(sim_rig(rig, packet_loss=0.0, burst_loss_probability=0.0))
    prev: dict[int, np.ndarray] = {}
    for k in range(400):
        th = (math.pi / 2 * (1 - k / 400), math.pi / 2 * k / 400)
        for i, data in imus.slot(k * SAMPLE_PERIOD_S, *th):
            q = np.array(parse_quaternion(data))
            if i in prev:
                assert float(np.dot(q, prev[i])) > 0.9
            prev[i] = q


def test_record_framing_round_trip() -> None:
    a = encode_record(0, SDK_QUATERNION_NOTIFICATION)
    b = encode_record(1, b"\x19\x07" + bytes(16))
    assert a[:2] == b"\x00\x12" and b[:2] == b"\x01\x12"
    dec = RecordDecoder()
    stream = a + b + a
    out = []
    for i in range(0, len(stream), 7):  # arbitrary TCP segmentation
        out += dec.feed(stream[i : i + 7])
    assert out == [(0, SDK_QUATERNION_NOTIFICATION), (1, b[2:]), (0, SDK_QUATERNION_NOTIFICATION)]
    with pytest.raises(ValueError, match="bad record header 05 12"):
        RecordDecoder().feed(b"\x05\x12")
    with pytest.raises(ValueError, match="sensor index 2"):
        encode_record(2, b"x")


def test_slots_generator_paces_simulated_time(rig: Rig) -> None:
    gen = slots(SimulatedImus(rig), lambda: (1.0, 0.2), t0_s=3.0)
    times = [next(gen)[0] for _ in range(5)]
    assert times == pytest.approx([3.0, 3.01, 3.02, 3.03, 3.04])


def connect(address: str) -> socket.socket:
    host, port = address.rsplit(":", 1)
    return socket.create_connection((host, int(port)), timeout=1.0)


def _read_records(sock: socket.socket, seconds: float) -> list[tuple[int, bytes]]:
    dec = RecordDecoder()
    out: list[tuple[int, bytes]] = []
    sock.settimeout(0.05)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            data = sock.recv(4096)
        except TimeoutError:
            continue
        if not data:
            break
        out += dec.feed(data)
    return out


def test_server_streams_both_sensors_at_100_hz(rig: Rig) -> None:
    r = sim_rig(rig, packet_loss=0.0, burst_loss_probability=0.0)
    with ImuServer(lambda: (1.0, 0.5), r) as server:
        host, port = server.address.rsplit(":", 1)
        assert host == "127.0.0.1" and int(port) > 0
        with connect(server.address) as a, connect(server.address) as b:
            rec_a = _read_records(a, 0.5)
            rec_b = _read_records(b, 0.1)
            assert server.client_count == 2
        for _, data in rec_a + rec_b:
            parse_quaternion(data)
        n_upper = sum(1 for i, _ in rec_a if i == UPPER_ARM)
        n_fore = sum(1 for i, _ in rec_a if i == FOREARM)
        assert 35 <= n_upper <= 60 and abs(n_upper - n_fore) <= 2  # 100 Hz for ~0.5 s
        assert rec_b
        deadline = time.monotonic() + 1.0
        while server.client_count and time.monotonic() < deadline:
            time.sleep(0.01)
        assert server.client_count == 0  # hung-up clients are dropped
        assert server.last_error is None


def test_server_survives_a_failing_angle_source(rig: Rig) -> None:
    calls = {"n": 0}

    def angles() -> tuple[float, float]:
        calls["n"] += 1
        if calls["n"] > 5:
            raise RuntimeError("plant thread died")
        return (1.0, 0.5)

    server = ImuServer(angles, rig).start()
    try:
        with connect(server.address) as s:
            _read_records(s, 0.3)
        assert calls["n"] > 10  # still polling after the failures
        assert server.last_error is not None and "plant thread died" in server.last_error
    finally:
        server.stop()
    server.stop()  # twice is fine
