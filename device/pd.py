"""The paper's PD controller (eq. 7: u = Kp*e + Kd*de/dt) in allocation-free fixed point.

Angles are in the wire's 1e-4 rad units, the output in 0.01 % PWM units
(10000 = 100 %), clipped to +/-100 %. The rp2 port boxes every float result
on the heap, so the tick works in small integers only: each gain is a Q10
fixed-point multiplier, and each term is limited to +/-LIMIT (26x full
scale) before it is formed, so no product leaves MicroPython's small-int
range. When a limited term meets an opposing one, the sum is formed again
exactly (``_opposed``), and the derivative filter works on exact terms
(``_filtered``), so the output is eq. 7's, clipped. Options: derivative on
measurement instead of on error, a first-order filter on the derivative
term (fed D limited to 2**28, 26,800x full scale; its state kept in Q10 so
it settles on its input), and an output slew-rate limit (in Q10 per tick, its
fraction carried over, so the average rate is the configured one). ``check``
names a setting that the fixed point cannot hold as given.

    pd = PD()
    pd.configure(kp=12089.0, kd=859.4, loop_hz=100, d_filter_ms=0, rate_limit=0.0, d_on_meas=0)
    pd.reset(setpoint, measured)
    u = pd.step(setpoint, measured)       # 0.01 % units, +/-10000
"""

from protocol import codec

try:
    from micropython import const
except ImportError:  # CPython

    def const(x):  # type: ignore[misc]  # same behaviour, simpler signature
        return x


U_MAX = codec.wire_limits(codec.field("TELEMETRY", "u"))[1]  # 100 % in 0.01 % units
_SHIFT = const(10)  # Q10 gains
_LIMIT = const(262144)  # 2**18: a term beyond ~26x full scale is saturated anyway
_BIG = const(0x3FFFFFFF)
_BOUND = const(0x10000000)  # 2**28: two exact terms up to this add within small ints
_MASK = const(0x3FF)  # the Q10 fraction bits
_HALF = const(0x200)  # 0.5 in Q10
_RATE_MIN_Q = const(64)  # 1/16 unit per tick: the least slew limit held to 1 %


def _q(gain):
    # Gain in (0.01 % per 1e-4 rad) -> Q10 integer; done at configure time (floats allowed).
    return int(gain * (1 << _SHIFT) + 0.5)


def _alpha_q(loop_hz, d_filter_ms):
    # The derivative filter's coefficient T / (tau + T) in Q10; 1 << _SHIFT = no filter.
    if d_filter_ms <= 0:
        return 1 << _SHIFT
    dt = 1000.0 / loop_hz
    return int(dt / (d_filter_ms + dt) * (1 << _SHIFT) + 0.5)


def _rate_q(loop_hz, rate_limit):
    # The slew limit per tick in Q10 of 0.01 % units (0 = off). A limit of a full swing
    # (2 * U_MAX) per tick or more never binds: off, which also keeps it a small int.
    if rate_limit <= 0:
        return 0
    per_tick = rate_limit * 100.0 / loop_hz
    if per_tick >= 2 * U_MAX:
        return 0
    return int(per_tick * (1 << _SHIFT) + 0.5)


def check(kp, kd, loop_hz, d_filter_ms, rate_limit):
    """The first setting this controller cannot hold as given, as (field, value), or None.

    A gain that rounds to 0 in Q10 (below 1/2048 of 0.01 % per count), a filter
    coefficient that rounds to 0 (tau above ~2047 ticks), or a slew limit held to worse
    than 1 % (below 1/16 of 0.01 % per tick) would be silently another controller than
    the CONFIG_REPLY echoes: refused instead.
    """
    if kp > 0 and _q(kp / 100.0) == 0:
        return "kp", kp
    if kd > 0 and _q(kd / 100.0 * loop_hz) == 0:
        return "kd", kd
    if _alpha_q(loop_hz, d_filter_ms) < 1:
        return "d_filter_ms", d_filter_ms
    if rate_limit > 0 and rate_limit * 100.0 / loop_hz < 2 * U_MAX:
        if _rate_q(loop_hz, rate_limit) < _RATE_MIN_Q:
            return "rate_limit", rate_limit
    return None


