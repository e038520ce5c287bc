"""The IMPROVED control law (device/control.py): on the board, in lockstep, under MicroPython.

References: the identified plant of the paper rig (host.sim.plant, itself checked against
scipy), the quintic (host.geometry.trajectory), and a genuine MicroPython interpreter.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from device.control import FULL, Improved, PressureEstimate
from host.campaign.controllers import rig_for
from host.link.configure import config_fields
from host.rig import load_rig, parse_rig
from host.run.lockstep import perturbed_plant, run_lockstep
from host.sim.plant import PlantSim
from protocol import codec
from tests.support.firmware_harness import Bench
from tests.support.mpy_runner import ensure_micropython, run_micropython

HZ = 100
RAD = 10000  # wire units per rad


def _elbow(ki=229.0, e_max=0.0349):
    """The paper rig's elbow law as the board configures it (wire units)."""
    f = config_fields(rig_for("improved", load_rig()))
    c = Improved()
    c.configure(
        f["kp"][1],
        ki,
        f["kd"][1],
        HZ,
        f["d_filter_ms"][1],
        3000,
        0,
        round(e_max * RAD),
        200,
        50,
        50,
        20,
        False,
        2,
        2,
        FULL,
    )
    return c


def _closed_loop(c, setpoints_rad, ff_pct, seconds):
    """The law on the paper rig's elbow model and pressure, no noise; true angles (rad)."""
    rig = load_rig()
    plant = PlantSim.from_rig(rig)
    plant.reset((rig.joints["shoulder"].start_rad, 0.0))
    est = PressureEstimate(4)
    for ch in range(4):
        est.configure(ch, 50, 50, HZ)
    est.p[2] = 0
    pump, vent = [0] * 4, [FULL] * 4
    c.reset(0, 0)
    out = []
    for k in range(int(seconds * HZ)):
        t = k / HZ
        sp = round(setpoints_rad(t) * RAD)
        meas = round(plant.theta_rad[1] * RAD)
        u = c.step(sp, meas, round(ff_pct(t) * 100), est.p)
        pump[2] = u if u > 0 else 0
        vent[2] = -u if u < 0 else 0
        plant.step(1.0 / HZ, [p / FULL for p in pump], [v / FULL for v in vent])
        est.update(pump, vent)
        out.append((t, plant.theta_rad[1], c.i_acc))
    return out


def test_anti_windup_a_long_saturation_stores_no_integral_and_no_overshoot_after():
    # 40 s asking for pi/2 (the elbow reaches 43.7 deg at full pressure), then a quintic
    # back into reach, to 30 deg, with the model's feedforward along it
    from host.geometry.trajectory import QuinticTrajectory
    from host.run.feedforward import Feedforward

    top, back = math.radians(43.68), math.radians(30.0)
    down = QuinticTrajectory(np.array([0.0, top]), np.array([0.0, back]), 1.0)
    model = Feedforward(load_rig())

    def sp(t):
        return math.pi / 2 if t < 40.0 else float(down.sample(min(t - 40.0, 1.0))[0][1])

    def ff(t):
        if t < 40.0:
            return 100.0
        q, qd, qdd = down.sample(min(t - 40.0, 1.0))
        if t >= 41.0:
            qd, qdd = qd * 0, qdd * 0
        return float(model.input_pct(1, q[1], qd[1], qdd[1]))

    run = _closed_loop(_elbow(), sp, ff, 50.0)
    saturated = [r for r in run if 30.0 <= r[0] < 40.0]
    assert all(r[2] <= 0 for r in saturated)  # nothing stored toward the unreachable side
    angles = [r[1] for r in saturated]  # the lightly damped elbow has rung out by now
    assert math.radians(43.7 - 1.0) < min(angles) and max(angles) < math.radians(43.7 + 1.0)
    after = np.array([r[1] for r in run if r[0] >= 40.0])
    assert after.min() > back - math.radians(1.0)  # no overshoot past the new target
    assert after.max() < top + math.radians(0.5)  # nor a kick up from a stored integral
    final = np.mean([r[1] for r in run if r[0] >= 48.0])
    assert abs(final - back) < math.radians(0.5)


