"""Rig variants for tests.

The paper rig calibrates its IMUs at the rest pose from 10 averaged samples
(where the board leaves a vented arm). Tests that synthesise sensor data at
the start pose use :func:`start_calibrated_rig` instead.
"""

from __future__ import annotations

import copy

from host.rig import Rig, load_rig, parse_rig


def start_calibrated_rig(samples: int = 1) -> Rig:
    """The paper rig, calibrating at its start pose from ``samples`` pairs."""
    data = copy.deepcopy(load_rig().raw)
    data["imu"]["calibration_pose"] = "start"
    data["imu"]["calibration_samples"] = samples
    return parse_rig(data, "paper-rig (start calibration)")
