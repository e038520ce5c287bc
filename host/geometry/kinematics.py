"""Kinematics of the two-joint arm (paper Sec. III-A, Table II, eqs. 1-4).

Shoulder ab/adduction ``theta_s`` and elbow flexion ``theta_e``; the inertial
frame sits at the shoulder. Link lengths are parameters (the rig's
``geometry.upper_arm_m`` and ``geometry.forearm_m``); nothing rig-specific is
fixed here. Every function accepts scalars or numpy arrays of angles and
broadcasts them.

    >>> forward(math.pi / 4, 0.0, 0.07, 0.07).round(4)   # paper Table III, P3
    array([0.099, 0.099, 0.   ])

Two things about eq. 4 of the paper are worth knowing:

- Its angular rows are ``[0, 0; 0, 1; 1, 0]``: rates of an orientation
  parameterisation, not the geometric angular velocity (the elbow axis
  ``z1 = (sin theta_s, -cos theta_s, 0)`` turns with the shoulder). The text
  also says the orientation is ``omega = [0, theta_s, theta_e]``, which would
  put the 1s the other way round. :func:`jacobian` returns eq. 4 as printed;
  :func:`geometric_jacobian` returns the true angular velocity rows.
- The 3x2 position Jacobian never loses rank inside the joint range: its
  columns are orthogonal with lengths ``d_se + d_ew cos theta_e`` and ``d_ew``
  (by Cauchy-Binet ``det J1^2 + det J2^2 + det J3^2 = det(J^T J) > 0``). What
  vanishes are the square sub-matrices J1, J2, J3, i.e. the projections of the
  wrist velocity on the xy, xz and yz planes. :func:`find_singularities`
  locates the configurations where the zero curves of those determinants meet,
  which are the points the paper marks in Fig. 4.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

ArrayLike = Any  # float or numpy array of angles / coordinates

SUBMATRIX_NAMES = ("J1", "J2", "J3")
# J1, J2, J3 eliminate the third, second and first row of the position block.
_SUBMATRIX_ROWS = ((0, 1), (0, 2), (1, 2))


@dataclass(frozen=True)
class DHRow:
    """One standard Denavit-Hartenberg row: Rz(theta) Tz(d) Tx(r) Rx(alpha)."""

    joint: str
    d_m: float
    r_m: float
    alpha_rad: float


def dh_table(upper_arm_m: float, forearm_m: float) -> tuple[DHRow, DHRow]:
    """Paper Table II; the joint angle is the variable of each row."""
    return (
        DHRow("shoulder", 0.0, upper_arm_m, math.pi / 2),
        DHRow("elbow", 0.0, forearm_m, 0.0),
    )


def dh_transform(theta: ArrayLike, row: DHRow) -> np.ndarray:
    """Homogeneous transform of one DH row, shape (..., 4, 4)."""
    th = np.asarray(theta, dtype=float)
    c, s = np.cos(th), np.sin(th)
    ca, sa = math.cos(row.alpha_rad), math.sin(row.alpha_rad)
    # cos(pi/2) is 6e-17, not 0; round the constant so that frames are exact.
    ca, sa = round(ca, 15), round(sa, 15)
    t = np.zeros(th.shape + (4, 4))
    t[..., 0, 0] = c
    t[..., 0, 1] = -s * ca
    t[..., 0, 2] = s * sa
    t[..., 0, 3] = row.r_m * c
    t[..., 1, 0] = s
    t[..., 1, 1] = c * ca
    t[..., 1, 2] = -c * sa
    t[..., 1, 3] = row.r_m * s
    t[..., 2, 1] = sa
    t[..., 2, 2] = ca
    t[..., 2, 3] = row.d_m
    t[..., 3, 3] = 1.0
    return t


def link_frames(
    theta_s: ArrayLike, theta_e: ArrayLike, upper_arm_m: float, forearm_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Frames of the upper arm (T01) and forearm (T02) in the shoulder frame.

    Built by chaining the DH rows of Table II, so ``T02`` is eq. 1 and
    ``T02[..., :3, 3] == forward(...)``. Shapes (..., 4, 4).
    """
    ts, te = np.broadcast_arrays(np.asarray(theta_s, float), np.asarray(theta_e, float))
    shoulder, elbow = dh_table(upper_arm_m, forearm_m)
    t01 = dh_transform(ts, shoulder)
    t02 = t01 @ dh_transform(te, elbow)
    return t01, t02


def forward(
    theta_s: ArrayLike, theta_e: ArrayLike, upper_arm_m: float, forearm_m: float
) -> np.ndarray:
    """Wrist position (m) from joint angles (rad), eq. 2; shape (..., 3)."""
    ts = np.asarray(theta_s, dtype=float)
    te = np.asarray(theta_e, dtype=float)
    reach = upper_arm_m + forearm_m * np.cos(te)
    x = np.cos(ts) * reach
    y = np.sin(ts) * reach
    z = forearm_m * np.sin(te) + 0.0 * ts  # broadcast z with theta_s too
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1)


