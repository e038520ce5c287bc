"""MetaWear (MbientLab MetaMotionRL) wire bytes: sensor-fusion commands, notifications, LED.

Every MetaWear message is ``module id, register id, payload``. Commands are
written (without response) to the command characteristic, data arrives as
notifications on the notify characteristic. The byte layouts here follow
MbientLab's C++ SDK (``mbientlab/MetaWear-SDK-Cpp``: ``sensor_fusion.cpp``,
``settings.cpp``, ``datasignal.cpp``, ``led.cpp`` and the register headers); the
``metawear`` PyPI package is not used because it does not build. The board is
a MetaMotionRL: BMI160 accelerometer and gyroscope, BMM150 magnetometer.

    >>> seq = connect_sequence("NDoF")          # what a live feed writes on connect
    >>> seq[0].hex()                            # first: stop sensor fusion
    '190100'
    >>> parse_quaternion(encode_quaternion(1.0, 0.0, 0.0, 0.0))
    (1.0, 0.0, 0.0, 0.0)
"""

from __future__ import annotations

import math
import struct

# --- GATT ------------------------------------------------------------------
METAWEAR_SERVICE_UUID = "326a9000-85cb-9195-d9dd-464cfbbae75a"
COMMAND_CHAR_UUID = "326a9001-85cb-9195-d9dd-464cfbbae75a"
NOTIFY_CHAR_UUID = "326a9006-85cb-9195-d9dd-464cfbbae75a"

# --- module ids (metawear/core/module.h) ------------------------------------
ACCELEROMETER_MODULE = 0x03
SETTINGS_MODULE = 0x11
GYRO_MODULE = 0x13
MAGNETOMETER_MODULE = 0x15
SENSOR_FUSION_MODULE = 0x19

# --- sensor fusion registers (sensor_fusion_register.h) ----------------------
FUSION_ENABLE_REGISTER = 0x01
FUSION_MODE_REGISTER = 0x02
FUSION_OUTPUT_ENABLE_REGISTER = 0x03
QUATERNION_REGISTER = 0x07
# Bit of MBL_MW_SENSOR_FUSION_DATA_QUATERNION in the output-enable mask.
QUATERNION_OUTPUT_BIT = 1 << 3
# The SDK clears every output with this mask on stop.
ALL_OUTPUTS_MASK = 0x7F

# --- settings register (settings_register.h) ---------------------------------
CONNECTION_PARAMS_REGISTER = 0x09
CONN_INTERVAL_STEP_MS = 1.25  # BLE connection interval unit
SUPERVISION_TIMEOUT_STEP_MS = 10.0

# --- BMI160 / BMM150 registers shared by acc, gyro and mag -------------------
POWER_REGISTER = 0x01  # start (1) / stop (0)
INTERRUPT_ENABLE_REGISTER = 0x02  # (enable mask, disable mask)
CONFIG_REGISTER = 0x03  # acc/gyro: (odr | bandwidth, range); mag: data rate
MAG_REPETITIONS_REGISTER = 0x04

# Sensor fusion modes (MblMwSensorFusionMode); the rig names them "NDoF" / "IMUPlus".
FUSION_MODES = {"NDoF": 1, "IMUPlus": 2}
# Ranges in MblMwSensorFusionAccRange / MblMwSensorFusionGyroRange order.
FUSION_ACC_RANGES_G = (2.0, 4.0, 8.0, 16.0)
FUSION_GYRO_RANGES_DPS = (2000.0, 1000.0, 500.0, 250.0)
# The SDK's initial fusion state (init_sensor_fusion_module): 16 g, 2000 deg/s.
DEFAULT_ACC_RANGE_G = 16.0
DEFAULT_GYRO_RANGE_DPS = 2000.0