def _quiet_rig():
    data = copy.deepcopy(load_rig().raw)
    sim = data["sim"]
    for k in ("quaternion_noise_deg", "heading_drift_deg_per_min", "packet_loss"):
        sim[k] = 0.0
    sim["burst_loss_probability"] = 0.0
    sim["upper_arm_mounting_error_deg"] = sim["forearm_mounting_error_deg"] = 0.0
    return rig_for("improved", parse_rig(data, "quiet"))


def test_feedforward_with_a_perfect_model_tracks_a_quintic_to_near_zero_error(tmp_path):
    rig = _quiet_rig()
    # the shoulder from pi/2 to pi/4 and the elbow to 30 deg: both within reach
    from host.geometry.kinematics import forward

    g = rig.geometry
    xyz = tuple(
        float(v) for v in forward(math.pi / 4, math.radians(30.0), g.upper_arm_m, g.forearm_m)
    )
    res = run_lockstep(xyz, rig=rig, seed=5, log_folder=tmp_path / "run")
    assert res.run.exit_code == 0, res.run.exit_reason
    import json

    meta = json.loads((tmp_path / "run" / "run.json").read_text())
    t0 = meta["trajectory_start_s"] + (res.t0_s or 0.0)
    t_end = t0 + meta["trajectory_duration_s"] + 2.0
    from host.geometry.trajectory import QuinticTrajectory

    path = QuinticTrajectory(
        np.array(rig.start_pose()),
        np.array([math.pi / 4, math.radians(30.0)]),
        meta["trajectory_duration_s"],
    )
    keep = (res.t_s >= t0) & (res.t_s <= t_end)
    want = path.sample(np.clip(res.t_s[keep] - t0, 0.0, path.duration_s))[0]
    err = np.degrees(want - res.theta_rad[keep])
    rms = np.sqrt(np.mean(err**2, axis=0))
    assert rms[0] < 0.5 and rms[1] < 0.5, rms  # the paper's PD: several degrees
    assert np.max(np.abs(err[-50:])) < 0.6


def test_the_controller_is_deterministic_for_a_seed(tmp_path):
    rig = rig_for("improved", load_rig())
    a = run_lockstep("P4", rig=rig, seed=11, log_folder=tmp_path / "a")
    b = run_lockstep("P4", rig=rig, seed=11, log_folder=tmp_path / "b")
    c = run_lockstep("P4", rig=rig, seed=12, log_folder=tmp_path / "c")

    def rows(name):
        lines = (tmp_path / name / "telemetry.csv").read_text().splitlines()
        return [",".join(x for i, x in enumerate(r.split(",")) if i != 1) for r in lines]

    assert rows("a") == rows("b")
    assert np.array_equal(a.theta_rad, b.theta_rad)
    assert not np.array_equal(a.theta_rad, c.theta_rad)  # the seed does matter


def test_perturbed_plant_scales_gain_and_damping_only():
    rig = load_rig()
    p = perturbed_plant(rig, 0.3, -0.3)
    for name in ("shoulder", "elbow"):
        a, b = rig.plant[name], p.plant[name]
        assert b.num[-1] == pytest.approx(a.num[-1] * 1.3)
        assert b.den[-2] == pytest.approx(a.den[-2] * 0.7)
        assert (b.den[0], b.den[-1]) == (a.den[0], a.den[-1])


def _improved_bench():
    b = Bench()
    b.hello()
    return b


