"""Find the MetaMotionRL sensors in range (``softwear scan``).

A scan listens to BLE advertisements for a few seconds, through bleak's
``BleakScanner.discover(return_adv=True, service_uuids=...)``, and keeps the
devices that advertise the MetaWear service or, in bootloader mode, the
MetaBoot firmware-update service: the two services MbientLab's own scanners
filter on (``MetaWear.SCAN_UUIDS`` in mbientlab/MetaWear-SDK-JavaScript
``lib/metawear.js``; ``MetaWearScanner.startScan`` and ``CBUUID.swift`` in
mbientlab/MetaWear-SDK-iOS-macOS-tvOS; ``has_service_uuid`` in the scanner page
of mbientlab/MetaWear-SDK-Python's docs). Each is reported with its name,
address and signal strength, strongest first.

The battery level is not in a MetaWear advertisement: the SDKs read it from
the GATT battery service (0x180F) after connecting, so a scan, which never
connects, does not show it.

    found = scan(timeout_s=5.0)            # [Found(name='MetaWear', address='C4:...', ...)]
    blink("C4:7A:61:0D:7E:01")             # its LED blinks blue for 5 s: which one is it?

Two sensors look the same in a scan; :func:`blink` connects to one and blinks
its LED (the SDK's BLINK preset), so a person can see which is which before
naming them in a rig file.

``discover`` is the seam for tests: any coroutine function taking
``(timeout_s, service_uuids)`` and returning what bleak's
``discover(return_adv=True)`` returns, a mapping of address to
``(BLEDevice, AdvertisementData)``.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import asdict, dataclass
from typing import Any, Literal

from host.errors import UserError
from host.imu import metawear
from host.imu.ble import (
    BLE_INSTALL_HINT,
    BleClient,
    ClientFactory,
    _bleak_factory,
    bluetooth_unavailable,
    check_address,
)

# The DFU service a MetaWear advertises in bootloader mode instead of its own
# (METABOOT_DFU_SERVICE_UUID in lib/metawear.js, metaWearDfuService in CBUUID.swift).
METABOOT_SERVICE_UUID = "00001530-1212-efde-1523-785feabcd123"
SCAN_SERVICE_UUIDS = (metawear.METAWEAR_SERVICE_UUID, METABOOT_SERVICE_UUID)

# bleak's RSSI for a device BlueZ remembers without having heard it now.
NO_RSSI_DBM = -127

Discover = Callable[[float, list[str]], Awaitable[Mapping[str, tuple[Any, Any]]]]


@dataclass(frozen=True)
class Found:
    """One sensor heard in a scan. ``mode`` is "metaboot" for one in its bootloader."""

    name: str
    address: str
    rssi_dbm: int
    mode: Literal["metawear", "metaboot"]

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


FOUND_KEYS = tuple(Found.__dataclass_fields__)


def bleak_discover() -> Discover:
    """bleak's scanner as a :data:`Discover`; UserError naming the extra if bleak is missing."""
    try:
        from bleak import BleakScanner
    except ImportError:
        raise UserError(f"softwear scan needs the bleak package: {BLE_INSTALL_HINT}") from None

    async def discover(timeout_s: float, service_uuids: list[str]) -> Mapping[str, Any]:
        found: Mapping[str, Any] = await BleakScanner.discover(
            timeout=timeout_s, return_adv=True, service_uuids=service_uuids
        )
        return found

    return discover


def _mode(service_uuids: list[str]) -> Literal["metawear", "metaboot"] | None:
    uuids = {u.lower() for u in service_uuids}
    if metawear.METAWEAR_SERVICE_UUID in uuids:
        return "metawear"
    if METABOOT_SERVICE_UUID in uuids:
        return "metaboot"
    return None


