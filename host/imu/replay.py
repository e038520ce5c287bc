"""Quaternion recordings exported from MbientLab's MetaBase app, replayed as joint angles.

MetaBase writes one CSV per sensor. Three header variants are in use and all
load; columns are matched by name (trimmed, case-insensitive, unit in
parentheses read separately), never by position:

- Android: ``epoch (ms),time (-13:00),elapsed (s),w (number),x (number),y (number), z (number)``
- legacy iOS: ``epoc (ms),timestamp (-0700),elapsed (s),w (number),x (number),...``
- MetaBase 2+: ``Epoch,Timestamp (-04:00),Elapsed (s),X,Y,Z,W`` (epoch in seconds, W last)

An epoch column without a unit is read as seconds, or as milliseconds when
its first value is above 1e11 (a seconds epoch is about 1.7e9 today).

Quaternions are re-normalised (the export keeps 3-4 decimals) and the two
files are aligned on the epoch column.

    upper = load_metabase("upper.csv")
    forearm = load_metabase("forearm.csv")
    t_s, theta_rad, valid = angles_from_recordings(upper, forearm, rig)

:class:`ReplaySource` plays a pair back in real time as an AngleSource
(``host run --imu replay:UPPER.csv,FOREARM.csv``).
"""

from __future__ import annotations

import csv
import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from host.errors import UserError
from host.imu.angles import JointAngleEstimator
from host.imu.paired import PairedQuaternionSource
from host.imu.source import AngleSample, QuaternionSample
from host.rig import Rig

# Sample times are compared with this slack so decimal-millisecond epochs that
# land a hair after a grid instant still count as "at" it.
_TIME_EPS_S = 1e-6
# Export rounding moves the norm by ~1e-3; anything far from 1 is not a quaternion.
_MIN_NORM, _MAX_NORM = 0.9, 1.1

_NAME_UNIT = re.compile(r"^\s*([^()]*?)\s*(?:\(([^()]*)\))?\s*$")
_EPOCH_NAMES = ("epoch", "epoc")
_EPOCH_UNITS = {"ms": 1e-3, "s": 1.0, "": None}
# Seconds since 1970 are about 1.7e9 today and milliseconds 1.7e12: anything
# above this in a unitless epoch column is milliseconds.
_UNITLESS_MS_ABOVE = 1e11


class RecordingError(UserError):
    """A MetaBase file that cannot be used; the message names file, line and problem."""


@dataclass(frozen=True)
class Recording:
    """One sensor's quaternions: ``t_s`` epoch seconds (N,), ``quats`` (N, 4) unit, w first."""

    path: str
    t_s: np.ndarray
    quats: np.ndarray

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])


def _split_header(name: str) -> tuple[str, str]:
    m = _NAME_UNIT.match(name)
    if m is None:  # stray parentheses: keep the whole name, no unit
        return name.strip().lower(), ""
    return m.group(1).strip().lower(), (m.group(2) or "").strip().lower()


def _columns(path: str, header: list[str]) -> tuple[int, float | None, dict[str, int]]:
    """Indices of the epoch column (and its scale to seconds) and of w, x, y, z."""
    epoch: tuple[int, float | None] | None = None
    quat: dict[str, int] = {}
    shown = ", ".join(repr(h.strip()) for h in header)
    for i, raw in enumerate(header):
        name, unit = _split_header(raw)
        if name in _EPOCH_NAMES:
            if epoch is not None:
                raise RecordingError(f"{path}:1: two epoch columns in header ({shown})")
            if unit not in _EPOCH_UNITS:
                raise RecordingError(
                    f"{path}:1: epoch column {raw.strip()!r}: unit {unit!r} is not ms or s"
                )
            epoch = (i, _EPOCH_UNITS[unit])
        elif name in ("w", "x", "y", "z"):
            if name in quat:
                raise RecordingError(f"{path}:1: two {name!r} columns in header ({shown})")
            quat[name] = i
    missing = ([] if epoch is not None else ["epoch"]) + [c for c in "wxyz" if c not in quat]
    if epoch is None or missing:
        raise RecordingError(
            f"{path}:1: not a MetaBase quaternion export: missing column(s) "
            f"{', '.join(missing)} (header has {shown})"
        )
    return epoch[0], epoch[1], quat