@pytest.mark.parametrize(
    "over, code, field, element",
    [
        ({"p_band": (2.0, 60.0)}, "OUT_OF_RANGE", "p_band", 1),
        ({"ki": (float("nan"), 0.0)}, "NOT_FINITE", "ki", 0),
        ({"delay_ms": (20, 500)}, "OUT_OF_RANGE", "delay_ms", 1),
        ({"e_max": (2.0, 0.0)}, "OUT_OF_RANGE", "e_max", 0),
        ({"ctl_kind": (1, 7)}, "OUT_OF_RANGE", "ctl_kind", 1),
        ({"fill_ms": (50, 0)}, "BAD_CONFIG", "fill_ms", 1),
        ({"vent_ms": (0, 50)}, "BAD_CONFIG", "vent_ms", 0),
        ({"d_filter_ms": (30, 250)}, "BAD_CONFIG", "d_filter_ms", 1),
    ],
)
def test_the_board_refuses_improved_config_out_of_range_naming_the_field(
    over, code, field, element
):
    b = _improved_bench()
    fields = config_fields(rig_for("improved", load_rig()))
    assert codec.ERROR_NAMES and fields["ctl_kind"] == (1, 1)
    fields.update(over)
    frames = b.send("CONFIG", fields, check=False)
    errs = [f for f in frames if isinstance(f, codec.Frame) and f.msg == "ERROR"]
    assert len(errs) == 1, frames
    err = errs[0].fields
    names = [f[0] for f in codec.BY_NAME["CONFIG"].fields]
    assert codec.ERROR_NAMES[err["code"]] == code
    assert (names[err["field"]], err["element"]) == (field, element)
    assert b.fw.config is None


def test_the_board_refuses_a_stream_feedforward_out_of_range():
    b = _improved_bench()
    b.configure(rig_for("improved", load_rig()))
    b.send("ARM", {"joint_mask": 3})
    frames = b.send(
        "STREAM",
        {"meas": (15708, 0), "valid": 3, "setpoint": (15708, 0), "ff": (0, 10001)},
        raw=True,
        check=False,
    )
    err = [f for f in frames if isinstance(f, codec.Frame) and f.msg == "ERROR"][0].fields
    assert codec.ERROR_NAMES[err["code"]] == "OUT_OF_RANGE"
    assert codec.BY_NAME["STREAM"].fields[err["field"]][0] == "ff" and err["element"] == 1


