"""Two simulated MetaMotionRL sensors on the upper arm and the forearm.

They turn joint angles into the exact notification bytes a MetaMotionRL
streams for sensor-fusion quaternions at 100 Hz (``19 07`` + w, x, y, z as
little-endian float32), with the imperfections a real setup has, all from
``rig.sim`` and seeded by ``rig.sim["seed"]``:

    imus = SimulatedImus(load_rig())
    for sensor_index, notification in imus.slot(t_s, theta_s, theta_e):
        ...   # 0 = upper arm, 1 = forearm; a lost packet is simply missing

Each sensor reports its orientation (sensor frame -> its earth frame) as::

    q = D(t) * W * R_segment(theta) * M * N

- ``R_segment``: the upper-arm or forearm frame in the shoulder frame, from
  the DH table (:func:`host.kinematics.link_frames`).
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

from host.imu.metawear import encode_quaternion
from host.kinematics import link_frames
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


@dataclass
class _Sensor:
    index: int
    mounting: Rotation
    rng: np.random.Generator
    burst_until_s: float = -math.inf
    last_q: np.ndarray | None = None


class SimulatedImus:
    """Both sensors; :meth:`slot` gives the notifications of one 10 ms sample slot."""

    def __init__(self, rig: Rig, seed: int | None = None) -> None:
        sim = rig.sim
        root = np.random.SeedSequence(sim["seed"] if seed is None else seed)
        world_seq, upper_seq, fore_seq = root.spawn(3)
        self._upper_arm_m = rig.geometry.upper_arm_m
        self._forearm_m = rig.geometry.forearm_m
        self.world_offset = Rotation.random(random_state=np.random.default_rng(world_seq))
        self._noise_rad = math.radians(sim["quaternion_noise_deg"])
        self._drift_rad_s = math.radians(sim["heading_drift_deg_per_min"]) / 60.0
        self._loss = sim["packet_loss"]
        self._burst_p = sim["burst_loss_probability"]
        self._burst_s = sim["burst_length_s"]
        sensors = []
        for index, seq, key in (
            (UPPER_ARM, upper_seq, "upper_arm_mounting_error_deg"),
            (FOREARM, fore_seq, "forearm_mounting_error_deg"),
        ):
            rng = np.random.default_rng(seq)
            sensors.append(_Sensor(index, _mounting(rng, sim[key]), rng))
        self._sensors = tuple(sensors)

    @property
    def mountings(self) -> tuple[Rotation, Rotation]:
        """Mounting rotations (sensor frame in segment frame) of the upper-arm and forearm IMU."""
        return self._sensors[0].mounting, self._sensors[1].mounting

    def true_orientations(
        self, t_s: float, theta_s: float, theta_e: float
    ) -> tuple[Rotation, Rotation]:
        """Noise-free fusion output of both sensors at time ``t_s`` (drift included)."""
        t01, t02 = link_frames(theta_s, theta_e, self._upper_arm_m, self._forearm_m)
        earth = Rotation.from_rotvec([0.0, 0.0, self._drift_rad_s * t_s]) * self.world_offset
        segments = (Rotation.from_matrix(t01[:3, :3]), Rotation.from_matrix(t02[:3, :3]))
        return (
            earth * segments[0] * self._sensors[0].mounting,
            earth * segments[1] * self._sensors[1].mounting,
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
        for sensor, q_true in zip(
            self._sensors, self.true_orientations(t_s, theta_s, theta_e), strict=True
        ):
            noise = Rotation.from_rotvec(sensor.rng.normal(scale=self._noise_rad, size=3))
            xyzw = (q_true * noise).as_quat()
            q = np.array([xyzw[3], xyzw[0], xyzw[1], xyzw[2]])
            # A fusion filter's output is continuous: keep the sign of the previous sample.
            if sensor.last_q is not None and float(np.dot(q, sensor.last_q)) < 0.0:
                q = -q
            sensor.last_q = q
            if self._lost(sensor, t_s):
                continue
            out.append((sensor.index, encode_quaternion(*(float(v) for v in q))))
        return out
