"""Simulated plant: step responses against closed-form and scipy references, pressure, stops."""

from __future__ import annotations

import copy
import math
import time
from typing import Any

import numpy as np
import pytest
import scipy.signal

from host.rig import Rig, RigError, load_rig, parse_rig
from host.sim.plant import JointModel, PlantSim

CLOSED = (0.0, 0.0, 0.0, 0.0)
OPEN = (1.0, 1.0, 1.0, 1.0)


@pytest.fixture(scope="module")
def rig() -> Rig:
    return load_rig()


def modified_rig(rig: Rig, **changes: Any) -> Rig:
    """The paper rig with some keys replaced: changes={"plant.elbow.num": [..], ...}."""
    data = copy.deepcopy(rig.raw)
    for dotted, value in changes.items():
        *path, key = dotted.split(".")
        table = data
        for part in path:
            table = table[part]
        table[key] = value
    return parse_rig(data)


def second_order_step(t: np.ndarray, b0: float, a1: float, a0: float) -> np.ndarray:
    """Closed-form unit step response of b0/(s^2 + a1 s + a0), underdamped."""
    sigma = a1 / 2.0
    wd = math.sqrt(a0 - sigma**2)
    return (b0 / a0) * (1.0 - np.exp(-sigma * t) * (np.cos(wd * t) + sigma / wd * np.sin(wd * t)))


def run(sim: PlantSim, dt: float, n: int, pump: Any, vent: Any) -> np.ndarray:
    """Step n times; rows of (t, theta_s, theta_e, p0..p3)."""
    out = np.empty((n, 7))
    for i in range(n):
        sim.step(dt, pump, vent)
        out[i] = (sim.t_s, *sim.theta_rad, *sim.pressure_kpa)
    return out


@pytest.mark.parametrize(
    ("joint", "dt"), [("shoulder", 0.001), ("elbow", 0.001), ("shoulder", 0.0625), ("elbow", 0.01)]
)
def test_zoh_step_response_matches_closed_form(rig: Rig, joint: str, dt: float) -> None:
    plant = rig.plant[joint]
    model = JointModel(plant.num, plant.den)
    u = 100.0  # PWM %
    n = int(round(3.0 / dt))
    y = np.empty(n)
    for i in range(n):
        model.step(dt, u)
        y[i] = model.y
    t = dt * np.arange(1, n + 1)
    ref = u * second_order_step(t, plant.num[0], plant.den[1], plant.den[2])
    err = np.max(np.abs(y - ref))
    print(f"{joint} dt={dt}: max |error| vs closed form = {err:.2e} deg (peak {ref.max():.2f})")
    assert err < 1e-9 * max(1.0, ref.max())


def test_dc_gain_is_the_paper_models(rig: Rig) -> None:
    assert JointModel(rig.plant["elbow"].num, rig.plant["elbow"].den).dc_gain == pytest.approx(
        16.11 / 36.88
    )
    assert JointModel([1.0], [1.0, 0.0]).dc_gain == math.inf


def test_improper_transfer_function_is_refused() -> None:
    with pytest.raises(RigError, match=r"\[plant.elbow\] num .*strictly proper"):
        JointModel([1.0, 2.0, 3.0], [1.0, 2.0, 3.0], name="elbow")


@pytest.mark.parametrize(
    ("channel", "duty", "sign"), [(0, 0.5, 1.0), (1, 0.5, -1.0), (2, 0.6, 1.0)]
)
def test_step_through_pressure_fill_matches_scipy(
    rig: Rig, channel: int, duty: float, sign: float
) -> None:
    """Pump at a constant duty, vent closed: pressure fills first-order, the TF follows.

    Reference: scipy.signal.step of (100 * duty) * G(s) / (tau_fill s + 1), G from the rig.
    """
    sim = PlantSim.from_rig(rig)
    rest = (rig.plant["shoulder"].rest_rad, rig.plant["elbow"].rest_rad)
    sim.reset(rest)
    joint = "shoulder" if channel < 2 else "elbow"
    j = 0 if joint == "shoulder" else 1
    pump = [0.0] * 4
    pump[channel] = duty
    dt = 0.001
    out = run(sim, dt, 4000, pump, CLOSED)
    tau = rig.pressure.fill_time_constant_s
    num = np.asarray(rig.plant[joint].num) * 100.0 * duty * sign
    den = np.polymul(rig.plant[joint].den, [tau, 1.0])
    # lsim-based: T[0] is the initial time, so start the reference at t = 0.
    _, y_ref = scipy.signal.step((num, den), T=np.concatenate(([0.0], out[:, 0])))
    y_ref = y_ref[1:]
    y = np.degrees(out[:, 1 + j] - rest[j])
    err = np.max(np.abs(y - y_ref))
    print(f"channel {channel} duty {duty}: max |error| vs scipy.signal.step = {err:.2e} deg")
    assert err < 1e-3
    p_ref = duty * rig.board.max_pressure_kpa * (1.0 - np.exp(-out[:, 0] / tau))
    assert np.max(np.abs(out[:, 3 + channel] - p_ref)) < 1e-9
    others = [c for c in range(4) if c != channel]
    assert np.all(out[:, [3 + c for c in others]] == 0.0)


