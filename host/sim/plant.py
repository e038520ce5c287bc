"""Simulated plant: per-channel actuator pressure and the paper's identified joint models.

The emulated board's PWM outputs drive this model; the simulated IMUs read its
joint angles. Every number comes from the rig file.

    sim = PlantSim.from_rig(load_rig())
    sim.reset()                                   # at rig.start_pose(), holding it
    sim.step(0.001, pump_duty=(0, 0, 1, 0), vent_open=(0, 1, 0, 1))
    theta_s, theta_e = sim.theta_rad

Model (and why)
---------------
*Pressure.* Each of the board's channels (pump i + vent valve i) has one
pressure state ``p`` in kPa, 0 <= p <= ``rig.board.max_pressure_kpa``
(``p_max``). With pump duty ``d`` (fraction) and vent opening ``v`` (fraction,
1 = fully open)::

    dp/dt = max(0, d * p_max - p) / tau_fill  -  v * p / tau_vent

A pump running at duty ``d`` fills toward ``d * p_max`` (a diaphragm pump's
stall pressure scales with its drive) and can never remove air; the vent leaks
toward 0 through the valve. Pump off with the vent closed holds the pressure.
The equation is linear inside each of its two regimes and a step never leaves
the regime it starts in, so it is integrated exactly.

*Joints.* The paper identified each joint's response to a PWM command
(eq. 9). Its input is therefore the PWM percent the paper measured, which in
steady state corresponds to the actuator pressure the pump reaches at that
duty. The model reads the TF input as the effective pressure command::

    u_j = sum over the joint's channels of direction_ch * (p_ch / p_max) * 100 %

(``* 1`` instead of ``* 100`` when ``rig.plant[j].input_unit == "fraction"``),
with ``direction_ch`` from ``rig.plant[j].channel_directions`` (shoulder
``[+1, -1]``: channel 0 raises theta, channel 1 lowers it). The TF output is
the angle away from ``rest_rad`` in ``output_unit`` (deg or rad). So an open
loop run at a constant duty reproduces the paper's identified step response,
delayed by the pressure's first-order fill, and venting returns the joint
toward rest. Optional input noise (``rig.sim.plant_input_noise_pct``, PWM %
standard deviation) is a seeded first-order Gauss-Markov process, so its
effect does not depend on the step size.

*Integration.* Each TF is realised in controllable canonical form and
discretised exactly for a zero-order-hold input (matrix exponential of the
augmented state matrix, cached per step size; step sizes are rounded to 10 us
with the remainder carried over, so a jittering real-time dt hits the cache).
The held input over a step is the step's mean pressure (exact for the
exponential pressure curve), so the result does not depend on the step size to
first order. Duty and vent inputs saturate at 0..1 like a PWM output.

*Joint stops.* ``rig.joints[j].min_rad``/``max_rad`` are mechanical stops: an
angle beyond one is put back onto it and the velocity into the stop is zeroed
(the state is projected, with the least change, onto "at the stop, at rest").

*Initial state.* :meth:`PlantSim.reset` puts the arm at rest at the requested
angles (default ``rig.start_pose()``) in equilibrium: each actuator holds the
steady-state pressure that keeps its joint there. The paper rig's shoulder
starts at pi/2 while its rest is pi/4, so channel 0 starts at about 86 % of
p_max; with pump off and vent closed the arm stays put, and with the vent open
(the board's safe state) it falls back toward rest, as the real arm would.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from host.rig import JOINT_NAMES, N_CHANNELS, Rig, RigError

_IN_SCALE = {"pct": 100.0, "fraction": 1.0}  # TF input units per unit pressure fraction
_OUT_TO_RAD = {"deg": math.pi / 180.0, "rad": 1.0}
_CACHE_MAX = 256  # distinct step sizes kept
# A real-time thread passes its measured dt, different every step. Steps are
# taken on a 10 us grid (the remainder carries to the next step, so time stays
# exact) so that a few cached discretisations serve them all.
_DT_QUANTUM_S = 1e-5


def _strip(coeffs: Sequence[float]) -> list[float]:
    out = [float(c) for c in coeffs]
    while len(out) > 1 and out[0] == 0.0:
        out.pop(0)
    return out


class JointModel:
    """One joint's transfer function, exactly discretised, with joint stops.

    State and matrices are plain Python lists: for 2 or 3 states that is several
    times cheaper per step than numpy, which matters at 1 kHz in real time.
    ``u`` is in the TF's input unit, ``y`` in its output unit.
    """

    def __init__(
        self,
        num: Sequence[float],
        den: Sequence[float],
        y_min: float = -math.inf,
        y_max: float = math.inf,
        name: str = "joint",
    ) -> None:
        n_c = _strip(num)
        d_c = _strip(den)
        n = len(d_c) - 1
        if n < 1:
            raise RigError(f"[plant.{name}] den = {list(den)}: must be of degree 1 or more")
        if len(n_c) - 1 >= n:
            raise RigError(
                f"[plant.{name}] num = {list(num)}: must be of lower degree than den "
                f"(a strictly proper transfer function)"
            )
        a0 = d_c[0]
        a = [c / a0 for c in d_c[1:]]  # s^n + a[0] s^(n-1) + ... + a[n-1]
        b = [0.0] * (n - len(n_c)) + [c / a0 for c in n_c]  # length n, highest power first
        # Controllable canonical form: x_i = z^(i), den(s) Z = U, Y = num(s) Z.
        A = np.zeros((n, n))
        A[: n - 1, 1:] = np.eye(n - 1)
        A[n - 1, :] = [-a[n - 1 - i] for i in range(n)]
        B = np.zeros(n)
        B[n - 1] = 1.0
        C = np.array([b[n - 1 - i] for i in range(n)])
        self.name = name
        self.n = n
        self._A = A
        self._B = B
        self._C = C
        self._c = C.tolist()
        self._ca = (C @ A).tolist()
        self.y_min = y_min
        self.y_max = y_max
        # Least-change projection onto {y = y_stop, dy/dt = 0} (just y for a 1st-order TF).
        m = np.vstack([C, C @ A]) if n >= 2 else C.reshape(1, n)
        self._m_pinv = np.linalg.pinv(m).tolist()
        self._cache: dict[float, tuple[list[list[float]], list[float]]] = {}
        self.x = [0.0] * n

    @property
    def dc_gain(self) -> float:
        """Steady-state output per unit input (inf for a TF with an integrator)."""
        a_last = -float(self._A[self.n - 1, 0])
        b_last = float(self._C[0])
        return b_last / a_last if a_last != 0.0 else math.inf

    def discrete(self, dt_s: float) -> tuple[list[list[float]], list[float]]:
        """(Ad, Bd) of the exact zero-order-hold discretisation for this step size."""
        hit = self._cache.get(dt_s)
        if hit is not None:
            return hit
        n = self.n
        aug = np.zeros((n + 1, n + 1))
        aug[:n, :n] = self._A * dt_s
        aug[:n, n] = self._B * dt_s
        e = scipy.linalg.expm(aug)
        res = (e[:n, :n].tolist(), e[:n, n].tolist())
        if len(self._cache) >= _CACHE_MAX:
            self._cache.clear()
        self._cache[dt_s] = res
        return res

    @property
    def cached_step_sizes(self) -> int:
        return len(self._cache)

    @property
    def y(self) -> float:
        return sum(c * xi for c, xi in zip(self._c, self.x, strict=True))

    @property
    def y_rate(self) -> float:
        """dy/dt of the unforced motion (exact for a TF whose numerator is a constant)."""
        return sum(c * xi for c, xi in zip(self._ca, self.x, strict=True))

    def step(self, dt_s: float, u: float) -> None:
        ad, bd = self.discrete(dt_s)
        x = self.x
        self.x = [
            sum(r * xi for r, xi in zip(row, x, strict=True)) + bi * u
            for row, bi in zip(ad, bd, strict=True)
        ]
        y = self.y
        if y > self.y_max:
            self._project(self.y_max)
        elif y < self.y_min:
            self._project(self.y_min)

    def _project(self, y_stop: float) -> None:
        target = [y_stop, 0.0]
        resid = [self.y - target[0], self.y_rate - target[1]][: len(self._m_pinv[0])]
        self.x = [
            xi - sum(p * r for p, r in zip(row, resid, strict=True))
            for xi, row in zip(self.x, self._m_pinv, strict=True)
        ]

    def steady_state(self, y: float) -> tuple[list[float], float]:
        """State and constant input that hold output ``y`` at rest (A x + B u = 0, C x = y)."""
        n = self.n
        lhs = np.zeros((n + 1, n + 1))
        lhs[:n, :n] = self._A
        lhs[:n, n] = self._B
        lhs[n, :n] = self._C
        rhs = np.zeros(n + 1)
        rhs[n] = y
        sol = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
        return sol[:n].tolist(), float(sol[n])


@dataclass(frozen=True)
class _JointSpec:
    name: str
    channels: tuple[int, ...]
    directions: tuple[float, ...]
    rest_rad: float
    in_scale: float  # TF input per unit pressure fraction (100 for "pct")
    out_to_rad: float
    min_rad: float
    max_rad: float


class PlantSim:
    """Both joints of the rig plus the board's four pressure channels.

    ``step`` is called from one thread (the emulator's plant thread or a
    lockstep loop); ``theta_rad``, ``pressure_kpa`` and ``t_s`` may be read from
    another: each is a tuple/float replaced in one assignment.
    """

    def __init__(
        self,
        specs: Sequence[_JointSpec],
        models: Sequence[JointModel],
        max_pressure_kpa: float,
        fill_time_constant_s: float,
        vent_time_constant_s: float,
        input_noise_pct: float = 0.0,
        noise_time_constant_s: float = 0.05,
        seed: int = 0,
        start_rad: Sequence[float] | None = None,
    ) -> None:
        self._specs = tuple(specs)
        self._models = tuple(models)
        self._p_max = float(max_pressure_kpa)
        self._tau_fill = float(fill_time_constant_s)
        self._tau_vent = float(vent_time_constant_s)
        self._noise_pct = float(input_noise_pct)
        self._noise_tau = float(noise_time_constant_s)
        self._seed = seed
        self._start = (
            tuple(start_rad) if start_rad is not None else tuple(s.rest_rad for s in specs)
        )
        self._rng = random.Random(seed)
        self._noise = [0.0] * len(self._specs)
        self._p = [0.0] * N_CHANNELS
        self._u_pct: tuple[float, ...] = (0.0,) * len(self._specs)
        self._carry_s = 0.0
        self.t_s = 0.0
        try:
            self.reset()
        except ValueError:  # an arm too weak to hold the start pose starts at rest
            self.reset(tuple(s.rest_rad for s in self._specs))

    @classmethod
    def from_rig(cls, rig: Rig, seed: int | None = None) -> PlantSim:
        """Build the plant from a rig; ``seed`` defaults to ``rig.sim.seed``."""
        specs = []
        models = []
        for name in JOINT_NAMES:
            plant = rig.plant[name]
            act = rig.actuators[name]
            joint = rig.joints[name]
            out_to_rad = _OUT_TO_RAD[plant.output_unit]
            specs.append(
                _JointSpec(
                    name=name,
                    channels=act.channels,
                    directions=plant.channel_directions,
                    rest_rad=plant.rest_rad,
                    in_scale=_IN_SCALE[plant.input_unit],
                    out_to_rad=out_to_rad,
                    min_rad=joint.min_rad,
                    max_rad=joint.max_rad,
                )
            )
            models.append(
                JointModel(
                    plant.num,
                    plant.den,
                    y_min=(joint.min_rad - plant.rest_rad) / out_to_rad,
                    y_max=(joint.max_rad - plant.rest_rad) / out_to_rad,
                    name=name,
                )
            )
        return cls(
            specs,
            models,
            max_pressure_kpa=rig.board.max_pressure_kpa,
            fill_time_constant_s=rig.pressure.fill_time_constant_s,
            vent_time_constant_s=rig.pressure.vent_time_constant_s,
            input_noise_pct=rig.sim.plant_input_noise_pct,
            noise_time_constant_s=rig.sim.plant_input_noise_time_constant_s,
            seed=rig.sim.seed if seed is None else seed,
            start_rad=rig.start_pose(),
        )

    # --- state ------------------------------------------------------------

    @property
    def theta_rad(self) -> tuple[float, float]:
        """Joint angles (shoulder, elbow), radians."""
        return self._theta  # type: ignore[return-value]

    @property
    def theta_rate_rad_s(self) -> tuple[float, ...]:
        """Joint angular velocities (shoulder, elbow), rad/s."""
        return tuple(
            m.y_rate * s.out_to_rad for m, s in zip(self._models, self._specs, strict=True)
        )

    @property
    def pressure_kpa(self) -> tuple[float, ...]:
        """Pressure of board channels 0..3, kPa."""
        return self._p_out

    @property
    def cached_step_sizes(self) -> int:
        """Most discretisations any joint holds (one per distinct 10 us step size seen)."""
        return max(m.cached_step_sizes for m in self._models)

    @property
    def input_pct(self) -> tuple[float, ...]:
        """Effective TF input of each joint over the last step, PWM % (noise included)."""
        return self._u_pct

    def reset(self, theta_rad: Sequence[float] | None = None) -> None:
        """Put the arm at rest at ``theta_rad`` (default: the rig's start pose), holding it.

        Each joint gets the equilibrium state and its actuator the steady
        pressure that holds that angle; time restarts at 0 and the noise
        generator is re-seeded, so a reset run repeats exactly. Raises
        ValueError for an angle outside the joint stops or one the actuator
        cannot hold.
        """
        target = tuple(float(t) for t in (self._start if theta_rad is None else theta_rad))
        if len(target) != len(self._specs):
            raise ValueError(f"theta_rad = {target}: expected {len(self._specs)} joint angles")
        pressures = [0.0] * N_CHANNELS
        for spec, model, th in zip(self._specs, self._models, target, strict=True):
            if not math.isfinite(th) or not spec.min_rad - 1e-9 <= th <= spec.max_rad + 1e-9:
                raise ValueError(
                    f"{spec.name} angle {th!r} rad: outside the joint stops "
                    f"[{spec.min_rad}, {spec.max_rad}]"
                )
            y = (th - spec.rest_rad) / spec.out_to_rad
            x, u = model.steady_state(y)
            frac = u / spec.in_scale  # pressure fraction the actuator must hold
            if abs(frac) > 1e-12:
                best = max(
                    range(len(spec.channels)),
                    key=lambda i: spec.directions[i] * math.copysign(1.0, frac),
                )
                direction = spec.directions[best]
                if direction * frac <= 0.0 or frac / direction > 1.0 + 1e-9:
                    raise ValueError(
                        f"{spec.name} angle {th:.4f} rad needs a steady input of "
                        f"{u:.4g} {'%' if spec.in_scale == 100.0 else ''}: more than its "
                        f"actuator can hold at max pressure"
                    )
                pressures[spec.channels[best]] = min(frac / direction, 1.0) * self._p_max
            model.x = x
        self._p = pressures
        self._p_out = tuple(pressures)
        self._rng = random.Random(self._seed)
        self._noise = [0.0] * len(self._specs)
        self._u_pct = (0.0,) * len(self._specs)
        self._carry_s = 0.0
        self.t_s = 0.0
        self._update_theta()

    def _update_theta(self) -> None:
        theta = []
        for spec, model in zip(self._specs, self._models, strict=True):
            th = spec.rest_rad + model.y * spec.out_to_rad
            theta.append(min(max(th, spec.min_rad), spec.max_rad))  # float round-off at a stop
        self._theta = tuple(theta)

    # --- dynamics -----------------------------------------------------------

    def step(self, dt_s: float, pump_duty: Sequence[float], vent_open: Sequence[float]) -> None:
        """Advance by ``dt_s`` with the given pump duties and vent openings (fractions, 4 each)."""
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s = {dt_s!r}: expected a positive finite step")
        if len(pump_duty) != N_CHANNELS or len(vent_open) != N_CHANNELS:
            raise ValueError(
                f"expected {N_CHANNELS} pump duties and {N_CHANNELS} vent openings, got "
                f"{len(pump_duty)} and {len(vent_open)}"
            )
        total = dt_s + self._carry_s
        dt_s = round(total / _DT_QUANTUM_S) * _DT_QUANTUM_S
        self._carry_s = total - dt_s
        if dt_s <= 0.0:
            return  # under half a quantum so far: taken with the next step
        p_max = self._p_max
        p_mean = [0.0] * N_CHANNELS
        p_new = [0.0] * N_CHANNELS
        for ch in range(N_CHANNELS):
            d = pump_duty[ch]
            v = vent_open[ch]
            if not (math.isfinite(d) and math.isfinite(v)):
                raise ValueError(f"channel {ch}: duty {d!r} / vent {v!r} is not finite")
            d = 0.0 if d < 0.0 else 1.0 if d > 1.0 else d
            v = 0.0 if v < 0.0 else 1.0 if v > 1.0 else v
            p = self._p[ch]
            p_set = d * p_max
            k_vent = v / self._tau_vent
            if p < p_set:
                k = 1.0 / self._tau_fill + k_vent
                p_inf = (p_set / self._tau_fill) / k
            else:
                k = k_vent
                p_inf = 0.0
            if k > 0.0:
                decay = math.exp(-k * dt_s)
                p_end = p_inf + (p - p_inf) * decay
                # Mean over the step of the exponential, for the zero-order-hold input.
                p_mean[ch] = p_inf + (p - p_inf) * (1.0 - decay) / (k * dt_s)
            else:
                p_end = p_mean[ch] = p
            p_new[ch] = min(max(p_end, 0.0), p_max)
        self._p = p_new
        self._p_out = tuple(p_new)

        u_pct = []
        for j, (spec, model) in enumerate(zip(self._specs, self._models, strict=True)):
            frac = 0.0
            for ch, direction in zip(spec.channels, spec.directions, strict=True):
                frac += direction * p_mean[ch] / p_max
            u = frac * spec.in_scale
            if self._noise_pct > 0.0:
                u += self._next_noise(j, dt_s) * spec.in_scale / 100.0
            u_pct.append(u * 100.0 / spec.in_scale)
            model.step(dt_s, u)
        self._u_pct = tuple(u_pct)
        self.t_s += dt_s
        self._update_theta()

    def _next_noise(self, j: int, dt_s: float) -> float:
        # Exact discretisation of a Gauss-Markov process with stationary std = noise_pct.
        a = math.exp(-dt_s / self._noise_tau)
        n = self._noise[j] * a + self._noise_pct * math.sqrt(1.0 - a * a) * self._rng.gauss()
        self._noise[j] = n
        return n
