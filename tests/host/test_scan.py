"""``softwear scan`` without Bluetooth hardware.

bleak's scanner is replaced at the ``discover`` seam by a fake that answers
with bleak's own ``BLEDevice`` and ``AdvertisementData``, or raises bleak's own
exceptions. The no-Bluetooth messages are also checked against the real
bleak on this machine: no D-Bus system bus, a bus without bluetoothd, and a
BlueZ with no adapter (a private ``dbus-daemon`` and a name owner on it).
"""

from __future__ import annotations

import asyncio
import json
import sys
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import pytest

from host.cli import main
from host.errors import UserError
from host.imu import metawear as mw
from host.imu import scan as scan_module
from host.imu.ble import open_metawear_source, parse_macs
from host.imu.scan import FOUND_KEYS, METABOOT_SERVICE_UUID, scan
from host.rig import DEFAULT_RIG, load_rig
from tests.support.fake_bluez import Advertiser, FakeBlueZ, have_dbus_daemon, private_system_bus

pytestmark = pytest.mark.realtime  # against the wall clock: tests/conftest.py

bleak = pytest.importorskip("bleak")  # the optional extra; installed in the dev environment
from bleak.backends.device import BLEDevice  # noqa: E402
from bleak.backends.scanner import AdvertisementData  # noqa: E402
from bleak.exc import (  # noqa: E402
    BleakBluetoothNotAvailableError,
    BleakBluetoothNotAvailableReason,
    BleakDBusError,
    BleakError,
)

UPPER = "C4:7A:61:0D:7E:01"
FORE = "D2:11:9A:5B:33:02"
THIRD = "E8:3C:11:22:AB:03"
BOOT = "F1:00:5E:77:10:04"
HEART = "AA:BB:CC:DD:EE:05"
HEART_RATE_UUID = "0000180d-0000-1000-8000-00805f9b34fb"


def _adv(name: str | None, uuids: list[str], rssi: int) -> AdvertisementData:
    return AdvertisementData(
        local_name=name,
        manufacturer_data={},
        service_data={},
        service_uuids=uuids,
        tx_power=None,
        rssi=rssi,
        platform_data=(),
    )


def _heard(*devices: tuple[str, str | None, list[str], int]) -> dict[str, Any]:
    return {
        address: (BLEDevice(address.lower(), name, None), _adv(name, uuids, rssi))
        for address, name, uuids, rssi in devices
    }


# A MetaMotionRL advertises the service UUID in upper case on some stacks.
ROOM = _heard(
    (UPPER, "MetaWear", [mw.METAWEAR_SERVICE_UUID], -71),
    (FORE, "MetaWear", [mw.METAWEAR_SERVICE_UUID.upper()], -48),
    (THIRD, None, [mw.METAWEAR_SERVICE_UUID], -90),
    (BOOT, "MetaBoot", [METABOOT_SERVICE_UUID], -60),
    (HEART, "Polar H10", [HEART_RATE_UUID], -30),  # not a MetaWear: filtered out
    ("C0:FF:EE:00:00:06", "MetaWear", [mw.METAWEAR_SERVICE_UUID], -127),  # remembered, not heard
)


class FakeDiscover:
    """Stands in for ``BleakScanner.discover(return_adv=True, ...)``; records each call."""

    def __init__(self, heard: Mapping[str, Any] | None = None, error: BaseException | None = None):
        self.heard = dict(heard or {})
        self.error = error
        self.calls: list[tuple[float, list[str]]] = []

    async def __call__(self, timeout_s: float, service_uuids: list[str]) -> Mapping[str, Any]:
        self.calls.append((timeout_s, list(service_uuids)))
        if self.error is not None:
            raise self.error
        await asyncio.sleep(0)
        return self.heard


@pytest.fixture()
def fake(monkeypatch: pytest.MonkeyPatch) -> FakeDiscover:
    """The command line's scanner, replaced; set ``heard`` or ``error`` on it."""
    f = FakeDiscover(ROOM)
    monkeypatch.setattr(scan_module, "bleak_discover", lambda: f)
    return f


