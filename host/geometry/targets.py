"""The paper's target points (Table III) as data, and their check against the kinematics.

Each row holds the wrist coordinates exactly as printed (m, 4 decimals), the
joint angles and the trajectory type: ``Start`` (P0), ``BO`` (biceps only:
elbow moves), ``DO`` (deltoid only: shoulder moves), ``CM`` (both).

    >>> get_target("p5").theta_e_rad == math.pi / 2
    True

The joint angles are the truth. The printed coordinates of P1..P8 agree
with the forward kinematics for the paper's 70 mm links to within the
printing precision; P0 does not: the table gives (0, 0, 0.14), yet the
forward kinematics of its angles (pi/2, 0) is (0, 0.14, 0) -- see
:data:`P0_NOTE`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from host.errors import UserError
from host.geometry.kinematics import forward

TARGET_TYPES = ("Start", "BO", "DO", "CM")

# Coordinates are printed to 0.1 mm, so a correct row is off by at most
# sqrt(3) * 0.05 mm; anything above 0.1 mm is a disagreement.
CONSISTENCY_TOL_M = 1e-4

# Table III was computed for the paper's links, d_se = d_ew = 70 mm (Sec. III-A); a rig with
# other links moves every point, and its table rows no longer match.
TABLE_LINKS_M = (0.070, 0.070)

P0_NOTE = (
    "Table III lists P0 at (0, 0, 0.14) m, but the forward kinematics of its joint "
    "angles (pi/2, 0) is (0, 0.14, 0) m; the joint angles are used as the start pose."
)


@dataclass(frozen=True)
class Target:
    """One row of paper Table III."""

    name: str
    type: str
    xyz_paper_m: tuple[float, float, float]
    theta_s_rad: float
    theta_e_rad: float
    theta_s_label: str  # as printed, e.g. "pi/2"
    theta_e_label: str

    @property
    def joints_rad(self) -> tuple[float, float]:
        return (self.theta_s_rad, self.theta_e_rad)


_ANGLE = {"0": 0.0, "pi/4": math.pi / 4, "pi/2": math.pi / 2}


def _row(name: str, xyz: tuple[float, float, float], ts: str, te: str, kind: str) -> Target:
    return Target(name, kind, xyz, _ANGLE[ts], _ANGLE[te], ts, te)


# Paper Table III, "Desired Points for Trajectories and Joint Angles".
TARGETS: tuple[Target, ...] = (
    _row("P0", (0.0, 0.0, 0.1400), "pi/2", "0", "Start"),
    _row("P1", (0.0, 0.1195, 0.0495), "pi/2", "pi/4", "BO"),
    _row("P2", (0.0, 0.0700, 0.0700), "pi/2", "pi/2", "BO"),
    _row("P3", (0.0990, 0.0990, 0.0), "pi/4", "0", "DO"),
    _row("P4", (0.0845, 0.0845, 0.0495), "pi/4", "pi/4", "CM"),
    _row("P5", (0.0495, 0.0495, 0.0700), "pi/4", "pi/2", "CM"),
    _row("P6", (0.1400, 0.0, 0.0), "0", "0", "DO"),
    _row("P7", (0.1195, 0.0, 0.0495), "0", "pi/4", "CM"),
    _row("P8", (0.0700, 0.0, 0.0700), "0", "pi/2", "CM"),
)


def target_names() -> tuple[str, ...]:
    return tuple(t.name for t in TARGETS)


def get_target(name: str) -> Target:
    """The target called ``name`` (case-insensitive); UserError naming the valid names if none."""
    key = name.strip().upper()
    for t in TARGETS:
        if t.name == key:
            return t
    raise UserError(f"unknown target {name!r}: expected one of {', '.join(target_names())}")


@dataclass(frozen=True)
class TargetCheck:
    """A target's printed coordinates against the forward kinematics of its angles."""

    target: Target
    xyz_fk_m: tuple[float, float, float]
    residual_m: float
    consistent: bool


def check_target(
    target: Target, upper_arm_m: float, forearm_m: float, tol_m: float = CONSISTENCY_TOL_M
) -> TargetCheck:
    """Compare ``target.xyz_paper_m`` with FK of its joint angles for the given links."""
    fk = forward(target.theta_s_rad, target.theta_e_rad, upper_arm_m, forearm_m)
    residual = float(np.linalg.norm(fk - np.asarray(target.xyz_paper_m)))
    xyz = (float(fk[0]), float(fk[1]), float(fk[2]))
    return TargetCheck(target, xyz, residual, residual <= tol_m)


def check_all(upper_arm_m: float, forearm_m: float) -> list[TargetCheck]:
    return [check_target(t, upper_arm_m, forearm_m) for t in TARGETS]
