"""The board's health during a run, as a verdict: healthy, silent, rebooted, faulted...

The run loop asks once per tick and decides what to do with the answer; nothing
here raises. A board that has sent no TELEMETRY for ``rig.control.board_silence_s``
is probed with HELLO: no answer means it went silent, another boot id means it
rebooted, the same boot id means it is alive but stopped streaming (also
"silent": the run cannot go on without telemetry). A TELEMETRY in the FAULT
state is "faulted", with the fault names and the board's last refusal. A
round trip (measured, or still in flight) longer than the shortest joint
timeout is "lagging": the board would act on data older than the rig allows,
while its own clock, which sees only arrivals, finds it fresh.

The host's clock can jump too (a suspended laptop, a paused virtual machine,
a clock that is not monotonic): then the host counts seconds that the board
did not live, and a board that kept streaming would look silent or slow.
Every TELEMETRY carries the board's own clock (the header's ``t_ms``), so
the two clocks are compared across the same frames: when the host's advanced
more than ``silence_s`` beyond the board's, between two TELEMETRY frames or
over a silence after which the board still streams, the verdict is
"clock jump", by how much, and not the board's fault.

A clock that steps *back* by less than the timeout passes the board's own
checks (its data only looks older), so the host reads the measurement ages
each TELEMETRY reports: above what this host sends (the IMU's stall bound,
two ticks and some slack) for AGED_S of the board's own time running, the
verdict is "aged". A board that stalled (a slow tick, a GC pause) reports old
data too, until it has worked off the STREAMs that queued meanwhile: a few
hundred ms at most, which it rides through; a clock step stays.

    watch = BoardWatch(session, silence_s=rig.control.board_silence_s)
    verdict = watch.check(now)
    if not verdict.ok:
        raise BoardError(verdict.message)
"""

from __future__ import annotations

from dataclasses import dataclass

from host.errors import BoardError, command_hint
from host.link.framing import Received, describe_error
from host.link.session import Session
from protocol import codec

HEALTHY = "healthy"
SILENT = "silent"
REBOOTED = "rebooted"
FAULTED = "faulted"
LAGGING = "lagging"
CLOCK_JUMP = "clock jump"
AGED = "aged"
AGED_S = 0.5  # board time with every TELEMETRY's ages above the bound
AGE_SLACK_MS = 20.0  # the line's jitter over the fastest frame, on top of the bound
_STREAMING = codec.STATE_CODES["STREAMING"]
_FAULT_STATE = codec.STATE_CODES["FAULT"]
_BAD_STATE = codec.ERROR_CODES["BAD_STATE"]
_TICKS_PERIOD_MS = 1 << 30  # the board's ticks_ms wrap (the header's 2**32 is a multiple)


@dataclass(frozen=True)
class Verdict:
    kind: str  # HEALTHY, SILENT, REBOOTED, FAULTED, LAGGING, CLOCK_JUMP or AGED
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.kind == HEALTHY


_OK = Verdict(HEALTHY)


def _board_s(a: Received, b: Received) -> float:
    """Seconds on the board's clock from TELEMETRY ``a`` to the later ``b``."""
    return ((b.frame.t_ms - a.frame.t_ms) % _TICKS_PERIOD_MS) / 1000.0


