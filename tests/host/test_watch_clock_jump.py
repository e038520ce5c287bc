"""BoardWatch names a jump of the host's clock as such, not as a silent or slow board.

On a lockstep board (the real firmware on a virtual clock) that keeps
streaming, the host's clock is moved 10 s ahead two ways: only the ``now``
the watch is asked about (the frames keep their stamps), and the link's clock
itself, so that every frame is stamped on the jumped clock as a serial port's
reader would. A board that really went silent is still called silent.
"""

from __future__ import annotations

import re

import pytest

from host.link.clock import VirtualClock
from host.link.framing import Link
from host.link.session import Session
from host.link.watch import AGED, CLOCK_JUMP, HEALTHY, SILENT, BoardWatch
from host.rig import load_rig
from host.run.lockstep import LockstepRig

_JUMP = re.compile(r"this host's clock jumped ahead by (\d+\.\d+) s")


class _JumpingClock:
    """The virtual clock plus an offset the test moves: the host's clock jumping."""

    def __init__(self, inner: VirtualClock) -> None:
        self.inner = inner
        self.offset_s = 0.0

    def now(self) -> float:
        return self.inner.now() + self.offset_s

    def sleep_until(self, t_s: float) -> None:
        self.inner.sleep_until(t_s - self.offset_s)


class _StampedOnRead:
    """The lockstep pipe, its bytes stamped when the host reads them (as a serial port's are)."""

    blocking = False

    def __init__(self, inner) -> None:
        self.inner = inner

    def write(self, data: bytes) -> None:
        self.inner.write(data)

    def receive(self, clock):
        return [(clock.now(), data) for _t, data in self.inner.receive(clock)]

    def close(self) -> None:
        self.inner.close()


def _streaming(jumping: bool = False):
    rig = load_rig()
    world = LockstepRig(rig, clock=VirtualClock())
    if jumping:
        clock = _JumpingClock(world.clock)
        link = Link("lockstep", transport=_StampedOnRead(world.transport), clock=clock)
    else:
        clock = world.clock
        link = Link("lockstep", transport=world.transport, clock=clock)
    session = Session(link, rig)
    session.hello()
    session.configure()
    session.arm()
    watch = BoardWatch(session, silence_s=rig.control.board_silence_s)
    for _ in range(20):  # 0.2 s of streaming the true angles, holding the start pose
        _tick(world, link, session)
        assert watch.check(clock.now()).kind == HEALTHY
        clock.sleep_until(clock.now() + 0.01)
    return world, link, session, watch, clock


def _tick(world, link, session) -> None:
    link.pump()
    session.stream(world.plant.theta_rad, (True, True), session.rig.start_pose())


def _stream_until_a_verdict(world, link, session, watch, clock, ticks: int) -> list:
    """Stream a tick at a time, up to ``ticks``, until the watch's verdict is not ok."""
    verdicts = []
    for _ in range(ticks):
        _tick(world, link, session)
        verdicts.append(watch.check(clock.now()))
        if not verdicts[-1].ok:
            break
        clock.sleep_until(clock.now() + 0.01)
    return verdicts


def _jump_s(message: str) -> float:
    m = _JUMP.search(message)
    assert m, message
    return float(m.group(1))


def test_a_jump_of_the_host_clock_alone_is_named_with_its_size():
    world, link, session, watch, clock = _streaming()
    clock.sleep_until(clock.now() + 0.01)
    link.pump()
    v = watch.check(clock.now() + 10.0)  # the board streamed all along
    assert v.kind == CLOCK_JUMP and not v.ok
    assert "stopped sending" not in v.message
    assert _jump_s(v.message) == pytest.approx(10.0, abs=0.05)


def test_a_jump_of_the_clock_that_stamps_the_frames_is_named_not_a_slow_round_trip():
    world, link, session, watch, clock = _streaming(jumping=True)
    clock.offset_s = 10.0
    verdicts = _stream_until_a_verdict(world, link, session, watch, clock, 5)
    v = verdicts[-1]
    assert v.kind == CLOCK_JUMP, v.message
    assert _jump_s(v.message) == pytest.approx(10.0, abs=0.05)


def test_a_board_that_goes_silent_while_the_clock_jumps_is_still_silent():
    world, link, session, watch, clock = _streaming()
    world.power_off()
    clock.sleep_until(clock.now() + 0.01)
    link.pump()
    v = watch.check(clock.now() + 10.0)  # no board to compare clocks with
    assert v.kind == SILENT and v.message.startswith("the board went silent")


def test_a_board_that_answers_but_stopped_streaming_is_no_clock_jump():
    world, link, session, watch, clock = _streaming()
    world.reboot(boot_id=session.info.boot_id)  # same boot id: alive, but IDLE and quiet
    clock.sleep_until(clock.now() + 0.6)
    link.pump()
    v = watch.check(clock.now())
    assert v.kind == SILENT and v.message.startswith("the board stopped sending TELEMETRY")


def test_a_clock_stepping_back_less_than_the_timeout_is_caught_by_the_ages():
    # The board takes the frames (150 ms is inside its 200 ms timeout) but ages them 150 ms
    # older; only the ages it reports tell the host.
    world, link, session, watch, clock = _streaming(jumping=True)
    clock.offset_s = -0.15
    verdicts = _stream_until_a_verdict(world, link, session, watch, clock, 100)
    v = verdicts[-1]
    assert v.kind == AGED, [x.kind for x in verdicts]
    assert 50 <= len(verdicts) <= 60  # AGED_S of old ages first: a stalled board rides through
    age = int(re.search(r"measurements (\d+) ms old", v.message).group(1))
    assert 150 <= age < 200 and "stepped back" in v.message
