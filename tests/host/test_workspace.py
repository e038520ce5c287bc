"""Workspace membership: on/off the surface, inside/outside the joint limits, and an
alpha shape that follows a non-convex sample set."""

from __future__ import annotations

import math

import numpy as np
import pytest

from host.geometry.kinematics import forward, position_jacobian
from host.geometry.targets import TARGETS
from host.geometry.workspace import Workspace
from host.rig import load_rig

RIG = load_rig()
D_SE, D_EW = RIG.geometry.upper_arm_m, RIG.geometry.forearm_m
HALF_PI = math.pi / 2


@pytest.fixture(scope="module")
def ws() -> Workspace:
    return Workspace.from_rig(RIG)


def _normal(ts: float, te: float) -> np.ndarray:
    j = position_jacobian(ts, te, D_SE, D_EW)
    n = np.cross(j[:, 0], j[:, 1])
    return n / np.linalg.norm(n)


def test_table_iii_points_are_inside(ws):
    for t in TARGETS:
        fk = forward(t.theta_s_rad, t.theta_e_rad, D_SE, D_EW)
        m = ws.check(fk)
        assert m and m.reason == "" and m.distance_m < 1e-9
        if t.name != "P0":
            assert ws.contains(t.xyz_paper_m)  # as printed, to 0.1 mm


def test_printed_p0_is_not_reachable(ws):
    m = ws.check(TARGETS[0].xyz_paper_m)
    assert not m
    # nearest point of the full torus: |(0, 0.14) - (d_se, 0)| - d_ew in the arm plane
    off = math.hypot(D_SE, 0.14) - D_EW
    assert f"{off * 1e3:.1f} mm off the reachable surface" in m.reason


def test_random_reachable_points_are_inside(ws):
    rng = np.random.default_rng(7)
    q = rng.uniform(0, HALF_PI, size=(300, 2))
    for p in forward(q[:, 0], q[:, 1], D_SE, D_EW):
        assert ws.contains(p, tol_m=1e-9)


def test_tolerance_along_the_surface_normal(ws):
    for ts, te in [(0.3, 0.4), (1.2, 1.0), (0.8, 0.1)]:
        p = forward(ts, te, D_SE, D_EW)
        n = _normal(ts, te)
        assert ws.contains(p + 0.4e-3 * n, tol_m=0.5e-3)
        assert ws.contains(p - 0.4e-3 * n, tol_m=0.5e-3)
        m = ws.check(p + 0.6e-3 * n, tol_m=0.5e-3)
        assert not m and m.distance_m == pytest.approx(0.6e-3, rel=1e-6)
        assert "0.6 mm off the reachable surface" in m.reason


def test_points_past_a_joint_limit_name_the_limit(ws):
    # On the torus, but with the elbow bent the wrong way by 0.3 rad
    m = ws.check(forward(0.5, -0.3, D_SE, D_EW))
    assert not m
    assert "0.300 rad below the elbow minimum" in m.reason
    assert "off the reachable surface" not in m.reason
    m = ws.check(forward(HALF_PI + 0.2, 0.5, D_SE, D_EW))
    assert not m and "0.200 rad above the shoulder maximum" in m.reason
    # just past the edge but within tolerance of it: accepted
    assert ws.contains(forward(-1e-3, 0.5, D_SE, D_EW), tol_m=0.5e-3)


def test_surface_area_matches_the_torus_patch():
    # Area element |d p/d ts x d p/d te| = d_ew (d_se + d_ew cos te).
    lo, hi = 0.0, HALF_PI
    exact = D_EW * (hi - lo) * (D_SE * (hi - lo) + D_EW * (math.sin(hi) - math.sin(lo)))
    coarse = Workspace.from_limits(D_SE, D_EW, (lo, hi), (lo, hi), samples_per_axis=11).area_m2
    fine = Workspace.from_limits(D_SE, D_EW, (lo, hi), (lo, hi), samples_per_axis=61).area_m2
    assert abs(fine - exact) < abs(coarse - exact)
    assert fine == pytest.approx(exact, rel=2e-4)


def test_alpha_shape_follows_a_non_convex_sample_set():
    # An L-shaped set of joint samples: the square theta_s, theta_e > 0.9 is missing.
    g = np.linspace(0, HALF_PI, 41)
    ts, te = (a.ravel() for a in np.meshgrid(g, g))
    keep = ~((ts > 0.9) & (te > 0.9))
    ws = Workspace(ts[keep], te[keep], D_SE, D_EW)
    assert ws.contains(forward(0.5, 1.3, D_SE, D_EW))
    assert ws.contains(forward(1.3, 0.5, D_SE, D_EW))
    notch = ws.check(forward(1.3, 1.3, D_SE, D_EW))  # inside the convex hull, not the shape
    assert not notch and "outside the sampled workspace" in notch.reason
    # its distance is to the nearest of the notch's two edges, lifted to 3-D
    g_edge = g[g <= 0.9].max()
    run = np.linspace(g_edge, HALF_PI, 400)
    edges = np.vstack([forward(run, g_edge, D_SE, D_EW), forward(g_edge, run, D_SE, D_EW)])
    d = np.min(np.linalg.norm(edges - forward(1.3, 1.3, D_SE, D_EW), axis=1))
    assert notch.distance_m == pytest.approx(d, rel=1e-3)


def test_boundary_edges_trace_the_rectangle(ws):
    n = int(round(math.sqrt(len(ws.points_m))))
    assert len(ws.boundary_edges) == 4 * (n - 1)
    b = ws.chart[np.unique(ws.boundary_edges)]
    on_edge = np.isclose(b, 0.0) | np.isclose(b, HALF_PI)
    assert np.all(on_edge.any(axis=1))


def test_bad_input_is_refused(ws):
    with pytest.raises(ValueError, match="3 finite numbers"):
        ws.check((0.1, 0.1))
    with pytest.raises(ValueError, match="3 finite numbers"):
        ws.check((0.1, math.nan, 0.0))