def load_metabase(path: str | Path) -> Recording:
    """Read one MetaBase quaternion CSV; RecordingError names file, line and problem."""
    p = str(path)
    try:
        with open(p, encoding="utf-8-sig", newline="") as f:
            rows = list(csv.reader(f))
    except OSError as exc:
        raise RecordingError(f"{p}: cannot read ({exc.strerror})") from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise RecordingError(f"{p}: not a text CSV file ({exc})") from None
    if not rows:
        raise RecordingError(f"{p}: empty file")
    i_epoch, scale, iq = _columns(p, rows[0])
    order = [iq["w"], iq["x"], iq["y"], iq["z"]]
    width = len(rows[0])
    times: list[float] = []
    quats: list[list[float]] = []
    for line, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue  # blank lines (a trailing newline, a spreadsheet's empty rows)
        if len(row) != width:
            raise RecordingError(f"{p}:{line}: {len(row)} fields, the header has {width}")
        values = []
        for col in [i_epoch, *order]:
            text = row[col].strip()
            try:
                v = float(text)
            except ValueError:
                raise RecordingError(
                    f"{p}:{line}: column {rows[0][col].strip()!r}: {text!r} is not a number"
                ) from None
            if not math.isfinite(v):
                raise RecordingError(f"{p}:{line}: column {rows[0][col].strip()!r}: {text!r}")
            values.append(v)
        if scale is None:  # unitless epoch: decided once, from the first sample
            scale = 1e-3 if abs(values[0]) > _UNITLESS_MS_ABOVE else 1.0
        t = values[0] * scale
        if times and t < times[-1]:
            raise RecordingError(
                f"{p}:{line}: time goes backwards ({t:.3f} s after {times[-1]:.3f} s)"
            )
        q = values[1:]
        norm = math.sqrt(sum(c * c for c in q))
        if not _MIN_NORM <= norm <= _MAX_NORM:
            raise RecordingError(
                f"{p}:{line}: quaternion {tuple(q)} has norm {norm:.3f}, expected about 1"
            )
        times.append(t)
        quats.append([c / norm for c in q])
    if not times:
        raise RecordingError(f"{p}: no samples after the header")
    return Recording(path=p, t_s=np.asarray(times, float), quats=np.asarray(quats, float))


# --- alignment -------------------------------------------------------------------


def _held_index(rec: Recording, t: np.ndarray) -> np.ndarray:
    """Index of the latest sample at or before each time (-1 before the first)."""
    return np.searchsorted(rec.t_s, t + _TIME_EPS_S, side="right") - 1


def calibration_time(upper: Recording, forearm: Recording) -> float:
    """The first instant both sensors have a sample: where the calibration pose is taken."""
    t0 = max(float(upper.t_s[0]), float(forearm.t_s[0]))
    if t0 > min(float(upper.t_s[-1]), float(forearm.t_s[-1])):
        raise RecordingError(
            f"{upper.path} and {forearm.path}: the recordings do not overlap in time "
            f"({upper.t_s[0]:.3f}..{upper.t_s[-1]:.3f} s and "
            f"{forearm.t_s[0]:.3f}..{forearm.t_s[-1]:.3f} s epoch)"
        )
    return t0