def inverse(xyz: ArrayLike, upper_arm_m: float, forearm_m: float) -> tuple[Any, Any]:
    """Joint angles (rad) from a wrist position (m), eq. 3.

    Exact for points of the reachable surface; for any other point it returns
    the angles of the nearest point of the (full) surface in the arm's plane.
    ``forearm_m`` is unused by eq. 3 and kept for a uniform signature.
    Returns floats for one point, arrays for an (..., 3) array.
    """
    del forearm_m
    p = np.asarray(xyz, dtype=float)
    if p.shape[-1:] != (3,):
        raise ValueError(f"xyz must have shape (..., 3), got {p.shape}")
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    theta_s = np.arctan2(y, x)
    theta_e = np.arctan2(z, np.hypot(x, y) - upper_arm_m)
    if p.ndim == 1:
        return float(theta_s), float(theta_e)
    return theta_s, theta_e


def _position_jacobian(ts: Any, te: Any, upper_arm_m: float, forearm_m: float) -> Any:
    """Rows 1-3 of eq. 4, (..., 3, 2); keeps a complex dtype for complex-step derivatives."""
    cs, ss, ce, se = np.cos(ts), np.sin(ts), np.cos(te), np.sin(te)
    reach = upper_arm_m + forearm_m * ce
    zero = 0.0 * ts * te
    col_s = np.stack([-ss * reach, cs * reach, zero], axis=-1)
    col_e = np.stack([-forearm_m * cs * se, -forearm_m * ss * se, forearm_m * ce + 0 * ts], axis=-1)
    return np.stack([col_s, col_e], axis=-1)


def position_jacobian(
    theta_s: ArrayLike, theta_e: ArrayLike, upper_arm_m: float, forearm_m: float
) -> np.ndarray:
    """Rows 1-3 of eq. 4: d(x, y, z)/d(theta_s, theta_e), shape (..., 3, 2)."""
    ts, te = np.broadcast_arrays(np.asarray(theta_s, float), np.asarray(theta_e, float))
    return np.asarray(_position_jacobian(ts, te, upper_arm_m, forearm_m), dtype=float)


def jacobian(
    theta_s: ArrayLike, theta_e: ArrayLike, upper_arm_m: float, forearm_m: float
) -> np.ndarray:
    """End-effector Jacobian J_ee of eq. 4, shape (..., 6, 2), as printed in the paper.

    Rows: (x, y, z, omega_x, omega_y, omega_z); columns: (theta_s, theta_e).
    """
    ts, te = np.broadcast_arrays(np.asarray(theta_s, float), np.asarray(theta_e, float))
    j = np.zeros(ts.shape + (6, 2))
    j[..., :3, :] = _position_jacobian(ts, te, upper_arm_m, forearm_m)
    j[..., 4, 1] = 1.0
    j[..., 5, 0] = 1.0
    return j


def geometric_jacobian(
    theta_s: ArrayLike, theta_e: ArrayLike, upper_arm_m: float, forearm_m: float
) -> np.ndarray:
    """Jacobian with the true angular velocity rows (z0 and z1 of the DH frames), (..., 6, 2)."""
    ts, te = np.broadcast_arrays(np.asarray(theta_s, float), np.asarray(theta_e, float))
    t01, _ = link_frames(ts, te, upper_arm_m, forearm_m)
    j = np.zeros(ts.shape + (6, 2))
    j[..., :3, :] = _position_jacobian(ts, te, upper_arm_m, forearm_m)
    j[..., 5, 0] = 1.0  # z0 = shoulder axis
    j[..., 3:, 1] = t01[..., :3, 2]  # z1 = elbow axis
    return j


def _subdets(ts: Any, te: Any, upper_arm_m: float, forearm_m: float) -> Any:
    jp = _position_jacobian(ts, te, upper_arm_m, forearm_m)
    out = []
    for r0, r1 in _SUBMATRIX_ROWS:
        out.append(jp[..., r0, 0] * jp[..., r1, 1] - jp[..., r0, 1] * jp[..., r1, 0])
    return np.stack(out, axis=-1)


def sub_determinants(
    theta_s: ArrayLike, theta_e: ArrayLike, upper_arm_m: float, forearm_m: float
) -> np.ndarray:
    """det J1, det J2, det J3 (m^2), shape (..., 3).

    J1, J2, J3 are the first three rows of eq. 4 with the third, second and
    first row removed (paper Sec. III-A).
    """
    ts, te = np.broadcast_arrays(np.asarray(theta_s, float), np.asarray(theta_e, float))
    return np.asarray(_subdets(ts, te, upper_arm_m, forearm_m), dtype=float)


@dataclass(frozen=True)
class Singularity:
    """A configuration where zero curves of the sub-determinants meet."""

    theta_s_rad: float
    theta_e_rad: float
    vanishing: tuple[str, ...]  # names of the sub-matrices singular here
    kind: str  # "crossing" (two determinants) or "saddle" (one determinant's curve self-crosses)