def test_result_does_not_depend_on_step_size(rig: Rig) -> None:
    ends = []
    for dt in (0.0005, 0.001, 0.01):
        sim = PlantSim.from_rig(rig)
        sim.reset((math.pi / 4, 0.0))
        run(sim, dt, int(round(0.5 / dt)), (0.3, 0.0, 0.8, 0.0), CLOSED)
        run(sim, dt, int(round(0.5 / dt)), (0.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
        ends.append(np.degrees(sim.theta_rad))
    spread = np.max(np.ptp(np.array(ends), axis=0))
    print(f"end-angle spread over dt in (0.5, 1, 10) ms: {spread:.2e} deg")
    assert spread < 0.02


def test_duty_saturates_and_pressure_never_exceeds_the_board_maximum(rig: Rig) -> None:
    p_max = rig.board.max_pressure_kpa
    a = PlantSim.from_rig(rig)
    b = PlantSim.from_rig(rig)
    a.reset((math.pi / 4, 0.0))
    b.reset((math.pi / 4, 0.0))
    # 80 s: the elbow's envelope decays with 1/sigma = 7.4 s.
    ra = run(a, 0.01, 8000, (0.0, 0.0, 1.0, 0.0), CLOSED)
    rb = run(b, 0.01, 8000, (-0.5, 0.0, 1.7, 0.0), (-1.0, 0.0, -2.0, 0.0))
    assert np.array_equal(ra, rb)
    assert ra[:, 3:].max() <= p_max
    assert ra[-1, 5] == pytest.approx(p_max, abs=1e-9)
    # Settled at full duty: the paper model's DC gain times 100 % (about 43.7 deg above rest).
    elbow = rig.plant["elbow"]
    assert math.degrees(a.theta_rad[1]) == pytest.approx(
        100.0 * elbow.num[0] / elbow.den[2], abs=0.01
    )


def test_hold_keeps_pressure_and_vent_decays_it(rig: Rig) -> None:
    sim = PlantSim.from_rig(rig)
    sim.reset((math.pi / 4, 0.0))
    run(sim, 0.001, 1000, (0.0, 0.0, 0.8, 0.0), CLOSED)
    p0 = sim.pressure_kpa[2]
    held = run(sim, 0.001, 500, (0.0, 0.0, 0.0, 0.0), CLOSED)
    assert np.all(held[:, 5] == p0)
    for vent, label in ((1.0, "full"), (0.5, "half")):
        sim.reset((math.pi / 4, 0.0))
        run(sim, 0.001, 1000, (0.0, 0.0, 0.8, 0.0), CLOSED)
        p0 = sim.pressure_kpa[2]
        out = run(sim, 0.001, 800, CLOSED, (0.0, 0.0, vent, 0.0))
        tau = rig.pressure.vent_time_constant_s / vent
        ref = p0 * np.exp(-(out[:, 0] - 1.0) / tau)
        assert np.max(np.abs(out[:, 5] - ref)) < 1e-9, label


def test_pump_against_open_vent_settles_at_the_flow_balance(rig: Rig) -> None:
    sim = PlantSim.from_rig(rig)
    run(sim, 0.01, 500, (0.0, 0.0, 0.9, 0.0), (0.0, 0.0, 0.4, 0.0))
    tf, tv = rig.pressure.fill_time_constant_s, rig.pressure.vent_time_constant_s
    expected = 0.9 * rig.board.max_pressure_kpa / (1.0 + 0.4 * tf / tv)
    assert sim.pressure_kpa[2] == pytest.approx(expected, rel=1e-9)


def test_venting_returns_toward_rest(rig: Rig) -> None:
    sim = PlantSim.from_rig(rig)
    sim.reset()  # start pose: shoulder held at pi/2, above its rest
    run(sim, 0.01, 400, CLOSED, OPEN)
    assert sim.theta_rad[0] == pytest.approx(rig.plant["shoulder"].rest_rad, abs=1e-4)
    assert max(sim.pressure_kpa) < 1e-6


def test_channel_directions_come_from_the_rig(rig: Rig) -> None:
    rest = rig.plant["shoulder"].rest_rad
    for directions, sign in (([1.0, -1.0], 1.0), ([-1.0, 1.0], -1.0)):
        r = modified_rig(rig, **{"plant.shoulder.channel_directions": directions})
        sim = PlantSim.from_rig(r)
        sim.reset((rest, 0.0))
        run(sim, 0.001, 300, (0.5, 0.0, 0.0, 0.0), CLOSED)
        assert sign * (sim.theta_rad[0] - rest) > math.radians(5)
        sim.reset((rest, 0.0))
        run(sim, 0.001, 300, (0.0, 0.5, 0.0, 0.0), CLOSED)
        assert sign * (sim.theta_rad[0] - rest) < -math.radians(5)


def test_channel_map_comes_from_the_rig(rig: Rig) -> None:
    r = modified_rig(rig, **{"actuators.elbow.channels": [3]})
    sim = PlantSim.from_rig(r)
    sim.reset((math.pi / 4, 0.0))
    run(sim, 0.001, 300, (0.0, 0.0, 1.0, 0.0), CLOSED)
    assert sim.theta_rad[1] == 0.0
    run(sim, 0.001, 300, (0.0, 0.0, 0.0, 1.0), CLOSED)
    assert sim.theta_rad[1] > math.radians(5)


def test_joint_stops_hold(rig: Rig) -> None:
    sim = PlantSim.from_rig(rig)
    sim.reset((rig.plant["shoulder"].rest_rad, 0.0))
    # Channel 0 at 100 %: the model alone would settle 52 deg above rest = 97 deg > pi/2.
    out = run(sim, 0.001, 3000, (1.0, 0.0, 1.0, 0.0), CLOSED)
    assert out[:, 1].max() <= rig.joints["shoulder"].max_rad
    assert sim.theta_rad[0] == rig.joints["shoulder"].max_rad
    assert sim.theta_rate_rad_s[0] == pytest.approx(0.0, abs=1e-12)
    # Vent the lightly damped elbow (zeta = 0.02): the free model would swing far below rest.
    out = run(sim, 0.001, 3000, (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0))
    assert out[:, 2].min() == rig.joints["elbow"].min_rad
    first = int(np.argmax(out[:, 2] == 0.0))
    # No rebound: the stop took the velocity. From rest, the residual (decaying) pressure
    # can lift the arm by at most twice the steady state of the input left at contact.
    elbow = rig.plant["elbow"]
    u_contact_pct = 100.0 * out[first, 5] / rig.board.max_pressure_kpa
    lift_bound = 2.0 * elbow.num[0] / elbow.den[2] * u_contact_pct
    assert 0.0 < np.degrees(np.max(out[first:, 2])) <= lift_bound
    # Off the stop again as soon as the actuator pushes away from it.
    run(sim, 0.001, 200, (0.0, 0.0, 1.0, 0.0), CLOSED)
    assert sim.theta_rad[1] > 0.0


def test_joint_stop_limits_come_from_the_rig(rig: Rig) -> None:
    r = modified_rig(rig, **{"joints.shoulder.max_rad": 1.2, "joints.shoulder.start_rad": 1.0})
    sim = PlantSim.from_rig(r)
    sim.reset((rig.plant["shoulder"].rest_rad, 0.0))
    out = run(sim, 0.001, 2000, (1.0, 0.0, 0.0, 0.0), CLOSED)
    assert out[:, 1].max() == 1.2


def test_reset_at_start_pose_is_an_equilibrium(rig: Rig) -> None:
    sim = PlantSim.from_rig(rig)
    assert sim.theta_rad == pytest.approx(rig.start_pose(), abs=1e-12)
    shoulder = rig.plant["shoulder"]
    need_pct = (
        math.degrees(rig.start_pose()[0] - shoulder.rest_rad) * shoulder.den[2] / shoulder.num[0]
    )
    assert sim.pressure_kpa[0] == pytest.approx(need_pct / 100 * rig.board.max_pressure_kpa)
    assert sim.pressure_kpa[1:] == (0.0, 0.0, 0.0)
    out = run(sim, 0.001, 1000, CLOSED, CLOSED)
    assert np.max(np.abs(out[:, 1:3] - np.array(rig.start_pose()))) < 1e-9
    assert sim.t_s == pytest.approx(1.0)
    sim.reset()
    assert sim.t_s == 0.0


def test_reset_refuses_what_the_arm_cannot_do(rig: Rig) -> None:
    sim = PlantSim.from_rig(rig)
    with pytest.raises(ValueError, match="elbow angle .* outside the joint stops"):
        sim.reset((1.0, -0.5))
    with pytest.raises(ValueError, match="elbow angle .* more than its actuator can hold"):
        sim.reset((1.0, math.radians(60)))  # 60 deg needs 137 % at the elbow
    with pytest.raises(ValueError, match="expected 2 joint angles"):
        sim.reset((1.0,))


def test_step_refuses_bad_inputs(rig: Rig) -> None:
    sim = PlantSim.from_rig(rig)
    with pytest.raises(ValueError, match="positive finite step"):
        sim.step(0.0, CLOSED, CLOSED)
    with pytest.raises(ValueError, match="expected 4 pump duties"):
        sim.step(0.001, (0.0, 0.0), CLOSED)
    with pytest.raises(ValueError, match="channel 1"):
        sim.step(0.001, (0.0, math.nan, 0.0, 0.0), CLOSED)


def test_units_come_from_the_rig(rig: Rig) -> None:
    """A TF from fraction to rad, scaled to be the same physics, gives the same motion."""
    scale = 100.0 * math.pi / 180.0
    r = modified_rig(
        rig,
        **{
            "plant.elbow.num": [rig.plant["elbow"].num[0] * scale],
            "plant.elbow.input_unit": "fraction",
            "plant.elbow.output_unit": "rad",
        },
    )
    a, b = PlantSim.from_rig(rig), PlantSim.from_rig(r)
    a.reset((math.pi / 4, 0.0))
    b.reset((math.pi / 4, 0.0))
    ra = run(a, 0.001, 2000, (0.0, 0.0, 0.7, 0.0), CLOSED)
    rb = run(b, 0.001, 2000, (0.0, 0.0, 0.7, 0.0), CLOSED)
    assert np.max(np.abs(ra[:, 2] - rb[:, 2])) < 1e-9
    assert ra[:, 2].max() > math.radians(10)


def test_input_noise_is_seeded_and_sized_as_configured(rig: Rig) -> None:
    r = modified_rig(rig, **{"sim.plant_input_noise_pct": 5.0})

    def trace(seed: int | None) -> tuple[np.ndarray, np.ndarray]:
        sim = PlantSim.from_rig(r, seed=seed)
        sim.reset((math.pi / 4, 0.0))
        th, u = [], []
        for _ in range(20000):
            sim.step(0.001, (0.0, 0.0, 0.5, 0.0), CLOSED)
            th.append(sim.theta_rad[0])
            u.append(sim.input_pct[0])
        return np.array(th), np.array(u)

    th1, u1 = trace(None)
    th2, _ = trace(None)
    th3, _ = trace(7)
    assert np.array_equal(th1, th2)
    assert not np.array_equal(th1, th3)
    assert np.std(u1) == pytest.approx(5.0, rel=0.2)
    # Without noise the shoulder would stay exactly at rest (its channels are closed).
    assert np.ptp(th1) > 0.0


def test_step_is_cheap_enough_for_1khz_real_time(rig: Rig) -> None:
    sim = PlantSim.from_rig(rig)
    n = 5000
    t0 = time.perf_counter()
    for i in range(n):
        sim.step(0.001, (0.2, 0.0, 0.5, 0.0), (0.0, 1.0, 0.0, 1.0) if i % 2 else CLOSED)
    per_step_us = (time.perf_counter() - t0) / n * 1e6
    print(f"PlantSim.step: {per_step_us:.1f} us per step")
    assert per_step_us < 300.0  # a 1 kHz thread needs < 1000 us; generous for a shared CI box


def test_jittered_real_time_steps_match_fixed_steps_and_hit_the_cache(rig: Rig) -> None:
    rng = np.random.default_rng(4)
    fixed, jittered = PlantSim.from_rig(rig), PlantSim.from_rig(rig)
    for sim in (fixed, jittered):
        sim.reset((math.pi / 4, 0.0))
    run(fixed, 0.001, 1500, (0.6, 0.0, 0.9, 0.0), CLOSED)
    dts = rng.uniform(0.0006, 0.0014, size=3000)
    dts *= 1.5 / dts.sum()  # the same 1.5 s in total
    for dt in dts:
        jittered.step(float(dt), (0.6, 0.0, 0.9, 0.0), CLOSED)
    assert jittered.t_s == pytest.approx(1.5, abs=1e-5)
    diff = np.degrees(np.max(np.abs(np.subtract(jittered.theta_rad, fixed.theta_rad))))
    print(f"jittered vs fixed 1 ms steps after 1.5 s: {diff:.1e} deg")
    assert diff < 0.01
    assert jittered.cached_step_sizes <= 81  # a 10 us grid over 0.6..1.4 ms
