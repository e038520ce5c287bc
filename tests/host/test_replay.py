"""MetaBase recordings: every header variant loads; bad files fail with one clear line;
replayed angles match the joint angles a recording was synthesised from."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from host.errors import UserError
from host.geometry.kinematics import link_frames
from host.imu.replay import (
    RecordingError,
    ReplaySource,
    angles_from_recordings,
    load_metabase,
    split_replay_paths,
)
from host.run.sources import open_source
from tests.support.rigs import start_calibrated_rig

DATA = Path(__file__).parents[1] / "data" / "metabase"
VARIANTS = ["android.csv", "ios_legacy.csv", "metabase2.csv", "shuffled.csv"]
T0_EPOCH_S = 1556113611.123
AXIS = np.array([1.0, 2.0, 2.0]) / 3.0


def _expected_quats() -> np.ndarray:
    """The fixtures hold rotations about (1, 2, 2)/3 by 0, 10, 20, 30, 40 degrees."""
    a = np.radians(10.0 * np.arange(5))
    return np.column_stack([np.cos(a / 2), np.outer(np.sin(a / 2), AXIS)])


@pytest.mark.parametrize("name", VARIANTS)
def test_each_metabase_variant_loads(name: str) -> None:
    rec = load_metabase(DATA / name)
    assert len(rec) == 5
    np.testing.assert_allclose(rec.t_s, T0_EPOCH_S + 0.01 * np.arange(5), atol=1e-6)
    # ios_legacy keeps 3 decimals, the others 4; w first whatever the file's order.
    tol = 2e-3 if name == "ios_legacy.csv" else 2e-4
    np.testing.assert_allclose(rec.quats, _expected_quats(), atol=tol)
    np.testing.assert_allclose(np.linalg.norm(rec.quats, axis=1), 1.0, atol=1e-12)


def _write(tmp_path: Path, text: str, name: str = "bad.csv") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


ANDROID_HEADER = (
    "epoch (ms),time (-13:00),elapsed (s),w (number),x (number),y (number), z (number)\n"
)
ROW = "1556113611123,2019-04-24T13.46.51.123,0.000,1.0000,0.0000,0.0000,0.0000\n"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", r"bad\.csv: empty file"),
        (ANDROID_HEADER, r"bad\.csv: no samples after the header"),
        (
            "epoch (ms),elapsed (s),x (number),y (number),z (number)\n",
            r"bad\.csv:1: not a MetaBase quaternion export: missing column\(s\) w ",
        ),
        (
            "time (-13:00),w,x,y,z\n",
            r"bad\.csv:1: .*missing column\(s\) epoch",
        ),
        ("epoch (us),w,x,y,z\n1,1,0,0,0\n", r"bad\.csv:1: epoch column 'epoch \(us\)': unit 'us'"),
        (
            ANDROID_HEADER + ROW + ROW.replace("1.0000", "abc", 1),
            r"bad\.csv:3: column 'w \(number\)': 'abc' is not a number",
        ),
        (
            ANDROID_HEADER + ROW + "1556113611133,x,0.01,1.0\n",
            r"bad\.csv:3: 4 fields, the header has 7",
        ),
        (
            ANDROID_HEADER + ROW.replace("1556113611123", "1556113611200") + ROW,
            r"bad\.csv:3: time goes backwards",
        ),
        (
            ANDROID_HEADER + ROW.replace("1.0000", "0.0000", 1),
            r"bad\.csv:2: quaternion .* has norm 0\.000",
        ),
    ],
)
def test_bad_files_give_one_clear_error(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(RecordingError, match=message) as info:
        load_metabase(_write(tmp_path, text))
    assert "\n" not in str(info.value)
    assert isinstance(info.value, UserError)


def test_missing_and_binary_files(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match=r"nope\.csv: cannot read"):
        load_metabase(tmp_path / "nope.csv")
    p = tmp_path / "blob.csv"
    p.write_bytes(b"\xff\xfe\x00\x81binary")
    with pytest.raises(RecordingError, match="blob.csv: not a text CSV file"):
        load_metabase(p)


def test_replay_specs() -> None:
    assert split_replay_paths(" a.csv , b.csv ") == ("a.csv", "b.csv")
    with pytest.raises(UserError, match="expected two MetaBase CSV files"):
        split_replay_paths("a.csv")
    rig = start_calibrated_rig()
    with pytest.raises(UserError, match="sim:<address>, replay:UPPER.csv,FOREARM.csv"):
        open_source("serial:/dev/ttyACM0", rig)
    with pytest.raises(UserError, match="expected one of"):
        open_source("replay", rig)
    src = open_source(f"replay:{DATA / 'android.csv'},{DATA / 'metabase2.csv'}", rig)
    assert isinstance(src, ReplaySource)
    assert src.duration_s == pytest.approx(0.04, abs=1e-6)


def test_recordings_that_do_not_overlap(tmp_path: Path) -> None:
    late = _write(
        tmp_path, ANDROID_HEADER + ROW.replace("1556113611123", "1556113699000"), "late.csv"
    )
    with pytest.raises(RecordingError, match="do not overlap"):
        angles_from_recordings(
            load_metabase(DATA / "android.csv"), load_metabase(late), start_calibrated_rig()
        )


# --- angles from a synthesised recording -------------------------------------------

RATE_HZ = 100.0
DURATION_S = 3.0


def _true_angles(t: np.ndarray, rig: Any) -> tuple[np.ndarray, np.ndarray]:
    """Start at the rig's start pose (the calibration pose), then a smooth reach."""
    s0, e0 = rig.start_pose()
    # Hold still 0.3 s, then a smooth 2 s reach: shoulder down 1 rad, elbow up 1.2 rad.
    ramp = 0.5 * (1.0 - np.cos(np.pi * np.clip((t - 0.3) / 2.0, 0.0, 1.0)))
    return s0 - 1.0 * ramp, e0 + 1.2 * ramp


