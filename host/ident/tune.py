"""PD (and PID) gains for an identified joint model, at the board's loop rate and latency.

The paper tuned its PD gains with MATLAB's ``pidTuner`` (Fig. 6 bottom). This
is the same design, in the open, on the loop the board actually runs:

    result = tune(load_rig("my-rig.toml"), "elbow", bandwidth_rad_s=8.0, phase_margin_deg=60)
    result.kp_pct_per_deg, result.kd_pct_s_per_deg, result.phase_margin_deg

Loop (and why)
--------------
The board samples at ``Ts = 1 / [control] loop_hz``, holds its output for a
tick (zero-order hold) and computes ``u = kp e + kd (e_k - e_(k-1)) / Ts``
(``device/pd.py``: backward difference, derivative on error); the angle and the
setpoint it sees (one STREAM frame) are ``d`` ticks old (``latency_s``
rounded to whole ticks: the IMU sample, the host tick and the link). So the loop is, exactly::

    L(z) = (kp + kd (1 - z^-1) / Ts) * G_zoh(z) * z^-d

with ``G_zoh`` the exact zero-order-hold discretisation of the rig's
``[plant.<joint>]`` model (PWM % -> deg, so gains come out in %/deg).

Design (pidTuner's): the crossover frequency ``wc`` (the "bandwidth") and the
phase margin ``PM`` fix ``L(e^(j wc Ts)) = -e^(j PM)``: two real equations,
linear in ``kp`` and ``kd``, solved exactly. A settling time is met by
searching ``wc`` until the simulated linear step settles (2 %) in that time.
Margins are read from ``L`` on a dense frequency grid, refined by root
finding. PID gains are given too (integral zero a decade below ``wc``, same
crossover and margin) for a board that grows an integrator; the board runs PD.
The closed-loop step is simulated tick by tick with the output clipped to the
actuator's range (0..max duty for a single actuator, whose negative command
vents; +/-max duty for a bidirectional one): that is where a PD on a lightly
damped plant shows its limit cycles.

scipy and numpy do all of this in a few lines (``cont2discrete``, complex
polynomials, ``brentq``); python-control would add a dependency for the same
three operations, so it is not used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.optimize
import scipy.signal

from host.errors import UserError
from host.rig import JOINT_NAMES, Rig

_OUT_TO_DEG = {"deg": 1.0, "rad": 180.0 / math.pi}
_IN_PER_PCT = {"pct": 1.0, "fraction": 0.01}


def plant_pct_deg(rig: Rig, joint: str) -> tuple[np.ndarray, np.ndarray]:
    """The rig's model of ``joint`` as (num, den), PWM % in, degrees out, den monic."""
    if joint not in JOINT_NAMES:
        raise UserError(f"--joint {joint!r}: expected one of {', '.join(JOINT_NAMES)}")
    p = rig.plant[joint]
    k = _OUT_TO_DEG[p.output_unit] * _IN_PER_PCT[p.input_unit]
    den = np.asarray(p.den, dtype=float)
    return np.asarray(p.num, dtype=float) * k / den[0], den / den[0]


@dataclass(frozen=True)
class Loop:
    """The sampled loop of one joint (see the module docstring)."""

    num: np.ndarray
    den: np.ndarray
    ts: float
    delay_ticks: int

    @property
    def discrete(self) -> tuple[np.ndarray, np.ndarray]:
        numd, dend, _ = scipy.signal.cont2discrete((self.num, self.den), self.ts, method="zoh")
        return np.ravel(numd), np.ravel(dend)

    def plant_response(self, w: np.ndarray) -> np.ndarray:
        """G_zoh(e^(jwTs)) z^-d at angular frequencies ``w`` (rad/s)."""
        numd, dend = self.discrete
        z = np.exp(1j * np.asarray(w, dtype=float) * self.ts)
        return np.polyval(numd, z) / np.polyval(dend, z) * z ** (-self.delay_ticks)

    def controller_response(self, w: np.ndarray, kp: float, kd: float, ki: float = 0.0) -> Any:
        z = np.exp(1j * np.asarray(w, dtype=float) * self.ts)
        c = kp + kd * (1.0 - 1.0 / z) / self.ts
        if ki:
            c = c + ki * self.ts / (1.0 - 1.0 / z)  # backward-Euler integrator
        return c

    def response(self, w: np.ndarray, kp: float, kd: float, ki: float = 0.0) -> Any:
        return self.controller_response(w, kp, kd, ki) * self.plant_response(w)


