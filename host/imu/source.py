"""The interface every joint-angle source offers to ``host run`` and the campaign.

A source yields :class:`AngleSample` objects: the freshest joint-angle
estimate with a host timestamp and a validity flag per joint. A source never
passes an old value off as new: when a sensor stalls, the sample for its
joint(s) is marked invalid.

    src = open_source("sim:127.0.0.1:7000", rig)
    src.start()
    sample = src.read()            # AngleSample(t_s=..., theta_rad=(..), valid=(..))
    src.close()
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol


@dataclass(frozen=True)
class AngleSample:
    """Joint angles in wire order (shoulder, elbow), radians."""

    t_s: float  # host monotonic clock (time.monotonic()) when the data was measured
    theta_rad: tuple[float, float]
    valid: tuple[bool, bool]


@dataclass(frozen=True)
class QuaternionSample:
    """One sensor-fusion quaternion from one IMU (unit, w first)."""

    t_s: float  # host monotonic clock on arrival (or the recording's time, for replays)
    w: float
    x: float
    y: float
    z: float


class AngleSource(Protocol):
    """What ``host run`` needs from an IMU source."""

    description: str

    def start(self) -> None:
        """Connect / open files / calibrate; raise a UserError if that fails."""

    def read(self) -> AngleSample:
        """The freshest estimate now; invalid joints where data is stale or missing."""

    def close(self) -> None:
        """Release sockets, BLE links, files. Safe to call twice."""