def angles_from_recordings(
    upper: Recording, forearm: Recording, rig: Rig, rate_hz: float | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint angles from a pair of recordings, as a live source would have seen them.

    The estimator is calibrated at the first instant both files have data (the
    rig's calibration pose). Output runs on a uniform grid at ``rate_hz``
    (default the rig's ``[control] stream_hz``) from that instant to the end of
    the longer file, each sensor held at its latest sample. A sensor whose
    latest sample is older than ``[imu] stall_timeout_s`` is stale: the
    shoulder needs a fresh upper-arm sample, the elbow needs both. Stale
    joints are invalid and their angle is NaN.

    Returns ``t_s`` (N,) seconds since the calibration instant, ``theta_rad``
    (N, 2) (shoulder, elbow), ``valid`` (N, 2) bool.
    """
    rate = float(rate_hz if rate_hz is not None else rig.control.stream_hz)
    if not (math.isfinite(rate) and rate > 0):
        raise UserError(f"replay rate {rate_hz!r} Hz: must be positive")
    stall = rig.imu.stall_timeout_s
    t0 = calibration_time(upper, forearm)
    t_end = max(float(upper.t_s[-1]), float(forearm.t_s[-1]))
    n = int(math.floor((t_end - t0 + _TIME_EPS_S) * rate)) + 1
    t_rel = np.arange(n) / rate
    grid = t0 + t_rel

    iu, i_f = _held_index(upper, grid), _held_index(forearm, grid)
    fresh_u = grid - upper.t_s[iu] <= stall + _TIME_EPS_S
    fresh_f = grid - forearm.t_s[i_f] <= stall + _TIME_EPS_S
    valid = np.stack([fresh_u, fresh_u & fresh_f], axis=1)

    estimator = JointAngleEstimator(rig)
    estimator.calibrate(upper.quats[iu[0]], forearm.quats[i_f[0]])
    theta = np.full((n, 2), np.nan)
    for k in range(n):
        qu, qf = upper.quats[iu[k]], forearm.quats[i_f[k]]
        # The estimator learns the joint axes from motion: feed each sample once.
        new_u = k == 0 or iu[k] != iu[k - 1]
        new_f = k == 0 or i_f[k] != i_f[k - 1]
        if valid[k, 0]:
            theta[k, 0] = estimator.shoulder(qu, learn=new_u)
        if valid[k, 1]:
            theta[k, 1] = estimator.elbow(qu, qf, learn=new_u or new_f)
    valid &= np.isfinite(theta)
    theta[~valid] = np.nan
    return t_rel, theta, valid


# --- real-time replay --------------------------------------------------------------


class ReplayFeed:
    """One recording played on the host clock; ``latest()`` as a live feed would answer."""

    def __init__(
        self, rec: Recording, t_rec0: float, host_t0: float, clock: Callable[[], float]
    ) -> None:
        self.rec = rec
        self._t_rec0 = t_rec0
        self._host_t0 = host_t0
        self._clock = clock
        self._held: tuple[int, QuaternionSample] | None = None

    def latest(self) -> QuaternionSample | None:
        now_rec = self._t_rec0 + (self._clock() - self._host_t0)
        i = int(np.searchsorted(self.rec.t_s, now_rec + _TIME_EPS_S, side="right")) - 1
        if i < 0:
            return None
        # Same object for the same sample, as a live feed does: consumers tell new from old by it.
        if self._held is None or self._held[0] != i:
            w, x, y, z = (float(v) for v in self.rec.quats[i])
            t_host = self._host_t0 + (float(self.rec.t_s[i]) - self._t_rec0)
            self._held = (i, QuaternionSample(t_s=t_host, w=w, x=x, y=y, z=z))
        return self._held[1]


class ReplaySource:
    """A recorded pair as an AngleSource, in real time from ``start()``.

    Time zero is the first instant both files have data, where the estimator
    calibrates. Past the end of a file its last sample ages and the joints it
    feeds turn invalid, as with a sensor that stopped.
    """

    def __init__(
        self,
        upper: Recording,
        forearm: Recording,
        rig: Rig,
        *,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.upper = upper
        self.forearm = forearm
        self.rig = rig
        self.description = f"replay:{upper.path},{forearm.path}"
        self._clock = clock
        self._t_rec0 = calibration_time(upper, forearm)
        self._host_t0: float | None = None
        self._paired: Any = None

    @property
    def duration_s(self) -> float:
        """From the calibration instant to the end of the longer file."""
        return max(float(self.upper.t_s[-1]), float(self.forearm.t_s[-1])) - self._t_rec0

    @property
    def finished(self) -> bool:
        return self._host_t0 is not None and self._clock() - self._host_t0 > self.duration_s

    def start(self) -> None:
        self._host_t0 = self._clock()
        upper = ReplayFeed(self.upper, self._t_rec0, self._host_t0, self._clock)
        forearm = ReplayFeed(self.forearm, self._t_rec0, self._host_t0, self._clock)
        paired = PairedQuaternionSource(
            upper, forearm, self.rig, clock=self._clock, description=self.description
        )
        paired.start()
        self._paired = paired

    def read(self) -> AngleSample:
        if self._paired is None:
            raise UserError(f"{self.description}: read() before start()")
        sample: AngleSample = self._paired.read()
        return sample

    def close(self) -> None:
        if self._paired is not None:
            self._paired.close()


def split_replay_paths(paths: str) -> tuple[str, str]:
    """``"UPPER.csv,FOREARM.csv"`` -> the two paths, with a UserError naming the form."""
    parts = [p.strip() for p in paths.split(",")]
    if len(parts) != 2 or not all(parts):
        raise UserError(
            f"replay:{paths}: expected two MetaBase CSV files, upper arm first "
            "(replay:UPPER.csv,FOREARM.csv)"
        )
    return parts[0], parts[1]


def open_replay_source(
    paths: str, rig: Rig, *, clock: Callable[[], float] = time.monotonic
) -> ReplaySource:
    """``"UPPER.csv,FOREARM.csv"`` -> a (not yet started) ReplaySource."""
    upper_path, forearm_path = split_replay_paths(paths)
    upper, forearm = load_metabase(upper_path), load_metabase(forearm_path)
    return ReplaySource(upper, forearm, rig, clock=clock)
