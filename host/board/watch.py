"""The board's health during a run, as a verdict: healthy, silent, rebooted or faulted.

The run loop asks once per tick and decides what to do with the answer; nothing
here raises. A board that has sent no TELEMETRY for ``rig.control.board_silence_s``
is probed with HELLO: no answer means it went silent, another boot id means it
rebooted, the same boot id means it is alive but stopped streaming (also
"silent": the run cannot go on without telemetry). A TELEMETRY in the FAULT
state is "faulted", with the fault names and the board's last refusal.

    watch = BoardWatch(session, silence_s=rig.control.board_silence_s)
    verdict = watch.check(now)
    if not verdict.ok:
        raise BoardError(verdict.message)
"""

from __future__ import annotations

from dataclasses import dataclass

from host.board.link import describe_error
from host.board.session import Session
from host.errors import BoardError
from protocol import codec

HEALTHY = "healthy"
SILENT = "silent"
REBOOTED = "rebooted"
FAULTED = "faulted"
_FAULT_STATE = codec.STATE_CODES["FAULT"]


@dataclass(frozen=True)
class Verdict:
    kind: str  # HEALTHY, SILENT, REBOOTED or FAULTED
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
            errors = self.session.link.errors
            why = f"; its last refusal: {describe_error(errors[-1].frame)}" if errors else ""
            return Verdict(FAULTED, f"the board faulted: {names} (outputs safe){why}")
        return _OK

    def _silent(self, quiet: float) -> Verdict:
        try:
            boot_id = self.session.hello(check=False).boot_id
        except BoardError:
            return Verdict(SILENT, f"the board went silent: no TELEMETRY for {quiet:.2f} s")
        if self.boot_id is not None and boot_id != self.boot_id:
            return Verdict(REBOOTED, "the board rebooted during the run (boot id changed)")
        return Verdict(SILENT, f"the board stopped sending TELEMETRY for {quiet:.2f} s")
