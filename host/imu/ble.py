"""Live MetaMotionRL quaternions over Bluetooth LE (``--imu metawear:MAC1,MAC2``).

One :class:`MetaWearFeed` per sensor owns a BLE link, run by ``bleak`` on an
asyncio loop in a background thread. On every connect it writes the full
command sequence of :func:`host.imu.metawear.connect_sequence` (stop
everything, request a 7.5 ms connection interval, configure sensor fusion,
subscribe, start), timestamps each quaternion with the host's monotonic clock
on arrival, and reconnects with backoff when the stream stalls for longer than
the rig's ``[imu] stall_timeout_s``. Nothing raises out of the thread: errors
are recorded and shown in :attr:`MetaWearFeed.status`. :func:`open_metawear_source`
pairs two feeds into an :class:`~host.imu.source.AngleSource`. Two things are
refused at once instead of retried until a timeout: a placeholder address (the
paper rig ships ``00:00:00:00:00:01/02``; ``softwear scan`` finds the real
ones) and a machine without usable Bluetooth (:func:`bluetooth_unavailable`).

    src = open_metawear_source("C4:7A:61:0D:7E:01,D2:11:9A:5B:33:02", rig)
    src.start()                      # connects both, waits for data, calibrates
    sample = src.read()
    src.close()                      # stop sequence, then disconnect

``bleak`` is an optional dependency (``pip install -e .[ble]``); it is imported
only when a feed is started without an injected client factory.
"""

from __future__ import annotations

import asyncio
import math
import re
import threading
import time
from collections import deque
from collections.abc import Awaitable, Callable
from typing import Any, Protocol

from host.errors import UserError
from host.imu import metawear
from host.imu.paired import PairedQuaternionSource
from host.imu.source import AngleSample, QuaternionSample
from host.rig import Rig


class BleClient(Protocol):
    """The part of ``bleak.BleakClient`` a feed uses."""

    async def connect(self) -> Any: ...

    async def disconnect(self) -> Any: ...

    async def start_notify(self, char_specifier: str, callback: Callable[..., Any]) -> None: ...

    async def write_gatt_char(
        self, char_specifier: str, data: bytes, response: bool | None = None
    ) -> None: ...


# Called as factory(address, on_disconnect); on_disconnect(client) fires on a link loss.
ClientFactory = Callable[[str, Callable[[Any], None]], BleClient]

BLE_INSTALL_HINT = "install with pip install -e .[ble]"
SCAN_HINT = (
    "run 'softwear scan' to find your sensors, then 'softwear scan --write-rig RIG "
    "--upper-arm ADDR --forearm ADDR' to store them"
)
_MAC = re.compile(r"^[0-9A-Fa-f]{2}(:[0-9A-Fa-f]{2}){5}$")
# macOS (CoreBluetooth) names peripherals by a UUID instead of a MAC address.
_UUID = re.compile(r"^[0-9A-Fa-f]{8}(-[0-9A-Fa-f]{4}){3}-[0-9A-Fa-f]{12}$")


def _bleak_factory(connect_timeout_s: float) -> ClientFactory:
    try:
        import bleak
    except ImportError:
        raise UserError(
            f"live MetaWear sensors need the bleak package: {BLE_INSTALL_HINT}"
        ) from None

    def factory(address: str, on_disconnect: Callable[[Any], None]) -> BleClient:
        client: BleClient = bleak.BleakClient(
            address, disconnected_callback=on_disconnect, timeout=connect_timeout_s
        )
        return client

    return factory


def check_address(address: str) -> str:
    """A MAC address (or a macOS peripheral UUID), upper-cased; UserError otherwise."""
    a = address.strip()
    if not (_MAC.match(a) or _UUID.match(a)):
        raise UserError(
            f"MetaWear address {address!r}: expected a MAC address like C4:7A:61:0D:7E:01 "
            "(or a peripheral UUID on macOS)"
        )
    return a.upper()


def is_placeholder(address: str) -> bool:
    """True for an address no sensor has: five zero octets (the paper rig's
    ``00:00:00:00:00:01/02``), or all ones (broadcast)."""
    octets = address.strip().upper().split(":")
    if len(octets) != 6:
        return False
    return all(o == "00" for o in octets[:5]) or all(o == "FF" for o in octets)