def test_filter_sort_and_the_services_asked_for() -> None:
    f = FakeDiscover(ROOM)
    found = scan(2.5, f)
    # Both services MbientLab's scanners filter on, asked of the scanner.
    assert f.calls == [
        (2.5, ["326a9000-85cb-9195-d9dd-464cfbbae75a", "00001530-1212-efde-1523-785feabcd123"])
    ]
    assert [(x.address, x.rssi_dbm, x.mode) for x in found] == [
        (FORE, -48, "metawear"),
        (BOOT, -60, "metaboot"),
        (UPPER, -71, "metawear"),
        (THIRD, -90, "metawear"),
    ]
    assert [x.name for x in found] == ["MetaWear", "MetaBoot", "MetaWear", ""]


def test_table_and_json_have_the_same_keys(
    fake: FakeDiscover, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["scan", "--timeout", "1.5"]) == 0
    out, err = capsys.readouterr()
    lines = out.splitlines()
    assert err == "which is which? 'softwear scan --blink ADDR' blinks one sensor's LED\n"
    assert lines[0].split() == list(FOUND_KEYS) == ["name", "address", "rssi_dbm", "mode"]
    assert [ln.split()[1] for ln in lines[1:]] == [FORE, BOOT, UPPER, THIRD]
    assert lines[4].split() == ["-", THIRD, "-90", "metawear"]
    assert fake.calls[0][0] == 1.5

    assert main(["scan", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [tuple(r) for r in rows] == [FOUND_KEYS] * 4
    assert rows[0] == {"name": "MetaWear", "address": FORE, "rssi_dbm": -48, "mode": "metawear"}


def test_nothing_heard_says_what_to_check(
    fake: FakeDiscover, capsys: pytest.CaptureFixture[str]
) -> None:
    fake.heard = _heard((HEART, "Polar H10", [HEART_RATE_UUID], -30))
    assert main(["scan", "--json"]) == 1
    out, err = capsys.readouterr()
    assert json.loads(out) == []
    assert "no MetaWear sensor heard in 5 s" in err and "charged and awake" in err


NOT_AVAILABLE = BleakBluetoothNotAvailableReason


@pytest.mark.parametrize(
    ("error", "message"),
    [
        (
            BleakBluetoothNotAvailableError(
                "No Bluetooth adapters found.", NOT_AVAILABLE.NO_BLUETOOTH
            ),
            "Bluetooth is unavailable: no Bluetooth adapter found "
            "(BleakBluetoothNotAvailableError: No Bluetooth adapters found.)",
        ),
        (
            BleakBluetoothNotAvailableError(
                "No powered Bluetooth adapters found. Turn on Bluetooth and try again.",
                NOT_AVAILABLE.POWERED_OFF,
            ),
            "the Bluetooth adapter is off: switch it on (bluetoothctl power on)",
        ),
        (
            BleakDBusError(
                "org.freedesktop.DBus.Error.ServiceUnknown",
                ["The name org.bluez was not provided by any .service files"],
            ),
            "bluetoothd is not running (no org.bluez on the D-Bus system bus)",
        ),
        (BleakDBusError("org.bluez.Error.NotReady", ["Resource Not Ready"]), "not ready"),
        (
            FileNotFoundError(2, "No such file or directory"),
            "no D-Bus system bus, which BlueZ needs",
        ),
        (BleakError("No Bluetooth adapters found."), "no Bluetooth adapter found"),  # bleak < 2
        (BleakError("something else"), "scan failed (BleakError: something else)"),
    ],
)
def test_no_bluetooth_is_one_line_at_once(
    fake: FakeDiscover, error: BaseException, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    fake.error = error
    t0 = time.monotonic()
    assert main(["scan", "--timeout", "30"]) == 2
    assert time.monotonic() - t0 < 1.0
    err = capsys.readouterr().err
    assert message in err
    assert err.startswith("error: ") and err.count("\n") == 1


def test_without_bleak_it_says_how_to_install(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "bleak", None)  # import bleak -> ImportError
    assert main(["scan"]) == 2
    assert capsys.readouterr().err == (
        "error: softwear scan needs the bleak package: install with pip install -e .[ble]\n"
    )


# --- the real bleak, on this machine's (missing) Bluetooth ---------------------------


def _real_scan_error(monkeypatch: pytest.MonkeyPatch, address: str) -> tuple[str, float]:
    monkeypatch.setenv("DBUS_SYSTEM_BUS_ADDRESS", address)
    t0 = time.monotonic()
    with pytest.raises(UserError) as info:
        scan(30.0)
    return str(info.value), time.monotonic() - t0


def test_real_bleak_without_a_system_bus(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    message, took = _real_scan_error(monkeypatch, f"unix:path={tmp_path / 'no-bus'}")
    assert took < 1.0
    assert message.startswith("Bluetooth is unavailable: no D-Bus system bus")
    assert "FileNotFoundError" in message


needs_dbus = pytest.mark.skipif(not have_dbus_daemon(), reason="dbus-daemon is not installed")


@pytest.fixture()
def system_bus(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    """A private D-Bus system bus with nothing on it (no bluetoothd), for bleak to use."""
    with private_system_bus(tmp_path) as address:
        monkeypatch.setenv("DBUS_SYSTEM_BUS_ADDRESS", address)
        yield address


@needs_dbus
def test_real_bleak_without_bluetoothd(monkeypatch: pytest.MonkeyPatch, system_bus: str) -> None:
    message, took = _real_scan_error(monkeypatch, system_bus)
    assert took < 1.0
    assert message.startswith("Bluetooth is unavailable: bluetoothd is not running")
    assert "org.freedesktop.DBus.Error.ServiceUnknown" in message


@needs_dbus
@pytest.mark.parametrize(
    ("adapter", "powered", "message"),
    [
        (
            False,
            True,
            "Bluetooth is unavailable: no Bluetooth adapter found "
            "(BleakBluetoothNotAvailableError: No Bluetooth adapters found.)",
        ),
        (
            True,
            False,
            "Bluetooth is unavailable: the Bluetooth adapter is off: switch it on "
            "(bluetoothctl power on) (BleakBluetoothNotAvailableError: No powered Bluetooth "
            "adapters found. Turn on Bluetooth and try again.)",
        ),
    ],
)
def test_real_bleak_with_no_usable_adapter(
    monkeypatch: pytest.MonkeyPatch, system_bus: str, adapter: bool, powered: bool, message: str
) -> None:
    with FakeBlueZ(system_bus, adapter=adapter, powered=powered):
        got, took = _real_scan_error(monkeypatch, system_bus)
    assert took < 1.0
    assert got == message


@needs_dbus
def test_real_bleak_scan_through_bluez(
    system_bus: str, rig_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """bleak's own scanner, through a BlueZ with three advertisers in range."""
    room = [
        Advertiser(UPPER, "MetaWear", [mw.METAWEAR_SERVICE_UUID], -71),
        Advertiser(FORE, "MetaWear", [mw.METAWEAR_SERVICE_UUID], -48),
        Advertiser(HEART, "Polar H10", [HEART_RATE_UUID], -30),
    ]
    with FakeBlueZ(system_bus, room) as bluez:
        rc = main(
            ["scan", "--json", "--timeout", "0.3", "--write-rig", str(rig_file)]
            + ["--upper-arm", UPPER, "--forearm", FORE]
        )
    assert rc == 0
    rows = json.loads(capsys.readouterr().out)
    assert rows == [
        {"name": "MetaWear", "address": FORE, "rssi_dbm": -48, "mode": "metawear"},
        {"name": "MetaWear", "address": UPPER, "rssi_dbm": -71, "mode": "metawear"},
    ]
    # The service filter reached BlueZ, as bleak passes service_uuids on.
    assert bluez.filters[0]["UUIDs"] == [mw.METAWEAR_SERVICE_UUID, METABOOT_SERVICE_UUID]
    rig = load_rig(rig_file)
    assert (rig.imu.upper_arm_mac, rig.imu.forearm_mac) == (UPPER, FORE)


# --- --write-rig ----------------------------------------------------------------------


@pytest.fixture()
def rig_file(tmp_path: Path) -> Path:
    p = tmp_path / "my-rig.toml"
    p.write_text(DEFAULT_RIG.read_text(encoding="utf-8"), encoding="utf-8")
    return p


def test_write_rig_stores_both_addresses_keeping_the_rest(
    fake: FakeDiscover, rig_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = rig_file.read_text().splitlines()
    argv = ["scan", "--write-rig", str(rig_file), "--upper-arm", UPPER.lower(), "--forearm", FORE]
    assert main(argv) == 0
    rig = load_rig(rig_file)
    assert (rig.imu.upper_arm_mac, rig.imu.forearm_mac) == (UPPER, FORE)
    # `metawear:` alone now takes them.
    assert parse_macs("", rig) == (UPPER, FORE)
    after = rig_file.read_text().splitlines()
    changed = [(a, b) for a, b in zip(before, after, strict=True) if a != b]
    assert changed == [
        ('upper_arm_mac = "00:00:00:00:00:01"', f'upper_arm_mac = "{UPPER}"'),
        ('forearm_mac = "00:00:00:00:00:02"', f'forearm_mac = "{FORE}"'),
    ]
    assert f"wrote [imu] upper_arm_mac = {UPPER}, forearm_mac = {FORE}" in capsys.readouterr().err
    assert [p.name for p in rig_file.parent.iterdir()] == [rig_file.name]  # no temporary left


@pytest.mark.parametrize(
    ("options", "message", "scans"),
    [
        (["--forearm", FORE], "--write-rig needs both --upper-arm ADDR and --forearm ADDR", False),
        ([], "a scan cannot tell which sensor is on which segment", False),
        (["--upper-arm", "00:00:00:00:00:01", "--forearm", FORE], "a placeholder", False),
        (["--upper-arm", FORE, "--forearm", FORE.lower()], "are the same sensor", False),
        (["--upper-arm", "C4:7A", "--forearm", FORE], "expected a MAC address", False),
        (["--upper-arm", UPPER, "--forearm", HEART], f"--forearm {HEART}: not heard", True),
        (["--upper-arm", BOOT, "--forearm", FORE], "in bootloader mode (MetaBoot)", True),
    ],
)
def test_write_rig_never_guesses(
    fake: FakeDiscover,
    rig_file: Path,
    options: list[str],
    message: str,
    scans: bool,
    capsys: pytest.CaptureFixture[str],
) -> None:
    before = rig_file.read_bytes()
    assert main(["scan", "--write-rig", str(rig_file), *options]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert rig_file.read_bytes() == before
    assert bool(fake.calls) == scans  # a wrong command line is refused before listening


def test_addresses_without_write_rig_are_refused(
    fake: FakeDiscover, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["scan", "--upper-arm", UPPER]) == 2
    assert "--upper-arm only go with --write-rig FILE" in capsys.readouterr().err
    assert not fake.calls


def test_bad_timeout(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["scan", "--timeout", "0"])
    assert "must be above 0" in capsys.readouterr().err


# --- the placeholders the paper rig ships --------------------------------------------


@pytest.mark.parametrize(
    ("imu", "where"),
    [
        ("metawear:", "paper-rig.toml: [imu] upper_arm_mac: 00:00:00:00:00:01 is a placeholder"),
        (f"metawear:{UPPER},00:00:00:00:00:02", "00:00:00:00:00:02 is a placeholder"),
        (f"metawear:FF:FF:FF:FF:FF:FF,{UPPER}", "FF:FF:FF:FF:FF:FF is a placeholder"),
    ],
)
def test_placeholder_addresses_fail_at_once(
    imu: str, where: str, capsys: pytest.CaptureFixture[str]
) -> None:
    t0 = time.monotonic()
    rc = main(["run", "--port", "/dev/no-such-port", "--target", "P5", "--imu", imu])
    took = time.monotonic() - t0
    assert rc == 2
    err = capsys.readouterr().err
    assert where in err and "run 'softwear scan'" in err and err.count("\n") == 1
    assert took < 1.0


def test_live_feed_without_bluetooth_fails_at_once() -> None:
    """A real address on a machine without Bluetooth: said at once, not after 20 s."""
    rig = load_rig()

    def factory(address: str, on_disconnect: Any) -> Any:
        raise FileNotFoundError(2, "No such file or directory")  # bleak: no system bus

    src = open_metawear_source(f"{UPPER},{FORE}", rig, client_factory=factory)
    t0 = time.monotonic()
    with pytest.raises(UserError) as info:
        src.start()
    assert time.monotonic() - t0 < 1.0
    assert str(info.value).startswith(
        f"MetaWear upper arm sensor {UPPER}: Bluetooth is unavailable: no D-Bus system bus"
    )


# --- --blink: which sensor is which ----------------------------------------------------


def test_blink_bytes_are_the_sdks_blink_preset() -> None:
    # led.cpp: mbl_mw_led_stop_and_clear = {LED (2), STOP (2), 1}; mbl_mw_led_write_pattern =
    # {LED, CONFIG (3), colour (BLUE = 2), 2} + the 13 bytes of MblMwLedPattern (led.h), here
    # MBL_MW_LED_PRESET_BLINK: intensities 31/0, rise 0, high 50, fall 0, pulse 500 ms,
    # delay 0, repeat 10 (uint16 little-endian); mbl_mw_led_play = {LED, PLAY (1), 1}.
    assert mw.led_blink_sequence("blue", 10) == [
        bytes.fromhex("020201"),
        bytes.fromhex("02030202" + "1f00" + "0000" + "3200" + "0000" + "f401" + "0000" + "0a"),
        bytes.fromhex("020101"),
    ]
    assert mw.led_blink_sequence("green", 1)[1][2] == 0
    with pytest.raises(mw.MetaWearError, match="expected 1..254"):
        mw.led_blink_sequence("blue", 255)  # would be MBL_MW_LED_REPEAT_INDEFINITELY


class FakeLedClient:
    """A sensor's GATT link as far as blinking goes; records what happened, in order."""

    def __init__(self, log: list[Any], fail: BaseException | None = None) -> None:
        self.log = log
        self.fail = fail

    async def connect(self) -> bool:
        if self.fail is not None:
            raise self.fail
        self.log.append(("connect", time.monotonic()))
        return True

    async def disconnect(self) -> bool:
        self.log.append(("disconnect", time.monotonic()))
        return True

    async def start_notify(self, char: str, callback: Any) -> None:
        raise AssertionError("blinking needs no notifications")

    async def write_gatt_char(self, char: str, data: bytes, response: bool | None = None) -> None:
        assert char == mw.COMMAND_CHAR_UUID and response is False
        self.log.append((bytes(data), time.monotonic()))


def _factory(log: list[Any], fail: BaseException | None = None) -> Any:
    def make(address: str, _on_disconnect: Any) -> FakeLedClient:
        log.append(("address", address))
        return FakeLedClient(log, fail)

    return make


def test_blink_connects_blinks_clears_and_disconnects(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import host.cli.scan as cli_scan
    from host.cli import build_parser

    monkeypatch.setattr(cli_scan, "BLINK_S", 1.0)
    log: list[Any] = []
    args = build_parser().parse_args(["scan", "--blink", UPPER.lower()])
    assert cli_scan.cmd_scan(args, client_factory=_factory(log)) == 0
    steps = [step for step, _t in log]
    assert steps == [
        "address",
        "connect",
        *mw.led_blink_sequence("blue", 2),
        mw.led_off_command(),
        "disconnect",
    ]
    assert log[0] == ("address", UPPER)
    # The LED is cleared after the pattern has played: 2 pulses of 0.5 s.
    t_play, t_off = log[4][1], log[5][1]
    assert t_off - t_play == pytest.approx(1.0, abs=0.2)
    err = capsys.readouterr().err
    assert f"{UPPER}: connected, its LED blinks blue for 1 s" in err


@pytest.mark.parametrize(
    ("fail", "message"),
    [
        (FileNotFoundError(2, "No such file or directory"), "Bluetooth is unavailable: no D-Bus"),
        (
            bleak.exc.BleakDeviceNotFoundError(
                UPPER, f"Device with address {UPPER} was not found."
            ),
            f"{UPPER}: cannot blink its LED (BleakDeviceNotFoundError: Device with address",
        ),
    ],
)
def test_blink_failures_are_one_line(
    monkeypatch: pytest.MonkeyPatch,
    fail: BaseException,
    message: str,
    capsys: pytest.CaptureFixture[str],
) -> None:
    log: list[Any] = []
    monkeypatch.setattr(scan_module, "_bleak_factory", lambda _timeout: _factory(log, fail))
    t0 = time.monotonic()
    assert main(["scan", "--blink", UPPER]) == 2
    assert time.monotonic() - t0 < 1.0
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_blink_does_not_mix_with_writing(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scan", "--blink", UPPER, "--write-rig", "x.toml", "--json"]) == 2
    assert "--blink does not scan: leave out --write-rig and --json" in capsys.readouterr().err
    assert main(["scan", "--blink", UPPER, "--forearm", FORE]) == 2
    assert "leave out --forearm" in capsys.readouterr().err
