"""MetaWear command and notification bytes against the vectors in MbientLab's C++ SDK tests.

Every expected vector below is copied from ``mbientlab/MetaWear-SDK-Cpp``; the
file and test are named next to it.
"""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from host.imu import metawear as mw

# test/test_sensor_fusion.py, TestSensorFusion.test_sensor_control, base 'ndof':
# mbl_mw_sensor_fusion_start then _stop; entry 6 is the output-enable command whose
# mask byte the test ORs with (1 << source); QUATERNION is source 3 -> 0x08.
SDK_NDOF_START_STOP = [
    [0x03, 0x02, 0x01, 0x00],
    [0x13, 0x02, 0x01, 0x00],
    [0x15, 0x02, 0x01, 0x00],
    [0x03, 0x01, 0x01],
    [0x13, 0x01, 0x01],
    [0x15, 0x01, 0x01],
    [0x19, 0x03, 0x00 | (1 << 3), 0x00],
    [0x19, 0x01, 0x01],
    [0x19, 0x01, 0x00],
    [0x19, 0x03, 0x00, 0x7F],
    [0x03, 0x01, 0x00],
    [0x13, 0x01, 0x00],
    [0x15, 0x01, 0x00],
    [0x03, 0x02, 0x00, 0x01],
    [0x13, 0x02, 0x00, 0x01],
    [0x15, 0x02, 0x00, 0x01],
]
# Same test, base 'imu_plus' (entry 4 takes the quaternion bit).
SDK_IMUPLUS_START = [
    [0x03, 0x02, 0x01, 0x00],
    [0x13, 0x02, 0x01, 0x00],
    [0x03, 0x01, 0x01],
    [0x13, 0x01, 0x01],
    [0x19, 0x03, 0x00 | (1 << 3), 0x00],
    [0x19, 0x01, 0x01],
]

# test/test_sensor_fusion_config.py, TestSensorFusionConfig: config_masks[gyro][acc],
# bmi160_acc_range_bitmask, bmi160_rot_range_bitmask, and the expected lists of
# test_configure_ndof / test_configure_imu_plus (SensorFusionMode NDOF = 1, IMU_PLUS = 2).
SDK_CONFIG_MASKS = [
    [0x10, 0x11, 0x12, 0x13],
    [0x20, 0x21, 0x22, 0x23],
    [0x30, 0x31, 0x32, 0x33],
    [0x40, 0x41, 0x42, 0x43],
]
SDK_BMI160_ACC_RANGE = [0b0011, 0b0101, 0b1000, 0b1100]
SDK_BMI160_ROT_RANGE = [0b000, 0b001, 0b010, 0b011, 0b100]
ACC_G = [2.0, 4.0, 8.0, 16.0]  # SensorFusionAccRange _2G.._16G
GYRO_DPS = [2000.0, 1000.0, 500.0, 250.0]  # SensorFusionGyroRange _2000DPS.._250DPS


def _lists(seq: list[bytes]) -> list[list[int]]:
    return [list(b) for b in seq]


def test_gatt_uuids_are_the_metawear_ones() -> None:
    # src/metawear/core/cpp/metawearboard.cpp: METAWEAR_SERVICE_NOTIFY_CHAR =
    # {0x326a900085cb9195, 0xd9dd464cfbbae75a, 0x326a900685cb9195, 0xd9dd464cfbbae75a} and
    # METAWEAR_COMMAND_CHAR = {same service, 0x326a900185cb9195, 0xd9dd464cfbbae75a}
    assert mw.METAWEAR_SERVICE_UUID == "326a9000-85cb-9195-d9dd-464cfbbae75a"
    assert mw.COMMAND_CHAR_UUID == "326a9001-85cb-9195-d9dd-464cfbbae75a"
    assert mw.NOTIFY_CHAR_UUID == "326a9006-85cb-9195-d9dd-464cfbbae75a"


def test_ndof_start_and_stop_match_sdk() -> None:
    assert _lists(mw.start_sequence("NDoF")) == SDK_NDOF_START_STOP[:8]
    assert _lists(mw.stop_sequence()) == SDK_NDOF_START_STOP[8:]


def test_imuplus_start_matches_sdk() -> None:
    assert _lists(mw.start_sequence("IMUPlus")) == SDK_IMUPLUS_START


@pytest.mark.parametrize("acc", range(4))
@pytest.mark.parametrize("gyro", range(4))
def test_configure_ndof_matches_sdk(acc: int, gyro: int) -> None:
    expected = [
        [0x19, 0x02, 1, SDK_CONFIG_MASKS[gyro][acc]],
        [0x03, 0x03, 0x28, SDK_BMI160_ACC_RANGE[acc]],
        [0x13, 0x03, 0x28, SDK_BMI160_ROT_RANGE[gyro]],
        [0x15, 0x04, 0x04, 0x0E],
        [0x15, 0x03, 0x6],
    ]
    assert _lists(mw.configure_sequence("NDoF", ACC_G[acc], GYRO_DPS[gyro])) == expected


@pytest.mark.parametrize("acc", range(4))
@pytest.mark.parametrize("gyro", range(4))
def test_configure_imuplus_matches_sdk(acc: int, gyro: int) -> None:
    expected = [
        [0x19, 0x02, 2, SDK_CONFIG_MASKS[gyro][acc]],
        [0x03, 0x03, 0x28, SDK_BMI160_ACC_RANGE[acc]],
        [0x13, 0x03, 0x28, SDK_BMI160_ROT_RANGE[gyro]],
    ]
    assert _lists(mw.configure_sequence("IMUPlus", ACC_G[acc], GYRO_DPS[gyro])) == expected


