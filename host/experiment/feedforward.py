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
instead of at full speed into its limit), and within the actuator's range
(a single chamber cannot push below rest).

    ff = Feedforward(rig)
    ff.pressure_pct(q, qd, qdd)      # per joint, signed % of max pressure
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from host.errors import UserError
from host.rig import Rig

_OUT_PER_RAD = {"deg": 180.0 / math.pi, "rad": 1.0}
_PCT_PER_IN = {"pct": 1.0, "fraction": 100.0}


class Feedforward:
    """Model inversion per joint, from the rig's ``[plant.*]``, in wire order."""

    def __init__(self, rig: Rig) -> None:
        self._joints = []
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
                (p.rest_rad, _OUT_PER_RAD[p.output_unit], den, num[0] / p.den[0],
                 _PCT_PER_IN[p.input_unit], lo, hi)
            )  # fmt: skip

    def pressure_pct(
        self, q: Sequence[float], qd: Sequence[float], qdd: Sequence[float]
    ) -> tuple[float, ...]:
        """Per joint, the model's input (signed % of max pressure) for angle, rate, acceleration."""
        out = []
        for (rest, k, den, b, scale, lo, hi), y, yd, ydd in zip(
            self._joints, q, qd, qdd, strict=True
        ):
            u = (den[0] * ydd * k + den[1] * yd * k + den[2] * (y - rest) * k) / b * scale
            out.append(min(max(u, lo), hi))
        return tuple(out)
