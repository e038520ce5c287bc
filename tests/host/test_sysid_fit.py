"""``sysid fit``: the fitter against known models simulated independently (scipy's lsim)."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.signal

from host.ident.fit import ModelSpec, StepRecord, fit_percent, fit_records

REPO = Path(__file__).resolve().parents[2]

# the paper's eq. 9 (shoulder, elbow) and others: lightly damped, overdamped, slow
MODELS = {
    "paper shoulder": ([52.62], [1.0, 15.57, 101.10]),
    "paper elbow": ([16.11], [1.0, 0.271, 36.88]),
    "lightly damped fast": ([90.0], [1.0, 0.5, 144.0]),
    "overdamped": ([8.0], [1.0, 9.0, 8.0]),
}


def simulated(
    num,
    den,
    duty,
    duration_s,
    dt_s,
    rng,
    noise_deg=0.1,
    t_step=0.5,
    jitter=0.3,
    lag_s=0.0,
    offset_rad=0.3,
    name="r",
):
    """A step record from scipy's lsim on a 0.1 ms grid, sampled at jittered times."""
    n = int(duration_s / dt_s)
    t = np.arange(n) * dt_s + rng.uniform(0.0, jitter * dt_s, n)
    t = np.concatenate(([0.0], np.sort(t[1:])))
    fine = np.arange(0.0, duration_s + 0.01, 1e-4)
    d = np.polymul(den, [lag_s, 1.0]) if lag_s else den
    _, y, _ = scipy.signal.lsim((num, d), np.where(fine >= t_step, duty, 0.0), fine)
    t = np.sort(np.concatenate((t, [t_step])))  # the recorder's row at the change of duty
    angle = np.radians(np.interp(t, fine, y) + rng.normal(0.0, noise_deg, t.size)) + offset_rad
    return StepRecord(name, t, np.where(t >= t_step, duty, 0.0), angle)


def rel(got, want):
    return abs(got / want - 1.0)


@pytest.mark.parametrize("name", list(MODELS))
def test_recovers_known_models_from_noisy_steps_of_different_lengths_and_rates(name):
    num, den = MODELS[name]
    rng = np.random.default_rng(7)
    records = [
        simulated(num, den, duty, duration_s=4.0 + duty / 20.0, dt_s=dt, rng=rng)
        for duty, dt in ((20, 0.01), (40, 0.0125), (60, 0.0625), (80, 0.01), (100, 0.02))
    ]
    assert len({len(r.time_s) for r in records}) == len(records)
    fit = fit_records(records)
    assert rel(fit.num[0], num[0]) < 0.02
    for got, want in zip(fit.den[1:], den[1:], strict=True):
        assert rel(got, want) < 0.02
    assert fit.den[0] == 1.0
    assert fit.fit_percent > 90.0 and min(fit.fit_percent_per_record) > 85.0
    wn = math.sqrt(den[2])
    assert rel(fit.wn_rad_s, wn) < 0.01
    assert rel(fit.zeta, den[1] / (2 * wn)) < 0.02
    assert rel(fit.dc_gain, num[0] / den[2]) < 0.01
    # the reported uncertainty is an honest scale of the error (within 5 sigma)
    assert abs(fit.num[0] - num[0]) < 5 * fit.num_std[0] + 1e-9


def test_an_input_lag_is_fitted_when_asked_and_biases_the_plain_fit():
    num, den = MODELS["paper elbow"]
    rng = np.random.default_rng(3)
    records = [simulated(num, den, d, 8.0, 0.01, rng, lag_s=0.05) for d in (30, 60, 90)]
    plain = fit_records(records)
    assert rel(plain.den[1], den[1]) > 0.04  # the lag reads as extra damping
    lagged = fit_records(records, ModelSpec(input_lag_s=None))
    assert abs(lagged.input_lag_s - 0.05) < 0.005
    assert all(rel(g, w) < 0.02 for g, w in zip(lagged.den[1:], den[1:], strict=True))


def test_fit_percent_is_matlabs_definition():
    y = np.array([0.0, 1.0, 2.0, 3.0])
    assert fit_percent(y, y) == 100.0
    assert fit_percent(y, np.full(4, y.mean())) == pytest.approx(0.0)
    e = np.array([0.1, -0.1, 0.1, -0.1])
    want = 100 * (1 - math.sqrt(0.04) / math.sqrt(5.0))
    assert fit_percent(y, y + e) == pytest.approx(want)


def write_csv(path: Path, rows) -> Path:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(("time_s", "duty_pct", "angle_rad"))
        w.writerows(rows)
    return path


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "host", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_cli_fit_json_has_the_documented_keys(tmp_path):
    num, den = MODELS["paper elbow"]
    rec = simulated(num, den, 50, 6.0, 0.01, np.random.default_rng(1))
    path = write_csv(tmp_path / "s.csv", zip(rec.time_s, rec.duty_pct, rec.angle_rad, strict=True))
    out = cli("sysid", "fit", str(path), "--json", "--plot", str(tmp_path / "f.png"))
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    for k in ("num", "den", "fit_percent", "dc_gain", "wn_rad_s", "zeta"):
        assert k in d
    assert d["den"][0] == 1.0 and len(d["den"]) == 3 and len(d["num"]) == 1
    assert (tmp_path / "f.png").stat().st_size > 10_000


def _good(n=100):
    return [(i * 0.01, 0.0 if i < 10 else 50.0, 0.001 * max(i - 10, 0)) for i in range(n)]


@pytest.mark.parametrize(
    "rows, expected",
    [
        ([(i * 0.01, 50.0, 0.001 * i) for i in range(100)], "no excitation"),
        (_good(10), "10 samples, need at least"),
        (_good()[:50] + [(0.2, 50.0, 0.05)] + _good()[51:], "time_s does not increase"),
        (_good()[:50] + [(0.5, 50.0, float("nan"))] + _good()[51:], "angle_rad is not a finite"),
        (_good()[:50] + [(0.5, "x", 0.0)] + _good()[51:], "is not a number"),
    ],
)
def test_bad_records_are_refused_with_one_line(tmp_path, rows, expected):
    path = write_csv(tmp_path / "bad.csv", rows)
    out = cli("sysid", "fit", str(path))
    assert out.returncode != 0
    assert out.stderr.count("\n") == 1 and expected in out.stderr, out.stderr
    assert "Traceback" not in out.stderr