# Tolerances on determinants normalised by d_ew * (d_se + d_ew), i.e. dimensionless.
_ZERO_TOL = 1e-9
_RANGE_TOL = 1e-7
_MERGE_TOL = 1e-5
_MIN_SIN_ANGLE = 0.05  # two zero curves meet transversally, not tangent or coincident
_CSTEP = 1e-20  # complex-step: exact first derivatives


def find_singularities(
    upper_arm_m: float,
    forearm_m: float,
    shoulder_range_rad: tuple[float, float],
    elbow_range_rad: tuple[float, float],
    seeds_per_axis: int = 6,
) -> list[Singularity]:
    """Find, numerically, where the zero curves of det J1..J3 meet inside the joint range.

    Two kinds of meeting points are searched for from a grid of seeds:
    two different determinants vanishing with non-parallel gradients, and one
    determinant vanishing at a saddle (its zero set is two crossing curves).
    Lines along which two determinants vanish together (tangent zero curves)
    are not points and are not reported. Results are sorted by (theta_e, theta_s).
    """
    import scipy.optimize  # here, not at import: most commands never search

    scale = forearm_m * (upper_arm_m + forearm_m)
    lo = np.array([shoulder_range_rad[0], elbow_range_rad[0]], dtype=float)
    hi = np.array([shoulder_range_rad[1], elbow_range_rad[1]], dtype=float)

    def f(q: np.ndarray) -> np.ndarray:
        return np.asarray(_subdets(q[0], q[1], upper_arm_m, forearm_m)) / scale

    def grad(q: np.ndarray) -> np.ndarray:
        """(3, 2): gradient of each normalised determinant, by complex step."""
        g = np.empty((3, 2))
        for k in range(2):
            qc = q.astype(complex)
            qc[k] += 1j * _CSTEP
            g[:, k] = np.imag(_subdets(qc[0], qc[1], upper_arm_m, forearm_m)) / (scale * _CSTEP)
        return g

    def hessian(q: np.ndarray, i: int) -> np.ndarray:
        h = 1e-6
        cols = []
        for k in range(2):
            dq = np.zeros(2)
            dq[k] = h
            cols.append((grad(q + dq)[i] - grad(q - dq)[i]) / (2 * h))
        hm = np.array(cols).T
        return 0.5 * (hm + hm.T)

    margin = 0.1 * (hi - lo)
    axes = [np.linspace(lo[k] - margin[k], hi[k] + margin[k], seeds_per_axis) for k in range(2)]
    seeds = [np.array(s) for s in itertools.product(*axes)]
    found: list[tuple[np.ndarray, str]] = []

    def in_range(q: np.ndarray) -> bool:
        return bool(np.all(q >= lo - _RANGE_TOL) and np.all(q <= hi + _RANGE_TOL))

    for i, j in itertools.combinations(range(3), 2):
        for seed in seeds:
            sol = scipy.optimize.root(
                lambda q, i=i, j=j: f(q)[[i, j]],
                seed,
                jac=lambda q, i=i, j=j: grad(q)[[i, j]],
                method="hybr",
            )
            q = sol.x
            if not in_range(q) or np.max(np.abs(f(q)[[i, j]])) > _ZERO_TOL:
                continue
            g = grad(q)
            ni, nj = np.linalg.norm(g[i]), np.linalg.norm(g[j])
            if ni < 1e-6 or nj < 1e-6:
                continue  # a degenerate zero: the saddle search below handles it
            sin_angle = abs(g[i, 0] * g[j, 1] - g[i, 1] * g[j, 0]) / (ni * nj)
            if sin_angle >= _MIN_SIN_ANGLE:
                found.append((q, "crossing"))

    for i in range(3):
        for seed in seeds:
            sol = scipy.optimize.root(
                lambda q, i=i: grad(q)[i], seed, jac=lambda q, i=i: hessian(q, i), method="hybr"
            )
            q = sol.x
            if not in_range(q) or abs(f(q)[i]) > _ZERO_TOL or np.linalg.norm(grad(q)[i]) > 1e-7:
                continue
            if np.linalg.det(hessian(q, i)) < -1e-6:
                found.append((q, "saddle"))

    unique: list[tuple[np.ndarray, str]] = []
    for q, kind in found:
        if all(np.max(np.abs(q - u)) > _MERGE_TOL for u, _ in unique):
            unique.append((q, kind))
    result = []
    for q, kind in unique:
        q = np.clip(q, lo, hi)
        vals = f(q)
        vanishing = tuple(n for n, v in zip(SUBMATRIX_NAMES, vals, strict=True) if abs(v) < 1e-7)
        result.append(Singularity(float(q[0]), float(q[1]), vanishing, kind))
    result.sort(key=lambda s: (round(s.theta_e_rad, 6), round(s.theta_s_rad, 6)))
    return result


def manipulability(
    theta_s: ArrayLike, theta_e: ArrayLike, upper_arm_m: float, forearm_m: float
) -> np.ndarray:
    """sqrt(det(Jp^T Jp)) of the 3x2 position Jacobian (m^2); zero only at a true singularity."""
    d = sub_determinants(theta_s, theta_e, upper_arm_m, forearm_m)
    return np.sqrt(np.sum(d * d, axis=-1))