def _synthesise(rig: Any, seed: int = 7) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sensor quaternions q = W * R_segment(theta) * M (w first), as a MetaMotionRL reports them.

    ``W`` (fusion earth frame vs shoulder frame) and the mountings ``M`` are
    seeded random rotations of a size the rig's [sim] section uses.
    """
    rng = np.random.default_rng(seed)
    world = Rotation.random(random_state=rng)
    mounts = [
        Rotation.from_rotvec(np.radians(deg) * (v / np.linalg.norm(v)))
        for deg, v in ((12.0, rng.normal(size=3)), (15.0, rng.normal(size=3)))
    ]
    t = np.arange(int(DURATION_S * RATE_HZ) + 1) / RATE_HZ
    ts, te = _true_angles(t, rig)
    t01, t02 = link_frames(ts, te, rig.geometry.upper_arm_m, rig.geometry.forearm_m)
    quats = []
    for frames, mount in ((t01, mounts[0]), (t02, mounts[1])):
        xyzw = (world * Rotation.from_matrix(frames[:, :3, :3]) * mount).as_quat()
        quats.append(np.column_stack([xyzw[:, 3], xyzw[:, :3]]))
    return t, np.column_stack([ts, te]), quats[0], quats[1]


def _write_android(path: Path, t: np.ndarray, q: np.ndarray, keep: np.ndarray) -> None:
    lines = [ANDROID_HEADER]
    for k in np.flatnonzero(keep):
        ms = 1556113611123 + int(round(t[k] * 1000))
        w, x, y, z = q[k]
        lines.append(f"{ms},2019-04-24T13.46.51.123,{t[k]:.3f},{w:.4f},{x:.4f},{y:.4f},{z:.4f}\n")
    path.write_text("".join(lines), encoding="utf-8")


def test_replay_angles_match_the_synthesised_joint_angles(tmp_path: Path) -> None:
    rig = start_calibrated_rig()
    t, theta_true, q_upper, q_fore = _synthesise(rig)
    n = t.shape[0]
    keep_u = np.ones(n, bool)
    keep_f = np.ones(n, bool)
    keep_f[(t > 1.0) & (t < 1.3)] = False  # forearm sensor silent for 300 ms
    keep_u[(t > 2.0) & (t < 2.25)] = False  # upper-arm sensor silent for 250 ms
    _write_android(tmp_path / "u.csv", t, q_upper, keep_u)
    _write_android(tmp_path / "f.csv", t, q_fore, keep_f)

    t_s, theta, valid = angles_from_recordings(
        load_metabase(tmp_path / "u.csv"), load_metabase(tmp_path / "f.csv"), rig
    )
    np.testing.assert_allclose(t_s, t, atol=1e-9)

    # Independent expectation of validity: a sensor is stale when its last kept
    # sample is more than stall_timeout_s old.
    stall = rig.imu.stall_timeout_s

    def age(keep: np.ndarray) -> np.ndarray:
        last = np.maximum.accumulate(np.where(keep, np.arange(n), 0))
        return t - t[last]

    fresh_u, fresh_f = age(keep_u) <= stall + 1e-9, age(keep_f) <= stall + 1e-9
    np.testing.assert_array_equal(valid[:, 0], fresh_u)
    np.testing.assert_array_equal(valid[:, 1], fresh_u & fresh_f)
    # 29 and 24 samples missing; the first 10 of each gap are still within 100 ms.
    assert (~valid[:, 1]).sum() == 19 + 14
    assert (~valid[:, 0]).sum() == 14
    assert np.isnan(theta[~valid]).all()

    # Where both sensors have a sample at that instant, the angles are the true ones;
    # 4-decimal quaternions leave about 2e-4 rad of rounding per sensor.
    now = keep_u & keep_f
    assert now.sum() > 0.8 * n
    np.testing.assert_allclose(theta[now], theta_true[now], atol=2e-3)


def test_real_time_replay_agrees_with_offline(tmp_path: Path) -> None:
    rig = start_calibrated_rig()
    t, _, q_upper, q_fore = _synthesise(rig, seed=3)
    keep = np.ones(t.shape[0], bool)
    _write_android(tmp_path / "u.csv", t, q_upper, keep)
    _write_android(tmp_path / "f.csv", t, q_fore, keep)
    t_off, theta_off, valid_off = angles_from_recordings(
        load_metabase(tmp_path / "u.csv"), load_metabase(tmp_path / "f.csv"), rig
    )

    now = [1000.0]
    src = open_source(f"replay:{tmp_path / 'u.csv'},{tmp_path / 'f.csv'}", rig)
    assert isinstance(src, ReplaySource)
    src = ReplaySource(src.upper, src.forearm, rig, clock=lambda: now[0])
    src.start()
    try:
        # Read at every output instant, as `host run` would: the live path then sees
        # the same sample sequence as the offline one and must give the same angles.
        for k in range(t_off.shape[0]):
            now[0] = 1000.0 + t_off[k]
            sample = src.read()
            assert sample.valid == (True, True)
            np.testing.assert_allclose(sample.theta_rad, theta_off[k], rtol=0, atol=1e-12)
            assert sample.t_s == pytest.approx(now[0], abs=1e-6)
        assert not src.finished
        now[0] = 1000.0 + t_off[-1] + 2 * rig.imu.stall_timeout_s
        assert src.read().valid == (False, False)  # the recording has ended
        assert src.finished
    finally:
        src.close()
        src.close()
    assert valid_off.all()


def test_open_source_dispatches_on_the_kind() -> None:
    from host.imu.ble import MetaWearSource
    from host.sim.client import SimImuSource

    rig = start_calibrated_rig()
    assert isinstance(open_source("sim:127.0.0.1:40123", rig), SimImuSource)
    mw_src = open_source("metawear:C4:7A:61:0D:7E:01,D2:11:9A:5B:33:02", rig)
    assert isinstance(mw_src, MetaWearSource)
    assert mw_src.description == "metawear:C4:7A:61:0D:7E:01,D2:11:9A:5B:33:02"
    with pytest.raises(UserError, match="sim needs the emulator's address"):
        open_source("sim:", rig)


def test_unitless_epoch_in_milliseconds(tmp_path: Path) -> None:
    text = (DATA / "metabase2.csv").read_text()
    lines = text.splitlines()
    ms_rows = [
        ",".join([str(round(float(r.split(",")[0]) * 1000))] + r.split(",")[1:]) for r in lines[1:]
    ]
    rec = load_metabase(_write(tmp_path, "\n".join([lines[0], *ms_rows]) + "\n", "ms.csv"))
    np.testing.assert_allclose(rec.t_s, T0_EPOCH_S + 0.01 * np.arange(5), atol=1e-6)
