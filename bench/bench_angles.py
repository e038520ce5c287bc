"""Per-sample cost of joint-angle estimation: plain-float quaternions vs numpy vs scipy.

The estimator runs once per IMU pair at 100 Hz in ``host run`` and for every
sample of a lockstep campaign, so its per-call cost matters more than its
vectorised throughput. This compares the same computation (relative rotations
+ twist about the joint axes) three ways and checks they agree:

    .venv/bin/python bench/bench_angles.py
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from host.imu.angles import JointAngleEstimator
from host.rig import load_rig
from host.sim.imu import SimulatedImus

N = 3000


def samples(rig_seed: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rig = load_rig()
    imus = SimulatedImus(rig, seed=rig_seed)
    t = np.arange(N) * 0.01
    theta = np.stack([math.pi / 2 - 0.4 * (1 - np.cos(t)), 0.6 * (1 - np.cos(1.3 * t))], axis=1)
    qu, qf = [], []
    for tk, th in zip(t, theta, strict=True):
        a, b = imus.true_orientations(float(tk), float(th[0]), float(th[1]))
        qu.append(np.roll(a.as_quat(), 1))
        qf.append(np.roll(b.as_quat(), 1))
    return np.array(qu), np.array(qf), theta


def _np_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, v1 = a[0], a[1:]
    w2, v2 = b[0], b[1:]
    return np.concatenate(([w1 * w2 - v1 @ v2], w1 * v2 + w2 * v1 + np.cross(v1, v2)))


def _np_conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def _np_twist(q: np.ndarray, axis: np.ndarray) -> float:
    a = 2.0 * math.atan2(float(q[1:] @ axis), float(q[0]))
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def timed(fn: Callable[[int], tuple[float, float]]) -> tuple[float, np.ndarray]:
    out = np.empty((N, 2))
    t0 = time.perf_counter()
    for k in range(N):
        out[k] = fn(k)
    return (time.perf_counter() - t0) / N * 1e6, out


def main() -> None:
    rig = load_rig()
    qu, qf, theta = samples()
    est = JointAngleEstimator(rig, learn_axes=False)  # fixed axes: same math in all three
    est.calibrate(qu[0], qf[0])
    axis_s, axis_e = (np.array(a) for a in est.axes)
    pose = est.calibration_pose_rad

    # numpy arrays per sample
    ref_u_inv = _np_conj(qu[0])
    ref_rel_inv = _np_conj(_np_mul(_np_conj(qu[0]), qf[0]))

    def with_numpy(k: int) -> tuple[float, float]:
        rel_s = _np_mul(ref_u_inv, qu[k])
        rel_e = _np_mul(ref_rel_inv, _np_mul(_np_conj(qu[k]), qf[k]))
        return pose[0] + _np_twist(rel_s, axis_s), pose[1] + _np_twist(rel_e, axis_e)

    # scipy Rotation objects per sample
    def rot(q: np.ndarray) -> Rotation:
        return Rotation.from_quat(np.roll(q, -1))

    r_u0_inv = rot(qu[0]).inv()
    r_rel0_inv = (rot(qu[0]).inv() * rot(qf[0])).inv()

    def with_scipy(k: int) -> tuple[float, float]:
        ru = rot(qu[k])
        rel_s = np.roll((r_u0_inv * ru).as_quat(), 1)
        rel_e = np.roll((r_rel0_inv * (ru.inv() * rot(qf[k]))).as_quat(), 1)
        return pose[0] + _np_twist(rel_s, axis_s), pose[1] + _np_twist(rel_e, axis_e)

    def with_floats(k: int) -> tuple[float, float]:
        return est.estimate(qu[k], qf[k], learn=False)

    est_learning = JointAngleEstimator(rig)
    est_learning.calibrate(qu[0], qf[0])

    def with_floats_learning(k: int) -> tuple[float, float]:
        return est_learning.estimate(qu[k], qf[k])

    results = {
        "plain floats (JointAngleEstimator)": timed(with_floats),
        "plain floats + axis learning": timed(with_floats_learning),
        "numpy arrays per sample": timed(with_numpy),
        "scipy Rotation per sample": timed(with_scipy),
    }
    base = results["plain floats (JointAngleEstimator)"][1]
    print(f"joint angles from a quaternion pair, {N} noise-free samples, paper rig mounting:")
    print(f"  {'':36s} {'cost':>14s}   {'vs floats':>9s}   max error vs truth")
    for name, (us, out) in results.items():
        diff = np.max(np.abs(out - base))
        err = np.degrees(np.max(np.abs(out - theta), axis=0))
        print(
            f"  {name:36s} {us:7.1f} us/call   {diff:9.1e}   "
            f"shoulder {err[0]:.3f} deg, elbow {err[1]:.3f} deg"
        )


if __name__ == "__main__":
    main()
