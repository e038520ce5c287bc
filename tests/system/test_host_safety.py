"""The host's own safety rules: what ``host run`` refuses, stops on, and says, with the
board's side (the lockstep world or the emulator's trace) as the reference."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from host.cli import main
from host.emulator import start_emulator
from host.emulator.trace import read_trace
from host.geometry.kinematics import link_frames
from host.imu import angles
from host.imu.angles import JointAngleEstimator, MountingError
from host.rig import load_rig
from host.run.lockstep import LockstepRig, run_lockstep
from host.run.supervisor import RunOptions, run
from host.sim.imu import _wxyz
from protocol import codec
from tests.support.emulator_fixtures import read_csv, start_host_run

pytestmark = pytest.mark.realtime  # against the wall clock: tests/conftest.py

ROOT = Path(__file__).resolve().parents[2]
DATA = Path(__file__).resolve().parents[1] / "data" / "metabase"
REPLAY = f"replay:{DATA / 'android.csv'},{DATA / 'ios_legacy.csv'}"


def test_a_replay_is_refused_as_feedback_without_the_open_loop_flag(tmp_path, capsys):
    capture = tmp_path / "bytes.bin"
    code = main(
        [
            "run",
            "--port",
            "loop://",
            "--target",
            "P1",
            "--imu",
            REPLAY,
            "--capture",
            str(capture),
            "--log",
            str(tmp_path / "runs"),
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and "--open-loop-replay" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not capture.exists() and not (tmp_path / "runs").exists()  # the port was never opened


def test_a_second_program_on_the_port_is_refused_naming_the_holder(tmp_path, capsys):
    with start_emulator(tmp_path) as emu:
        holder = subprocess.Popen(
            [sys.executable, "-c", HOLD, emu.port], cwd=ROOT, stdout=subprocess.PIPE, text=True
        )
        try:
            assert holder.stdout is not None and holder.stdout.readline().strip() == "open"
            code = main(["status", "--port", emu.port])
            err = capsys.readouterr().err
        finally:
            holder.kill()
            holder.wait()
        assert code == 2 and "Traceback" not in err, err
        assert f"the port {emu.port} is in use by PID {holder.pid} (" in err
        assert len(err.strip().splitlines()) == 1
        # once it is gone the port is free again
        assert main(["status", "--port", emu.port]) == 0


# a host holding the port: a Link, as `host run` opens it
HOLD = """
import sys, time
from host.link.framing import Link
link = Link(sys.argv[1])
print("open", flush=True)
time.sleep(60)
"""


def test_sigkill_of_the_host_loses_no_log_row_and_leaves_an_identified_sidecar(tmp_path):
    trace = tmp_path / "trace.csv"
    log_dir = tmp_path / "runs"
    with start_emulator(tmp_path, trace=trace) as emu:
        proc = start_host_run(emu, log_dir)
        deadline = time.monotonic() + 20
        folder = None
        while folder is None and time.monotonic() < deadline:
            for csv_path in log_dir.glob("*/telemetry.csv"):
                if csv_path.read_text().count("STREAMING") > 50:
                    folder = csv_path.parent
            time.sleep(0.05)
        assert folder is not None, "the run never streamed"
        time.sleep(0.237)  # anywhere between two of the old once-a-half-second syncs
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        time.sleep(0.3)
    with open(folder / "telemetry.csv", newline="") as f:
        logged = [int(r["seq"]) for r in csv.DictReader(f)]
    seen = [
        int(r["seq"]) for r in read_csv(trace) if r["event"] == "frame" and r["msg"] == "STREAM"
    ]
    assert len(seen) > 50
    missing = sorted(set(seen) - set(logged))
    assert missing == [], f"{len(missing)} STREAMs the board saw have no row"
    assert logged[: len(seen)] == seen  # in order; a last row may be of a frame still on its way
    assert len(logged) - len(seen) <= 1
    meta = json.loads((folder / "run.json").read_text())
    assert meta["exit_reason"] == "running"  # killed: never finished
    assert meta["t0_monotonic"] > read_trace(trace).t0
    assert meta["trajectory_start_s"] > 0 and meta["board"]["boot_id"].startswith("0x")
    assert meta["git_commit"] is not None and meta["software_version"] and meta["rig"]


def test_a_round_trip_beyond_the_joints_timeout_stops_the_run(tmp_path):
    # The line gets slow (a second writer's junk queued ahead of the host's frames):
    # 150 ms each way from some moment on. The board sees frames arrive at its usual
    # pace and finds them fresh by its own clock; only the host can tell they are old.
    jammed: list[float] = []

    def jam(world: LockstepRig) -> None:
        def slow() -> None:
            world.transport.latency_us = 150_000
            jammed.append(world.clock.now())

        world.clock.call_at(world.clock.now() + 2.0, slow)

    r = run_lockstep("P4", log_dir=tmp_path, prepare=jam, hold_s=1.0)
    reason = r.run.exit_reason
    assert r.run.exit_code != 0 and "round trip" in reason and "200 ms timeout" in reason, reason
    measured = float(reason.split("reached ")[1].split(" ms")[0])
    assert 200 < measured <= 200 + 10 + 1  # caught within a stream period of the bound
    with open(r.run.log_folder / "telemetry.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert r.t0_s is not None and jammed
    t_stop = float(rows[-1]["t_host_s"]) + r.t0_s
    assert t_stop - jammed[0] < 0.2 + 0.02  # the bound, give or take a stream period


@pytest.mark.parametrize("hold_s", [1.0, 4.0])  # the stall runs past the schedule's end, or not
def test_a_host_that_stalls_names_its_own_stall_as_the_cause(tmp_path, hold_s):
    # The host freezes for 2 s mid-run (SIGSTOP, a swapping machine): the board goes
    # safe on its own, and the run must say the host stalled, not that the board did.
    frozen: list[float] = []

    def freeze(world: LockstepRig) -> None:
        read = world.source.read
        t_freeze = world.clock.now() + 2.5

        def stalling_read():
            if not frozen and world.clock.now() > t_freeze:
                frozen.append(world.clock.now())
                world.clock.sleep_until(world.clock.now() + 2.0)
            return read()

        world.source.read = stalling_read  # type: ignore[method-assign]

    r = run_lockstep("P4", log_dir=tmp_path, prepare=freeze, hold_s=hold_s)
    reason = r.run.exit_reason
    assert frozen and r.run.exit_code == 3, reason
    assert reason.startswith("error: this host stalled for 2.0 s"), reason
    assert "the board went safe (STALE_" in reason and "TELEMETRY" not in reason
    assert len(reason.splitlines()) == 1
    # the board's own record: it went FAULT while the host was frozen, not after
    t_fault = next(t for t, name in r.states if name == "FAULT")
    assert frozen[0] < t_fault < frozen[0] + 0.2 + 0.02


def test_the_fault_verdict_names_no_refusal_that_the_fault_itself_caused():
    from tests.host.test_lockstep import _quiet, _streaming

    world, link, session, watch = _streaming()
    _quiet(world, link, 0.3)  # the board goes STALE
    session.stream(world.plant.theta_rad, (True, True), session.rig.start_pose())
    now = _quiet(world, link, 0.02)  # the board refuses it in FAULT: BAD_STATE
    assert any(e.frame.fields["code"] == 10 for e in link.errors)  # the table's BAD_STATE
    v = watch.check(now)
    assert v.message == "the board faulted: STALE_MEASUREMENT, STALE_SETPOINT (outputs safe)"


# --- faults: never cleared unasked ------------------------------------------------------------


def _faulted_lockstep_run(tmp_path, names, **opts):
    """A run on a lockstep board that is already in FAULT with ``names`` when the host connects."""
    rig = load_rig(None)
    world = LockstepRig(rig)
    world.source.start()
    world.firmware.fault(sum(codec.FAULT_BITS[n] for n in names), world._ms())
    seen: list[str] = []
    to_board = world.transport.to_board

    def spy(data: bytes) -> None:
        for f in codec.FrameDecoder().feed(data):
            if isinstance(f, codec.Frame):
                seen.append(f.msg)
        to_board(data)

    world.transport.to_board = spy
    out = io.StringIO()
    o = RunOptions(
        port="lockstep",
        target="P4",
        imu="lockstep",
        log_dir=str(tmp_path),
        settle_s=0.2,
        hold_s=0.2,
        status_line=False,
        **opts,
    )
    result = run(o, source=world.source, out=out, clock=world.clock, transport=world.transport)
    return result, seen, out.getvalue()


@pytest.mark.parametrize("names", [["STALE_SETPOINT"], ["STALE_MEASUREMENT", "STALE_SETPOINT"]])
def test_run_names_stale_faults_and_never_clears_them_by_itself(tmp_path, names):
    result, seen, out = _faulted_lockstep_run(tmp_path, names)
    assert result.exit_code == 3, result.exit_reason
    assert all(n in result.exit_reason for n in names) and "within the" in result.exit_reason
    assert "python -m host clear-faults --port lockstep" in result.exit_reason
    assert "CLEAR_FAULTS" not in seen and "ARM" not in seen and "CONFIG" not in seen
    assert "clearing" not in out


def test_run_clear_faults_clears_only_what_it_names_then_runs(tmp_path):
    result, seen, out = _faulted_lockstep_run(tmp_path, ["STALE_SETPOINT"], clear_faults=True)
    assert result.exit_code == 0, result.exit_reason
    assert out.startswith("clearing, as --clear-faults asks: STALE_SETPOINT (")
    assert seen.index("CLEAR_FAULTS") < seen.index("ARM")


@pytest.mark.parametrize("names", [["OVERPRESSURE"], ["INTERNAL"], ["STALE_SETPOINT", "INTERNAL"]])
@pytest.mark.parametrize("clear", [False, True])
def test_hardware_faults_need_a_reset_not_a_flag(tmp_path, names, clear):
    result, seen, _out = _faulted_lockstep_run(tmp_path, names, clear_faults=clear)
    reason = result.exit_reason
    assert result.exit_code == 3 and "misbehaved" in reason, reason
    assert reason.endswith("python -m host reset --port lockstep") and len(reason.splitlines()) == 1
    assert "CLEAR_FAULTS" not in seen and "ARM" not in seen


def test_a_board_that_booted_from_a_watchdog_reset_is_refused_until_a_reset(tmp_path):
    rig = load_rig(None)
    world = LockstepRig(rig)
    world.source.start()
    world.firmware.fault(codec.FAULT_BITS["WATCHDOG_RESET"], 0)  # as main.py boots then
    o = RunOptions(
        port="lockstep",
        target="P4",
        imu="lockstep",
        log_dir=str(tmp_path),
        settle_s=0.2,
        hold_s=0.2,
        status_line=False,
    )
    result = run(
        o, source=world.source, out=io.StringIO(), clock=world.clock, transport=world.transport
    )
    assert result.exit_code != 0 and "WATCHDOG_RESET" in result.exit_reason
    assert "reset --port" in result.exit_reason  # what to run, not a clear
    assert result.summary["faults"] == ["WATCHDOG_RESET"]


def test_after_a_killed_host_run_refuses_until_a_person_clears_or_resets(tmp_path, capsys):
    with start_emulator(tmp_path) as emu:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "host",
                "run",
                "--port",
                emu.port,
                "--target",
                "P4",
                "--imu",
                f"sim:{emu.imu}",
                "--log",
                str(tmp_path / "runs"),
                "--hold",
                "10",
            ],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            if any(p.read_text().count("STREAMING") > 20 for p in tmp_path.glob("runs/*/*.csv")):
                break
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        time.sleep(0.5)  # the board goes STALE on its own
        capsys.readouterr()
        args = [
            "--port",
            emu.port,
            "--target",
            "P1",
            "--imu",
            f"sim:{emu.imu}",
            "--log",
            str(tmp_path / "runs2"),
            "--settle",
            "0.2",
            "--hold",
            "0.2",
        ]
        assert main(["run", *args]) == 3
        err = capsys.readouterr().err
        assert "is in FAULT: STALE_MEASUREMENT (" in err and "clear-faults --port" in err
        assert main(["status", "--port", emu.port]) == 0
        said = capsys.readouterr().out
        assert "faults: STALE_MEASUREMENT (no fresh measurement" in said
        assert f"to clear them: python -m host clear-faults --port {emu.port}" in said
        assert main(["clear-faults", "--port", emu.port]) == 0
        assert capsys.readouterr().out.startswith("cleared STALE_MEASUREMENT (")
        assert main(["run", *args]) == 0
        # an armed board: the reset goes through the watchdog's hard reset
        before = _boot_id(main, emu.port, capsys)
        assert main(["reset", "--port", emu.port]) == 0
        said = capsys.readouterr().out
        after = _boot_id(main, emu.port, capsys)
        assert after != before and f"boot {after} (was {before})" in said, said
        assert "faults none" in said


def _boot_id(main, port, capsys) -> str:
    assert main(["status", "--port", port, "--json"]) == 0
    return json.loads(capsys.readouterr().out)["boot_id"]


def test_a_watchdog_reset_during_a_run_is_named_with_what_to_run():
    from tests.host.test_lockstep import _quiet, _streaming

    world, link, session, watch = _streaming()
    world.reboot(boot_id=session.info.boot_id ^ 0x5A5A)
    world.firmware.faults |= codec.FAULT_BITS["WATCHDOG_RESET"]  # the reset's cause, as on rp2
    v = watch.check(_quiet(world, link, 0.6))
    assert v.message.startswith("the board rebooted during the run (boot id changed); it ")
    assert "WATCHDOG_RESET" in v.message
    assert v.message.endswith("python -m host reset --port lockstep")


# --- IMU mounting that would reverse a joint ---------------------------------------------------


def _readings(rig, m_upper: Rotation, m_forearm: Rotation, theta, world: Rotation):
    """Noise-free fusion quaternions (w, x, y, z) of both sensors at joint angles ``theta``."""
    t01, t02 = link_frames(theta[0], theta[1], rig.geometry.upper_arm_m, rig.geometry.forearm_m)
    out = []
    for t, m in ((t01, m_upper), (t02, m_forearm)):
        x, y, z, w = (world * Rotation.from_matrix(t[:3, :3]) * m).as_quat()
        out.append(np.array([w, x, y, z]))
    return out


def _elbow_reading(rig, m_upper, m_forearm) -> float:
    world = Rotation.from_rotvec([0.3, -1.1, 0.7])
    est = JointAngleEstimator(rig)
    rest = est.calibration_pose_rad
    est.calibrate(*_readings(rig, m_upper, m_forearm, rest, world))
    reading = 0.0
    for k in range(1, 51):  # the elbow bends to rest + 0.785 rad, the axis learnt on the way
        theta = (rest[0], rest[1] + 0.785 * k / 50)
        reading = est.estimate(*_readings(rig, m_upper, m_forearm, theta, world))[1]
    return reading - rest[1]


@pytest.mark.parametrize("turn_deg", [90.0, 100.0, 150.0])
@pytest.mark.parametrize("sensor", ["forearm", "upper arm"])
def test_a_sensor_turned_about_its_segment_is_refused_before_any_arming(turn_deg, sensor):
    rig = load_rig(None)
    small = Rotation.from_rotvec(np.radians(12.0) * np.array([0.6, 0.0, 0.8]))
    turned = Rotation.from_rotvec([math.radians(turn_deg), 0.0, 0.0])  # about the long axis x
    m_upper, m_forearm = (small, turned) if sensor == "forearm" else (turned, small)
    with pytest.raises(MountingError, match="strap both with the same face out") as err:
        _elbow_reading(rig, m_upper, m_forearm)
    assert len(str(err.value).splitlines()) == 1 and "reversed" in str(err.value)


def test_the_refused_mounting_would_indeed_reverse_the_elbow(monkeypatch):
    # the reference for the refusal: without it, the elbow reads the wrong sign, all valid
    rig = load_rig(None)
    monkeypatch.setattr(angles, "MAX_HINGE_MISALIGNMENT_DEG", 180.0)
    turned = Rotation.from_rotvec([math.radians(100.0), 0.0, 0.0])
    assert _elbow_reading(rig, Rotation.identity(), turned) == pytest.approx(-0.785, abs=0.05)


@pytest.mark.parametrize("seed", range(8))
def test_ordinary_mounting_errors_pass_and_read_the_right_sign(seed):
    rig = load_rig(None)
    rng = np.random.default_rng(seed)
    m = [
        Rotation.from_rotvec(np.radians(deg) * a / np.linalg.norm(a))
        for deg, a in ((12.0, rng.normal(size=3)), (15.0, rng.normal(size=3)))
    ]
    assert _elbow_reading(rig, m[0], m[1]) == pytest.approx(0.785, abs=0.03)


def test_lockstep_sensors_strapped_turned_stop_the_run_before_it_connects():
    rig = load_rig(None)
    with pytest.raises(MountingError):
        world = LockstepRig(rig, seed=1)
        turned = Rotation.from_rotvec([math.radians(100.0), 0.0, 0.0])
        forearm = world.imus._sensors[1]
        world.imus._sensors = (
            world.imus._sensors[0],
            dataclasses.replace(forearm, mounting=turned, mounting_q=_wxyz(turned)),
        )
        world.source.start()
    assert not world.source.calibrated


def test_a_host_frozen_by_sigstop_names_its_own_stall(tmp_path):
    log_dir = tmp_path / "runs"
    with start_emulator(tmp_path) as emu:
        proc = start_host_run(emu, log_dir)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            if any(p.read_text().count("STREAMING") > 30 for p in log_dir.glob("*/telemetry.csv")):
                break
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGSTOP)
        time.sleep(2.0)
        os.kill(proc.pid, signal.SIGCONT)
        _out, err = proc.communicate(timeout=20)
    text = err.decode()
    assert proc.returncode == 3, text
    assert "run: error: this host stalled for 2." in text, text
    assert "the board went safe (STALE_" in text and "stopped sending TELEMETRY" not in text
