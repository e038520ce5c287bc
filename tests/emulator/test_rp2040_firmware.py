"""The real firmware on the emulated RP2040: HELLO, CONFIG, ARM, STREAM, a stale-data fault, DISARM.

The committed MicroPython image boots on rp2040js with the manifest's files as
``softwear flash`` lays them out (the real ``main.py`` and ``hal.py``, GP15
driven high so the firmware runs). The host's side is ``protocol.codec``'s frames and
the paper rig's CONFIG (``config_fields(load_rig())``), written to the chip's USB CDC
at chosen chip times. Judged only from the chip: its PWM registers (pumps GP2-GP5,
valves GP6-GP9, ``device/board_config.py``; the valves are normally open, so a vented
chamber is duty 0 on its valve pin, ``hal.Hardware.write``), the chip time of each
duty change and of each USB packet, and the board's own frames:

- outputs safe from boot until ARM;
- HELLO_REPLY carries this host's protocol hash and the boot probe's
  ``tick_capacity_hz``, at least the rig's ``loop_hz``;
- one STREAM per period (100 Hz) for 2 s of chip time: TELEMETRY every period
  +/- 1 ms, STREAMING without a fault, no overrun after the first tick, and the PWM
  registers what each TELEMETRY reports;
- once the STREAMs stop, every output safe within the joints' timeout plus one tick
  (plus the 1 ms a PWM slice takes to latch a duty at its wrap), in FAULT with a
  STALE bit, and not before the timeout less a tick or two;
- DISARM in FAULT: ACK, state FAULT (sticky), outputs still safe.

One boot of the ``.mpy`` set, about 4 s of chip time. The scenario stops at the
first command the board refuses, and each test says which step it missed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from device import board_config
from host import mpy
from host.chip import Chip, ChipSetupError, DutyChange, build_image, check_setup, manifest_files
from host.chip.image import REPO
from host.link.configure import check_readback, config_fields
from host.rig import Rig, load_rig
from protocol import codec
from tests.support.sessions import fill

try:
    check_setup()
    SETUP_MISSING = ""
except ChipSetupError as exc:
    SETUP_MISSING = str(exc)
pytestmark = [
    pytest.mark.skipif(bool(SETUP_MISSING), reason=SETUP_MISSING),
    pytest.mark.skipif(not mpy.available(), reason="mpy-cross is not installed"),
]

PUMPS = tuple(board_config.PUMP_PINS)
VALVES = tuple(board_config.VALVE_PINS)
OUTPUTS = PUMPS + VALVES
MS = 1_000_000  # ns
STREAM_S = 2.0
LATCH_NS = 1 * MS  # a PWM slice takes a new duty at its next wrap (1 kHz)
TOLERANCE_NS = 1 * MS  # TELEMETRY's spacing: the period +/- this


class Refused(AssertionError):
    """The board refused a command, or did not answer it."""


@dataclass
class Scenario:
    """What the chip did, on its own clock (ns); fields after ``stopped`` stay None."""

    config_sent: dict[str, Any]
    period_ns: int
    stopped: str | None = None  # the step the board refused, and how
    duties_at_boot: dict[int, float] = field(default_factory=dict)  # at its first byte
    hello: codec.Frame | None = None
    config_reply: codec.Frame | None = None
    arm_sent_ns: int = 0
    duties_before_arm: dict[int, float] | None = None
    arm_ack: codec.Frame | None = None
    first_stream_ns: int = 0
    last_stream_ns: int = 0
    disarm_ack: codec.Frame | None = None
    duties_after_disarm: dict[int, float] | None = None
    changes: list[DutyChange] = field(default_factory=list)
    frames: list[tuple[int, codec.Frame]] = field(default_factory=list)  # (ns sent, frame)

    def reached(self, what: Any, step: str) -> Any:
        """``what``, or the test fails saying where the scenario stopped."""
        if what is None:
            pytest.fail(f"the scenario stopped before {step}: {self.stopped}")
        return what

    def telemetry(self, t0_ns: int, t1_ns: int) -> list[tuple[int, codec.Frame]]:
        return [(t, f) for t, f in self.frames if f.msg == "TELEMETRY" and t0_ns <= t < t1_ns]

    def duties_at(self, t_ns: int) -> dict[int, float]:
        """Each output's duty at chip time ``t_ns``, from the change log."""
        out = dict.fromkeys(OUTPUTS, 0.0)
        for c in self.changes:
            if c.t_ns > t_ns:
                break
            if c.gpio in out:
                out[c.gpio] = c.duty
        return out


