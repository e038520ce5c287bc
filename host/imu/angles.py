"""Joint angles from the two IMUs' sensor-fusion quaternions.

    est = JointAngleEstimator(rig)
    est.calibrate(q_upper, q_forearm)          # arm held at rig.imu.calibration_pose
    theta_s, theta_e = est.estimate(q_upper, q_forearm)

Quaternions are (w, x, y, z) numpy arrays (or sequences) mapping sensor-frame
vectors to the sensor's earth frame, the MetaMotionRL convention.

What one calibration pose can and cannot identify
-------------------------------------------------
Each sensor reads ``q_u = E * R01(theta) * M_u`` and ``q_f = E * R02(theta) * M_f``:
``E`` is the fusion's earth frame relative to the (fixed) shoulder frame,
``R01``/``R02`` the segment frames of the DH table, ``M_u``/``M_f`` the unknown
mounting rotations. One pose gives 6 equations for the 9 unknowns of ``E``,
``M_u`` and ``M_f``, so it cannot separate a mounting rotation from the earth
offset. It does not need to, because of the joint structure:

- Shoulder: ``q_u0^-1 * q_u = M_u^-1 Rot(y1, d_theta_s) M_u``, a rotation by the
  shoulder's change of angle about the shoulder axis as seen in the
  upper-arm sensor frame. ``E`` cancels exactly.
- Elbow: with ``Q = q_u^-1 * q_f`` (forearm relative to upper arm),
  ``Q0^-1 * Q = M_f^-1 Rot(z2, d_theta_e) M_f``; ``E``, ``M_u`` and the
  shoulder angle cancel.

So the calibration pose fixes the offsets (angle = calibration angle + the
twist of those relative rotations), and what stays unknown is only the
direction of each joint axis in its sensor frame (2 DOF per joint). That is
taken as the nominal axis of the DH frames (sensor aligned with its segment)
and then learnt from the motion itself: every relative rotation of a hinge
is about the same axis, so the sign-aligned, angle-weighted mean of their
rotation vectors converges to it. The twist about that axis (swing-twist
decomposition) is the joint angle; it never gimbal-locks, and rotation noise
off the axis is rejected. An axis error ``b`` would cost ``d_theta * b^2 / 2``
(about 2 deg at 90 deg for b = 15 deg without learning).

Assumptions: both sensors report in the same earth frame (a common heading
drift cancels for the elbow; it enters the shoulder); the torso does not
move; the joints are hinges; each mounting error is below 90 deg (the
nominal axis decides the sign); the calibration pose is held when calibrating.

The one mounting check a rest pose allows
-----------------------------------------
A sensor strapped far off (say turned 100 deg about the forearm's long axis)
breaks the sign assumption: the elbow then reads -45 deg for a true +45,
valid all along, and at 90 deg its sign flips from sample to sample; a
controller fed that drives the joint the wrong way. The elbow is the same
physical axis for both sensors, so at the calibration pose the relative
reading ``Q0 = q_u0^-1 q_f0 = M_u^-1 R12 M_f`` carries the forearm's nominal
elbow axis into the upper-arm sensor's frame, where it must lie near the
upper arm's nominal elbow axis. :meth:`JointAngleEstimator.calibrate` refuses
(:class:`MountingError`) when the two differ by more than
:data:`MAX_HINGE_MISALIGNMENT_DEG`. It sees a sensor turned about its
segment's long axis (either sensor), not one turned about the elbow axis
itself, which leaves that axis in place.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from host.errors import UserError
from host.geometry.kinematics import link_frames
from host.rig import Rig

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]

# Weight of the nominal axis in the learnt-axis sum, in rad^2: equal to one
# sample rotated 0.22 rad (13 deg) about the axis.
AXIS_PRIOR_WEIGHT_RAD2 = 0.05

# The elbow axis as the two sensors see it at the calibration pose may differ by
# the sum of their mounting errors; beyond this the sign of a joint is in doubt.
MAX_HINGE_MISALIGNMENT_DEG = 60.0


class MountingError(UserError):
    """The sensors are strapped so that a joint's direction cannot be told."""


def rotate(q: Quat, v: Sequence[float] | np.ndarray) -> Vec3:
    """The vector ``v`` rotated by unit quaternion ``q`` (q v q^-1)."""
    w, x, y, z = qmul(qmul(q, (0.0, float(v[0]), float(v[1]), float(v[2]))), qconj(q))
    return (x, y, z)


def as_quat(q: Sequence[float] | np.ndarray, what: str = "quaternion") -> Quat:
    """A unit quaternion (w, x, y, z) of floats; ValueError for a non-finite or near-zero one."""
    if len(q) != 4:
        raise ValueError(f"{what} {q!r}: expected 4 components (w, x, y, z)")
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (math.isfinite(n) and n > 0.5):
        raise ValueError(f"{what} ({w}, {x}, {y}, {z}): not a unit quaternion")
    return (w / n, x / n, y / n, z / n)


