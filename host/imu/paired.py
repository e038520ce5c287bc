"""Two quaternion feeds (upper arm, forearm) turned into an AngleSource of joint angles.

A feed is anything with ``latest() -> QuaternionSample | None`` (the newest
sample it has, timestamped on the host's monotonic clock); ``start()`` and
``close()`` are called on it when it has them.

    src = PairedQuaternionSource(upper_feed, forearm_feed, rig)
    src.start()          # waits for the first valid pairs and calibrates on them
    sample = src.read()  # AngleSample; a joint whose data is stale is invalid (NaN)

Calibration: the arm is at the rig's calibration pose when the source starts;
the first ``calibration_pairs`` fresh pairs are averaged (default: the rig's
``imu.calibration_samples``). One pair leaves its noise as a constant offset in every later
angle (about 0.4 deg at the elbow with 0.3 deg per axis of sensor noise); ten
(0.1 s of data) shrink it about threefold.

Staleness: a sample older than ``rig.imu.stall_timeout_s`` is never used.
A stale upper-arm sensor invalidates both joints (both angles need it); a
stale forearm sensor invalidates the elbow only. Invalid angles are NaN, so a
consumer that ignores the flag cannot act on an old value.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Protocol

import numpy as np

from host.errors import UserError
from host.imu.angles import JointAngleEstimator
from host.imu.source import AngleSample, QuaternionSample
from host.rig import Rig


class QuaternionFeed(Protocol):
    def latest(self) -> QuaternionSample | None: ...


def _q(sample: QuaternionSample) -> np.ndarray:
    return np.array((sample.w, sample.x, sample.y, sample.z))


class PairedQuaternionSource:
    """An :class:`~host.imu.source.AngleSource` from an upper-arm and a forearm feed."""

    def __init__(
        self,
        upper_feed: QuaternionFeed,
        forearm_feed: QuaternionFeed,
        rig: Rig,
        clock: Callable[[], float] = time.monotonic,
        description: str = "paired IMUs",
        sleep: Callable[[float], None] = time.sleep,
        calibration_timeout_s: float = 5.0,
        estimator: JointAngleEstimator | None = None,
        calibration_pairs: int | None = None,
    ) -> None:
        if calibration_pairs is None:
            calibration_pairs = rig.imu.calibration_samples
        if calibration_pairs < 1:
            raise ValueError(f"calibration_pairs = {calibration_pairs}: expected 1 or more")
        self.description = description
        self.upper_feed = upper_feed
        self.forearm_feed = forearm_feed
        self.estimator = estimator if estimator is not None else JointAngleEstimator(rig)
        self.stall_timeout_s = rig.imu.stall_timeout_s
        self._clock = clock
        self._sleep = sleep
        self._calibration_timeout_s = calibration_timeout_s
        self._last_used: tuple[QuaternionSample | None, QuaternionSample | None] = (None, None)
        self._closed = False
        self.calibration_pairs = calibration_pairs
        self._cal: list[tuple[QuaternionSample, QuaternionSample]] = []

    def _fresh(self, sample: QuaternionSample | None, now: float) -> bool:
        return sample is not None and now - sample.t_s <= self.stall_timeout_s

    @property
    def calibrated(self) -> bool:
        return self.estimator.calibrated

    def poll_calibration(self) -> bool:
        """Collect the current pair for calibration if it is fresh and new; True once calibrated.

        :meth:`start` calls this until done; a lockstep loop calls it after each
        slot it delivers.
        """
        if self.estimator.calibrated:
            return True
        now = self._clock()
        up, fo = self.upper_feed.latest(), self.forearm_feed.latest()
        if not (self._fresh(up, now) and self._fresh(fo, now)):
            return False
        assert up is not None and fo is not None
        if self._cal and (up is self._cal[-1][0] or fo is self._cal[-1][1]):
            return False  # not a new pair yet
        self._cal.append((up, fo))
        if len(self._cal) < self.calibration_pairs:
            return False
        self.estimator.calibrate(
            np.array([_q(u) for u, _ in self._cal]), np.array([_q(f) for _, f in self._cal])
        )
        self._last_used = (up, fo)
        self._cal = []
        return True

    def start(self) -> None:
        """Start the feeds, collect fresh pairs, calibrate at the rig's calibration pose."""
        for feed in (self.upper_feed, self.forearm_feed):
            start = getattr(feed, "start", None)
            if callable(start):
                start()
        poll_s = min(0.005, self.stall_timeout_s / 4.0)
        tries = max(1, math.ceil(self._calibration_timeout_s / poll_s))
        for attempt in range(tries + 1):
            if self.poll_calibration():
                return
            if attempt < tries:
                self._sleep(poll_s)
        now = self._clock()
        problems = []
        for name, feed in (("upper-arm", self.upper_feed), ("forearm", self.forearm_feed)):
            sample = feed.latest()
            if sample is None:
                problems.append(f"no data from the {name} IMU")
            elif not self._fresh(sample, now):
                problems.append(f"the {name} IMU stopped ({now - sample.t_s:.2f} s ago)")
        if self._cal and len(self._cal) < self.calibration_pairs:
            # a recording shorter than the calibration, or sensors that stopped during it
            problems.append(
                f"only {len(self._cal)} of the {self.calibration_pairs} pairs calibration needs"
            )
        if not problems:
            problems.append(f"only {len(self._cal)} of {self.calibration_pairs} fresh pairs")
        raise UserError(
            f"{self.description}: {', '.join(problems)} within "
            f"{self._calibration_timeout_s:g} s; cannot calibrate"
        )

    def read(self) -> AngleSample:
        """The freshest estimate; a joint whose sensor(s) stalled is invalid and NaN."""
        now = self._clock()
        if not self.estimator.calibrated:
            return AngleSample(t_s=now, theta_rad=(math.nan, math.nan), valid=(False, False))
        up, fo = self.upper_feed.latest(), self.forearm_feed.latest()
        up_ok = self._fresh(up, now)
        fo_ok = up_ok and self._fresh(fo, now)
        if not up_ok:
            return AngleSample(t_s=now, theta_rad=(math.nan, math.nan), valid=(False, False))
        assert up is not None
        new = up is not self._last_used[0] or (fo_ok and fo is not self._last_used[1])
        q_up = _q(up)
        theta_s = self.estimator.shoulder(q_up, learn=up is not self._last_used[0])
        if fo_ok:
            assert fo is not None
            theta_e = self.estimator.elbow(q_up, _q(fo), learn=new)
            self._last_used = (up, fo)
            return AngleSample(
                t_s=min(up.t_s, fo.t_s), theta_rad=(theta_s, theta_e), valid=(True, True)
            )
        self._last_used = (up, self._last_used[1])
        return AngleSample(t_s=up.t_s, theta_rad=(theta_s, math.nan), valid=(True, False))

    def close(self) -> None:
        """Close the feeds that can be closed; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        for feed in (self.upper_feed, self.forearm_feed):
            close = getattr(feed, "close", None)
            if callable(close):
                close()