class Host:
    """The host's side: frames from protocol.codec written at the chip's present."""

    def __init__(self, chip: Chip, scenario: Scenario) -> None:
        self.chip = chip
        self.seq = 0
        self.session = 0  # HELLO_REPLY's
        self.decoder = codec.FrameDecoder()
        self.frames = scenario.frames
        self.changes = scenario.changes
        self.sent = 0  # bytes the board sent

    def run_until_ns(self, t_ns: int) -> None:
        result = self.chip.run_until_ns(t_ns)
        self.chip.read()
        self.sent += len(result.usb)
        self.changes += self.chip.pwm_changes()
        at = 0
        for t, n in result.usb_chunks:  # each packet at the chip time it left
            for item in self.decoder.feed(result.usb[at : at + n]):
                if not isinstance(item, codec.ProtocolError):
                    self.frames.append((t, item))
            at += n

    def send(self, name: str, fields: dict[str, Any]) -> int:
        self.seq += 1
        t_ms = (self.chip.now_ns // MS) & 0xFFFFFFFF  # the host's clock: the chip's, here
        fields = fill(name, fields, self.session)
        self.chip.write(codec.encode_frame(name, self.seq, t_ms, fields))
        return self.seq

    def request(self, name: str, fields: dict[str, Any], expect: str) -> codec.Frame:
        """Send and run (1 ms at a time, 1 s at most) until ``expect`` or an ERROR about it."""
        seq = self.send(name, fields)
        start = len(self.frames)
        for _ in range(1000):
            for _t, f in self.frames[start:]:
                if f.msg == expect and (f.msg != "ACK" or f.fields["ack_seq"] == seq):
                    if f.msg == "HELLO_REPLY":
                        self.session = f.fields["session"]
                    return f
                if f.msg == "ERROR" and f.fields["ref_seq"] == seq:
                    code = codec.ERROR_NAMES.get(f.fields["code"], f.fields["code"])
                    raise Refused(f"the board refused {name}: {code}, value {f.fields['value']}")
            self.run_until_ns(self.chip.now_ns + MS)
        raise Refused(f"no {expect} to {name} within 1 s of chip time")


def stream_fields(k: int) -> dict[str, Any]:
    """Inside the paper rig's ranges, the setpoints a little away from the measurement."""
    return {"meas": (0.8, 0.6), "valid": 3, "setpoint": (0.9, 0.7), "ff": (0.0, 0.0)}


def run_scenario(kind: str, build: Path, rig: Rig, repo: Path = REPO) -> Scenario:
    """Boot ``kind``'s file set (from ``repo``) and play the scenario with ``rig``'s CONFIG."""
    image = build_image(manifest_files(compiled=kind == "mpy", build=build, repo=repo))
    fields = config_fields(rig)
    period = round(1e9 / rig.control.loop_hz)
    sc = Scenario(config_sent=fields, period_ns=period)
    with Chip(fs_image=image, seed=7) as chip:
        host = Host(chip, sc)
        while not host.sent:  # boot: main's first byte says its loop is up (about 1 s)
            assert chip.now_ns < 10_000 * MS, "the firmware sent nothing in 10 s of chip time"
            host.run_until_ns(chip.now_ns + 50 * MS)
        sc.duties_at_boot = chip.duties(OUTPUTS)
        try:
            hello = {"proto_hash": codec.protocol_hash(), "proto_version": codec.VERSION}
            sc.hello = host.request("HELLO", hello, "HELLO_REPLY")
            sc.config_reply = host.request("CONFIG", fields, "CONFIG_REPLY")
            sc.duties_before_arm = chip.duties(OUTPUTS)
            sc.arm_sent_ns = chip.now_ns
            sc.arm_ack = host.request("ARM", {"joint_mask": 3}, "ACK")
            # one STREAM per period of chip time, from the next period boundary
            t = (chip.now_ns // period + 1) * period
            host.run_until_ns(t)
            sc.first_stream_ns = t
            for k in range(round(STREAM_S * 1e9 / period)):
                host.send("STREAM", stream_fields(k))
                sc.last_stream_ns = chip.now_ns
                t += period
                host.run_until_ns(t)
            host.run_until_ns(sc.last_stream_ns + 400 * MS)  # the STREAMs stop: stale
            sc.disarm_ack = host.request("DISARM", {}, "ACK")
            host.run_until_ns(chip.now_ns + 20 * MS)
            sc.duties_after_disarm = chip.duties(OUTPUTS)
        except Refused as exc:
            sc.stopped = str(exc)
    return sc


@pytest.fixture(scope="module", params=["mpy"])
def scenario(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Scenario:
    build = tmp_path_factory.mktemp(f"rp2040-{request.param}")
    return run_scenario(request.param, build, load_rig(None))


def _safe(duties: dict[int, float]) -> bool:
    return all(duties[g] == 0 for g in OUTPUTS)


def test_outputs_are_safe_from_boot_until_arm(scenario: Scenario) -> None:
    assert _safe(scenario.duties_at_boot)
    if scenario.duties_before_arm is not None:
        assert _safe(scenario.duties_before_arm)
    armed = scenario.arm_sent_ns if scenario.arm_sent_ns else None  # never armed: to the end
    before = [
        c for c in scenario.changes if (armed is None or c.t_ns <= armed) and c.gpio in OUTPUTS
    ]
    assert all(c.duty == 0 for c in before), before


def test_hello_reports_the_hash_and_a_capacity_for_the_rigs_rate(scenario: Scenario) -> None:
    f = scenario.reached(scenario.hello, "HELLO_REPLY").fields
    assert f["proto_hash"] == codec.protocol_hash() and f["hash_ok"] == 1
    # the boot probe's rate (0 would say "not measured"): at least what CONFIG asks, and
    # the 200 Hz the loop is built for (bench/bench_rp2040.py: 283). Below it the probe's
    # periods have gone slow, as when the loop's calls had their frames from the heap.
    assert f["tick_capacity_hz"] >= scenario.config_sent["loop_hz"], f["tick_capacity_hz"]
    assert f["tick_capacity_hz"] >= 200, f["tick_capacity_hz"]


def test_config_reads_back_and_arm_is_acknowledged(scenario: Scenario) -> None:
    reply = scenario.reached(scenario.config_reply, "CONFIG_REPLY")
    raw = codec.decode_payload(codec.encode_payload("CONFIG_REPLY", 0, 0, reply.fields), raw=True)
    check_readback(scenario.config_sent, raw.fields)
    ack = scenario.reached(scenario.arm_ack, "ARM's ACK")
    assert ack.fields["state"] == codec.STATE_CODES["ARMED"]


def test_the_rate_holds_while_streaming(scenario: Scenario) -> None:
    scenario.reached(scenario.disarm_ack, "the end of streaming")
    tel = scenario.telemetry(scenario.first_stream_ns, scenario.last_stream_ns)
    periods = (scenario.last_stream_ns - scenario.first_stream_ns) // scenario.period_ns
    assert len(tel) >= periods - 1, (len(tel), periods)
    gaps = [b - a for (a, _), (b, _) in zip(tel, tel[1:], strict=False)]
    off = max(abs(g - scenario.period_ns) for g in gaps)
    assert off <= TOLERANCE_NS, f"TELEMETRY {off / MS:.2f} ms off the period"
    later = [f for _, f in tel[1:]]  # the first tick takes ARMED to STREAMING
    assert all(f.fields["state"] == codec.STATE_CODES["STREAMING"] for f in later)
    assert all(f.fields["faults"] == 0 for f in later), {f.fields["faults"] for f in later}
    overruns = sorted({f.fields["overruns"] for f in later})
    assert len(overruns) == 1, f"overruns after the first tick: {overruns}"


def test_the_pwm_registers_are_what_telemetry_reports(scenario: Scenario) -> None:
    scenario.reached(scenario.disarm_ack, "the end of streaming")
    tel = scenario.telemetry(scenario.first_stream_ns, scenario.last_stream_ns)[1:]
    assert tel
    driven = 0
    for t, f in tel:
        duties = scenario.duties_at(t + LATCH_NS)
        for ch, gpio in enumerate(PUMPS):
            assert duties[gpio] == pytest.approx(f.fields["pump"][ch] / 100, abs=2e-4)
        for ch, gpio in enumerate(VALVES):  # normally open: energised = not venting
            assert duties[gpio] == pytest.approx(1 - f.fields["vent"][ch] / 100, abs=2e-4)
        driven += any(duties[g] > 0 for g in PUMPS)
    assert driven > len(tel) // 2  # the law drove the pumps, not only the safe state


def test_stale_data_makes_every_output_safe_within_the_timeout(scenario: Scenario) -> None:
    scenario.reached(scenario.disarm_ack, "DISARM")
    timeout_ns = max(scenario.config_sent["timeout_ms"]) * MS
    last = scenario.last_stream_ns
    after = [c for c in scenario.changes if c.t_ns > last and c.gpio in OUTPUTS]
    assert after, "the outputs never changed after the last STREAM"
    safe_at = max(c.t_ns for c in after)
    assert _safe(scenario.duties_at(safe_at))
    bound = timeout_ns + scenario.period_ns + LATCH_NS
    assert safe_at - last <= bound, f"safe {(safe_at - last) / MS:.1f} ms after the last STREAM"
    assert safe_at - last >= timeout_ns - 2 * scenario.period_ns, (safe_at - last) / MS
    stale = codec.FAULT_BITS["STALE_MEASUREMENT"] | codec.FAULT_BITS["STALE_SETPOINT"]
    assert any(
        f.fields["state"] == codec.STATE_CODES["FAULT"] and f.fields["faults"] & stale
        for t, f in scenario.frames
        if f.msg == "TELEMETRY" and t > last
    )


def test_disarm_in_fault_is_acknowledged_and_stays_safe(scenario: Scenario) -> None:
    ack = scenario.reached(scenario.disarm_ack, "DISARM's ACK")
    assert ack.fields["state"] == codec.STATE_CODES["FAULT"]
    assert _safe(scenario.reached(scenario.duties_after_disarm, "the end"))
