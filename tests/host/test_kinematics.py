"""Kinematics against independent constructions: explicit DH chains, eq. 1 as printed,
finite differences, numpy determinants, and the singular points of paper Fig. 4."""

from __future__ import annotations

import math

import numpy as np
import pytest

from host.geometry.kinematics import (
    dh_table,
    find_singularities,
    forward,
    geometric_jacobian,
    inverse,
    jacobian,
    link_frames,
    manipulability,
    position_jacobian,
    sub_determinants,
)
from host.rig import load_rig

RIG = load_rig()
D_SE, D_EW = RIG.geometry.upper_arm_m, RIG.geometry.forearm_m
HALF_PI = math.pi / 2
GEOMETRIES = [(D_SE, D_EW), (0.05, 0.09), (0.11, 0.06)]


def _rz(t: float) -> np.ndarray:
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]])


def _tx(r: float) -> np.ndarray:
    t = np.eye(4)
    t[0, 3] = r
    return t


def _eq1(ts: float, te: float, dse: float, dew: float) -> np.ndarray:
    """Paper eq. 1, typed from the printed matrix."""
    cs, ss, ce, se = math.cos(ts), math.sin(ts), math.cos(te), math.sin(te)
    return np.array(
        [
            [cs * ce, -cs * se, ss, cs * (dse + dew * ce)],
            [ss * ce, -ss * se, -cs, ss * (dse + dew * ce)],
            [se, ce, 0, dew * se],
            [0, 0, 0, 1],
        ]
    )


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20240601)


def test_dh_table_is_paper_table_ii():
    sh, el = dh_table(D_SE, D_EW)
    assert (sh.d_m, sh.r_m, sh.alpha_rad) == (0.0, D_SE, HALF_PI)
    assert (el.d_m, el.r_m, el.alpha_rad) == (0.0, D_EW, 0.0)


@pytest.mark.parametrize("dse,dew", GEOMETRIES)
def test_link_frames_match_explicit_dh_chain_and_eq1(rng, dse, dew):
    for ts, te in rng.uniform(-math.pi, math.pi, size=(50, 2)):
        t01, t02 = link_frames(ts, te, dse, dew)
        chain01 = _rz(ts) @ _tx(dse) @ _rx(HALF_PI)
        chain02 = chain01 @ _rz(te) @ _tx(dew)
        np.testing.assert_allclose(t01, chain01, atol=1e-15)
        np.testing.assert_allclose(t02, chain02, atol=1e-15)
        np.testing.assert_allclose(t02, _eq1(ts, te, dse, dew), atol=1e-15)
        np.testing.assert_allclose(t02[:3, 3], forward(ts, te, dse, dew), atol=1e-15)
        for t in (t01, t02):  # proper rotations
            np.testing.assert_allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3), atol=1e-14)
            assert np.linalg.det(t[:3, :3]) == pytest.approx(1.0)


def test_link_frames_geometry_of_the_arm(rng):
    q = rng.uniform(0, HALF_PI, size=(200, 2))
    t01, t02 = link_frames(q[:, 0], q[:, 1], D_SE, D_EW)
    elbow, wrist = t01[:, :3, 3], t02[:, :3, 3]
    np.testing.assert_allclose(np.linalg.norm(elbow, axis=1), D_SE)
    np.testing.assert_allclose(elbow[:, 2], 0.0, atol=1e-17)  # elbow stays in the shoulder plane
    np.testing.assert_allclose(np.linalg.norm(wrist - elbow, axis=1), D_EW)
    # the forearm lies along the forearm frame's x axis
    np.testing.assert_allclose((wrist - elbow) / D_EW, t02[:, :3, 0], atol=1e-15)


def test_forward_broadcasts():
    ts = np.linspace(0, HALF_PI, 5)
    assert forward(0.1, 0.2, D_SE, D_EW).shape == (3,)
    assert forward(ts, 0.3, D_SE, D_EW).shape == (5, 3)
    assert forward(0.3, ts, D_SE, D_EW).shape == (5, 3)
    grid = np.meshgrid(ts, ts[:4])
    assert forward(*grid, D_SE, D_EW).shape == (4, 5, 3)
    t01, t02 = link_frames(ts, 0.2, D_SE, D_EW)
    assert t01.shape == t02.shape == (5, 4, 4)
    assert jacobian(grid[0], grid[1], D_SE, D_EW).shape == (4, 5, 6, 2)


@pytest.mark.parametrize("dse,dew", GEOMETRIES)
def test_inverse_of_forward_over_the_joint_range(rng, dse, dew):
    # The joint range plus its edges; IK only breaks where the wrist is on the
    # z axis (d_se + d_ew cos theta_e = 0), which no point of the range reaches.
    edges = np.linspace(0, HALF_PI, 9)
    grid = np.array(np.meshgrid(edges, edges)).reshape(2, -1).T
    q = np.vstack([rng.uniform(0, HALF_PI, size=(500, 2)), grid])
    ts, te = inverse(forward(q[:, 0], q[:, 1], dse, dew), dse, dew)
    np.testing.assert_allclose(ts, q[:, 0], atol=1e-12)
    np.testing.assert_allclose(te, q[:, 1], atol=1e-12)
    one = inverse(forward(0.4, 1.1, dse, dew), dse, dew)
    assert isinstance(one[0], float) and one == pytest.approx((0.4, 1.1))


