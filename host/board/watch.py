"""The board's health during a run, as a verdict: healthy, silent, rebooted or faulted.

The run loop asks once per tick and decides what to do with the answer; nothing
here raises. A board that has sent no TELEMETRY for ``rig.control.board_silence_s``
is probed with HELLO: no answer means it went silent, another boot id means it
rebooted, the same boot id means it is alive but stopped streaming (also
"silent": the run cannot go on without telemetry). A TELEMETRY in the FAULT
state is "faulted", with the fault names and the board's last refusal. A
round trip (measured, or still in flight) longer than the shortest joint
timeout is "lagging": the board would act on data older than the rig allows,
while its own clock, which sees only arrivals, finds it fresh.

    watch = BoardWatch(session, silence_s=rig.control.board_silence_s)
    verdict = watch.check(now)
    if not verdict.ok:
        raise BoardError(verdict.message)
"""

from __future__ import annotations

from dataclasses import dataclass

from host.board.link import describe_error
from host.board.session import Session
from host.errors import BoardError, command_hint
from protocol import codec

HEALTHY = "healthy"
SILENT = "silent"
REBOOTED = "rebooted"
FAULTED = "faulted"
LAGGING = "lagging"
_FAULT_STATE = codec.STATE_CODES["FAULT"]
_BAD_STATE = codec.ERROR_CODES["BAD_STATE"]


@dataclass(frozen=True)
class Verdict:
    kind: str  # HEALTHY, SILENT, REBOOTED, FAULTED or LAGGING
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.kind == HEALTHY


_OK = Verdict(HEALTHY)


class BoardWatch:
    """Silence, reboot and fault checks on a session's TELEMETRY, from the first ``check``."""

    def __init__(self, session: Session, silence_s: float) -> None:
        self.session = session
        self.silence_s = silence_s
        self.boot_id = session.info.boot_id if session.info else None
        self.rtt_bound_s = min(j.timeout_s for j in session.rig.joint_list)
        self._since: float | None = None  # when watching began: the silence before any TELEMETRY

    def check(self, now: float) -> Verdict:
        if self._since is None:
            self._since = now
        last = self.session.last_telemetry
        quiet = now - (last.t_s if last is not None else self._since)
        if quiet > self.silence_s:
            return self._silent(quiet)
        if last is not None and last.frame.fields["state"] == _FAULT_STATE:
            names = ", ".join(codec.fault_names(last.frame.fields["faults"])) or "no fault bits"
            # a refusal in the FAULT state (BAD_STATE) is a consequence, not a cause
            errors = [e for e in self.session.link.errors if e.frame.fields["code"] != _BAD_STATE]
            why = f"; its last refusal: {describe_error(errors[-1].frame)}" if errors else ""
            return Verdict(FAULTED, f"the board faulted: {names} (outputs safe){why}")
        rtt_s = self.session.rtt_ms[-1] / 1000.0 if self.session.rtt_ms else 0.0
        if quiet < self.rtt_bound_s / 2:  # still talking, yet not echoing: a slow line
            rtt_s = max(rtt_s, self.session.pending_age_s(now))  # (a dead board goes silent)
        if rtt_s > self.rtt_bound_s:
            return Verdict(
                LAGGING,
                f"the round trip to the board reached {rtt_s * 1000:.0f} ms, above the joints' "
                f"{self.rtt_bound_s * 1000:.0f} ms timeout: the board would act on data that "
                "old (is another program writing to the port?)",
            )
        return _OK

    def _silent(self, quiet: float) -> Verdict:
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
        return Verdict(SILENT, f"the board stopped sending TELEMETRY for {quiet:.2f} s")