def qmul(a: Quat, b: Quat) -> Quat:
    """Hamilton product a * b."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def qconj(q: Quat) -> Quat:
    return (q[0], -q[1], -q[2], -q[3])


def rotvec(q: Quat) -> Vec3:
    """Rotation vector (axis * angle, angle in [0, pi]) of a unit quaternion."""
    w, x, y, z = q
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return (2.0 * x, 2.0 * y, 2.0 * z)
    k = 2.0 * math.atan2(s, w) / s
    return (k * x, k * y, k * z)


def twist_angle(q: Quat, axis: Sequence[float]) -> float:
    """Signed angle of the twist of ``q`` about unit ``axis`` (swing-twist), in (-pi, pi]."""
    proj = q[1] * axis[0] + q[2] * axis[1] + q[3] * axis[2]
    a = 2.0 * math.atan2(proj, q[0])
    if a > math.pi:
        a -= 2.0 * math.pi
    elif a <= -math.pi:
        a += 2.0 * math.pi
    return a


def _rows(q: Sequence[float] | np.ndarray, what: str) -> list[Quat]:
    arr = np.asarray(q, dtype=float)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[0] == 0:
        raise ValueError(f"{what}: expected shape (4,) or (N, 4), got {arr.shape}")
    return [as_quat(row, what) for row in arr]


def mean_quat(quats: Sequence[Quat]) -> Quat:
    """Average rotation of unit quaternions (Markley et al. 2007: top eigenvector of sum q q^T).

    Insensitive to the sign of each input; for one quaternion it returns that one.
    """
    if len(quats) == 1:
        return quats[0]
    a = np.asarray(quats)
    _, vecs = np.linalg.eigh(a.T @ a)
    m = vecs[:, -1]
    if float(m @ a[0]) < 0.0:
        m = -m
    return as_quat(m)


class _HingeAxis:
    """A joint axis in a sensor frame: the nominal one, refined from observed rotations."""

    def __init__(self, nominal: Sequence[float], learn: bool) -> None:
        n = np.asarray(nominal, dtype=float)
        n = n / np.linalg.norm(n)
        self.nominal: Vec3 = (float(n[0]), float(n[1]), float(n[2]))
        self.learn = learn
        self._sum = [AXIS_PRIOR_WEIGHT_RAD2 * v for v in self.nominal]
        self.axis: Vec3 = self.nominal

    def update(self, rel: Quat) -> None:
        r = rotvec(rel)
        nom = self.nominal
        sign = 1.0 if r[0] * nom[0] + r[1] * nom[1] + r[2] * nom[2] >= 0.0 else -1.0
        weight = sign * math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
        s = self._sum
        s[0] += weight * r[0]
        s[1] += weight * r[1]
        s[2] += weight * r[2]
        norm = math.sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2])
        self.axis = (s[0] / norm, s[1] / norm, s[2] / norm)


class JointAngleEstimator:
    """Shoulder and elbow angles from the upper-arm and forearm quaternions.

    ``learn_axes=False`` keeps the nominal joint axes (sensors assumed aligned
    with their segments up to the calibration offset).
    """

    def __init__(self, rig: Rig, learn_axes: bool = True) -> None:
        self._upper_arm_m = rig.geometry.upper_arm_m
        self._forearm_m = rig.geometry.forearm_m
        if rig.imu.calibration_pose == "rest":
            pose = (rig.plant["shoulder"].rest_rad, rig.plant["elbow"].rest_rad)
        else:
            pose = rig.start_pose()
        self.calibration_pose_rad: tuple[float, float] = (float(pose[0]), float(pose[1]))
        self.learn_axes = learn_axes
        self._ref_upper_inv: Quat | None = None
        self._ref_rel_inv: Quat | None = None
        self._pose = self.calibration_pose_rad
        self._axes: tuple[_HingeAxis, _HingeAxis] | None = None

    @property
    def calibrated(self) -> bool:
        return self._ref_upper_inv is not None

    @property
    def axes(self) -> tuple[Vec3, Vec3]:
        """Current shoulder axis (upper-arm sensor frame) and elbow axis (forearm sensor frame)."""
        self._require()
        assert self._axes is not None
        return self._axes[0].axis, self._axes[1].axis

    def calibrate(
        self,
        q_upper: Sequence[float] | np.ndarray,
        q_forearm: Sequence[float] | np.ndarray,
        pose_rad: tuple[float, float] | None = None,
    ) -> None:
        """Take the readings as the calibration pose (default: the rig's).

        Each argument is one quaternion (4,) or several taken at the pose (N, 4),
        paired row by row; several are averaged, which shrinks the constant
        offset their noise would otherwise leave in every later estimate.
        Restarts axis learning from the nominal axes.
        """
        ups = _rows(q_upper, "upper-arm quaternion")
        fores = _rows(q_forearm, "forearm quaternion")
        if len(ups) != len(fores):
            raise ValueError(
                f"calibration: {len(ups)} upper-arm but {len(fores)} forearm quaternions"
            )
        pose = self.calibration_pose_rad if pose_rad is None else pose_rad
        self._pose = (float(pose[0]), float(pose[1]))
        self._ref_upper_inv = qconj(mean_quat(ups))
        self._ref_rel_inv = qconj(
            mean_quat([qmul(qconj(u), f) for u, f in zip(ups, fores, strict=True)])
        )
        # Joint i turns about z_(i-1) of the DH chain: express those in the moving segment.
        t01, t02 = link_frames(self._pose[0], self._pose[1], self._upper_arm_m, self._forearm_m)
        r01, r02 = t01[:3, :3], t02[:3, :3]
        shoulder_axis = r01.T @ np.array([0.0, 0.0, 1.0])  # z0 in the upper-arm frame
        elbow_axis = r02.T @ r01[:, 2]  # z1 in the forearm frame
        self._axes = (
            _HingeAxis(shoulder_axis, self.learn_axes),
            _HingeAxis(elbow_axis, self.learn_axes),
        )
        self.hinge_misalignment_deg = self._hinge_misalignment_deg(elbow_axis)
        if self.hinge_misalignment_deg > MAX_HINGE_MISALIGNMENT_DEG:
            self._ref_upper_inv = self._ref_rel_inv = None  # not calibrated: nothing to run on
            raise MountingError(
                f"the IMUs disagree on the elbow axis by {self.hinge_misalignment_deg:.0f} deg "
                f"at the calibration pose (at most {MAX_HINGE_MISALIGNMENT_DEG:.0f}): one is "
                "strapped turned about its segment and the elbow would read reversed; strap "
                "both with the same face out and their x axis along the arm toward the hand, "
                "then start again"
            )

    def _hinge_misalignment_deg(self, elbow_in_forearm: np.ndarray) -> float:
        """Angle between the elbow axis of the upper-arm frame and the forearm's, carried over."""
        assert self._ref_rel_inv is not None
        seen = rotate(qconj(self._ref_rel_inv), elbow_in_forearm)  # in the upper-arm sensor
        t01, _t02 = link_frames(self._pose[0], self._pose[1], self._upper_arm_m, self._forearm_m)
        nominal = t01[:3, :3].T @ t01[:3, 2]  # z1, the elbow axis, in the upper-arm frame
        cos = float(np.dot(seen, nominal)) / float(np.linalg.norm(seen) * np.linalg.norm(nominal))
        return math.degrees(math.acos(max(-1.0, min(1.0, cos))))

    def _require(self) -> None:
        if self._ref_upper_inv is None:
            raise RuntimeError("JointAngleEstimator: calibrate() before estimate()")

    def shoulder(self, q_upper: Sequence[float] | np.ndarray, learn: bool = True) -> float:
        """Shoulder angle from the upper-arm sensor alone (rad)."""
        self._require()
        assert self._ref_upper_inv is not None and self._axes is not None
        rel = qmul(self._ref_upper_inv, as_quat(q_upper, "upper-arm quaternion"))
        return self._pose[0] + self._twist(self._axes[0], rel, learn)

    def elbow(
        self,
        q_upper: Sequence[float] | np.ndarray,
        q_forearm: Sequence[float] | np.ndarray,
        learn: bool = True,
    ) -> float:
        """Elbow angle from the forearm's rotation relative to the upper arm (rad)."""
        self._require()
        assert self._ref_rel_inv is not None and self._axes is not None
        qu = as_quat(q_upper, "upper-arm quaternion")
        qf = as_quat(q_forearm, "forearm quaternion")
        rel = qmul(self._ref_rel_inv, qmul(qconj(qu), qf))
        return self._pose[1] + self._twist(self._axes[1], rel, learn)

    def estimate(
        self,
        q_upper: Sequence[float] | np.ndarray,
        q_forearm: Sequence[float] | np.ndarray,
        learn: bool = True,
    ) -> tuple[float, float]:
        """(theta_s, theta_e) in rad. ``learn=False`` for a repeated sample."""
        return self.shoulder(q_upper, learn), self.elbow(q_upper, q_forearm, learn)

    @staticmethod
    def _twist(axis: _HingeAxis, rel: Quat, learn: bool) -> float:
        if learn and axis.learn:
            axis.update(rel)
        return twist_angle(rel, axis.axis)
