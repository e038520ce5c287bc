"""The host side of ``--imu sim:<address>``: joint angles from the simulated IMU server.

A background thread reads the :mod:`host.sim.imu_server` stream, parses each
notification with :func:`host.imu.metawear.parse_quaternion` (the parser used
for the real sensors), timestamps it with the host's monotonic clock on
arrival and keeps the newest sample per sensor; a
:class:`~host.imu.paired.PairedQuaternionSource` turns the pair into angles.

    src = open_sim_source("127.0.0.1:40123", rig)
    src.start()                  # connects (UserError if refused), calibrates
    sample = src.read()
    src.close()

For lockstep runs (no sockets, simulated time) :class:`LockstepImus` feeds the
same parser and pairing from :class:`host.sim.imu.SimulatedImus` directly.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable

from host.errors import UserError
from host.imu.metawear import parse_quaternion
from host.imu.paired import PairedQuaternionSource
from host.imu.source import AngleSample, QuaternionSample
from host.rig import Rig
from host.sim.imu import SENSOR_NAMES, SimulatedImus
from host.sim.imu_server import RecordDecoder

_CONNECT_TIMEOUT_S = 2.0


class NotificationFeed:
    """The newest quaternion of one sensor, from raw MetaWear notifications."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._latest: QuaternionSample | None = None
        self.count = 0
        self.bad = 0
        self.last_error: str | None = None

    def push(self, notification: bytes, t_s: float) -> None:
        """Parse a notification received at host time ``t_s``; bad ones are counted, not raised."""
        try:
            w, x, y, z = parse_quaternion(notification)
        except ValueError as exc:
            self.bad += 1
            self.last_error = str(exc)
            return
        self._latest = QuaternionSample(t_s=t_s, w=w, x=x, y=y, z=z)
        self.count += 1

    def latest(self) -> QuaternionSample | None:
        return self._latest


def parse_address(address: str) -> tuple[str, int]:
    """``HOST:PORT`` -> (host, port); UserError naming the address otherwise."""
    host, sep, port_text = address.rpartition(":")
    if not sep or not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise UserError(f"--imu sim:{address}: expected sim:HOST:PORT, e.g. sim:127.0.0.1:40123")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]  # an IPv6 literal: sim:[::1]:40123
    return host, int(port_text)


class SimImuClient:
    """TCP client thread for the IMU server's framing, filling one feed per sensor."""

    def __init__(self, address: str, clock: Callable[[], float] = time.monotonic) -> None:
        self.address = address
        self._host, self._port = parse_address(address)
        self._clock = clock
        self.feeds = tuple(NotificationFeed(name) for name in SENSOR_NAMES)
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.closed_reason: str | None = None

    def connect(self) -> None:
        """Connect and start the reader; UserError with the address if that fails."""
        if self._thread is not None:
            return
        try:
            sock = socket.create_connection((self._host, self._port), timeout=_CONNECT_TIMEOUT_S)
        except OSError as exc:
            reason = exc.strerror or str(exc)
            raise UserError(
                f"simulated IMUs at {self.address}: cannot connect ({reason})"
            ) from None
        sock.settimeout(0.1)  # lets the reader notice stop() promptly
        self._sock = sock
        self._thread = threading.Thread(target=self._run, name="sim-imu-client", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        assert self._sock is not None
        decoder = RecordDecoder()
        try:
            while not self._stop.is_set():
                try:
                    data = self._sock.recv(4096)
                except TimeoutError:
                    continue
                if not data:
                    self.closed_reason = "the server closed the connection"
                    return
                now = self._clock()
                for index, notification in decoder.feed(data):
                    self.feeds[index].push(notification, now)
        except Exception as exc:  # the reader must end quietly; read() reports it
            if not self._stop.is_set():
                self.closed_reason = f"{type(exc).__name__}: {exc}"

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        if self._sock is not None:
            self._sock.close()
            self._sock = None


class SimImuSource:
    """AngleSource for ``sim:<address>``."""

    def __init__(
        self,
        address: str,
        rig: Rig,
        clock: Callable[[], float] = time.monotonic,
        calibration_pairs: int | None = None,
    ) -> None:
        self.description = f"simulated IMUs at {address}"
        self.client = SimImuClient(address, clock=clock)
        self.paired = PairedQuaternionSource(
            self.client.feeds[0],
            self.client.feeds[1],
            rig,
            clock=clock,
            description=self.description,
            calibration_pairs=calibration_pairs,
        )

    def start(self) -> None:
        self.client.connect()
        try:
            self.paired.start()
        except BaseException:
            self.client.close()
            raise

    def read(self) -> AngleSample:
        if self.client.closed_reason is not None:
            raise UserError(f"{self.description}: connection lost ({self.client.closed_reason})")
        return self.paired.read()

    def close(self) -> None:
        self.client.close()


def open_sim_source(address: str, rig: Rig) -> SimImuSource:
    """The AngleSource for ``--imu sim:<address>`` (``address`` = ``HOST:PORT``)."""
    return SimImuSource(address, rig)


class LockstepImus:
    """Simulated IMUs, parser and pairing on a simulated clock, for lockstep campaigns.

    imus = LockstepImus(rig)
    imus.advance(0.0, plant.theta_rad)      # every 10 ms of simulated time
    imus.source.start()                     # calibrates on the first pair
    sample = imus.source.read()
    """

    def __init__(
        self, rig: Rig, seed: int | None = None, calibration_pairs: int | None = None
    ) -> None:
        self.sim = SimulatedImus(rig, seed=seed)
        self.t_s = 0.0
        self.feeds = tuple(NotificationFeed(name) for name in SENSOR_NAMES)
        self.source = PairedQuaternionSource(
            self.feeds[0],
            self.feeds[1],
            rig,
            clock=lambda: self.t_s,
            description="lockstep simulated IMUs",
            sleep=lambda _s: None,
            calibration_timeout_s=0.0,
            calibration_pairs=calibration_pairs,
        )

    def advance(self, t_s: float, theta_rad: tuple[float, float]) -> None:
        """Set the simulated clock and deliver the notifications of the slot at ``t_s``."""
        self.t_s = t_s
        for index, notification in self.sim.slot(t_s, theta_rad[0], theta_rad[1]):
            self.feeds[index].push(notification, t_s)
        if not self.source.calibrated:
            self.source.poll_calibration()
