"""A session with a board: HELLO and the protocol check, CONFIG and its read-back, ARM, DISARM.

link = Link(port)
s = Session(link, rig)
info = s.hello()          # BoardError if the board speaks another protocol
s.configure()             # BoardError naming the first field the board holds differently
s.arm()
s.stream(theta_rad, valid, setpoint_rad)
s.disarm()                # returns once the board confirms the safe state
s.rtt_ms[-1]              # STREAM sent -> first TELEMETRY echoing its seq, ms

The session times the round trip itself: it stamps each STREAM on the link's
clock and listens to the link's TELEMETRY (unless someone else already does),
so the figure means the same on a serial port and in lockstep.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from host.errors import BoardError, command_hint
from host.link.configure import check_ceilings, check_readback, config_fields
from host.link.framing import Link, Received
from host.rig import Rig
from protocol import codec, table

_MEAS = codec.field("STREAM", "meas")
_MEAS_LO, _MEAS_HI = _MEAS.lo, _MEAS.hi
_AGE_MAX = 255  # STREAM.meas_age: 255 = 255 ms or more, never taken
RTT_KEPT = 30000  # round trips kept (5 min at 100 Hz): a long session's memory is bounded
SENT_KEPT = 512  # STREAM send times kept, for the round trip of the one TELEMETRY echoes

# HELLO_REPLY's ceilings, by field, in physical units (the board's own limits)
CEILING_FIELDS = (
    "max_timeout_ms",
    "loop_hz_min",
    "loop_hz_max",
    "max_ol_duty",
    "max_ol_ms",
    "angle_floor",
    "angle_ceiling",
    "max_margin",
    "max_cap",
)


@dataclass(frozen=True)
class BoardInfo:
    proto_hash: int
    proto_version: int
    fw_version: str
    board_id: str
    boot_id: int
    capabilities: int
    state: str
    faults: list[str]
    tick_capacity_hz: int = 0  # 0: not measured
    session: int = 0  # 0: none given (hash mismatch, or another host's session is active)
    boot_faults: list[str] = field(default_factory=list)  # what the last boot ended with
    ceilings: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "proto_hash": f"0x{self.proto_hash:08x}",
            "proto_version": self.proto_version,
            "fw_version": self.fw_version,
            "board_id": self.board_id,
            "boot_id": f"0x{self.boot_id:08x}",
            "capabilities": [n for bit, n, _d in table.CAPABILITIES if self.capabilities & bit],
            "state": self.state,
            "faults": self.faults,
            "tick_capacity_hz": self.tick_capacity_hz,
            "boot_faults": self.boot_faults,
            "ceilings": self.ceilings,
        }


def board_info(frame: codec.Frame) -> BoardInfo:
    f = frame.fields
    return BoardInfo(
        proto_hash=f["proto_hash"],
        proto_version=f["proto_version"],
        fw_version=".".join(str(x) for x in f["fw_version"]),
        board_id=bytes(f["board_id"]).hex(),
        boot_id=f["boot_id"],
        capabilities=f["capabilities"],
        state=codec.STATE_NAMES.get(f["state"], str(f["state"])),
        faults=codec.fault_names(f["faults"]),
        tick_capacity_hz=f.get("tick_capacity_hz", 0),
        session=f.get("session", 0),
        boot_faults=codec.fault_names(f.get("boot_faults", 0)),
        ceilings={k: f[k] for k in CEILING_FIELDS if k in f},
    )


class Session:
    def __init__(self, link: Link, rig: Rig) -> None:
        self.link = link
        self.rig = rig
        self.info: BoardInfo | None = None
        self.sent_config: dict[str, Any] | None = None
        self.send_times: dict[int, float] = {}
        self.rtt_ms: collections.deque[float] = collections.deque(maxlen=RTT_KEPT)
        self.last_telemetry: Received | None = None
        self._acked = -1
        if link.on_telemetry is None:
            link.on_telemetry = self.on_telemetry

    def on_telemetry(self, rec: Received) -> None:
        """The freshest TELEMETRY, and a round trip when it echoes a new STREAM seq."""
        self.last_telemetry = rec
        seq = rec.frame.fields["last_seq"]
        if seq != self._acked:
            self._acked = seq
            sent = self.send_times.get(seq)
            if sent is not None:
                self.rtt_ms.append((rec.t_s - sent) * 1000.0)

    def pending_age_s(self, now: float) -> float:
        """How long the oldest STREAM the board has not yet echoed has been on its way.

        A round trip still in flight: on a jammed line it grows before any late
        TELEMETRY can report it. A STREAM the board dropped is passed over by
        the next one it echoes."""
        if self._acked >= 0:
            sent = self.send_times.get((self._acked + 1) & 0xFFFF)
        else:
            sent = next(iter(self.send_times.values()), None)
        return 0.0 if sent is None else max(0.0, now - sent)

    def hello(self, check: bool = True) -> BoardInfo:
        reply = self.link.request(
            "HELLO",
            {"proto_hash": codec.protocol_hash(), "proto_version": table.PROTOCOL_VERSION},
            "HELLO_REPLY",
            timeout=1.0,
            retries=2,
        )
        info = board_info(reply)
        if info.session:  # 0: the board keeps an active session (ours, maybe)
            self.link.session = info.session
        if check and (info.proto_hash != codec.protocol_hash() or not reply.fields["hash_ok"]):
            raise BoardError(
                f"protocol mismatch: the board speaks protocol version {info.proto_version} "
                f"hash 0x{info.proto_hash:08x} (firmware {info.fw_version}), this host speaks "
                f"version {table.PROTOCOL_VERSION} hash 0x{codec.protocol_hash():08x}; "
                "re-flash the board with this checkout: "
                f"{command_hint('flash')} --port {self.link.port}"
            )
        if check and not info.session:
            raise BoardError(
                f"the board on {self.link.port} is in another host's session (state "
                f"{info.state}: a joint armed or OPEN_LOOP running) and gives no new one; "
                "stop that program, or make the board safe first: "
                f"{command_hint('disarm')} --port {self.link.port}"
            )
        self.info = info
        return info

    def configure(self) -> dict[str, Any]:
        if self.info is not None:
            check_ceilings(self.rig, self.info.ceilings)
        fields = config_fields(self.rig)
        self.link.drain()
        reply = self.link.request("CONFIG", fields, "CONFIG_REPLY", timeout=1.0)
        raw = codec.decode_payload(
            codec.encode_payload("CONFIG_REPLY", 0, 0, reply.fields), raw=True
        ).fields
        check_readback(fields, raw)
        self.sent_config = fields
        return raw

    def clear_faults(self, mask: int) -> str:
        """CLEAR_FAULTS for exactly ``mask`` (see :mod:`host.link.fault_plan` for who may);
        returns the board's state after it."""
        ack = self.link.request("CLEAR_FAULTS", {"mask": mask}, "ACK")
        return codec.STATE_NAMES.get(ack.fields["state"], str(ack.fields["state"]))

    def arm(self, joint_mask: int = (1 << table.N_JOINTS) - 1) -> None:
        ack = self.link.request("ARM", {"joint_mask": joint_mask}, "ACK")
        if ack.fields["state"] != codec.STATE_CODES["ARMED"]:
            raise BoardError(f"ARM acknowledged in state {ack.fields['state']}")

    def stream(
        self,
        theta_rad: tuple[float, float],
        valid: tuple[bool, bool],
        setpoint_rad: tuple[float, float],
        ff_pct: tuple[float, float] = (0.0, 0.0),
        before_send: Callable[[int], None] | None = None,
        sample_t_s: float | None = None,
    ) -> int:
        """Send one STREAM; ``before_send(seq)`` runs once its seq is known, before it goes out.

        ``sample_t_s`` is when the measurement was sampled, on the link's clock: the
        board ages it from then (None: as sampled now)."""
        # An angle the wire cannot carry (NaN, inf, beyond +/-pi) is sent as invalid:
        # never a stand-in value with its valid bit set.
        ok = [
            bool(v) and math.isfinite(t) and _MEAS_LO <= t <= _MEAS_HI
            for t, v in zip(theta_rad, valid, strict=True)
        ]
        mask = sum(1 << j for j, v in enumerate(ok) if v)
        meas = tuple(t if v else 0.0 for t, v in zip(theta_rad, ok, strict=True))
        sent = self.link.clock.now()
        age = 0
        if sample_t_s is not None:
            age_ms = (sent - sample_t_s) * 1000.0
            age = _AGE_MAX if not math.isfinite(age_ms) else min(_AGE_MAX, max(0, int(age_ms)))
        seq = self.link.send(
            "STREAM",
            {
                "meas": meas,
                "valid": mask,
                "setpoint": setpoint_rad,
                "ff": ff_pct,
                "meas_age": (age,) * table.N_JOINTS,
            },
            before_write=before_send,
        )
        self.send_times[seq] = sent
        if len(self.send_times) > SENT_KEPT:
            for k in list(self.send_times)[: SENT_KEPT // 2]:
                del self.send_times[k]
        return seq

    def disarm(self, timeout: float = 0.5) -> bool:
        """DISARM and wait (bounded) for the board's ACK; True if it confirmed the safe state."""
        clock = self.link.clock
        deadline = clock.now() + timeout
        while clock.now() < deadline:
            try:
                self.link.request("DISARM", {}, "ACK", timeout=max(0.05, deadline - clock.now()))
                return True
            except BoardError:
                continue
        return False

    def status(self) -> codec.Frame:
        start = self.link.telemetry_count
        self.link.send("STATUS", {})
        clock = self.link.clock
        deadline = clock.now() + 1.0
        while clock.now() < deadline:
            self.link.pump()
            self.link.check()
            if self.link.telemetry_count > start:
                return self.link.telemetry[-1].frame
            clock.sleep_until(clock.now() + 0.005)
        raise BoardError(f"no TELEMETRY from the board on {self.link.port} after STATUS")
