"""Reachable workspace of the wrist and a membership test for arbitrary points (paper Fig. 3).

The paper samples the joint ranges, computes wrist positions and approximates
the set with alpha shapes (Edelsbrunner & Muecke 1994). With two rigid links
and two joints the set is not a volume: it is a 2-D surface patch in 3-D, a
piece of a torus (the elbow circles the shoulder at radius ``d_se``; the wrist
circles the elbow at radius ``d_ew``). A 3-D alpha shape of such samples is a
sliver with (nearly) no volume, so "inside" would fail for exactly the points
that are reachable. Membership is therefore decided in two parts:

1. distance to the surface: inverse kinematics (eq. 3) maps a point to the
   joint angles of its nearest point on the full torus, and forward kinematics
   brings that point back; their distance is the distance to the surface, and
   it must be within ``tol_m``;
2. position on the surface: the joint angles are the surface's natural 2-D
   chart, and the reachable part of the chart is approximated by the alpha
   shape of the sampled joint angles. The point must fall inside it, or within
   ``tol_m`` (in 3-D) of its boundary.

For the paper's rectangular joint limits the alpha shape is the rectangle;
the construction earns its keep when the samples are not a rectangle (joint
pairs excluded by a comfort constraint, or measured poses), and it is what the
paper describes. It is built here from scipy's Delaunay triangulation, keeping
the triangles whose circumradius is below ``alpha``: about twenty lines on a
dependency the project already has, instead of the ``alphashape`` package,
which pulls in shapely and trimesh for the same 2-D construction.

    >>> ws = Workspace.from_limits(0.07, 0.07, (0.0, math.pi / 2), (0.0, math.pi / 2))
    >>> ws.contains((0.0495, 0.0495, 0.0700))          # Table III, P5
    True
    >>> print(ws.check((0.2, 0.0, 0.0)).reason)        # doctest: +ELLIPSIS
    60.0 mm off the reachable surface...
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import Delaunay

from host.geometry.kinematics import forward, inverse

DEFAULT_TOL_M = 0.5e-3  # Table III prints coordinates to 0.1 mm; half a millimetre is generous
DEFAULT_SAMPLES_PER_AXIS = 31


@dataclass(frozen=True)
class Membership:
    """Result of :meth:`Workspace.check`; true in a boolean context when the point is reachable."""

    inside: bool
    distance_m: float  # distance to the reachable patch (0 when on it)
    theta_s_rad: float  # joint angles of the nearest surface point (chart coordinates)
    theta_e_rad: float
    reason: str  # empty when inside

    def __bool__(self) -> bool:
        return self.inside


def _circumradius(pts: np.ndarray) -> np.ndarray:
    """Circumradius of each triangle in an (M, 3, 2) array."""
    a = np.linalg.norm(pts[:, 1] - pts[:, 2], axis=1)
    b = np.linalg.norm(pts[:, 0] - pts[:, 2], axis=1)
    c = np.linalg.norm(pts[:, 0] - pts[:, 1], axis=1)
    d1, d2 = pts[:, 1] - pts[:, 0], pts[:, 2] - pts[:, 0]
    area2 = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    with np.errstate(divide="ignore"):
        return np.where(area2 > 0, a * b * c / (2.0 * np.maximum(area2, 1e-300)), np.inf)


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from point p to each segment a[i]-b[i]."""
    ab = b - a
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / denom, 0.0, 1.0)
    return np.linalg.norm(a + t[:, None] * ab - p, axis=1)


