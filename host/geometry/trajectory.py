"""Rest-to-rest joint trajectories with quintic time scaling (paper Sec. III-B, eq. 8).

A trajectory runs in joint space from the start pose to a target: a name of
paper Table III or wrist coordinates (checked against the joint limits and
the workspace, and refused with the reason when unreachable). Its duration is
given, or chosen as the shortest that keeps the wrist's peak speed within the
infant reaching figure the paper quotes (565.4 mm/s) and every joint within
the rig's velocity and acceleration limits.

    >>> from host.rig import load_rig
    >>> p = plan("P5", load_rig())
    >>> q, qd, qdd = p.sample(np.linspace(0.0, p.duration_s, 50))
    >>> round(p.duration_s, 3), p.duration_limited_by
    (0.841, 'elbow velocity limit')
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from host.errors import UserError
from host.geometry.kinematics import forward, position_jacobian
from host.geometry.targets import Target, get_target
from host.geometry.workspace import DEFAULT_TOL_M, Workspace

# Infant reaching kinematics quoted in paper Sec. III-A (refs. [clifton1994],
# [goncalves2013], [bhat2006]): about 1 s, average 283 mm/s, peak 565.4 mm/s.
INFANT_PEAK_WRIST_SPEED_M_S = 0.5654
INFANT_AVERAGE_WRIST_SPEED_M_S = 0.283
INFANT_REACH_DURATION_S = 1.0
MAX_DURATION_S = 60.0  # infant reaching takes about 1 s; a minute is a slow, deliberate move

# Peaks of the rest-to-rest quintic s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 on [0, 1]:
# s' peaks at tau = 1/2 (15/8); |s''| peaks at tau = 1/2 -+ sqrt(3)/6 (10/sqrt(3)).
PEAK_VELOCITY_FACTOR = 15.0 / 8.0
PEAK_ACCELERATION_FACTOR = 10.0 / math.sqrt(3.0)

_PROFILE_SAMPLES = 2001  # dense grid over normalised time for wrist speed and path length


def quintic_coefficients(
    q0: Any,
    q1: Any,
    duration_s: float,
    v0: Any = 0.0,
    v1: Any = 0.0,
    a0: Any = 0.0,
    a1: Any = 0.0,
) -> np.ndarray:
    """Coefficients (a0..a5 of eq. 8, highest power first), shape (6, n_joints).

    Solves the 6x6 linear system given by position, velocity and acceleration
    at t = 0 and t = T, as the paper describes.
    """
    t = float(duration_s)
    m = np.array(
        [
            [0, 0, 0, 0, 0, 1],
            [0, 0, 0, 0, 1, 0],
            [0, 0, 0, 2, 0, 0],
            [t**5, t**4, t**3, t**2, t, 1],
            [5 * t**4, 4 * t**3, 3 * t**2, 2 * t, 1, 0],
            [20 * t**3, 12 * t**2, 6 * t, 2, 0, 0],
        ],
        dtype=float,
    )
    rows = [np.atleast_1d(np.asarray(v, dtype=float)) for v in (q0, v0, a0, q1, v1, a1)]
    b = np.vstack(np.broadcast_arrays(*rows))
    return np.linalg.solve(m, b)


class QuinticTrajectory:
    """Rest-to-rest quintic from joint vector ``q0`` to ``q1`` (rad) in ``duration_s``.

    :meth:`sample` holds ``q0`` before t = 0 and ``q1`` after t = T, at rest.
    """

    def __init__(self, q0: Any, q1: Any, duration_s: float) -> None:
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f"duration_s = {duration_s!r}: must be a positive finite number")
        self.q0 = np.atleast_1d(np.asarray(q0, dtype=float))
        self.q1 = np.atleast_1d(np.asarray(q1, dtype=float))
        if self.q0.shape != self.q1.shape:
            raise ValueError(f"q0 {self.q0.shape} and q1 {self.q1.shape} differ in shape")
        self.duration_s = float(duration_s)
        self.coefficients = quintic_coefficients(self.q0, self.q1, self.duration_s)
        self._d1 = np.array([5, 4, 3, 2, 1])[:, None] * self.coefficients[:5]
        self._d2 = np.array([4, 3, 2, 1])[:, None] * self._d1[:4]

    @staticmethod
    def _horner(c: np.ndarray, t: np.ndarray) -> np.ndarray:
        out = np.zeros(t.shape + c.shape[1:])
        for row in c:
            out = out * t[..., None] + row
        return out

    def sample(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (rad), velocity (rad/s), acceleration (rad/s^2); shape (..., n_joints)."""
        tt = np.asarray(t, dtype=float)
        tc = np.clip(tt, 0.0, self.duration_s)
        moving = ((tt > 0.0) & (tt < self.duration_s))[..., None]
        q = self._horner(self.coefficients, tc)
        qd = np.where(moving, self._horner(self._d1, tc), 0.0)
        qdd = np.where(moving, self._horner(self._d2, tc), 0.0)
        return q, qd, qdd

    @property
    def peak_velocity_rad_s(self) -> np.ndarray:
        return PEAK_VELOCITY_FACTOR * np.abs(self.q1 - self.q0) / self.duration_s

    @property
    def peak_acceleration_rad_s2(self) -> np.ndarray:
        return PEAK_ACCELERATION_FACTOR * np.abs(self.q1 - self.q0) / self.duration_s**2


