"""A test bench for device.firmware under CPython: fake hardware, a byte pipe, a settable clock."""

from __future__ import annotations

from device.firmware import Firmware
from host.link.configure import config_fields
from host.rig import load_rig
from protocol import codec
from tests.support.sessions import fill

# Ceilings as wide as the table's own ranges: a bench tests the firmware's other rules
# (tests/device/test_authority.py tests the board_config ones, through ``ceilings=None``).
WIDE_CEILINGS = (
    5000,
    10,
    1000,
    10000,
    60000,
    (-31416, -31416),
    (31416, 31416),
    (31416, 31416),
    5000,
)


class FakeHardware:
    """Records every write; pressure per channel settable (-1 = no sensor)."""

    def __init__(self, n_channels: int = 4):
        self.writes: list[tuple[tuple[int, ...], tuple[int, ...]]] = []
        self.pressures = [-1] * n_channels

    def write(self, pump, vent):
        self.writes.append((tuple(pump), tuple(vent)))

    def pressure(self, ch):
        return self.pressures[ch]

    @property
    def last(self):
        return self.writes[-1]


SAFE = ((0, 0, 0, 0), (10000, 10000, 10000, 10000))


class Bench:
    def __init__(
        self,
        wdt_reset: bool = False,
        t0: int = (1 << 30) - 500,
        synced: bool = True,
        **firmware_args,
    ):
        self.hw = FakeHardware()
        self.sent = bytearray()
        self.decoder = codec.FrameDecoder()
        self.now = t0  # start just before the 2**30 tick wrap
        firmware_args.setdefault("ceilings", WIDE_CEILINGS)
        self.fw = Firmware(
            self.hw, self._send, b"\x01\x02\x03\x04\x05\x06\x07\x08", 42, wdt_reset, **firmware_args
        )
        self.seq = 0
        self.rx: list = []
        self.host_offset = 0  # the host's clock minus the board's (mod 2**32)
        if synced:  # as a host's Link does on opening the port: a lone delimiter first
            self.feed(b"\x00")

    def _send(self, buf):
        self.sent += bytes(buf)

    def frames(self):
        """Frames the board sent since the last call."""
        out = self.decoder.feed(bytes(self.sent))
        self.sent = bytearray()
        self.rx.extend(out)
        return out

    def feed(self, data: bytes):
        for b in data:
            self.fw.rx_byte(b, self.now)

    def send(self, name, fields=None, raw=False, check=True, t_ms=None):
        """Send a frame stamped ``t_ms`` (default: the host clock, ``now + host_offset``)."""
        self.seq = (self.seq + 1) & 0xFFFF
        t = (self.now + self.host_offset) if t_ms is None else t_ms
        fields = fill(name, fields, self.fw.session)
        self.feed(codec.encode_frame(name, self.seq, t, fields, raw=raw, check=check))
        return self.frames()

    def advance(self, ms: int):
        """Run ticks for ``ms`` milliseconds at the configured rate."""
        period = self.fw.period_us // 1000
        for _ in range(ms // period):
            self.now = (self.now + period) & ((1 << 30) - 1)
            self.fw.tick(self.now)

    def tick(self):
        self.advance(self.fw.period_us // 1000)

    def hello(self):
        return self.send(
            "HELLO", {"proto_hash": codec.protocol_hash(), "proto_version": codec.VERSION}
        )

    def configure(self, rig=None, **over):
        fields = config_fields(rig or load_rig())
        fields.update(over)
        return self.send("CONFIG", fields)

    def stream(self, meas, setpoint, valid=3, t_ms=None, ff=(0.0, 0.0)):
        fields = {"meas": meas, "valid": valid, "setpoint": setpoint, "ff": ff}
        return self.send("STREAM", fields, t_ms=t_ms)

    def ready(self):
        self.hello()
        self.configure()
        self.send("ARM", {"joint_mask": 3})
