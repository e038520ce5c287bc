"""The controllers a campaign can compare, each a rig as the board is configured for it.

A controller is a name, one line that says what it is, and a function that
turns the lab's rig into the rig whose CONFIG the board runs: the plant, the
sensors and every safety value stay the lab's; only the control law and its
gains change. ``paper`` is the rig's PD: on the paper rig, eq. 7 with the
gains of Sec. III-C. ``improved`` is the rig's ``[improved.*]`` law
(``device/control.py``), its model the rig's ``[plant.*]`` and ``[pressure]``.

    rig_for("paper", load_rig())
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

from host.errors import UserError
from host.rig import Rig


@dataclass(frozen=True)
class Controller:
    name: str
    description: str
    configure: Callable[[Rig], Rig]


CONTROLLERS: dict[str, Controller] = {
    c.name: c
    for c in (
        Controller(
            "paper",
            "the rig's PD as configured (paper rig: eq. 7, Kp 211/213 %/deg, Kd 15/27 %s/deg)",
            lambda rig: dataclasses.replace(
                rig, control=dataclasses.replace(rig.control, controller="pd")
            ),
        ),
        Controller(
            "improved",
            "the rig's [improved.*] law: feedforward from [plant.*], PI-D on a filtered "
            "measurement, pressure servo with a hold band (device/control.py)",
            lambda rig: dataclasses.replace(
                rig, control=dataclasses.replace(rig.control, controller="improved")
            ),
        ),
    )
}


def parse_controllers(text: str) -> list[str]:
    """``"paper,improved"`` -> names, each known and named once."""
    names = [n.strip().lower() for n in text.split(",") if n.strip()]
    if not names:
        raise UserError(f"--controller {text!r}: name at least one of {', '.join(CONTROLLERS)}")
    for n in names:
        if n not in CONTROLLERS:
            raise UserError(
                f"--controller {n!r}: unknown; expected one of {', '.join(CONTROLLERS)}"
            )
    if len(set(names)) != len(names):
        raise UserError(f"--controller {text!r}: a controller is named twice")
    return names


def rig_for(name: str, rig: Rig) -> Rig:
    """The rig the board is configured with for controller ``name``."""
    return CONTROLLERS[name].configure(rig)
