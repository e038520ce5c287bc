"""The live MetaWear feed against a fake BLE peripheral (no BLE hardware exists on CI).

The fake stands in for ``bleak.BleakClient`` only: it records every GATT write
and, once the fusion engine has been started with the SDK's start bytes, plays
back quaternion notifications every 10 ms like a MetaMotionRL at 100 Hz.
"""

from __future__ import annotations

import asyncio
import dataclasses
import sys
import time
from collections.abc import Callable
from typing import Any

import pytest

from host.errors import UserError
from host.imu import metawear as mw
from host.imu.ble import MetaWearFeed, check_address, open_metawear_source, parse_macs
from tests.support.rigs import start_calibrated_rig

pytestmark = pytest.mark.realtime  # against the wall clock: tests/conftest.py

START_FUSION = bytes([0x19, 0x01, 0x01])
STOP_FUSION = bytes([0x19, 0x01, 0x00])
MAC = "C4:7A:61:0D:7E:01"
MAC2 = "D2:11:9A:5B:33:02"


def _quat(i: int) -> tuple[float, float, float, float]:
    # Exactly representable in float32, so the parsed values compare equal.
    return (0.5, 0.5, 0.5, 0.5) if i % 2 == 0 else (0.0, 1.0, 0.0, 0.0)


class FakeMetaWear:
    """One simulated sensor; each connect opens a new session with its own write log."""

    def __init__(
        self,
        *,
        stall_after: dict[int, int] | None = None,
        fail_connects: int = 0,
        extra_notifications: list[bytes] | None = None,
        mac: str = MAC,
        quat: Callable[[int], tuple[float, float, float, float]] | None = None,
    ) -> None:
        self.mac = mac
        self.quat = quat or _quat
        self.sessions: list[list[bytes]] = []
        self.stall_after = stall_after or {}  # session index -> samples before going silent
        self.fail_connects = fail_connects
        self.connect_attempts = 0
        self.disconnects = 0
        self.sent = 0
        self.extra = extra_notifications or []

    def factory(self, address: str, on_disconnect: Callable[[Any], None]) -> FakeClient:
        assert address == self.mac
        return FakeClient(self, on_disconnect)


class FakeClient:
    def __init__(self, board: FakeMetaWear, on_disconnect: Callable[[Any], None]) -> None:
        self.board = board
        self.on_disconnect = on_disconnect
        self.callback: Callable[[Any, bytearray], None] | None = None
        self.log: list[bytes] | None = None
        self.streamer: asyncio.Task[None] | None = None

    async def connect(self) -> bool:
        self.board.connect_attempts += 1
        if self.board.fail_connects > 0:
            self.board.fail_connects -= 1
            raise OSError("device not found")
        self.log = []
        self.board.sessions.append(self.log)
        return True

    async def disconnect(self) -> bool:
        if self.streamer is not None:
            self.streamer.cancel()
        self.board.disconnects += 1
        return True

    async def start_notify(self, char: str, callback: Callable[[Any, bytearray], None]) -> None:
        assert char == mw.NOTIFY_CHAR_UUID
        self.callback = callback

    async def write_gatt_char(self, char: str, data: bytes, response: bool | None = None) -> None:
        assert char == mw.COMMAND_CHAR_UUID
        assert response is False
        assert self.log is not None
        self.log.append(bytes(data))
        if bytes(data) == START_FUSION:
            self.streamer = asyncio.ensure_future(self._stream(len(self.board.sessions) - 1))
        elif bytes(data) == STOP_FUSION and self.streamer is not None:
            self.streamer.cancel()

    async def _stream(self, session: int) -> None:
        assert self.callback is not None
        for raw in self.board.extra:
            self.callback(None, bytearray(raw))
        limit = self.board.stall_after.get(session)
        i = 0
        while limit is None or i < limit:
            self.callback(None, bytearray(mw.encode_quaternion(*self.board.quat(self.board.sent))))
            self.board.sent += 1
            i += 1
            await asyncio.sleep(0.01)


