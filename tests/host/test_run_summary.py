"""The end-of-run summary names the faults a refused run was refused for."""

from __future__ import annotations

from types import SimpleNamespace

from host.link.session import RTT_KEPT, SENT_KEPT, Session
from host.rig import load_rig
from host.run.supervisor import _summary


def _link():
    return SimpleNamespace(sent=1, received=1, bad=0, bad_kinds={}, errors=[])


def test_a_run_refused_at_connect_names_the_boards_faults_not_none():
    info = SimpleNamespace(faults=["STALE_MEASUREMENT", "STALE_SETPOINT"])
    session = SimpleNamespace(rtt_ms=[], last_telemetry=None, send_times={}, info=info)
    assert _summary(_link(), session, True)["faults"] == ["STALE_MEASUREMENT", "STALE_SETPOINT"]


class _Clock:
    t = 0.0

    def now(self) -> float:
        return self.t


class _Link:
    """What Session.stream and on_telemetry touch of a link."""

    on_telemetry = None

    def __init__(self) -> None:
        self.clock = _Clock()
        self.seq = 0

    def send(self, name, fields, before_write=None) -> int:
        self.seq = (self.seq + 1) & 0xFFFF
        return self.seq


def test_a_long_session_keeps_bounded_round_trips_and_send_times():
    link = _Link()
    s = Session(link, load_rig())  # type: ignore[arg-type]
    for k in range(RTT_KEPT + 5000):
        link.clock.t = k * 0.01
        seq = s.stream((0.1, 0.1), (True, True), (0.1, 0.1))
        tel = SimpleNamespace(
            t_s=link.clock.t + 0.004, frame=SimpleNamespace(fields={"last_seq": seq})
        )
        s.on_telemetry(tel)  # type: ignore[arg-type]
    assert len(s.rtt_ms) == RTT_KEPT and len(s.send_times) <= SENT_KEPT
    assert abs(s.rtt_ms[-1] - 4.0) < 1e-6
