"""TCP server that streams the simulated IMUs' notifications, as the real sensors would over BLE.

Every 10 ms it reads the plant's true joint angles and sends each connected
client the notifications of both sensors, ``rig.sim.imu_latency_s`` after the
sample (a BLE connection event; the lockstep engine uses the same delay). Framing (one record per
notification)::

    1 byte sensor index (0 = upper arm, 1 = forearm) | 1 byte length n | n bytes notification

The host side is :mod:`host.sim.client` (``--imu sim:<address>``).

    server = ImuServer(lambda: plant.theta_rad, rig).start()
    print("IMU", server.address)          # IMU 127.0.0.1:40123
    ...
    server.stop()

For lockstep simulation without sockets use :class:`host.sim.imu.SimulatedImus`
directly (:meth:`~host.sim.imu.SimulatedImus.slot`), or :func:`slots`.
"""

from __future__ import annotations

import collections
import math
import select
import socket
import threading
import time
from collections.abc import Callable, Iterator

from host.errors import UserError
from host.rig import Rig
from host.sim.imu import SAMPLE_PERIOD_S, SENSOR_NAMES, SimulatedImus

AnglesFn = Callable[[], tuple[float, float]]

_MAX_BACKLOG_BYTES = 64 * 1024  # a client this far behind is dropped
_RESYNC_S = 0.1  # fallen this far behind schedule: skip the missed slots


def encode_record(sensor_index: int, notification: bytes) -> bytes:
    """One framed record: index, length, notification."""
    if sensor_index not in range(len(SENSOR_NAMES)):
        raise ValueError(f"sensor index {sensor_index}: expected 0 (upper arm) or 1 (forearm)")
    if not 0 < len(notification) < 256:
        raise ValueError(f"notification of {len(notification)} bytes: expected 1 to 255")
    return bytes((sensor_index, len(notification))) + notification


class RecordDecoder:
    """Splits the server's byte stream back into (sensor index, notification) records."""

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[tuple[int, bytes]]:
        """Records completed by ``data``; ValueError on a stream that is not this framing."""
        self._buf += data
        out = []
        while len(self._buf) >= 2:
            index, n = self._buf[0], self._buf[1]
            if index >= len(SENSOR_NAMES) or n == 0:
                raise ValueError(
                    f"IMU stream: bad record header {bytes(self._buf[:2]).hex(' ')} "
                    f"(expected sensor index 0/1 and a non-zero length)"
                )
            if len(self._buf) < 2 + n:
                break
            out.append((index, bytes(self._buf[2 : 2 + n])))
            del self._buf[: 2 + n]
        return out


def slots(
    imus: SimulatedImus, angles_fn: AnglesFn, t0_s: float = 0.0
) -> Iterator[tuple[float, list[tuple[int, bytes]]]]:
    """Endless (slot time, records) for lockstep runs: one slot per 10 ms of simulated time."""
    k = 0
    while True:
        t = t0_s + k * SAMPLE_PERIOD_S
        theta_s, theta_e = angles_fn()
        yield t, imus.slot(t, theta_s, theta_e)
        k += 1


class _Client:
    def __init__(self, sock: socket.socket, peer: str) -> None:
        self.sock = sock
        self.peer = peer
        self.pending = bytearray()


