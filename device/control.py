"""The IMPROVED control law: feedforward, PI-D on a filtered measurement, a pressure servo.

The paper's PD (``device/pd.py``) saturates at a 1 degree error, so with a
tick or two of measurement delay it limit-cycles and the valves switch
almost every tick. This law leaves the work to the model instead:

- **Feedforward.** The host knows the trajectory and the identified plant,
  so it sends with each STREAM the chamber pressure that moves the joint
  along the setpoint (``ff``, signed % of the maximum pressure).
- **Feedback** only corrects what the model misses: a PI-D on the error
  between the setpoint of the measurement's age (``delay_ms`` ago: latency
  compensation) and the measurement, both low-passed alike with
  ``d_filter_ms`` (the IMU estimate is noisy), the derivative of that
  error filtered once more. The error is clipped to ``e_max`` (a far or
  unreachable target gets no kick) and P and I have a dead band
  (``e_band``). The integral is clamped (``i_max``), frozen while the output
  saturates in its direction and bled off by the excess (anti-windup): a
  target out of reach leaves no stored integral behind.
- **Pressure servo.** The joint's model input is its chamber pressure. A
  pump at duty d fills toward d, never past it; pump off and vent closed
  hold; only the vent lowers it. :class:`PressureEstimate` follows every
  channel from the duties the board itself writes (first-order fill and
  vent, ``fill_ms``/``vent_ms``). The desired pressure is reached in one
  tick (dead-beat fill or vent) and then held: a chamber stays in FILL (the
  pump at a duty the chamber has reached: no flow) or RELIEVE (the vent
  barely open) until the desired pressure leaves the estimate by more than
  ``p_band``. So a held pose switches no valve, and the single-acting
  elbow comes down through its vent, opened as far as the descent needs.

Integers only, like ``device/pd.py``: angles in 1e-4 rad (x8 inside the
filter), pressures and duties in 0.01 % (10000 = 100 %), gains as Q10/Q16
multipliers fixed at configure time, every product bounded below 2**30 so
it stays a small int on a 32-bit port; ``step`` allocates nothing.

    est = PressureEstimate(4)
    est.configure(ch, fill_ms=50, vent_ms=50, loop_hz=100)
    c = Improved()
    c.configure(kp, ki, kd, loop_hz, d_filter_ms, i_max, e_band, e_max, p_band,
                fill_ms, vent_ms, delay_ms, bidirectional, chan_a, chan_b, hi)
    c.reset(setpoint, measured)
    u = c.step(setpoint, measured, ff, est.p)   # as PD.step; c.relief: vent-only command
    est.update(pump, vent)                      # after every write of the outputs
"""

import math

from protocol import codec

try:
    from micropython import const
except ImportError:  # CPython

    def const(x):  # type: ignore[misc]  # same behaviour, simpler signature
        return x


FULL = codec.wire_limits(codec.field("TELEMETRY", "vent"))[1]  # 100 % in 0.01 % units
_Q = const(10)  # Q10 gains and filter coefficients
_M = const(3)  # the filtered measurement carries 3 extra bits
_QI = const(16)  # the integral accumulator's fraction bits
_P_MAX = const(20000)  # a P or D term beyond twice full scale is saturated anyway
_BOUND = const(0x10000000)  # 2**28
_G_MAX = const(51200)  # dead-beat fill gain cap (50, Q10)
_MAX_HISTORY = const(401)  # setpoints kept for the latency alignment
FILL = const(0)
RELIEVE = const(1)


def _alpha(tau_ms, loop_hz):
    # first-order filter coefficient per tick, Q10 (1.0 = no filter)
    if tau_ms <= 0:
        return 1 << _Q
    dt = 1000.0 / loop_hz
    a = int((1.0 - math.exp(-dt / tau_ms)) * (1 << _Q) + 0.5)
    return a if a > 0 else 1


