"""A private D-Bus system bus and a stand-in BlueZ on it, for the real bleak to scan through.

bleak's Linux backend talks to bluetoothd over the D-Bus system bus (it honours
``DBUS_SYSTEM_BUS_ADDRESS``). :func:`private_system_bus` starts a
``dbus-daemon`` of the system type on a socket of its own; :class:`FakeBlueZ`
owns ``org.bluez`` there and exports what bluetoothd would: an adapter
(``org.bluez.Adapter1``: Roles, Powered, SetDiscoveryFilter, StartDiscovery,
StopDiscovery), and on StartDiscovery one ``org.bluez.Device1`` object per
device in range, announced by ObjectManager's InterfacesAdded signal as
bluetoothd announces a new advertiser. The filters bleak set are recorded.

    with private_system_bus(tmp_path) as address, FakeBlueZ(address, devices=[...]) as bluez:
        ...  # DBUS_SYSTEM_BUS_ADDRESS=address: bleak's scanner sees bluez's devices
"""

import asyncio
import shutil
import subprocess
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dbus_fast import BusType, PropertyAccess
from dbus_fast.aio import MessageBus
from dbus_fast.service import ServiceInterface, dbus_property, method

ADAPTER_PATH = "/org/bluez/hci0"

_BUS_CONFIG = """<!DOCTYPE busconfig PUBLIC "-//freedesktop//DTD D-Bus Bus Configuration 1.0//EN"
 "http://www.freedesktop.org/standards/dbus/1.0/busconfig.dtd">
<busconfig>
  <type>system</type>
  <listen>unix:path={socket}</listen>
  <auth>EXTERNAL</auth>
  <policy context="default">
    <allow send_destination="*" eavesdrop="true"/>
    <allow eavesdrop="true"/>
    <allow own="*"/>
  </policy>
</busconfig>
"""


def have_dbus_daemon() -> bool:
    return shutil.which("dbus-daemon") is not None


@contextmanager
def private_system_bus(folder: Path) -> Iterator[str]:
    """A system-type bus with nothing on it; yields its address."""
    socket = folder / "system_bus_socket"
    conf = folder / "bus.conf"
    conf.write_text(_BUS_CONFIG.format(socket=socket), encoding="utf-8")
    proc = subprocess.Popen(
        ["dbus-daemon", f"--config-file={conf}", "--nofork", "--print-address"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        assert proc.stdout is not None
        proc.stdout.readline()  # printed once it listens
        yield f"unix:path={socket}"
    finally:
        proc.terminate()
        proc.wait(5)


@dataclass(frozen=True)
class Advertiser:
    address: str
    name: str
    uuids: list[str]
    rssi_dbm: int


# dbus_fast reads the D-Bus signatures from these annotations (hence no
# ``from __future__ import annotations`` in this file).
class _Device(ServiceInterface):  # type: ignore[misc]
    def __init__(self, adv: Advertiser) -> None:
        super().__init__("org.bluez.Device1")
        self.adv = adv

    @dbus_property(access=PropertyAccess.READ)
    def Address(self) -> "s":  # noqa: F821
        return self.adv.address

    @dbus_property(access=PropertyAccess.READ)
    def Name(self) -> "s":  # noqa: F821
        return self.adv.name

    @dbus_property(access=PropertyAccess.READ)
    def Alias(self) -> "s":  # noqa: F821
        return self.adv.name

    @dbus_property(access=PropertyAccess.READ)
    def UUIDs(self) -> "as":  # noqa: F722
        return self.adv.uuids

    @dbus_property(access=PropertyAccess.READ)
    def RSSI(self) -> "n":  # noqa: F821
        return self.adv.rssi_dbm

    @dbus_property(access=PropertyAccess.READ)
    def Adapter(self) -> "o":  # noqa: F821
        return ADAPTER_PATH

    @dbus_property(access=PropertyAccess.READ)
    def Connected(self) -> "b":  # noqa: F821
        return False

    @dbus_property(access=PropertyAccess.READ)
    def Paired(self) -> "b":  # noqa: F821
        return False


class _Adapter(ServiceInterface):  # type: ignore[misc]
    def __init__(self, owner: "FakeBlueZ") -> None:
        super().__init__("org.bluez.Adapter1")
        self.owner = owner

    @method()
    def SetDiscoveryFilter(self, filters: "a{sv}") -> None:  # noqa: F722
        self.owner.filters.append({k: v.value for k, v in filters.items()})

    @method()
    def StartDiscovery(self) -> None:
        assert self.owner.bus is not None
        for adv in self.owner.devices:
            path = f"{ADAPTER_PATH}/dev_{adv.address.replace(':', '_')}"
            self.owner.bus.export(path, _Device(adv))  # emits InterfacesAdded

    @method()
    def StopDiscovery(self) -> None:
        pass

    @dbus_property(access=PropertyAccess.READ)
    def Address(self) -> "s":  # noqa: F821
        return "00:1A:7D:DA:71:13"

    @dbus_property(access=PropertyAccess.READ)
    def Powered(self) -> "b":  # noqa: F821
        return self.owner.powered

    @dbus_property(access=PropertyAccess.READ)
    def Discovering(self) -> "b":  # noqa: F821
        return False

    @dbus_property(access=PropertyAccess.READ)
    def Roles(self) -> "as":  # noqa: F722
        return ["central", "peripheral"]


class FakeBlueZ:
    """``org.bluez`` on ``address``, on a thread of its own; ``adapter=False``: none."""

    def __init__(
        self,
        address: str,
        devices: list[Advertiser] | None = None,
        *,
        adapter: bool = True,
        powered: bool = True,
    ) -> None:
        self.address = address
        self.devices = list(devices or [])
        self.adapter = adapter
        self.powered = powered
        self.filters: list[dict[str, Any]] = []
        self.bus: MessageBus | None = None
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True)

    async def _up(self) -> None:
        self.bus = await MessageBus(bus_address=self.address, bus_type=BusType.SYSTEM).connect()
        if self.adapter:
            self.bus.export(ADAPTER_PATH, _Adapter(self))
        await self.bus.request_name("org.bluez")  # dbus_fast answers GetManagedObjects

    def __enter__(self) -> "FakeBlueZ":
        self._loop.run_until_complete(self._up())
        self._thread.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        if self.bus is not None:
            self._loop.call_soon_threadsafe(self.bus.disconnect)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(5)