def test_connection_parameters_match_sdk() -> None:
    # test/test_settings.py, TestSettings.test_set_conn_params: (750.0, 1000.0, 128, 16384)
    expected = [0x11, 0x09, 0x58, 0x02, 0x20, 0x03, 0x80, 0x00, 0x66, 0x06]
    assert list(mw.connection_parameters_command(750.0, 1000.0, 128, 16384)) == expected


def test_fast_connection_interval_bytes() -> None:
    # settings.cpp: intervals in 1.25 ms units, timeout in 10 ms units, little-endian u16:
    # 7.5 ms -> 6, 6000 ms -> 600 (0x0258).
    cmd = mw.connection_parameters_command()
    assert list(cmd) == [0x11, 0x09, 0x06, 0x00, 0x06, 0x00, 0x00, 0x00, 0x58, 0x02]


def test_quaternion_subscribe_follows_sdk_pattern() -> None:
    # src/metawear/core/cpp/datasignal.cpp, MblMwDataSignal::subscribe sends
    # {module_id, register_id, 1}; test/test_accelerometer_bmi160.py,
    # test_subscribe_acceleration_data expects [0x03, 0x04, 0x01].
    assert list(mw.subscribe_quaternion()) == [0x19, 0x07, 0x01]
    assert list(mw.unsubscribe_quaternion()) == [0x19, 0x07, 0x00]


def test_connect_sequence_order() -> None:
    seq = mw.connect_sequence("NDoF")
    n_stop = len(mw.stop_sequence())
    assert seq[:n_stop] == mw.stop_sequence()
    assert seq[n_stop] == mw.connection_parameters_command()
    n_cfg = len(mw.configure_sequence("NDoF"))
    assert seq[n_stop + 1 : n_stop + 1 + n_cfg] == mw.configure_sequence("NDoF")
    assert seq[n_stop + 1 + n_cfg] == mw.subscribe_quaternion()
    assert seq[n_stop + 2 + n_cfg :] == mw.start_sequence("NDoF")
    assert seq[-1] == bytes([0x19, 0x01, 0x01])  # fusion engine starts last
    assert mw.close_sequence()[: len(mw.stop_sequence())] == mw.stop_sequence()


def test_parse_quaternion_sdk_vector() -> None:
    # test/test_sensor_fusion.py, test_received_data 'quaternion':
    # Quaternion(w=0.940, x=-0.050, y=-0.154, z=-0.301) (the SDK compares to 3 decimals)
    data = b"\x19\x07\x1b\x9b\x70\x3f\x8c\x5e\x4d\xbd\x07\x7f\x1d\xbe\x78\x02\x9a\xbe"
    w, x, y, z = mw.parse_quaternion(data)
    assert (round(w, 3), round(x, 3), round(y, 3), round(z, 3)) == (0.940, -0.050, -0.154, -0.301)
    assert mw.is_quaternion_notification(data)


def test_parse_rejects_other_signals() -> None:
    # test/test_sensor_fusion.py, test_received_data 'euler angle': same length, register 0x08
    euler = b"\x19\x08\xb1\xf9\xc5\x41\x44\xb9\xf1\xc2\x1a\x2f\x04\xc2\xb1\xf9\xc5\x41"
    with pytest.raises(mw.MetaWearError, match="module/register 19 07, got 19 08"):
        mw.parse_quaternion(euler)
    assert not mw.is_quaternion_notification(euler)
    # 'gravity' (14 bytes)
    gravity = b"\x19\x09\xee\x20\xd3\x3e\xb2\x93\x01\x41\x04\x59\xb0\xc0"
    with pytest.raises(mw.MetaWearError, match="expected 18 bytes, got 14"):
        mw.parse_quaternion(gravity)
    with pytest.raises(ValueError):
        mw.parse_quaternion(b"")


@given(st.tuples(*[st.floats(-1.0, 1.0, width=32)] * 4))
def test_encode_parse_round_trip(q: tuple[float, float, float, float]) -> None:
    assert mw.encode_quaternion(*q)[2:] == struct.pack("<4f", *q)
    if sum(v * v for v in q) >= 0.25:
        assert mw.parse_quaternion(mw.encode_quaternion(*q)) == q
    else:  # far from a rotation: a corrupted sample
        with pytest.raises(mw.MetaWearError, match="not a rotation"):
            mw.parse_quaternion(mw.encode_quaternion(*q))


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_a_non_finite_quaternion_is_refused(bad: float) -> None:
    data = bytes((0x19, 0x07)) + struct.pack("<4f", bad, 0.0, 0.0, 0.0)
    with pytest.raises(mw.MetaWearError, match="not a rotation"):
        mw.parse_quaternion(data)


def test_bad_settings_name_the_value() -> None:
    with pytest.raises(mw.MetaWearError, match="'Compass'"):
        mw.connect_sequence("Compass")
    with pytest.raises(mw.MetaWearError, match="range \\(g\\) 3.0"):
        mw.configure_sequence("NDoF", acc_range_g=3.0)
    with pytest.raises(mw.MetaWearError, match="7.5"):
        mw.connection_parameters_command(5.0, 5.0)
    with pytest.raises(mw.MetaWearError, match="finite"):
        mw.encode_quaternion(math.nan, 0.0, 0.0, 0.0)