class Workspace:
    """Alpha-shape approximation of the reachable wrist surface, built from joint samples.

    ``theta_s_rad``/``theta_e_rad`` are 1-D arrays of sampled joint pairs;
    ``alpha_rad`` is the largest circumradius (in the joint chart) of a kept
    Delaunay triangle, by default twice the typical sample spacing.
    """

    def __init__(
        self,
        theta_s_rad: Any,
        theta_e_rad: Any,
        upper_arm_m: float,
        forearm_m: float,
        alpha_rad: float | None = None,
        limits_rad: dict[str, tuple[float, float]] | None = None,
    ) -> None:
        chart = np.column_stack([np.ravel(theta_s_rad), np.ravel(theta_e_rad)]).astype(float)
        if chart.shape[0] < 3:
            raise ValueError("a workspace needs at least 3 joint samples")
        self.upper_arm_m = upper_arm_m
        self.forearm_m = forearm_m
        self.chart = chart
        self.points_m = forward(chart[:, 0], chart[:, 1], upper_arm_m, forearm_m)
        self.limits_rad = limits_rad
        self._tri = Delaunay(chart)
        simplices = self._tri.simplices
        radius = _circumradius(chart[simplices])
        if alpha_rad is None:
            edges = np.concatenate(
                [chart[simplices[:, i]] - chart[simplices[:, (i + 1) % 3]] for i in range(3)]
            )
            alpha_rad = 2.0 * float(np.median(np.linalg.norm(edges, axis=1)))
        self.alpha_rad = alpha_rad
        self._kept = radius <= alpha_rad
        self.triangles = simplices[self._kept]
        if len(self.triangles) == 0:
            raise ValueError(f"alpha = {alpha_rad} rad keeps no triangle; increase it")
        self.boundary_edges = self._boundary(self.triangles)
        ends = self.points_m[self.boundary_edges]
        self._edge_a, self._edge_b = ends[:, 0], ends[:, 1]

    @classmethod
    def from_limits(
        cls,
        upper_arm_m: float,
        forearm_m: float,
        shoulder_range_rad: tuple[float, float],
        elbow_range_rad: tuple[float, float],
        samples_per_axis: int = DEFAULT_SAMPLES_PER_AXIS,
    ) -> Workspace:
        """Sample the rectangle of joint limits on a regular grid."""
        ts, te = np.meshgrid(
            np.linspace(*shoulder_range_rad, samples_per_axis),
            np.linspace(*elbow_range_rad, samples_per_axis),
        )
        limits = {"shoulder": shoulder_range_rad, "elbow": elbow_range_rad}
        return cls(ts, te, upper_arm_m, forearm_m, limits_rad=limits)

    @classmethod
    def from_rig(cls, rig: Any, samples_per_axis: int = DEFAULT_SAMPLES_PER_AXIS) -> Workspace:
        """The workspace of a :class:`host.rig.Rig` (its geometry and joint limits)."""
        sh, el = rig.joints["shoulder"], rig.joints["elbow"]
        return cls.from_limits(
            rig.geometry.upper_arm_m,
            rig.geometry.forearm_m,
            (sh.min_rad, sh.max_rad),
            (el.min_rad, el.max_rad),
            samples_per_axis,
        )

    @staticmethod
    def _boundary(triangles: np.ndarray) -> np.ndarray:
        sides = [triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]
        edges = np.sort(np.concatenate(sides), axis=1)
        unique, counts = np.unique(edges, axis=0, return_counts=True)
        return unique[counts == 1]

    @property
    def area_m2(self) -> float:
        """Area of the triangulated surface (converges to the patch's area as sampling grows)."""
        p = self.points_m[self.triangles]
        return float(
            0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()
        )

    def _in_chart(self, q: np.ndarray) -> bool:
        simplex = int(self._tri.find_simplex(q[None, :])[0])
        return simplex >= 0 and bool(self._kept[simplex])

    def _limit_reason(self, ts: float, te: float) -> str:
        if self.limits_rad is None:
            return ""
        parts = []
        for joint, sym, value in (("shoulder", "theta_s", ts), ("elbow", "theta_e", te)):
            lo, hi = self.limits_rad[joint]
            if value < lo:
                parts.append(
                    f"needs {sym} = {value:.3f} rad ({math.degrees(value):.1f} deg), "
                    f"{lo - value:.3f} rad below the {joint} minimum {lo:.3f} rad"
                )
            elif value > hi:
                parts.append(
                    f"needs {sym} = {value:.3f} rad ({math.degrees(value):.1f} deg), "
                    f"{value - hi:.3f} rad above the {joint} maximum {hi:.3f} rad"
                )
        return "; ".join(parts)

    def check(self, xyz: Any, tol_m: float = DEFAULT_TOL_M) -> Membership:
        """Is the wrist point ``xyz`` (m) reachable, within ``tol_m``? The reason says why not."""
        p = np.asarray(xyz, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"xyz must be 3 finite numbers, got {xyz!r}")
        ts, te = inverse(p, self.upper_arm_m, self.forearm_m)
        q = np.array([ts, te])
        off_surface = float(np.linalg.norm(forward(ts, te, self.upper_arm_m, self.forearm_m) - p))
        in_chart = self._in_chart(q)
        if in_chart:
            distance = off_surface
        else:
            edge = float(np.min(_segment_distance(p, self._edge_a, self._edge_b)))
            distance = max(edge, off_surface)
        inside = distance <= tol_m
        reason = ""
        if not inside:
            parts = []
            if off_surface > tol_m:
                parts.append(
                    f"{off_surface * 1e3:.1f} mm off the reachable surface (the wrist is always "
                    f"{self.forearm_m * 1e3:.1f} mm from the elbow, which circles the shoulder "
                    f"at {self.upper_arm_m * 1e3:.1f} mm)"
                )
            limit = "" if in_chart else self._limit_reason(ts, te)
            if limit:
                parts.append(limit)
            elif not in_chart:
                parts.append(
                    f"outside the sampled workspace, {distance * 1e3:.1f} mm from its edge"
                )
            reason = "; ".join(parts)
        return Membership(inside, distance, ts, te, reason)

    def contains(self, xyz: Any, tol_m: float = DEFAULT_TOL_M) -> bool:
        """True when ``xyz`` is reachable within ``tol_m``; see :meth:`check` for the reason."""
        return bool(self.check(xyz, tol_m))