# BlueZ's D-Bus errors that mean the Bluetooth service itself is missing or refuses us.
_DBUS_UNAVAILABLE = {
    "org.freedesktop.DBus.Error.ServiceUnknown": (
        "bluetoothd is not running (no org.bluez on the D-Bus system bus): "
        "start it (systemctl start bluetooth)"
    ),
    "org.freedesktop.DBus.Error.NameHasNoOwner": (
        "bluetoothd is not running (no org.bluez on the D-Bus system bus): "
        "start it (systemctl start bluetooth)"
    ),
    "org.bluez.Error.NotReady": (
        "the Bluetooth adapter is not ready: switch it on (bluetoothctl power on)"
    ),
    "org.freedesktop.DBus.Error.AccessDenied": (
        "the system denied access to BlueZ (is this user allowed to use Bluetooth?)"
    ),
}
# bleak's BleakBluetoothNotAvailableReason names (bleak >= 2).
_REASONS = {
    "NO_BLUETOOTH": "no Bluetooth adapter found",
    "NO_BLE_CENTRAL_ROLE": "the Bluetooth adapter cannot scan for BLE devices (no central role)",
    "POWERED_OFF": "the Bluetooth adapter is off: switch it on (bluetoothctl power on)",
    "DENIED_BY_USER": "access to Bluetooth was denied (allow this program in the settings)",
    "DENIED_BY_SYSTEM": "the system denied access to Bluetooth",
    "DENIED_BY_UNKNOWN": "access to Bluetooth was denied",
}
# Older bleak raises a plain BleakError with one of these texts.
_TEXTS = {
    "No Bluetooth adapters found": _REASONS["NO_BLUETOOTH"],
    "No powered Bluetooth adapters found": _REASONS["POWERED_OFF"],
}


def bluetooth_unavailable(exc: BaseException) -> str | None:
    """One line saying why this machine cannot use Bluetooth LE at all, or None.

    On Linux bleak talks to BlueZ over the D-Bus system bus: no bus socket is a
    FileNotFoundError (or a refused connection), a bus without bluetoothd is
    ``ServiceUnknown``, and no adapter is ``BleakBluetoothNotAvailableError``.
    None of these gets better by retrying, so callers stop at once.
    """
    detail = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    if isinstance(exc, FileNotFoundError | ConnectionRefusedError):
        why = "no D-Bus system bus, which BlueZ needs (is dbus running on this machine?)"
        return f"Bluetooth is unavailable: {why} ({detail})"
    try:
        from bleak import exc as bleak_exc
    except ImportError:
        return None
    not_available = getattr(bleak_exc, "BleakBluetoothNotAvailableError", None)
    if not_available is not None and isinstance(exc, not_available):
        reason = getattr(getattr(exc, "reason", None), "name", "")
        why = _REASONS.get(reason, "Bluetooth is not available here")
        detail = f"{type(exc).__name__}: {exc.args[0]}"  # args are (message, reason)
        return f"Bluetooth is unavailable: {why} ({detail})"
    if isinstance(exc, bleak_exc.BleakDBusError) and exc.dbus_error in _DBUS_UNAVAILABLE:
        return f"Bluetooth is unavailable: {_DBUS_UNAVAILABLE[exc.dbus_error]} ({detail})"
    if isinstance(exc, bleak_exc.BleakError):
        for text, why in _TEXTS.items():
            if text in str(exc):
                return f"Bluetooth is unavailable: {why} ({detail})"
    return None


class _Closing(Exception):
    """Internal: close() was called while the feed was waiting."""