def design(loop: Loop, wc: float, pm_deg: float, pid: bool = False) -> tuple[float, float, float]:
    """(kp, kd, ki) putting the crossover at ``wc`` with phase margin ``pm_deg``."""
    w = np.array([wc])
    target = -np.exp(1j * math.radians(pm_deg)) / loop.plant_response(w)[0]  # = C(wc)
    z = np.exp(1j * wc * loop.ts)
    dd = (1.0 - 1.0 / z) / loop.ts  # derivative operator
    ki = 0.0
    if pid:
        # integral zero a decade below crossover: ki = kp * wc / 10, then C is linear in kp, kd
        ii = loop.ts / (1.0 - 1.0 / z) * wc / 10.0
        a = np.array([[(1 + ii).real, dd.real], [(1 + ii).imag, dd.imag]])
        kp, kd = np.linalg.solve(a, [target.real, target.imag])
        ki = kp * wc / 10.0
    else:
        kd = target.imag / dd.imag
        kp = target.real - kd * dd.real
    return float(kp), float(kd), float(ki)


@dataclass
class Margins:
    crossover_rad_s: float | None
    phase_margin_deg: float | None
    phase_crossover_rad_s: float | None
    gain_margin_db: float | None


def margins(loop: Loop, kp: float, kd: float, ki: float = 0.0) -> Margins:
    """Gain crossover and phase margin, phase crossover and gain margin (first of each)."""
    nyq = math.pi / loop.ts
    w = np.geomspace(1e-3, nyq * 0.999, 4000)
    lw = loop.response(w, kp, kd, ki)
    mag = np.abs(lw)
    wc = pm = wpc = gm = None
    down = np.flatnonzero((mag[:-1] >= 1.0) & (mag[1:] < 1.0))
    if down.size:
        i = int(down[-1])
        wc = scipy.optimize.brentq(
            lambda x: abs(loop.response(np.array([x]), kp, kd, ki)[0]) - 1.0, w[i], w[i + 1]
        )
        ang = float(np.angle(loop.response(np.array([wc]), kp, kd, ki)[0], deg=True))
        pm = (ang + 180.0) % 360.0
        pm = pm - 360.0 if pm > 180.0 else pm
    ph = np.unwrap(np.angle(lw))
    cross = np.flatnonzero((ph[:-1] > -math.pi) & (ph[1:] <= -math.pi))
    if cross.size:
        i = int(cross[0])

        def phase(x: float) -> float:
            return float(np.interp(x, w, ph)) + math.pi

        wpc = scipy.optimize.brentq(phase, w[i], w[i + 1])
        gm = -20.0 * math.log10(abs(loop.response(np.array([wpc]), kp, kd, ki)[0]))
    return Margins(wc, pm, wpc, gm)


