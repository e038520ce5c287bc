"""`softwear export ... --mat`: read back with scipy.io.loadmat, compared with the logs read here."""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from host.campaign.runner import CampaignOptions, run_campaign
from host.cli import main
from host.runlog.matlab import MAX_NAME, identifier
from protocol import table

MATLAB_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,62}$")
JOINTS = {"s": "shoulder", "e": "elbow"}


@pytest.fixture(scope="module")
def campaign(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("camp") / "c"
    run_campaign(
        CampaignOptions(
            out=str(out),
            targets=("P4", "P6"),
            reps=2,
            controllers=("paper", "improved"),
            progress=False,
            jobs=2,
            settle_s=0.5,
            hold_s=0.5,
        )
    )
    return out


def _csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _num(rows, col):
    return np.array([float(r[col]) if r[col] != "" else math.nan for r in rows])


def _load(path: Path) -> dict:
    m = scipy.io.loadmat(path, squeeze_me=True, struct_as_record=False)
    return {k: v for k, v in m.items() if not k.startswith("__")}


def _assert_names_valid(obj, where="") -> None:
    names = getattr(obj, "_fieldnames", None)
    if names is None:
        return
    for n in names:
        assert MATLAB_NAME.match(n), f"{where}.{n}"
        _assert_names_valid(getattr(obj, n), f"{where}.{n}")


def _assert_run_matches_log(v, folder: Path) -> None:
    """``v`` (the run's variables, read back) against the run folder's own files."""
    rows = _csv(folder / "telemetry.csv")
    get = v.__getitem__ if isinstance(v, dict) else lambda n: getattr(v, n)
    np.testing.assert_array_equal(get("t_s"), _num(rows, "t_host_s"))
    for k, joint in JOINTS.items():
        np.testing.assert_allclose(
            get(f"{joint}_setpoint_deg"), np.degrees(_num(rows, f"setpoint_{k}_rad")), atol=1e-12
        )
        np.testing.assert_allclose(
            get(f"{joint}_estimate_deg"), np.degrees(_num(rows, f"measured_{k}_rad")), atol=1e-12
        )
        np.testing.assert_array_equal(
            np.asarray(get(f"{joint}_valid"), dtype=bool), [r[f"valid_{k}"] == "1" for r in rows]
        )
        np.testing.assert_array_equal(get(f"{joint}_u_pct"), _num(rows, f"u_{k}_pct"))
    for c in range(4):
        np.testing.assert_array_equal(get(f"pump{c}_duty_pct"), _num(rows, f"pump{c}_pct"))
        np.testing.assert_array_equal(get(f"vent{c}_open_pct"), _num(rows, f"vent{c}_pct"))
    np.testing.assert_array_equal(get("fault_bits"), _num(rows, "faults"))
    np.testing.assert_array_equal(get("rtt_ms"), _num(rows, "rtt_ms"))
    states = [s if isinstance(s, str) else "" for s in get("state")]
    assert states == [r["state"] for r in rows]
    truth = _csv(folder / "truth.csv")
    np.testing.assert_array_equal(get("true_t_s"), _num(truth, "t_host_s"))
    for k, joint in JOINTS.items():
        np.testing.assert_allclose(
            get(f"{joint}_true_deg"), np.degrees(_num(truth, f"theta_{k}_rad")), atol=1e-12
        )
    meta = json.loads((folder / "run.json").read_text())
    assert json.loads(get("run_json")) == meta
    assert get("meta").target == meta["target"]
    assert get("meta").exit_reason == meta["exit_reason"]
    assert get("meta").trajectory_start_s == meta["trajectory_start_s"]
    assert get("meta").rig.plant.elbow.den.tolist() == meta["rig"]["plant"]["elbow"]["den"]
    bits = get("fault_bit_values")
    for bit, name, _doc in table.FAULTS:
        assert getattr(bits, name) == bit


def test_a_run_reads_back_as_its_log_in_matlab_units(campaign, tmp_path, capsys):
    folder = campaign / "runs" / "paper" / "P4" / "rep1"
    mat = tmp_path / "p4.mat"
    assert main(["export", str(folder), "--mat", str(mat)]) == 0
    assert f"wrote {mat}: one run" in capsys.readouterr().out
    v = _load(mat)
    for name, value in v.items():
        assert MATLAB_NAME.match(name)
        _assert_names_valid(value, name)
    _assert_run_matches_log(v, folder)
    # every variable is described, with its unit
    desc = v["description"]
    assert set(desc._fieldnames) == set(v) - {"description"}
    assert desc.elbow_estimate_deg.startswith("deg,") and desc.t_s.startswith("s,")


def test_a_campaign_is_a_struct_per_run_and_the_metrics_table(campaign, tmp_path, capsys):
    mat = tmp_path / "c.mat"
    assert main(["export", str(campaign), "--mat", str(mat)]) == 0
    out = capsys.readouterr().out
    assert f"wrote {mat}: 8 runs as structs" in out
    v = _load(mat)
    runs = sorted(campaign.glob("runs/*/*/rep*"))
    assert len(runs) == 8
    for folder in runs:
        name = f"{folder.parent.parent.name}_{folder.parent.name}_{folder.name}"
        assert name in v, name
        _assert_names_valid(v[name], name)
        _assert_run_matches_log(v[name], folder)
        assert v[name].meta.controller == folder.parent.parent.name
        assert v[name].meta.rep == int(folder.name[3:])
    # the metrics table: one row per judged run, the numbers of metrics.json
    metrics = json.loads((campaign / "metrics.json").read_text())
    t = v["metrics"]
    _assert_names_valid(t, "metrics")
    want = [
        (c, target, rep)
        for c, per in metrics["controllers"].items()
        for target, agg in per["targets"].items()
        for rep in agg["reps"]
    ]
    assert len(t.controller) == len(want) == 8
    for i, (c, target, rep) in enumerate(want):
        assert (t.controller[i], t.target[i], t.rep[i]) == (c, target, rep["rep"])
        assert t.variable[i] == f"{c}_{target}_rep{rep['rep']}"
        for joint in ("shoulder", "elbow"):
            assert getattr(t, f"{joint}_rms_deg")[i] == rep["rms_deg"][joint]
            assert (
                getattr(t, f"true_{joint}_rms_achievable_deg")[i]
                == (rep["true"]["rms_achievable_deg"][joint])
            )
            settling = rep["settling_s"][joint]
            got = getattr(t, f"{joint}_settling_s")[i]
            assert (math.isnan(got) and settling is None) or got == settling
            assert bool(getattr(t, f"{joint}_reachable")[i]) == rep["reachable"][joint]
        assert t.switches[i] == rep["switches"] and t.wrist_rms_mm[i] == rep["wrist_rms_mm"]
    assert json.loads(v["campaign"].metrics_json) == metrics
    assert v["campaign"].engine == "lockstep" and v["campaign"].reps == 2


def test_names_are_matlab_identifiers():
    assert identifier("paper_P4_rep0") == "paper_P4_rep0"
    assert identifier("0x") == "x0x"
    assert identifier("P4 rep-0") == "P4_rep_0"
    assert identifier("_a") == "x_a"
    assert identifier("é") == "x_"
    long = identifier("a" * 100)
    assert len(long) == MAX_NAME == 63 and MATLAB_NAME.match(long)


def test_a_bad_target_or_folder_is_one_line(campaign, tmp_path, capsys):
    def one_line(argv):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ")
        return err[0]

    run = str(campaign / "runs" / "paper" / "P4" / "rep0")
    assert "ending in .mat" in one_line(["export", run, "--mat", str(tmp_path / "x.csv")])
    assert "does not exist" in one_line(["export", run, "--mat", str(tmp_path / "no" / "x.mat")])
    assert "no telemetry.csv" in one_line(
        ["export", str(tmp_path), "--mat", str(tmp_path / "x.mat")]
    )
    assert not (tmp_path / "x.mat").exists()


def test_each_run_records_the_law_that_ran_not_the_rig_files(campaign):
    for law in ("paper", "improved"):
        for meta_path in (campaign / "runs" / law).glob("*/rep*/run.json"):
            meta = json.loads(meta_path.read_text())
            assert meta["controller"] == law, meta_path  # as the campaign names it
            assert meta["rig"]["control"].get("controller", "pd") == "pd"  # the file's text
