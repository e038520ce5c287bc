"""``tune``: the gains meet the request on the linear model, checked with scipy's dlti."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import scipy.signal

from host.cli import main
from host.ident.tune import tune
from host.rig import DEFAULT_RIG, load_rig


def loop_tf(rig, joint, kp, kd, delay_ticks):
    """Open loop C(z) G_zoh(z) z^-d as polynomials in z, built here from scratch."""
    p = rig.plant[joint]
    ts = 1.0 / rig.control.loop_hz
    numd, dend, _ = scipy.signal.cont2discrete((p.num, p.den), ts, method="zoh")
    numd = np.trim_zeros(np.ravel(numd), "f")
    c_num = np.array([kp + kd / ts, -kd / ts])  # (kp + kd/ts) z - kd/ts, over z
    num = np.polymul(c_num, numd)
    den = np.polymul(np.polymul([1.0, 0.0], dend), np.concatenate(([1.0], np.zeros(delay_ticks))))
    return num, den, ts


@pytest.mark.parametrize("joint, bw", [("elbow", 12.0), ("elbow", 20.0), ("shoulder", 25.0)])
def test_requested_bandwidth_and_phase_margin(joint, bw):
    rig = load_rig()
    r = tune(rig, joint, bandwidth_rad_s=bw, phase_margin_deg=50.0, latency_s=0.02)
    num, den, ts = loop_tf(rig, joint, r.kp_pct_per_deg, r.kd_pct_s_per_deg, r.delay_ticks)
    _w, h = scipy.signal.dlti(num, den, dt=ts).freqresp(w=[bw * ts])
    assert abs(h[0]) == pytest.approx(1.0, rel=1e-6)
    assert math.degrees(np.angle(h[0])) + 180.0 == pytest.approx(50.0, abs=1e-4)
    assert r.crossover_rad_s == pytest.approx(bw, rel=1e-4)
    assert r.gain_margin_db is not None and r.gain_margin_db > 3.0


@pytest.mark.parametrize("joint, settle", [("elbow", 1.0), ("elbow", 2.0), ("shoulder", 0.3)])
def test_requested_settling_time(joint, settle):
    rig = load_rig()
    r = tune(rig, joint, settling_s=settle, latency_s=0.02)
    num, den, ts = loop_tf(rig, joint, r.kp_pct_per_deg, r.kd_pct_s_per_deg, r.delay_ticks)
    cl_den = np.polyadd(den, num)
    assert np.all(np.abs(np.roots(cl_den)) < 1.0)  # stable
    t, (y,) = scipy.signal.dstep(scipy.signal.dlti(num, cl_den, dt=ts), n=4000)
    y = np.ravel(y)
    final = np.polyval(num, 1.0) / np.polyval(cl_den, 1.0)
    outside = np.flatnonzero(np.abs(y - final) > 0.02 * abs(final))
    settled_at = t[outside[-1] + 1]
    assert settled_at == pytest.approx(settle, abs=2 * ts)


def test_a_pd_that_cannot_do_it_is_one_clear_error(capsys):
    code = main(["tune", "--rig", str(DEFAULT_RIG), "--joint", "elbow", "--bandwidth", "3"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error: a PD cannot give 3 rad/s") and err.count("\n") == 1


def test_write_rig_keeps_comments_and_validates(tmp_path: Path, capsys):
    rig_path = tmp_path / "rig.toml"
    shutil.copy(DEFAULT_RIG, rig_path)
    before = rig_path.read_text()
    code = main(
        [
            "tune",
            "--rig",
            str(rig_path),
            "--joint",
            "elbow",
            "--bandwidth",
            "12",
            "--write-rig",
            str(rig_path),
            "--plot",
            str(tmp_path / "t.png"),
        ]
    )
    assert code == 0
    after = rig_path.read_text()
    comments = [line for line in before.splitlines() if line.lstrip().startswith("#")]
    assert comments == [line for line in after.splitlines() if line.lstrip().startswith("#")]
    rig = load_rig(rig_path)
    want = tune(load_rig(), "elbow", bandwidth_rad_s=12.0)
    assert rig.joints["elbow"].kp_pct_per_deg == pytest.approx(want.kp_pct_per_deg, abs=1e-4)
    assert rig.joints["shoulder"].kp_pct_per_deg == 211.0  # nothing else changed
    assert len(before.splitlines()) == len(after.splitlines())
    assert (tmp_path / "t.png").exists()
