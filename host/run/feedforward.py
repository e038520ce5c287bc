"""The IMPROVED law's feedforward: the chamber pressure that moves each joint along a path.

The rig's identified model of a joint (eq. 9, ``[plant.<joint>]``) maps the
chamber pressure (PWM %, the paper's reading) to the angle away from rest:
``den(s) y = num * u``. Inverted along a known path, with its velocity and
acceleration, it gives the input that tracks it::

    u(t) = (den[0] y'' + den[1] y' + den[2] y) / num     (y in the model's unit)

The host knows the trajectory and the model, so it sends this with each
STREAM and the board's tick stays small. It is evaluated
``feedforward_lead_s`` ahead (the board's tick phase and the chamber's
fill), for the path clipped to what the joint reaches at full pressure (a
target out of reach is approached as the physics allows, at full pressure,
instead of at full speed into its limit: a quintic to the reachable angle,
as fast as the actuator's pressure range allows but no slower than the
setpoint), and within the actuator's range (a single chamber cannot push
below rest).

    ff = Feedforward(rig)
    ff.pressure_pct(q, qd, qdd)      # per joint, signed % of max pressure
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from host.errors import UserError
from host.geometry.trajectory import QuinticTrajectory
from host.rig import Rig

_OUT_PER_RAD = {"deg": 180.0 / math.pi, "rad": 1.0}
_PCT_PER_IN = {"pct": 1.0, "fraction": 100.0}
_HEADROOM_PCT = 20.0  # the pump's approach to full pressure, allowed to lag this much


class Feedforward:
    """Model inversion per joint, from the rig's ``[plant.*]``, in wire order."""

    def __init__(self, rig: Rig) -> None:
        self._joints = []
        self._fill_s = rig.pressure.fill_time_constant_s
        self._vent_s = rig.pressure.vent_time_constant_s
        for j in rig.joint_list:
            p = rig.plant[j.name]
            num = [c for c in p.num]
            while len(num) > 1 and num[0] == 0.0:
                num.pop(0)
            den = [c / p.den[0] for c in p.den]
            if len(num) != 1 or len(den) > 3 or num[0] == 0.0:
                raise UserError(
                    f"[plant.{j.name}]: the improved controller's feedforward needs a "
                    f"constant numerator and a denominator of degree 1 or 2, got "
                    f"num = {list(p.num)}, den = {list(p.den)}"
                )
            den = [0.0] * (3 - len(den)) + den  # y'', y', y coefficients
            lo = -100.0 if rig.actuators[j.name].kind == "bidirectional" else 0.0
            hi = rig.actuators[j.name].max_duty_pct
            self._joints.append(
                (
                    p.rest_rad,
                    _OUT_PER_RAD[p.output_unit],
                    den,
                    num[0] / p.den[0],
                    _PCT_PER_IN[p.input_unit],
                    lo,
                    hi,
                )
            )

    def input_pct(self, j: int, y: Any, yd: Any, ydd: Any) -> Any:
        """Joint ``j``'s model input (% of max pressure, unclipped) at angle, rate, accel."""
        rest, k, den, b, scale, _lo, _hi = self._joints[j]
        return (den[0] * ydd * k + den[1] * yd * k + den[2] * (y - rest) * k) / b * scale

    def limits_pct(self, j: int) -> tuple[float, float]:
        """The pressure range joint ``j``'s actuator can hold (signed % of max)."""
        return self._joints[j][5], self._joints[j][6]

    def pressure_pct(
        self, q: Sequence[float] | np.ndarray, qd: Sequence[float] | np.ndarray, qdd: Any
    ) -> tuple[float, ...]:
        """Per joint, the model's input (signed % of max pressure) for angle, rate, acceleration."""
        out = []
        for j, (y, yd, ydd) in enumerate(zip(q, qd, qdd, strict=True)):
            lo, hi = self.limits_pct(j)
            out.append(min(max(float(self.input_pct(j, y, yd, ydd)), lo), hi))
        return tuple(out)

    def feasible_duration(self, j: int, path: QuinticTrajectory, shortest_s: float) -> float:
        """The shortest duration from ``shortest_s`` up to ``path``'s own whose input for joint
        ``j`` the chamber can follow: within the actuator's range, and rising no faster than
        the pump fills toward the top of it, falling no faster than the vent empties it."""
        lo, hi = self.limits_pct(j)
        d = max(shortest_s, 0.05)
        while d < path.duration_s:
            trial = QuinticTrajectory(path.q0, path.q1, d)
            t = np.linspace(0.0, d, 201)
            q, qd, qdd = trial.sample(t)
            u = self.input_pct(j, q[:, j], qd[:, j], qdd[:, j])
            rate = np.gradient(u, t)
            fill = (hi + _HEADROOM_PCT - np.abs(u)) / self._fill_s
            vent = np.abs(u) / self._vent_s
            grow = rate * np.sign(u)  # the magnitude's rate: a chamber fills or vents
            if (
                float(np.min(u)) >= lo - 0.5
                and float(np.max(u)) <= hi + 0.5
                and bool(np.all(grow <= fill + 1.0))
                and bool(np.all(-grow <= vent + 1.0))
            ):
                return d
            d += 0.01
        return path.duration_s