class MetaWearFeed:
    """Quaternions from one MetaMotionRL, kept fresh by a background BLE thread.

    ``latest()`` returns the most recent :class:`QuaternionSample` (host
    monotonic arrival time in ``t_s``) or None before the first one; after a
    stall it keeps returning the old sample with its old time, so consumers
    see it age. ``status`` is one line for a person; ``errors`` keeps the last
    few problems; ``connects`` counts completed connect sequences.
    """

    def __init__(
        self,
        mac: str,
        rig: Rig,
        client_factory: ClientFactory | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
        connect_timeout_s: float = 10.0,
        first_sample_timeout_s: float = 2.0,
        backoff_initial_s: float = 0.25,
        backoff_max_s: float = 5.0,
        acc_range_g: float = metawear.DEFAULT_ACC_RANGE_G,
        gyro_range_dps: float = metawear.DEFAULT_GYRO_RANGE_DPS,
    ) -> None:
        self.mac = check_address(mac)
        self.mode: str = rig.imu.fusion_mode
        self.stall_timeout_s = rig.imu.stall_timeout_s
        # Built now so a bad mode or range is a constructor error, not a thread error.
        self.sequence = metawear.connect_sequence(self.mode, acc_range_g, gyro_range_dps)
        self._factory = client_factory
        self._clock = clock
        self._connect_timeout_s = connect_timeout_s
        self._first_sample_timeout_s = first_sample_timeout_s
        self._backoff_initial_s = backoff_initial_s
        self._backoff_max_s = backoff_max_s

        self._lock = threading.Lock()
        self._latest: QuaternionSample | None = None
        self._status = "not started"
        self._errors: deque[str] = deque(maxlen=20)
        self.connects = 0
        # Set when this machine cannot do Bluetooth at all: the thread stops retrying.
        self.fatal: str | None = None
        self.samples = 0
        self.ignored_notifications = 0
        self.bad_notifications = 0

        self._closing = threading.Event()
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._wake: asyncio.Event | None = None
        self._session_last_arrival: float | None = None
        self._link_lost = False

    # --- public, any thread -----------------------------------------------------

    def start(self) -> None:
        """Start the background thread (returns at once); UserError if bleak is missing."""
        if self._thread is not None:
            return
        if self._factory is None:
            self._factory = _bleak_factory(self._connect_timeout_s)
        self._set_status("starting")
        self._thread = threading.Thread(target=self._run, name=f"metawear-{self.mac}", daemon=True)
        self._thread.start()

    def latest(self) -> QuaternionSample | None:
        with self._lock:
            return self._latest

    @property
    def status(self) -> str:
        with self._lock:
            return self._status

    @property
    def errors(self) -> list[str]:
        with self._lock:
            return list(self._errors)

    def wait_for_sample(self, timeout_s: float) -> bool:
        """Block until a first sample has arrived (True) or ``timeout_s`` passed (False)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.latest() is not None:
                return True
            if self._thread is not None and not self._thread.is_alive():
                return False
            time.sleep(0.01)
        return self.latest() is not None

    def close(self, timeout_s: float = 5.0) -> None:
        """Send the stop sequence, disconnect and end the thread. Safe to call twice."""
        self._closing.set()
        loop, wake = self._loop, self._wake
        if loop is not None and wake is not None:
            try:
                loop.call_soon_threadsafe(wake.set)
            except RuntimeError:  # the loop has already finished
                pass
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                self._record_error(f"close: the BLE thread did not finish within {timeout_s} s")

    # --- internals -------------------------------------------------------------------

    def _set_status(self, text: str) -> None:
        with self._lock:
            self._status = text

    def _record_error(self, text: str) -> None:
        with self._lock:
            self._errors.append(text)
            self._status = f"error: {text}"

    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:  # the thread must end quietly; the status says why
            self._record_error(f"BLE thread failed: {type(exc).__name__}: {exc}")

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._wake = asyncio.Event()
        if self._closing.is_set():
            self._wake.set()
        backoff = self._backoff_initial_s
        while not self._closing.is_set():
            streamed = await self._session()
            if self._closing.is_set() or self.fatal is not None:
                break
            if streamed:
                backoff = self._backoff_initial_s
            with self._lock:
                last = self._errors[-1] if self._errors else "link ended"
                self._status = f"reconnecting in {backoff:.2f} s ({last})"
            try:
                await self._sleep(backoff)
            except _Closing:
                break
            backoff = min(backoff * 2.0, self._backoff_max_s)
        if self.fatal is None:
            self._set_status("closed")

    async def _sleep(self, seconds: float) -> None:
        """Sleep, waking early (with _Closing) when close() is called."""
        assert self._wake is not None
        try:
            await asyncio.wait_for(self._wake.wait(), timeout=seconds)
        except TimeoutError:
            return
        raise _Closing

    async def _unless_closing(self, aw: Awaitable[Any], timeout_s: float, what: str) -> Any:
        """Await ``aw`` with a timeout, abandoning it when close() is called."""
        assert self._wake is not None
        task = asyncio.ensure_future(aw)
        waker = asyncio.ensure_future(self._wake.wait())
        try:
            done, _ = await asyncio.wait(
                {task, waker}, timeout=timeout_s, return_when=asyncio.FIRST_COMPLETED
            )
        finally:
            waker.cancel()
        if task in done:
            return task.result()
        task.cancel()
        if waker in done:
            raise _Closing
        raise TimeoutError(f"{what} took longer than {timeout_s} s")

    def _on_disconnected(self, _client: Any) -> None:
        # bleak calls this on its loop when the link drops; the watch loop reconnects.
        self._link_lost = True

    def _on_notify(self, _sender: Any, data: bytearray) -> None:
        arrival = self._clock()
        raw = bytes(data)
        if not metawear.is_quaternion_notification(raw):
            self.ignored_notifications += 1  # acks and other modules' data share the char
            return
        try:
            w, x, y, z = metawear.parse_quaternion(raw)
        except metawear.MetaWearError as exc:
            self.bad_notifications += 1
            self._record_error(str(exc))
            return
        norm = math.sqrt(w * w + x * x + y * y + z * z)  # finite, >= 0.5 (parse_quaternion)
        sample = QuaternionSample(t_s=arrival, w=w / norm, x=x / norm, y=y / norm, z=z / norm)
        with self._lock:
            first = self._session_last_arrival is None
            self._latest = sample
            self._session_last_arrival = arrival
            self.samples += 1
            if first:
                self._status = "streaming"

    async def _write_all(self, client: BleClient, commands: list[bytes]) -> None:
        for cmd in commands:
            # The SDK writes every non-macro command without response.
            await client.write_gatt_char(metawear.COMMAND_CHAR_UUID, cmd, response=False)

    async def _session(self) -> bool:
        """One connect-stream-disconnect cycle; True if any sample arrived."""
        assert self._factory is not None
        client: BleClient | None = None
        connected = False
        with self._lock:
            self._session_last_arrival = None
        self._link_lost = False
        try:
            self._set_status("connecting")
            client = self._factory(self.mac, self._on_disconnected)
            await self._unless_closing(client.connect(), self._connect_timeout_s, "connect")
            connected = True
            await client.start_notify(metawear.NOTIFY_CHAR_UUID, self._on_notify)
            self._set_status("configuring")
            await self._unless_closing(
                self._write_all(client, self.sequence), self._connect_timeout_s, "configure"
            )
            self.connects += 1
            with self._lock:  # samples may already be arriving
                if self._session_last_arrival is None:
                    self._status = "waiting for data"
            problem = await self._watch(self._clock())
            if problem is not None:
                self._record_error(problem)
        except _Closing:
            pass
        except Exception as exc:  # any BLE failure ends this session; the loop retries
            unavailable = bluetooth_unavailable(exc)
            if unavailable is not None:  # retrying cannot help: stop, saying why
                self.fatal = unavailable
                self._record_error(unavailable)
            else:
                self._record_error(
                    f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
                )
        finally:
            if client is not None:
                await self._end_session(client, connected)
        with self._lock:
            return self._session_last_arrival is not None

    async def _end_session(self, client: BleClient, connected: bool) -> None:
        if connected and self._closing.is_set() and not self._link_lost:
            try:
                await asyncio.wait_for(self._write_all(client, metawear.close_sequence()), 2.0)
            except Exception as exc:
                self._record_error(f"stop sequence on close: {type(exc).__name__}: {exc}")
        try:
            await asyncio.wait_for(client.disconnect(), 5.0)
        except Exception as exc:
            self._record_error(f"disconnect: {type(exc).__name__}: {exc}")

    async def _watch(self, t_started: float) -> str | None:
        """Return None on close, else why the stream must be restarted."""
        poll_s = max(0.005, self.stall_timeout_s / 4.0)
        while True:
            if self._closing.is_set():
                return None
            if self._link_lost:
                return "link lost"
            now = self._clock()
            with self._lock:
                last = self._session_last_arrival
            if last is None:
                if now - t_started > self._first_sample_timeout_s:
                    return f"no quaternion within {self._first_sample_timeout_s} s of starting"
            elif now - last > self.stall_timeout_s:
                return f"stream stalled: no quaternion for {now - last:.3f} s"
            try:
                await self._sleep(poll_s)
            except _Closing:
                return None


class MetaWearSource:
    """Two live feeds (upper arm, forearm) as an AngleSource, through PairedQuaternionSource."""

    def __init__(
        self,
        upper: MetaWearFeed,
        forearm: MetaWearFeed,
        rig: Rig,
        *,
        clock: Callable[[], float] = time.monotonic,
        ready_timeout_s: float = 20.0,
    ) -> None:
        self.upper = upper
        self.forearm = forearm
        self.rig = rig
        self.description = f"metawear:{upper.mac},{forearm.mac}"
        self._clock = clock
        self._ready_timeout_s = ready_timeout_s
        self._paired: PairedQuaternionSource | None = None

    @property
    def status(self) -> str:
        return f"upper arm {self.upper.status}; forearm {self.forearm.status}"

    def start(self) -> None:
        self.upper.start()
        self.forearm.start()
        deadline = time.monotonic() + self._ready_timeout_s
        for name, feed in (("upper arm", self.upper), ("forearm", self.forearm)):
            if not feed.wait_for_sample(max(0.0, deadline - time.monotonic())):
                # read before close(), after which the status says only "closed"
                why = feed.errors[-1] if feed.errors else feed.status
                self.close()
                if feed.fatal is not None:
                    raise UserError(f"MetaWear {name} sensor {feed.mac}: {feed.fatal}")
                raise UserError(
                    f"MetaWear {name} sensor {feed.mac}: no quaternion within "
                    f"{self._ready_timeout_s:g} s ({why})"
                )
        self._paired = PairedQuaternionSource(
            self.upper, self.forearm, self.rig, clock=self._clock, description=self.description
        )
        self._paired.start()

    def read(self) -> AngleSample:
        if self._paired is None:
            raise UserError(f"{self.description}: read() before start()")
        return self._paired.read()

    def close(self) -> None:
        if self._paired is not None:
            self._paired.close()
        self.upper.close()
        self.forearm.close()


def parse_macs(macs: str, rig: Rig) -> tuple[str, str]:
    """``"MAC1,MAC2"`` (upper arm first) or ``""`` for the rig's ``[imu]`` addresses."""
    text = macs.strip()
    if not text:
        parts = [rig.imu.upper_arm_mac, rig.imu.forearm_mac]
    else:
        parts = [p.strip() for p in text.split(",")]
    if len(parts) != 2:
        raise UserError(
            f"metawear:{macs}: expected two addresses, upper arm first "
            "(metawear:MAC1,MAC2), or none for the rig's [imu] upper_arm_mac/forearm_mac"
        )
    upper, forearm = check_address(parts[0]), check_address(parts[1])
    for address, key in ((upper, "upper_arm_mac"), (forearm, "forearm_mac")):
        if is_placeholder(address):
            where = f"metawear:{macs}" if text else f"{rig.path}: [imu] {key}"
            raise UserError(f"{where}: {address} is a placeholder, not a sensor; {SCAN_HINT}")
    if upper == forearm:
        raise UserError(f"metawear:{macs}: the two sensors have the same address {upper}")
    return upper, forearm


def open_metawear_source(
    macs: str,
    rig: Rig,
    client_factory: ClientFactory | None = None,
    *,
    ready_timeout_s: float = 20.0,
    **feed_options: Any,
) -> MetaWearSource:
    """Build (not start) the AngleSource for ``metawear:MAC1,MAC2``.

    ``ready_timeout_s`` bounds how long ``start()`` waits for both sensors'
    first quaternion; ``feed_options`` go to each :class:`MetaWearFeed`.
    """
    upper_mac, forearm_mac = parse_macs(macs, rig)
    upper = MetaWearFeed(upper_mac, rig, client_factory, **feed_options)
    forearm = MetaWearFeed(forearm_mac, rig, client_factory, **feed_options)
    clock = feed_options.get("clock", time.monotonic)
    return MetaWearSource(upper, forearm, rig, clock=clock, ready_timeout_s=ready_timeout_s)


__all__ = [
    "BLE_INSTALL_HINT",
    "SCAN_HINT",
    "BleClient",
    "ClientFactory",
    "MetaWearFeed",
    "MetaWearSource",
    "bluetooth_unavailable",
    "check_address",
    "is_placeholder",
    "open_metawear_source",
    "parse_macs",
]