# BMI160 range register values for 2/4/8/16 g and 2000/1000/500/250 deg/s.
_BMI160_ACC_RANGE_BITS = (0b0011, 0b0101, 0b1000, 0b1100)
_BMI160_GYRO_RANGE_BITS = (0b000, 0b001, 0b010, 0b011)
# 100 Hz output data rate (0x08) with the "normal" filter bandwidth (0x20), as the
# SDK writes for NDoF and IMUPlus.
_BMI160_100HZ_NORMAL = 0x28
# BMM150 settings the SDK writes for NDoF: 9 xy / 15 z repetitions at 25 Hz.
_BMM150_XY_REPS = 9
_BMM150_Z_REPS = 15
_BMM150_ODR_25HZ = 6

# 7.5 ms is the shortest interval BLE allows; the SDK examples use 7.5/7.5/0/6000.
FAST_CONNECTION_INTERVAL_MS = 7.5
DEFAULT_SUPERVISION_TIMEOUT_MS = 6000.0

_QUATERNION = struct.Struct("<4f")
QUATERNION_NOTIFICATION_LEN = 2 + _QUATERNION.size


class MetaWearError(ValueError):
    """Bytes or settings that are not what MetaWear expects; the message says what differed."""


def _cmd(*values: int) -> bytes:
    return bytes(values)


def _fusion_mode_id(mode: str) -> int:
    try:
        return FUSION_MODES[mode]
    except KeyError:
        allowed = ", ".join(repr(m) for m in FUSION_MODES)
        raise MetaWearError(f"fusion mode {mode!r}: expected one of {allowed}") from None


def _range_index(value: float, table: tuple[float, ...], what: str) -> int:
    for i, v in enumerate(table):
        if value == v:
            return i
    allowed = ", ".join(f"{v:g}" for v in table)
    raise MetaWearError(f"{what} {value!r}: expected one of {allowed}")


# --- commands ----------------------------------------------------------------


def stop_sequence() -> list[bytes]:
    """Stop fusion, clear its outputs, stop and disable accelerometer, gyro and magnetometer.

    These are the bytes of ``mbl_mw_sensor_fusion_stop`` in NDoF mode, the
    superset of every mode's stop: on connect the host cannot know what the
    sensor was left running, so it always stops all three sensors.
    """
    return [
        _cmd(SENSOR_FUSION_MODULE, FUSION_ENABLE_REGISTER, 0x00),
        _cmd(SENSOR_FUSION_MODULE, FUSION_OUTPUT_ENABLE_REGISTER, 0x00, ALL_OUTPUTS_MASK),
        _cmd(ACCELEROMETER_MODULE, POWER_REGISTER, 0x00),
        _cmd(GYRO_MODULE, POWER_REGISTER, 0x00),
        _cmd(MAGNETOMETER_MODULE, POWER_REGISTER, 0x00),
        _cmd(ACCELEROMETER_MODULE, INTERRUPT_ENABLE_REGISTER, 0x00, 0x01),
        _cmd(GYRO_MODULE, INTERRUPT_ENABLE_REGISTER, 0x00, 0x01),
        _cmd(MAGNETOMETER_MODULE, INTERRUPT_ENABLE_REGISTER, 0x00, 0x01),
    ]


def connection_parameters_command(
    min_interval_ms: float = FAST_CONNECTION_INTERVAL_MS,
    max_interval_ms: float = FAST_CONNECTION_INTERVAL_MS,
    latency: int = 0,
    timeout_ms: float = DEFAULT_SUPERVISION_TIMEOUT_MS,
) -> bytes:
    """``mbl_mw_settings_set_connection_parameters``: ask the sensor for a connection interval.

    Intervals are sent in 1.25 ms units and the supervision timeout in 10 ms
    units, truncated as the SDK does. BLE allows 7.5 ms to 4 s intervals.
    """
    if not 7.5 <= min_interval_ms <= max_interval_ms <= 4000.0:
        raise MetaWearError(
            f"connection interval {min_interval_ms!r}..{max_interval_ms!r} ms: expected "
            "7.5 <= min <= max <= 4000"
        )
    if not 0 <= latency <= 499:
        raise MetaWearError(f"connection latency {latency!r}: expected 0 to 499 intervals")
    if not 100.0 <= timeout_ms <= 32000.0:
        raise MetaWearError(f"supervision timeout {timeout_ms!r} ms: expected 100 to 32000")
    return struct.pack(
        "<BB4H",
        SETTINGS_MODULE,
        CONNECTION_PARAMS_REGISTER,
        int(min_interval_ms / CONN_INTERVAL_STEP_MS),
        int(max_interval_ms / CONN_INTERVAL_STEP_MS),
        latency,
        int(timeout_ms / SUPERVISION_TIMEOUT_STEP_MS),
    )