class BoardWatch:
    """Silence, reboot, fault and clock checks on a session's TELEMETRY from the first check."""

    def __init__(self, session: Session, silence_s: float) -> None:
        self.session = session
        self.silence_s = silence_s
        self.boot_id = session.info.boot_id if session.info else None
        self.rtt_bound_s = min(j.timeout_s for j in session.rig.joint_list)
        self._since: float | None = None  # when watching began: the silence before any TELEMETRY
        self._seen: Received | None = None  # the freshest TELEMETRY at the last check
        control = session.rig.control
        self.telemetry_period_s = control.telemetry_divider / control.loop_hz
        # the oldest measurement the board should hold: what this host sends, plus two ticks
        self.age_bound_ms = (
            1000.0 * session.rig.imu.stall_timeout_s + 2000.0 / control.loop_hz + AGE_SLACK_MS
        )
        self._aged: Received | None = None  # the first TELEMETRY of a run of old ages

    def check(self, now: float) -> Verdict:
        if self._since is None:
            self._since = now
        last = self.session.last_telemetry
        seen, self._seen = self._seen, last
        if seen is not None and last is not None and last is not seen:
            host_s, board_s = last.t_s - seen.t_s, _board_s(seen, last)
            # stamped further apart (or out of order) than the board sent them, by a silence
            if board_s < self.silence_s and abs(host_s - board_s) > self.silence_s:
                return self._jumped(host_s - board_s, host_s, board_s)
        quiet = now - (last.t_s if last is not None else self._since)
        if quiet > self.silence_s:
            return self._silent(quiet, last)
        if last is not None and last.frame.fields["state"] == _FAULT_STATE:
            names = ", ".join(codec.fault_names(last.frame.fields["faults"])) or "no fault bits"
            # a refusal in the FAULT state (BAD_STATE) is a consequence, not a cause
            errors = [e for e in self.session.link.errors if e.frame.fields["code"] != _BAD_STATE]
            why = f"; its last refusal: {describe_error(errors[-1].frame)}" if errors else ""
            return Verdict(FAULTED, f"the board faulted: {names} (outputs safe){why}")
        rtt_s = self.session.rtt_ms[-1] / 1000.0 if self.session.rtt_ms else 0.0
        if quiet < self.rtt_bound_s / 2:  # still talking, yet not echoing: a slow line
            rtt_s = max(rtt_s, self.session.pending_age_s(now))  # (a dead board goes silent)
        if last is not None and last is not seen:
            verdict = self._ages(last)
            if verdict is not None:
                return verdict
        if rtt_s > self.rtt_bound_s:
            return Verdict(
                LAGGING,
                f"the round trip to the board reached {rtt_s * 1000:.0f} ms, above the joints' "
                f"{self.rtt_bound_s * 1000:.0f} ms timeout: the board would act on data that "
                "old (is another program writing to the port?)",
            )
        return _OK

    def _ages(self, rec: Received) -> Verdict | None:
        f = rec.frame.fields
        armed = f["armed_mask"] if f["state"] == _STREAMING else 0
        ages = [a for j, a in enumerate(f["meas_age_ms"]) if armed >> j & 1]
        if not ages or max(ages) <= self.age_bound_ms:
            self._aged = None
            return None
        if self._aged is None:
            self._aged = rec
        if _board_s(self._aged, rec) < AGED_S:
            return None
        return Verdict(
            AGED,
            f"the board acts on measurements {max(ages)} ms old, above the "
            f"{self.age_bound_ms:.0f} ms this host sends ([imu] stall_timeout_s and two ticks) "
            f"for {AGED_S:g} s: this host's clock stepped back, frames wait in the line, or "
            "the samples behind them are older than they say",
        )

    def _jumped(self, jump: float, host_s: float, board_s: float) -> Verdict:
        ahead = "ahead" if jump > 0 else "back"
        return Verdict(
            CLOCK_JUMP,
            f"this host's clock jumped {ahead} by {abs(jump):.2f} s: it counted {host_s:.2f} s "
            f"where the board's clock, which kept sending TELEMETRY, counted {board_s:.2f} s "
            "(the board is not at fault; was this machine suspended or paused?)",
        )

    def _silent(self, quiet: float, last: Received | None) -> Verdict:
        try:
            info = self.session.hello(check=False)
        except BoardError:
            return Verdict(SILENT, f"the board went silent: no TELEMETRY for {quiet:.2f} s")
        if self.boot_id is not None and info.boot_id != self.boot_id:
            why = "the board rebooted during the run (boot id changed)"
            if "WATCHDOG_RESET" in info.faults:  # armed, and nobody asked for a reset
                port = self.session.link.port
                why += (
                    "; it reports WATCHDOG_RESET: its loop hung, or it reset itself while "
                    f"armed; check the firmware, then: {command_hint('reset')} --port {port}"
                )
            return Verdict(REBOOTED, why)
        fresh = self._telemetry_after(last)
        if last is not None and fresh is not None and _board_s(last, fresh) < self.silence_s:
            # The board was never quiet that long by its own clock: this host's clock moved.
            board_s = _board_s(last, fresh)
            host_s = max(quiet, fresh.t_s - last.t_s)
            return self._jumped(host_s - board_s, host_s, board_s)
        return Verdict(SILENT, f"the board stopped sending TELEMETRY for {quiet:.2f} s")

    def _telemetry_after(self, last: Received | None) -> Received | None:
        """A TELEMETRY newer than ``last``, waiting up to two of the board's TELEMETRY periods
        for it on the link's clock (it may have come during the HELLO already)."""
        link = self.session.link
        clock = link.clock
        deadline = clock.now() + 2.0 * self.telemetry_period_s + 0.01
        while True:
            link.pump()  # a polled transport (no-op with a reader thread)
            fresh = self.session.last_telemetry
            if fresh is not None and fresh is not last:
                return fresh
            now = clock.now()
            if now >= deadline or link.lost is not None:
                return None
            clock.sleep_until(min(deadline, now + 0.001))