class PressureEstimate:
    """Every channel's pressure (0.01 % of the maximum), from the duties the board writes."""

    def __init__(self, n_channels=4):
        self.p = [FULL] * n_channels  # unknown at boot: assume full, the safe state vents it
        self.fill_q = [_alpha(50, 100)] * n_channels
        self.vent_q = [_alpha(50, 100)] * n_channels

    def configure(self, ch, fill_ms, vent_ms, loop_hz):
        self.fill_q[ch] = _alpha(fill_ms, loop_hz)
        self.vent_q[ch] = _alpha(vent_ms, loop_hz)

    def update(self, pump, vent):
        """One tick of the outputs just written; allocates nothing."""
        for ch in range(len(self.p)):
            p = self.p[ch]
            d = pump[ch]
            if d > p:  # the pump fills toward its duty and never past it
                p += ((d - p) * self.fill_q[ch] + 512) >> _Q
            v = vent[ch]
            if v > 0:  # the vent leaks in proportion to its opening (exact when fully open)
                p -= (((p * v) // FULL) * self.vent_q[ch] + 512) >> _Q
            self.p[ch] = p if p > 0 else 0


class Improved:
    """One joint's IMPROVED law; all state in small ints, no allocation in ``step``."""

    def __init__(self):
        self.kp_q = self.kd_q = self.ki_q = 0
        self.e_lim = self.d_lim = self.ei_lim = _BOUND
        self.alpha_q = 1 << _Q
        self.i_max = 0
        self.e_band = 0
        self.e_max = _BOUND
        self.p_band = 0
        self.fill_g = 1 << _Q
        self.vent_g = FULL
        self.bidir = 0
        self.a = 0
        self.b = 0
        self.hi = FULL
        self.lag = 0
        self.hist = [0]
        self.h_i = 0
        self.m_f = 0
        self.r_f = 0
        self.e_prev = 0
        self.d_f = 0
        self.i_acc = 0
        self.sat = 0  # +1 / -1: the last output was clipped high / low
        self.mode = FILL
        self.side = 1
        self.relief = 0  # a vent-only command (bidirectional RELIEVE), else 0
        self.u = 0

    def configure(
        self,
        kp,
        ki,
        kd,
        loop_hz,
        d_filter_ms,
        i_max,
        e_band,
        e_max,
        p_band,
        fill_ms,
        vent_ms,
        delay_ms,
        bidirectional,
        chan_a,
        chan_b,
        hi,
    ):
        """Gains in %/rad, %/(rad*s), %*s/rad; bands and i_max in wire units (floats allowed)."""
        # P [0.01 %] = kp / 100 * e [1e-4 rad]; e carries _M extra bits
        self.kp_q = int(kp / 100.0 * (1 << _Q) + 0.5)
        # D = kd / 100 * loop_hz * (delta m per tick)
        self.kd_q = int(kd / 100.0 * loop_hz * (1 << _Q) + 0.5)
        # I += ki / (100 * loop_hz) * e, accumulated with _QI fraction bits
        self.ki_q = int(ki / (100.0 * loop_hz) * (1 << (_QI - _M)) + 0.5)
        self.e_lim = (_P_MAX << (_Q + _M)) // self.kp_q if self.kp_q else _BOUND
        self.d_lim = (_P_MAX << (_Q + _M)) // self.kd_q if self.kd_q else _BOUND
        self.ei_lim = _BOUND // self.ki_q if self.ki_q else _BOUND
        self.alpha_q = _alpha(d_filter_ms, loop_hz)
        self.i_max = i_max
        self.e_band = e_band << _M
        self.e_max = (e_max << _M) if e_max > 0 else _BOUND
        self.p_band = p_band
        dt = 1000.0 / loop_hz
        g = 1.0 / (1.0 - math.exp(-dt / fill_ms))
        self.fill_g = int(g * (1 << _Q) + 0.5) if g < 50.0 else _G_MAX
        # a vent opening v removes about v / FULL * dt / vent_ms of the pressure per tick
        g = int(FULL * vent_ms / dt + 0.5)
        self.vent_g = g if g < _BOUND else _BOUND
        self.bidir = 1 if bidirectional else 0
        self.a = chan_a
        self.b = chan_b
        self.hi = hi
        n = int(delay_ms * loop_hz / 1000.0 + 0.5)
        n = n if n > 1 else 1
        self.hist = [0] * (n if n < _MAX_HISTORY else _MAX_HISTORY)

    def reset(self, setpoint, measured):
        """Start at this operating point: filters settled, no integral, no stored mode."""
        for i in range(len(self.hist)):
            self.hist[i] = setpoint
        self.h_i = 0
        self.m_f = measured << _M
        self.r_f = setpoint << _M
        self.e_prev = self.r_f - self.m_f
        self.d_f = 0
        self.i_acc = 0
        self.sat = 0
        self.mode = FILL
        self.side = 1
        self.relief = 0
        self.u = 0

    def step(self, setpoint, measured, ff, p):
        """One tick: ``ff`` and the result in 0.01 % units, ``p`` the channel pressure estimates."""
        # the setpoint as old as the measurement, through the measurement's filter
        h = self.hist
        i = self.h_i
        ref = h[i]
        h[i] = setpoint
        i += 1
        self.h_i = i if i < len(h) else 0
        a = self.alpha_q
        self.r_f += (((ref << _M) - self.r_f) * a) >> _Q
        self.m_f += (((measured << _M) - self.m_f) * a) >> _Q

        # the error, clipped; its derivative filtered once more
        e = self.r_f - self.m_f
        if e > self.e_max:
            e = self.e_max
        elif e < -self.e_max:
            e = -self.e_max
        self.d_f += ((e - self.e_prev - self.d_f) * a) >> _Q
        self.e_prev = e
        eb = self.e_band
        if e > eb:
            e -= eb
        elif e < -eb:
            e += eb
        else:
            e = 0
        ep = e if -self.e_lim < e < self.e_lim else (self.e_lim if e > 0 else -self.e_lim)
        pt = (self.kp_q * ep) >> (_Q + _M)
        df = self.d_f
        df = df if -self.d_lim < df < self.d_lim else (self.d_lim if df > 0 else -self.d_lim)
        dt_ = (self.kd_q * df) >> (_Q + _M)  # (the error's rate: D damps, opposing no path)

        # integral: clamped, frozen into a saturated side
        if (e > 0 and self.sat <= 0) or (e < 0 and self.sat >= 0):
            ei = e if -self.ei_lim < e < self.ei_lim else (self.ei_lim if e > 0 else -self.ei_lim)
            self.i_acc += self.ki_q * ei
            lim = self.i_max << _QI
            if self.i_acc > lim:
                self.i_acc = lim
            elif self.i_acc < -lim:
                self.i_acc = -lim
        it = self.i_acc >> _QI

        hi = self.hi
        lo = -hi if self.bidir else 0
        q = ff + pt + it + dt_
        if q > hi:
            self.sat = 1
            if self.i_acc > 0:  # bleed the integral by the excess (back-calculation)
                x = q - hi
                x = x if x < self.i_max else self.i_max
                self.i_acc = self.i_acc - (x << _QI) if self.i_acc > (x << _QI) else 0
            q = hi
        elif q < lo:
            self.sat = -1
            if self.i_acc < 0:
                x = lo - q
                x = x if x < self.i_max else self.i_max
                self.i_acc = self.i_acc + (x << _QI) if -self.i_acc > (x << _QI) else 0
            q = lo
        else:
            self.sat = 0
        return self._servo(q, p)

    def _servo(self, q, p):
        """Desired signed pressure ``q`` -> the output (and ``relief``), with the hold band."""
        band = self.p_band
        side = self.side
        if self.bidir:
            if side > 0 and q < -band:
                side = -1
                self.mode = FILL
            elif side < 0 and q > band:
                side = 1
                self.mode = FILL
            self.side = side
            pc = p[self.a] if side > 0 else p[self.b]
        else:
            pc = p[self.a]
        qs = q * side
        if qs < 0:
            qs = 0
        if self.mode == FILL:
            if qs < pc - band:
                self.mode = RELIEVE
        elif qs > pc + band:
            self.mode = FILL
        self.relief = 0
        if self.mode == FILL:
            if qs > pc:
                d = pc + (((qs - pc) * self.fill_g) >> _Q)
                d = d if d < self.hi else self.hi
            else:
                d = qs  # the chamber holds more than this: no flow, no switch
            if d < 1:
                d = 1
            u = d * side
        else:
            if qs <= 0:
                v = FULL
            elif qs < pc:
                g = self.vent_g
                if pc - qs >= (pc * FULL) // g:
                    v = FULL
                else:
                    v = ((pc - qs) * g) // pc
                    if v < 1:
                        v = 1
            else:
                v = 1  # barely open: holds
            if self.bidir:
                self.relief = v * side
                u = 0
            else:
                u = -v
        self.u = u
        return u