def wrist_speed(
    trajectory: QuinticTrajectory, t: Any, upper_arm_m: float, forearm_m: float
) -> np.ndarray:
    """Wrist speed (m/s) along a two-joint trajectory at times ``t``."""
    q, qd, _ = trajectory.sample(t)
    jp = position_jacobian(q[..., 0], q[..., 1], upper_arm_m, forearm_m)
    return np.linalg.norm(np.einsum("...ij,...j->...i", jp, qd), axis=-1)


def _unit_profile(
    q0: np.ndarray, q1: np.ndarray, upper_arm_m: float, forearm_m: float
) -> tuple[float, float]:
    """(peak wrist speed, path length) of the motion done in 1 s: speed scales as 1/T."""
    import scipy.integrate  # here: scipy.integrate costs 0.4 s, and most commands never plan
    import scipy.optimize

    unit = QuinticTrajectory(q0, q1, 1.0)
    tau = np.linspace(0.0, 1.0, _PROFILE_SAMPLES)
    speed = wrist_speed(unit, tau, upper_arm_m, forearm_m)
    k = int(np.argmax(speed))
    lo, hi = tau[max(k - 1, 0)], tau[min(k + 1, len(tau) - 1)]
    best = scipy.optimize.minimize_scalar(
        lambda x: -float(wrist_speed(unit, x, upper_arm_m, forearm_m)),
        bounds=(lo, hi),
        method="bounded",
        options={"xatol": 1e-10},
    )
    peak = max(float(speed[k]), -float(best.fun))
    length = float(scipy.integrate.simpson(speed, x=tau))
    return peak, length