def _wait(cond: Callable[[], bool], timeout_s: float = 3.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError("condition not reached in time")
        time.sleep(0.005)


@pytest.fixture()
def rig() -> Any:
    return start_calibrated_rig()


def test_connect_writes_sdk_sequence_and_close_sends_stop(rig: Any) -> None:
    board = FakeMetaWear()
    feed = MetaWearFeed(MAC, rig, board.factory)
    feed.start()
    try:
        _wait(lambda: feed.samples >= 5)
        assert feed.status == "streaming"
    finally:
        feed.close()
    assert len(board.sessions) == 1
    log = board.sessions[0]
    n = len(mw.connect_sequence("NDoF"))
    # Stop first, then the interval request and configuration, subscribe, start.
    assert log[:n] == mw.connect_sequence(rig.imu.fusion_mode)
    assert log[: len(mw.stop_sequence())] == mw.stop_sequence()
    assert log[n:] == mw.close_sequence()
    assert board.disconnects == 1
    assert feed.status == "closed"
    feed.close()  # twice is fine


def test_notifications_become_timestamped_samples(rig: Any) -> None:
    board = FakeMetaWear(
        extra_notifications=[
            bytes([0x19, 0x08]) + bytes(16),  # Euler angles: not ours, ignored
            bytes([0x19, 0x07, 0x00]),  # truncated quaternion: counted as bad
        ]
    )
    feed = MetaWearFeed(MAC, rig, board.factory)
    assert feed.latest() is None
    before = time.monotonic()
    feed.start()
    try:
        _wait(lambda: feed.samples >= 3)
        sample = feed.latest()
        after = time.monotonic()
    finally:
        feed.close()
    assert sample is not None
    assert before <= sample.t_s <= after
    assert (sample.w, sample.x, sample.y, sample.z) in (_quat(0), _quat(1))
    assert feed.ignored_notifications == 1
    assert feed.bad_notifications == 1
    assert any("expected 18 bytes, got 3" in e for e in feed.errors)


def test_stall_reconnects_and_resends_full_sequence(rig: Any) -> None:
    board = FakeMetaWear(stall_after={0: 5})
    feed = MetaWearFeed(MAC, rig, board.factory, backoff_initial_s=0.05)
    feed.start()
    try:
        _wait(lambda: feed.connects >= 2 and feed.samples >= 10)
        t_first_gap = time.monotonic()
    finally:
        feed.close()
    assert len(board.sessions) >= 2
    n = len(mw.connect_sequence("NDoF"))
    assert board.sessions[0] == mw.connect_sequence("NDoF")  # stalled session: no close bytes
    assert board.sessions[1][:n] == mw.connect_sequence("NDoF")
    assert any("stalled" in e for e in feed.errors)
    sample = feed.latest()
    assert sample is not None and t_first_gap - sample.t_s < 1.0


def test_connect_failures_back_off_and_never_raise(rig: Any) -> None:
    board = FakeMetaWear(fail_connects=2)
    feed = MetaWearFeed(MAC, rig, board.factory, backoff_initial_s=0.02)
    feed.start()
    try:
        _wait(lambda: feed.samples >= 1)
    finally:
        feed.close()
    assert board.connect_attempts == 3
    assert sum("device not found" in e for e in feed.errors) == 2
    assert len(board.sessions) == 1


def test_close_during_backoff_is_prompt(rig: Any) -> None:
    board = FakeMetaWear(fail_connects=1000)
    feed = MetaWearFeed(MAC, rig, board.factory, backoff_initial_s=30.0)
    feed.start()
    _wait(lambda: board.connect_attempts >= 1)
    t0 = time.monotonic()
    feed.close()
    assert time.monotonic() - t0 < 1.0
    assert feed.status == "closed"


def test_missing_bleak_is_a_user_error(rig: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "bleak", None)  # makes `import bleak` fail
    feed = MetaWearFeed(MAC, rig)
    with pytest.raises(UserError, match=r"pip install -e \.\[ble\]"):
        feed.start()


def test_addresses_are_checked(rig: Any) -> None:
    assert check_address(" c4:7a:61:0d:7e:01 ") == MAC
    assert check_address("0A1B2C3D-4E5F-6789-ABCD-EF0123456789").startswith("0A1B")
    with pytest.raises(UserError, match="'C4:7A:61'"):
        check_address("C4:7A:61")
    assert parse_macs(f"{MAC},{MAC2}", rig) == (MAC, MAC2)
    with pytest.raises(UserError, match="00:00:00:00:00:01 is a placeholder"):
        parse_macs("", rig)  # the paper rig's; a rig with real ones: tests/host/test_scan.py
    with pytest.raises(UserError, match="two addresses"):
        parse_macs(MAC, rig)
    with pytest.raises(UserError, match="same address"):
        parse_macs(f"{MAC},{MAC.lower()}", rig)
    src = open_metawear_source(f"{MAC},{MAC2}", rig, client_factory=FakeMetaWear().factory)
    assert src.description == f"metawear:{MAC},{MAC2}"


def test_two_feeds_make_an_angle_source(rig: Any) -> None:
    # A still arm: constant readings, so after calibration the angles stay at the
    # rig's calibration (start) pose and both joints are valid.
    upper = FakeMetaWear(mac=MAC, quat=lambda i: (0.5, 0.5, 0.5, 0.5))
    forearm = FakeMetaWear(mac=MAC2, quat=lambda i: (0.0, 0.6, 0.0, 0.8))

    def factory(address: str, on_disconnect: Callable[[Any], None]) -> FakeClient:
        board = upper if address == MAC else forearm
        return board.factory(address, on_disconnect)

    src = open_metawear_source(f"{MAC},{MAC2}", rig, client_factory=factory)
    src.start()
    try:
        sample = src.read()
        assert sample.valid == (True, True)
        assert sample.theta_rad == pytest.approx(rig.start_pose(), abs=1e-6)
        assert "streaming" in src.status
    finally:
        src.close()
    for board in (upper, forearm):
        assert len(board.sessions) == 1
        assert board.sessions[0][-len(mw.close_sequence()) :] == mw.close_sequence()


def test_source_start_fails_clearly_without_data(rig: Any) -> None:
    silent = FakeMetaWear(mac=MAC, stall_after={0: 0, 1: 0, 2: 0, 3: 0})
    other = FakeMetaWear(mac=MAC2)

    def factory(address: str, on_disconnect: Callable[[Any], None]) -> FakeClient:
        return (silent if address == MAC else other).factory(address, on_disconnect)

    src = open_metawear_source(
        f"{MAC},{MAC2}",
        rig,
        client_factory=factory,
        ready_timeout_s=0.5,
        first_sample_timeout_s=0.1,
    )
    with pytest.raises(UserError, match=f"upper arm sensor {MAC}: no quaternion within 0.5 s"):
        src.start()
    assert silent.connect_attempts >= 1


def test_source_start_names_the_connection_error(rig: Any) -> None:
    other = FakeMetaWear(mac=MAC2)

    def factory(address: str, on_disconnect: Callable[[Any], None]) -> FakeClient:
        if address == MAC:
            raise FileNotFoundError(2, "No such file or directory")  # no BlueZ
        return other.factory(address, on_disconnect)

    src = open_metawear_source(f"{MAC},{MAC2}", rig, client_factory=factory, ready_timeout_s=5.0)
    t0 = time.monotonic()
    with pytest.raises(UserError, match=r"Bluetooth is unavailable: .*No such file"):
        src.start()
    assert time.monotonic() - t0 < 1.0  # no retrying what cannot get better


def test_imuplus_rig_configures_without_magnetometer(rig: Any) -> None:
    imuplus = dataclasses.replace(rig, imu=dataclasses.replace(rig.imu, fusion_mode="IMUPlus"))
    board = FakeMetaWear()
    feed = MetaWearFeed(MAC, imuplus, board.factory)
    feed.start()
    try:
        _wait(lambda: feed.samples >= 1)
    finally:
        feed.close()
    log = board.sessions[0]
    assert log[: len(mw.connect_sequence("IMUPlus"))] == mw.connect_sequence("IMUPlus")
    n_stop = len(mw.stop_sequence())
    # The stop still covers the magnetometer; nothing after it touches module 0x15.
    assert any(c[0] == 0x15 for c in log[:n_stop])
    assert not any(c[0] == 0x15 for c in log[n_stop : len(mw.connect_sequence("IMUPlus"))])
    assert bytes([0x19, 0x02, 0x02, 0x13]) in log  # IMUPlus, 16 g, 2000 deg/s


def test_default_factory_builds_a_real_bleak_client(rig: Any) -> None:
    pytest.importorskip("bleak")  # the optional extra; installed in the dev environment
    from host.imu.ble import _bleak_factory

    client = _bleak_factory(10.0)(MAC, lambda _c: None)
    assert type(client).__name__ == "BleakClient"
    assert getattr(client, "address", MAC).upper() == MAC