def simulate(
    loop: Loop,
    kp: float,
    kd: float,
    step_deg: float,
    t_end_s: float,
    u_lo: float = -math.inf,
    u_hi: float = math.inf,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-loop step from rest: (t, angle deg, command %) per board tick, output clipped."""
    n = int(round(t_end_s / loop.ts)) + 1
    a = np.concatenate(([1.0], loop.den[1:] / loop.den[0]))
    ss = scipy.signal.tf2ss(loop.num / loop.den[0], a)
    ad, bd, cd, _dd, _ = scipy.signal.cont2discrete(ss, loop.ts, method="zoh")
    ad_l, bd_l, cd_l = ad.tolist(), np.ravel(bd).tolist(), np.ravel(cd).tolist()
    x = [0.0] * len(ad_l)
    ys = np.zeros(n)
    us = np.zeros(n)
    e_prev = 0.0  # at rest on target until the step: the derivative kicks, as in the linear TF
    for k in range(n):
        ys[k] = sum(c * xi for c, xi in zip(cd_l, x, strict=True))
        # setpoint and angle reach the board together (one STREAM frame), both d ticks old
        e = step_deg - ys[k - loop.delay_ticks] if k >= loop.delay_ticks else 0.0
        u = kp * e + kd * (e - e_prev) / loop.ts
        e_prev = e
        u = min(max(u, u_lo), u_hi)
        us[k] = u
        x = [
            sum(r * xi for r, xi in zip(row, x, strict=True)) + b * u
            for row, b in zip(ad_l, bd_l, strict=True)
        ]
    return np.arange(n) * loop.ts, ys, us


def settling_time(t: np.ndarray, y: np.ndarray, target: float, tol: float = 0.02) -> float:
    """Time after which ``y`` stays within ``tol`` of ``target`` (inf if it never does).

    ``target`` is the response's own final value (as MATLAB's ``stepinfo``)."""
    out = np.abs(y - target) > tol * abs(target)
    if not out.any():
        return 0.0
    last = int(np.flatnonzero(out)[-1])
    if last >= len(t) - 1 or last >= 0.9 * len(t):
        return math.inf  # still outside near the end: not settled within the window
    # interpolate where the error last crosses the band
    e0, e1 = abs(y[last] - target), abs(y[last + 1] - target)
    band = tol * abs(target)
    frac = (e0 - band) / (e0 - e1) if e0 != e1 else 0.0
    return float(t[last] + frac * (t[last + 1] - t[last]))


@dataclass
class TuneResult:
    joint: str
    kp_pct_per_deg: float
    kd_pct_s_per_deg: float
    pid_kp_pct_per_deg: float
    pid_ki_pct_per_deg_s: float
    pid_kd_pct_s_per_deg: float
    crossover_rad_s: float | None
    phase_margin_deg: float | None
    phase_crossover_rad_s: float | None
    gain_margin_db: float | None
    settling_s_linear: float
    overshoot_pct_linear: float
    settling_s_saturated: float
    steady_state_error_pct: float
    loop_hz: float
    latency_s: float
    delay_ticks: int
    plant_num: list[float]
    plant_den: list[float]
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def _sim_window(loop: Loop, wc: float) -> float:
    return min(max(40.0 / wc, 2.0), 60.0)


def final_value(loop: Loop, kp: float) -> float:
    """The closed loop's steady output per unit step: a PD on a type-0 plant falls short."""
    l0 = kp * loop.num[-1] / loop.den[-1]
    return l0 / (1.0 + l0)


def _linear_settling(loop: Loop, kp: float, kd: float, wc: float) -> float:
    t, y, _u = simulate(loop, kp, kd, 1.0, _sim_window(loop, wc))
    if not np.all(np.isfinite(y)) or np.max(np.abs(y)) > 1e3:
        return math.inf
    return settling_time(t, y, final_value(loop, kp))