@dataclass(frozen=True)
class Plan:
    """A planned trajectory and what it does to the wrist."""

    trajectory: QuinticTrajectory
    target: str  # the name, or the wrist coordinates as given
    q0_rad: tuple[float, float]
    q1_rad: tuple[float, float]
    xyz_start_m: tuple[float, float, float]
    xyz_target_m: tuple[float, float, float]
    duration_limited_by: str  # "given" or what set the automatic duration
    shortest_durations_s: dict[str, float]  # each constraint's own shortest duration
    peak_wrist_speed_m_s: float
    average_wrist_speed_m_s: float  # path length / duration
    path_length_m: float
    max_wrist_speed_m_s: float  # the limit used for the automatic duration
    upper_arm_m: float = field(repr=False)
    forearm_m: float = field(repr=False)

    @property
    def duration_s(self) -> float:
        return self.trajectory.duration_s

    @property
    def exceeds_wrist_speed(self) -> bool:
        return self.peak_wrist_speed_m_s > self.max_wrist_speed_m_s * (1 + 1e-9)

    def sample(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.trajectory.sample(t)

    def wrist(self, t: Any) -> tuple[np.ndarray, np.ndarray]:
        """Wrist position (m, (..., 3)) and speed (m/s) at times ``t``."""
        q, _, _ = self.trajectory.sample(t)
        xyz = forward(q[..., 0], q[..., 1], self.upper_arm_m, self.forearm_m)
        return xyz, wrist_speed(self.trajectory, t, self.upper_arm_m, self.forearm_m)


def _fmt_xyz(p: Any) -> str:
    return "(" + ", ".join(f"{v:.4f}" for v in p) + ") m"


def _resolve_target(
    target: str | Target | Sequence[float], rig: Any, tol_m: float
) -> tuple[str, np.ndarray]:
    joints = [rig.joints["shoulder"], rig.joints["elbow"]]
    if isinstance(target, str):
        target = get_target(target)
    if isinstance(target, Target):
        q1 = np.array(target.joints_rad)
        for j, sym, v in zip(joints, ("theta_s", "theta_e"), q1, strict=True):
            if not j.min_rad <= v <= j.max_rad:
                raise UserError(
                    f"target {target.name} needs {sym} = {v:.3f} rad, outside the {j.name} "
                    f"limits [{j.min_rad:.3f}, {j.max_rad:.3f}] rad of rig {rig.name}"
                )
        return target.name, q1
    p = np.asarray(target, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise UserError(f"target {target!r}: expected a name or 3 finite coordinates x y z (m)")
    ws = Workspace.from_rig(rig)
    m = ws.check(p, tol_m)
    if not m:
        raise UserError(f"target {_fmt_xyz(p)} is unreachable: {m.reason}")
    lo = np.array([j.min_rad for j in joints])
    hi = np.array([j.max_rad for j in joints])
    # Accepted within tol_m of an edge: the angles may sit a hair outside the limits.
    return _fmt_xyz(p), np.clip([m.theta_s_rad, m.theta_e_rad], lo, hi)


def plan(
    target: str | Target | Sequence[float],
    rig: Any,
    duration: str | float = "auto",
    *,
    start_rad: Sequence[float] | None = None,
    max_wrist_speed_m_s: float = INFANT_PEAK_WRIST_SPEED_M_S,
    tol_m: float = DEFAULT_TOL_M,
) -> Plan:
    """Plan a rest-to-rest quintic from ``start_rad`` (default: the rig's start pose) to ``target``.

    ``target`` is a Table III name, a :class:`Target`, or wrist coordinates
    (x, y, z) in m. ``duration`` is ``"auto"`` or seconds; a given duration
    that would drive a joint past its velocity or acceleration limit is refused.
    """
    joints = [rig.joints["shoulder"], rig.joints["elbow"]]
    upper, fore = rig.geometry.upper_arm_m, rig.geometry.forearm_m
    label, q1 = _resolve_target(target, rig, tol_m)
    q0 = np.asarray(rig.start_pose() if start_rad is None else start_rad, dtype=float)
    for j, v in zip(joints, q0, strict=True):
        if not j.min_rad <= v <= j.max_rad:
            raise UserError(
                f"start {j.name} angle {v:.3f} rad is outside [{j.min_rad:.3f}, {j.max_rad:.3f}]"
            )
    dq = np.abs(q1 - q0)
    if float(np.max(dq)) < 1e-12:
        raise UserError(f"target {label} is the start pose: there is no motion to plan")
    peak_1s, length = _unit_profile(q0, q1, upper, fore)

    shortest = {"wrist peak speed": peak_1s / max_wrist_speed_m_s}
    for j, d in zip(joints, dq, strict=True):
        shortest[f"{j.name} velocity limit"] = PEAK_VELOCITY_FACTOR * d / j.max_velocity_rad_s
        shortest[f"{j.name} acceleration limit"] = math.sqrt(
            PEAK_ACCELERATION_FACTOR * d / j.max_acceleration_rad_s2
        )
    if duration == "auto":
        limited_by = max(shortest, key=lambda k: shortest[k])
        t = shortest[limited_by]
        if not t <= MAX_DURATION_S:
            raise UserError(
                f"the {limited_by} needs a trajectory of {t:.3g} s, longer than the "
                f"{MAX_DURATION_S:g} s one may take: check the limits"
            )
    else:
        try:
            t = float(duration)
        except (TypeError, ValueError):
            raise UserError(f"duration {duration!r}: expected seconds or 'auto'") from None
        if not (math.isfinite(t) and 0 < t <= MAX_DURATION_S):
            raise UserError(
                f"duration {duration!r}: expected a positive number of seconds, "
                f"at most {MAX_DURATION_S:g}"
            )
        limited_by = "given"
        for j, d in zip(joints, dq, strict=True):
            v = PEAK_VELOCITY_FACTOR * d / t
            a = PEAK_ACCELERATION_FACTOR * d / t**2
            if v > j.max_velocity_rad_s * (1 + 1e-9):
                raise UserError(
                    f"duration {t:g} s is too short: the {j.name} would peak at {v:.2f} rad/s, "
                    f"{v - j.max_velocity_rad_s:.2f} rad/s above its max_velocity_rad_s = "
                    f"{j.max_velocity_rad_s:g} (shortest allowed {max(shortest.values()):.3f} s)"
                )
            if a > j.max_acceleration_rad_s2 * (1 + 1e-9):
                raise UserError(
                    f"duration {t:g} s is too short: the {j.name} would peak at {a:.2f} rad/s^2, "
                    f"{a - j.max_acceleration_rad_s2:.2f} rad/s^2 above its "
                    f"max_acceleration_rad_s2 = {j.max_acceleration_rad_s2:g} "
                    f"(shortest allowed {max(shortest.values()):.3f} s)"
                )
    traj = QuinticTrajectory(q0, q1, t)
    x0 = forward(q0[0], q0[1], upper, fore)
    x1 = forward(q1[0], q1[1], upper, fore)
    return Plan(
        trajectory=traj,
        target=label,
        q0_rad=(float(q0[0]), float(q0[1])),
        q1_rad=(float(q1[0]), float(q1[1])),
        xyz_start_m=(float(x0[0]), float(x0[1]), float(x0[2])),
        xyz_target_m=(float(x1[0]), float(x1[1]), float(x1[2])),
        duration_limited_by=limited_by,
        shortest_durations_s=shortest,
        peak_wrist_speed_m_s=peak_1s / t,
        average_wrist_speed_m_s=length / t,
        path_length_m=length,
        max_wrist_speed_m_s=max_wrist_speed_m_s,
        upper_arm_m=upper,
        forearm_m=fore,
    )