class ImuServer:
    """Streams both simulated sensors to any number of TCP clients from a background thread.

    The thread never raises: a failing ``angles_fn`` skips that slot (the
    client sees a stall, as it would from a real sensor) and is recorded in
    :attr:`last_error`; clients that disconnect or fall behind are dropped.
    """

    def __init__(
        self,
        plant_angles_fn: AnglesFn,
        rig: Rig,
        host: str = "127.0.0.1",
        port: int = 0,
        seed: int | None = None,
    ) -> None:
        self._angles_fn = plant_angles_fn
        self.imus = SimulatedImus(rig, seed=seed)
        self._latency_s = rig.sim.imu_latency_s
        self._due: collections.deque[tuple[float, bytes, int]] = collections.deque()
        try:
            self._listener = socket.create_server((host, port))
        except OSError as exc:
            raise UserError(f"cannot listen for IMU clients on {host}:{port}: {exc}") from None
        self._listener.setblocking(False)
        bound = self._listener.getsockname()
        self.address = f"{bound[0]}:{bound[1]}"
        self._clients: list[_Client] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.last_error: str | None = None
        self.slots_run = 0
        self.records_sent = 0

    @property
    def client_count(self) -> int:
        return len(self._clients)

    def start(self) -> ImuServer:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="imu-server", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and close every socket; safe to call twice."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        for c in self._clients:
            c.sock.close()
        self._clients = []
        self._listener.close()

    def __enter__(self) -> ImuServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- thread -------------------------------------------------------------

    def _run(self) -> None:
        t_start = time.monotonic()
        next_slot = t_start
        while not self._stop.is_set():
            try:
                self._serve_until(next_slot)
                if self._stop.is_set():
                    break
                self._sample(next_slot - t_start, next_slot + self._latency_s)
            except Exception as exc:  # the thread must outlive any one failure
                self.last_error = f"{type(exc).__name__}: {exc}"
            next_slot += SAMPLE_PERIOD_S
            now = time.monotonic()
            if now - next_slot > _RESYNC_S:
                next_slot = now

    def _serve_until(self, deadline: float) -> None:
        """Accept clients, notice hang-ups, deliver due samples and flush until ``deadline``."""
        while not self._stop.is_set():
            now = time.monotonic()
            while self._due and self._due[0][0] <= now:
                _, payload, n = self._due.popleft()
                self._publish(payload, n)
            wait = deadline - now
            if self._due:
                wait = min(wait, self._due[0][0] - now)
            if wait <= 0.0:
                if now >= deadline:
                    return
                continue
            readers = [self._listener] + [c.sock for c in self._clients]
            writers = [c.sock for c in self._clients if c.pending]
            try:
                readable, writable, _ = select.select(readers, writers, [], min(wait, 0.05))
            except (OSError, ValueError):
                return  # a socket closed under us (stop()); the next pass sees the flag
            for sock in readable:
                if sock is self._listener:
                    self._accept()
                else:
                    self._drain(sock)
            for sock in writable:
                client = self._find(sock)
                if client is not None:
                    self._flush(client)

    def _accept(self) -> None:
        try:
            sock, peer = self._listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._clients.append(_Client(sock, f"{peer[0]}:{peer[1]}"))

    def _find(self, sock: socket.socket) -> _Client | None:
        for c in self._clients:
            if c.sock is sock:
                return c
        return None

    def _drop(self, client: _Client) -> None:
        if client in self._clients:
            self._clients.remove(client)
        client.sock.close()

    def _drain(self, sock: socket.socket) -> None:
        client = self._find(sock)
        if client is None:
            return
        try:
            data = sock.recv(4096)  # clients send nothing; read only to notice a hang-up
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._drop(client)

    def _flush(self, client: _Client) -> None:
        try:
            sent = client.sock.send(client.pending)
        except BlockingIOError:
            return
        except OSError:
            self._drop(client)
            return
        del client.pending[:sent]

    def _sample(self, t_s: float, due: float) -> None:
        """Sample the arm at slot time ``t_s``; the notifications go out at ``due``."""
        try:
            theta_s, theta_e = self._angles_fn()
            theta_s, theta_e = float(theta_s), float(theta_e)
            if not (math.isfinite(theta_s) and math.isfinite(theta_e)):
                raise ValueError(f"joint angles ({theta_s}, {theta_e}) are not finite")
        except Exception as exc:
            self.last_error = f"plant angles: {type(exc).__name__}: {exc}"
            return
        records = self.imus.slot(t_s, theta_s, theta_e)
        self.slots_run += 1
        payload = b"".join(encode_record(i, n) for i, n in records)
        if not payload:
            return
        if due <= time.monotonic():
            self._publish(payload, len(records))
        else:
            self._due.append((due, payload, len(records)))

    def _publish(self, payload: bytes, n_records: int) -> None:
        for client in list(self._clients):
            if len(client.pending) > _MAX_BACKLOG_BYTES:
                self._drop(client)
                continue
            client.pending += payload
            self._flush(client)
            self.records_sent += n_records