def tune(
    rig: Rig,
    joint: str,
    bandwidth_rad_s: float | None = None,
    settling_s: float | None = None,
    phase_margin_deg: float = 60.0,
    latency_s: float | None = None,
    step_deg: float = 20.0,
) -> TuneResult:
    """Gains for ``joint`` (see the module docstring); UserError if PD cannot do it."""
    num, den = plant_pct_deg(rig, joint)
    ts = 1.0 / rig.control.loop_hz
    if latency_s is None:
        latency_s = 2.0 / rig.control.stream_hz  # one IMU sample + one host tick
    d = max(0, int(round(latency_s / ts)))
    loop = Loop(num, den, ts, d)
    if not 0.0 < phase_margin_deg < 90.0:
        raise UserError(f"--phase-margin {phase_margin_deg:g}: expected above 0 and below 90")
    wn = math.sqrt(abs(den[-1])) if den.size >= 3 else abs(den[-1])
    nyq = math.pi / ts
    if settling_s is not None:
        wc = _search_settling(loop, settling_s, phase_margin_deg, nyq)
    else:
        wc = bandwidth_rad_s if bandwidth_rad_s is not None else 2.0 * wn
        if not 0.0 < wc < 0.5 * nyq:
            raise UserError(
                f"--bandwidth {wc:g} rad/s: expected above 0 and below half the board's "
                f"Nyquist frequency ({0.5 * nyq:.3g} rad/s at {rig.control.loop_hz:g} Hz)"
            )
    kp, kd, _ = design(loop, wc, phase_margin_deg)
    if kp < 0.0 or kd < 0.0:
        raise UserError(
            f"a PD cannot give {wc:.3g} rad/s with {phase_margin_deg:g} deg of phase margin "
            f"through {d * ts * 1000:.0f} ms of latency (kp {kp:.3g}, kd {kd:.3g}); "
            "a PD only adds phase lead: try another --bandwidth or a lower --phase-margin"
        )
    pkp, pkd, pki = design(loop, wc, phase_margin_deg, pid=True)
    m = margins(loop, kp, kd)
    t, y, _u = simulate(loop, kp, kd, 1.0, _sim_window(loop, wc))
    yf = final_value(loop, kp)
    act = rig.actuators[joint]
    u_hi = act.max_duty_pct
    u_lo = -u_hi if act.kind == "bidirectional" else 0.0
    ts_sat = simulate(loop, kp, kd, step_deg, _sim_window(loop, wc), u_lo, u_hi)
    notes = []
    jr = rig.joints[joint]
    if jr.derivative != "error" or jr.derivative_filter_s > 0 or jr.rate_limit_pct_per_s > 0:
        notes.append(
            "the design assumes the derivative on error, unfiltered, without a rate limit; "
            f"[joints.{joint}] sets otherwise"
        )
    return TuneResult(
        joint=joint,
        kp_pct_per_deg=kp,
        kd_pct_s_per_deg=kd,
        pid_kp_pct_per_deg=pkp,
        pid_ki_pct_per_deg_s=pki,
        pid_kd_pct_s_per_deg=pkd,
        crossover_rad_s=m.crossover_rad_s,
        phase_margin_deg=m.phase_margin_deg,
        phase_crossover_rad_s=m.phase_crossover_rad_s,
        gain_margin_db=m.gain_margin_db,
        settling_s_linear=settling_time(t, y, yf),
        overshoot_pct_linear=float(max(0.0, (np.max(y) / yf - 1.0) * 100.0)),
        settling_s_saturated=settling_time(ts_sat[0], ts_sat[1], step_deg * yf),
        steady_state_error_pct=100.0 * (1.0 - yf),
        loop_hz=rig.control.loop_hz,
        latency_s=d * ts,
        delay_ticks=d,
        plant_num=num.tolist(),
        plant_den=den.tolist(),
        notes=notes,
    )


def _search_settling(loop: Loop, target_s: float, pm: float, nyq: float) -> float:
    """The crossover whose linear step settles closest to ``target_s``.

    Settling time is not monotonic in the crossover (a lightly damped loop's
    last excursion out of the band jumps from one peak to the next), so the
    whole feasible range is scanned, then the best bracket refined by bisection.
    """
    grid = np.geomspace(0.05, 0.5 * nyq, 160)
    ws: list[float] = []
    st: list[float] = []
    for wc in grid:
        kp, kd, _ = design(loop, float(wc), pm)
        if kp >= 0 and kd >= 0:
            ws.append(float(wc))
            st.append(_linear_settling(loop, kp, kd, float(wc)))
    if not ws:
        raise UserError(f"--settling {target_s:g} s: no PD with {pm:g} deg of phase margin")
    err = [abs(v - target_s) for v in st]
    best = int(np.argmin(err))
    for i in sorted(range(len(ws) - 1), key=lambda k: min(err[k], err[k + 1])):
        if (st[i] - target_s) * (st[i + 1] - target_s) <= 0 and math.isfinite(st[i] + st[i + 1]):
            lo, hi = ws[i], ws[i + 1]
            lo_above = st[i] > target_s
            for _ in range(40):
                mid = math.sqrt(lo * hi)
                k = design(loop, mid, pm)
                above = _linear_settling(loop, k[0], k[1], mid) > target_s
                lo, hi = (mid, hi) if above == lo_above else (lo, mid)
            k = design(loop, lo, pm)
            a = _linear_settling(loop, k[0], k[1], lo)
            k = design(loop, hi, pm)
            b = _linear_settling(loop, k[0], k[1], hi)
            if min(abs(a - target_s), abs(b - target_s)) < err[best]:
                return lo if abs(a - target_s) <= abs(b - target_s) else hi
            break
    if err[best] > 0.05 * target_s:
        raise UserError(
            f"--settling {target_s:g} s: with {pm:g} deg of phase margin and "
            f"{loop.delay_ticks * loop.ts * 1000:.0f} ms of latency the closest a PD settles is "
            f"{st[best]:.3g} s (at {ws[best]:.3g} rad/s); ask for that, or use --bandwidth"
        )
    return ws[best]


