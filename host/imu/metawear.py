"""MetaWear (MbientLab MetaMotionRL) wire bytes: sensor-fusion commands and notifications.

The bytes come from MbientLab's C++ SDK (``mbientlab/MetaWear-SDK-Cpp``); the
``metawear`` PyPI package is not used because it does not build. Every
message is ``module id, register id, payload``.

    >>> parse_quaternion(bytes.fromhex("1907") + struct.pack("<4f", 1, 0, 0, 0))
    (1.0, 0.0, 0.0, 0.0)
"""

from __future__ import annotations

import struct

# Sensor fusion module (sensor_fusion_register.h): module 0x19, QUATERNION data register 0x07.
SENSOR_FUSION_MODULE = 0x19
QUATERNION_REGISTER = 0x07
_QUATERNION = struct.Struct("<4f")
QUATERNION_NOTIFICATION_LEN = 2 + _QUATERNION.size


class MetaWearError(ValueError):
    """Bytes that are not the MetaWear message expected; the message says what differed."""


def parse_quaternion(data: bytes) -> tuple[float, float, float, float]:
    """Decode a sensor-fusion quaternion notification into (w, x, y, z).

    The notification is ``19 07`` followed by w, x, y, z as little-endian float32.
    """
    if len(data) != QUATERNION_NOTIFICATION_LEN:
        raise MetaWearError(
            f"quaternion notification: expected {QUATERNION_NOTIFICATION_LEN} bytes, "
            f"got {len(data)} ({bytes(data).hex(' ')})"
        )
    if data[0] != SENSOR_FUSION_MODULE or data[1] != QUATERNION_REGISTER:
        raise MetaWearError(
            f"quaternion notification: expected module/register "
            f"{SENSOR_FUSION_MODULE:02x} {QUATERNION_REGISTER:02x}, got {data[0]:02x} {data[1]:02x}"
        )
    w, x, y, z = _QUATERNION.unpack_from(data, 2)
    return (w, x, y, z)