def configure_sequence(
    mode: str,
    acc_range_g: float = DEFAULT_ACC_RANGE_G,
    gyro_range_dps: float = DEFAULT_GYRO_RANGE_DPS,
) -> list[bytes]:
    """``mbl_mw_sensor_fusion_write_config``: fusion mode and ranges, then the sensors' configs.

    The fusion config byte packs the accelerometer range in the low nibble and
    the gyro range plus one in the high nibble (the firmware's gyro range 0 is
    unsupported). The SDK then configures the accelerometer and gyro at 100 Hz
    and, for NDoF, the magnetometer at 25 Hz. Newer magnetometer firmware makes
    the SDK stop the magnetometer first; the stop sequence has already done so.
    """
    mode_id = _fusion_mode_id(mode)
    acc = _range_index(acc_range_g, FUSION_ACC_RANGES_G, "fusion accelerometer range (g)")
    gyro = _range_index(gyro_range_dps, FUSION_GYRO_RANGES_DPS, "fusion gyro range (deg/s)")
    seq = [
        _cmd(SENSOR_FUSION_MODULE, FUSION_MODE_REGISTER, mode_id, ((gyro + 1) << 4) | acc),
        _cmd(
            ACCELEROMETER_MODULE, CONFIG_REGISTER, _BMI160_100HZ_NORMAL, _BMI160_ACC_RANGE_BITS[acc]
        ),
        _cmd(GYRO_MODULE, CONFIG_REGISTER, _BMI160_100HZ_NORMAL, _BMI160_GYRO_RANGE_BITS[gyro]),
    ]
    if mode == "NDoF":
        seq += [
            _cmd(
                MAGNETOMETER_MODULE,
                MAG_REPETITIONS_REGISTER,
                (_BMM150_XY_REPS - 1) // 2,
                _BMM150_Z_REPS - 1,
            ),
            _cmd(MAGNETOMETER_MODULE, CONFIG_REGISTER, _BMM150_ODR_25HZ),
        ]
    return seq


def subscribe_quaternion() -> bytes:
    """``mbl_mw_datasignal_subscribe`` on the quaternion signal: ask for its notifications."""
    return _cmd(SENSOR_FUSION_MODULE, QUATERNION_REGISTER, 0x01)


def unsubscribe_quaternion() -> bytes:
    """``mbl_mw_datasignal_unsubscribe`` on the quaternion signal."""
    return _cmd(SENSOR_FUSION_MODULE, QUATERNION_REGISTER, 0x00)


def start_sequence(mode: str) -> list[bytes]:
    """``mbl_mw_sensor_fusion_start`` with only the quaternion output enabled.

    Enable sampling on, then start, the sensors the mode uses; enable the
    quaternion output; start the fusion engine.
    """
    _fusion_mode_id(mode)
    sensors = [ACCELEROMETER_MODULE, GYRO_MODULE]
    if mode == "NDoF":
        sensors.append(MAGNETOMETER_MODULE)
    seq = [_cmd(m, INTERRUPT_ENABLE_REGISTER, 0x01, 0x00) for m in sensors]
    seq += [_cmd(m, POWER_REGISTER, 0x01) for m in sensors]
    seq += [
        _cmd(SENSOR_FUSION_MODULE, FUSION_OUTPUT_ENABLE_REGISTER, QUATERNION_OUTPUT_BIT, 0x00),
        _cmd(SENSOR_FUSION_MODULE, FUSION_ENABLE_REGISTER, 0x01),
    ]
    return seq


