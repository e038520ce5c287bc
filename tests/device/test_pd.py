"""device.pd (fixed point) against a floating-point reference of the paper's eq. 7."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from device.pd import PD, U_MAX, check

DEG = 180.0 / math.pi
# device.pd feeds its derivative filter D limited to 2**28 * 0.01 % (26,800x full scale)
FILTER_INPUT_LIMIT = 2**28 / 100.0


def reference(kp, kd, hz, sps, ms, d_on_meas=False, tf_s=0.0, rate_pct_s=0.0):
    """u = Kp*e + Kd*de/dt in %, kp in %/rad, kd in %*s/rad, clipped to +/-100 %.

    Floating point throughout; the only fixed-point trait it shares is the limit on
    the derivative filter's input, far beyond any D a real joint produces.
    """
    dt = 1.0 / hz
    out = []
    prev_e = sps[0] - ms[0]
    prev_m = ms[0]
    d_f = 0.0
    u_prev = 0.0
    # the board holds the filter coefficient in Q10 (1/1024 steps)
    alpha = round(dt / (round(tf_s * 1000) / 1000 + dt) * 1024) / 1024 if tf_s > 0 else 1.0
    for sp, m in zip(sps, ms, strict=True):
        e = sp - m
        de = (prev_m - m) if d_on_meas else (e - prev_e)
        prev_e, prev_m = e, m
        d = kd * de / dt
        if tf_s > 0:
            d_f += alpha * (max(-FILTER_INPUT_LIMIT, min(FILTER_INPUT_LIMIT, d)) - d_f)
            d = d_f
        u = max(-100.0, min(100.0, kp * e + d))
        if rate_pct_s > 0:
            step = rate_pct_s * dt
            u = max(u_prev - step, min(u_prev + step, u))
        u_prev = u
        out.append(u)
    return out


def run_fixed(kp, kd, hz, sps, ms, d_on_meas=False, tf_s=0.0, rate_pct_s=0.0):
    pd = PD()
    pd.configure(kp, kd, hz, int(round(tf_s * 1000)), rate_pct_s, 1 if d_on_meas else 0)
    q = [round(x * 1e4) for x in sps]
    mq = [round(x * 1e4) for x in ms]
    pd.reset(q[0], mq[0])
    return [pd.step(s, m) / 100.0 for s, m in zip(q, mq, strict=True)]


angles = st.lists(st.floats(0.0, math.pi / 2), min_size=2, max_size=50)


@given(st.floats(0, 500), st.floats(0, 60), st.sampled_from([50, 100, 200]), angles, angles)
@settings(max_examples=300, deadline=None)
def test_matches_float_reference_on_quantised_inputs(kp_deg, kd_deg, hz, sps, ms):
    n = min(len(sps), len(ms))
    sps = [round(x * 1e4) / 1e4 for x in sps[:n]]
    ms = [round(x * 1e4) / 1e4 for x in ms[:n]]
    kp, kd = kp_deg * DEG, kd_deg * DEG
    ref = reference(kp, kd, hz, sps, ms)
    got = run_fixed(kp, kd, hz, sps, ms)
    for r, g in zip(ref, got, strict=True):
        # 0.01 % output resolution plus the Q10 rounding of the gains
        assert abs(r - g) <= 0.02 + 1e-3 * abs(r) + 1e-3 * 100, (r, g)


wide = st.lists(st.floats(-3.2, 3.2), min_size=2, max_size=30)


@given(
    # gains from 1 %/deg (coarser ones lose relative precision to the Q10 rounding) to the
    # wire's maximum
    st.one_of(st.just(0.0), st.floats(100, 1e5)),
    st.one_of(st.just(0.0), st.floats(10, 1e4)),
    st.sampled_from([10, 100, 1000]),
    wide,
    wide,
    st.booleans(),
    st.sampled_from([0.0, 0.03]),
)
@settings(max_examples=400, deadline=None)
def test_huge_opposing_terms_sum_as_eq_7_says(kp, kd, hz, sps, ms, d_on_meas, tf_s):
    # Both terms far beyond full scale and of opposite signs: the output is still the
    # clipped sum of eq. 7, not a cancellation of two limited terms.
    n = min(len(sps), len(ms))
    sps = [round(x * 1e4) / 1e4 for x in sps[:n]]
    ms = [round(x * 1e4) / 1e4 for x in ms[:n]]
    ref = reference(kp, kd, hz, sps, ms, d_on_meas, tf_s)
    got = run_fixed(kp, kd, hz, sps, ms, d_on_meas, tf_s)
    for r, g in zip(ref, got, strict=True):
        assert abs(r - g) <= 0.02 + 1e-3 * abs(r) + 1e-3 * 100, (r, g)


def test_paper_gains_fast_return_is_not_cancelled_to_zero():
    # As in the demo's returns to the start pose: the elbow 15 deg above its setpoint and
    # falling at 286 deg/s. P = -3196 %, D = +5074 %: the sum is +100 %, not the 0 % that
    # two opposing terms, each limited to 26x full scale, would cancel to.
    kp, kd = 213 * DEG, 27 * DEG
    sps, ms = [0.1078, 0.0906], [0.4025, 0.3525]
    got = run_fixed(kp, kd, 100, sps, ms)
    assert got[1] == 100.0 == reference(kp, kd, 100, sps, ms)[1]


def test_filtered_fast_return_is_not_overruled_by_a_limited_derivative():
    # The same return with a 30 ms derivative filter: the filter sees the exact D, which
    # outweighs P after a few ticks (a filter fed limited terms would stay at -100 %).
    kp, kd = 213 * DEG, 27 * DEG
    ms = [math.radians(35.0 - 2.86 * k) for k in range(8)]
    sps = [0.0] * 8
    got = run_fixed(kp, kd, 100, sps, ms, tf_s=0.03)
    ref = reference(kp, kd, 100, sps, ms, tf_s=0.03)
    assert all(abs(g - r) <= 0.2 for g, r in zip(got, ref, strict=True)), (got, ref)
    assert got[-1] == 100.0


def test_paper_gains_small_error():
    # Kp_e = 213 %/deg: 0.1 degree of error is 21.3 % PWM; on the wire 0.1 deg is 17e-4 rad.
    kp = 213 * DEG
    got = run_fixed(kp, 0.0, 100, [0.0, math.radians(0.1)], [0.0, 0.0])
    assert abs(got[1] - kp * 17e-4) <= 0.02


def test_saturates_at_full_scale_both_ways_even_for_extreme_errors():
    pd = PD()
    pd.configure(1e5, 1e4, 1000, 0, 0.0, 0)
    pd.reset(0, 0)
    assert pd.step(31416, -31416) == U_MAX
    assert pd.step(-31416, 31416) == -U_MAX


@given(angles, angles, st.floats(0.005, 0.2))
@settings(max_examples=100, deadline=None)
def test_derivative_filter_matches_reference(sps, ms, tf):
    n = min(len(sps), len(ms))
    sps = [round(x * 1e4) / 1e4 for x in sps[:n]]
    ms = [round(x * 1e4) / 1e4 for x in ms[:n]]
    tf = round(tf, 3)
    ref = reference(50 * DEG, 5 * DEG, 100, sps, ms, tf_s=tf)
    got = run_fixed(50 * DEG, 5 * DEG, 100, sps, ms, tf_s=tf)
    for r, g in zip(ref, got, strict=True):
        assert abs(r - g) <= 0.5 + 5e-3 * abs(r)


def test_derivative_on_measurement_ignores_setpoint_steps():
    sps = [0.0, 0.5, 0.5]
    ms = [0.0, 0.0, 0.0]
    on_err = run_fixed(0.0, 1.0, 100, sps, ms)
    on_meas = run_fixed(0.0, 1.0, 100, sps, ms, d_on_meas=True)
    assert on_err[1] == 50.0  # derivative kick: 1 %*s/rad * 0.5 rad / 0.01 s
    assert on_meas == [0.0, 0.0, 0.0]


def test_rate_limit_bounds_the_slew():
    got = run_fixed(1000 * DEG, 0.0, 100, [0.0] + [1.0] * 5, [0.0] * 6, rate_pct_s=1000.0)
    assert got == [0.0, 10.0, 20.0, 30.0, 40.0, 50.0]
    assert got == reference(1000 * DEG, 0.0, 100, [0.0] + [1.0] * 5, [0.0] * 6, rate_pct_s=1000.0)


def _float_filter(alpha, xs):
    y, out = 0.0, []
    for x in xs:
        y += alpha * (x - y)
        out.append(y)
    return out


@given(
    st.sampled_from([10, 100, 1000]),
    st.sampled_from([5, 30, 200, 1000, 2000]),
    st.lists(st.integers(-3000, 3000), min_size=1, max_size=8),
)
@settings(max_examples=100, deadline=None)
def test_filtered_derivative_follows_a_float_filter_and_settles_on_its_input(hz, tf_ms, steps):
    # kp = 0, kd such that D = de exactly (kd_q = 1024): the output is the filtered D alone.
    pd = PD()
    pd.configure(0.0, 100.0 / hz, hz, tf_ms, 0.0, 1)
    if pd.alpha_q < 1 or check(0.0, 100.0 / hz, hz, tf_ms, 0.0) is not None:
        return
    pd.reset(0, 0)
    m, d_in, got = 0, [], []
    for s in steps:  # each level of de/dt held long enough to settle, then zero
        for _ in range(4000):
            m -= s
            d_in.append(s)
            got.append(pd.step(0, m))
    for _ in range(12 * 1024 // pd.alpha_q + 10):  # 12 time constants of de/dt = 0
        d_in.append(0)
        got.append(pd.step(0, m))
    ref = _float_filter(pd.alpha_q / 1024, d_in)
    # the float filter with the board's Q10 coefficient, to within 1 unit (0.01 %)
    assert all(abs(g - max(-U_MAX, min(U_MAX, r))) <= 1.0 for g, r in zip(got, ref, strict=True))
    assert abs(ref[-1]) < 0.1 and got[-1] == 0  # settled on zero: nothing held with no error


def test_filtered_derivative_does_not_stall_below_its_input():
    # alpha = 10/1024 (1 s filter at 100 Hz): integer floor rounding stalled up to 102
    # units (1.02 % PWM) short from below, forever, with zero error.
    pd = PD()
    pd.configure(0.0, 1.0, 100, 1000, 0.0, 1)
    pd.reset(0, 0)
    pd.step(0, 300)  # a measurement jump: a large negative D kick
    for _ in range(3000):
        u = pd.step(0, 300)
    assert u == 0


@pytest.mark.parametrize(
    "args, field",
    [
        ((0.04, 0.0, 100, 0, 0.0), "kp"),  # below 1/2048 of 0.01 % per 1e-4 rad
        ((100.0, 0.0004, 100, 0, 0.0), "kd"),
        ((100.0, 1.0, 1000, 10000, 0.0), "d_filter_ms"),  # alpha rounds to 0
        ((100.0, 1.0, 1000, 0, 0.5), "rate_limit"),  # 0.0005 units per tick
        ((100.0, 1.0, 1000, 0, 0.0), None),
        ((100.0, 1.0, 1000, 2000, 1.0), None),  # 1 %/s at 1 kHz is held
        ((100.0, 1.0, 10, 0, 1e6), None),  # a limit that never binds: off
    ],
)
def test_settings_the_fixed_point_cannot_hold_are_named(args, field):
    bad = check(*args)
    assert (bad[0] if bad else None) == field


@pytest.mark.parametrize("hz, rate", [(1000, 1.0), (1000, 3.3), (100, 7.77), (10, 250.0)])
def test_a_slow_slew_limit_holds_its_configured_rate(hz, rate):
    # at 1 kHz a 1 %/s limit is 0.1 units per tick: rounding it up to one unit made it 10 %/s
    pd = PD()
    pd.configure(1e5, 0.0, hz, 0, rate, 0)
    pd.reset(0, 0)
    out = [pd.step(10000, 0) for _ in range(hz * 3)]  # 3 s of full demand
    for k, u in enumerate(out, start=1):
        want = min(rate * 100 * k / hz, U_MAX)
        assert abs(u - want) <= 1 + 0.01 * want