def describe(r: TuneResult) -> str:
    def f(v: float | None, fmt: str = ".3g") -> str:
        return "-" if v is None else format(v, fmt)

    lines = [
        f"{r.joint}: PD kp = {r.kp_pct_per_deg:.4g} %/deg, kd = {r.kd_pct_s_per_deg:.4g} %*s/deg"
        f"   (board at {r.loop_hz:g} Hz, {r.latency_s * 1000:.0f} ms latency = "
        f"{r.delay_ticks} ticks)",
        f"PID (for reference; the board runs PD): kp = {r.pid_kp_pct_per_deg:.4g} %/deg, "
        f"ki = {r.pid_ki_pct_per_deg_s:.4g} %/(deg*s), kd = {r.pid_kd_pct_s_per_deg:.4g} %*s/deg",
        f"crossover {f(r.crossover_rad_s)} rad/s, phase margin {f(r.phase_margin_deg, '.1f')} deg; "
        f"phase crossover {f(r.phase_crossover_rad_s)} rad/s, gain margin "
        f"{f(r.gain_margin_db, '.1f')} dB",
        f"linear step: settles (2 % of its final value) in {r.settling_s_linear:.3g} s, "
        f"overshoot {r.overshoot_pct_linear:.1f} %, steady-state error "
        f"{r.steady_state_error_pct:.1f} % (PD, no integrator); with the output clipped: "
        f"{r.settling_s_saturated:.3g} s",
    ]
    lines += [f"note: {n}" for n in r.notes]
    return "\n".join(lines)


def plot(rig: Rig, r: TuneResult, step_deg: float, path: str) -> None:
    """Closed-loop step with and without output saturation, and the command (Fig. 6 bottom)."""
    from matplotlib.figure import Figure

    from host.figure import save_figure

    loop = Loop(np.asarray(r.plant_num), np.asarray(r.plant_den), 1.0 / r.loop_hz, r.delay_ticks)
    act = rig.actuators[r.joint]
    u_hi = act.max_duty_pct
    u_lo = -u_hi if act.kind == "bidirectional" else 0.0
    window = _sim_window(loop, r.crossover_rad_s or 1.0)
    t, y, u = simulate(loop, r.kp_pct_per_deg, r.kd_pct_s_per_deg, step_deg, window)
    ts_, ys, us = simulate(loop, r.kp_pct_per_deg, r.kd_pct_s_per_deg, step_deg, window, u_lo, u_hi)
    fig = Figure(figsize=(7, 5))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ax1.axhline(step_deg, color="k", lw=0.8, ls=":")
    ax1.plot(t, y, label="linear")
    ax1.plot(ts_, ys, label=f"output clipped to [{u_lo:g}, {u_hi:g}] %")
    ax1.set_ylabel("angle from rest (deg)")
    ax1.set_title(
        f"{r.joint}: kp {r.kp_pct_per_deg:.3g} %/deg, kd {r.kd_pct_s_per_deg:.3g} %s/deg; "
        f"PM {r.phase_margin_deg or math.nan:.0f} deg, GM {r.gain_margin_db or math.nan:.1f} dB",
        fontsize=9,
    )
    ax1.legend(fontsize=8)
    ax1.grid(True, alpha=0.3)
    ax2.plot(t, u, lw=0.8, label="linear")
    ax2.plot(ts_, us, lw=0.8, label="clipped")
    ax2.set_ylabel("command (PWM %)")
    ax2.set_xlabel("time (s)")
    ax2.grid(True, alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path)