def scan(timeout_s: float = 5.0, discover: Discover | None = None) -> list[Found]:
    """The MetaWear sensors heard within ``timeout_s``, strongest signal first.

    The service filter is asked of the scanner and checked again here: a
    backend may report devices it had already cached, whatever they advertise;
    a device without a signal strength was remembered, not heard, and is left out.
    A machine that cannot do Bluetooth at all (no adapter, no bluetoothd, no
    D-Bus) is a UserError as soon as the scanner says so.
    """
    if not timeout_s > 0:
        raise UserError(f"scan timeout {timeout_s!r} s: must be positive")
    run = discover if discover is not None else bleak_discover()
    try:
        heard = asyncio.run(_discover(run, timeout_s))
    except UserError:
        raise
    except Exception as exc:
        why = bluetooth_unavailable(exc)
        if why is None:
            why = f"scan failed ({type(exc).__name__}: {exc})"
        raise UserError(why) from None
    found = []
    for device, adv in heard.values():
        mode = _mode(list(adv.service_uuids or ()))
        if mode is None or adv.rssi <= NO_RSSI_DBM:
            continue
        name = adv.local_name or getattr(device, "name", None) or ""
        found.append(Found(str(name), str(device.address).upper(), int(adv.rssi), mode))
    found.sort(key=lambda f: (-f.rssi_dbm, f.address))
    return found


async def _discover(run: Discover, timeout_s: float) -> Mapping[str, tuple[Any, Any]]:
    return await run(timeout_s, list(SCAN_SERVICE_UUIDS))


def table(found: list[Found]) -> str:
    """The scan as an aligned text table with the same column names as the JSON keys."""
    rows = [list(FOUND_KEYS)] + [[f.name or "-", f.address, str(f.rssi_dbm), f.mode] for f in found]
    widths = [max(len(r[i]) for r in rows) for i in range(len(FOUND_KEYS))]
    lines = []
    for r in rows:
        cells = [
            c.rjust(w) if k == 2 else c.ljust(w)
            for k, (c, w) in enumerate(zip(r, widths, strict=True))
        ]
        lines.append("  ".join(cells).rstrip())
    return "\n".join(lines)


BLINK_PERIOD_S = 0.5  # the BLINK preset's pulse duration


def blink(
    address: str,
    seconds: float = 5.0,
    factory: ClientFactory | None = None,
    *,
    connect_timeout_s: float = 10.0,
    on_connected: Callable[[], None] | None = None,
) -> None:
    """Blink the LED of the sensor at ``address`` blue for about ``seconds``, then clear it.

    Nothing else on the sensor changes. UserError, in one line, when it cannot
    be reached or the machine has no Bluetooth.
    """
    mac = check_address(address)
    repeat = max(1, min(254, round(seconds / BLINK_PERIOD_S)))
    make = factory if factory is not None else _bleak_factory(connect_timeout_s)

    async def write(client: BleClient, command: bytes) -> None:
        # The SDK writes every non-macro command without response.
        await client.write_gatt_char(metawear.COMMAND_CHAR_UUID, command, response=False)

    async def run() -> None:
        client = make(mac, lambda _client: None)
        await asyncio.wait_for(client.connect(), connect_timeout_s)
        if on_connected is not None:
            on_connected()
        try:
            for command in metawear.led_blink_sequence("blue", repeat):
                await write(client, command)
            await asyncio.sleep(repeat * BLINK_PERIOD_S)
            await write(client, metawear.led_off_command())
        finally:
            await asyncio.wait_for(client.disconnect(), 5.0)

    try:
        asyncio.run(run())
    except Exception as exc:
        why = bluetooth_unavailable(exc)
        if why is None:
            detail = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            why = (
                f"{mac}: cannot blink its LED ({detail}); is it awake, in range and not "
                "connected to another program?"
            )
        raise UserError(why) from None


__all__ = [
    "BLINK_PERIOD_S",
    "FOUND_KEYS",
    "METABOOT_SERVICE_UUID",
    "SCAN_SERVICE_UUIDS",
    "Discover",
    "Found",
    "bleak_discover",
    "blink",
    "scan",
    "table",
]
