"""Paper Table III against the forward kinematics of the paper rig."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

from host.errors import UserError
from host.geometry.kinematics import forward
from host.geometry.targets import P0_NOTE, TARGETS, check_all, check_target, get_target
from host.rig import load_rig

RIG = load_rig()
LINKS = (RIG.geometry.upper_arm_m, RIG.geometry.forearm_m)


def test_table_has_the_paper_rows_and_types():
    assert [t.name for t in TARGETS] == [f"P{i}" for i in range(9)]
    # Sec. III-B: "two BO, two DO and four CM", plus the start point
    assert Counter(t.type for t in TARGETS) == {"Start": 1, "BO": 2, "DO": 2, "CM": 4}
    by_type = {t.name: t.type for t in TARGETS}
    # BO moves only the elbow from the start pose, DO only the shoulder
    p0 = get_target("P0")
    for t in TARGETS[1:]:
        moves = (t.theta_s_rad != p0.theta_s_rad, t.theta_e_rad != p0.theta_e_rad)
        if by_type[t.name] == "BO":
            assert moves == (False, True)
        elif by_type[t.name] == "DO":
            assert moves == (True, False)
        else:
            assert moves == (True, True)
    assert get_target("P6").joints_rad == (0.0, 0.0)
    assert get_target("P5").joints_rad == (math.pi / 4, math.pi / 2)


@pytest.mark.parametrize("name", [f"P{i}" for i in range(1, 9)])
def test_rows_p1_to_p8_reproduce_to_a_tenth_of_a_millimetre(name):
    t = get_target(name)
    fk = forward(t.theta_s_rad, t.theta_e_rad, *LINKS)
    assert np.max(np.abs(fk - np.asarray(t.xyz_paper_m))) < 1e-4
    c = check_target(t, *LINKS)
    assert c.consistent and c.residual_m < 1e-4


def test_p0_is_flagged():
    c = check_target(get_target("P0"), *LINKS)
    assert not c.consistent
    np.testing.assert_allclose(c.xyz_fk_m, (0.0, 0.14, 0.0), atol=1e-12)
    assert c.residual_m == pytest.approx(math.hypot(0.14, 0.14))
    assert "(0, 0, 0.14)" in P0_NOTE and "(0, 0.14, 0)" in P0_NOTE
    # the rig's start pose is P0's joint angles, not the printed point
    assert RIG.start_pose() == pytest.approx(get_target("P0").joints_rad)
    assert [c.target.name for c in check_all(*LINKS) if not c.consistent] == ["P0"]


def test_other_links_break_the_table():
    # Same total length: the rows with a straight elbow still agree, the others do not.
    agree = {c.target.name for c in check_all(0.08, 0.06) if c.consistent}
    assert agree == {"P3", "P6"}


def test_get_target_is_case_insensitive():
    assert get_target("p3") is get_target("P3")
    assert get_target(" P8 ").name == "P8"


def test_get_target_miss_names_the_valid_ones():
    with pytest.raises(UserError, match="P0, P1, P2, P3, P4, P5, P6, P7, P8") as exc:
        get_target("P9")
    assert "'P9'" in str(exc.value)


def test_targets_are_frozen():
    with pytest.raises(AttributeError):
        TARGETS[1].theta_s_rad = 0.0  # type: ignore[misc]
