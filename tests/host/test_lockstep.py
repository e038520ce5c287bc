"""Lockstep: the real firmware, host loop, plant and IMUs on a virtual clock; and BoardWatch."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from host.geometry.kinematics import forward
from host.geometry.targets import get_target
from host.imu.source import AngleSample
from host.link.clock import VirtualClock
from host.link.framing import Link
from host.link.session import Session
from host.link.watch import FAULTED, HEALTHY, REBOOTED, SILENT, BoardWatch
from host.rig import load_rig
from host.run.lockstep import Latencies, LockstepRig, run_in_world, run_lockstep


def _rows(result):
    with open(result.run.log_folder / "telemetry.csv", newline="") as f:
        return list(csv.reader(f))


@pytest.fixture(scope="module")
def p4_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("lockstep")
    return [run_lockstep("P4", seed=s, log_dir=root / str(i)) for i, s in enumerate((5, 5, 6))]


def test_the_same_seed_gives_the_same_log_row_for_row(p4_runs):
    a, b, other = p4_runs
    for r in p4_runs:
        assert r.run.exit_code == 0, r.run.exit_reason
    rows_a, rows_b = _rows(a), _rows(b)
    assert len(rows_a) > 300 and rows_a == rows_b
    assert np.array_equal(a.theta_rad, b.theta_rad)
    assert _rows(other)[1:] != rows_a[1:]  # the seed reaches the sensors and the plant


def test_the_board_streams_and_the_simulated_wrist_reaches_toward_p4(p4_runs):
    r = p4_runs[0]
    states = [name for _t, name in r.states]
    assert states[:4] == ["IDLE", "CONFIGURED", "ARMED", "STREAMING"]
    assert states[-1] == "CONFIGURED"  # disarmed at the end
    assert r.run.summary["disarm_confirmed"] and r.run.summary["faults"] == []
    rows = _rows(r)
    header, body = rows[0], rows[1:]
    assert body[-1][header.index("state")] == "STREAMING"
    rtts = [float(x[header.index("rtt_ms")]) for x in body if x[header.index("rtt_ms")]]
    # link out + wait for the board's tick + link back: between 2 links and 2 links + a period
    assert 2.0 <= min(rtts) and max(rtts) <= 2.0 + 10.0 + 0.01
    rig = load_rig()
    geo = rig.geometry.upper_arm_m, rig.geometry.forearm_m
    target = forward(*get_target("P4").joints_rad, *geo)
    t_traj = r.meta["trajectory_start_s"]
    start = forward(*r.truth_at(t_traj), *geo)
    end = forward(*r.truth_at(float(body[-1][0])), *geo)
    # the true arm, not the estimate, ends much nearer the target than it began
    assert np.linalg.norm(end - target) < 0.3 * np.linalg.norm(start - target)
    assert np.linalg.norm(end - target) < 0.025  # within 25 mm of a 140 mm reach


def test_a_board_that_dies_mid_run_ends_the_run_by_name(tmp_path):
    r = run_lockstep(
        "P4",
        log_dir=tmp_path,
        prepare=lambda world: world.clock.call_at(world.clock.now() + 2.0, world.power_off),
    )
    assert r.run.exit_code == 3
    assert r.run.exit_reason.startswith("error: the board went silent: no TELEMETRY for 0.5")
    assert not r.run.summary["disarm_confirmed"]


class _DeadSensors:
    """An IMU source that answers with no valid joint angle."""

    def __init__(self, clock):
        self.clock = clock

    def start(self):
        pass

    def read(self):
        return AngleSample(self.clock.now(), (0.0, 0.0), (False, False))

    def close(self):
        pass


def test_a_run_whose_sensors_never_answer_leaves_the_board_unconfigured(tmp_path):
    rig = load_rig()
    world = LockstepRig(rig, seed=3)
    world.source = _DeadSensors(world.clock)
    r = run_in_world(world, "P4", rig, log_dir=tmp_path)
    assert r.run.exit_code != 0
    assert "no valid joint angles from the IMU source" in r.run.exit_reason
    # the board answered HELLO but was never configured, let alone armed
    assert [s for _t, s in r.states if s != "IDLE"] == []


def test_the_link_latency_shows_in_the_round_trip(tmp_path):
    slow = Latencies(link_s=0.004)
    r = run_lockstep("P1", log_dir=tmp_path, settle_s=0.2, hold_s=0.2, latencies=slow)
    rows = _rows(r)
    col = rows[0].index("rtt_ms")
    rtts = [float(x[col]) for x in rows[1:] if x[col]]
    assert rtts and 8.0 <= min(rtts) and max(rtts) <= 8.0 + 10.0 + 0.01
    assert r.run.summary["rtt_p50_ms"] == pytest.approx(np.median(rtts), abs=1e-3)


# --- BoardWatch verdicts, on a lockstep board ---------------------------------------------


def _streaming(rig_file=None):
    rig = load_rig(rig_file)
    world = LockstepRig(rig, clock=VirtualClock())
    link = Link("lockstep", transport=world.transport, clock=world.clock)
    session = Session(link, rig)
    session.hello()
    session.configure()
    session.arm()
    watch = BoardWatch(session, silence_s=rig.control.board_silence_s)
    clock = world.clock
    for _ in range(20):  # 0.2 s of streaming the true angles, holding the start pose
        link.pump()
        session.stream(world.plant.theta_rad, (True, True), rig.start_pose())
        assert watch.check(clock.now()).kind == HEALTHY
        clock.sleep_until(clock.now() + 0.01)
    return world, link, session, watch


def _quiet(world, link, seconds):
    clock = world.clock
    clock.sleep_until(clock.now() + seconds)
    link.pump()
    return clock.now()


def test_board_watch_a_healthy_board():
    world, link, session, watch = _streaming()
    assert watch.check(world.clock.now()).ok and session.rtt_ms


def test_board_watch_a_faulted_board_names_its_faults():
    world, link, _session, watch = _streaming()
    now = _quiet(world, link, 0.3)  # no STREAM for longer than the 200 ms timeout
    v = watch.check(now)
    assert v.kind == FAULTED and not v.ok
    assert v.message.startswith("the board faulted: STALE_MEASUREMENT, STALE_SETPOINT")


def test_board_watch_a_rebooted_board():
    world, link, session, watch = _streaming()
    world.reboot(boot_id=session.info.boot_id ^ 0x5A5A)
    v = watch.check(_quiet(world, link, 0.6))
    assert v.kind == REBOOTED
    assert v.message == "the board rebooted during the run (boot id changed)"


def test_board_watch_a_silent_board():
    world, link, _session, watch = _streaming()
    world.power_off()
    v = watch.check(_quiet(world, link, 0.6))
    assert v.kind == SILENT and v.message.startswith("the board went silent: no TELEMETRY for 0.6")


def test_board_watch_a_board_that_answers_but_stopped_streaming():
    world, link, session, watch = _streaming()
    world.reboot(boot_id=session.info.boot_id)  # same boot id: alive, but IDLE and quiet
    v = watch.check(_quiet(world, link, 0.6))
    assert v.kind == SILENT and v.message.startswith("the board stopped sending TELEMETRY")


# --- the virtual clock ----------------------------------------------------------------------


def test_virtual_clock_runs_events_in_time_then_schedule_order():
    clock = VirtualClock()
    seen = []
    clock.call_at(0.002, lambda: seen.append(("b", clock.now())))
    clock.call_at(0.001, lambda: seen.append(("a", clock.now())))
    clock.call_at(0.002, lambda: seen.append(("c", clock.now())))
    clock.call_at(0.5, lambda: seen.append(("late", clock.now())))
    clock.sleep_until(0.0015)
    assert seen == [("a", 0.001)] and clock.now() == 0.0015
    clock.sleep_until(0.01)
    assert [s[0] for s in seen] == ["a", "b", "c"] and clock.now() == 0.01
    clock.sleep_until(0.0)  # the past: nothing runs, time does not go back
    assert clock.now() == 0.01 and len(seen) == 3
    assert math.isclose(0.01, clock.t_us * 1e-6)


@pytest.mark.parametrize("t_s", [0.1, 0.3, 0.7, 1e-6 * 600001, 2.0000000000000004, 1 / 3])
def test_virtual_clock_never_wakes_before_the_time_asked(t_s):
    clock = VirtualClock()
    clock.sleep_until(t_s)
    assert clock.now() >= t_s and clock.now() - t_s < 1e-6