def test_a_held_pose_moves_no_valve_and_the_two_chambers_never_inflate_together():
    b = _improved_bench()
    b.configure(rig_for("improved", load_rig()))
    b.send("ARM", {"joint_mask": 3})
    writes = []
    for k in range(300):
        # shoulder held at pi/2 (86.5 % in chamber 0), elbow asked up and down
        sp_e = 3000 if (k // 100) % 2 == 0 else 1000
        sp = (math.pi / 2, sp_e / RAD)
        b.stream(sp, sp, ff=(86.5, 30.0 if sp_e == 3000 else 10.0))
        b.tick()
        writes.append(b.hw.last)
    for pump, _vent in writes:
        assert not (pump[0] and pump[1])
    tail = writes[20:100]  # a constant setpoint met: nothing switches
    assert len({(bool(p[0]), bool(v[0]), bool(v[1])) for p, v in tail}) == 1


@pytest.fixture(scope="module")
def _interpreter():
    ensure_micropython()


def test_the_improved_tick_allocates_nothing_under_micropython(_interpreter):
    fields = config_fields(rig_for("improved", load_rig()))
    script = r"""
import micropython
from device.firmware import Firmware
from protocol import codec

class Hw:
    def write(self, pump, vent):
        pass
    def pressure(self, ch):
        return -1

sent = [0]
def send(b):
    sent[0] += 1

CONFIG = %r
CONFIG["session"] = 0x5E55
import device.firmware as _fwm
_fwm._rand16 = lambda: 0x5E55
fw = Firmware(Hw(), send, b"ABCDEFGH", 1)
now = 1000  # (the tick wrap is the scenario test's; 2**30 is no small int here)
def feed(data, now):
    for i in range(len(data)):
        fw.rx_byte(data[i], now)
feed(codec.encode_frame("HELLO", 1, 0, {"proto_hash": codec.protocol_hash(), "proto_version": codec.VERSION}), now)
feed(codec.encode_frame("CONFIG", 2, now, CONFIG), now)  # stamped as sent
feed(codec.encode_frame("ARM", 3, now, {"session": 0x5E55, "joint_mask": 3}), now)
frames = []
for k in range(40):
    # up, hold and down on both joints: fill, hold, relieve and the other chamber
    sp_s = 15708 - 400 * k if k < 30 else 3000
    sp_e = 300 * k if k < 20 else 2000
    ff_s = 8650 - 600 * k if k < 30 else -5000
    ff_e = 700 * k if k < 14 else 2000
    # stamped with the time it is fed at: the board ages data from the host's clock
    frames.append(codec.encode_frame("STREAM", 10 + k, 1010 + 10 * k, {"session": 0x5E55, "meas_age": (0, 0), "meas": (sp_s + 50, sp_e - 40),
        "valid": 3, "setpoint": (sp_s, sp_e), "ff": (ff_s, ff_e)}, raw=True))
modes = [0] * 8

def run(now):
    for k in range(40):
        now = (now + 10) & ((1 << 30) - 1)
        f = frames[k]
        for i in range(len(f)):
            fw.rx_byte(f[i], now)
        fw.tick(now)
        m = fw.ctl[0].mode * 4 + fw.ctl[1].mode * 2
        if fw.ctl[0].side > 0:
            m += 1
        modes[m] = 1

micropython.heap_lock()
run(now)
micropython.heap_unlock()
print("state", fw.state, "faults", fw.faults, "sent", sent[0] > 40)
print("modes", [m for m in range(8) if modes[m]])
""" % (fields,)
    out = run_micropython(script).splitlines()
    assert out[0] == "state 3 faults 0 sent True", out
    modes = eval(out[1].split(" ", 1)[1])
    # FILL and RELIEVE were both exercised on the shoulder, and both sides of it
    assert {m >> 2 for m in modes} == {0, 1} and {m & 1 for m in modes} == {0, 1}, modes


def test_the_feedforward_inverts_the_identified_model():
    # Driven open loop by the feedforward, the paper's elbow model (exactly discretised)
    # follows the quintic it was computed for.
    from host.geometry.trajectory import QuinticTrajectory
    from host.run.feedforward import Feedforward
    from host.sim.plant import JointModel

    rig = load_rig()
    p = rig.plant["elbow"]
    model = JointModel(p.num, p.den)
    path = QuinticTrajectory(np.array([0.0, 0.0]), np.array([0.0, math.radians(35.0)]), 0.8)
    ff = Feedforward(rig)
    dt = 0.001
    worst = 0.0
    for k in range(1500):
        t = k * dt
        q, qd, qdd = path.sample(min(t + dt / 2, path.duration_s))  # the step's midpoint
        if t >= path.duration_s:
            qd, qdd = qd * 0, qdd * 0
        model.step(dt, float(ff.input_pct(1, q[1], qd[1], qdd[1])))
        want = path.sample(min(t + dt, path.duration_s))[0][1]
        worst = max(worst, abs(math.radians(model.y) - want))
    assert worst < math.radians(0.05)
    assert ff.pressure_pct((0.0, 0.0), (0.0, 0.0), (0.0, -1e4))[1] == 0.0  # cannot pull


def test_the_campaign_compares_both_on_the_same_seeds_and_on_a_perturbed_arm(tmp_path):
    from host.campaign.runner import CampaignOptions, run_campaign
    from host.errors import UserError

    def camp(name, **kw):
        opts = CampaignOptions(
            out=str(tmp_path / name),
            targets=("P4",),
            reps=1,
            controllers=("paper", "improved"),
            jobs=1,
            progress=False,
            **kw,
        )
        m = run_campaign(opts).metrics
        per = {c: m["controllers"][c]["targets"]["P4"] for c in ("paper", "improved")}
        err = {c: np.mean(list(a["true"]["rms_achievable_deg"].values())) for c, a in per.items()}
        return m, err, {c: a["switches"] for c, a in per.items()}

    m, err, sw = camp("nominal")
    assert err["improved"] < 0.25 * err["paper"] and sw["improved"] < 0.2 * sw["paper"]
    m, err, sw = camp("weak", plant_error=(-0.3, -0.3))
    assert m["plant_error"] == {"gain": -0.3, "damping": -0.3}
    assert err["improved"] < 0.5 * err["paper"]
    with pytest.raises(UserError, match="lockstep and rp2040 engines only"):
        run_campaign(
            # not realtime: refused before any board starts
            CampaignOptions(out=str(tmp_path / "e"), engine="emulator", plant_error=(0.3, 0.3))
        )