def connect_sequence(
    mode: str,
    acc_range_g: float = DEFAULT_ACC_RANGE_G,
    gyro_range_dps: float = DEFAULT_GYRO_RANGE_DPS,
) -> list[bytes]:
    """Everything written after each (re)connect, in order.

    Full stop; the 7.5 ms connection interval request; fusion and sensor
    configuration; subscribe to quaternions; start. Subscribing before the
    start is the SDK's own order (subscribe, then ``mbl_mw_sensor_fusion_start``),
    so the first quaternion is not lost.
    """
    return [
        *stop_sequence(),
        connection_parameters_command(),
        *configure_sequence(mode, acc_range_g, gyro_range_dps),
        subscribe_quaternion(),
        *start_sequence(mode),
    ]


def close_sequence() -> list[bytes]:
    """Written before a deliberate disconnect: the full stop, then drop the subscription."""
    return [*stop_sequence(), unsubscribe_quaternion()]


# --- LED (peripheral/led.h, peripheral/cpp/led.cpp) -----------------------------

LED_MODULE = 0x02  # MBL_MW_MODULE_LED
LED_PLAY_REGISTER = 0x01
LED_STOP_REGISTER = 0x02
LED_CONFIG_REGISTER = 0x03
LED_COLORS = {"green": 0, "red": 1, "blue": 2}  # MblMwLedColor
# MblMwLedPattern's 13 bytes as mbl_mw_led_write_pattern copies them: high and low
# intensity, rise, high, fall, pulse duration and delay (ms), repeat count.
_LED_PATTERN = struct.Struct("<BBHHHHHB")


def led_blink_sequence(color: str = "blue", repeat: int = 10) -> list[bytes]:
    """Clear the LED, then the SDK's BLINK preset (full intensity 50 ms in every 500 ms)
    ``repeat`` times in ``color``, played at once: how a person finds one sensor."""
    if color not in LED_COLORS:
        raise MetaWearError(f"LED colour {color!r}: expected one of {', '.join(LED_COLORS)}")
    if not 1 <= repeat <= 254:  # 255 is MBL_MW_LED_REPEAT_INDEFINITELY: never asked for
        raise MetaWearError(f"LED repeat {repeat}: expected 1..254")
    pattern = _LED_PATTERN.pack(31, 0, 0, 50, 0, 500, 0, repeat)
    return [
        led_off_command(),
        _cmd(LED_MODULE, LED_CONFIG_REGISTER, LED_COLORS[color], 2) + pattern,
        _cmd(LED_MODULE, LED_PLAY_REGISTER, 1),
    ]


def led_off_command() -> bytes:
    """mbl_mw_led_stop_and_clear: the LED dark and its patterns forgotten."""
    return _cmd(LED_MODULE, LED_STOP_REGISTER, 1)


# --- notifications -------------------------------------------------------------


def is_quaternion_notification(data: bytes) -> bool:
    """True if ``data`` carries the sensor-fusion quaternion header (any length)."""
    return len(data) >= 2 and data[0] == SENSOR_FUSION_MODULE and data[1] == QUATERNION_REGISTER


def parse_quaternion(data: bytes) -> tuple[float, float, float, float]:
    """Decode a sensor-fusion quaternion notification into (w, x, y, z).

    The notification is ``19 07`` followed by w, x, y, z as little-endian float32;
    one that is not a rotation (non-finite, or far from unit length) is refused.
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
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(norm) or norm < 0.5:  # NaN, inf, zeros: a corrupted sample
        raise MetaWearError(f"quaternion ({w}, {x}, {y}, {z}): not a rotation")
    return (w, x, y, z)


def encode_quaternion(w: float, x: float, y: float, z: float) -> bytes:
    """The notification a MetaMotionRL sends for quaternion (w, x, y, z); for simulators."""
    if not all(math.isfinite(v) for v in (w, x, y, z)):
        raise MetaWearError(f"quaternion ({w}, {x}, {y}, {z}): components must be finite")
    return bytes((SENSOR_FUSION_MODULE, QUATERNION_REGISTER)) + _QUATERNION.pack(w, x, y, z)