def test_inverse_rejects_bad_shape():
    with pytest.raises(ValueError, match="shape"):
        inverse([0.1, 0.2], D_SE, D_EW)


@pytest.mark.parametrize("dse,dew", GEOMETRIES)
def test_jacobian_matches_finite_differences(rng, dse, dew):
    h = 1e-6
    for ts, te in rng.uniform(-0.2, HALF_PI + 0.2, size=(40, 2)):
        j = jacobian(ts, te, dse, dew)
        fd_s = (forward(ts + h, te, dse, dew) - forward(ts - h, te, dse, dew)) / (2 * h)
        fd_e = (forward(ts, te + h, dse, dew) - forward(ts, te - h, dse, dew)) / (2 * h)
        np.testing.assert_allclose(j[:3, 0], fd_s, atol=1e-9)
        np.testing.assert_allclose(j[:3, 1], fd_e, atol=1e-9)
        np.testing.assert_allclose(position_jacobian(ts, te, dse, dew), j[:3], atol=0)
        # angular rows exactly as printed in eq. 4
        np.testing.assert_array_equal(j[3:], [[0, 0], [0, 1], [1, 0]])


def test_geometric_jacobian_angular_rows_match_rotation_rates(rng):
    h = 1e-6
    for ts, te in rng.uniform(0, HALF_PI, size=(20, 2)):
        jg = geometric_jacobian(ts, te, D_SE, D_EW)
        r = link_frames(ts, te, D_SE, D_EW)[1][:3, :3]
        for k, (dts, dte) in enumerate([(h, 0), (0, h)]):
            rp = link_frames(ts + dts, te + dte, D_SE, D_EW)[1][:3, :3]
            rm = link_frames(ts - dts, te - dte, D_SE, D_EW)[1][:3, :3]
            w = (rp - rm) / (2 * h) @ r.T  # skew(omega) per unit joint rate
            np.testing.assert_allclose(w, -w.T, atol=1e-8)
            np.testing.assert_allclose(jg[3:, k], [w[2, 1], w[0, 2], w[1, 0]], atol=1e-8)
        np.testing.assert_allclose(jg[:3], jacobian(ts, te, D_SE, D_EW)[:3], atol=0)


def test_sub_determinants_match_numpy_and_cauchy_binet(rng):
    q = rng.uniform(-1, 3, size=(100, 2))
    d = sub_determinants(q[:, 0], q[:, 1], D_SE, D_EW)
    jp = jacobian(q[:, 0], q[:, 1], D_SE, D_EW)[:, :3]
    for rows, k in (((0, 1), 0), ((0, 2), 1), ((1, 2), 2)):  # drop row 3, 2, 1
        np.testing.assert_allclose(d[:, k], np.linalg.det(jp[:, rows, :]), atol=1e-17)
    gram = np.linalg.det(np.swapaxes(jp, -1, -2) @ jp)
    np.testing.assert_allclose(np.sum(d**2, axis=1), gram, rtol=1e-10, atol=1e-20)
    np.testing.assert_allclose(manipulability(q[:, 0], q[:, 1], D_SE, D_EW) ** 2, gram, rtol=1e-10)


def test_singular_points_of_paper_fig4_are_found():
    joints = RIG.joints
    found = find_singularities(
        D_SE,
        D_EW,
        (joints["shoulder"].min_rad, joints["shoulder"].max_rad),
        (joints["elbow"].min_rad, joints["elbow"].max_rad),
    )
    got = sorted((round(s.theta_s_rad, 6), round(s.theta_e_rad, 6)) for s in found)
    paper = sorted([(0.0, 0.0), (HALF_PI, 0.0), (0.0, HALF_PI), (HALF_PI, HALF_PI)])
    assert len(got) == 4
    np.testing.assert_allclose(got, paper, atol=1e-6)
    for s in found:  # the named determinants really vanish there, the others do not
        d = sub_determinants(s.theta_s_rad, s.theta_e_rad, D_SE, D_EW) / (D_EW * (D_SE + D_EW))
        for name, v in zip(("J1", "J2", "J3"), d, strict=True):
            assert (abs(v) < 1e-7) == (name in s.vanishing)
        assert len(s.vanishing) >= 2


def test_singularity_search_follows_the_range():
    # Away from every zero curve: nothing to find.
    assert find_singularities(D_SE, D_EW, (0.2, 1.2), (0.2, 1.2)) == []
    # A range that contains (0, 0) in its interior and no other crossing.
    found = find_singularities(0.05, 0.09, (-0.5, 1.0), (-0.5, 1.0))
    assert len(found) == 1
    assert found[0].theta_s_rad == pytest.approx(0.0, abs=1e-7)
    assert found[0].theta_e_rad == pytest.approx(0.0, abs=1e-7)
    assert found[0].vanishing == ("J1", "J2")


def test_position_jacobian_full_rank_in_range():
    g = np.linspace(0, HALF_PI, 31)
    ts, te = np.meshgrid(g, g)
    mu = manipulability(ts, te, D_SE, D_EW)
    # columns are orthogonal with lengths (d_se + d_ew cos te) and d_ew
    np.testing.assert_allclose(mu, D_EW * (D_SE + D_EW * np.cos(te)), rtol=1e-12)
    assert mu.min() > 0
