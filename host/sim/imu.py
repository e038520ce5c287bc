"""Two simulated MetaMotionRL sensors on the upper arm and the forearm.

They turn joint angles into the exact notification bytes a MetaMotionRL
streams for sensor-fusion quaternions at 100 Hz (``19 07`` + w, x, y, z as
little-endian float32), with the imperfections a real setup has, all from
``rig.sim`` and seeded by ``rig.sim.seed``:

    imus = SimulatedImus(load_rig())
    for sensor_index, notification in imus.slot(t_s, theta_s, theta_e):
        ...   # 0 = upper arm, 1 = forearm; a lost packet is simply missing

Each sensor reports its orientation (sensor frame -> its earth frame) as::

    q = D(t) * W * R_segment(theta) * M * N

- ``R_segment``: the upper-arm or forearm frame in the shoulder frame, from
  the DH table (:func:`host.geometry.kinematics.link_frames`).
- ``M``: mounting rotation of the sensor on its segment, a fixed rotation of
  ``upper_arm_mounting_error_deg`` / ``forearm_mounting_error_deg`` about a
  seeded random axis (a sensor is never perfectly aligned).
- ``W``: the fusion's earth frame is not the shoulder frame; a fixed seeded
  random rotation, the same for both sensors (they share gravity and, in NDoF,
  magnetic north).
- ``D(t)``: slow heading drift of a magnetometer-free fusion, a rotation about
  the earth vertical at ``heading_drift_deg_per_min``, common to both sensors.
- ``N``: white measurement noise, a rotation whose rotation vector has
  independent normal components of ``quaternion_noise_deg`` standard deviation
  per axis, drawn per sample and per sensor.

Packets are lost independently with probability ``packet_loss`` and in bursts:
with probability ``burst_loss_probability`` per sample a burst starts that
drops everything from that sensor for ``burst_length_s``. Each sensor has its
own random stream, so the two are independent and a run repeats exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from host.geometry.kinematics import link_frames
from host.imu.angles import Quat, qmul
from host.imu.metawear import encode_quaternion
from host.rig import Rig

# The MetaMotionRL's sensor-fusion output rate is fixed by the firmware: 100 Hz.
SAMPLE_PERIOD_S = 0.01
UPPER_ARM = 0
FOREARM = 1
SENSOR_NAMES = ("upper arm", "forearm")


def _mounting(rng: np.random.Generator, error_deg: float) -> Rotation:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return Rotation.from_rotvec(math.radians(error_deg) * axis)


def _wxyz(r: Rotation) -> Quat:
    x, y, z, w = (float(v) for v in r.as_quat())
    return (w, x, y, z)


def _from_rotvec(x: float, y: float, z: float) -> Quat:
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-12:
        return (1.0, 0.5 * x, 0.5 * y, 0.5 * z)
    k = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), k * x, k * y, k * z)


def _from_matrix(m: np.ndarray) -> Quat:
    """Unit quaternion of a rotation matrix (Shepperd's method: largest pivot first)."""
    m00, m01, m02 = float(m[0, 0]), float(m[0, 1]), float(m[0, 2])
    m10, m11, m12 = float(m[1, 0]), float(m[1, 1]), float(m[1, 2])
    m20, m21, m22 = float(m[2, 0]), float(m[2, 1]), float(m[2, 2])
    tr = m00 + m11 + m22
    if tr >= max(m00, m11, m22):
        s = 2.0 * math.sqrt(1.0 + tr)
        return (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    if m00 >= m11 and m00 >= m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        return ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    if m11 >= m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        return ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
    return ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)


@dataclass
class _Sensor:
    index: int
    mounting: Rotation
    mounting_q: Quat
    rng: np.random.Generator
    burst_until_s: float = -math.inf
    last_q: Quat | None = None


class SimulatedImus:
    """Both sensors; :meth:`slot` gives the notifications of one 10 ms sample slot."""

    def __init__(self, rig: Rig, seed: int | None = None) -> None:
        sim = rig.sim
        root = np.random.SeedSequence(sim.seed if seed is None else seed)
        world_seq, upper_seq, fore_seq = root.spawn(3)
        self._upper_arm_m = rig.geometry.upper_arm_m
        self._forearm_m = rig.geometry.forearm_m
        self.world_offset = Rotation.random(random_state=np.random.default_rng(world_seq))
        self._world_q = _wxyz(self.world_offset)
        self._noise_rad = math.radians(sim.quaternion_noise_deg)
        self._drift_rad_s = math.radians(sim.heading_drift_deg_per_min) / 60.0
        self._loss = sim.packet_loss
        self._burst_p = sim.burst_loss_probability
        self._burst_s = sim.burst_length_s
        sensors = []
        for index, seq, error_deg in (
            (UPPER_ARM, upper_seq, sim.upper_arm_mounting_error_deg),
            (FOREARM, fore_seq, sim.forearm_mounting_error_deg),
        ):
            rng = np.random.default_rng(seq)
            mounting = _mounting(rng, error_deg)
            sensors.append(_Sensor(index, mounting, _wxyz(mounting), rng))
        self._sensors = tuple(sensors)

    @property
    def mountings(self) -> tuple[Rotation, Rotation]:
        """Mounting rotations (sensor frame in segment frame) of the upper-arm and forearm IMU."""
        return self._sensors[0].mounting, self._sensors[1].mounting

    def _true(self, t_s: float, theta_s: float, theta_e: float) -> tuple[Quat, Quat]:
        # Plain-float quaternions: scipy Rotation objects cost ~30 us each to build.
        t01, t02 = link_frames(theta_s, theta_e, self._upper_arm_m, self._forearm_m)
        earth = qmul(_from_rotvec(0.0, 0.0, self._drift_rad_s * t_s), self._world_q)
        return (
            qmul(qmul(earth, _from_matrix(t01)), self._sensors[0].mounting_q),
            qmul(qmul(earth, _from_matrix(t02)), self._sensors[1].mounting_q),
        )

    def true_orientations(
        self, t_s: float, theta_s: float, theta_e: float
    ) -> tuple[Rotation, Rotation]:
        """Noise-free fusion output of both sensors at time ``t_s`` (drift included)."""
        return tuple(  # type: ignore[return-value]
            Rotation.from_quat([q[1], q[2], q[3], q[0]]) for q in self._true(t_s, theta_s, theta_e)
        )

    def _lost(self, sensor: _Sensor, t_s: float) -> bool:
        if t_s < sensor.burst_until_s:
            return True
        if self._burst_p > 0.0 and sensor.rng.random() < self._burst_p:
            sensor.burst_until_s = t_s + self._burst_s
            return True
        return self._loss > 0.0 and sensor.rng.random() < self._loss

    def slot(self, t_s: float, theta_s: float, theta_e: float) -> list[tuple[int, bytes]]:
        """Notifications (sensor index, bytes) the sensors send in the slot starting at ``t_s``.

        Call once per :data:`SAMPLE_PERIOD_S` with increasing ``t_s``: the loss
        bursts and the noise are drawn here.
        """
        out = []
        for sensor, q_true in zip(self._sensors, self._true(t_s, theta_s, theta_e), strict=True):
            nx, ny, nz = sensor.rng.normal(scale=self._noise_rad, size=3).tolist()
            q = qmul(q_true, _from_rotvec(nx, ny, nz))
            # A fusion filter's output is continuous: keep the sign of the previous sample.
            last = sensor.last_q
            if last is not None and sum(a * b for a, b in zip(q, last, strict=True)) < 0.0:
                q = (-q[0], -q[1], -q[2], -q[3])
            sensor.last_q = q
            if self._lost(sensor, t_s):
                continue
            out.append((sensor.index, encode_quaternion(*q)))
        return out