def _lim(k_q):
    # The largest |x| for which k_q * x stays within _LIMIT << _SHIFT.
    return ((_LIMIT << _SHIFT) // k_q) if k_q > 0 else _BIG


def _exact(hi, lo, x):
    # (k_q * x) >> _SHIFT for k_q = hi << _SHIFT | lo, without forming k_q * x:
    # hi * x is a multiple of 2**_SHIFT away from k_q * x, so the floor is the same.
    return hi * x + ((lo * x) >> _SHIFT)


class PD:
    """One joint's PD loop; all state in small ints, no allocation in ``step``."""

    def __init__(self):
        self.kp_q = 0
        self.kd_q = 0
        self.kp_lim = _BIG
        self.kd_lim = _BIG
        # k_q split as hi << _SHIFT | lo, and the |x| up to which hi * x stays within _BOUND
        self.kp_hi = self.kp_lo = self.kd_hi = self.kd_lo = 0
        self.kp_big = self.kd_big = _BIG
        self.alpha_q = 1 << _SHIFT  # derivative filter coefficient, Q10 (1.0 = no filter)
        self.rate_q = 0  # max output change per tick, Q10 of 0.01 % units; 0 = off
        self.rate_cap = 0
        self.r_acc = 0  # slew allowance so far, Q10 (the fraction carries from tick to tick)
        self.d_on_meas = 0
        self.prev_e = 0
        self.prev_m = 0
        self.d_f = 0
        self.d_r = 0  # the filter state's Q10 fraction
        self.u = 0

    def configure(self, kp, kd, loop_hz, d_filter_ms, rate_limit, d_on_meas):
        """kp in %/rad, kd in %*s/rad, rate_limit in %/s (0 = off), d_filter_ms (0 = off)."""
        # P [0.01 %] = kp [%/rad] * 100 * e [1e-4 rad] * 1e-4 = kp / 100 * e
        self.kp_q = _q(kp / 100.0)
        # D = kd / 100 * (delta e per tick) * loop_hz
        self.kd_q = _q(kd / 100.0 * loop_hz)
        self.kp_lim = _lim(self.kp_q)
        self.kd_lim = _lim(self.kd_q)
        self.kp_hi, self.kp_lo = self.kp_q >> _SHIFT, self.kp_q & _MASK
        self.kd_hi, self.kd_lo = self.kd_q >> _SHIFT, self.kd_q & _MASK
        self.kp_big = (_BOUND // self.kp_hi) if self.kp_hi else _BIG
        self.kd_big = (_BOUND // self.kd_hi) if self.kd_hi else _BIG
        self.alpha_q = _alpha_q(loop_hz, d_filter_ms)
        if self.alpha_q < 1:
            self.alpha_q = 1  # check() refuses it; never divide the filter's input to nothing
        self.rate_q = _rate_q(loop_hz, rate_limit)
        self.rate_cap = self.rate_q + _MASK  # unused slew carries over by less than 1 unit
        self.r_acc = 0
        self.d_on_meas = d_on_meas

    def reset(self, setpoint, measured):
        """Start from rest at this operating point (no derivative kick, no slew memory)."""
        self.prev_e = setpoint - measured
        self.prev_m = measured
        self.d_f = 0
        self.d_r = 0
        self.r_acc = 0
        self.u = 0

    def _opposed(self, e, de, limited):
        """p + d formed exactly when a limited term meets an opposing one (rare, no allocation).

        The wire bounds kp to 1e5 %/rad and angles to +/-3.3 rad, so |P| < 2**26 always;
        only D (kd up to 1e4 %*s/rad at up to 1 kHz) can pass 2**28, and then it wins.
        """
        if de > self.kd_big or de < -self.kd_big:
            return U_MAX if de > 0 else -U_MAX
        if e > self.kp_big or e < -self.kp_big:
            return limited  # a gain beyond the wire's range
        return _exact(self.kp_hi, self.kp_lo, e) + _exact(self.kd_hi, self.kd_lo, de)

    def _filtered(self, e, de):
        """p + the filtered d, both at their exact scale (the filter must not see a limit).

        |d| <= 2**28 (beyond it, saturated there: it outweighs any P), so the filter's
        difference stays within 2**29 and is multiplied in two parts, floor for floor.
        """
        if de > self.kd_big:
            d = _BOUND
        elif de < -self.kd_big:
            d = -_BOUND
        else:
            d = _exact(self.kd_hi, self.kd_lo, de)
        # The state is d_f + d_r / 1024 (d_r in [0, 1024)): kept in Q10 so that it settles
        # on its input from either side (an integer state would stall up to 1023 / alpha
        # short of it from below). a * (d - state) = a * diff - a * d_r / 1024, with
        # diff = d - d_f; its Q10 low part stays small, the high part is formed as before.
        diff = d - self.d_f
        a = self.alpha_q
        low = self.d_r + (diff & _MASK) * a - ((a * self.d_r + _HALF) >> _SHIFT)
        self.d_f += (diff >> _SHIFT) * a + (low >> _SHIFT)
        self.d_r = low & _MASK
        if e > self.kp_big:
            return _BOUND  # a gain beyond the wire's range
        if e < -self.kp_big:
            return -_BOUND
        return _exact(self.kp_hi, self.kp_lo, e) + self.d_f + (self.d_r >> (_SHIFT - 1))

    def step(self, setpoint, measured):
        """One tick; returns the output in 0.01 % units, clipped to +/-U_MAX."""
        e = setpoint - measured
        if self.d_on_meas:
            de = self.prev_m - measured  # = de/dt for a constant setpoint, no setpoint kick
        else:
            de = e - self.prev_e
        self.prev_e = e
        self.prev_m = measured

        if self.alpha_q < (1 << _SHIFT):
            u = self._filtered(e, de)
        else:
            if e > self.kp_lim:
                p = _LIMIT
            elif e < -self.kp_lim:
                p = -_LIMIT
            else:
                p = (self.kp_q * e) >> _SHIFT
            if de > self.kd_lim:
                d = _LIMIT
            elif de < -self.kd_lim:
                d = -_LIMIT
            else:
                d = (self.kd_q * de) >> _SHIFT
            if (p ^ d) < 0 and (p == _LIMIT or p == -_LIMIT or d == _LIMIT or d == -_LIMIT):
                u = self._opposed(e, de, p + d)
            else:
                u = p + d
        if u > U_MAX:
            u = U_MAX
        elif u < -U_MAX:
            u = -U_MAX
        if self.rate_q:
            acc = self.r_acc + self.rate_q
            if acc > self.rate_cap:
                acc = self.rate_cap
            step = acc >> _SHIFT
            if u > self.u + step:
                u = self.u + step
            elif u < self.u - step:
                u = self.u - step
            c = u - self.u
            self.r_acc = acc - ((c if c > 0 else -c) << _SHIFT)
        self.u = u
        return u
